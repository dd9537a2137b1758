//! Learning and refuting the target's structure: βᵢ of every off-plane point from the
//! frames with parallax (the essential matrix, its motion chosen by cheirality and refined,
//! the points triangulated), averaged over frames, and dropped when it stops fitting.

use super::*;

/// What the controller learns about a non-planar target: βᵢ of every off-plane point (see
/// the module notes), as a weighted mean over the frames that taught it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Structure {
    pub(super) sum: [f64; MAX_POINTS],
    pub(super) weight: [f64; MAX_POINTS],
    /// Off-plane points whose β has been observed.
    pub(super) known: u64,
    /// Frames learned from.
    pub(super) frames: u32,
    /// Weighted sum of π's normal n* in the desired frame, as triangulated.
    pub(super) normal_sum: Vector3<f64>,
    /// Consecutive frames the learned model left more than the tolerance unexplained.
    pub(super) strikes: u32,
    /// Times a learned structure was refuted by later frames and dropped.
    pub(super) refutations: u32,
}

/// Frames the structure is learned from; the first frames of a run, far from the goal,
/// carry the most parallax and dominate the weighted mean anyway, and each costs a
/// multi-start refinement (tens of µs).
pub const LEARNING_FRAMES: u32 = 25;

/// A learned structure whose model leaves more than [`REFUTE_FRACTION`] of the tolerance
/// (`min_parallax_px`) on this many frames in a row is refuted: dropped and learned anew.
pub const REFUTE_AFTER: u32 = 3;

/// See [`REFUTE_AFTER`]. A true structure leaves the noise (~0.2 px RMS at 0.2 px); 0.6,
/// 0.75 and 1 were tried on the tests' family at 0.2 px (6, 6 and 9 of 500 wrong).
pub const REFUTE_FRACTION: f64 = 0.75;

/// ... and more than this fraction of what one homography leaves: a model that explains
/// the points far better than one homography is kept (a coarse Â never fits exactly).
pub const RELATIVE_REFUTE: f64 = 0.2;

/// A frame teaches the structure only when its best motion leaves a Sampson RMS below this
/// fraction of the tolerance ...
pub(super) const ACCEPT_FRACTION: f64 = 0.5;

/// ... or below this fraction of the all-points homography's RMS. The trade measured on
/// the tests (0.2 px family: wrong structures of 500; Table I under bad calibration: 3D
/// and 2D L(s,Ẑ) success of 64): 0.10 → 7, 0.19/0.59; 0.15 → 8, 0.20/0.66; 0.25 → 11,
/// 0.28/0.72 (before the self-checks 0.31/0.75; 2½D 0.39 throughout).
pub(super) const RELATIVE_ACCEPT: f64 = 0.25;

/// With nothing learned, a frame whose all-points RMS exceeds this many times
/// `min_parallax_px` is refused (one homography would be far off); below, it is used.
pub(super) const REFUSE_PARALLAX_FACTOR: f64 = 4.0;

impl Structure {
    /// Nothing learned yet.
    pub const UNKNOWN: Self = Self {
        sum: [0.0; MAX_POINTS],
        weight: [0.0; MAX_POINTS],
        known: 0,
        frames: 0,
        normal_sum: Vector3::new(0.0, 0.0, 0.0),
        strikes: 0,
        refutations: 0,
    };

    /// Times a learned structure was refuted by later frames and relearned.
    pub fn refutations(&self) -> u32 {
        self.refutations
    }

    /// π's normal n* in the desired frame, as learned (it tells the decomposition's two
    /// solutions apart).
    pub fn normal_star(&self) -> Option<Vector3<f64>> {
        (self.known != 0)
            .then(|| self.normal_sum.try_normalize(1e-300))
            .flatten()
    }

    /// Whether any β is known.
    pub fn known(&self) -> bool {
        self.known != 0
    }

    /// Whether more frames are wanted.
    pub fn learning(&self) -> bool {
        self.frames < LEARNING_FRAMES
    }

    /// βᵢ, if learned.
    pub fn beta(&self, i: usize) -> Option<f64> {
        selects(self.known, i).then(|| self.sum[i] / self.weight[i])
    }

