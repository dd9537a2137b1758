//! Estimation of the projective homography G with p ∝ G p* (paper Section IV-A, eq. 5),
//! from N ≥ 4 matched points of a planar target.
//!
//! Method (Hartley & Zisserman, *Multiple View Geometry*, 2nd ed., Alg. 4.2 and §4.5):
//! 1. Hartley normalization of both point sets (centroid to the origin, RMS distance √2);
//! 2. linear estimate with g₃₃ = 1 (8 unknowns, normal equations, Cholesky) — safe here
//!    because g₃₃ is the image of the desired points' centroid, which is visible;
//! 3. bounded Gauss–Newton refinement of the transfer error in the current image
//!    (the geometric error in pixels, the desired points being taught once and exact):
//!    one full step, then steps with the first step's factored normal matrix;
//! 4. when the fit leaves a residual above the outlier threshold and N ≥ 6, deterministic
//!    elimination: remove the point whose omission best explains the others, refit, repeat.
//!
//! Everything is on fixed-size stack storage.

use nalgebra::{Matrix3, SVector, Vector2};

use super::points::{hartley, Bits, PointSet};

mod normal_equations;
use normal_equations::{Factor, NormalEquations};

/// The eight free entries of G (g₁₁ … g₃₂, row by row; g₃₃ = 1).
type GParams = SVector<f64, 8>;

/// Tuning of the estimator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HomographyOptions {
    /// Upper bound on refinement iterations (0 = plain normalized DLT): the first a full
    /// Gauss–Newton step, the others with its normal matrix and a fresh gradient.
    pub refine_iterations: u32,
    /// A point whose transfer error exceeds this many pixels is an outlier candidate.
    pub outlier_threshold_px: f64,
    /// Largest number of points the elimination may drop.
    pub max_outliers: usize,
}

impl Default for HomographyOptions {
    fn default() -> Self {
        Self {
            refine_iterations: 2,
            outlier_threshold_px: 3.0,
            max_outliers: 4,
        }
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
    /// Condition estimate of the linear system: max of the condition of the points' Gram
    /// matrix and of the 2×2 Schur complement (see `NormalEquations`).
    pub conditioning: f64,
    /// Points used in the final fit (bit i ⇔ point i of the frame).
    pub inliers: u64,
    /// Gauss–Newton iterations taken in the final fit.
    pub iterations: u32,
}

/// Condition estimate above which the linear system counts as singular.
const MAX_CONDITIONING: f64 = 1e13;

/// The usable correspondences and their Hartley normalizations, applied on the fly
/// (no copies of the points).
struct NormalizedPairs<'a> {
    des: &'a PointSet,
    cur: &'a PointSet,
    /// Frame indices of the usable correspondences.
    usable: u64,
    cd: Vector2<f64>,
    sd: f64,
    cc: Vector2<f64>,
    sc: f64,
}

impl<'a> NormalizedPairs<'a> {
    fn new(des: &'a PointSet, cur: &'a PointSet) -> Result<Self, HomographyError> {
        let len = cur.len.min(des.len);
        let usable = cur.valid & des.valid & super::points::mask_of_len(len);
        if usable.count_ones() < 4 {
            return Err(HomographyError::TooFewPoints);
        }
        let (cd, sd) = hartley(des, usable).ok_or(HomographyError::Degenerate)?;
        let (cc, sc) = hartley(cur, usable).ok_or(HomographyError::Degenerate)?;
        Ok(Self {
            des,
            cur,
            usable,
            cd,
            sd,
            cc,
            sc,
        })
    }

    /// Normalized (desired, current) coordinates of correspondence `i`.
    #[inline]
    fn pair(&self, i: usize) -> (Vector2<f64>, Vector2<f64>) {
        (
            (self.des.xy[i] - self.cd) * self.sd,
            (self.cur.xy[i] - self.cc) * self.sc,
        )
    }

    /// Pixels per normalized unit in the current image.
    fn cur_scale(&self) -> f64 {
        1.0 / self.sc
    }

