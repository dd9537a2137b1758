//! The homography of a virtual plane π through three chosen points of a non-planar target
//! (paper Section IV-A: "at least 8 points ... 3 to define π and 5 not belonging to π").
//!
//! Method (Hartley & Zisserman, *Multiple View Geometry*, 2nd ed.): the fundamental matrix
//! F with pᵀ F p* = 0 from all points (normalized 8-point algorithm, Alg. 11.1, rank 2
//! enforced), the epipole e' of the current image (Fᵀ e' = 0), and the homography of π
//! compatible with F (Result 13.6, Alg. 13.1): G = [e']ₓF − e' vᵀ, with v fixed by the three
//! plane points through (p* ᵢ)ᵀ v = bᵢ.
//!
//! The result is then refined by maximum likelihood under the plane + parallax model
//! (`refine_plane_parallax`), started from the homography fitted to all points.
//!
//! Near the goal the translation vanishes, the epipolar geometry degenerates, and every
//! plane's homography tends to the same H∞ = R. So when the all-points homography already
//! explains the points to within `min_parallax_px` (or F comes out degenerate), the
//! refinement starts from it without the epipolar step: exact in the limit, and without
//! the bias the all-points fit alone would leave at small but non-zero parallax.

use nalgebra::{Matrix3, SMatrix, SVector, Vector2, Vector3, SVD};

use super::homography::{estimate, HomographyError, HomographyFit, HomographyOptions};
use super::points::{PointSet, MAX_POINTS};

/// How the virtual plane's homography was obtained.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaneFit {
    /// G of π, pixels to pixels (p ∝ G p* for points of π).
    pub g: Matrix3<f64>,
    /// Whether the low-parallax fallback (one homography for all points) was used.
    pub low_parallax: bool,
    /// RMS transfer error of the all-points homography, px (the parallax measure).
    pub parallax_rms_px: f64,
    /// Mean distance of the points to their epipolar lines, px (0 with the fallback).
    pub epipolar_rms_px: f64,
    /// The epipole in Hartley-normalized current coordinates (z axis with the fallback).
    pub epipole: Vector3<f64>,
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

/// Distance (px) of point i to its epipolar line F p*.
fn epipolar_distance(f: &Matrix3<f64>, desired: &PointSet, current: &PointSet, i: usize) -> f64 {
    let l = f * desired.homogeneous(i);
    (current.homogeneous(i).dot(&l)).abs() / (l.x * l.x + l.y * l.y).sqrt()
}

type V11 = SVector<f64, 11>;

