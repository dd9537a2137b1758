//! Status codes carried by every command (DESIGN.md "Status codes") and the reasons counted
//! behind `invalid_frame` and `degenerate`.

use crate::core::StepError;
use crate::cycle::frame::FrameReject;

/// The status of one command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum StatusCode {
    /// Normal control.
    Ok = 0,
    /// ‖e‖ under the configured tolerance.
    Converged = 1,
    /// The screw was scaled down by a velocity or acceleration limit.
    Saturated = 2,
    /// The watchdog is ramping down or holding zero (no valid frame recently).
    Stale = 3,
    /// The newest frame was rejected; the last screw is held.
    InvalidFrame = 4,
    /// Homography or decomposition ill-conditioned (or a non-finite result was caught).
    Degenerate = 5,
    /// Shutdown: zero screw.
    Stopped = 6,
    /// Motion was commanded for `safety.stall_time_ms` while ‖e‖ did not decrease: the
    /// screw is ramped to zero and held there until the error changes.
    Stalled = 7,
    /// ‖e‖ rose above its best by `safety.divergence`'s share for its time while motion was
    /// commanded (a wrong sign, a hand-eye typed in degrees or inverted): the screw is
    /// ramped to zero and held there until a reload or a restart (a person decides).
    Diverged = 8,
    /// More than one driver subscribes to the command service (two arms would follow one
    /// servod): the screw is ramped to zero and held there until a reload or a restart
    /// finds one driver.
    SecondDriver = 9,
}

impl StatusCode {
    /// Every code, in numeric order.
    pub const ALL: [StatusCode; 10] = [
        StatusCode::Ok,
        StatusCode::Converged,
        StatusCode::Saturated,
        StatusCode::Stale,
        StatusCode::InvalidFrame,
        StatusCode::Degenerate,
        StatusCode::Stopped,
        StatusCode::Stalled,
        StatusCode::Diverged,
        StatusCode::SecondDriver,
    ];

    /// The name used in CSV and logs.
    pub fn as_str(self) -> &'static str {
        ipc_types::status_code::NAMES[self as usize]
    }

    /// From the wire value; unknown values are `None`.
    pub fn from_u8(v: u8) -> Option<Self> {
        Self::ALL.get(v as usize).copied()
    }
}

/// Why a frame gave no fresh command: a frame rejection or a step failure.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reason {
    /// Rejected by validation.
    Frame(FrameReject),
    /// Rejected by the control core.
    Step(StepError),
    /// The points were bit-identical to the previous frame's for longer than the frame
    /// timeout while the screw was not zero: a frozen camera or tracker.
    Frozen,
    /// Motion commanded for the stall time without ‖e‖ decreasing.
    Stalled,
    /// ‖e‖ rose above its best for the divergence time while motion was commanded.
    Diverged,
    /// A non-planar target's learned structure failed to explain the points on
    /// consecutive frames and was dropped to be learned anew (counted; the frame is used).
    StructureRefuted,
}

/// Number of distinct [`Reason`] slots in [`Reason::index`] (the wire's, tied at compile time).
pub const REASON_COUNT: usize = ipc_types::REASON_COUNT;
// The wire's status codes are these, value for value.
const _: () = {
    use ipc_types::status_code as w;
    assert!(StatusCode::ALL.len() == w::COUNT);
    assert!(StatusCode::Ok as u8 == w::OK && StatusCode::Converged as u8 == w::CONVERGED);
    assert!(StatusCode::Saturated as u8 == w::SATURATED && StatusCode::Stale as u8 == w::STALE);
    assert!(StatusCode::InvalidFrame as u8 == w::INVALID_FRAME && StatusCode::Degenerate as u8 == w::DEGENERATE);
    assert!(StatusCode::Stopped as u8 == w::STOPPED && StatusCode::Stalled as u8 == w::STALLED);
    assert!(StatusCode::Diverged as u8 == w::DIVERGED);
};

impl Reason {
    /// Dense index for counters.
    pub fn index(self) -> usize {
        use crate::core::decomposition::DecompositionError as D;
        use crate::core::homography::HomographyError as H;
        use ipc_types::reason as slot;
        match self {
            Reason::Frame(r) => r as usize,
            // The core's own checks of the same conditions count under the same names.
            Reason::Step(StepError::Points(p)) => FrameReject::from(p) as usize,
            Reason::Step(StepError::Plane(crate::core::virtual_plane::PlaneError::TooFewPoints)) => {
                FrameReject::TooFewPoints as usize
            }
            Reason::Frozen => slot::FROZEN,
            Reason::Stalled => slot::STALLED,
            Reason::Diverged => slot::DIVERGED,
            Reason::StructureRefuted => slot::STRUCTURE_REFUTED,
            Reason::Step(StepError::Plane(crate::core::virtual_plane::PlaneError::Degenerate)) => {
                slot::HOMOGRAPHY_DEGENERATE
            }
            Reason::Step(StepError::Homography(H::TooFewPoints | H::Degenerate)) => slot::HOMOGRAPHY_DEGENERATE,
            Reason::Step(StepError::Decomposition(D::Singular)) => slot::DECOMPOSITION_SINGULAR,
            Reason::Step(StepError::Decomposition(D::NoAdmissibleSolution)) => slot::NO_ADMISSIBLE_DECOMPOSITION,
            Reason::Step(StepError::Task(_)) => slot::BEHIND_PLANE,
            Reason::Step(StepError::NonFiniteOutput) => slot::NON_FINITE_OUTPUT,
        }
    }

    /// Name of the counter slot `i` (for reports).
    pub fn name_of(i: usize) -> &'static str {
        ipc_types::reason::NAMES.get(i).copied().unwrap_or("unknown")
    }

    /// The status a command carries for this reason.
    pub fn status(self) -> StatusCode {
        match self {
            Reason::Frame(_) | Reason::Step(StepError::Points(_)) => StatusCode::InvalidFrame,
            Reason::Step(_) => StatusCode::Degenerate,
            Reason::Frozen => StatusCode::Stale,
            Reason::Stalled => StatusCode::Stalled,
            Reason::Diverged => StatusCode::Diverged,
            // Not a rejection: the frame goes on with the structure learned anew.
            Reason::StructureRefuted => StatusCode::Ok,
        }
    }
}

/// Counters reported in Status.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Counters {
    /// Commands per [`StatusCode`].
    pub status: [u64; StatusCode::ALL.len()],
    /// Rejections per [`Reason::index`].
    pub reasons: [u64; REASON_COUNT],
    /// Frames offered to the pipeline.
    pub frames_seen: u64,
    /// Frames that produced a fresh screw.
    pub frames_used: u64,
    /// Of those, frames fused with the earlier ones (`robot.frame_weight` < 1).
    pub frames_fused: u64,
    /// Sequence numbers skipped by the tracker (sum of gaps).
    pub seq_gaps: u64,
    /// New tracker sessions accepted after a timeout (seq started again).
    pub seq_resets: u64,
    /// Commands scaled down further to keep within the robot driver's limits.
    pub driver_limited: u64,
}
