//! The divergence watchdog (DESIGN.md, "Safety"): a loop that drives ‖e‖ up instead of
//! down (a wrong sign, a hand-eye typed in degrees or inverted) is stopped well before the
//! arm reaches a joint limit. The stall check cannot see it: it judges only a lack of
//! decrease, and only above the measurement's noise, which a fast trend swamps.

use crate::core::Screw;
use crate::cycle::stall::commands_motion;

/// A loop that overshoots its goal passes near zero, so its best ‖e‖ is no scale for what
/// follows: ‖e‖ must also rise by this share of the episode's first ‖e‖. A loop going the
/// wrong way rises from its first ‖e‖ and passes both bounds.
const FLOOR_SHARE_OF_FIRST: f64 = 0.25;
/// And by at least this much (‖e‖ is dimensionless: 16 px at f = 800 px, or 1.1°): an
/// episode begins after every stale gap, so on a loaded host one begins near the goal, where
/// a quarter of its first ‖e‖ is a pixel or two and the braking arm's last approach rose
/// past it (the installed cell beside two busy processes, latched as diverged at the goal).
/// A loop going the wrong way from near the goal is stopped within this.
const MIN_RISE: f64 = 0.02;
/// Time constant of the ‖e‖ smoothing the watchdog judges, ns: one outlier frame (a low ‖e‖
/// from a mismatched point) neither sets the best nor trips it.
const SMOOTHING_NS: f64 = 100e6;

/// The watchdog's state over one episode of control (from the first fresh frame after a
/// start, a reload or a stale stream).
#[derive(Debug, Clone, Copy, Default)]
pub struct DivergeWatch {
    /// The smoothed ‖e‖ and the stamp of its last frame.
    smoothed: Option<(f64, u64)>,
    /// The first ‖e‖ of the episode.
    first: Option<f64>,
    /// The smallest ‖e‖ of the episode.
    best: Option<f64>,
    /// Since when every frame's ‖e‖ has been above the bound.
    above_since: Option<u64>,
    /// When the divergence was declared (latched).
    diverged: Option<u64>,
}

impl DivergeWatch {
    /// When the divergence was declared, while it holds.
    pub fn diverged_since(&self) -> Option<u64> {
        self.diverged
    }

    /// A new episode: what was best before (another scene, a moved target) is not compared
    /// with what comes. A declared divergence stays.
    pub fn new_episode(&mut self) {
        self.smoothed = None;
        self.first = None;
        self.best = None;
        self.above_since = None;
    }

