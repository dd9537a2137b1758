//! The simulated arm and camera of a cell, on servod's public library and the bus only:
//! [`mock_robot`] executes servod's commands on a simulated camera pose and publishes the
//! robot's state; [`mock_tracker`] projects the scenario's target from that pose and
//! publishes the frames. Each is a library entry point (its command line to its exit code),
//! so that a multi-call binary can play it in a process of its own.
#![warn(missing_docs)]

mod arm;
pub mod mock_robot;
pub mod mock_tracker;
