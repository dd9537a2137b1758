//! The homography of a virtual plane π through three chosen points of a non-planar target
//! (paper Section IV-A: "at least 8 points ... 3 to define π and 5 not belonging to π").
//!
//! The parallax of a point relative to π is a property of the target and the desired view
//! only. With x = R x* + t and π: n*ᵀx* = d*, every point satisfies
//! Z m = Z* H m* + t (d* − n*ᵀx*)/d*, i.e. in pixels p ∝ G p* + βᵢ τ with
//! βᵢ = (d* − n*ᵀx*ᵢ)/Z*ᵢ (0 on π) and τ = A t/d*. So once the βᵢ are known, G and τ follow *linearly* from all the points, and the
//! estimate stays well posed as t → 0 (τ → 0: one homography for all points, π's), where
//! epipolar geometry degenerates. servod learns β while servoing, from the frames with
//! ample parallax: the essential matrix of all points (normalized 8-point algorithm on F,
//! Hartley & Zisserman Alg. 11.1, then E = ÂᵀFÂ projected on the essential manifold,
//! §9.6), its decomposition chosen by cheirality, and the points triangulated in the
//! desired view, which give π (through the three points) and every βᵢ. The β of successive
//! frames are averaged with the squared parallax as weight.
//!
//! The calibrated route (Â is needed by eq. 5 anyway) rather than the projective
//! construction of H&Z Alg. 13.1: docs/design.md says why.
//!
//! Before anything is learned and without parallax, the homography fitted to all points is
//! used (exact when t = 0).

use nalgebra::{Matrix3, SMatrix, SVector, Vector2, Vector3, SVD};

use super::camera::Intrinsics;
use super::homography::{estimate, HomographyError, HomographyFit, HomographyOptions};
use super::points::{PointSet, MAX_POINTS};

/// How the virtual plane's homography was obtained.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaneFit {
    /// G of π, pixels to pixels (p ∝ G p* for points of π).
    pub g: Matrix3<f64>,
    /// Whether one homography for all points was used (nothing learned, little parallax).
    pub low_parallax: bool,
    /// Whether this frame taught the structure.
    pub learned: bool,
    /// RMS transfer error of the all-points homography, px (the parallax measure).
    pub parallax_rms_px: f64,
    /// RMS transfer residual of the model used, px.
    pub residual_px: f64,
    /// Whether this frame refuted the structure learned before (it was dropped).
    pub refuted: bool,
}

/// Why no plane homography could be estimated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PlaneError {
    /// Fewer than 8 valid points (with parallax), or a plane point is missing.
    #[error("a non-planar target needs 8 valid points including the 3 plane points")]
    TooFewPoints,
    /// F or the plane's homography is singular (points in a degenerate configuration).
    #[error("degenerate configuration for the epipolar geometry")]
    Degenerate,
}

impl From<HomographyError> for PlaneError {
    fn from(e: HomographyError) -> Self {
        match e {
            HomographyError::TooFewPoints => PlaneError::TooFewPoints,
            HomographyError::Degenerate => PlaneError::Degenerate,
        }
    }
}

/// Hartley normalization of the valid points of `set` selected by `mask`.
fn normalization(set: &PointSet, mask: u64) -> Option<Matrix3<f64>> {
    let n = mask.count_ones() as f64;
    let idx = (0..set.len).filter(|&i| (mask >> i) & 1 == 1);
    let c = idx.clone().fold(Vector2::zeros(), |a, i| a + set.xy[i]) / n;
    let ms = idx.map(|i| (set.xy[i] - c).norm_squared()).sum::<f64>() / n;
    (ms > 1e-24 && ms.is_finite()).then(|| {
        let s = (2.0 / ms).sqrt();
        Matrix3::new(s, 0.0, -s * c.x, 0.0, s, -s * c.y, 0.0, 0.0, 1.0)
    })
}

/// F̂, Td, Tc.
type Normalized = (Matrix3<f64>, Matrix3<f64>, Matrix3<f64>);

