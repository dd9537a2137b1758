//! The fit with n* held fixed, tested: its packed normal equations against the dense ones,
//! what a frame says about n* (the Schur complement), exact and rough-seeded fits, and the
//! score test.

use super::*;
use nalgebra::{Matrix6, RowVector6};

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
fn the_packed_normal_equations_solve_as_the_dense_ones() {
    // Eight rows of a made-up Jacobian: JᵀJ is positive definite.
    let mut ne = NormalEquations6::default();
    let (mut jtj, mut jtr) = (Matrix6::zeros(), Vector6::zeros());
    for k in 0..8 {
        let row: [f64; 6] = std::array::from_fn(|c| ((k * 7 + c * 3) % 11) as f64 - 5.0 + 0.1 * c as f64);
        let e = (k as f64 - 3.5) * 0.3;
        ne.add_row(&row, e);
        let j = RowVector6::from_row_slice(&row);
        jtj += j.transpose() * j;
        jtr += j.transpose() * e;
    }
    let delta = Vector6::from(solve_factored(&ne.factor().unwrap(), ne.g));
    assert!(
        (jtj * delta - jtr).norm() < 1e-9 * jtr.norm(),
        "{}",
        (jtj * delta - jtr).norm()
    );
    // Rank five (one row direction never seen): no solution.
    let mut singular = NormalEquations6::default();
    for k in 0..8 {
        singular.add_row(&[k as f64, 1.0, (k * k) as f64, 2.0, -1.0, 0.0], 1.0);
    }
    assert!(singular.factor().is_none());
}

#[test]
fn what_a_frame_says_about_n_star_is_the_schur_complement_of_the_eight_parameter_problem() {
    let (des, cur, r, t, n) = scene(0.5);
    let p = problem(&des, &cur, des.valid, n);
    let f = p.fit(&r, &t, 10).unwrap();
    let basis = tangent_basis(&n);
    let truth = schur_by_differences(&p, &f.r, &f.t_over_d, &basis);
    assert_matches_truth(p.normal_information(&f, &basis).unwrap(), truth);
}

#[test]
fn the_informed_fit_says_about_n_star_what_the_eight_parameter_problem_says_at_its_seed() {
    let (des, cur, r, t, n) = scene(0.5);
    let p = problem(&des, &cur, des.valid, n);
    let r0 = Rotation3::from_scaled_axis(Vector3::new(0.01, -0.02, 0.015)).into_inner() * r;
    let t0 = t + Vector3::new(-0.01, 0.02, 0.01);
    let basis = tangent_basis(&n);
    let (f, informed) = p.fit_informed(&r0, &t0, 3, CONVERGED_STEP, Some(&basis)).unwrap();
    // The fit itself is the plain one's.
    assert_eq!(f, p.fit_until(&r0, &t0, 3, CONVERGED_STEP).unwrap());
    let (info, grad) = informed.unwrap();
    assert_matches_truth((info, grad), schur_by_differences(&p, &r0, &t0, &basis));
    // Away from the fit, the seed's gradient is not the fit's.
    let at_fit = p.normal_information(&f, &basis).unwrap().1;
    assert!((grad - at_fit).norm() > 1e-3 * at_fit.norm(), "{grad} {at_fit}");
}

/// n*'s information and gradient within 1e-5 of the central differences' (relative).
fn assert_matches_truth((info, grad): NormalInformation, (info_truth, grad_truth): NormalInformation) {
    assert!(
        (info - info_truth).norm() < 1e-5 * info_truth.norm(),
        "{info} {info_truth}"
    );
    assert!(
        (grad - grad_truth).norm() < 1e-5 * (1.0 + grad_truth.norm()),
        "{grad} {grad_truth}"
    );
}

fn tangent_basis(n: &Vector3<f64>) -> Matrix3x2<f64> {
    let b1 = n.cross(&Vector3::x()).normalize();
    Matrix3x2::from_columns(&[b1, n.cross(&b1)])
}

