//! n* learned over a run, for a planar target whose configuration gives no normal.
//!
//! n* is a constant of the run (DESIGN.md, "What a run knows"), but one frame pins it down
//! only as well as that frame's parallax allows: the homography's n* is t_{d*} n*ᵀ's other
//! factor, so its noise grows like 1/‖t_{d*}‖. The learner fuses the frames with their
//! uncertainty: a recursive Gauss–Newton (an information filter) on two coordinates α of
//! n* = normalize(n₀ + B α), where each frame's R and t_{d*} are eliminated and only what
//! the frame says about n* is kept ([`FixedNormal::normal_information`]). With Λ the sum of
//! the frames' information and g a new frame's gradient, the update is
//! α ← α + (Λ + Λ_k)⁻¹ g_k, Λ ← Λ + Λ_k; the covariance of α is σ² Λ⁻¹ for the tracker's
//! noise variance σ². Frames with almost no displacement say nothing and are not used.
//!
//! Everything is on fixed-size stack storage.

use nalgebra::{Matrix2, Matrix3, Matrix3x2, Vector2, Vector3};

use super::fixed_normal::{FixedNormal, FixedNormalFit, NormalInformation, FIXED_NORMAL_ITERATIONS};

/// Frames whose ‖t/d*‖ is below this teach nothing (and are never learned from): 1.5 cm at
/// d* = 0.5 m, where one frame's n* is still tens of degrees uncertain.
pub const MIN_PARALLAX: f64 = 0.03;

/// The learned n* constrains the fit once its 1-σ angular uncertainty is below this. In the
/// study along paths (tests/tests/learned_normal.rs, 0.5 and 1 px), 1° left half the
/// frames of a 1 px path unconstrained; from 2° on, the whole-path gain over the one-frame
/// estimate grows little (3° and 5° within 0.01 of each other), and 3° constrains a 1 px
/// path from its fourth frame.
pub const USE_BELOW_RAD: f64 = 3.0 * std::f64::consts::PI / 180.0;

/// n* = normalize(n₀ + B α), B an orthonormal basis of n₀'s tangent plane.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Chart {
    n0: Vector3<f64>,
    basis: Matrix3x2<f64>,
}

impl Chart {
    fn at(n0: Vector3<f64>) -> Self {
        Self {
            n0,
            basis: tangent_basis(&n0),
        }
    }

    fn normal(&self, alpha: &Vector2<f64>) -> Vector3<f64> {
        (self.n0 + self.basis * alpha).normalize()
    }

    /// ∂n*/∂α = (I − n nᵀ) B / ‖n₀ + B α‖.
    fn jacobian(&self, alpha: &Vector2<f64>) -> Matrix3x2<f64> {
        let v = self.n0 + self.basis * alpha;
        let len = v.norm();
        let n = v / len;
        (nalgebra::Matrix3::identity() - n * n.transpose()) * self.basis / len
    }
}

/// An orthonormal basis of a unit n's tangent plane.
pub(super) fn tangent_basis(n: &Vector3<f64>) -> Matrix3x2<f64> {
    // Any vector not along n gives the first tangent direction.
    let other = if n.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    let b1 = n.cross(&other).normalize();
    Matrix3x2::from_columns(&[b1, n.cross(&b1)])
}

/// The run's n* as learned so far.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct NormalLearner {
    chart: Option<Chart>,
    alpha: Vector2<f64>,
    /// Σ of the frames' information on α (px⁻²; divide by σ² for the inverse covariance).
    information: Matrix2<f64>,
    /// Frames learned from.
    pub frames: u32,
    /// Frames offered since the start (see [`Self::takes_frame`]).
    offered: u32,
}

impl NormalLearner {
    /// The current estimate, once a frame with enough parallax has been seen.
    pub fn estimate(&self) -> Option<Vector3<f64>> {
        self.chart.map(|c| c.normal(&self.alpha))
    }

    /// The 1-σ angular uncertainty of the estimate for a noise variance (px²): the larger
    /// principal standard deviation of α (radians near the chart's origin); infinite while
    /// nothing is known.
    pub fn sigma_rad(&self, noise_variance_px2: f64) -> f64 {
        let (a, b, d) = (
            self.information[(0, 0)],
            self.information[(0, 1)],
            self.information[(1, 1)],
        );
        // The smaller eigenvalue of the symmetric 2×2 information.
        let smallest = 0.5 * (a + d) - (0.25 * (a - d) * (a - d) + b * b).sqrt();
        if self.chart.is_none() || !(smallest > 0.0) {
            return f64::INFINITY;
        }
        (noise_variance_px2 / smallest).sqrt()
    }

    /// Whether to learn from this frame (called once a frame): every frame until
    /// [`SPARSE_AFTER`] are learned, then one in [`SPARSE_STRIDE`].
    pub fn takes_frame(&mut self) -> bool {
        self.offered = self.offered.wrapping_add(1);
        self.frames < SPARSE_AFTER || self.offered.is_multiple_of(SPARSE_STRIDE)
    }