/// Maximum-likelihood refinement of π's homography under the plane + parallax model
/// (Hartley & Zisserman §13.3; Irani & Anandan's plane + parallax): p ∝ G p* + γᵢ ε, with
/// γᵢ = 0 for the three plane points, ε ∝ the epipole, and one parallax γᵢ per other point.
/// Levenberg–Marquardt on the transfer error in the current image; the per-point γᵢ are
/// eliminated through a Schur complement (as in bundle adjustment), so each iteration
/// solves an 11×11 system (8 for G with g₃₃ = 1, 3 for ε). Works in Hartley-normalized
/// coordinates. As the translation vanishes, γᵢ → 0 and G tends to the all-points
/// homography; the damping keeps the then unobservable ε bounded.
fn refine_plane_parallax(
    desired: &PointSet,
    current: &PointSet,
    usable: u64,
    plane: u64,
    g_px: &Matrix3<f64>,
    eps_normalized: Vector3<f64>,
    iterations: u32,
) -> Option<Matrix3<f64>> {
    let td = normalization(desired, usable)?;
    let tc = normalization(current, usable)?;
    let mut g = tc * g_px * td.try_inverse()?;
    if !(g[(2, 2)].abs() > 1e-12) {
        return None;
    }
    g /= g[(2, 2)];
    let mut eps = eps_normalized.try_normalize(1e-300).unwrap_or_else(Vector3::z);
    let mut gamma = [0.0f64; MAX_POINTS];
    let idx = |m: u64| (0..current.len).filter(move |&i| (m >> i) & 1 == 1);
    let cost = |g: &Matrix3<f64>, eps: &Vector3<f64>, gamma: &[f64; MAX_POINTS]| -> f64 {
        let mut c = 0.0;
        for i in idx(usable) {
            let w = g * (td * desired.homogeneous(i)) + eps * gamma[i];
            if !(w.z.abs() > 1e-12) {
                return f64::INFINITY;
            }
            let q = tc * current.homogeneous(i);
            c += (q.x - w.x / w.z).powi(2) + (q.y - w.y / w.z).powi(2);
        }
        c
    };
    let mut c = cost(&g, &eps, &gamma);
    let mut mu = 1e-6;
    let mut wv = [(V11::zeros(), 0.0f64, 0.0f64); MAX_POINTS];
    for _ in 0..iterations {
        let mut u = SMatrix::<f64, 11, 11>::zeros();
        let mut rhs = V11::zeros();
        for i in idx(usable) {
            let p = td * desired.homogeneous(i);
            let w = g * p + eps * gamma[i];
            let (iz, uu, vv) = (1.0 / w.z, w.x / w.z, w.y / w.z);
            let q = tc * current.homogeneous(i);
            let r = Vector2::new(q.x - uu, q.y - vv);
            // ∂π/∂w = (1/w₃)[[1, 0, −u], [0, 1, −v]]; ∂w/∂G, ∂w/∂ε = γ I, ∂w/∂γ = ε.
            let mut a = SMatrix::<f64, 2, 11>::zeros();
            let dw = |row: usize| -> [f64; 3] {
                [
                    if row == 0 { iz } else { 0.0 },
                    if row == 1 { iz } else { 0.0 },
                    -iz * if row == 0 { uu } else { vv },
                ]
            };
            for row in 0..2 {
                let d = dw(row);
                for c3 in 0..3 {
                    a[(row, c3)] = d[0] * p[c3];
                    a[(row, 3 + c3)] = d[1] * p[c3];
                }
                a[(row, 6)] = d[2] * p.x;
                a[(row, 7)] = d[2] * p.y;
                for k in 0..3 {
                    a[(row, 8 + k)] = d[k] * gamma[i];
                }
            }
            u += a.transpose() * a;
            rhs += a.transpose() * r;
            if (plane >> i) & 1 == 0 {
                let b = Vector2::new(iz * (eps.x - uu * eps.z), iz * (eps.y - vv * eps.z));
                wv[i] = (a.transpose() * b, b.norm_squared(), b.dot(&r));
            }
        }
        let mut accepted = false;
        for _ in 0..4 {
            let mut s = u;
            let mut srhs = rhs;
            for i in idx(usable & !plane) {
                let (w, v, rb) = wv[i];
                s -= w * w.transpose() / (v + mu);
                srhs -= w * (rb / (v + mu));
            }
            for k in 0..11 {
                s[(k, k)] += mu * (1.0 + s[(k, k)]);
            }
            let Some(chol) = s.cholesky() else {
                mu *= 10.0;
                continue;
            };
            let delta = chol.solve(&srhs);
            let mut g2 = g;
            for k in 0..8 {
                g2[(k / 3, k % 3)] += delta[k];
            }
            let eps2 = eps + Vector3::new(delta[8], delta[9], delta[10]);
            let mut gamma2 = gamma;
            for i in idx(usable & !plane) {
                let (w, v, rb) = wv[i];
                gamma2[i] += (rb - w.dot(&delta)) / (v + mu);
            }
            let c2 = cost(&g2, &eps2, &gamma2);
            if c2 < c {
                // Gauge: ε unit, its scale moved into the γᵢ.
                let n = eps2.norm();
                if n > 1e-300 {
                    eps = eps2 / n;
                    for i in idx(usable & !plane) {
                        gamma[i] = gamma2[i] * n;
                    }
                } else {
                    eps = eps2;
                    gamma = gamma2;
                }
                g = g2;
                let improvement = (c - c2) / c.max(1e-300);
                c = c2;
                mu = (mu / 3.0).max(1e-12);
                accepted = improvement > 1e-12;
                break;
            }
            mu *= 4.0;
        }
        if !accepted {
            break;
        }
    }
    let out = tc.try_inverse()? * g * td;
    out.iter().all(|x| x.is_finite()).then_some(out)
}

