//! The two views in normalized coordinates, and a Levenberg–Marquardt refinement of the
//! motion (R, t/‖t‖) on the Sampson error.

use super::*;

/// The normalized homogeneous points m = Â⁻¹p of both views, for the points of `usable`.
pub(super) struct Views {
    pub(super) desired: [Vector3<f64>; MAX_POINTS],
    pub(super) current: [Vector3<f64>; MAX_POINTS],
    pub(super) usable: u64,
}

impl Views {
    pub(super) fn new(desired: &PointSet, current: &PointSet, usable: u64, camera: &Intrinsics) -> Self {
        let m = |set: &PointSet, i: usize| {
            let n = camera.normalize(set.xy[i]);
            Vector3::new(n.x, n.y, 1.0)
        };
        let mut v = Views {
            desired: [Vector3::z(); MAX_POINTS],
            current: [Vector3::z(); MAX_POINTS],
            usable,
        };
        for i in Bits(usable & mask_of_len(current.len.min(desired.len))) {
            (v.desired[i], v.current[i]) = (m(desired, i), m(current, i));
        }
        v
    }

    /// Sampson distance of every point of `usable` to the epipolar geometry of
    /// x = R x* + t (E = [t]× R), and their sum of squares.
    pub(super) fn sampson(&self, r: &Matrix3<f64>, t: &Vector3<f64>) -> ([f64; MAX_POINTS], f64) {
        let e = Matrix3::new(0.0, -t.z, t.y, t.z, 0.0, -t.x, -t.y, t.x, 0.0) * r;
        let mut out = [0.0; MAX_POINTS];
        let mut cost = 0.0;
        for i in Bits(self.usable) {
            let (mc, ms) = (self.current[i], self.desired[i]);
            let (l, lt) = (e * ms, e.transpose() * mc);
            let (num, d) = (mc.dot(&l), l.x * l.x + l.y * l.y + lt.x * lt.x + lt.y * lt.y);
            out[i] = num / d.max(1e-300).sqrt();
            // A point on the epipole has no Sampson distance: it does not count.
            if d > 1e-300 {
                cost += num * num / d;
            }
        }
        (out, cost)
    }
}

/// Levenberg–Marquardt on the Sampson error over the five degrees of freedom of (R, t/‖t‖):
/// R ← exp([δω]×) R, t ← normalize(t + δ₁b₁ + δ₂b₂) for a basis (b₁, b₂) of t's tangent
/// plane. Derivatives by forward differences (five parameters: cheap, and no hand-derived
/// Jacobian to get wrong). Returns the refined motion and its cost.
pub(super) fn refine_motion(
    views: &Views,
    r0: Matrix3<f64>,
    t0: Vector3<f64>,
    iterations: u32,
) -> (Matrix3<f64>, Vector3<f64>, f64) {
    let apply = |r: &Matrix3<f64>, t: &Vector3<f64>, d: &[f64; 5]| {
        let rot = nalgebra::Rotation3::from_scaled_axis(Vector3::new(d[0], d[1], d[2]));
        let b1 = t
            .cross(&if t.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() })
            .normalize();
        let b2 = t.cross(&b1);
        (rot.matrix() * r, (t + b1 * d[3] + b2 * d[4]).normalize())
    };
    let (mut r, mut t) = (r0, t0.normalize());
    let mut cost = views.sampson(&r, &t).1;
    let mut mu = 1e-3;
    let h = 1e-8;
    for _ in 0..iterations {
        let (res, _) = views.sampson(&r, &t);
        let mut jac = [[0.0; 5]; MAX_POINTS];
        for k in 0..5 {
            let mut d = [0.0; 5];
            d[k] = h;
            let (rp, tp) = apply(&r, &t, &d);
            let (a, _) = views.sampson(&rp, &tp);
            for i in 0..MAX_POINTS {
                jac[i][k] = (a[i] - res[i]) / h;
            }
        }
        let mut jtj = nalgebra::Matrix5::<f64>::zeros();
        let mut jtr = nalgebra::Vector5::<f64>::zeros();
        for i in Bits(views.usable) {
            let j = nalgebra::Vector5::from_row_slice(&jac[i]);
            jtj += j * j.transpose();
            jtr += j * res[i];
        }
        let mut improved = false;
        for _ in 0..6 {
            let mut a = jtj;
            for k in 0..5 {
                a[(k, k)] += mu * (1.0 + jtj[(k, k)]);
            }
            let Some(step) = a.cholesky().map(|c| -c.solve(&jtr)) else {
                mu *= 10.0;
                continue;
            };
            let (r2, t2) = apply(&r, &t, &[step[0], step[1], step[2], step[3], step[4]]);
            let c2 = views.sampson(&r2, &t2).1;
            if c2 < cost {
                let done = cost - c2 < 1e-12 * cost;
                (r, t, cost) = (r2, t2, c2);
                mu = (mu / 4.0).max(1e-12);
                improved = !done;
                break;
            }
            mu *= 8.0;
        }
        if !improved {
            break;
        }
    }
    (r, t, cost)
}

#[cfg(test)]
mod tests {
    use super::super::fundamental::tests::{motion, two_views};
    use super::*;

    #[test]
    fn the_refinement_recovers_the_true_motion_from_a_perturbed_start() {
        let m = motion();
        let (d, c, camera) = two_views(12, m);
        let views = Views::new(&d, &c, d.valid, &camera);
        let r_true = *m.rotation.to_rotation_matrix().matrix();
        let t_true = m.translation.vector.normalize();
        // The true motion leaves no Sampson error.
        assert!(views.sampson(&r_true, &t_true).1 < 1e-24);
        let r0 = nalgebra::Rotation3::from_scaled_axis(Vector3::new(0.02, -0.015, 0.01)).matrix() * r_true;
        let t0 = (t_true + Vector3::new(0.05, 0.03, -0.04)).normalize();
        let (r, t, cost) = refine_motion(&views, r0, t0, 30);
        assert!(cost < 1e-16, "{cost:e}");
        assert!((r - r_true).norm() < 1e-6, "{}", (r - r_true).norm());
        assert!((t - t_true).norm() < 1e-6, "{}", (t - t_true).norm());
    }
}