/// The normalized 8-point algorithm over `mask`: F̂ with (Tc p)ᵀ F̂ (Td p*) = 0, rank 2,
/// in Hartley-normalized coordinates, returned with Td and Tc.
fn fundamental(desired: &PointSet, current: &PointSet, mask: u64) -> Result<Normalized, PlaneError> {
    let td = normalization(desired, mask).ok_or(PlaneError::Degenerate)?;
    let tc = normalization(current, mask).ok_or(PlaneError::Degenerate)?;
    // The N×9 design matrix, zero-padded to 64 rows on the stack; its right
    // singular vector of the smallest singular value is F (SVD, not AᵀA: squaring the
    // condition number cost about two digits here: worst 5e-9 instead of 1.3e-11 over
    // 1000 random scenes, for 7.4 instead of 12 µs at 12 points).
    let mut a = SMatrix::<f64, 64, 9>::zeros();
    for (r, i) in (0..current.len).filter(|&i| (mask >> i) & 1 == 1).enumerate() {
        let p = td * desired.homogeneous(i);
        let q = tc * current.homogeneous(i);
        let row = [q.x * p.x, q.x * p.y, q.x, q.y * p.x, q.y * p.y, q.y, p.x, p.y, 1.0];
        for (c, v) in row.iter().enumerate() {
            a[(r, c)] = *v;
        }
    }
    if !a.iter().all(|v| v.is_finite()) {
        return Err(PlaneError::Degenerate);
    }
    let svd = SVD::new(a, false, true);
    let v_t = svd.v_t.ok_or(PlaneError::Degenerate)?;
    let sv = svd.singular_values;
    let mut order: [usize; 9] = std::array::from_fn(|i| i);
    order.sort_by(|&x, &y| sv[x].total_cmp(&sv[y]));
    let (lo, second) = (sv[order[0]], sv[order[1]]);
    // A unique null vector needs a gap to the next singular value (else: degenerate configuration).
    if !(second > 1e-8 * sv[order[8]] && lo < 0.5 * second) {
        return Err(PlaneError::Degenerate);
    }
    let f = v_t.row(order[0]);
    let fn_ = Matrix3::new(f[0], f[1], f[2], f[3], f[4], f[5], f[6], f[7], f[8]);
    // Rank 2 by zeroing the smallest singular value.
    let svd = SVD::new(fn_, true, true);
    let (u, v_t) = (
        svd.u.ok_or(PlaneError::Degenerate)?,
        svd.v_t.ok_or(PlaneError::Degenerate)?,
    );
    let mut s = svd.singular_values;
    let imin = s.imin();
    s[imin] = 0.0;
    let f2 = u * Matrix3::from_diagonal(&s) * v_t;
    Ok((f2, td, tc))
}

type V11 = SVector<f64, 11>;

/// What the controller learns about a non-planar target: βᵢ of every off-plane point (see
/// the module notes), as a weighted mean over the frames that taught it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Structure {
    sum: [f64; MAX_POINTS],
    weight: [f64; MAX_POINTS],
    /// Off-plane points whose β has been observed.
    known: u64,
    /// Frames learned from.
    frames: u32,
    /// Weighted sum of π's normal n* in the desired frame, as triangulated.
    normal_sum: Vector3<f64>,
    /// Consecutive frames the learned model left more than the tolerance unexplained.
    strikes: u32,
    /// Times a learned structure was refuted by later frames and dropped.
    refutations: u32,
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
const ACCEPT_FRACTION: f64 = 0.5;

/// ... or below this fraction of the all-points homography's RMS. The trade measured on
/// the tests (0.2 px family: wrong structures of 500; Table I under bad calibration: 3D
/// and 2D L(s,Ẑ) success of 64): 0.10 → 7, 0.19/0.59; 0.15 → 8, 0.20/0.66; 0.25 → 11,
/// 0.28/0.72 (before the self-checks 0.31/0.75; 2½D 0.39 throughout).
const RELATIVE_ACCEPT: f64 = 0.25;

/// With nothing learned, a frame whose all-points RMS exceeds this many times
/// `min_parallax_px` is refused (one homography would be far off); below, it is used.
const REFUSE_PARALLAX_FACTOR: f64 = 4.0;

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
        ((self.known >> i) & 1 == 1).then(|| self.sum[i] / self.weight[i])
    }

    fn learn(&mut self, beta: &[f64; MAX_POINTS], normal_star: &Vector3<f64>, mask: u64, weight: f64) {
        if !(weight > 0.0 && weight.is_finite()) {
            return;
        }
        self.normal_sum += weight * normal_star;
        for i in (0..MAX_POINTS).filter(|&i| (mask >> i) & 1 == 1) {
            self.sum[i] += weight * beta[i];
            self.weight[i] += weight;
        }
        self.known |= mask;
        self.frames += 1;
    }
}