    pub(super) fn learn(&mut self, beta: &[f64; MAX_POINTS], normal_star: &Vector3<f64>, mask: u64, weight: f64) {
        if !(weight > 0.0 && weight.is_finite()) {
            return;
        }
        self.normal_sum += weight * normal_star;
        for i in Bits(mask) {
            self.sum[i] += weight * beta[i];
            self.weight[i] += weight;
        }
        self.known |= mask;
        self.frames += 1;
    }
}

/// Two motions differ when their rotations differ by more than this, or their translation
/// directions by more than this angle, rad (1°).
pub(super) const DISTINCT_RAD: f64 = 0.017_453_292_519_943_295;

/// A distinct motion within 2× the best one's Sampson RMS plus this fraction of the
/// tolerance makes a frame ambiguous.
pub(super) const AMBIGUOUS: f64 = 0.05;

/// β of every point of `usable` from one frame with parallax (see the module notes), in
/// normalized coordinates through Â. `None` when the epipolar geometry is degenerate, the
/// points do not all lie in front of both views, the best motion leaves a Sampson RMS
/// above `tolerance_px`, or a distinct motion explains the points about as well.
pub(super) fn observe_structure(
    desired: &PointSet,
    current: &PointSet,
    usable: u64,
    plane: [usize; 3],
    camera: &Intrinsics,
    all_points: &HomographyFit,
    tolerance_px: f64,
) -> Option<([f64; MAX_POINTS], Vector3<f64>)> {
    if usable.count_ones() < 8 {
        return None;
    }
    // Normalized homogeneous points (eq. 4), once: the refinement evaluates them many times.
    let views = Views::new(desired, current, usable, camera);
    let idx = usable & mask_of_len(current.len);
    let fit = Fit {
        n_usable: usable.count_ones() as usize,
        focal_px: camera.fx.abs(),
        all_points_rms_px: all_points.rms_px,
        tolerance_px,
    };
    // The usual starts first; only a frame they fail on pays for the wide ones.
    let (r, t) = [false, true].into_iter().find_map(|wide| {
        let (starts, count) = motion_starts(desired, current, usable, camera, all_points, wide);
        best_motion(&views, &starts[..count], idx, &fit)
    })?;
    structure_from(&views, &r, &t, idx, plane)
}

/// A camera motion (R, t) of x = R x* + t, ‖t‖ = 1.
type Motion = (Matrix3<f64>, Vector3<f64>);

/// What a motion is judged against.
#[derive(Clone, Copy)]
struct Fit {
    /// The frame's usable points.
    n_usable: usize,
    /// f (Â's fx), for the Sampson distances in pixels.
    focal_px: f64,
    /// The all-points homography's RMS transfer residual, px.
    all_points_rms_px: f64,
    /// The noise floor, px.
    tolerance_px: f64,
}

/// Depths (Z*, Z) of point i under the motion (R, t): Z m = Z* R m* + t, least squares.
fn depths(views: &Views, r: &Matrix3<f64>, t: &Vector3<f64>, i: usize) -> Option<(f64, f64)> {
    let (mc, ms) = (views.current[i], r * views.desired[i]);
    let (a11, a12, a22) = (ms.dot(&ms), -ms.dot(&mc), mc.dot(&mc));
    let (b1, b2) = (ms.dot(t), -mc.dot(t));
    let det = a11 * a22 - a12 * a12;
    (det.abs() > 1e-15 * a11 * a22).then(|| {
        let zs = -(a22 * b1 - a12 * b2) / det;
        let z = -(a11 * b2 - a12 * b1) / det;
        (zs, z)
    })
}

/// The points of `idx` that (R, t) puts in front of both views.
fn in_front(views: &Views, r: &Matrix3<f64>, t: &Vector3<f64>, idx: u64) -> usize {
    Bits(idx)
        .filter(|&i| depths(views, r, t, i).is_some_and(|(zs, z)| zs > 0.0 && z > 0.0))
        .count()
}

/// The most starts [`motion_starts`] gives: E's four, and each of the homography's (at most
/// four) rotations with its own translation and, when `wide`, the six axis directions.
const MAX_STARTS: usize = 4 + 4 * 7;

