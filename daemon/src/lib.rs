//! servod — a real-time controller for the 2½D visual servoing of
//! Malis, Chaumette and Boudet, "2 1/2 D Visual Servoing", IEEE T-RA 15(2), 1999.
//!
//! Layers, from the inside out:
//! - [`core`]: the control law as pure, allocation-free functions of
//!   (state, frame, configuration). No clock, no IPC, no logging.
//! - [`config`]: the RON configuration, parsed then validated into typed units.
//! - [`cycle`]: one cycle — frame validation, law, safety, status, wire conversion —
//!   shared by the live loop and the replay.
//! - [`offline`]: the CSV replay of DESIGN.md and the stability bounds of Section V.
//! - [`alloc`]: the process's global allocator, which accounts for the loop thread's allocations.
//! - `command_line` (feature `cli`): what every binary of the project shares at its edges
//!   (the command-line runner, the stop flag, waiting for a child with a deadline).
//! - `runtime` (feature `runtime`, default): `servod run`, the real-time loop over iceoryx2,
//!   signals, reporter; and `cli`, the `servod` command line (the binary wraps it).
//!
//! Clients and the simulator depend on this crate with `default-features = false`: they
//! see the law and its configuration, never the daemon's runtime.
#![warn(missing_docs)]
// `!(x > 0.0)` is how this crate rejects NaN together with out-of-range values: the
// negated comparison is the point, not an accident.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod alloc;
#[cfg(feature = "runtime")]
pub mod cli;
#[cfg(feature = "cli")]
pub mod command_line;
pub mod config;
pub mod core;
pub mod cycle;
pub mod offline;
#[cfg(feature = "runtime")]
pub mod runtime;
