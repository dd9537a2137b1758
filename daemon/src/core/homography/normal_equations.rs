//! The normal equations of the homography's DLT and Gauss–Newton steps in block form, and
//! their factorization through the 2×2 Schur complement (one factor serves every later
//! right-hand side).

use nalgebra::{Matrix2, Matrix3, SMatrix, Vector2, Vector3};

use super::{GParams, HomographyError, MAX_CONDITIONING};

/// The 8×8 normal equations of the DLT / Gauss–Newton system, kept in block form.
///
/// Each correspondence contributes the rows (1/w)·[pᵀ, 0, −u qᵀ] and (1/w)·[0, pᵀ, −v qᵀ]
/// with p = (x, y, 1), q = (x, y): the two 3-column blocks share the same Gram matrix M,
/// so the system is solved through the 2×2 Schur complement of diag(M, M) instead of a
/// dense 8×8 factorization. Every block is a weighted sum of the same few monomials of
/// (x, y), so a point adds only those sums (27 of them), and the blocks are assembled once
/// in [`NormalEquations::solve`].
#[derive(Default)]
pub(super) struct NormalEquations {
    /// Σ ω·(xx, xy, yy, x, y, 1), ω = 1/w²: M.
    m: [f64; 6],
    /// Σ ω·u·(xx, xy, yy, x, y): −C_u.
    cu: [f64; 5],
    /// Σ ω·v·(xx, xy, yy, x, y): −C_v.
    cv: [f64; 5],
    /// Σ ω·(u² + v²)·(xx, xy, yy): E.
    e: [f64; 3],
    /// Σ (bu/w)·(x, y, 1), Σ (bv/w)·(x, y, 1).
    ba: [f64; 3],
    bb: [f64; 3],
    /// Σ ((u bu + v bv)/w)·(x, y): −b_c.
    bc: [f64; 2],
}

impl NormalEquations {
    /// Adds one correspondence: desired point `p`, predicted (or measured) image (u, v),
    /// inverse projective depth `iw` = 1/w, and right-hand sides (bu, bv).
    #[inline]
    pub(super) fn add(&mut self, p: &Vector2<f64>, u: f64, v: f64, iw: f64, bu: f64, bv: f64) {
        let om = iw * iw;
        let (x, y) = (p.x, p.y);
        let mono = [x * x, x * y, y * y, x, y];
        let (ou, ov, oe) = (om * u, om * v, om * (u * u + v * v));
        for (k, &t) in mono.iter().enumerate() {
            self.m[k] += om * t;
            self.cu[k] += ou * t;
            self.cv[k] += ov * t;
        }
        self.m[5] += om;
        for (e, &t) in self.e.iter_mut().zip(&mono) {
            *e += oe * t;
        }
        self.add_rhs(p, u, v, iw, bu, bv);
    }

    /// Solves for (h₁ … h₈); returns them with the condition estimate
    /// max(cond M, cond S) (S the Schur complement; cond M as ‖M‖_F‖M⁻¹‖_F), which must stay
    /// below [`MAX_CONDITIONING`].
    pub(super) fn solve(&self) -> Result<(GParams, f64), HomographyError> {
        let (f, cond) = self.factor(true)?;
        Ok((f.apply(self)?, cond))
    }

    /// The right-hand sides only: what a step with an earlier pass's factored matrix needs.
    #[inline]
    pub(super) fn add_rhs(&mut self, p: &Vector2<f64>, u: f64, v: f64, iw: f64, bu: f64, bv: f64) {
        let (x, y) = (p.x, p.y);
        let (ia, ib) = (iw * bu, iw * bv);
        let ic = iw * (u * bu + v * bv);
        self.ba[0] += ia * x;
        self.ba[1] += ia * y;
        self.ba[2] += ia;
        self.bb[0] += ib * x;
        self.bb[1] += ib * y;
        self.bb[2] += ib;
        self.bc[0] += ic * x;
        self.bc[1] += ic * y;
    }

