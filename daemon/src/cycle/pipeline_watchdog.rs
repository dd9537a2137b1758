//! The pipeline's watchdog (a part of [`Pipeline`]): the stall and divergence checks on
//! each fresh ‖e‖, and the screw before limits: held while fresh, ramped to zero after the
//! frame timeout, a second driver, a stall or a divergence, the ramp never rising again.

use super::Pipeline;
use crate::core::Screw;
use crate::cycle::safety::{limit_acceleration, ramp_factor};
use crate::cycle::status::{Reason, StatusCode};

impl Pipeline {
    /// The stall check (safety.stall_time_ns) on a fresh ‖e‖ measured at `stamp_ns`.
    pub(super) fn watch_for_stall(&mut self, stamp_ns: u64) {
        let Some(stall_time) = self.limits.stall_time_ns else {
            return;
        };
        if let Some(newly) = self.stall.observe(self.e_norm, stamp_ns, &self.held, stall_time) {
            if newly {
                self.ramp = None; // the stop ramp starts from what is being sent now
            }
            self.count_reason(Reason::Stalled);
            self.frame_status = StatusCode::Stalled;
        }
    }

    /// The divergence watchdog (safety.divergence) on a fresh ‖e‖ measured at `stamp_ns`.
    pub(super) fn watch_for_divergence(&mut self, stamp_ns: u64) {
        let Some(rule) = self.limits.divergence else {
            return;
        };
        if self
            .diverge
            .observe(self.e_norm, stamp_ns, &self.held, rule, self.tolerance)
        {
            self.ramp = None; // the stop ramp starts from what is being sent now
        }
        if self.diverge.diverged_since().is_some() {
            self.count_reason(Reason::Diverged);
        }
    }

    /// The screw before limits: held while fresh, ramped to zero after the frame timeout or
    /// once a second driver, a stall or a divergence was declared.
    pub(super) fn watchdog(&mut self, now_ns: u64) -> (Screw, StatusCode) {
        if let Some(since) = self.second_driver_since {
            let k = ramp_factor(now_ns.saturating_sub(since), self.limits.stop_time_ns);
            return (self.ramped(k), StatusCode::SecondDriver);
        }
        let Some(t) = self.last_valid_stamp_ns else {
            return (Screw::zeros(), StatusCode::Stale);
        };
        if let Some(since) = self.diverge.diverged_since() {
            let k = ramp_factor(now_ns.saturating_sub(since), self.limits.stop_time_ns);
            return (self.ramped(k), StatusCode::Diverged);
        }
        if let Some(since) = self.stall.stalled_since() {
            let k = ramp_factor(now_ns.saturating_sub(since), self.limits.stop_time_ns);
            return (self.ramped(k), StatusCode::Stalled);
        }
        let age = now_ns.saturating_sub(t);
        if age <= self.limits.frame_timeout_ns {
            self.ramp = None;
            let screw = self.compensate(now_ns).unwrap_or(self.held);
            return (screw, self.frame_status);
        }
        let k = ramp_factor(age - self.limits.frame_timeout_ns, self.limits.stop_time_ns);
        let ramped = self.ramped(k);
        (self.land_while_blind(now_ns, ramped), StatusCode::Stale)
    }

    /// The ramp's screw at factor `k`: the screw sent when the ramp began, scaled by the
    /// smallest factor seen since. The factor follows the limits in force, so a reload
    /// (a longer stop time, a shorter timeout) changes it; taking the smallest means no
    /// reload speeds up a stopping arm. Only a fresh frame ends the ramp.
    fn ramped(&mut self, k: f64) -> Screw {
        let from = self.last_sent;
        let ramp = self.ramp.get_or_insert(Ramp { from, k });
        ramp.k = ramp.k.min(k);
        ramp.from * ramp.k
    }

    /// Seconds since the last command was sent (one period before the first): the interval
    /// the acceleration limits apply over.
    pub(super) fn since_last_sent(&self, now_ns: u64) -> f64 {
        self.last_sent_ns.map_or(self.period_ns, |t| now_ns.saturating_sub(t)) as f64 * 1e-9
    }

    /// The stop ramp, slowed where the goal is near: the held frame brought to now by the
    /// camera's motion since (when compensation covers it) gives the law's screw from there,
    /// and each part of the ramp (translation, rotation) is slowed to that screw's speed
    /// where it is lower. A ramp that starts near the goal then lands on it instead of
    /// coasting past (it covers half the held speed times the stop time, blind). It is never
    /// faster than the plain ramp, so it ends within the stop time, and it is slowed within
    /// the acceleration limits where the plain ramp allows.
    fn land_while_blind(&mut self, now_ns: u64, ramped: Screw) -> Screw {
        let Some(law) = self.compensate(now_ns) else {
            return ramped;
        };
        let slowed = slower_parts(&ramped, &law);
        let (limited, _) = limit_acceleration(&slowed, &self.last_sent, self.since_last_sent(now_ns), &self.limits);
        slower_parts(&limited, &ramped)
    }
}

/// A stop ramp: the screw it started from and the smallest factor applied yet.
#[derive(Debug, Clone, Copy)]
pub(super) struct Ramp {
    from: Screw,
    k: f64,
}

/// `v` with its translation and its rotation each scaled down to the speed of `than`'s where
/// that is lower.
fn slower_parts(v: &Screw, than: &Screw) -> Screw {
    let mut out = *v;
    for i in [0, 3] {
        let (own, other) = (v.fixed_rows::<3>(i).norm(), than.fixed_rows::<3>(i).norm());
        if other < own {
            out.fixed_rows_mut::<3>(i).scale_mut(other / own);
        }
    }
    out
}
