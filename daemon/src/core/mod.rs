//! The 2½D visual-servoing control core (paper Sections IV and VII), plus the 2D and 3D
//! laws of Sections II–III used for comparison. Pure functions on fixed-size storage:
//! nothing here allocates, locks, panics on data, or knows about time or IPC.

pub mod camera;
pub mod control_law;
pub mod controller_config;
pub mod decomposition;
pub mod eigen3;
pub mod fixed_normal;
pub mod fusion;
pub mod gain;
pub mod hand_eye;
pub mod homography;
pub mod normal_learner;
pub mod normal_prior;
pub mod points;
pub mod propagation;
pub mod rotation;
pub mod step;
pub mod task_function;
pub mod virtual_plane;
pub mod visibility_gain;

pub use camera::Intrinsics;
pub use points::{PointSet, MAX_POINTS};
pub use step::{Controller, Law, StepError, StepOutput};

/// The velocity screw `[vx, vy, vz, wx, wy, wz]` of the camera, in its own frame
/// (m/s, rad/s), the paper's **v** of eq. (22).
pub type Screw = nalgebra::Vector6<f64>;