    /// ∂n*/∂α at the current estimate, once a chart is started.
    pub fn tangent(&self) -> Option<Matrix3x2<f64>> {
        self.chart.map(|c| c.jacobian(&self.alpha))
    }

    /// Starts the chart at a frame's own n* (from its decomposition) when nothing is known.
    /// `t_over_d` is that frame's translation: a near-zero one is refused.
    pub fn start_at(&mut self, n_star: &Vector3<f64>, t_over_d: &Vector3<f64>) {
        if self.chart.is_none() && t_over_d.norm() >= MIN_PARALLAX && n_star.iter().all(|v| v.is_finite()) {
            *self = Self {
                chart: Some(Chart::at(n_star.normalize())),
                ..Self::default()
            };
        }
    }

    /// Learns from one frame: `problem` is the frame's fit with n* fixed (its `n_star` is
    /// replaced by the learner's), seeded from (r0, t0); `first` is that fit at
    /// [`Self::estimate`] if the caller has it, and `informed` what the frame says of n*
    /// there, at [`Self::tangent`] ([`FixedNormal::fit_informed`]). The update is iterated (Gauss–Newton on
    /// what is known plus the frame, re-fitting R and t_{d*} at each new n*) while it moves
    /// n* by more than [`ITERATE_ABOVE_RAD`]: the first frames move it most, and a single
    /// linearized step there would leave a bias that later frames only average down. A
    /// frame with too little parallax, or whose information is not usable, changes nothing.
    /// Returns whether the frame was learned from.
    pub fn learn(
        &mut self,
        problem: &FixedNormal<'_>,
        r0: &Matrix3<f64>,
        t0: &Vector3<f64>,
        first: Option<FixedNormalFit>,
        mut informed: Option<NormalInformation>,
    ) -> bool {
        let Some(chart) = self.chart else {
            return false;
        };
        let (before, known) = (self.alpha, self.information);
        let (mut alpha, mut learned) = (before, None);
        let mut fit = first;
        for _ in 0..LEARN_ITERATIONS {
            let at = FixedNormal {
                n_star: chart.normal(&alpha),
                ..*problem
            };
            let Some(f) = fit.take().or_else(|| at.fit(r0, t0, FIXED_NORMAL_ITERATIONS)) else {
                break;
            };
            if f.t_over_d.norm() < MIN_PARALLAX {
                break;
            }
            let frame = informed
                .take()
                .or_else(|| at.normal_information(&f, &chart.jacobian(&alpha)));
            let Some((lambda_k, g_k)) = frame else {
                break;
            };
            // Minimizes ½(α − α₀)ᵀ Λ (α − α₀) + the frame's cost, linearized at α.
            let information = known + lambda_k;
            let Some(step) = information
                .cholesky()
                .map(|c| c.solve(&(g_k - known * (alpha - before))))
            else {
                break;
            };
            if !step.iter().all(|v| v.is_finite()) {
                break;
            }
            alpha += step;
            learned = Some(information);
            if step.norm() < ITERATE_ABOVE_RAD {
                break;
            }
        }
        match learned {
            Some(information) => {
                (self.alpha, self.information) = (alpha, information);
                self.frames += 1;
                true
            }
            None => false,
        }
    }
}

/// See [`NormalLearner::learn`]: a step that moves n* by less than this (0.05°) ends the
/// iteration.
pub const ITERATE_ABOVE_RAD: f64 = 0.05 * std::f64::consts::PI / 180.0;
/// The most Gauss–Newton iterations on one frame.
pub const LEARN_ITERATIONS: u32 = 4;

