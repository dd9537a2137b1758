//! Baselines for the estimation tests, written independently of servod's estimator: the
//! textbook normalized SVD DLT, a converged maximum-likelihood fit, and the 2½D screw a
//! given homography leads to (servod's decomposition and law, so that only G differs).

use nalgebra::{DMatrix, DVector, Matrix3, SVector, Vector2, Vector3, Vector6};
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};
use servod::core::control_law::two_and_a_half_d;
use servod::core::decomposition::{candidates, select};
use servod::core::task_function::task_state;
use servod::core::PointSet;

use crate::Scene;

/// The 2½D screw that a pixel homography G leads to (reference point H m*, prior n* = truth).
pub fn screw_from_g(s: &Scene, g: &Matrix3<f64>, current_px: &PointSet, lambda: f64) -> Option<Vector6<f64>> {
    let k = &s.intrinsics;
    let h = k.inverse_matrix() * g * k.matrix();
    let mut des = PointSet::default();
    let mut cur = PointSet::default();
    k.normalize_set(&s.desired_px, &mut des);
    k.normalize_set(current_px, &mut cur);
    let c = candidates(&h).ok()?;
    let sel = select(&c, &des, &cur, u64::MAX, Some(s.n_star), None).ok()?;
    let m = c.h * des.homogeneous(0);
    let t = task_state(&sel, m.xy() / m.z, des.xy[0]).ok()?;
    Some(two_and_a_half_d(
        &t.e,
        t.m,
        t.rho1,
        s.d_star,
        lambda,
        &Vector6::repeat(1.0),
    ))
}

/// Textbook DLT (Hartley & Zisserman Alg. 4.2): normalize, smallest right singular vector
/// of the 2N×9 system, denormalize.
pub fn svd_dlt(des: &PointSet, cur: &PointSet) -> Matrix3<f64> {
    let (td, tc) = (normalizer(des), normalizer(cur));
    let idx: Vec<usize> = cur.valid_indices().collect();
    let mut a = DMatrix::<f64>::zeros(2 * idx.len(), 9);
    for (r, &i) in idx.iter().enumerate() {
        let p = td * Vector3::new(des.xy[i].x, des.xy[i].y, 1.0);
        let q = tc * Vector3::new(cur.xy[i].x, cur.xy[i].y, 1.0);
        let (x, y, u, v) = (p.x, p.y, q.x, q.y);
        let rows = [
            [x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y, -u],
            [0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y, -v],
        ];
        for (k, row) in rows.iter().enumerate() {
            for c in 0..9 {
                a[(2 * r + k, c)] = row[c];
            }
        }
    }
    let svd = a.svd(false, true);
    let vt = svd.v_t.unwrap();
    let (imin, _) = svd
        .singular_values
        .iter()
        .enumerate()
        .fold((0, f64::INFINITY), |b, (i, &v)| if v < b.1 { (i, v) } else { b });
    let h = vt.row(imin);
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    tc.try_inverse().unwrap() * hn * td
}

/// Hartley's normalization of the valid points: centroid to the origin, mean distance √2.
pub fn normalizer(p: &PointSet) -> Matrix3<f64> {
    let idx: Vec<usize> = p.valid_indices().collect();
    let c = idx.iter().fold(Vector2::zeros(), |a, &i| a + p.xy[i]) / idx.len() as f64;
    let d = idx.iter().map(|&i| (p.xy[i] - c).norm()).sum::<f64>() / idx.len() as f64;
    let s = 2f64.sqrt() / d;
    Matrix3::new(s, 0.0, -s * c.x, 0.0, s, -s * c.y, 0.0, 0.0, 1.0)
}

/// Maximum likelihood for noise on the current image only: Levenberg–Marquardt on the
/// transfer error Σ‖q_i − π(H p*_i)‖² in Hartley-normalized coordinates (the same minimizer
/// as in pixels: the current image is only scaled), h₃₃ = 1, analytic Jacobian, from the
/// SVD DLT, until the step is below 1e-13 relative (converged in the parameters, not only
/// in the cost, which is very flat along the directions that decide the screw).
pub fn ml_fit(des: &PointSet, cur: &PointSet) -> Matrix3<f64> {
    let (td, tc) = (normalizer(des), normalizer(cur));
    let idx: Vec<usize> = cur.valid_indices().collect();
    let pts: Vec<(Vector3<f64>, Vector2<f64>)> = idx
        .iter()
        .map(|&i| {
            let p = td * des.homogeneous(i);
            let q = tc * cur.homogeneous(i);
            (p / p.z, q.xy() / q.z)
        })
        .collect();
    let hn = tc * svd_dlt(des, cur) * td.try_inverse().unwrap();
    let mut h = SVector::<f64, 8>::from_iterator((0..8).map(|k| hn[(k / 3, k % 3)] / hn[(2, 2)]));
    let eval = |h: &SVector<f64, 8>| -> (f64, DMatrix<f64>, DVector<f64>) {
        let mut j = DMatrix::zeros(2 * pts.len(), 8);
        let mut r = DVector::zeros(2 * pts.len());
        for (k, (p, q)) in pts.iter().enumerate() {
            let w = h[6] * p.x + h[7] * p.y + 1.0;
            let u = (h[0] * p.x + h[1] * p.y + h[2]) / w;
            let v = (h[3] * p.x + h[4] * p.y + h[5]) / w;
            r[2 * k] = q.x - u;
            r[2 * k + 1] = q.y - v;
            // d(u, v)/dh; the residual's Jacobian is its negative.
            for (c, dp) in [p.x, p.y, 1.0].iter().enumerate() {
                j[(2 * k, c)] = -dp / w;
                j[(2 * k + 1, 3 + c)] = -dp / w;
            }
            j[(2 * k, 6)] = u * p.x / w;
            j[(2 * k, 7)] = u * p.y / w;
            j[(2 * k + 1, 6)] = v * p.x / w;
            j[(2 * k + 1, 7)] = v * p.y / w;
        }
        (r.norm_squared(), j, r)
    };
    let (mut cost, mut j, mut r) = eval(&h);
    let mut mu = 1e-4;
    for _ in 0..500 {
        let jtj = j.transpose() * &j;
        let jtr = j.transpose() * &r;
        let mut a = jtj.clone();
        for d in 0..8 {
            a[(d, d)] += mu * jtj[(d, d)];
        }
        let Some(step) = a.lu().solve(&(-&jtr)) else { break };
        let hn = h + SVector::<f64, 8>::from_column_slice(step.as_slice());
        let (cn, jn, rn) = eval(&hn);
        if cn <= cost {
            let small = step.norm() < 1e-13 * (1.0 + h.norm());
            (h, cost, j, r) = (hn, cn, jn, rn);
            mu = (mu / 10.0).max(1e-15);
            if small {
                break;
            }
        } else {
            mu *= 10.0;
            if mu > 1e12 {
                break;
            }
        }
    }
    let hm = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], 1.0);
    tc.try_inverse().unwrap() * hm * td
}

pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

pub fn noisy(s: &Scene, rng: &mut StdRng, sigma: f64) -> PointSet {
    let n = Normal::new(0.0, sigma).unwrap();
    let mut p = s.current_px;
    for i in 0..p.len {
        p.xy[i] += Vector2::new(n.sample(rng), n.sample(rng));
    }
    p
}
