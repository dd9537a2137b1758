//! Stability analysis of the 2½D law in the presence of calibration errors (paper Section V):
//! Theorem 1 (34), Theorem 2 (35–39), Corollary 1 (40–49) with Example 1 (50–51), and a
//! numerical check of the positivity of Q(e) + Q(e)ᵀ (eq. 32) over sampled states.
//!
//! Printed formulas we did not take literally (each is tested against the paper's examples):
//! - (35): the last term is written α̂_uv α_v / α̂_v; we use α̂_uv α_v / (α̂_u α̂_v), the
//!   (1, 2) entry of δA₁₁ as in k₄. Only then is σ dimensionless and (43) equivalent to (40).
//! - (42): k₂ = ‖δA₁₁‖ + √(1 + ‖δp₀‖²) equals 2 for exact intrinsics, and (42) would then read
//!   (1 − ν)² g² < ν, not (50) as Example 1 states. We use the tighter bound of ‖δA‖ that is
//!   still independent of δp₀'s direction, k₂ = σ_max([[‖δA₁₁‖, ‖δp₀‖], [0, 1]]) ≥ ‖δA‖, which
//!   is 1 for exact intrinsics. With it (42) reduces to (50), Example 1 gives (51) exactly and
//!   Examples 2 and 3 give the paper's intervals to within reading accuracy of its figures.
//! - (49): the roots of c₂ν² + c₁ν + c₀ are divided by 2c₂; the printed 2c₀ gives their
//!   reciprocals. c₂ and c₁ depend on sign(1 − ν), so each half-line is solved on its own.

use nalgebra::{Cholesky, Matrix2, Matrix3, Matrix6, Vector2, Vector3};

use crate::core::control_law::l_v_omega;
use crate::core::rotation::{l_omega, l_omega_inverse};
use crate::core::Intrinsics;

/// g²(γ̄) of eq. (39).
pub fn g_squared(gamma_bar: f64) -> f64 {
    let g2 = gamma_bar * gamma_bar;
    (2.0 + g2 + (g2 * (g2 + 4.0)).sqrt()) / 2.0 * (1.0 + g2)
}

/// The interval of eq. (51): with exact intrinsics, ‖e‖ decreases at every instant for any
/// initial pose if lo < d̂*/d* < hi.
pub fn d_star_ratio_interval(gamma_bar: f64) -> (f64, f64) {
    let g2 = g_squared(gamma_bar);
    let r = (g2 + 1.0).sqrt();
    (1.0 + 2.0 * (1.0 - r) / g2, 1.0 + 2.0 * (1.0 + r) / g2)
}

/// γ̄ = tan ψ of the camera: the largest ‖(x, y)‖ of a normalized image point, reached at
/// an image corner (through the configured Â).
pub fn vision_tangent(camera: &Intrinsics, size: (u32, u32)) -> f64 {
    let (w, h) = (size.0 as f64, size.1 as f64);
    [(0.0, 0.0), (w, 0.0), (0.0, h), (w, h)]
        .iter()
        .map(|&(u, v)| camera.normalize(nalgebra::Vector2::new(u, v)).norm())
        .fold(0.0, f64::max)
}

/// δA = Â⁻¹ A (eq. 25), from the configured (estimated) and the true intrinsics.
pub fn delta_a(estimated: &Intrinsics, truth: &Intrinsics) -> Matrix3<f64> {
    estimated.inverse_matrix() * truth.matrix()
}

/// The set {ν > 0 : K (a ν + |1 − ν|)² < c ν}, the shape shared by (38), (42) and (50).
/// The left side minus the right is convex in ν, so the set is one open interval (or empty).
/// Each half-line is a quadratic c₂ν² + c₁ν + c₀ < 0 (eq. 48) with s = sign(1 − ν):
/// c₂ = K (a − s)², c₁ = 2 s K (a − s) − c, c₀ = K.
pub fn nu_interval(a: f64, k: f64, c: f64) -> Option<(f64, f64)> {
    if !(a.is_finite() && k.is_finite() && c.is_finite()) || k <= 0.0 || c <= 0.0 {
        return None;
    }
    let mut lo = f64::INFINITY;
    let mut hi = 0.0f64;
    for (s, range) in [(1.0, (0.0, 1.0)), (-1.0, (1.0, f64::INFINITY))] {
        let (c2, c1, c0) = (k * (a - s) * (a - s), 2.0 * s * k * (a - s) - c, k);
        let roots = if c2 <= 1e-15 * k {
            // Linear: c₁ν + c₀ < 0.
            (c1 < 0.0).then(|| (-c0 / c1, f64::INFINITY))
        } else {
            let disc = c1 * c1 - 4.0 * c0 * c2;
            (disc > 0.0).then(|| ((-c1 - disc.sqrt()) / (2.0 * c2), (-c1 + disc.sqrt()) / (2.0 * c2)))
        };
        if let Some((r0, r1)) = roots {
            let (b0, b1) = (r0.max(range.0), r1.min(range.1));
            if b0 < b1 {
                lo = lo.min(b0);
                hi = hi.max(b1);
            }
        }
    }
    (lo < hi).then_some((lo, hi))
}

