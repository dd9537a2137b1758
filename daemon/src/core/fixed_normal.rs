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

use nalgebra::{Matrix2, Matrix2x3, Matrix3, Matrix3x2, Matrix6, Matrix6x2, Rotation3, Vector2, Vector3, Vector6};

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

/// One point's part of the fit: residual and Jacobians (see [`FixedNormal::point`]).
struct PointTerms {
    residual: Vector2<f64>,
    j: nalgebra::Matrix2x6<f64>,
    dp_dx: Matrix2x3<f64>,
    ms: Vector3<f64>,
}

/// A step below this (in radians and units of t_{d*}) ends the iteration.
const CONVERGED_STEP: f64 = 1e-12;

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
    /// Point `i`'s transfer residual (px) at (r, t) and its Jacobians: ∂p/∂(δθ, t_{d*})
    /// (2×6) and ∂p/∂x (2×3), with R m*ᵢ and m*ᵢ. None if the point falls behind the camera.
    fn point(&self, i: usize, r: &Matrix3<f64>, t: &Vector3<f64>) -> Option<PointTerms> {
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
        // ∂p/∂x = A₂ · [[1/z, 0, −u/z], [0, 1/z, −v/z]], A₂ the 2×2 upper part of A.
        let (a, b) = (
            Vector3::new(
                camera.fx * iz,
                camera.skew * iz,
                -(camera.fx * u + camera.skew * v) * iz,
            ),
            Vector3::new(0.0, camera.fy * iz, -camera.fy * v * iz),
        );
        let dp_dx = Matrix2x3::from_rows(&[a.transpose(), b.transpose()]);
        // ∂x/∂δθ = −[R m*]×, ∂x/∂t = w I; a row aᵀ of ∂p/∂x times −[R m*]× is (R m* × a)ᵀ.
        let (ra, rb) = (rm.cross(&a), rm.cross(&b));
        let j = nalgebra::Matrix2x6::new(
            ra.x,
            ra.y,
            ra.z,
            w * a.x,
            w * a.y,
            w * a.z,
            rb.x,
            rb.y,
            rb.z,
            w * b.x,
            w * b.y,
            w * b.z,
        );
        Some(PointTerms { residual, j, dp_dx, ms })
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
    /// equations (JᵀJ, Jᵀr) at (r, t), added to; None if a point falls behind the camera.
    fn evaluate(
        &self,
        r: &Matrix3<f64>,
        t: &Vector3<f64>,
        normal: Option<(&mut Matrix6<f64>, &mut Vector6<f64>)>,
    ) -> Option<f64> {
        let mut cost = 0.0;
        // JᵀJ's lower triangle, column by column, and Jᵀr: two rows of J a point.
        let (mut lower, mut g) = ([0.0; 21], [0.0; 6]);
        for i in (0..self.desired.len).filter(|&i| self.fitted(i)) {
            if normal.is_none() {
                cost += self.residual(i, r, t)?.norm_squared();
                continue;
            }
            let p = self.point(i, r, t)?;
            cost += p.residual.norm_squared();
            for row in 0..2 {
                let (j, e) = (p.j.row(row), p.residual[row]);
                let mut k = 0;
                for c in 0..6 {
                    g[c] += j[c] * e;
                    for r in c..6 {
                        lower[k] += j[r] * j[c];
                        k += 1;
                    }
                }
            }
        }
        if let Some((jtj, jtr)) = normal {
            *jtr += Vector6::from_column_slice(&g);
            let mut k = 0;
            for c in 0..6 {
                for r in c..6 {
                    jtj[(r, c)] += lower[k];
                    if r != c {
                        jtj[(c, r)] += lower[k];
                    }
                    k += 1;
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
    pub fn normal_information(
        &self,
        fit: &FixedNormalFit,
        dn_dalpha: &Matrix3x2<f64>,
    ) -> Option<(Matrix2<f64>, Vector2<f64>)> {
        let (mut a, mut c, mut n) = (Matrix6::zeros(), Matrix6x2::zeros(), Matrix2::zeros());
        let (mut ga, mut gn) = (Vector6::zeros(), Vector2::zeros());
        for i in (0..self.desired.len).filter(|&i| self.fitted(i)) {
            let p = self.point(i, &fit.r, &fit.t_over_d)?;
            // x = R m* + t (n*ᵀ m*): ∂x/∂α = t m*ᵀ ∂n*/∂α.
            let j_n = p.dp_dx * fit.t_over_d * (p.ms.transpose() * dn_dalpha);
            a += p.j.transpose() * p.j;
            c += p.j.transpose() * j_n;
            n += j_n.transpose() * j_n;
            ga += p.j.transpose() * p.residual;
            gn += j_n.transpose() * p.residual;
        }
        let a_inv_c = a.cholesky()?.solve(&c);
        let information = n - c.transpose() * a_inv_c;
        let gradient = gn - a_inv_c.transpose() * ga;
        (information.iter().chain(gradient.iter()).all(|v| v.is_finite())).then_some((information, gradient))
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
        // Three points give six equations for the six unknowns.
        if (self.mask & self.current_px.valid & self.desired.valid).count_ones() < 3 {
            return None;
        }
        let (mut r, mut t) = (*r0, *t0);
        let mut jtj = Matrix6::zeros();
        let mut jtr = Vector6::zeros();
        let mut cost = self.evaluate(&r, &t, Some((&mut jtj, &mut jtr)))?;
        let mut taken = 0;
        for k in 0..iterations {
            let delta = jtj.cholesky()?.solve(&jtr);
            if !delta.iter().all(|v| v.is_finite()) {
                return None;
            }
            let r_next = Rotation3::from_scaled_axis(Vector3::new(delta[0], delta[1], delta[2])).into_inner() * r;
            let t_next = t + Vector3::new(delta[3], delta[4], delta[5]);
            let converged = delta.norm() < settled;
            jtj.fill(0.0);
            jtr.fill(0.0);
            // After the last step, or one that settles the fit, no normal equations are used:
            // the cost is enough.
            let normal = (k + 1 < iterations && !converged).then_some((&mut jtj, &mut jtr));
            match self.evaluate(&r_next, &t_next, normal) {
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

#[cfg(test)]
mod tests {
    use super::*;

    const K: Intrinsics = Intrinsics {
        fx: 800.0,
        fy: 780.0,
        skew: 1.5,
        cx: 320.0,
        cy: 240.0,
    };

    fn problem<'a>(des: &'a PointSet, cur: &'a PointSet, mask: u64, n_star: Vector3<f64>) -> FixedNormal<'a> {
        FixedNormal {
            camera: &K,
            desired: des,
            current_px: cur,
            mask,
            n_star,
        }
    }

    /// A tilted plane seen from a desired and a current pose, its points in both images.
    fn scene(noise: f64) -> (PointSet, PointSet, Matrix3<f64>, Vector3<f64>, Vector3<f64>) {
        let n_star = Vector3::new(0.2, -0.3, 1.0).normalize();
        let d_star = 0.6;
        // Points on n*ᵀx* = d*: pick (x, y) on a grid, solve for z.
        let mut desired = PointSet::default();
        let mut current = PointSet::default();
        let r = Rotation3::from_scaled_axis(Vector3::new(0.1, -0.25, 0.3)).into_inner();
        let t = Vector3::new(0.05, -0.08, 0.12);
        let mut k = 0;
        for (i, (x, y)) in [
            (-0.1, -0.08),
            (0.1, -0.07),
            (0.09, 0.1),
            (-0.11, 0.09),
            (0.0, 0.02),
            (0.04, -0.05),
        ]
        .into_iter()
        .enumerate()
        {
            let z = (d_star - n_star.x * x - n_star.y * y) / n_star.z;
            let xs = Vector3::new(x, y, z);
            let xc = r * xs + t;
            let jitter = noise * (((i * 7 + 3) % 5) as f64 - 2.0) / 2.0;
            desired.xy[k] = K.normalize(K.project(&xs));
            current.xy[k] = K.project(&xc) + Vector2::new(jitter, -jitter);
            k += 1;
        }
        desired.len = k;
        current.len = k;
        desired.valid = (1 << k) - 1;
        current.valid = desired.valid;
        (desired, current, r, t / d_star, n_star)
    }

    #[test]
    fn exact_points_give_the_true_rotation_and_translation_from_a_rough_seed() {
        let (des, cur, r, t, n) = scene(0.0);
        let r0 = Rotation3::from_scaled_axis(Vector3::new(0.03, 0.02, -0.04)).into_inner() * r;
        let t0 = t + Vector3::new(0.02, -0.01, 0.03);
        let f = problem(&des, &cur, des.valid, n).fit(&r0, &t0, 10).unwrap();
        assert!((f.r - r).norm() < 1e-10, "{}", (f.r - r).norm());
        assert!((f.t_over_d - t).norm() < 1e-10);
        assert!(f.cost_px2 < 1e-16);
    }

    #[test]
    fn the_fitted_homography_is_euclidean_with_the_given_normal() {
        let (des, cur, _, _, n) = scene(0.5);
        let f = problem(&des, &cur, des.valid, n)
            .fit(&Matrix3::identity(), &Vector3::zeros(), 10)
            .unwrap();
        let h = f.h(&n);
        // H − R = t n*ᵀ has rank one along n*: (H − R) v = 0 for v ⟂ n*.
        let v = n.cross(&Vector3::x()).normalize();
        assert!(((h - f.r) * v).norm() < 1e-12);
        assert!((f.r.transpose() * f.r - Matrix3::identity()).norm() < 1e-12);
    }

    #[test]
    fn a_wrong_normal_fits_worse_than_the_true_one() {
        let (des, cur, r, t, n) = scene(0.0);
        let tilted = Rotation3::from_scaled_axis(Vector3::new(0.17, 0.0, 0.0)) * n;
        let good = problem(&des, &cur, des.valid, n).fit(&r, &t, 10).unwrap();
        let bad = problem(&des, &cur, des.valid, tilted).fit(&r, &t, 10).unwrap();
        // 10° on a target spanning ±0.1 m at 0.6 m costs a quarter of a pixel RMS.
        assert!(
            bad.cost_px2 > 0.1 && good.cost_px2 < 1e-16,
            "{} {}",
            bad.cost_px2,
            good.cost_px2
        );
    }

    #[test]
    fn too_few_points_or_a_seed_behind_the_camera_give_none() {
        let (des, cur, r, t, n) = scene(0.0);
        assert!(problem(&des, &cur, 0b11, n).fit(&r, &t, 3).is_none());
        let behind = t - Vector3::new(0.0, 0.0, 10.0);
        assert!(problem(&des, &cur, des.valid, n).fit(&r, &behind, 3).is_none());
    }
}
