//! π's homography G from all points once the structure is known: linear least squares on
//! p ∝ G p* + βᵢ τ.

use super::*;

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
        if (plane >> i) & 1 == 1 {
            0.0
        } else {
            structure.beta(i).unwrap_or(0.0)
        }
    };
    let idx = |m: u64| Bits(m & mask_of_len(current.len));
    let mut ata = SMatrix::<f64, 11, 11>::zeros();
    let mut atb = V11::zeros();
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
            let r = V11::from_row_slice(&r);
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
