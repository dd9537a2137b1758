//! Estimation of the projective homography G with p ∝ G p* (paper Section IV-A, eq. 5),
//! from N ≥ 4 matched points of a planar target.
//!
//! Method (Hartley & Zisserman, *Multiple View Geometry*, 2nd ed., Alg. 4.2 and §4.5):
//! 1. Hartley normalization of both point sets (centroid to the origin, mean distance √2);
//! 2. linear estimate with g₃₃ = 1 (8 unknowns, normal equations, Cholesky) — safe here
//!    because g₃₃ is the image of the desired points' centroid, which is visible;
//! 3. bounded Gauss–Newton refinement of the transfer error in the current image
//!    (the geometric error in pixels, the desired points being taught once and exact);
//! 4. when the fit leaves a residual above the outlier threshold and N ≥ 6, deterministic
//!    elimination: remove the point whose omission best explains the others, refit, repeat.
//!
//! Everything is on fixed-size stack storage.

use nalgebra::{Cholesky, Matrix3, SMatrix, SVector, Vector2};

use super::points::{PointSet, MAX_POINTS};

type M8 = SMatrix<f64, 8, 8>;
type V8 = SVector<f64, 8>;

/// Tuning of the estimator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HomographyOptions {
    /// Upper bound on Gauss–Newton iterations (0 = plain normalized DLT).
    pub refine_iterations: u32,
    /// A point whose transfer error exceeds this many pixels is an outlier candidate.
    pub outlier_threshold_px: f64,
    /// Largest number of points the elimination may drop.
    pub max_outliers: usize,
}

impl Default for HomographyOptions {
    fn default() -> Self {
        Self { refine_iterations: 5, outlier_threshold_px: 3.0, max_outliers: 4 }
    }
}

/// Why no homography could be estimated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum HomographyError {
    /// Fewer than four usable correspondences.
    #[error("fewer than 4 points to estimate the homography")]
    TooFewPoints,
    /// The points do not constrain a homography (coincident, collinear, numerically singular).
    #[error("degenerate point configuration for the homography")]
    Degenerate,
}

/// A fitted homography with its quality figures.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HomographyFit {
    /// G, pixels to pixels, scaled so that g₃₃ = 1 in Hartley-normalized coordinates.
    pub g: Matrix3<f64>,
    /// RMS transfer error over the inliers, pixels.
    pub rms_px: f64,
    /// Condition estimate of the linear system (ratio of extreme Cholesky pivots, squared).
    pub conditioning: f64,
    /// Points used in the final fit (bit i ⇔ point i of the frame).
    pub inliers: u64,
    /// Gauss–Newton iterations taken in the final fit.
    pub iterations: u32,
}

/// Condition estimate above which the linear system counts as singular.
const MAX_CONDITIONING: f64 = 1e13;

/// The valid correspondences, compacted and Hartley-normalized.
struct Normalized {
    des: [Vector2<f64>; MAX_POINTS],
    cur: [Vector2<f64>; MAX_POINTS],
    /// Frame index of compacted point k.
    index: [u8; MAX_POINTS],
    n: usize,
    t_des: Matrix3<f64>,
    t_cur_inv: Matrix3<f64>,
    /// Pixels per normalized unit in the current image (1 / Hartley scale).
    cur_scale: f64,
}

/// Centroid and √2 / mean distance of the selected points, or `None` when they coincide.
fn hartley(pts: &[Vector2<f64>]) -> Option<(Vector2<f64>, f64)> {
    let n = pts.len() as f64;
    let c = pts.iter().fold(Vector2::zeros(), |a, p| a + p) / n;
    let mean = pts.iter().map(|p| (p - c).norm()).sum::<f64>() / n;
    (mean > 1e-12 && mean.is_finite()).then(|| (c, std::f64::consts::SQRT_2 / mean))
}