    /// Pixel homography from the normalized-coordinates parameters.
    fn denormalize(&self, h: &GParams) -> Matrix3<f64> {
        let (sd, cd, sc, cc) = (self.sd, self.cd, self.sc, self.cc);
        let t_des = Matrix3::new(sd, 0.0, -sd * cd.x, 0.0, sd, -sd * cd.y, 0.0, 0.0, 1.0);
        let t_cur_inv = Matrix3::new(1.0 / sc, 0.0, cc.x, 0.0, 1.0 / sc, cc.y, 0.0, 0.0, 1.0);
        t_cur_inv * to_matrix(h) * t_des
    }
}

fn to_matrix(h: &GParams) -> Matrix3<f64> {
    Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], 1.0)
}

/// Transfers a normalized desired point through ĥ: the image and 1/w, its inverse
/// projective depth; `None` when it maps to infinity.
#[inline]
fn transfer(h: &GParams, p: &Vector2<f64>) -> Option<(Vector2<f64>, f64)> {
    let w = h[6] * p.x + h[7] * p.y + 1.0;
    if w.abs() < 1e-12 {
        return None;
    }
    let iw = 1.0 / w;
    let u = (h[0] * p.x + h[1] * p.y + h[2]) * iw;
    let v = (h[3] * p.x + h[4] * p.y + h[5]) * iw;
    Some((Vector2::new(u, v), iw))
}

/// Linear estimate over the compacted points selected by `mask`.
fn linear(nz: &NormalizedPairs, mask: u64) -> Result<(GParams, f64), HomographyError> {
    let mut ne = NormalEquations::default();
    for i in Bits(mask) {
        let (p, q) = nz.pair(i);
        ne.add(&p, q.x, q.y, 1.0, q.x, q.y);
    }
    ne.solve()
}

/// Sum and largest of the squared transfer errors (normalized units) over `mask`;
/// infinite if a point maps to infinity.
fn evaluate(nz: &NormalizedPairs, h: &GParams, mask: u64) -> (f64, f64) {
    let (mut sum, mut max) = (0.0, 0.0f64);
    for i in Bits(mask) {
        let (p, q) = nz.pair(i);
        let Some((m, _)) = transfer(h, &p) else {
            return (f64::INFINITY, f64::INFINITY);
        };
        let e = (m - q).norm_squared();
        sum += e;
        max = max.max(e);
    }
    (sum, max)
}

/// A fit over a mask: parameters, condition estimate, Gauss–Newton iterations, and the
/// sum and largest squared transfer error.
#[derive(Clone, Copy)]
struct Fit {
    h: GParams,
    cond: f64,
    iterations: u32,
    cost: f64,
    worst: f64,
}

/// A refinement step below this (relative to the parameters, normalized coordinates) is
/// converged: the next would be of its square's order.
const CONVERGED_STEP: f64 = 1e-4;