    /// Factors the matrix through the Schur complement. With `conditioning`, also the
    /// condition estimate (three square roots) and its test; without, only positive
    /// definiteness is checked (for a Gauss–Newton step near an estimate whose linear
    /// system passed the test; a step that raised the cost is undone anyway) and the
    /// estimate is NaN. Inlined: returned through memory, the factor made the linear
    /// solve 48 ns slower (criterion `control_step_parts/homography_8_iterations/0`).
    #[inline(always)]
    pub(super) fn factor(&self, conditioning: bool) -> Result<(Factor, f64), HomographyError> {
        let (m, cu, cv, e) = self.matrix_blocks();
        let m = &m;
        // M⁻¹ by cofactors: M is a symmetric 3×3 Gram matrix.
        let c00 = m[(1, 1)] * m[(2, 2)] - m[(1, 2)] * m[(1, 2)];
        let c01 = m[(0, 2)] * m[(1, 2)] - m[(0, 1)] * m[(2, 2)];
        let c02 = m[(0, 1)] * m[(1, 2)] - m[(0, 2)] * m[(1, 1)];
        let c11 = m[(0, 0)] * m[(2, 2)] - m[(0, 2)] * m[(0, 2)];
        let c12 = m[(0, 1)] * m[(0, 2)] - m[(0, 0)] * m[(1, 2)];
        let c22 = m[(0, 0)] * m[(1, 1)] - m[(0, 1)] * m[(0, 1)];
        let det = m[(0, 0)] * c00 + m[(0, 1)] * c01 + m[(0, 2)] * c02;
        if !(det > 0.0) {
            return Err(HomographyError::Degenerate);
        }
        let mi = Matrix3::new(c00, c01, c02, c01, c11, c12, c02, c12, c22) / det;
        let (mi_cu, mi_cv) = (mi * cu, mi * cv);
        let s = e - cu.transpose() * mi_cu - cv.transpose() * mi_cv;
        // 2×2 symmetric: eigenvalues in closed form for the condition, inverse by cofactors.
        let (a, b, d) = (s[(0, 0)], 0.5 * (s[(0, 1)] + s[(1, 0)]), s[(1, 1)]);
        let det_s = a * d - b * b;
        let cond = if conditioning {
            let half_tr = 0.5 * (a + d);
            let rad = (0.25 * (a - d) * (a - d) + b * b).sqrt();
            let (l_max, l_min) = (half_tr + rad, half_tr - rad);
            let cond = (m.norm() * mi.norm()).max(l_max / l_min);
            if !(l_min > 0.0 && cond < MAX_CONDITIONING) {
                return Err(HomographyError::Degenerate);
            }
            cond
        } else {
            // S is positive definite ⇔ a > 0 and det S > 0.
            if !(a > 0.0 && det_s > 0.0) {
                return Err(HomographyError::Degenerate);
            }
            f64::NAN
        };
        let s_inv = Matrix2::new(d, -b, -b, a) / det_s;
        Ok((
            Factor {
                mi,
                cu,
                cv,
                mi_cu,
                mi_cv,
                s_inv,
            },
            cond,
        ))
    }

    /// The matrix blocks M, C_u, C_v, E.
    #[inline(always)]
    fn matrix_blocks(&self) -> (Matrix3<f64>, SMatrix<f64, 3, 2>, SMatrix<f64, 3, 2>, Matrix2<f64>) {
        let [xx, xy, yy, x, y, one] = self.m;
        let m = Matrix3::new(xx, xy, x, xy, yy, y, x, y, one);
        let c = |s: &[f64; 5]| SMatrix::<f64, 3, 2>::new(-s[0], -s[1], -s[1], -s[2], -s[3], -s[4]);
        let e = Matrix2::new(self.e[0], self.e[1], self.e[1], self.e[2]);
        (m, c(&self.cu), c(&self.cv), e)
    }
}

/// The normal matrix factored (M⁻¹, the Schur complement's inverse and the products that
/// share them), to solve for any right-hand side.
pub(super) struct Factor {
    mi: Matrix3<f64>,
    cu: SMatrix<f64, 3, 2>,
    cv: SMatrix<f64, 3, 2>,
    mi_cu: SMatrix<f64, 3, 2>,
    mi_cv: SMatrix<f64, 3, 2>,
    s_inv: Matrix2<f64>,
}

impl Factor {
    /// Solves with the right-hand sides accumulated in `ne`.
    #[inline(always)]
    pub(super) fn apply(&self, ne: &NormalEquations) -> Result<GParams, HomographyError> {
        let (ba, bb, bc) = (Vector3::from(ne.ba), Vector3::from(ne.bb), -Vector2::from(ne.bc));
        let (mi_ba, mi_bb) = (self.mi * ba, self.mi * bb);
        let r = bc - self.cu.transpose() * mi_ba - self.cv.transpose() * mi_bb;
        let hc = self.s_inv * r;
        let ha = mi_ba - self.mi_cu * hc;
        let hb = mi_bb - self.mi_cv * hc;
        let x = GParams::from_column_slice(&[ha.x, ha.y, ha.z, hb.x, hb.y, hb.z, hc.x, hc.y]);
        if x.iter().all(|v| v.is_finite()) {
            Ok(x)
        } else {
            Err(HomographyError::Degenerate)
        }
    }
}