/// Starts for the motion: the essential matrix's four (R, t), and the decompositions of the
/// all-points homography (a nearly planar target makes the linear E poor and that H good).
/// `wide` adds, to each of the homography's rotations, a translation along each camera axis:
/// with little parallax and some noise (a few px of parallax at 0.2 px), the linear E is
/// poor, and from H's own translation the refinement stops in a local minimum at about a
/// third of one homography's residual. On the Table I path at 3–6 px of parallax and
/// 0.2 px, 11 of 30 frames taught without them, 30 of 30 with (tests/tests/nonplanar.rs).
fn motion_starts(
    desired: &PointSet,
    current: &PointSet,
    usable: u64,
    camera: &Intrinsics,
    all_points: &HomographyFit,
    wide: bool,
) -> ([Motion; MAX_STARTS], usize) {
    let a = camera.matrix();
    let mut starts = [(Matrix3::identity(), Vector3::z()); MAX_STARTS];
    let mut count = 0;
    if let Ok(NormalizedFundamental { f, td, tc }) = fundamental(desired, current, usable) {
        // E = Âᵀ F Â, F in pixels; E = [t]× R for x = R x* + t (mᵀ E m* = 0), so
        // R ∈ {U W Vᵀ, U Wᵀ Vᵀ} and t = ±u₃ (H&Z Result 9.19).
        let e = a.transpose() * tc.transpose() * f * td * a;
        let svd = SVD::new(e, true, true);
        if let (Some(mut u), Some(mut v_t)) = (svd.u, svd.v_t) {
            if u.determinant() < 0.0 {
                u = -u;
            }
            if v_t.determinant() < 0.0 {
                v_t = -v_t;
            }
            let w = Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
            let t0: Vector3<f64> = u.column(2).into_owned();
            for r in [u * w * v_t, u * w.transpose() * v_t] {
                for t in [t0, -t0] {
                    starts[count] = (r, t);
                    count += 1;
                }
            }
        }
    }
    let h = camera.inverse_matrix() * all_points.g * a;
    if let Ok(c) = crate::core::decomposition::candidates(&h) {
        for sol in &c.solutions[..c.count] {
            if let Some(t) = sol.t_over_d.try_normalize(1e-12) {
                starts[count] = (sol.r, t);
                count += 1;
            }
            if wide {
                for axis in [Vector3::x(), Vector3::y(), Vector3::z()] {
                    for t in [axis, -axis] {
                        starts[count] = (sol.r, t);
                        count += 1;
                    }
                }
            }
        }
    }
    (starts, count)
}

/// The motion that explains the points best on the Sampson error: every start that puts
/// most points in front refined a little, then the best one to convergence (the multi-start
/// is what costs; measured by the bench `control_step/nonplanar_learning`). `None` when it
/// leaves a point behind a view, explains the points no better than the noise or one
/// homography allows, or when a distinct motion explains them about as well (the frame then
/// cannot tell them apart and teaches nothing).
fn best_motion(views: &Views, starts: &[Motion], idx: u64, fit: &Fit) -> Option<Motion> {
    let Fit {
        n_usable,
        focal_px,
        all_points_rms_px,
        tolerance_px,
    } = *fit;
    let mut refined = [(f64::INFINITY, Matrix3::identity(), Vector3::z()); MAX_STARTS];
    let mut n_refined = 0;
    for &(r0, t0) in starts {
        if 2 * in_front(views, &r0, &t0, idx) < n_usable {
            continue;
        }
        let (r, t, cost) = refine_motion(views, r0, t0, 3);
        refined[n_refined] = (cost, r, t);
        n_refined += 1;
    }
    let refined = &mut refined[..n_refined];
    refined.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
    let &(_, r, t) = refined.first()?;
    let (r, t, cost) = refine_motion(views, r, t, 12);
    if in_front(views, &r, &t, idx) < n_usable {
        return None;
    }
    // Sampson distances are in normalized coordinates: × f for pixels.
    let rms_px = |cost: f64| (cost / n_usable as f64).sqrt() * focal_px;
    let best_px = rms_px(cost);
    // No motion explains the points to within the noise, nor far better than one
    // homography does: a local minimum (a miscalibrated Â leaves a residual of its own, so
    // the second bound keeps the learner working under coarse calibration).
    if !(best_px <= ACCEPT_FRACTION * tolerance_px || best_px <= RELATIVE_ACCEPT * all_points_rms_px) {
        return None;
    }
    let distinct = |r2: &Matrix3<f64>, t2: &Vector3<f64>| {
        let angle = crate::core::rotation::theta_u(&(r.transpose() * r2)).norm();
        angle > DISTINCT_RAD || t.dot(t2) < DISTINCT_RAD.cos()
    };
    if let Some(&(_, r2, t2)) = refined.iter().find(|c| distinct(&c.1, &c.2)) {
        let (r2, t2, cost2) = refine_motion(views, r2, t2, 12);
        if distinct(&r2, &t2)
            && in_front(views, &r2, &t2, idx) == n_usable
            && rms_px(cost2) <= 2.0 * best_px + AMBIGUOUS * tolerance_px
        {
            return None;
        }
    }
    Some((r, t))
}

