//! A frame of tracked points as the loop sees it, and its validation (DESIGN.md, cycle step 2).

use crate::core::points::PointsError;
use crate::core::PointSet;

/// One frame from the tracker, already copied out of shared memory or a CSV row.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Frame {
    /// Tracker sequence number (strictly increasing).
    pub seq: u64,
    /// Capture time, CLOCK_MONOTONIC ns.
    pub stamp_ns: u64,
    /// Number of points the tracker claims to send.
    pub count: usize,
    /// Pixel points with their validity mask.
    pub points: PointSet,
}

/// Why a frame was refused. The discriminant is the counter slot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[repr(u8)]
pub enum FrameReject {
    /// The point count differs from the configured target.
    #[error("point count differs from the configuration")]
    WrongPointCount = 0,
    /// A point marked valid has a NaN or infinite coordinate.
    #[error("non-finite coordinate in a valid point")]
    NonFinite = 1,
    /// A coordinate is absurdly far outside any image (|x| > 1e6 px).
    #[error("coordinate out of range")]
    OutOfRange = 2,
    /// Fewer than 4 valid points.
    #[error("fewer than 4 valid points")]
    TooFewPoints = 3,
    /// The reference point is not among the valid points.
    #[error("reference point not seen")]
    ReferencePointMissing = 4,
    /// seq did not increase.
    #[error("sequence number did not increase")]
    SeqNotIncreasing = 5,
    /// The capture stamp is later than now.
    #[error("stamp in the future")]
    FromTheFuture = 6,
    /// The frame is older than the frame timeout.
    #[error("older than the frame timeout")]
    TooOld = 7,
}

impl From<PointsError> for FrameReject {
    fn from(e: PointsError) -> Self {
        match e {
            PointsError::NonFinite => FrameReject::NonFinite,
            PointsError::OutOfRange => FrameReject::OutOfRange,
            PointsError::TooFewPoints => FrameReject::TooFewPoints,
            PointsError::ReferencePointMissing => FrameReject::ReferencePointMissing,
        }
    }
}

/// What validation checks a frame against.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameRules {
    /// Configured number of points.
    pub point_count: usize,
    /// Index of the reference point.
    pub reference_point: usize,
    /// Frames older than this are refused, ns.
    pub max_age_ns: u64,
    /// Tolerated clock skew for stamps ahead of `now`, ns.
    pub future_tolerance_ns: u64,
}

/// Checks a frame; `last_seq` is the seq of the previous accepted frame.
pub fn validate(f: &Frame, rules: &FrameRules, now_ns: u64, last_seq: Option<u64>) -> Result<(), FrameReject> {
    if f.count != rules.point_count || f.points.len != rules.point_count {
        return Err(FrameReject::WrongPointCount);
    }
    if last_seq.is_some_and(|s| f.seq <= s) {
        return Err(FrameReject::SeqNotIncreasing);
    }
    if f.stamp_ns > now_ns.saturating_add(rules.future_tolerance_ns) {
        return Err(FrameReject::FromTheFuture);
    }
    if now_ns.saturating_sub(f.stamp_ns) > rules.max_age_ns {
        return Err(FrameReject::TooOld);
    }
    f.points.check(rules.reference_point)?;
    Ok(())
}