/// Once this many frames are learned from, the learner takes one frame in
/// [`SPARSE_STRIDE`]. By then one more frame lowers n*'s variance by 1/256, and n*'s own
/// share of a frame's screw error (about three quarters of the one-frame estimate's
/// squared error) is below 0.3 % of it: learning on from every frame would cost 0.1–0.2 µs a
/// frame for nothing measurable (tests/tests/learned_normal.rs, the long run). 10 s of a
/// 25 Hz camera.
pub const SPARSE_AFTER: u32 = 256;
/// See [`SPARSE_AFTER`].
pub const SPARSE_STRIDE: u32 = 4;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::camera::Intrinsics;
    use crate::core::points::PointSet;
    use nalgebra::{Matrix3, Rotation3};

    const K: Intrinsics = Intrinsics {
        fx: 700.0,
        fy: 700.0,
        skew: 0.0,
        cx: 320.0,
        cy: 240.0,
    };

    /// Eight points of a plane tilted from the desired view, seen after a motion (r, t).
    fn views(n_star: &Vector3<f64>, r: &Matrix3<f64>, t: &Vector3<f64>) -> (PointSet, PointSet) {
        let d_star = 0.5;
        let (mut des, mut cur) = (PointSet::default(), PointSet::default());
        for k in 0..8 {
            let a = std::f64::consts::TAU * k as f64 / 8.0;
            let (x, y) = (0.1 * a.cos(), 0.1 * a.sin());
            let z = (d_star - n_star.x * x - n_star.y * y) / n_star.z;
            let xs = Vector3::new(x, y, z);
            des.xy[k] = K.normalize(K.project(&xs));
            cur.xy[k] = K.project(&(r * xs + t * d_star));
        }
        (des.len, des.valid, cur.len, cur.valid) = (8, 0xff, 8, 0xff);
        (des, cur)
    }

    /// Frame k of a family of motions, all of them with parallax.
    fn motion(k: usize) -> (Matrix3<f64>, Vector3<f64>) {
        let a = k as f64;
        let r = Rotation3::from_scaled_axis(Vector3::new(0.2 * a.cos(), -0.1, 0.15 * a.sin())).into_inner();
        (r, Vector3::new(0.12 * a.sin(), -0.05, 0.1 * a.cos()))
    }

    /// Learns from the exact views of a motion (r, t) of a plane of normal `n`.
    fn learn_from(learner: &mut NormalLearner, n: &Vector3<f64>, r: &Matrix3<f64>, t: &Vector3<f64>) -> bool {
        let (des, cur) = views(n, r, t);
        let p = FixedNormal {
            camera: &K,
            desired: &des,
            current_px: &cur,
            mask: 0xff,
            n_star: learner.estimate().unwrap(),
        };
        let fit = p.fit(r, t, 10).unwrap();
        learner.learn(&p, r, t, Some(fit), None)
    }

    fn learn_exact(learner: &mut NormalLearner, n_true: &Vector3<f64>, k: usize) -> bool {
        let (r, t) = motion(k);
        learn_from(learner, n_true, &r, &t)
    }

    #[test]
    fn from_a_normal_two_degrees_off_exact_frames_lead_to_the_true_one() {
        let n_true = Vector3::new(0.15, -0.2, 1.0).normalize();
        let start = Rotation3::from_scaled_axis(Vector3::new(0.03, 0.02, 0.0)) * n_true;
        let mut learner = NormalLearner::default();
        learner.start_at(&start, &motion(0).1);
        let before = start.angle(&n_true);
        // One frame, iterated: exact data give the true n* at once.
        assert!(learn_exact(&mut learner, &n_true, 0));
        let after_one = learner.estimate().unwrap().angle(&n_true);
        assert!(after_one < 1e-3 * before, "{after_one} from {before}");
        // More frames average out what the first step's linearization left.
        for k in 1..40 {
            assert!(learn_exact(&mut learner, &n_true, k));
        }
        let after = learner.estimate().unwrap().angle(&n_true);
        assert!(
            after < 0.02 * before,
            "{after} after 40 frames, {after_one} after one, {before} before"
        );
    }

    #[test]
    fn a_frame_without_parallax_is_not_learned_from_and_nothing_known_is_infinitely_uncertain() {
        let n = Vector3::z();
        let mut learner = NormalLearner::default();
        assert_eq!(learner.sigma_rad(0.25), f64::INFINITY);
        learner.start_at(&n, &Vector3::new(0.0, 0.0, 0.01));
        assert!(learner.estimate().is_none());
        learner.start_at(&n, &Vector3::new(0.0, 0.05, 0.0));
        assert!(learner.estimate().is_some() && learner.sigma_rad(0.25) == f64::INFINITY);
        let r = Matrix3::identity();
        let still = Vector3::new(0.001, 0.0, 0.0);
        let (des, cur) = views(&n, &r, &still);
        let p = FixedNormal {
            camera: &K,
            desired: &des,
            current_px: &cur,
            mask: 0xff,
            n_star: n,
        };
        let fit = p.fit(&r, &still, 5).unwrap();
        assert!(!learner.learn(&p, &r, &still, Some(fit), None) && learner.frames == 0);
    }

    #[test]
    fn uncertainty_falls_as_frames_with_parallax_accumulate() {
        let n = Vector3::new(0.1, 0.1, 1.0).normalize();
        let mut learner = NormalLearner::default();
        learner.start_at(&n, &Vector3::new(0.1, 0.0, 0.0));
        let mut sigmas = vec![];
        for k in 0..4 {
            let a = k as f64;
            let r = Rotation3::from_scaled_axis(Vector3::new(0.1 * a.cos(), 0.1 * a.sin(), 0.05)).into_inner();
            let t = Vector3::new(0.1 * a.sin(), 0.1 * a.cos(), 0.05);
            assert!(learn_from(&mut learner, &n, &r, &t));
            sigmas.push(learner.sigma_rad(0.25));
        }
        assert!(sigmas.windows(2).all(|w| w[1] < w[0]), "{sigmas:?}");
        // Four frames of 10 % parallax at 0.5 px: about a degree.
        assert!(sigmas[3] < 3f64.to_radians(), "{sigmas:?}");
    }

    #[test]
    fn every_frame_is_taken_until_n_star_is_known_well_then_one_in_four() {
        let mut learner = NormalLearner::default();
        assert!((0..100).all(|_| learner.takes_frame()));
        learner.frames = SPARSE_AFTER;
        let taken = (0..400).filter(|_| learner.takes_frame()).count();
        assert_eq!(taken as u32, 400 / SPARSE_STRIDE);
    }
}
