//! The reconstruction and the law against the exact quantities of random planar scenes
//! (random plane, poses and intrinsics; exact projection).

use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};
use proptest::prelude::*;
use servod::core::decomposition::candidates;
use servod::core::rotation::theta_u;
use servod::frame::Frame;
use servod_tests::{config, config_ron, random_scene, Scene};

fn skew(w: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0)
}

fn sinc(x: f64) -> f64 {
    if x.abs() < 1e-8 {
        1.0
    } else {
        x.sin() / x
    }
}

/// −λ L̂⁻¹ e with L̂ of eq. (21) built from eqs. (11), (16), (18) and inverted numerically:
/// independent of servod's closed form, and checks the identity of eq. (24) on the way.
fn eq23_from_truth(s: &Scene, d_hat: f64, lambda: f64) -> Vector6<f64> {
    let (z, zs) = s.depths(0);
    let rho1 = z / s.d_star;
    let m = s.m(0);
    let ms = s.m_star(0);
    let tu = theta_u(&s.r.transpose());
    let e = Vector6::new(m.x - ms.x, m.y - ms.y, (z / zs).ln(), tu.x, tu.y, tu.z);
    let (x, y) = (m.x, m.y);
    let l_v = Matrix3::new(-1.0, 0.0, x, 0.0, -1.0, y, 0.0, 0.0, -1.0) / rho1;
    let l_vw = Matrix3::new(x * y, -(1.0 + x * x), y, 1.0 + y * y, -x * y, -x, -y, x, 0.0);
    let th = tu.norm();
    let u = if th > 0.0 { tu / th } else { Vector3::z() };
    let ux = skew(&u);
    let l_w = Matrix3::identity() - ux * (th / 2.0) + ux * ux * (1.0 - sinc(th) / sinc(th / 2.0).powi(2));
    let mut l = Matrix6::zeros();
    l.fixed_view_mut::<3, 3>(0, 0).copy_from(&(l_v / d_hat));
    l.fixed_view_mut::<3, 3>(0, 3).copy_from(&l_vw);
    l.fixed_view_mut::<3, 3>(3, 3).copy_from(&l_w);
    -lambda * l.try_inverse().expect("L is regular in front of the plane") * e
}

fn check_scene(seed: u64, n: usize) -> Result<(), TestCaseError> {
    let s = random_scene(seed, n);
    let h = s.intrinsics.inverse_matrix()
        * servod::core::homography::estimate(&s.desired_px, &s.current_px, &Default::default())
            .unwrap()
            .g
        * s.intrinsics.matrix();
    // The true (R, t/d*, n*) is among the candidates.
    let c = candidates(&h).unwrap();
    let best = c.solutions[..c.count]
        .iter()
        .map(|k| {
            (k.r - s.r)
                .norm()
                .max((k.t_over_d - s.t_over_d).norm())
                .max((k.n_star - s.n_star).norm())
        })
        .fold(f64::INFINITY, f64::min);
    prop_assert!(best < 1e-9, "seed {seed}: closest candidate off by {best:e}");

    // Through the configured pipeline, with the true n* as the prior: the two physically
    // admissible solutions can have normals only a few degrees apart, so only a prior (or
    // history) can tell them apart; here the check is that the prior is honoured and that
    // everything downstream is exact.
    let prior = s.n_star;
    let (d_hat, lambda) = (0.8 * s.d_star, 0.3);
    let extra = "";
    let mut text = config_ron(
        &s.desired_px,
        &s.intrinsics,
        d_hat,
        &format!("Constant({lambda:?})"),
        extra,
    );
    text = text.replace(
        "reference_point: 0,",
        &format!(
            "reference_point: 0, normal_star: Some(({:?}, {:?}, {:?})),",
            prior.x, prior.y, prior.z
        ),
    );
    let cfg = config(&text);
    let mut pipe = servod::pipeline::Pipeline::new(&cfg);
    let frame = Frame {
        seq: 1,
        stamp_ns: 1_000_000_000,
        count: n,
        points: s.current_px,
    };
    let cmd = pipe.tick(frame.stamp_ns, Some(&frame));
    let out = *pipe.last_output().expect("a valid frame gives an output");
    let sol = out.selected.solution;
    prop_assert!((sol.r - s.r).norm() < 1e-9, "seed {seed}: R");
    prop_assert!((sol.t_over_d - s.t_over_d).norm() < 1e-9, "seed {seed}: t/d*");
    prop_assert!((sol.n_star - s.n_star).norm() < 1e-9, "seed {seed}: n*");
    let (z, zs) = s.depths(0);
    prop_assert!(
        (out.task.rho1 - z / s.d_star).abs() < 1e-9 * (z / s.d_star),
        "seed {seed}: ρ1"
    );
    prop_assert!((out.task.rho2 - z / zs).abs() < 1e-9 * (z / zs), "seed {seed}: ρ2");
    let want = eq23_from_truth(&s, d_hat, lambda);
    let rel = (cmd.screw - want).norm() / want.norm();
    prop_assert!(
        rel < 1e-9,
        "seed {seed}: screw {:?} vs eq. 23 {:?} (rel {rel:e})",
        cmd.screw,
        want
    );
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 3000, ..ProptestConfig::default() })]

    #[test]
    fn random_planar_scenes_are_reconstructed_exactly_and_the_screw_is_eq_23(seed in any::<u64>(), n in 4usize..=16) {
        check_scene(seed, n)?;
    }
}

#[test]
fn sixty_four_point_scenes_are_reconstructed_exactly() {
    for seed in 0..50 {
        check_scene(seed, 64).unwrap();
    }
}

#[test]
fn zero_error_gives_a_zero_screw() {
    for seed in 0..200 {
        let s = random_scene(seed, 6);
        let cfg = config(&config_ron(&s.desired_px, &s.intrinsics, s.d_star, "Constant(0.5)", ""));
        let mut pipe = servod::pipeline::Pipeline::new(&cfg);
        let frame = Frame {
            seq: 1,
            stamp_ns: 5,
            count: 6,
            points: s.desired_px,
        };
        let cmd = pipe.tick(5, Some(&frame));
        assert!(cmd.screw.norm() < 1e-12, "seed {seed}: {:?}", cmd.screw);
        assert_eq!(cmd.status, servod::status::StatusCode::Converged);
    }
}
