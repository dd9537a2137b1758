//! The reconstruction and the law against the exact quantities of random planar scenes
//! (random plane, poses and intrinsics; exact projection).

use proptest::prelude::*;
use servod::core::decomposition::candidates;
use servod_tests::first_frame;
use servod_truth::{config, config_file, constant, random_scene};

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
    let (d_hat, lambda) = (0.8 * s.d_star, 0.3);
    let mut file = config_file(&s.desired_px, &s.intrinsics, d_hat, constant(lambda));
    file.target.normal_star = Some((s.n_star.x, s.n_star.y, s.n_star.z));
    let cfg = config(&file);
    let (cmd, pipe) = first_frame(&cfg, &s.current_px);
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
    let want = servod_truth::paper::eq23(&s, d_hat, lambda);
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
    // A fixed seed: the same 3000 cases every run.
    #![proptest_config(ProptestConfig {
        cases: 3000,
        rng_seed: proptest::test_runner::RngSeed::Fixed(3),
        ..ProptestConfig::default()
    })]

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
        let cfg = config(&config_file(&s.desired_px, &s.intrinsics, s.d_star, constant(0.5)));
        let (cmd, _) = first_frame(&cfg, &s.desired_px);
        assert!(cmd.screw.norm() < 1e-12, "seed {seed}: {:?}", cmd.screw);
        assert_eq!(cmd.status, servod::cycle::status::StatusCode::Converged);
    }
}

/// Without a prior for n*, one frame: the solution servod selects against the true one.
/// The two physically admissible decompositions can differ only in the plane's normal by a
/// few degrees; servod then picks the one whose normal is nearer the desired optical axis.
/// Judged against the truth: the selected R, t/d*, n* are the true ones to 1e-9 in most
/// scenes, and wherever they are not, the true solution was among the admissible ones (a
/// one-frame ambiguity, not a wrong computation).
#[test]
fn without_a_prior_the_selected_decomposition_is_judged_against_the_truth() {
    let (mut right, mut ambiguous, total) = (0, 0, 500);
    for seed in 0..total {
        let s = random_scene(seed, 8);
        let cfg = config(&config_file(&s.desired_px, &s.intrinsics, s.d_star, constant(0.3)));
        let (_, pipe) = first_frame(&cfg, &s.current_px);
        let out = *pipe.last_output().expect("a valid frame gives an output");
        let sol = out.selected.solution;
        let off = (sol.r - s.r)
            .norm()
            .max((sol.t_over_d - s.t_over_d).norm())
            .max((sol.n_star - s.n_star).norm());
        if off < 1e-9 {
            right += 1;
        } else {
            // The truth must be one of the candidates servod chose among.
            let h = s.intrinsics.inverse_matrix()
                * servod::core::homography::estimate(&s.desired_px, &s.current_px, &Default::default())
                    .unwrap()
                    .g
                * s.intrinsics.matrix();
            let c = candidates(&h).unwrap();
            let truth_is_a_candidate = c.solutions[..c.count].iter().any(|k| {
                (k.r - s.r)
                    .norm()
                    .max((k.t_over_d - s.t_over_d).norm())
                    .max((k.n_star - s.n_star).norm())
                    < 1e-9
            });
            assert!(
                truth_is_a_candidate,
                "seed {seed}: wrong selection and the truth was not a candidate"
            );
            ambiguous += 1;
        }
    }
    eprintln!("without a prior: {right}/{total} exact, {ambiguous} one-frame ambiguities");
    // Measured 491/500; a selection rule that ignores the optical axis or visibility drops below.
    assert!(
        right * 100 >= total * 95,
        "only {right}/{total} selections are the true solution"
    );
}
