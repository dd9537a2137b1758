//! The Euclidean homography with the plane's normal held fixed: H = R + t_{d*} n*ᵀ
//! (paper eq. 6) with n* a constant of the run, fitted over R and t_{d*} only — six
//! degrees of freedom instead of the projective homography's eight.
//!
//! Why: the target is static and the desired view fixed, so n* (π's normal in the desired
//! frame) is the same on every frame of a run (DESIGN.md, "What a run knows"). Estimating
//! it again from each frame spends two degrees of freedom on the noise of that frame.
//!
//! Method: Gauss–Newton on the transfer error in the current image, in pixels — the error
//! homography.rs minimizes, now over the constrained model. With m*ᵢ the desired
//! normalized points, x_i = R m*ᵢ + t_{d*} wᵢ (wᵢ = n*ᵀm*ᵢ, so that x_i ∝ H m*ᵢ) and
//! p̂ᵢ = A π(x_i) (eqs. 3–4). R is updated on the left, R ← exp([δθ]×) R, so
//! ∂x/∂δθ = −[R m*ᵢ]×, and ∂x/∂t_{d*} = wᵢ I. Seeded from a decomposition of the
//! unconstrained estimate (decomposition.rs), a few steps converge.
//!
//! Everything is on fixed-size stack storage.

use nalgebra::{Matrix2, Matrix3, Matrix3x2, Matrix6x2, Rotation3, Vector2, Vector3, Vector6};

use super::camera::Intrinsics;
use super::points::selects;
use super::points::PointSet;

/// (R, t_{d*}) of H = R + t_{d*} n*ᵀ for a fixed n*, and the fit's figures.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FixedNormalFit {
    /// Rotation with x = R x* + t.
    pub r: Matrix3<f64>,
    /// t / d*, in the current frame.
    pub t_over_d: Vector3<f64>,
    /// The sum of squared transfer errors over the fitted points, px².
    pub cost_px2: f64,
    /// Gauss–Newton steps taken.
    pub iterations: u32,
}

impl FixedNormalFit {
    /// H = R + t_{d*} n*ᵀ.
    pub fn h(&self, n_star: &Vector3<f64>) -> Matrix3<f64> {
        self.r + self.t_over_d * n_star.transpose()
    }
}

/// A point's transfer residual (px) and the rows of ∂p/∂x (A₂ · [[1/z, 0, −u/z],
/// [0, 1/z, −v/z]], A₂ the 2×2 upper part of A), with R m*ᵢ and wᵢ = n*ᵀm*ᵢ.
struct PointRows {
    residual: Vector2<f64>,
    a: Vector3<f64>,
    b: Vector3<f64>,
    rm: Vector3<f64>,
    w: f64,
    ms: Vector3<f64>,
}

impl PointRows {
    /// The two rows of ∂p/∂(δθ, t_{d*}): ∂x/∂δθ = −[R m*]×, ∂x/∂t = w I, and a row aᵀ of
    /// ∂p/∂x times −[R m*]× is (R m* × a)ᵀ.
    #[inline(always)]
    fn jacobian_rows(&self) -> ([f64; 6], [f64; 6]) {
        let (ra, rb, w) = (self.rm.cross(&self.a), self.rm.cross(&self.b), self.w);
        let (a, b) = (&self.a, &self.b);
        (
            [ra.x, ra.y, ra.z, w * a.x, w * a.y, w * a.z],
            [rb.x, rb.y, rb.z, w * b.x, w * b.y, w * b.z],
        )
    }
}

/// The Gauss–Newton normal equations JᵀJ δ = Jᵀr over the six parameters, JᵀJ's lower
/// triangle packed column by column. Solved here rather than through a `Matrix6`:
/// nalgebra's general Cholesky and triangular solves took a fifth of the step with n*
/// fixed (perf, `control_step/full_fixed_normal/8`), and the steady frame solves once.
#[derive(Clone, Copy, Default)]
struct NormalEquations6 {
    lower: [f64; 21],
    g: [f64; 6],
}

/// Where (r, c), r ≥ c, lies in the packed lower triangle.
#[inline(always)]
const fn packed(r: usize, c: usize) -> usize {
    6 * c - c * (c.saturating_sub(1)) / 2 + r - c
}

impl NormalEquations6 {
    #[inline(always)]
    fn add_row(&mut self, j: &[f64; 6], e: f64) {
        let mut k = 0;
        for c in 0..6 {
            self.g[c] += j[c] * e;
            for r in c..6 {
                self.lower[k] += j[r] * j[c];
                k += 1;
            }
        }
    }

