//! Eigen-decomposition of a symmetric 3×3 matrix: in closed form, or by the cyclic Jacobi method
//! (Golub & Van Loan, *Matrix Computations*, 4th ed., Alg. 8.5.2 with the 2×2 symmetric
//! Schur step of Alg. 8.5.1). Written out for 3×3 because the general solvers cost
//! ~0.45 µs here, a third of the whole control step's budget; Jacobi is accurate for
//! repeated eigenvalues too, which the decomposition meets at the goal.

use nalgebra::{Matrix3, Vector3};

/// Eigenvalues in decreasing order and the matching orthonormal eigenvectors (columns,
/// right-handed). Closed form when the eigenvalues are well separated, Jacobi otherwise.
/// `None` only for non-finite input.
pub fn symmetric_eigen(m: &Matrix3<f64>) -> Option<(Vector3<f64>, Matrix3<f64>)> {
    if !m.iter().all(|x| x.is_finite()) {
        return None;
    }
    closed_form(m).or_else(|| jacobi(m))
}

/// Relative eigenvalue gap under which the closed form hands over to Jacobi: the
/// cross-product eigenvectors lose about ε/gap of accuracy.
const MIN_RELATIVE_GAP: f64 = 1e-4;

/// Trigonometric solution of the characteristic cubic (O. K. Smith, "Eigenvalues of a
/// symmetric 3 × 3 matrix", CACM 4(4), 1961), eigenvectors as cross products of rows of
/// A − λI. `None` when two eigenvalues are closer than [`MIN_RELATIVE_GAP`].
fn closed_form(a: &Matrix3<f64>) -> Option<(Vector3<f64>, Matrix3<f64>)> {
    let (a01, a02, a12) = (
        0.5 * (a[(0, 1)] + a[(1, 0)]),
        0.5 * (a[(0, 2)] + a[(2, 0)]),
        0.5 * (a[(1, 2)] + a[(2, 1)]),
    );
    let q = (a[(0, 0)] + a[(1, 1)] + a[(2, 2)]) / 3.0;
    let (b00, b11, b22) = (a[(0, 0)] - q, a[(1, 1)] - q, a[(2, 2)] - q);
    let p1 = a01 * a01 + a02 * a02 + a12 * a12;
    let p = ((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1) / 6.0).sqrt();
    let scale = q.abs() + p;
    if !(p > MIN_RELATIVE_GAP * scale) {
        return None;
    }
    let ip = 1.0 / p;
    let (c00, c11, c22, c01, c02, c12) = (b00 * ip, b11 * ip, b22 * ip, a01 * ip, a02 * ip, a12 * ip);
    let det = c00 * (c11 * c22 - c12 * c12) - c01 * (c01 * c22 - c12 * c02) + c02 * (c01 * c12 - c11 * c02);
    let phi = (0.5 * det).clamp(-1.0, 1.0).acos() / 3.0;
    // cos(φ + 2π/3) = −½ cos φ − (√3/2) sin φ, with sin φ ≥ 0 for φ ∈ [0, π/3]: one square
    // root instead of a second cosine.
    let (c, s) = (phi.cos(), phi.sin());
    let l1 = q + 2.0 * p * c;
    let l3 = q - p * (c + 3f64.sqrt() * s);
    let l2 = 3.0 * q - l1 - l3;
    if !((l1 - l2) > MIN_RELATIVE_GAP * scale && (l2 - l3) > MIN_RELATIVE_GAP * scale) {
        return None;
    }
    let sym = Matrix3::new(a[(0, 0)], a01, a02, a01, a[(1, 1)], a12, a02, a12, a[(2, 2)]);
    let vector = |l: f64| -> Option<Vector3<f64>> {
        let m = sym - Matrix3::from_diagonal_element(l);
        let (r0, r1, r2) = (m.row(0).transpose(), m.row(1).transpose(), m.row(2).transpose());
        let cands = [r0.cross(&r1), r0.cross(&r2), r1.cross(&r2)];
        let best = cands
            .iter()
            .max_by(|x, y| x.norm_squared().total_cmp(&y.norm_squared()))?;
        let n = best.norm();
        (n > 0.0).then(|| best / n)
    };
    let v1 = vector(l1)?;
    let v3 = vector(l3)?;
    let v3 = (v3 - v1 * v1.dot(&v3)).normalize();
    let v2 = v3.cross(&v1);
    Some((Vector3::new(l1, l2, l3), Matrix3::from_columns(&[v1, v2, v3])))
}

