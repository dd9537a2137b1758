//! The mark tracker's per-frame work (`servod_py.vision.marks`), compiled: a mark's centre
//! of gravity in a window of the image ([`centroid`]), and the perspective correction of a
//! plane's centroids ([`perspective`]). The tracking itself (prediction, loss, the
//! projective camera's consistency test) stays in Python; these are the loops over pixels
//! and the small linear algebra that Python spent most of a frame's time on.
//!
//! Built as the Python module `servod_marks` with the `python` feature (maturin); without
//! it the crate is plain Rust and its tests need no Python.

pub mod centroid;
pub mod perspective;
#[cfg(feature = "python")]
mod python;

pub use centroid::{centroid, Grey, Mark, Miss};
pub use perspective::{ellipse_centre, homography, image_area, perspective_offsets, Marks};
