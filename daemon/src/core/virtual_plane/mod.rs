//! The homography of a virtual plane π through three chosen points of a non-planar target
//! (paper Section IV-A: "at least 8 points ... 3 to define π and 5 not belonging to π").
//!
//! The parallax of a point relative to π is a property of the target and the desired view
//! only. With x = R x* + t and π: n*ᵀx* = d*, every point satisfies
//! Z m = Z* H m* + t (d* − n*ᵀx*)/d*, i.e. in pixels p ∝ G p* + βᵢ τ with
//! βᵢ = (d* − n*ᵀx*ᵢ)/Z*ᵢ (0 on π) and τ = A t/d*. So once the βᵢ are known, G and τ follow *linearly* from all the points, and the
//! estimate stays well posed as t → 0 (τ → 0: one homography for all points, π's), where
//! epipolar geometry degenerates. servod learns β while servoing, from the frames with
//! ample parallax: the essential matrix of all points (normalized 8-point algorithm on F,
//! Hartley & Zisserman Alg. 11.1, then E = ÂᵀFÂ projected on the essential manifold,
//! §9.6), its decomposition chosen by cheirality, and the points triangulated in the
//! desired view, which give π (through the three points) and every βᵢ. The β of successive
//! frames are averaged with the squared parallax as weight.
//!
//! The calibrated route (Â is needed by eq. 5 anyway) rather than the projective
//! construction of H&Z Alg. 13.1: docs/design.md says why.
//!
//! Before anything is learned and without parallax, the homography fitted to all points is
//! used (exact when t = 0).

mod fundamental;
mod learner;
mod plane;
mod sampson;

use nalgebra::{Matrix3, SMatrix, SVector, Vector3, SVD};

use super::camera::Intrinsics;
use super::homography::{estimate, HomographyError, HomographyFit, HomographyOptions};
use super::points::{mask_of_len, selects, Bits, PointSet, MAX_POINTS};
use fundamental::*;
use learner::*;
pub use learner::{Structure, LEARNING_FRAMES, REFUTE_AFTER, REFUTE_FRACTION, RELATIVE_REFUTE};
use plane::*;
use sampson::*;

/// How the virtual plane's homography was obtained.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaneFit {
    /// G of π, pixels to pixels (p ∝ G p* for points of π).
    pub g: Matrix3<f64>,
    /// Whether one homography for all points was used (nothing learned, little parallax).
    pub low_parallax: bool,
    /// Whether this frame taught the structure.
    pub learned: bool,
    /// RMS transfer error of the all-points homography, px (the parallax measure).
    pub parallax_rms_px: f64,
    /// RMS transfer residual of the model used, px.
    pub residual_px: f64,
    /// Whether this frame refuted the structure learned before (it was dropped).
    pub refuted: bool,
}

/// Why no plane homography could be estimated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PlaneError {
    /// Fewer than 8 valid points (with parallax), or a plane point is missing.
    #[error("a non-planar target needs 8 valid points including the 3 plane points")]
    TooFewPoints,
    /// F or the plane's homography is singular (points in a degenerate configuration).
    #[error("degenerate configuration for the epipolar geometry")]
    Degenerate,
}

impl From<HomographyError> for PlaneError {
    fn from(e: HomographyError) -> Self {
        match e {
            HomographyError::TooFewPoints => PlaneError::TooFewPoints,
            HomographyError::Degenerate => PlaneError::Degenerate,
        }
    }
}

/// Learning is tried once the all-points RMS exceeds this many times `min_parallax_px`: as
/// soon as one homography no longer explains the points. Whether the frame's epipolar
/// geometry is good enough is decided by its own checks (Sampson RMS, ambiguity), and a
/// structure learned wrongly is refuted by the frames that follow.
const LEARN_PARALLAX_FACTOR: f64 = 1.0;

/// Estimates the homography of the plane through desired points `plane` (pixels), learning
/// the target's [`Structure`] from frames with ample parallax and using it once known.
pub fn estimate_plane(
    desired: &PointSet,
    current: &PointSet,
    plane: [usize; 3],
    camera: &Intrinsics,
    min_parallax_px: f64,
    opts: &HomographyOptions,
    structure: &mut Structure,
) -> Result<PlaneFit, PlaneError> {
    let usable = current.valid & desired.valid & mask_of_len(current.len.min(desired.len));
    if plane.iter().any(|&i| !selects(usable, i)) {
        return Err(PlaneError::TooFewPoints);
    }
    // One homography for all points: the parallax measure, and the estimate when nothing
    // is known about the structure.
    let all = HomographyOptions {
        max_outliers: 0,
        ..*opts
    };
    let fit: HomographyFit = estimate(desired, current, &all)?;
    let plane_mask = plane.iter().fold(0u64, |m, &i| m | 1 << i);
    let off_plane = usable & !plane_mask;
    // What the points may leave unexplained: the noise floor the configuration sets.
    let tolerance_px = min_parallax_px;
    // The learned model on a new frame, before it teaches anything: a structure that keeps
    // failing to explain the points is wrong (an ambiguous or noisy frame taught it).
    let mut refuted = false;
    let mut model = None;
    if structure.known != 0 {
        model = plane_from_structure(desired, current, usable, plane_mask, structure);
        match model {
            Some((_, residual))
                if !(residual > REFUTE_FRACTION * tolerance_px && residual > RELATIVE_REFUTE * fit.rms_px) =>
            {
                structure.strikes = 0
            }
            _ => structure.strikes += 1,
        }
        if structure.strikes >= REFUTE_AFTER {
            *structure = Structure {
                refutations: structure.refutations + 1,
                ..Structure::UNKNOWN
            };
            refuted = true;
            model = None;
        }
    }
    let mut learned = false;
    if structure.learning() && fit.rms_px > LEARN_PARALLAX_FACTOR * min_parallax_px {
        if let Some((beta, n)) = observe_structure(desired, current, usable, plane, camera, &fit, tolerance_px) {
            structure.learn(&beta, &n, off_plane, fit.rms_px * fit.rms_px);
            learned = true;
            // The structure changed: its model on this frame is fitted anew.
            model = plane_from_structure(desired, current, usable, plane_mask, structure);
        }
    }
    if let Some((g, residual_px)) = model {
        return Ok(PlaneFit {
            g,
            low_parallax: false,
            learned,
            parallax_rms_px: fit.rms_px,
            residual_px,
            refuted,
        });
    }
    if usable.count_ones() < 8 {
        return Err(PlaneError::TooFewPoints);
    }
    if structure.known == 0 && fit.rms_px > REFUSE_PARALLAX_FACTOR * min_parallax_px {
        // Ample parallax, yet nothing could be learned: degenerate epipolar geometry.
        return Err(PlaneError::Degenerate);
    }
    Ok(PlaneFit {
        g: fit.g,
        low_parallax: true,
        learned,
        parallax_rms_px: fit.rms_px,
        residual_px: fit.rms_px,
        refuted,
    })
}