    /// JᵀJ = L D Lᵀ with L unit lower triangular; None unless positive definite. Without
    /// square roots, and with one reciprocal per column: the factor is a chain of six
    /// dependent columns, and a square root and a division in each were most of its time.
    /// (Triangular loops read best with their indices.)
    #[allow(clippy::needless_range_loop)]
    fn factor(&self) -> Option<Factor6> {
        let mut f = Factor6 {
            l: [[0.0; 6]; 6],
            inv_d: [0.0; 6],
        };
        // w[r][k] = L(r, k) D(k), kept for the dot products of later columns.
        let mut w = [[0.0f64; 6]; 6];
        for c in 0..6 {
            let mut d = self.lower[packed(c, c)];
            for k in 0..c {
                d -= w[c][k] * f.l[c][k];
            }
            if !(d > 0.0) {
                return None;
            }
            let inv = 1.0 / d;
            f.inv_d[c] = inv;
            for r in c + 1..6 {
                let mut x = self.lower[packed(r, c)];
                for k in 0..c {
                    x -= w[r][k] * f.l[c][k];
                }
                w[r][c] = x;
                f.l[r][c] = x * inv;
            }
        }
        Some(f)
    }
}

/// The factor L D Lᵀ of [`NormalEquations6`]: L's strict lower part and D⁻¹.
struct Factor6 {
    l: [[f64; 6]; 6],
    inv_d: [f64; 6],
}

/// x with L D Lᵀ x = b: L y = b, then Lᵀ x = D⁻¹ y.
fn solve_factored(f: &Factor6, b: [f64; 6]) -> [f64; 6] {
    let (l, mut y) = (&f.l, b);
    for r in 1..6 {
        for k in 0..r {
            y[r] -= l[r][k] * y[k];
        }
    }
    for r in (0..6).rev() {
        y[r] *= f.inv_d[r];
        for k in r + 1..6 {
            y[r] -= l[k][r] * y[k];
        }
    }
    y
}

/// A step below this (in radians and units of t_{d*}) ends the iteration.
pub const CONVERGED_STEP: f64 = 1e-12;

/// Gauss–Newton steps of the fit with n* held fixed, from the decomposition's seed. Two
/// give the estimation study's screw errors within 0.5 % of three's; one is not enough (the
/// unconverged cost then counts as evidence against a true prior).
pub const FIXED_NORMAL_ITERATIONS: u32 = 2;

/// The points and the fixed normal of one fit.
#[derive(Debug, Clone, Copy)]
pub struct FixedNormal<'a> {
    /// Â.
    pub camera: &'a Intrinsics,
    /// The desired points, normalized coordinates (m*ᵢ).
    pub desired: &'a PointSet,
    /// The current points, pixels.
    pub current_px: &'a PointSet,
    /// The points to fit (bit i ⇔ point i).
    pub mask: u64,
    /// n*, unit, in the desired frame.
    pub n_star: Vector3<f64>,
}

