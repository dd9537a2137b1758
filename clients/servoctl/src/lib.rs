//! servoctl: a running servod's status, teach and reload over its services ([`commands`]),
//! and the text that reports a Status ([`report`], shared with servo-demo).
#![warn(missing_docs)]

pub mod commands;
pub mod report;
