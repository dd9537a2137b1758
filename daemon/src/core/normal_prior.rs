//! The standing of the n* that constrains a planar fit over the run: the noise pooled
//! from the unconstrained fits, and the CUSUM of the evidence against the n* in use.

use super::fixed_normal::NormalInformation;

/// The standing of the n* that constrains a planar fit (configured, or learned over the run):
/// whether it constrains it, how well it is known, and the evidence against it.
///
/// Each frame compares the fit with n* fixed (6 dof) against the unconstrained one (8): with
/// the right n* their cost difference over the noise variance is χ²(2), of mean 2. A steady
/// frame (step.rs) has no unconstrained fit; while the evidence stands at one frame's
/// allowance or more it takes the score test instead ([`score`]), of the same law. The
/// noise variance is the unconstrained fits' residual pooled over the run's frames (a
/// tracker's noise is a property of the tracker; one frame's 2N − 8 degrees of freedom make
/// too noisy an estimate), with a floor of [`NOISE_FLOOR_PX`] so that exact data cannot
/// refute a prior by rounding, and evidence counts only once [`PRIOR_MIN_DOF`] are pooled.
/// The evidence is a one-sided CUSUM of the statistic (capped at [`PRIOR_STATISTIC_CAP`])
/// less [`PRIOR_DRIFT`]; past [`PRIOR_REFUTED_AT`] the prior is refuted for the rest of the run
/// (until a reset) and the unconstrained fit is used. A refuted *learned* n* is forgotten
/// and learned again from the frames that follow.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct NormalPrior {
    /// The last step used the fit with n* fixed.
    pub in_use: bool,
    /// The CUSUM of the evidence against the n* in use.
    pub evidence: f64,
    /// The configured n* stopped fitting: no longer used.
    pub refuted: bool,
    /// n* is being learned (no configured one, or it was refuted); with `in_use`, the
    /// learned n* constrains the fit.
    pub learning: bool,
    /// The learned n*'s 1-σ angular uncertainty, radians (infinite until known; 0 for a
    /// configured n*, which is taken as exact until refuted).
    pub sigma_rad: f64,
    /// Frames the learned n* was learned from.
    pub learned_frames: u32,
    /// Learned n* refuted and learned again.
    pub relearned: u32,
    /// Σ of the unconstrained fits' costs (px²) and of their degrees of freedom.
    pooled: (f64, f64),
}

/// A learned n* refuted this many times is not learned again in the run: the target is not
/// a plane for this camera model (with a coarse Â the homography is not Euclidean, and the
/// 6-dof model leaves a real excess), and the unconstrained fit is used.
pub const RELEARN_AT_MOST: u32 = 3;

/// Per-frame allowance of the CUSUM: above the χ²(2) mean of 2.
pub const PRIOR_DRIFT: f64 = 3.0;
/// The CUSUM level that refutes the prior.
pub const PRIOR_REFUTED_AT: f64 = 20.0;
/// Degrees of freedom of the pooled noise estimate before any evidence counts (four frames
/// of eight points).
pub const PRIOR_MIN_DOF: f64 = 32.0;
/// The most one frame can add to the evidence: no single frame refutes a prior.
pub const PRIOR_STATISTIC_CAP: f64 = 15.0;
/// The least noise standard deviation assumed, px.
pub const NOISE_FLOOR_PX: f64 = 0.05;

impl NormalPrior {
    /// Pools one unconstrained fit's RMS (px) over `n` points into the noise estimate.
    pub(super) fn observe_noise(&mut self, unconstrained_rms_px: f64, n: u32) {
        let n = n as f64;
        let cost = unconstrained_rms_px * unconstrained_rms_px * n;
        if cost.is_finite() && n > 4.0 {
            self.pooled.0 += cost;
            self.pooled.1 += 2.0 * n - 8.0;
        }
    }

    /// The tracker's noise variance (px²), once enough has been pooled.
    pub fn noise_variance(&self) -> Option<f64> {
        (self.pooled.1 >= PRIOR_MIN_DOF).then(|| (self.pooled.0 / self.pooled.1).max(NOISE_FLOOR_PX * NOISE_FLOOR_PX))
    }