impl FixedNormal<'_> {
    /// Point `i`'s transfer residual (px) at (r, t) and what its Jacobians are made of.
    /// None if the point falls behind the camera.
    #[inline(always)]
    fn rows(&self, i: usize, r: &Matrix3<f64>, t: &Vector3<f64>) -> Option<PointRows> {
        let camera = self.camera;
        let ms = self.desired.homogeneous(i);
        let w = self.n_star.dot(&ms);
        let rm = r * ms;
        let x = rm + t * w;
        if !(x.z > 0.0) {
            return None;
        }
        let iz = 1.0 / x.z;
        let (u, v) = (x.x * iz, x.y * iz);
        let residual = self.current_px.xy[i] - camera.project_normalized(Vector2::new(u, v));
        let a = Vector3::new(
            camera.fx * iz,
            camera.skew * iz,
            -(camera.fx * u + camera.skew * v) * iz,
        );
        let b = Vector3::new(0.0, camera.fy * iz, -camera.fy * v * iz);
        Some(PointRows {
            residual,
            a,
            b,
            rm,
            w,
            ms,
        })
    }

    /// Point `i`'s transfer residual (px) at (r, t) alone (the cost of a step, without its
    /// Jacobians). None if the point falls behind the camera.
    fn residual(&self, i: usize, r: &Matrix3<f64>, t: &Vector3<f64>) -> Option<Vector2<f64>> {
        let ms = self.desired.homogeneous(i);
        let x = r * ms + t * self.n_star.dot(&ms);
        if !(x.z > 0.0) {
            return None;
        }
        Some(self.current_px.xy[i] - self.camera.project_normalized(Vector2::new(x.x / x.z, x.y / x.z)))
    }

    fn fitted(&self, i: usize) -> bool {
        i < self.desired.len.min(self.current_px.len) && selects(self.mask, i)
    }

    /// The transfer residuals' cost and, when `normal` is given, the Gauss–Newton normal
    /// equations at (r, t), added to, and with them `cross`'s terms for n*; None if a point
    /// falls behind the camera.
    fn evaluate(
        &self,
        r: &Matrix3<f64>,
        t: &Vector3<f64>,
        mut normal: Option<&mut NormalEquations6>,
        mut cross: Option<&mut NormalCross<'_>>,
    ) -> Option<f64> {
        let mut cost = 0.0;
        for i in (0..self.desired.len).filter(|&i| self.fitted(i)) {
            match normal.as_deref_mut() {
                None => cost += self.residual(i, r, t)?.norm_squared(),
                Some(ne) => {
                    let p = self.rows(i, r, t)?;
                    cost += p.residual.norm_squared();
                    let (ja, jb) = p.jacobian_rows();
                    ne.add_row(&ja, p.residual.x);
                    ne.add_row(&jb, p.residual.y);
                    if let Some(c) = cross.as_deref_mut() {
                        c.add(&p, t, &ja, &jb);
                    }
                }
            }
        }
        cost.is_finite().then_some(cost)
    }

    /// What this frame says about n* at a fit (R, t_{d*}) with n* fixed: the information
    /// (px⁻², times the noise variance) and the gradient of the cost over two coordinates α
    /// of n* with ∂n*/∂α = `dn_dalpha`, R and t_{d*} eliminated (the Schur complement of
    /// the full 8-parameter normal equations: R and t are this frame's own, n* is the run's).
    /// A Gauss–Newton step for n* alone is δα = Λ⁻¹ g. None if a point is behind the camera.
    pub fn normal_information(&self, fit: &FixedNormalFit, dn_dalpha: &Matrix3x2<f64>) -> Option<NormalInformation> {
        let (mut a, mut cross) = (NormalEquations6::default(), NormalCross::new(dn_dalpha));
        self.evaluate(&fit.r, &fit.t_over_d, Some(&mut a), Some(&mut cross))?;
        cross.eliminate(&a.factor()?, &a.g)
    }

    /// As [`FixedNormal::fit_until`], and with it [`FixedNormal::normal_information`] at the
    /// seed, from the fit's own first pass and factor: eliminating R and t_{d*} from the
    /// Gauss–Newton model at the seed gives n*'s step of the joint 8-parameter step, as at
    /// the fit, without a pass of its own. Without `dn_dalpha`, the plain fit and no
    /// information.
    pub fn fit_informed(
        &self,
        r0: &Matrix3<f64>,
        t0: &Vector3<f64>,
        iterations: u32,
        settled: f64,
        dn_dalpha: Option<&Matrix3x2<f64>>,
    ) -> Option<(FixedNormalFit, Option<NormalInformation>)> {
        let Some(dn_dalpha) = dn_dalpha else {
            return Some((self.fit_from(r0, t0, iterations, settled, None)?, None));
        };
        let mut cross = NormalCross::new(dn_dalpha);
        let mut information = None;
        let fit = self.fit_from(r0, t0, iterations, settled, Some((&mut cross, &mut information)))?;
        Some((fit, information))
    }

    /// Fits (R, t_{d*}) from the seed (r0, t0) in at most `iterations` Gauss–Newton steps;
    /// a step that does not lower the cost is not taken. None when the seed puts a point
    /// behind the camera or the normal equations are singular (fewer than three points in
    /// general position).
    pub fn fit(&self, r0: &Matrix3<f64>, t0: &Vector3<f64>, iterations: u32) -> Option<FixedNormalFit> {
        self.fit_until(r0, t0, iterations, CONVERGED_STEP)
    }

    /// As [`FixedNormal::fit`], ending after a step smaller than `settled` (radians and units
    /// of t_{d*}).
    pub fn fit_until(
        &self,
        r0: &Matrix3<f64>,
        t0: &Vector3<f64>,
        iterations: u32,
        settled: f64,
    ) -> Option<FixedNormalFit> {
        self.fit_from(r0, t0, iterations, settled, None)
    }

    /// The Gauss–Newton iteration; with `informed`, n*'s information at the seed is
    /// eliminated from the first pass's normal equations into its second member.
    fn fit_from(
        &self,
        r0: &Matrix3<f64>,
        t0: &Vector3<f64>,
        iterations: u32,
        settled: f64,
        informed: Option<(&mut NormalCross<'_>, &mut Option<NormalInformation>)>,
    ) -> Option<FixedNormalFit> {
        // Three points give six equations for the six unknowns.
        if (self.mask & self.current_px.valid & self.desired.valid).count_ones() < 3 {
            return None;
        }
        let (mut r, mut t) = (*r0, *t0);
        let mut ne = NormalEquations6::default();
        let (mut cross, mut information) = match informed {
            Some((c, i)) => (Some(c), Some(i)),
            None => (None, None),
        };
        let mut cost = self.evaluate(&r, &t, Some(&mut ne), cross.as_deref_mut())?;
        let mut taken = 0;
        for k in 0..iterations {
            let l = ne.factor()?;
            let delta = Vector6::from(solve_factored(&l, ne.g));
            if !delta.iter().all(|v| v.is_finite()) {
                return None;
            }
            if let (Some(c), Some(out)) = (cross.take(), information.take()) {
                *out = c.eliminate(&l, &ne.g);
            }
            let r_next = Rotation3::from_scaled_axis(Vector3::new(delta[0], delta[1], delta[2])).into_inner() * r;
            let t_next = t + Vector3::new(delta[3], delta[4], delta[5]);
            let converged = delta.norm() < settled;
            ne = NormalEquations6::default();
            // After the last step, or one that settles the fit, no normal equations are used:
            // the cost is enough.
            let normal = (k + 1 < iterations && !converged).then_some(&mut ne);
            match self.evaluate(&r_next, &t_next, normal, None) {
                Some(c) if c <= cost => {
                    (r, t, cost) = (r_next, t_next, c);
                    taken += 1;
                }
                _ => break,
            }
            if converged {
                break;
            }
        }
        Some(FixedNormalFit {
            r,
            t_over_d: t,
            cost_px2: cost,
            iterations: taken,
        })
    }
}