/// Two motions differ when their rotations differ by more than this, or their translation
/// directions by more than this angle, rad (1°).
const DISTINCT_RAD: f64 = 0.017_453_292_519_943_295;

/// A distinct motion within 2× the best one's Sampson RMS plus this fraction of the
/// tolerance makes a frame ambiguous.
const AMBIGUOUS: f64 = 0.05;

/// β of every point of `usable` from one frame with parallax (see the module notes), in
/// normalized coordinates through Â. `None` when the epipolar geometry is degenerate, the
/// points do not all lie in front of both views, the best motion leaves a Sampson RMS
/// above `tolerance_px`, or a distinct motion explains the points about as well.
fn observe_structure(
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
    let a = camera.matrix();
    // Normalized homogeneous points (eq. 4), once: the refinement evaluates them many times.
    let views = Views::new(desired, current, usable, camera);
    let idx = || (0..current.len).filter(|&i| (usable >> i) & 1 == 1);
    // Depths (Z*, Z) of point i: Z m = Z* R m* + t, least squares.
    let depths = |r: &Matrix3<f64>, t: &Vector3<f64>, i: usize| -> Option<(f64, f64)> {
        let (mc, ms) = (views.current[i], r * views.desired[i]);
        let (a11, a12, a22) = (ms.dot(&ms), -ms.dot(&mc), mc.dot(&mc));
        let (b1, b2) = (ms.dot(t), -mc.dot(t));
        let det = a11 * a22 - a12 * a12;
        (det.abs() > 1e-15 * a11 * a22).then(|| {
            let zs = -(a22 * b1 - a12 * b2) / det;
            let z = -(a11 * b2 - a12 * b1) / det;
            (zs, z)
        })
    };
    // Starts: the essential matrix's four (R, t), and the decompositions of the all-points
    // homography (a nearly planar target makes the linear E poor and that H good). Each is
    // refined on the Sampson error; the best that puts every point in front of both views wins.
    let mut starts = [(Matrix3::identity(), Vector3::z()); 8];
    let mut count = 0;
    if let Ok((f, td, tc)) = fundamental(desired, current, usable) {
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
    if let Ok(c) = super::decomposition::candidates(&h) {
        for sol in &c.solutions[..c.count] {
            if let Some(t) = sol.t_over_d.try_normalize(1e-12) {
                starts[count] = (sol.r, t);
                count += 1;
            }
        }
    }
    // A few iterations from every start that puts most points in front, then the best
    // one to convergence (the multi-start is what costs; measured by the bench
    // `control_step/nonplanar_learning`).
    let in_front = |r: &Matrix3<f64>, t: &Vector3<f64>| {
        idx()
            .filter(|&i| depths(r, t, i).is_some_and(|(zs, z)| zs > 0.0 && z > 0.0))
            .count()
    };
    let n_usable = usable.count_ones() as usize;
    // Every start that puts all points in front, refined a little; then the best one to
    // convergence, and the best *other* motion too: when a distinct motion explains the
    // points about as well, the frame cannot tell them apart and teaches nothing.
    let mut refined = [(f64::INFINITY, Matrix3::identity(), Vector3::z()); 8];
    let mut n_refined = 0;
    for &(r0, t0) in &starts[..count] {
        if 2 * in_front(&r0, &t0) < n_usable {
            continue;
        }
        let (r, t, cost) = refine_motion(&views, r0, t0, 3);
        refined[n_refined] = (cost, r, t);
        n_refined += 1;
    }
    let refined = &mut refined[..n_refined];
    refined.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
    let &(_, r, t) = refined.first()?;
    let (r, t, cost) = refine_motion(&views, r, t, 12);
    if in_front(&r, &t) < n_usable {
        return None;
    }
    // Sampson distances are in normalized coordinates: × f for pixels.
    let rms_px = |cost: f64| (cost / n_usable as f64).sqrt() * camera.fx.abs();
    let best_px = rms_px(cost);
    // No motion explains the points to within the noise, nor far better than one
    // homography does: a local minimum (a miscalibrated Â leaves a residual of its own, so
    // the second bound keeps the learner working under coarse calibration).
    if !(best_px <= ACCEPT_FRACTION * tolerance_px || best_px <= RELATIVE_ACCEPT * all_points.rms_px) {
        return None;
    }
    let distinct = |r2: &Matrix3<f64>, t2: &Vector3<f64>| {
        let angle = super::rotation::theta_u(&(r.transpose() * r2)).norm();
        angle > DISTINCT_RAD || t.dot(t2) < DISTINCT_RAD.cos()
    };
    if let Some(&(_, r2, t2)) = refined.iter().find(|c| distinct(&c.1, &c.2)) {
        let (r2, t2, cost2) = refine_motion(&views, r2, t2, 12);
        if distinct(&r2, &t2)
            && in_front(&r2, &t2) == n_usable
            && rms_px(cost2) <= 2.0 * best_px + AMBIGUOUS * tolerance_px
        {
            return None;
        }
    }
    // π through the three plane points, triangulated in the desired view (‖t‖ = 1).
    let x_star = |i: usize| depths(&r, &t, i).map(|(zs, _)| views.desired[i] * zs);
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
    for i in idx() {
        if !plane.contains(&i) {
            let x = x_star(i)?;
            beta[i] = (d - n.dot(&x)) / x.z;
        }
    }
    beta.iter().all(|b| b.is_finite()).then_some((beta, n))
}

/// The normalized homogeneous points m = Â⁻¹p of both views, for the points of `usable`.
struct Views {
    desired: [Vector3<f64>; MAX_POINTS],
    current: [Vector3<f64>; MAX_POINTS],
    usable: u64,
}

impl Views {
    fn new(desired: &PointSet, current: &PointSet, usable: u64, camera: &Intrinsics) -> Self {
        let m = |set: &PointSet, i: usize| {
            let n = camera.normalize(set.xy[i]);
            Vector3::new(n.x, n.y, 1.0)
        };
        let mut v = Views {
            desired: [Vector3::z(); MAX_POINTS],
            current: [Vector3::z(); MAX_POINTS],
            usable,
        };
        for i in (0..current.len.min(desired.len)).filter(|&i| (usable >> i) & 1 == 1) {
            (v.desired[i], v.current[i]) = (m(desired, i), m(current, i));
        }
        v
    }

    /// Sampson distance of every point of `usable` to the epipolar geometry of
    /// x = R x* + t (E = [t]× R), and their sum of squares.
    fn sampson(&self, r: &Matrix3<f64>, t: &Vector3<f64>) -> ([f64; MAX_POINTS], f64) {
        let e = Matrix3::new(0.0, -t.z, t.y, t.z, 0.0, -t.x, -t.y, t.x, 0.0) * r;
        let mut out = [0.0; MAX_POINTS];
        let mut cost = 0.0;
        for i in (0..MAX_POINTS).filter(|&i| (self.usable >> i) & 1 == 1) {
            let (mc, ms) = (self.current[i], self.desired[i]);
            let (l, lt) = (e * ms, e.transpose() * mc);
            let (num, d) = (mc.dot(&l), l.x * l.x + l.y * l.y + lt.x * lt.x + lt.y * lt.y);
            out[i] = num / d.max(1e-300).sqrt();
            // A point on the epipole has no Sampson distance: it does not count.
            if d > 1e-300 {
                cost += num * num / d;
            }
        }
        (out, cost)
    }
}

/// Levenberg–Marquardt on the Sampson error over the five degrees of freedom of (R, t/‖t‖):
/// R ← exp([δω]×) R, t ← normalize(t + δ₁b₁ + δ₂b₂) for a basis (b₁, b₂) of t's tangent
/// plane. Derivatives by forward differences (five parameters: cheap, and no hand-derived
/// Jacobian to get wrong). Returns the refined motion and its cost.
fn refine_motion(
    views: &Views,
    r0: Matrix3<f64>,
    t0: Vector3<f64>,
    iterations: u32,
) -> (Matrix3<f64>, Vector3<f64>, f64) {
    let apply = |r: &Matrix3<f64>, t: &Vector3<f64>, d: &[f64; 5]| {
        let rot = nalgebra::Rotation3::from_scaled_axis(Vector3::new(d[0], d[1], d[2]));
        let b1 = t
            .cross(&if t.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() })
            .normalize();
        let b2 = t.cross(&b1);
        (rot.matrix() * r, (t + b1 * d[3] + b2 * d[4]).normalize())
    };
    let (mut r, mut t) = (r0, t0.normalize());
    let mut cost = views.sampson(&r, &t).1;
    let mut mu = 1e-3;
    let h = 1e-8;
    for _ in 0..iterations {
        let (res, _) = views.sampson(&r, &t);
        let mut jac = [[0.0; 5]; MAX_POINTS];
        for k in 0..5 {
            let mut d = [0.0; 5];
            d[k] = h;
            let (rp, tp) = apply(&r, &t, &d);
            let (a, _) = views.sampson(&rp, &tp);
            for i in 0..MAX_POINTS {
                jac[i][k] = (a[i] - res[i]) / h;
            }
        }
        let mut jtj = nalgebra::Matrix5::<f64>::zeros();
        let mut jtr = nalgebra::Vector5::<f64>::zeros();
        for i in (0..MAX_POINTS).filter(|&i| (views.usable >> i) & 1 == 1) {
            let j = nalgebra::Vector5::from_row_slice(&jac[i]);
            jtj += j * j.transpose();
            jtr += j * res[i];
        }
        let mut improved = false;
        for _ in 0..6 {
            let mut a = jtj;
            for k in 0..5 {
                a[(k, k)] += mu * (1.0 + jtj[(k, k)]);
            }
            let Some(step) = a.cholesky().map(|c| -c.solve(&jtr)) else {
                mu *= 10.0;
                continue;
            };
            let (r2, t2) = apply(&r, &t, &[step[0], step[1], step[2], step[3], step[4]]);
            let c2 = views.sampson(&r2, &t2).1;
            if c2 < cost {
                let done = cost - c2 < 1e-12 * cost;
                (r, t, cost) = (r2, t2, c2);
                mu = (mu / 4.0).max(1e-12);
                improved = !done;
                break;
            }
            mu *= 8.0;
        }
        if !improved {
            break;
        }
    }
    (r, t, cost)
}

