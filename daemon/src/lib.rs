//! servod — a real-time controller for the 2½D visual servoing of
//! Malis, Chaumette and Boudet, "2 1/2 D Visual Servoing", IEEE T-RA 15(2), 1999.
//!
//! Layers, from the inside out:
//! - [`core`]: the control law as pure, allocation-free functions of
//!   (state, frame, configuration). No clock, no IPC, no logging.
//! - [`analysis`]: stability bounds of the paper's Section V (eq. 51 so far).
//! - [`config`]: the RON configuration, parsed then validated into typed units.
//! - [`frame`]: validation of an incoming frame of tracked points.
//! - [`safety`]: watchdog, direction-preserving saturation, acceleration limit, NaN guard.
//! - [`pipeline`]: one cycle (validate → law → safety) shared by the live loop and replay.
//! - [`replay`]: the offline CSV replay of DESIGN.md.
//! - [`runtime`]: `servod run`: the real-time loop over iceoryx2, signals, reporter.
//! - [`alloc`]: the process's global allocator, which accounts for the loop thread's allocations.
//! - [`cli`]: the `servod` command line (the binary is a two-line wrapper over it).
#![warn(missing_docs)]
// `!(x > 0.0)` is how this crate rejects NaN together with out-of-range values: the
// negated comparison is the point, not an accident.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod alloc;
pub mod analysis;
pub mod cli;
pub mod config;
pub mod core;
pub mod frame;
pub mod pipeline;
pub mod replay;
pub mod runtime;
pub mod safety;
pub mod status;