/// The truth for n*'s information and gradient at (r, t): the 12×8 Jacobian over
/// (δθ, t_{d*}, α) by central differences of the residuals, and R, t eliminated from its
/// normal equations by hand.
fn schur_by_differences(
    p: &FixedNormal<'_>,
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    basis: &Matrix3x2<f64>,
) -> (Matrix2<f64>, Vector2<f64>) {
    let n = p.n_star;
    let residuals = |x: &[f64; 8]| -> [f64; 12] {
        let r = Rotation3::from_scaled_axis(Vector3::new(x[0], x[1], x[2])).into_inner() * r;
        let t = t + Vector3::new(x[3], x[4], x[5]);
        let q = FixedNormal {
            n_star: (n + basis * Vector2::new(x[6], x[7])).normalize(),
            ..*p
        };
        let mut out = [0.0; 12];
        for i in 0..6 {
            let e = q.residual(i, &r, &t).unwrap();
            (out[2 * i], out[2 * i + 1]) = (e.x, e.y);
        }
        out
    };
    let mut j = nalgebra::SMatrix::<f64, 12, 8>::zeros();
    let h = 1e-6;
    for k in 0..8 {
        let (mut up, mut down) = ([0.0; 8], [0.0; 8]);
        up[k] = h;
        down[k] = -h;
        let (ru, rd) = (residuals(&up), residuals(&down));
        for row in 0..12 {
            // The residual is observed − projected: ∂p/∂x is its negative.
            j[(row, k)] = -(ru[row] - rd[row]) / (2.0 * h);
        }
    }
    let e = nalgebra::SVector::<f64, 12>::from(residuals(&[0.0; 8]));
    let (jtj, jte) = (j.transpose() * j, j.transpose() * e);
    let a = jtj.fixed_view::<6, 6>(0, 0).into_owned();
    let c = jtj.fixed_view::<6, 2>(0, 6).into_owned();
    let a_inv = a.try_inverse().unwrap();
    (
        jtj.fixed_view::<2, 2>(6, 6) - c.transpose() * a_inv * c,
        jte.fixed_rows::<2>(6) - c.transpose() * a_inv * jte.fixed_rows::<6>(0),
    )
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

/// The score test's cost (normal_prior.rs) is what freeing n* sheds. On exact points the
/// 8-dof fit leaves nothing, so a wrong n*'s excess is the fit's own cost: the score must
/// give it, nothing for the true n*, and the same in any coordinates of n*.
#[test]
fn the_score_is_the_cost_that_freeing_n_star_would_shed() {
    use crate::core::normal_prior::score;
    let (des, cur, r, t, n) = scene(0.0);
    let truth = problem(&des, &cur, des.valid, n).fit(&r, &t, 10).unwrap();
    assert!(
        score(
            &problem(&des, &cur, des.valid, n)
                .normal_information(&truth, &tangent_basis(&n))
                .unwrap()
        )
        .unwrap()
            < 1e-12
    );
    for degrees in [0.5, 1.0, 2.0, 5.0, 10.0, 20.0] {
        let axis = nalgebra::Unit::new_normalize(n.cross(&Vector3::x()));
        let wrong = Rotation3::from_axis_angle(&axis, f64::to_radians(degrees)) * n;
        let p = problem(&des, &cur, des.valid, wrong);
        let f = p.fit(&r, &t, 20).unwrap();
        let basis = tangent_basis(&wrong);
        let s = score(&p.normal_information(&f, &basis).unwrap()).unwrap();
        assert!(
            f.cost_px2 > 1e-3,
            "{degrees}°: {} px² is too little to test by",
            f.cost_px2
        );
        // Measured: within 1e-6 up to 20°, where the cost is 2 px².
        let relative = (s - f.cost_px2).abs() / f.cost_px2;
        assert!(relative < 1e-4, "{degrees}°: score {s}, cost {}", f.cost_px2);
        // Other coordinates of the tangent plane, neither unit nor orthogonal.
        let skewed = basis * Matrix2::new(2.0, 0.5, -0.3, 0.7);
        let other = score(&p.normal_information(&f, &skewed).unwrap()).unwrap();
        assert!((other - s).abs() < 1e-9 * s, "{other} against {s}");
    }
}