/// π's homography from the learned structure: p ∝ G p* + βᵢ τ, linear in (G, τ) with
/// g₃₃ = 1, solved by least squares on the cross-product equations in Hartley-normalized
/// coordinates over the plane points and the learned off-plane points of `usable`.
/// Returns G in pixels and the RMS transfer residual in pixels.
fn plane_from_structure(
    desired: &PointSet,
    current: &PointSet,
    usable: u64,
    plane: u64,
    structure: &Structure,
) -> Option<(Matrix3<f64>, f64)> {
    let mask = usable & (plane | structure.known);
    if mask.count_ones() < 8 || (mask & !plane).count_ones() < 5 {
        return None;
    }
    let td = normalization(desired, mask)?;
    let tc = normalization(current, mask)?;
    let beta = |i: usize| {
        if (plane >> i) & 1 == 1 {
            0.0
        } else {
            structure.beta(i).unwrap_or(0.0)
        }
    };
    let idx = |m: u64| (0..current.len).filter(move |&i| (m >> i) & 1 == 1);
    let mut ata = SMatrix::<f64, 11, 11>::zeros();
    let mut atb = V11::zeros();
    for i in idx(mask) {
        let (p, q, b) = (td * desired.homogeneous(i), tc * current.homogeneous(i), beta(i));
        let rows = [
            (
                [p.x, p.y, 1.0, 0.0, 0.0, 0.0, -q.x * p.x, -q.x * p.y, b, 0.0, -q.x * b],
                q.x,
            ),
            (
                [0.0, 0.0, 0.0, p.x, p.y, 1.0, -q.y * p.x, -q.y * p.y, 0.0, b, -q.y * b],
                q.y,
            ),
        ];
        for (r, rhs) in rows {
            let r = V11::from_row_slice(&r);
            ata += r * r.transpose();
            atb += r * rhs;
        }
    }
    let x = ata.cholesky()?.solve(&atb);
    let g = Matrix3::new(x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], 1.0);
    let tau = Vector3::new(x[8], x[9], x[10]);
    let mut ss = 0.0;
    for i in idx(mask) {
        let w = g * (td * desired.homogeneous(i)) + tau * beta(i);
        let q = tc * current.homogeneous(i);
        ss += (q.x - w.x / w.z).powi(2) + (q.y - w.y / w.z).powi(2);
    }
    let rms_px = (ss / mask.count_ones() as f64).sqrt() / tc[(0, 0)];
    let out = tc.try_inverse()? * g * td;
    (out.iter().all(|v| v.is_finite()) && rms_px.is_finite()).then_some((out, rms_px))
}

