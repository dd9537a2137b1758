//! The simulated cell without IPC, on servod's public library only (no runtime): the camera
//! and the world ([`world`]), the scenario files ([`scenario`]), the one closed-loop engine
//! — render a frame, tick the pipeline, move the camera by the screw — ([`engine`]) that
//! servo-sim, the mock robot and the tests share, the paper's study ([`study`]), its plots
//! ([`svg`]) and the `servo-sim` command line ([`cli`]).
#![warn(missing_docs)]

pub mod cli;
pub mod engine;
pub mod scenario;
pub mod study;
pub mod svg;
pub mod world;