impl Normalized {
    fn new(desired: &PointSet, current: &PointSet, mask: u64) -> Result<Self, HomographyError> {
        let mut s = Normalized {
            des: [Vector2::zeros(); MAX_POINTS],
            cur: [Vector2::zeros(); MAX_POINTS],
            index: [0; MAX_POINTS],
            n: 0,
            t_des: Matrix3::identity(),
            t_cur_inv: Matrix3::identity(),
            cur_scale: 1.0,
        };
        for i in 0..current.len.min(desired.len) {
            if (mask >> i) & 1 == 1 && current.is_valid(i) && desired.is_valid(i) {
                s.des[s.n] = desired.xy[i];
                s.cur[s.n] = current.xy[i];
                s.index[s.n] = i as u8;
                s.n += 1;
            }
        }
        if s.n < 4 {
            return Err(HomographyError::TooFewPoints);
        }
        let (cd, sd) = hartley(&s.des[..s.n]).ok_or(HomographyError::Degenerate)?;
        let (cc, sc) = hartley(&s.cur[..s.n]).ok_or(HomographyError::Degenerate)?;
        for k in 0..s.n {
            s.des[k] = (s.des[k] - cd) * sd;
            s.cur[k] = (s.cur[k] - cc) * sc;
        }
        s.t_des = Matrix3::new(sd, 0.0, -sd * cd.x, 0.0, sd, -sd * cd.y, 0.0, 0.0, 1.0);
        s.t_cur_inv = Matrix3::new(1.0 / sc, 0.0, cc.x, 0.0, 1.0 / sc, cc.y, 0.0, 0.0, 1.0);
        s.cur_scale = 1.0 / sc;
        Ok(s)
    }

    fn all(&self) -> u64 {
        super::points::mask_of_len(self.n)
    }

    /// Pixel homography from the normalized-coordinates parameters.
    fn denormalize(&self, h: &V8) -> Matrix3<f64> {
        self.t_cur_inv * to_matrix(h) * self.t_des
    }
}

fn to_matrix(h: &V8) -> Matrix3<f64> {
    Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], 1.0)
}

/// Transfers a normalized desired point through ĥ; `None` when it maps to infinity.
#[inline]
fn transfer(h: &V8, p: &Vector2<f64>) -> Option<(Vector2<f64>, f64)> {
    let w = h[6] * p.x + h[7] * p.y + 1.0;
    if w.abs() < 1e-12 {
        return None;
    }
    let u = (h[0] * p.x + h[1] * p.y + h[2]) / w;
    let v = (h[3] * p.x + h[4] * p.y + h[5]) / w;
    Some((Vector2::new(u, v), w))
}

/// Adds the two rows `a_u`, `a_v` (with right-hand sides) of one correspondence to AᵀA, Aᵀb.
/// The DLT and the Gauss–Newton Jacobian share this row shape:
/// `[x, y, 1, 0, 0, 0, -u x, -u y] / w`.
#[inline]
fn accumulate(ata: &mut M8, atb: &mut V8, p: &Vector2<f64>, u: f64, v: f64, w: f64, bu: f64, bv: f64) {
    let iw = 1.0 / w;
    let (x, y) = (p.x * iw, p.y * iw);
    let ru = [x, y, iw, 0.0, 0.0, 0.0, -u * x, -u * y];
    let rv = [0.0, 0.0, 0.0, x, y, iw, -v * x, -v * y];
    for r in 0..8 {
        for c in r..8 {
            ata[(r, c)] += ru[r] * ru[c] + rv[r] * rv[c];
        }
        atb[r] += ru[r] * bu + rv[r] * bv;
    }
}

/// Solves the symmetric system (upper triangle filled) and returns the condition estimate.
fn solve(mut ata: M8, atb: V8) -> Result<(V8, f64), HomographyError> {
    for r in 0..8 {
        for c in 0..r {
            ata[(r, c)] = ata[(c, r)];
        }
    }
    let chol = Cholesky::new(ata).ok_or(HomographyError::Degenerate)?;
    let l = chol.l_dirty();
    let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
    for i in 0..8 {
        lo = lo.min(l[(i, i)].abs());
        hi = hi.max(l[(i, i)].abs());
    }
    let cond = (hi / lo).powi(2);
    if !(cond < MAX_CONDITIONING) {
        return Err(HomographyError::Degenerate);
    }
    let x = chol.solve(&atb);
    if x.iter().all(|v| v.is_finite()) {
        Ok((x, cond))
    } else {
        Err(HomographyError::Degenerate)
    }
}

