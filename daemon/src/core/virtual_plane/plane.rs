//! π's homography G from all points once the structure is known: linear least squares on
//! p ∝ G p* + βᵢ τ.

use super::*;

/// The unknowns (g₁₁ … g₃₂, τ) of the linear system: G with g₃₃ = 1, then τ.
type GTau = SVector<f64, 11>;

/// π's homography from the learned structure: p ∝ G p* + βᵢ τ, linear in (G, τ) with
/// g₃₃ = 1, solved by least squares on the cross-product equations in Hartley-normalized
/// coordinates over the plane points and the learned off-plane points of `usable`.
/// Returns G in pixels and the RMS transfer residual in pixels.
pub(super) fn plane_from_structure(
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
        if selects(plane, i) {
            0.0
        } else {
            structure.beta(i).unwrap_or(0.0)
        }
    };
    let idx = |m: u64| Bits(m & mask_of_len(current.len));
    let mut ata = SMatrix::<f64, 11, 11>::zeros();
    let mut atb = GTau::zeros();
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
            let r = GTau::from_row_slice(&r);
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

#[cfg(test)]
mod tests {
    use super::super::fundamental::tests::{motion, two_views};
    use super::super::learner::tests::true_structure;
    use super::*;

    #[test]
    fn with_the_true_structure_g_is_the_planes_homography_from_all_points() {
        let m = motion();
        let (d, c, camera) = two_views(12, m);
        let (normal, d_star, beta) = true_structure(12);
        let mut structure = Structure::UNKNOWN;
        structure.learn(&beta, &normal, d.valid & !0b111, 1.0);
        let (g, rms) = plane_from_structure(&d, &c, d.valid, 0b111, &structure).unwrap();
        // The truth: G = A (R + t n*ᵀ/d*) A⁻¹ of π (eq. 5), scaled to g₃₃ = 1.
        let r = m.rotation.to_rotation_matrix().into_inner();
        let h = r + m.translation.vector * normal.transpose() / d_star;
        let truth = camera.matrix() * h * camera.inverse_matrix();
        let (g, truth) = (g / g[(2, 2)], truth / truth[(2, 2)]);
        assert!((g - truth).norm() < 1e-8 * truth.norm(), "{g} vs {truth}");
        assert!(rms < 1e-6, "{rms}");
    }

    #[test]
    fn too_few_points_of_known_structure_give_no_homography() {
        let (d, c, _) = two_views(12, motion());
        let (normal, _, beta) = true_structure(12);
        let mut structure = Structure::UNKNOWN;
        // Only three off-plane points known: fewer than five.
        structure.learn(&beta, &normal, 0b111_000, 1.0);
        assert!(plane_from_structure(&d, &c, d.valid, 0b111, &structure).is_none());
    }
}