/// n*'s information and gradient over its two coordinates α (see
/// [`FixedNormal::normal_information`]).
pub type NormalInformation = (Matrix2<f64>, Vector2<f64>);

/// What a pass over the points says about n* beside the six parameters' normal equations:
/// the cross terms C = Jᵀ J_n with n*'s coordinates α, J_nᵀ J_n and J_nᵀ r.
struct NormalCross<'d> {
    dn_dalpha: &'d Matrix3x2<f64>,
    c: Matrix6x2<f64>,
    n: Matrix2<f64>,
    gn: Vector2<f64>,
}

impl<'d> NormalCross<'d> {
    fn new(dn_dalpha: &'d Matrix3x2<f64>) -> Self {
        Self {
            dn_dalpha,
            c: Matrix6x2::zeros(),
            n: Matrix2::zeros(),
            gn: Vector2::zeros(),
        }
    }

    /// One point, with its rows `ja`, `jb` of the six parameters at translation `t`.
    #[inline(always)]
    fn add(&mut self, p: &PointRows, t: &Vector3<f64>, ja: &[f64; 6], jb: &[f64; 6]) {
        // x = R m* + t (n*ᵀ m*): ∂x/∂α = t vᵀ with v = (∂n*/∂α)ᵀ m*, and ∂p/∂x has the rows
        // a, b; so the point's 2×2 J_n = u vᵀ with u = (a·t, b·t), of rank one.
        let v = self.dn_dalpha.transpose() * p.ms;
        let (u0, u1) = (p.a.dot(t), p.b.dot(t));
        for k in 0..6 {
            let q = ja[k] * u0 + jb[k] * u1;
            self.c[(k, 0)] += q * v.x;
            self.c[(k, 1)] += q * v.y;
        }
        self.n += v * v.transpose() * (u0 * u0 + u1 * u1);
        self.gn += v * (u0 * p.residual.x + u1 * p.residual.y);
    }

    /// R and t_{d*} eliminated through the factor `l` of their JᵀJ and their Jᵀr `g`:
    /// Λ = N − Cᵀ A⁻¹ C and g_n − Cᵀ A⁻¹ g.
    fn eliminate(&self, l: &Factor6, g: &[f64; 6]) -> Option<NormalInformation> {
        let a_inv_c = Matrix6x2::from_columns(&[
            Vector6::from(solve_factored(l, self.c.column(0).into())),
            Vector6::from(solve_factored(l, self.c.column(1).into())),
        ]);
        let information = self.n - self.c.transpose() * a_inv_c;
        let gradient = self.gn - a_inv_c.transpose() * Vector6::from(*g);
        (information.iter().chain(gradient.iter()).all(|v| v.is_finite())).then_some((information, gradient))
    }
}

#[cfg(test)]
#[path = "fixed_normal_tests.rs"]
mod tests;