/// Theorem 1, conditions (34): necessary and sufficient for local asymptotic stability.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Theorem1 {
    /// α̂_u / α_u.
    pub alpha_u_ratio: f64,
    /// α̂_v / α_v.
    pub alpha_v_ratio: f64,
    /// d̂* / d*, when d* is known.
    pub d_ratio: Option<f64>,
}

impl Theorem1 {
    /// Evaluates (34).
    pub fn new(estimated: &Intrinsics, truth: &Intrinsics, d_ratio: Option<f64>) -> Self {
        Theorem1 {
            alpha_u_ratio: estimated.fx / truth.fx,
            alpha_v_ratio: estimated.fy / truth.fy,
            d_ratio,
        }
    }

    /// Whether all of (34) hold.
    pub fn holds(&self) -> bool {
        self.alpha_u_ratio > 0.0 && self.alpha_v_ratio > 0.0 && self.d_ratio.is_none_or(|r| r > 0.0)
    }
}

/// The quantities of Theorem 2 and Corollary 1 that depend on δA only.
#[derive(Debug, Clone, Copy, PartialEq)]
struct CalibrationErrorTerms {
    /// σ of eq. (35): λ_min(δA₁₁ + δA₁₁ᵀ).
    sigma: f64,
    /// ‖δA₁₁‖ (spectral norm throughout).
    a11: f64,
    /// ‖δp₀‖.
    p0: f64,
    /// σ₂ of eq. (37).
    sigma2: f64,
}

fn calibration_error_terms(da: &Matrix3<f64>) -> CalibrationErrorTerms {
    let (ru, rv, b) = (da[(0, 0)], da[(1, 1)], da[(0, 1)]);
    let sigma = ru + rv - ((ru - rv).powi(2) + b * b).sqrt();
    let a11 = spectral_norm(Matrix2::new(ru, b, 0.0, rv));
    let p0 = Vector2::new(da[(0, 2)], da[(1, 2)]).norm();
    let sigma2 = sigma + 1.0 - ((sigma - 1.0).powi(2) + p0 * p0).sqrt();
    CalibrationErrorTerms { sigma, a11, p0, sigma2 }
}

/// ‖M‖₂, the spectral norm used throughout Section V.
fn spectral_norm(m: Matrix2<f64>) -> f64 {
    m.svd(false, false).singular_values.max()
}

/// Theorem 2 (35–38) made independent of the rotation axis by its worst case,
/// μ = 1/‖δA u‖ ≤ 1/σ_min(δA).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Theorem2 {
    /// σ (35).
    pub sigma: f64,
    /// σ₁ (36).
    pub sigma1: f64,
    /// σ₂ (37).
    pub sigma2: f64,
    /// The largest μ over rotation axes.
    pub mu_max: f64,
    /// ν interval of (38), when (35–37) hold.
    pub interval: Option<(f64, f64)>,
}

/// Evaluates Theorem 2 at vision tangent γ̄.
pub fn theorem_2(da: &Matrix3<f64>, gamma_bar: f64) -> Theorem2 {
    let p = calibration_error_terms(da);
    let sv = da.svd(false, false).singular_values;
    let (da_norm, mu_max) = (sv.max(), 1.0 / sv.min());
    let i_minus = (Matrix3::identity() - da).svd(false, false).singular_values.max();
    let sigma1 = p.sigma + 1.0 - ((p.sigma - 1.0).powi(2) + i_minus * i_minus * (1.0 + gamma_bar * gamma_bar)).sqrt();
    let ok = p.sigma > 0.0 && sigma1 > 0.0 && p.sigma2 > 0.0;
    let interval = ok
        .then(|| {
            nu_interval(
                i_minus,
                mu_max * da_norm * da_norm * g_squared(gamma_bar),
                sigma1 * p.sigma2,
            )
        })
        .flatten();
    Theorem2 {
        sigma: p.sigma,
        sigma1,
        sigma2: p.sigma2,
        mu_max,
        interval,
    }
}

