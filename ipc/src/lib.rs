//! What every process of a servod cell needs to talk on the bus: iceoryx2 ports with
//! servod's QoS and ownership rules ([`ports`]) and the CLOCK_MONOTONIC clock every
//! message is stamped with ([`clock`]). servod and all its clients use this crate; it
//! knows nothing of the control law and nothing of servod's runtime.
#![warn(missing_docs)]

pub mod bus;
pub mod clock;
pub mod ports;