/// π through the three plane points, triangulated in the desired view (‖t‖ = 1), and βᵢ of
/// every other point of `idx`.
fn structure_from(
    views: &Views,
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    idx: u64,
    plane: [usize; 3],
) -> Option<([f64; MAX_POINTS], Vector3<f64>)> {
    let x_star = |i: usize| depths(views, r, t, i).map(|(zs, _)| views.desired[i] * zs);
    let (x0, x1, x2) = (x_star(plane[0])?, x_star(plane[1])?, x_star(plane[2])?);
    let mut n = (x1 - x0).cross(&(x2 - x0)).try_normalize(1e-300)?;
    let mut d = n.dot(&x0);
    if d < 0.0 {
        n = -n;
        d = -d;
    }
    if !(d > 1e-12) {
        return None;
    }
    let mut beta = [0.0; MAX_POINTS];
    for i in Bits(idx) {
        if !plane.contains(&i) {
            let x = x_star(i)?;
            beta[i] = (d - n.dot(&x)) / x.z;
        }
    }
    beta.iter().all(|b| b.is_finite()).then_some((beta, n))
}

#[cfg(test)]
pub(super) mod tests {
    use super::super::fundamental::tests::{motion, point_star, two_views};
    use super::*;
    use nalgebra::Isometry3;

    /// π through points 0, 1, 2 in the desired frame (n*, d* with d* > 0) and the truth
    /// βᵢ = (d* − n*ᵀx*ᵢ)/Z*ᵢ of every point, from the scene's own 3D points.
    pub(in crate::core::virtual_plane) fn true_structure(n: usize) -> (Vector3<f64>, f64, [f64; MAX_POINTS]) {
        let (x0, x1, x2) = (point_star(0), point_star(1), point_star(2));
        let mut normal = (x1 - x0).cross(&(x2 - x0)).normalize();
        if normal.dot(&x0.coords) < 0.0 {
            normal = -normal;
        }
        let d = normal.dot(&x0.coords);
        let mut beta = [0.0; MAX_POINTS];
        for (i, b) in beta.iter_mut().enumerate().take(n) {
            let x = point_star(i);
            *b = (d - normal.dot(&x.coords)) / x.z;
        }
        (normal, d, beta)
    }

    #[test]
    fn one_exact_frame_with_parallax_gives_the_true_plane_and_every_beta() {
        let (d, c, camera) = two_views(12, motion());
        let all = estimate(&d, &c, &HomographyOptions::default()).unwrap();
        assert!(all.rms_px > 1.0, "the scene needs parallax: {}", all.rms_px);
        let (beta, normal) = observe_structure(&d, &c, d.valid, [0, 1, 2], &camera, &all, 0.5).unwrap();
        let (true_normal, _, true_beta) = true_structure(12);
        assert!((normal - true_normal).norm() < 1e-6, "{normal:?} vs {true_normal:?}");
        for i in 0..12 {
            assert!(
                (beta[i] - true_beta[i]).abs() < 1e-6,
                "β{i}: {} vs {}",
                beta[i],
                true_beta[i]
            );
        }
        assert!(true_beta[3..12].iter().all(|b| b.abs() > 1e-3), "points off π");
    }

    #[test]
    fn a_frame_without_translation_teaches_nothing() {
        let pure_rotation = Isometry3::new(Vector3::zeros(), Vector3::new(0.05, -0.12, 0.2));
        let (d, c, camera) = two_views(12, pure_rotation);
        let all = estimate(&d, &c, &HomographyOptions::default()).unwrap();
        assert!(observe_structure(&d, &c, d.valid, [0, 1, 2], &camera, &all, 0.5).is_none());
    }

    #[test]
    fn fewer_than_eight_points_teach_nothing() {
        let (d, c, camera) = two_views(12, motion());
        let all = estimate(&d, &c, &HomographyOptions::default()).unwrap();
        assert!(observe_structure(&d, &c, 0b111_1111, [0, 1, 2], &camera, &all, 0.5).is_none());
    }
}
