//! The first motion's check of the model the law drives with, above all the hand-eye
//! transform: once servod moves the camera from rest, the task error e (eq. 19) must start
//! to fall. The closed loop ė = −λ L L̂⁻¹ e is locally stable where L L̂⁻¹ is positive
//! (the paper's stability condition, §IV): then eᵀė < 0, whatever the calibration errors
//! within it. A camera that moves against the prediction (a transform inverted, a rotation
//! typed in degrees) makes e's first change point away from the goal: the cosine between
//! that change and −e is negative. The check declares it once e has changed by a tenth of
//! itself (well above the noise), long before the divergence watchdog's rise.

use nalgebra::Vector6;

/// The share of ‖e₀‖ the error must have changed by before the check judges.
const SHARE: f64 = 0.1;
/// The least change judged (‖Δe‖, the task's units): well above a tracker's noise.
const FLOOR: f64 = 2e-3;
/// The least ‖e₀‖ checked: nearer the goal a wrong turn is small, and the divergence
/// watchdog sees it.
const MIN_E0: f64 = 2e-2;
/// Commanded motion this long without a change to judge: the stall check's business, ns.
const WINDOW_NS: u64 = 3_000_000_000;

#[derive(Debug, Clone, Copy, PartialEq)]
enum State {
    /// At rest, or not yet moving from rest in this episode.
    Waiting,
    /// Moving since `since`, from e₀ with this reference point.
    Watching {
        e0: Vector6<f64>,
        reference: usize,
        since: u64,
    },
    /// This episode's first motion went the right way (or could not be judged).
    Passed,
}

/// The check's state between frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FirstMotion {
    state: State,
    /// When the first motion went the wrong way, and the cosine it had (latched).
    failed: Option<(u64, f64)>,
}

impl Default for FirstMotion {
    fn default() -> Self {
        Self {
            state: State::Waiting,
            failed: None,
        }
    }
}

impl FirstMotion {
    /// A fresh frame's e (reference point `reference`, captured at `stamp_ns`), while
    /// motion is (`moving`) or is not commanded. `true` when it declares the wrong way now.
    pub fn observe(&mut self, e: &Vector6<f64>, reference: usize, stamp_ns: u64, moving: bool) -> bool {
        if self.failed.is_some() {
            return false;
        }
        match self.state {
            State::Waiting if moving => {
                self.state = if e.norm() >= MIN_E0 {
                    State::Watching {
                        e0: *e,
                        reference,
                        since: stamp_ns,
                    }
                } else {
                    State::Passed
                };
                false
            }
            State::Watching {
                e0,
                reference: r,
                since,
            } => {
                let change = e - e0;
                if !moving || r != reference || stamp_ns.saturating_sub(since) > WINDOW_NS {
                    // A motion that ended unjudged (a stall, a stale stream) leaves the
                    // rest to the other checks; another reference point's e is another
                    // vector; a slow start is the stall check's.
                    self.state = State::Passed;
                    return false;
                }
                if change.norm() < FLOOR.max(SHARE * e0.norm()) {
                    return false;
                }
                let cos = -change.dot(&e0) / (change.norm() * e0.norm());
                if cos < 0.0 {
                    self.failed = Some((stamp_ns, cos));
                    true
                } else {
                    self.state = State::Passed;
                    false
                }
            }
            _ => false,
        }
    }

    /// Since when, and with which cosine, the first motion went the wrong way (latched
    /// until [`Self::reset`]).
    pub fn failed(&self) -> Option<(u64, f64)> {
        self.failed
    }

    /// A new episode (a stream back after a gap): its first motion is checked again; a
    /// declared failure stays.
    pub fn new_episode(&mut self) {
        self.state = State::Waiting;
    }

    /// A person's decision (a reload): everything starts again.
    pub fn reset(&mut self) {
        *self = Self::default();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    fn e(x: f64, y: f64, rz: f64) -> Vector6<f64> {
        Vector6::new(x, y, 0.0, 0.0, 0.0, rz)
    }

    #[test]
    fn an_error_that_falls_passes_and_one_that_turns_away_is_declared() {
        let mut c = FirstMotion::default();
        assert!(!c.observe(&e(0.2, 0.1, 0.3), 0, 0, false), "at rest: nothing judged");
        assert!(!c.observe(&e(0.2, 0.1, 0.3), 0, S / 10, true));
        // 5 % of the way: too little to judge.
        assert!(!c.observe(&e(0.19, 0.095, 0.285), 0, S / 5, true));
        // A tenth of the way, towards the goal: passes.
        assert!(!c.observe(&e(0.17, 0.09, 0.25), 0, S / 4, true));
        assert_eq!(c.failed(), None);
        // The same start, the error turned by 120° about the goal in (x, rz): declared,
        // with the cosine of that turn.
        let mut c = FirstMotion::default();
        c.observe(&e(0.3, 0.0, 0.0), 0, 0, true);
        let (cos, sin) = (120f64.to_radians().cos(), 120f64.to_radians().sin());
        // Δ of 0.05, at 120° from −e₀ = (−1, 0, …) towards rz.
        let d = 0.05 * Vector6::new(-cos, 0.0, 0.0, 0.0, 0.0, sin);
        assert!(c.observe(&(e(0.3, 0.0, 0.0) + d), 0, S / 5, true));
        let (_, got) = c.failed().unwrap();
        assert!((got - cos).abs() < 1e-12, "{got}");
        // Latched through a new episode; a reset releases it.
        c.new_episode();
        assert!(c.failed().is_some());
        c.reset();
        assert_eq!(c.failed(), None);
    }

    #[test]
    fn near_the_goal_a_slow_start_or_a_switched_reference_is_not_judged() {
        let mut c = FirstMotion::default();
        c.observe(&e(0.01, 0.0, 0.0), 0, 0, true);
        assert!(!c.observe(&e(0.02, 0.0, 0.0), 0, S, true), "below MIN_E0 at the start");
        let mut c = FirstMotion::default();
        c.observe(&e(0.3, 0.0, 0.0), 0, 0, true);
        assert!(!c.observe(&e(0.3, 0.0, 0.0), 0, 4 * S, true));
        assert!(!c.observe(&e(0.4, 0.0, 0.0), 0, 5 * S, true), "after the window");
        let mut c = FirstMotion::default();
        c.observe(&e(0.3, 0.0, 0.0), 0, 0, true);
        assert!(!c.observe(&e(0.4, 0.0, 0.0), 1, S, true), "another reference point");
        let mut c = FirstMotion::default();
        c.observe(&e(0.3, 0.0, 0.0), 0, 0, true);
        assert!(!c.observe(&e(0.3, 0.0, 0.0), 0, S / 2, false));
        assert!(!c.observe(&e(0.4, 0.0, 0.0), 0, S, true), "the motion ended unjudged");
        assert_eq!(c.failed(), None);
    }
}