/// Estimates the homography of the plane through desired points `plane` (pixels).
pub fn estimate_plane(
    desired: &PointSet,
    current: &PointSet,
    plane: [usize; 3],
    min_parallax_px: f64,
    opts: &HomographyOptions,
) -> Result<PlaneFit, PlaneError> {
    let usable = current.valid & desired.valid & super::points::mask_of_len(current.len.min(desired.len));
    if plane.iter().any(|&i| (usable >> i) & 1 == 0) {
        return Err(PlaneError::TooFewPoints);
    }
    // One homography for all points: the low-parallax estimate and the parallax measure.
    let all = HomographyOptions {
        max_outliers: 0,
        ..*opts
    };
    let fit: Result<HomographyFit, _> = estimate(desired, current, &all);
    let plane_mask = plane.iter().fold(0u64, |m, &i| m | 1 << i);
    let epipolar = if fit.as_ref().is_ok_and(|h| h.rms_px <= min_parallax_px) {
        Err(PlaneError::Degenerate)
    } else {
        epipolar_plane(desired, current, usable, plane)
    };
    match (epipolar, &fit) {
        // With parallax: the epipolar construction gives the epipole (and π's homography,
        // kept if the refinement fails); the maximum-likelihood refinement starts from the
        // all-points homography, which is smooth under noise where the three-point
        // construction is not (measured on the twelve-mark chain with 0.2 px noise: final
        // error 0.6–0.9 px from there, 8–14 px from the epipolar homography).
        (Ok(p), Ok(h)) => {
            let g = refine_plane_parallax(desired, current, usable, plane_mask, &h.g, p.epipole, 20).unwrap_or(p.g);
            Ok(PlaneFit {
                g,
                parallax_rms_px: h.rms_px,
                ..p
            })
        }
        (Ok(p), _) => Ok(PlaneFit {
            parallax_rms_px: fit.as_ref().map_or(f64::INFINITY, |h| h.rms_px),
            ..p
        }),
        // Too little parallax (by the threshold, or because F came out degenerate): start
        // from the all-points homography; the refinement removes the bias it has for π
        // when the parallax is small but not zero.
        (Err(PlaneError::Degenerate), Ok(h)) => {
            let g = if usable.count_ones() >= 8 {
                refine_plane_parallax(desired, current, usable, plane_mask, &h.g, Vector3::z(), 10).unwrap_or(h.g)
            } else {
                h.g
            };
            Ok(PlaneFit {
                g,
                low_parallax: true,
                parallax_rms_px: h.rms_px,
                epipolar_rms_px: 0.0,
                epipole: Vector3::z(),
            })
        }
        (Err(e), _) => Err(e),
    }
}

/// π's homography through the epipolar geometry (needs 8 points with parallax).
fn epipolar_plane(
    desired: &PointSet,
    current: &PointSet,
    usable: u64,
    plane: [usize; 3],
) -> Result<PlaneFit, PlaneError> {
    if usable.count_ones() < 8 {
        return Err(PlaneError::TooFewPoints);
    }
    // Everything in Hartley-normalized coordinates (pixel units leave F with entries ~1e-6
    // and cost about four digits), G denormalized at the end.
    let (f, td, tc) = fundamental(desired, current, usable)?;
    let tc_inv = tc.try_inverse().ok_or(PlaneError::Degenerate)?;
    // e' spans the left null space of F: Fᵀ e' = 0.
    let svd = SVD::new(f.transpose(), false, true);
    let v_t = svd.v_t.ok_or(PlaneError::Degenerate)?;
    let imin = svd.singular_values.imin();
    let e = v_t.row(imin).transpose();
    let ex = Matrix3::new(0.0, -e.z, e.y, e.z, 0.0, -e.x, -e.y, e.x, 0.0);
    let a = ex * f;
    // (p*ᵢ)ᵀ v = bᵢ with bᵢ = (pᵢ × A p*ᵢ)ᵀ(pᵢ × e') / ‖pᵢ × e'‖².
    let mut m = Matrix3::zeros();
    let mut b = Vector3::zeros();
    for (r, &i) in plane.iter().enumerate() {
        let (ps, p) = (td * desired.homogeneous(i), tc * current.homogeneous(i));
        let pe = p.cross(&e);
        let n2 = pe.norm_squared();
        if !(n2 > 1e-300) {
            return Err(PlaneError::Degenerate);
        }
        b[r] = p.cross(&(a * ps)).dot(&pe) / n2;
        m.set_row(r, &ps.transpose());
    }
    let v = m.try_inverse().ok_or(PlaneError::Degenerate)? * b;
    let g = tc_inv * (a - e * v.transpose()) * td;
    if !g.iter().all(|x| x.is_finite()) || g.norm() < 1e-300 {
        return Err(PlaneError::Degenerate);
    }
    let f = tc.transpose() * f * td; // pixel F, for the epipolar residuals
    let n = usable.count_ones() as f64;
    let epi = ((0..current.len)
        .filter(|&i| (usable >> i) & 1 == 1)
        .map(|i| epipolar_distance(&f, desired, current, i).powi(2))
        .sum::<f64>()
        / n)
        .sqrt();
    Ok(PlaneFit {
        g: g / g.norm(),
        low_parallax: false,
        parallax_rms_px: f64::NAN, // filled in by the caller
        epipolar_rms_px: epi,
        epipole: e,
    })
}