/// Learning is tried once the all-points RMS exceeds this many times `min_parallax_px`: as
/// soon as one homography no longer explains the points. Whether the frame's epipolar
/// geometry is good enough is decided by its own checks (Sampson RMS, ambiguity), and a
/// structure learned wrongly is refuted by the frames that follow.
const LEARN_PARALLAX_FACTOR: f64 = 1.0;

/// Estimates the homography of the plane through desired points `plane` (pixels), learning
/// the target's [`Structure`] from frames with ample parallax and using it once known.
pub fn estimate_plane(
    desired: &PointSet,
    current: &PointSet,
    plane: [usize; 3],
    camera: &Intrinsics,
    min_parallax_px: f64,
    opts: &HomographyOptions,
    structure: &mut Structure,
) -> Result<PlaneFit, PlaneError> {
    let usable = current.valid & desired.valid & super::points::mask_of_len(current.len.min(desired.len));
    if plane.iter().any(|&i| (usable >> i) & 1 == 0) {
        return Err(PlaneError::TooFewPoints);
    }
    // One homography for all points: the parallax measure, and the estimate when nothing
    // is known about the structure.
    let all = HomographyOptions {
        max_outliers: 0,
        ..*opts
    };
    let fit: HomographyFit = estimate(desired, current, &all)?;
    let plane_mask = plane.iter().fold(0u64, |m, &i| m | 1 << i);
    let off_plane = usable & !plane_mask;
    // What the points may leave unexplained: the noise floor the configuration sets.
    let tolerance_px = min_parallax_px;
    // The learned model on a new frame, before it teaches anything: a structure that keeps
    // failing to explain the points is wrong (an ambiguous or noisy frame taught it).
    let mut refuted = false;
    let mut model = None;
    if structure.known != 0 {
        model = plane_from_structure(desired, current, usable, plane_mask, structure);
        match model {
            Some((_, residual))
                if !(residual > REFUTE_FRACTION * tolerance_px && residual > RELATIVE_REFUTE * fit.rms_px) =>
            {
                structure.strikes = 0
            }
            _ => structure.strikes += 1,
        }
        if structure.strikes >= REFUTE_AFTER {
            *structure = Structure {
                refutations: structure.refutations + 1,
                ..Structure::UNKNOWN
            };
            refuted = true;
            model = None;
        }
    }
    let mut learned = false;
    if structure.learning() && fit.rms_px > LEARN_PARALLAX_FACTOR * min_parallax_px {
        if let Some((beta, n)) = observe_structure(desired, current, usable, plane, camera, &fit, tolerance_px) {
            structure.learn(&beta, &n, off_plane, fit.rms_px * fit.rms_px);
            learned = true;
            // The structure changed: its model on this frame is fitted anew.
            model = plane_from_structure(desired, current, usable, plane_mask, structure);
        }
    }
    if let Some((g, residual_px)) = model {
        return Ok(PlaneFit {
            g,
            low_parallax: false,
            learned,
            parallax_rms_px: fit.rms_px,
            residual_px,
            refuted,
        });
    }
    if usable.count_ones() < 8 {
        return Err(PlaneError::TooFewPoints);
    }
    if structure.known == 0 && fit.rms_px > REFUSE_PARALLAX_FACTOR * min_parallax_px {
        // Ample parallax, yet nothing could be learned: degenerate epipolar geometry.
        return Err(PlaneError::Degenerate);
    }
    Ok(PlaneFit {
        g: fit.g,
        low_parallax: true,
        learned,
        parallax_rms_px: fit.rms_px,
        residual_px: fit.rms_px,
        refuted,
    })
}
