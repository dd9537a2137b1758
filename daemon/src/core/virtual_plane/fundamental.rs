//! The normalized eight-point algorithm for the fundamental matrix (Hartley & Zisserman
//! Alg. 11.1): Hartley normalization, the linear solution, the rank-2 projection.

use super::*;

/// Hartley normalization of the valid points of `set` selected by `mask`.
pub(super) fn normalization(set: &PointSet, mask: u64) -> Option<Matrix3<f64>> {
    let (c, s) = crate::core::points::hartley(set, mask & mask_of_len(set.len))?;
    Some(Matrix3::new(s, 0.0, -s * c.x, 0.0, s, -s * c.y, 0.0, 0.0, 1.0))
}

/// F̂ in Hartley-normalized coordinates, with the normalizations Td (desired) and Tc
/// (current) it is expressed in.
#[derive(Debug)]
pub(super) struct NormalizedFundamental {
    pub f: Matrix3<f64>,
    pub td: Matrix3<f64>,
    pub tc: Matrix3<f64>,
}

/// The normalized 8-point algorithm over `mask`: F̂ with (Tc p)ᵀ F̂ (Td p*) = 0, rank 2,
/// in Hartley-normalized coordinates, returned with Td and Tc.
pub(super) fn fundamental(
    desired: &PointSet,
    current: &PointSet,
    mask: u64,
) -> Result<NormalizedFundamental, PlaneError> {
    let td = normalization(desired, mask).ok_or(PlaneError::Degenerate)?;
    let tc = normalization(current, mask).ok_or(PlaneError::Degenerate)?;
    // The N×9 design matrix, zero-padded to 64 rows on the stack; its right
    // singular vector of the smallest singular value is F (SVD, not AᵀA: squaring the
    // condition number cost about two digits here: worst 5e-9 instead of 1.3e-11 over
    // 1000 random scenes, for 7.4 instead of 12 µs at 12 points).
    let mut a = SMatrix::<f64, 64, 9>::zeros();
    for (r, i) in Bits(mask & mask_of_len(current.len)).enumerate() {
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
    let f_linear = Matrix3::new(f[0], f[1], f[2], f[3], f[4], f[5], f[6], f[7], f[8]);
    // Rank 2 by zeroing the smallest singular value.
    let svd = SVD::new(f_linear, true, true);
    let (u, v_t) = (
        svd.u.ok_or(PlaneError::Degenerate)?,
        svd.v_t.ok_or(PlaneError::Degenerate)?,
    );
    let mut s = svd.singular_values;
    let imin = s.imin();
    s[imin] = 0.0;
    let f2 = u * Matrix3::from_diagonal(&s) * v_t;
    Ok(NormalizedFundamental { f: f2, td, tc })
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use nalgebra::{Isometry3, Point3, Vector2};

    /// Two pinhole views of `n` points in general position (not coplanar): pixels in the
    /// desired view and in the current one, x = R x* + t from `motion`, and the camera.
    pub(in crate::core::virtual_plane) fn two_views(
        n: usize,
        motion: Isometry3<f64>,
    ) -> (PointSet, PointSet, Intrinsics) {
        let camera = Intrinsics {
            fx: 800.0,
            fy: 780.0,
            skew: 0.5,
            cx: 320.0,
            cy: 240.0,
        };
        let empty = PointSet {
            len: n,
            ..PointSet::default()
        };
        let (mut d, mut c) = (empty, empty);
        for i in 0..n {
            let x_star = point_star(i);
            let x = motion * x_star;
            let px = |p: &Point3<f64>| camera.project(&p.coords);
            d.xy[i] = px(&x_star);
            c.xy[i] = px(&x);
            d.valid |= 1 << i;
            c.valid |= 1 << i;
        }
        (d, c, camera)
    }

    /// Point `i` of [`two_views`] in the desired camera frame: deterministic, well spread,
    /// at depths 0.5–0.8 m.
    pub(in crate::core::virtual_plane) fn point_star(i: usize) -> Point3<f64> {
        let a = i as f64 * 2.399_963; // golden angle
        let r = 0.08 + 0.02 * (i % 3) as f64;
        Point3::new(r * a.cos(), r * a.sin(), 0.5 + 0.3 * ((i * 7) % 5) as f64 / 4.0)
    }

    pub(in crate::core::virtual_plane) fn motion() -> Isometry3<f64> {
        Isometry3::new(Vector3::new(0.06, -0.03, 0.04), Vector3::new(0.05, -0.12, 0.2))
    }

    #[test]
    fn the_eight_point_fundamental_matrix_is_the_true_motions_up_to_scale() {
        let m = motion();
        let (d, c, camera) = two_views(12, m);
        let NormalizedFundamental { f: f_hat, td, tc } = fundamental(&d, &c, d.valid).unwrap();
        let f = tc.transpose() * f_hat * td;
        // The truth: F = A⁻ᵀ [t]× R A⁻¹ of the motion.
        let t = m.translation.vector;
        let tx = Matrix3::new(0.0, -t.z, t.y, t.z, 0.0, -t.x, -t.y, t.x, 0.0);
        let a_inv = camera.inverse_matrix();
        let truth = a_inv.transpose() * tx * m.rotation.to_rotation_matrix().matrix() * a_inv;
        let (f, truth) = (f / f.norm(), truth / truth.norm());
        let diff = (f - truth).norm().min((f + truth).norm());
        assert!(diff < 1e-9, "{diff:e}");
        assert!(f.determinant().abs() < 1e-12);
    }

    #[test]
    fn coplanar_points_have_no_unique_fundamental_matrix() {
        let mut d = PointSet {
            len: 9,
            ..PointSet::default()
        };
        for i in 0..9 {
            d.xy[i] = Vector2::new(100.0 + 40.0 * (i % 3) as f64, 80.0 + 50.0 * (i / 3) as f64);
            d.valid |= 1 << i;
        }
        // The same plane seen through a homography: an 8-point F is not determined.
        let h = Matrix3::new(1.1, 0.05, 10.0, -0.03, 0.95, -5.0, 1e-4, -2e-4, 1.0);
        let mut c = d;
        for i in 0..9 {
            let p = h * d.homogeneous(i);
            c.xy[i] = Vector2::new(p.x / p.z, p.y / p.z);
        }
        assert_eq!(fundamental(&d, &c, d.valid).unwrap_err(), PlaneError::Degenerate);
    }
}