    /// Takes a fresh ‖e‖ (`e`, measured at `stamp_ns`) while `held` is commanded; `true`
    /// when this frame declares the divergence. `rise` and `time_ns` are the configured
    /// share and time; `floor` is an ‖e‖ too small to judge (the convergence tolerance).
    pub fn observe(
        &mut self,
        e_now: f64,
        stamp_ns: u64,
        held: &Screw,
        (rise, time_ns): (f64, u64),
        floor: f64,
    ) -> bool {
        if self.diverged.is_some() || !e_now.is_finite() {
            return false;
        }
        let e = match self.smoothed {
            Some((s, t)) => s + (stamp_ns.saturating_sub(t) as f64 / SMOOTHING_NS).min(1.0) * (e_now - s),
            None => e_now,
        };
        self.smoothed = Some((e, stamp_ns));
        let first = *self.first.get_or_insert(e);
        let best = *self.best.get_or_insert(e);
        self.best = Some(best.min(e));
        let bound = best * (1.0 + rise) + floor.max(FLOOR_SHARE_OF_FIRST * first).max(MIN_RISE);
        // Every frame above the bound, with motion commanded, for the whole time: one noisy
        // frame neither trips nor (falling back under) hides a trend for long.
        if e > bound && commands_motion(held) {
            let since = *self.above_since.get_or_insert(stamp_ns);
            if stamp_ns.saturating_sub(since) >= time_ns {
                self.diverged = Some(stamp_ns);
                return true;
            }
        } else {
            self.above_since = None;
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    const RULE: (f64, u64) = (0.25, 200 * MS);

    fn moving() -> Screw {
        Screw::new(0.05, 0.0, 0.0, 0.0, 0.0, 0.1)
    }

    /// ‖e‖ growing 30 %/s from 0.2 at 30 frames/s: it passes 0.3 (1.25 × best plus a quarter
    /// of the first) after ln(1.5)/0.3 = 1.35 s, and is declared 200 ms later, plus the
    /// smoothing's lag (at most its 100 ms time constant) and a frame.
    #[test]
    fn a_rising_error_is_declared_after_the_time_above_the_bound() {
        let mut w = DivergeWatch::default();
        let mut declared = None;
        for k in 0..150u64 {
            let t = k * 33 * MS;
            let e = 0.2 * (0.3 * t as f64 * 1e-9).exp();
            if w.observe(e, t, &moving(), RULE, 1e-4) {
                declared = Some(t);
                break;
            }
        }
        let crossing = (1.5f64.ln() / 0.3 * 1e9) as u64;
        let t = declared.expect("declared");
        assert!(
            t >= crossing + 200 * MS && t <= crossing + 300 * MS + 2 * 33 * MS,
            "{t} vs {crossing}"
        );
        assert_eq!(w.diverged_since(), Some(t));
        // Latched: a falling error does not release it, only a new watch does.
        assert!(!w.observe(0.01, t + 33 * MS, &moving(), RULE, 1e-4));
        w.new_episode();
        assert_eq!(w.diverged_since(), Some(t));
    }

    /// An underdamped loop: ‖e‖ passes near zero at each crossing of the goal and rises again
    /// on the far side, by less each time.
    #[test]
    fn an_overshooting_loop_is_not_declared() {
        let mut w = DivergeWatch::default();
        for k in 0..300u64 {
            let t = k as f64 * 0.033;
            let e = 0.2 * (-1.5 * t).exp() * (2.0 * t).cos().abs() + 1e-4; // 10 % overshoot
            assert!(!w.observe(e, k * 33 * MS, &moving(), RULE, 1e-4), "frame {k}, ‖e‖ {e}");
        }
    }

    /// An episode that begins near the goal (after a stale gap): a rise of a few pixels as
    /// the arm lands is not a divergence; a wrong-way rise is, once past [`MIN_RISE`].
    #[test]
    fn an_episode_begun_near_the_goal_declares_only_a_rise_beyond_the_least_one() {
        let run = |peak: f64| {
            let mut w = DivergeWatch::default();
            (0..60u64).any(|k| {
                let e = if k < 5 { 0.005 } else { peak }; // 4 px, then the peak for 1.8 s
                w.observe(e, k * 33 * MS, &moving(), RULE, 1e-4)
            })
        };
        assert!(!run(0.015), "12 px after 4 px, landing");
        assert!(run(0.005 * 1.25 + MIN_RISE + 0.005), "past the least rise");
    }

    #[test]
    fn a_converging_or_noisy_error_or_no_motion_is_never_declared() {
        let mut w = DivergeWatch::default();
        // Converging with ±20 % noise on every frame, then at the noise floor near zero.
        for k in 0..3000u64 {
            let t = k * 33 * MS;
            let noise = if k % 2 == 0 { 1.2 } else { 0.8 };
            let e = (0.2 * (-0.5 * t as f64 * 1e-9).exp()).max(2e-5) * noise;
            assert!(!w.observe(e, t, &moving(), RULE, 1e-4), "frame {k}");
        }
        // Rising, but nothing commanded (the target moved while servod holds zero).
        let mut w = DivergeWatch::default();
        for k in 0..100u64 {
            assert!(!w.observe(0.1 * (1.0 + k as f64), k * 33 * MS, &Screw::zeros(), RULE, 1e-4));
        }
        // One outlier frame with a tiny ‖e‖ (a mismatched point) among frames at 0.2, at
        // 1 kHz: it does not become the best that the steady error is then judged against.
        let mut w = DivergeWatch::default();
        for k in 0..2000u64 {
            let e = if k == 500 { 0.005 } else { 0.2 };
            assert!(!w.observe(e, k * MS, &moving(), RULE, 1e-4), "frame {k}");
        }
    }
}