/// Cyclic Jacobi, for any symmetric input (repeated eigenvalues included).
fn jacobi(m: &Matrix3<f64>) -> Option<(Vector3<f64>, Matrix3<f64>)> {
    // Symmetric storage: diagonal d, off-diagonal o[r] = a(p, q) for the pair (p, q) without r.
    let mut d = [m[(0, 0)], m[(1, 1)], m[(2, 2)]];
    let mut o = [
        0.5 * (m[(1, 2)] + m[(2, 1)]),
        0.5 * (m[(0, 2)] + m[(2, 0)]),
        0.5 * (m[(0, 1)] + m[(1, 0)]),
    ];
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let scale = d
        .iter()
        .chain(o.iter())
        .fold(0.0f64, |a, x| a.max(x.abs()))
        .max(f64::MIN_POSITIVE);
    for _sweep in 0..16 {
        if o[0].abs() + o[1].abs() + o[2].abs() <= 4.0 * f64::EPSILON * scale {
            break;
        }
        for (p, q, r) in [(0usize, 1usize, 2usize), (0, 2, 1), (1, 2, 0)] {
            let apq = o[r];
            if apq == 0.0 || apq.abs() <= 0.5 * f64::EPSILON * (d[p].abs() + d[q].abs()) {
                o[r] = 0.0;
                continue;
            }
            let theta = (d[q] - d[p]) / (2.0 * apq);
            let t = theta.signum() / (theta.abs() + (1.0 + theta * theta).sqrt());
            let c = 1.0 / (1.0 + t * t).sqrt();
            let s = t * c;
            // Jᵀ A J for the rotation J in the (p, q) plane: a(p, q) becomes 0.
            d[p] -= t * apq;
            d[q] += t * apq;
            o[r] = 0.0;
            // The two other off-diagonal entries couple r with p and with q.
            let (arp, arq) = (o[q], o[p]); // a(r, p) is stored without q; a(r, q) without p
            o[q] = c * arp - s * arq;
            o[p] = s * arp + c * arq;
            for row in v.iter_mut() {
                let (vp, vq) = (row[p], row[q]);
                row[p] = c * vp - s * vq;
                row[q] = s * vp + c * vq;
            }
        }
    }
    let mut w = Vector3::from(d);
    let mut vm = Matrix3::new(
        v[0][0], v[0][1], v[0][2], v[1][0], v[1][1], v[1][2], v[2][0], v[2][1], v[2][2],
    );
    for i in 0..3 {
        for j in i + 1..3 {
            if w[j] > w[i] {
                w.swap_rows(i, j);
                vm.swap_columns(i, j);
            }
        }
    }
    if vm.determinant() < 0.0 {
        vm.column_mut(2).neg_mut();
    }
    Some((w, vm))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(m: Matrix3<f64>) {
        let (w, v) = symmetric_eigen(&m).unwrap();
        let (wj, vj) = jacobi(&m).unwrap();
        assert!((w - wj).norm() < 1e-13 * (1.0 + m.norm()));
        // Same eigenvectors up to sign where the eigenvalues are distinct.
        if (w[0] - w[1]).abs() > 1e-6 && (w[1] - w[2]).abs() > 1e-6 {
            for k in 0..3 {
                assert!(v.column(k).dot(&vj.column(k)).abs() > 1.0 - 1e-12);
            }
        }
        assert!(v.determinant() > 0.0);
        assert!(w[0] >= w[1] && w[1] >= w[2]);
        assert!((v.transpose() * v - Matrix3::identity()).norm() < 1e-14);
        let rec = v * Matrix3::from_diagonal(&w) * v.transpose();
        assert!((rec - m).norm() < 1e-13 * (1.0 + m.norm()), "{m} → {rec}");
    }

    #[test]
    fn jacobi_reconstructs_symmetric_matrices() {
        check(Matrix3::new(4.0, 1.0, -2.0, 1.0, 3.0, 0.5, -2.0, 0.5, 1.0));
        check(Matrix3::identity());
        check(Matrix3::new(2.0, 0.0, 0.0, 0.0, 2.0, 1e-12, 0.0, 1e-12, 2.0));
        check(Matrix3::new(1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0));
        let h = Matrix3::new(1.1, 0.2, -0.3, 0.05, 0.9, 0.4, 0.1, -0.2, 1.3);
        check(h.transpose() * h);
    }

    #[test]
    fn non_finite_input_is_refused() {
        let mut m = Matrix3::identity();
        m[(1, 2)] = f64::INFINITY;
        assert!(symmetric_eigen(&m).is_none());
    }
}
