//! One control cycle, shared by the live loop and the offline replay: a frame is validated
//! ([`frame`]), the law runs and the safety layer shapes its screw ([`pipeline`],
//! [`safety`]), the outcome is a status ([`status`]); [`wire`] converts between the bus
//! types of `ipc-types` and these.

pub mod depth_scale;
pub mod diverge;
pub mod driver_limits;
pub mod frame;
pub mod frame_fusion;
pub mod motion;
pub mod pipeline;
pub mod pose_history;
pub mod safety;
pub mod stall;
pub mod status;
pub mod wire;
