//! The control laws: 2½D (paper eqs. 16, 18, 23 with D of eq. 52), and the 2D and 3D
//! laws of Sections II–III that Section VI compares it with.

use nalgebra::{Cholesky, Matrix3, Matrix6, Vector2, Vector3, Vector6};

use super::points::{PointSet, MAX_POINTS};
use super::rotation::theta_u;
use super::Screw;

/// L_{(v,ω)} of eq. (18) at the reference point's normalized image (x, y).
#[inline]
pub fn l_v_omega(m: Vector2<f64>) -> Matrix3<f64> {
    let (x, y) = (m.x, m.y);
    Matrix3::new(x * y, -(1.0 + x * x), y, 1.0 + y * y, -x * y, -x, -y, x, 0.0)
}

/// L_v⁻¹ a for L_v of eq. (16): L_v⁻¹ = ρ₁ [[−1, 0, −x], [0, −1, −y], [0, 0, −1]]
/// (L_v is upper triangular, so its inverse is written out rather than computed).
#[inline]
pub fn l_v_inverse_times(m: Vector2<f64>, rho1: f64, a: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(-a.x - m.x * a.z, -a.y - m.y * a.z, -a.z) * rho1
}

/// v = −λ L̂⁻¹ D e (eqs. 23 and 52) in closed form:
/// v = −λ d̂* L_v⁻¹ (D_v e_v − L_{(v,ω)} D_ω θu), ω = −λ D_ω θu,
/// using L_ω⁻¹ θu = θu (eq. 24), which also holds for θu scaled by the scalar D_ω.
#[inline]
pub fn two_and_a_half_d(
    e: &Vector6<f64>,
    m: Vector2<f64>,
    rho1: f64,
    d_hat_star: f64,
    lambda: f64,
    d: &Vector6<f64>,
) -> Screw {
    let de = d.component_mul(e);
    let e_v = Vector3::new(de[0], de[1], de[2]);
    let e_w = Vector3::new(de[3], de[4], de[5]);
    let v = l_v_inverse_times(m, rho1, &(e_v - l_v_omega(m) * e_w)) * (-lambda * d_hat_star);
    let w = e_w * -lambda;
    Screw::new(v.x, v.y, v.z, w.x, w.y, w.z)
}

/// Which interaction matrix the 2D law uses (Section III).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Interaction {
    /// L(s*, Z*), constant: desired features, every depth set to d̂*.
    Desired,
    /// L(s, Ẑ): current features, depths estimated as 2½D does (Ẑᵢ = ρ₁ᵢ d̂*).
    Current,
}

/// The two rows of the point interaction matrix (eq. 1) at normalized (x, y), depth z.
#[inline]
fn point_rows(x: f64, y: f64, z: f64) -> ([f64; 6], [f64; 6]) {
    let iz = 1.0 / z;
    (
        [-iz, 0.0, x * iz, x * y, -(1.0 + x * x), y],
        [0.0, -iz, y * iz, 1.0 + y * y, -x * y, -x],
    )
}

/// Image-based law v = −λ L⁺ (s − s*) (eqs. 1–2 with C = L⁺), through the 6×6 normal
/// equations. `depth[i]` is used with [`Interaction::Current`]; `d_hat_star` with
/// [`Interaction::Desired`]. `None` when L has not full rank.
#[allow(clippy::needless_range_loop)] // i indexes three parallel arrays
pub fn image_based(
    s: &PointSet,
    s_star: &PointSet,
    interaction: Interaction,
    depth: &[f64; MAX_POINTS],
    d_hat_star: f64,
    lambda: f64,
) -> Option<Screw> {
    let mut ltl = Matrix6::<f64>::zeros();
    let mut lte = Vector6::<f64>::zeros();
    for i in 0..s.len.min(s_star.len) {
        if !(s.is_valid(i) && s_star.is_valid(i)) {
            continue;
        }
        let (p, z) = match interaction {
            Interaction::Desired => (s_star.xy[i], d_hat_star),
            Interaction::Current => (s.xy[i], depth[i]),
        };
        let (ru, rv) = point_rows(p.x, p.y, z);
        let err = s.xy[i] - s_star.xy[i];
        for r in 0..6 {
            for c in 0..6 {
                ltl[(r, c)] += ru[r] * ru[c] + rv[r] * rv[c];
            }
            lte[r] += ru[r] * err.x + rv[r] * err.y;
        }
    }
    let v = Cholesky::new(ltl)?.solve(&lte) * -lambda;
    v.iter().all(|x| x.is_finite()).then_some(v)
}

/// Position-based law on the homography's (R, t/d*) (Section II, and the remark closing
/// Section IV-B): the camera centre c = −Rᵀt, expressed in F*, is driven to 0 along a
/// straight line, ċ = −λc, i.e. v = R ċ = λ t = λ d̂* t_{d*}; ω = −λ θu.
pub fn position_based(r: &Matrix3<f64>, t_over_d: &Vector3<f64>, d_hat_star: f64, lambda: f64) -> Screw {
    let v = t_over_d * (lambda * d_hat_star);
    let w = theta_u(&r.transpose()) * -lambda;
    Screw::new(v.x, v.y, v.z, w.x, w.y, w.z)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn l_v_inverse_inverts_l_v() {
        let m = Vector2::new(0.3, -0.2);
        let rho1 = 1.7;
        let l_v = Matrix3::new(-1.0, 0.0, m.x, 0.0, -1.0, m.y, 0.0, 0.0, -1.0) / rho1;
        let a = Vector3::new(0.1, -0.5, 2.0);
        assert!((l_v * l_v_inverse_times(m, rho1, &a) - a).norm() < 1e-15);
    }

    #[test]
    fn zero_error_gives_zero_screw() {
        let v = two_and_a_half_d(
            &Vector6::zeros(),
            Vector2::new(0.1, 0.2),
            1.3,
            0.5,
            0.7,
            &Vector6::repeat(1.0),
        );
        assert_eq!(v, Screw::zeros());
    }
}
