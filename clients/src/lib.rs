//! Shared pieces of servod's client processes: the simulated robot and camera that the
//! mock clients, the demo and the closed-loop tests are built on.
#![warn(missing_docs)]

pub mod cell;
pub mod latency;
pub mod report;
pub mod scenario;
pub mod sim;
pub mod svg;