/// Linear estimate over the compacted points selected by `mask`.
fn linear(nz: &Normalized, mask: u64) -> Result<(V8, f64), HomographyError> {
    let mut ata = M8::zeros();
    let mut atb = V8::zeros();
    for k in 0..nz.n {
        if (mask >> k) & 1 == 1 {
            let q = &nz.cur[k];
            accumulate(&mut ata, &mut atb, &nz.des[k], q.x, q.y, 1.0, q.x, q.y);
        }
    }
    solve(ata, atb)
}

/// Sum of squared transfer errors (normalized units) over `mask`; infinite if a point maps to infinity.
fn cost(nz: &Normalized, h: &V8, mask: u64) -> f64 {
    let mut c = 0.0;
    for k in 0..nz.n {
        if (mask >> k) & 1 == 1 {
            match transfer(h, &nz.des[k]) {
                Some((m, _)) => c += (m - nz.cur[k]).norm_squared(),
                None => return f64::INFINITY,
            }
        }
    }
    c
}

/// Bounded Gauss–Newton on the transfer error, with step halving so the cost never rises.
fn refine(nz: &Normalized, mut h: V8, mask: u64, iterations: u32) -> (V8, u32) {
    let mut c = cost(nz, &h, mask);
    let mut taken = 0;
    for _ in 0..iterations {
        let mut jtj = M8::zeros();
        let mut jtr = V8::zeros();
        for k in 0..nz.n {
            if (mask >> k) & 1 == 1 {
                let Some((m, w)) = transfer(&h, &nz.des[k]) else { return (h, taken) };
                let r = nz.cur[k] - m;
                accumulate(&mut jtj, &mut jtr, &nz.des[k], m.x, m.y, w, r.x, r.y);
            }
        }
        let Ok((delta, _)) = solve(jtj, jtr) else { break };
        let mut step = 1.0;
        let mut improved = false;
        for _ in 0..4 {
            let cand = h + delta * step;
            let cc = cost(nz, &cand, mask);
            if cc <= c {
                h = cand;
                improved = c - cc > 1e-14 * c.max(1e-300);
                c = cc;
                break;
            }
            step *= 0.5;
        }
        taken += 1;
        if !improved || delta.norm() * step < 1e-13 * (1.0 + h.norm()) {
            break;
        }
    }
    (h, taken)
}

/// Fits over `mask` (compacted indices): linear estimate, then refinement.
fn fit(nz: &Normalized, mask: u64, iterations: u32) -> Result<(V8, f64, u32), HomographyError> {
    let (h0, cond) = linear(nz, mask)?;
    let (h, it) = refine(nz, h0, mask, iterations);
    Ok((h, cond, it))
}

/// Largest transfer error (normalized units) over `mask`, and the compacted index where it occurs.
fn worst(nz: &Normalized, h: &V8, mask: u64) -> (f64, usize) {
    let mut best = (0.0, 0);
    for k in 0..nz.n {
        if (mask >> k) & 1 == 1 {
            let e = transfer(h, &nz.des[k]).map_or(f64::INFINITY, |(m, _)| (m - nz.cur[k]).norm());
            if !(e <= best.0) {
                best = (e, k);
            }
        }
    }
    best
}