/// Bounded Gauss–Newton on the transfer error. Each pass over the points both builds the
/// next step and scores the current estimate, so a step that raised the cost is undone
/// at the next pass (started from the linear estimate, GN near the optimum rarely needs it).
///
/// The first iteration is a full Gauss–Newton step at the linear estimate h₀; the later
/// ones keep its factored normal matrix J₀ᵀJ₀ and take only the gradient Jᵀr at the
/// current estimate (a frozen-Hessian step: same fixed point, the true optimum, where Jᵀr
/// vanishes). From an h₀ this close to the optimum it contracts the error by a factor of
/// the order of ‖h − h₀‖, for a fraction of a full step's cost (no 27-term matrix sums,
/// no factorization). The residuals are not zero at the optimum (noise), so a chord step
/// with J₀ᵀr would stop short of it.
fn refine(nz: &NormalizedPairs, h0: GParams, cond: f64, mask: u64, iterations: u32) -> Fit {
    let mut h = h0;
    let mut accepted: Option<Fit> = None;
    let mut last_step = f64::INFINITY;
    let mut factor: Option<Factor> = None;
    for it in 0..iterations {
        let mut ne = NormalEquations::default();
        let (mut cost, mut worst) = (0.0, 0.0f64);
        for i in Bits(mask) {
            let (p, q) = nz.pair(i);
            let Some((m, iw)) = transfer(&h, &p) else {
                cost = f64::INFINITY;
                break;
            };
            let r = q - m;
            let e = r.norm_squared();
            cost += e;
            worst = worst.max(e);
            if factor.is_none() {
                ne.add(&p, m.x, m.y, iw, r.x, r.y);
            } else {
                ne.add_rhs(&p, m.x, m.y, iw, r.x, r.y);
            }
        }
        if let Some(prev) = accepted {
            if !(cost <= prev.cost) {
                return prev;
            }
        }
        let here = Fit {
            h,
            cond,
            iterations: it,
            cost,
            worst,
        };
        accepted = Some(here);
        if factor.is_none() {
            let Ok((f, _)) = ne.factor(false) else { return here };
            factor = Some(f);
        }
        let Some(Ok(delta)) = factor.as_ref().map(|f| f.apply(&ne)) else {
            return here;
        };
        if delta.norm() < 1e-12 * (1.0 + h.norm()) {
            return here;
        }
        h += delta;
        last_step = delta.norm();
    }
    // A last step this small (converging) cannot have raised the cost: keep it without
    // another pass over the points, with the scores of the estimate before it (what the
    // outlier test reads differs by far less than a pixel).
    if let Some(prev) = accepted {
        if last_step < CONVERGED_STEP * (1.0 + h.norm()) {
            return Fit { h, iterations, ..prev };
        }
    }
    let (cost, worst) = evaluate(nz, &h, mask);
    match accepted {
        Some(prev) if !(cost <= prev.cost) => prev,
        _ => Fit {
            h,
            cond,
            iterations,
            cost,
            worst,
        },
    }
}

/// Fits over `mask`: linear estimate, then refinement.
fn fit(nz: &NormalizedPairs, mask: u64, iterations: u32) -> Result<Fit, HomographyError> {
    let (h0, cond) = linear(nz, mask)?;
    Ok(refine(nz, h0, cond, mask, iterations))
}

/// Estimates G with p ∝ G p* over the points valid in both sets.
pub fn estimate(
    desired_px: &PointSet,
    current_px: &PointSet,
    opts: &HomographyOptions,
) -> Result<HomographyFit, HomographyError> {
    let nz = NormalizedPairs::new(desired_px, current_px)?;
    let mut mask = nz.usable;
    let mut f = fit(&nz, mask, opts.refine_iterations)?;
    let threshold = opts.outlier_threshold_px / nz.cur_scale();
    let mut dropped = 0;
    while dropped < opts.max_outliers && mask.count_ones() >= 6 && f.worst.sqrt() > threshold {
        // Leave-one-out: drop the point without which the others fit best.
        let mut best: Option<(f64, usize)> = None;
        for i in Bits(mask) {
            let m = mask & !(1 << i);
            if let Ok((hk, _)) = linear(&nz, m) {
                let ck = evaluate(&nz, &hk, m).0;
                if best.is_none_or(|(c, _)| ck < c) {
                    best = Some((ck, i));
                }
            }
        }
        let Some((_, i)) = best else { break };
        let m = mask & !(1 << i);
        let Ok(next) = fit(&nz, m, opts.refine_iterations) else {
            break;
        };
        mask = m;
        f = next;
        dropped += 1;
    }
    let rms = (f.cost / mask.count_ones() as f64).sqrt() * nz.cur_scale();
    let g = nz.denormalize(&f.h);
    if !g.iter().all(|v| v.is_finite()) || !rms.is_finite() {
        return Err(HomographyError::Degenerate);
    }
    Ok(HomographyFit {
        g,
        rms_px: rms,
        conditioning: f.cond,
        inliers: mask,
        iterations: f.iterations,
    })
}

#[cfg(test)]
#[path = "homography_tests.rs"]
mod tests;
