//! The pipeline's two progress detectors (DESIGN.md, "Safety"): a stall (motion commanded
//! for the stall time while ‖e‖ does not decrease) and frozen input (the same image again
//! while the screw moves the camera).

use crate::core::points::selects;
use crate::core::{PointSet, Screw};

/// Speeds under which a screw counts as "no motion commanded" for the stall check: the
/// residual screw at the noise floor near the goal stays below them.
const STALL_MIN_LINEAR: f64 = 1e-3; // m/s
const STALL_MIN_ANGULAR: f64 = 5e-3; // rad/s
/// ‖e‖ (smoothed) must fall by this fraction of its best value within the stall time.
const STALL_MIN_DECREASE: f64 = 0.01;
/// Time constant of the ‖e‖ smoothing the stall check judges, ns: single noisy frames
/// neither make nor break progress.
const STALL_SMOOTHING_NS: f64 = 500e6;
/// ‖e‖ within this many times its own frame-to-frame spread is at the noise floor (near
/// the goal, where it does not decrease by design): the stall check watches only above it.
const STALL_FLOOR_SPREADS: f64 = 10.0;
/// Speeds under which a repeated image is no evidence of a frozen camera: the image of a
/// slower motion may not change by one bit between frames.
const FROZEN_MIN_LINEAR: f64 = 1e-4; // m/s
const FROZEN_MIN_ANGULAR: f64 = 1e-3; // rad/s
/// A stall is released when ‖e‖ moves by this fraction of its stalled value (the scene
/// changed: the target or the robot was moved).
const STALL_RELEASE: f64 = 0.05;

/// The stall check's state: the smoothed ‖e‖, its best value while motion was commanded
/// and when that was met.
#[derive(Debug, Clone, Copy, Default)]
pub struct StallWatch {
    smoothed: Option<(f64, u64)>,
    /// Smoothed |‖e‖ − smoothed ‖e‖|: the noise (and trend) of the measurement.
    spread: f64,
    best: Option<(f64, u64)>,
    /// ‖e‖ when the stall was declared, and when.
    stalled: Option<(f64, u64)>,
}

/// Bit-for-bit the same valid points (a frozen camera repeats its last image exactly).
pub fn same_points(a: &PointSet, b: &PointSet) -> bool {
    let valid = a.valid;
    a.len == b.len
        && valid == b.valid
        && (0..a.len).all(|i| {
            !selects(valid, i)
                || (a.xy[i].x.to_bits() == b.xy[i].x.to_bits() && a.xy[i].y.to_bits() == b.xy[i].y.to_bits())
        })
}

fn faster_than(v: &Screw, linear: f64, angular: f64) -> bool {
    v.fixed_rows::<3>(0).norm() > linear || v.fixed_rows::<3>(3).norm() > angular
}

/// Whether `held` commands motion in the progress checks' sense: above the residual screw
/// at the noise floor near the goal.
pub fn commands_motion(held: &Screw) -> bool {
    faster_than(held, STALL_MIN_LINEAR, STALL_MIN_ANGULAR)
}

/// Whether `held` moves the camera fast enough that its image must change between frames:
/// a repeated image then means a frozen camera or tracker.
pub fn moves_a_camera(held: &Screw) -> bool {
    faster_than(held, FROZEN_MIN_LINEAR, FROZEN_MIN_ANGULAR)
}

impl StallWatch {
    /// When the stall was declared, while it holds.
    pub fn stalled_since(&self) -> Option<u64> {
        self.stalled.map(|(_, t)| t)
    }

    /// Takes a fresh ‖e‖ (`e_now`, measured at `stamp_ns`) while `held` is commanded.
    /// `Some(newly)` while stalled (`newly`: declared by this frame); a stall is released
    /// when ‖e‖ moves by [`STALL_RELEASE`] of its stalled value.
    pub fn observe(&mut self, e_now: f64, stamp_ns: u64, held: &Screw, stall_time_ns: u64) -> Option<bool> {
        let e = match self.smoothed {
            Some((s, t)) => {
                let a = (stamp_ns.saturating_sub(t) as f64 / STALL_SMOOTHING_NS).min(1.0);
                self.spread += a * ((e_now - s).abs() - self.spread);
                s + a * (e_now - s)
            }
            None => e_now,
        };
        self.smoothed = Some((e, stamp_ns));
        if let Some((e_stalled, _)) = self.stalled {
            if (e_now - e_stalled).abs() > STALL_RELEASE * e_stalled {
                *self = StallWatch::default();
            } else {
                return Some(false);
            }
        }
        if !commands_motion(held) || e < STALL_FLOOR_SPREADS * self.spread {
            self.best = None;
            return None;
        }
        match self.best {
            Some((best, _)) if e < best * (1.0 - STALL_MIN_DECREASE) => self.best = Some((e, stamp_ns)),
            Some((_, since)) if stamp_ns.saturating_sub(since) > stall_time_ns => {
                self.stalled = Some((e_now, stamp_ns));
                return Some(true);
            }
            Some(_) => {}
            None => self.best = Some((e, stamp_ns)),
        }
        None
    }
}
