//! A simulated cell in processes of its own: [`cell`] starts servod with the mocks
//! (servod-mocks), servod-vision ([`vision`]) or the Franka bridge on franka-sim
//! ([`franka`]), each in a child process, and watches them over the bus; [`roles`] lets one
//! executable play every process of the cell; [`demo`] is servo-demo.
#![warn(missing_docs)]

pub mod cell;
pub mod demo;
pub mod franka;
pub mod least_time;
pub mod monitor;
pub mod overshoot;
pub mod robot_clock;
pub mod roles;
pub mod vision;