/// Estimates G with p ∝ G p* over the points valid in both sets.
pub fn estimate(
    desired_px: &PointSet,
    current_px: &PointSet,
    opts: &HomographyOptions,
) -> Result<HomographyFit, HomographyError> {
    let nz = Normalized::new(desired_px, current_px, u64::MAX)?;
    let mut mask = nz.all();
    let (mut h, mut cond, mut it) = fit(&nz, mask, opts.refine_iterations)?;
    let threshold = opts.outlier_threshold_px / nz.cur_scale;
    let mut dropped = 0;
    while dropped < opts.max_outliers && mask.count_ones() >= 6 && worst(&nz, &h, mask).0 > threshold {
        // Leave-one-out: drop the point without which the others fit best.
        let mut best: Option<(f64, usize)> = None;
        for k in 0..nz.n {
            if (mask >> k) & 1 == 0 {
                continue;
            }
            let m = mask & !(1 << k);
            if let Ok((hk, _)) = linear(&nz, m) {
                let ck = cost(&nz, &hk, m);
                if best.is_none_or(|(c, _)| ck < c) {
                    best = Some((ck, k));
                }
            }
        }
        let Some((_, k)) = best else { break };
        let m = mask & !(1 << k);
        let Ok(f) = fit(&nz, m, opts.refine_iterations) else { break };
        mask = m;
        (h, cond, it) = f;
        dropped += 1;
    }
    let inliers_n = mask.count_ones() as f64;
    let rms = (cost(&nz, &h, mask) / inliers_n).sqrt() * nz.cur_scale;
    let g = nz.denormalize(&h);
    if !g.iter().all(|v| v.is_finite()) || !rms.is_finite() {
        return Err(HomographyError::Degenerate);
    }
    let mut inliers = 0u64;
    for k in 0..nz.n {
        if (mask >> k) & 1 == 1 {
            inliers |= 1 << nz.index[k];
        }
    }
    Ok(HomographyFit { g, rms_px: rms, conditioning: cond, inliers, iterations: it })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn apply(g: &Matrix3<f64>, p: &Vector2<f64>) -> Vector2<f64> {
        let q = g * Vector3::new(p.x, p.y, 1.0);
        Vector2::new(q.x / q.z, q.y / q.z)
    }

    fn scene() -> (Matrix3<f64>, PointSet, PointSet) {
        let g = Matrix3::new(1.1, 0.05, 12.0, -0.03, 0.95, -7.0, 2e-4, -1e-4, 1.0);
        let des = PointSet::from_slice(&[
            [250.0, 170.0],
            [390.0, 170.0],
            [390.0, 310.0],
            [250.0, 310.0],
            [320.0, 240.0],
            [300.0, 200.0],
            [350.0, 280.0],
        ]);
        let mut cur = des;
        for i in 0..des.len {
            cur.xy[i] = apply(&g, &des.xy[i]);
        }
        (g, des, cur)
    }

    #[test]
    fn exact_correspondences_give_the_generating_homography() {
        let (g, des, cur) = scene();
        let fit = estimate(&des, &cur, &HomographyOptions::default()).unwrap();
        let err = (fit.g / fit.g[(2, 2)] - g).norm();
        assert!(err < 1e-9, "{err}");
        assert!(fit.rms_px < 1e-9);
    }

    #[test]
    fn collinear_points_are_degenerate() {
        let des = PointSet::from_slice(&[[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [3.0, 3.0], [5.0, 5.0]]);
        let r = estimate(&des, &des, &HomographyOptions::default());
        assert_eq!(r.unwrap_err(), HomographyError::Degenerate);
    }

    #[test]
    fn three_points_are_too_few() {
        let (_, des, mut cur) = scene();
        cur.valid = 0b0000111;
        assert_eq!(estimate(&des, &cur, &HomographyOptions::default()).unwrap_err(), HomographyError::TooFewPoints);
    }

    #[test]
    fn one_gross_outlier_is_dropped() {
        let (g, des, mut cur) = scene();
        cur.xy[2].x += 45.0;
        let fit = estimate(&des, &cur, &HomographyOptions::default()).unwrap();
        assert_eq!(fit.inliers, 0b1111011);
        assert!((fit.g / fit.g[(2, 2)] - g).norm() < 1e-8);
    }
}