/// Corollary 1 (40–42) and the ν interval of (48–49).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Corollary1 {
    /// σ (40).
    pub sigma: f64,
    /// σ₂ (37).
    pub sigma2: f64,
    /// σ₃ (41).
    pub sigma3: f64,
    /// k₁ = ‖I₂ − δA₁₁‖ + ‖δp₀‖.
    pub k1: f64,
    /// k₂ as used (see the module notes).
    pub k2: f64,
    /// k₂ as printed, ‖δA₁₁‖ + √(1 + ‖δp₀‖²).
    pub k2_printed: f64,
    /// σ′ = σ_min(δA₁₁)².
    pub sigma_prime: f64,
    /// ν interval of (49), when (40) and (41) hold.
    pub interval: Option<(f64, f64)>,
}

/// Evaluates Corollary 1 at vision tangent γ̄.
pub fn corollary_1(da: &Matrix3<f64>, gamma_bar: f64) -> Corollary1 {
    let p = calibration_error_terms(da);
    let (ru, rv, b) = (da[(0, 0)], da[(1, 1)], da[(0, 1)]);
    let d11 = Matrix2::new(ru, b, 0.0, rv);
    let k1 = spectral_norm(Matrix2::identity() - d11) + p.p0;
    let k2 = spectral_norm(Matrix2::new(p.a11, p.p0, 0.0, 1.0));
    let k2_printed = p.a11 + (1.0 + p.p0 * p.p0).sqrt();
    let (k3, k4) = (ru * ru + rv * rv, b * b);
    let sigma_prime = 0.5 * (k3 + k4 - ((k3 + k4).powi(2) - 4.0 * ru * ru * rv * rv).max(0.0).sqrt());
    let sigma3 = p.sigma + 1.0 - ((p.sigma - 1.0).powi(2) + k1 * k1 * (1.0 + gamma_bar * gamma_bar)).sqrt();
    let under = sigma_prime + 1.0 - ((sigma_prime - 1.0).powi(2) + 4.0 * p.a11 * p.a11 * p.p0 * p.p0).sqrt();
    let ok = p.sigma > 0.0 && sigma3 > 0.0 && p.sigma2 > 0.0 && under > 0.0;
    let interval = ok
        .then(|| {
            let k = std::f64::consts::SQRT_2 * k2 * k2 * g_squared(gamma_bar) / under.sqrt();
            nu_interval(k1, k, p.sigma2 * sigma3)
        })
        .flatten();
    Corollary1 {
        sigma: p.sigma,
        sigma2: p.sigma2,
        sigma3,
        k1,
        k2,
        k2_printed,
        sigma_prime,
        interval,
    }
}

/// Q(e) = L L̂⁻¹ E of eq. (32) at the state with the reference point at normalized m (true),
/// rotation θu (true, ‖u‖ = 1) and ν = (d̂*/d*)‖δA⁻ᵀn*‖, for δA = Â⁻¹A.
///
/// L is eq. (21) at the true state, L̂ the same matrix at the measured state (m̂ = δA m,
/// û = δA u/‖δA u‖, θ̂ = θ, ρ̂₁ d̂* = ν ρ₁ d* by eqs. 28–30), E of eq. (31). L̂⁻¹ is the exact
/// inverse; the law (23) writes I₃ for L̂_ω⁻¹, which gives the same screw (eq. 24) and hence
/// the same closed loop. ρ₁ and d* cancel and are set to 1.
pub fn q_matrix(da: &Matrix3<f64>, m: Vector2<f64>, u: &Vector3<f64>, theta: f64, nu: f64) -> Matrix6<f64> {
    let mh = da * Vector3::new(m.x, m.y, 1.0);
    let m_hat = Vector2::new(mh.x, mh.y);
    let du = da * u;
    let (mu, u_hat) = (1.0 / du.norm(), du.normalize());
    let l_v = |m: Vector2<f64>| Matrix3::new(-1.0, 0.0, m.x, 0.0, -1.0, m.y, 0.0, 0.0, -1.0);
    let l_v_inv = |m: Vector2<f64>| Matrix3::new(-1.0, 0.0, -m.x, 0.0, -1.0, -m.y, 0.0, 0.0, -1.0);

    let mut l = Matrix6::zeros();
    l.fixed_view_mut::<3, 3>(0, 0).copy_from(&l_v(m));
    l.fixed_view_mut::<3, 3>(0, 3).copy_from(&l_v_omega(m));
    l.fixed_view_mut::<3, 3>(3, 3).copy_from(&l_omega(u, theta));

    let lw_hat_inv = l_omega_inverse(&u_hat, theta);
    let top_left = l_v_inv(m_hat) * nu;
    let mut l_hat_inv = Matrix6::zeros();
    l_hat_inv.fixed_view_mut::<3, 3>(0, 0).copy_from(&top_left);
    l_hat_inv
        .fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&(-top_left * l_v_omega(m_hat) * lw_hat_inv));
    l_hat_inv.fixed_view_mut::<3, 3>(3, 3).copy_from(&lw_hat_inv);

    let mut e = Matrix6::zeros();
    e.fixed_view_mut::<2, 2>(0, 0).copy_from(&da.fixed_view::<2, 2>(0, 0));
    e[(2, 2)] = 1.0;
    e.fixed_view_mut::<3, 3>(3, 3).copy_from(&(da * mu));
    l * l_hat_inv * e
}