    /// Adds one frame's evidence: the constrained fit's cost (px²) against the
    /// unconstrained fit's RMS (px) over `n` points. Returns whether it is now refuted.
    pub(super) fn judge(&mut self, constrained_cost_px2: f64, unconstrained_rms_px: f64, n: u32) -> bool {
        let unconstrained_cost = unconstrained_rms_px * unconstrained_rms_px * n as f64;
        self.add_evidence(constrained_cost_px2 - unconstrained_cost)
    }

    /// Adds a steady frame's evidence (step.rs) from what it says of n* ([`score`]) when that
    /// is within the CUSUM's allowance (the evidence then falls or holds); returns false,
    /// adding nothing, when it is not: the frame is then fitted in full, and the likelihood
    /// ratio judges it. The score's tail is a little heavier than the likelihood ratio's,
    /// and it judged a wrong n* less sharply: taking it for every frame it is at hand, a
    /// configured n* 10° off was refuted in 80 of tests/tests/fixed_normal.rs's 200 paths
    /// (84 with the likelihood ratio), 82 with the frames past the allowance fitted in full.
    /// A frame that says nothing of n* (no parallax) adds nothing.
    pub(super) fn weigh_steady(&mut self, information: &NormalInformation) -> bool {
        let Some(excess) = score(information) else {
            return true;
        };
        let within = self.noise_variance().is_some_and(|v| excess <= PRIOR_DRIFT * v);
        if within {
            self.add_evidence(excess);
        }
        within
    }

    /// The CUSUM's step for a frame whose fit with n* fixed costs `excess_px2` more than
    /// with n* free. Returns whether the n* is now refuted.
    fn add_evidence(&mut self, excess_px2: f64) -> bool {
        let Some(variance) = self.noise_variance() else {
            return false; // too little seen yet to know the noise
        };
        let statistic = (excess_px2 / variance).clamp(0.0, PRIOR_STATISTIC_CAP);
        if statistic.is_finite() {
            self.evidence = (self.evidence + statistic - PRIOR_DRIFT).max(0.0);
        }
        self.evidence > PRIOR_REFUTED_AT
    }
}

/// What freeing n* would take off a fit's cost (px²), from what the frame says of n*
/// (`FixedNormal::fit_informed`): gᵀ Λ⁻¹ g, the Gauss–Newton decrease of the joint
/// 8-parameter step over n*'s part. This is the score (Lagrange multiplier) test of the fixed
/// n*; with (R, t_{d*}, n*) spanning the homographies it is, to first order, the cost
/// difference the full fit measures against the 8-dof fit, and like it χ²(2) times the noise
/// variance for the right n*, whatever coordinates α of n* the information is in. None
/// unless Λ is positive definite (no parallax: the frame says nothing of n*).
pub(super) fn score(information: &NormalInformation) -> Option<f64> {
    let (lambda, g) = information;
    let (a, b, d) = (lambda[(0, 0)], 0.5 * (lambda[(0, 1)] + lambda[(1, 0)]), lambda[(1, 1)]);
    let det = a * d - b * b;
    if !(a > 0.0 && det > 0.0) {
        return None;
    }
    // gᵀ Λ⁻¹ g with Λ⁻¹ by cofactors.
    let excess = (d * g.x * g.x - 2.0 * b * g.x * g.y + a * g.y * g.y) / det;
    excess.is_finite().then_some(excess.max(0.0))
}

/// This frame's n* constraint of a planar fit (see `Controller::normal_constraint`).
pub(super) struct NormalConstraint {
    /// The configured n*, unless refuted.
    pub(super) configured: Option<nalgebra::Vector3<f64>>,
    /// n* is learned over the run.
    pub(super) learning: bool,
    /// ... and from this frame (the learner takes one frame in four once it knows n* well:
    /// normal_learner.rs).
    pub(super) learn_now: bool,
    /// The learned n*, once known well enough to constrain the fit.
    pub(super) learned: Option<nalgebra::Vector3<f64>>,
    /// The n* the fit holds fixed: the configured one, else the learned one.
    pub(super) fixed: Option<nalgebra::Vector3<f64>>,
    /// The tracker's pooled noise variance, px², once known.
    pub(super) variance: Option<f64>,
}