/// One state of the numerical check: reference point m (true), axis u, angle θ.
#[derive(Debug, Clone, Copy)]
struct State {
    m: Vector2<f64>,
    u: Vector3<f64>,
    theta: f64,
}

/// The radical inverse of `i` in base `b` (Halton sequence): deterministic, well spread.
fn halton(mut i: u64, b: u64) -> f64 {
    let (mut f, mut r) = (1.0, 0.0);
    while i > 0 {
        f /= b as f64;
        r += f * (i % b) as f64;
        i /= b;
    }
    r
}

/// States with ‖m‖ ≤ γ̄ (a quarter of them on the border, where the bounds bite), u on
/// the sphere and θ ∈ [0, π).
fn states(gamma_bar: f64, n: usize) -> Vec<State> {
    (1..=n as u64)
        .map(|i| {
            let rad = if i % 4 == 0 { 1.0 } else { halton(i, 2).sqrt() };
            let phi = std::f64::consts::TAU * halton(i, 3);
            let z = 2.0 * halton(i, 5) - 1.0;
            let az = std::f64::consts::TAU * halton(i, 7);
            let s = (1.0 - z * z).sqrt();
            State {
                m: Vector2::new(phi.cos(), phi.sin()) * (gamma_bar * rad),
                u: Vector3::new(s * az.cos(), s * az.sin(), z),
                theta: std::f64::consts::PI * 0.999 * halton(i, 11),
            }
        })
        .collect()
}

fn positive_everywhere(da: &Matrix3<f64>, states: &[State], nu: f64) -> bool {
    states.iter().all(|s| {
        let q = q_matrix(da, s.m, &s.u, s.theta, nu);
        Cholesky::new(q + q.transpose()).is_some()
    })
}

/// The ν interval over which Q(e) + Q(e)ᵀ is positive definite at every one of `samples`
/// sampled states inside the vision angle γ̄ (a numerical counterpart of Theorem 2: ‖e‖
/// decreases at every instant). The set is an interval for each state (positivity is convex
/// in ν since Q is affine in ν), hence for all of them; its ends are found by bisection.
pub fn numeric_nu_interval(da: &Matrix3<f64>, gamma_bar: f64, samples: usize) -> Option<(f64, f64)> {
    let states = states(gamma_bar, samples);
    let grid: Vec<f64> = (0..=240).map(|k| 10f64.powf(-2.0 + 4.0 * k as f64 / 240.0)).collect();
    let pass: Vec<bool> = grid.iter().map(|&nu| positive_everywhere(da, &states, nu)).collect();
    let first = pass.iter().position(|&p| p)?;
    let last = pass.iter().rposition(|&p| p)?;
    let bisect = |mut bad: f64, mut good: f64| {
        for _ in 0..40 {
            let mid = (bad * good).sqrt();
            if positive_everywhere(da, &states, mid) {
                good = mid;
            } else {
                bad = mid;
            }
        }
        good
    };
    let lo = if first == 0 {
        grid[0]
    } else {
        bisect(grid[first - 1], grid[first])
    };
    let hi = if last == grid.len() - 1 {
        grid[last]
    } else {
        bisect(grid[last + 1], grid[last])
    };
    Some((lo, hi))
}

#[cfg(test)]
#[path = "analysis_tests.rs"]
mod tests;
