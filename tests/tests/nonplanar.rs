//! Non-planar targets (paper Section IV-A): the homography of the virtual plane through
//! three points, from all points, against the ground truth of random scenes; the
//! low-parallax fallback; and the closed loop on twelve marks on three planes.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use proptest::prelude::*;
use servod::config::Scheme;
use servod::core::virtual_plane::{estimate_plane, PlaneError, Structure};
use servod::core::{Controller, Intrinsics};
use servod_sim::engine::ClosedLoop;
use servod_sim::world::{look_at, Camera, Imperfections};
use servod_truth::{adaptive, config, config_file, constant, random_scene_with_relief, Scene, SIZE};

fn nonplanar_config(s: &Scene, scheme: Scheme) -> servod::config::Config {
    let mut file = config_file(&s.desired_px, &s.intrinsics, s.d_star, constant(0.5));
    file.target.plane_points = Some(vec![0, 1, 2]);
    file.target.normal_star = Some((s.n_star.x, s.n_star.y, s.n_star.z));
    file.law.scheme = scheme;
    config(&file)
}

/// Checks one scene; `Ok(false)` when the scene has too little parallax to test the
/// non-planar path (the callers count the scenes really checked and require a minimum).
fn check(seed: u64, n: usize) -> Result<bool, TestCaseError> {
    let s = random_scene_with_relief(seed, n, 0.08);
    // Enough parallax for the epipolar geometry (else the fallback is exercised, below).
    if s.t_over_d.norm() * s.d_star < 0.05 {
        return Ok(false);
    }
    let cfg = nonplanar_config(&s, Scheme::TwoAndAHalfD);
    let mut ctl = Controller::new(cfg.controller);
    let out = ctl
        .step(&s.current_px)
        .map_err(|e| TestCaseError::fail(format!("seed {seed}: {e}")))?;
    let plane = out.plane.expect("non-planar path");
    if plane.low_parallax {
        return Ok(false); // the points happen to be explained by one homography
    }
    let sol = out.selected.solution;
    let worst = (sol.r - s.r)
        .norm()
        .max((sol.t_over_d - s.t_over_d).norm())
        .max((sol.n_star - s.n_star).norm());
    WORST.with(|w| w.set(w.get().max(worst)));
    prop_assert!(
        (sol.r - s.r).norm() < 1e-9,
        "seed {seed}: R off by {:e}",
        (sol.r - s.r).norm()
    );
    prop_assert!(
        (sol.t_over_d - s.t_over_d).norm() < 1e-9,
        "seed {seed}: t/d* off by {:e}",
        (sol.t_over_d - s.t_over_d).norm()
    );
    prop_assert!((sol.n_star - s.n_star).norm() < 1e-9, "seed {seed}: n*");
    let (z, zs) = s.depths(0);
    prop_assert!((out.task.rho1 / (z / s.d_star) - 1.0).abs() < 1e-9, "seed {seed}: ρ1");
    prop_assert!((out.task.rho2 / (z / zs) - 1.0).abs() < 1e-9, "seed {seed}: ρ2");
    Ok(true)
}

thread_local! { static WORST: std::cell::Cell<f64> = const { std::cell::Cell::new(0.0) }; }

/// Proptest's runner driven by hand, so the cases really checked can be counted: a scene
/// generator that lost its parallax would otherwise pass 1000 vacuous cases.
#[test]
fn random_non_planar_scenes_give_the_virtual_planes_exact_motion() {
    // A fixed seed: the same 1000 cases every run (a failure is reproducible as printed).
    let mut runner = proptest::test_runner::TestRunner::new(ProptestConfig {
        cases: 1000,
        rng_seed: proptest::test_runner::RngSeed::Fixed(7),
        ..ProptestConfig::default()
    });
    let checked = std::cell::Cell::new(0u32);
    runner
        .run(&(any::<u64>(), 8usize..=32), |(seed, n)| {
            checked.set(checked.get() + check(seed, n)? as u32);
            Ok(())
        })
        .unwrap();
    assert!(
        checked.get() >= 800,
        "only {} of 1000 cases were checked",
        checked.get()
    );
}

#[test]
fn report_the_worst_error_over_a_thousand_scenes() {
    let mut checked = 0;
    for seed in 0..1000 {
        checked += check(seed * 7919, 8 + (seed as usize % 25)).unwrap() as u32;
    }
    eprintln!(
        "worst max(|ΔR|, |Δt/d*|, |Δn*|) over {checked} of 1000 non-planar scenes: {:e}",
        WORST.with(|w| w.get())
    );
    // A scene generator that lost its parallax would make every check vacuous.
    assert!(
        checked >= 800,
        "only {checked} of 1000 scenes had the parallax to be checked"
    );
}

#[test]
fn without_translation_the_low_parallax_fallback_gives_the_exact_rotation() {
    for seed in 0..50 {
        let mut s = random_scene_with_relief(seed, 12, 0.08);
        // Rotate the desired camera in place: t = 0, every plane's homography is R.
        let rot = UnitQuaternion::from_scaled_axis(Vector3::new(0.05, -0.08, 0.3));
        s.current_pose = Isometry3::from_parts(s.desired_pose.translation, s.desired_pose.rotation * rot);
        let cam = Camera::new(s.intrinsics, (1e6, 1e6), Imperfections::NONE, 0);
        let mut c = cam.clone();
        s.current_px = c.render(&s.current_pose, &s.world);
        let truth = (s.current_pose.inverse() * s.desired_pose)
            .rotation
            .to_rotation_matrix()
            .into_inner();
        let p = estimate_plane(
            &s.desired_px,
            &s.current_px,
            [0, 1, 2],
            &s.intrinsics,
            1.0,
            &Default::default(),
            &mut { Structure::UNKNOWN },
        )
        .unwrap();
        assert!(p.low_parallax, "seed {seed}");
        let mut ctl = Controller::new(nonplanar_config(&s, Scheme::TwoAndAHalfD).controller);
        let out = ctl.step(&s.current_px).unwrap();
        assert!((out.selected.solution.r - truth).norm() < 1e-9, "seed {seed}");
        assert!(out.selected.solution.t_over_d.norm() < 1e-9);
    }
}

#[test]
fn fewer_than_eight_points_with_parallax_are_refused() {
    let s = random_scene_with_relief(3, 12, 0.08);
    let estimate = |valid: u64| {
        let mut current = s.current_px;
        current.valid = valid;
        let mut structure = Structure::UNKNOWN;
        estimate_plane(
            &s.desired_px,
            &current,
            [0, 1, 2],
            &s.intrinsics,
            1e-6,
            &Default::default(),
            &mut structure,
        )
    };
    assert_eq!(estimate(0b111_1111).unwrap_err(), PlaneError::TooFewPoints); // 7 points
    assert_eq!(estimate(0xfff & !0b10).unwrap_err(), PlaneError::TooFewPoints); // a plane point missing
}

/// Twelve marks on three parallel planes 4 cm apart (the paper's target is twelve marks on
/// three planes; its exact geometry is not given), the virtual plane through marks 0, 1, 2.
pub fn twelve_marks() -> Vec<Point3<f64>> {
    let mut v = Vec::new();
    for (k, z) in [0.0, 0.04, -0.04].into_iter().enumerate() {
        let x0 = -0.09 + 0.07 * k as f64;
        for (dx, dy) in [(0.0, -0.06), (0.05, -0.06), (0.0, 0.06), (0.05, 0.06)] {
            v.push(Point3::new(x0 + dx, dy, z));
        }
    }
    // π through marks 0, 1, 2 (all on z = 0): swap so that 0, 1, 2 are the first plane's.
    v
}

#[test]
fn the_closed_loop_converges_on_twelve_marks_on_three_planes_from_the_table_i_displacement() {
    twelve_mark_loop(0.0, 1e-6);
}

/// The true camera of servod_sim's scenarios (812/795 px, centre (331, 247)).
const TRUE_CAMERA: Intrinsics = Intrinsics {
    fx: 812.0,
    fy: 795.0,
    skew: 0.0,
    cx: 331.0,
    cy: 247.0,
};

/// The desired pose 0.6 m in front of the twelve marks, the Table I start, and the
/// displacement between them. Table I: uθ = (28.1, −33.8, 96.1)°, t/‖t‖ = (−0.11, 0.99, 0.10)
/// for x = R x* + t; ‖t‖ is not given: with this target and camera, 0.4 m is the smallest of
/// 0.05…0.5 m that keeps all twelve marks in view at the start (explore_table_i_start).
fn table_i_poses() -> (Isometry3<f64>, Isometry3<f64>, Isometry3<f64>) {
    let desired_pose = look_at(Point3::new(0.0, 0.0, -0.6), Point3::origin(), Vector3::y());
    let tu = Vector3::new(28.1f64, -33.8, 96.1).map(f64::to_radians);
    let t = Vector3::new(-0.11, 0.99, 0.10).normalize() * 0.4;
    let current_from_desired = Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_scaled_axis(tu));
    (
        desired_pose,
        desired_pose * current_from_desired.inverse(),
        current_from_desired,
    )
}

fn twelve_mark_loop(noise_px: f64, tolerance_px: f64) {
    let k = Intrinsics {
        fx: 800.0,
        fy: 790.0,
        skew: 0.0,
        cx: 330.0,
        cy: 245.0,
    };
    let world = twelve_marks();
    let (desired_pose, start, _) = table_i_poses();
    let mut cam = Camera::new(k, SIZE, Imperfections::NONE, 1);
    let desired_px = cam.render(&desired_pose, &world);
    let exact = cam.clone();
    cam.imperfections.noise_px = noise_px;
    assert!(
        cam.all_visible(&start, &world),
        "the start pose does not see every mark"
    );
    let s = Scene {
        intrinsics: k,
        world: world.clone(),
        desired_pose,
        current_pose: start,
        desired_px,
        current_px: desired_px,
        r: Default::default(),
        t_over_d: Vector3::zeros(),
        n_star: Vector3::z(),
        d_star: 0.5,
    };
    let coarse = Intrinsics {
        fx: 780.0,
        fy: 780.0,
        skew: 0.0,
        cx: 320.0,
        cy: 240.0,
    };
    let mut file = config_file(&s.desired_px, &coarse, 0.5, adaptive());
    file.target.plane_points = Some(vec![0, 1, 2]);
    (file.safety.max_linear, file.safety.max_angular) = (0.25, 0.8);
    let mut sim = ClosedLoop::new(&config(&file), cam, world.clone(), start, 1e-3, 40);
    let mut always_visible = true;
    for _ in 0..60_000u64 {
        if let Some(f) = sim.tick().frame {
            always_visible &= f.points.count_valid() == world.len();
        }
    }
    let (pose, pipe) = (sim.pose, &sim.pipeline);
    let end = exact.clone().render(&pose, &world);
    let err = (0..world.len())
        .map(|i| (end.xy[i] - s.desired_px.xy[i]).norm())
        .fold(0.0, f64::max);
    let c = pipe.counters();
    eprintln!("twelve marks, noise {noise_px} px: final error {err:.2e} px, frames used {} of {}, visible throughout: {always_visible}; reasons {:?}", c.frames_used, c.frames_seen, c.reasons);
    assert!(always_visible, "a mark left the image");
    assert!(err < tolerance_px, "final error {err} px");
}

/// The Table I start with the twelve marks: exact (true) intrinsics, so the only error
/// source is the pixel noise.
#[test]
fn the_first_frame_at_the_table_i_pose_is_estimated_within_the_noise() {
    let k = TRUE_CAMERA;
    let world = twelve_marks();
    let (desired_pose, start, current_from_desired) = table_i_poses();
    let truth = current_from_desired.rotation.to_rotation_matrix().into_inner();
    let desired_px = Camera::new(k, SIZE, Imperfections::NONE, 0).render(&desired_pose, &world);
    let mut file = config_file(&desired_px, &k, 0.6, constant(0.1));
    file.target.plane_points = Some(vec![0, 1, 2]);
    let cfg = config(&file);
    let mut worst: f64 = 0.0;
    for seed in 0..40 {
        let mut cam = Camera::new(
            k,
            SIZE,
            Imperfections {
                noise_px: 0.2,
                dropout: 0.0,
            },
            seed,
        );
        let mut ctl = Controller::new(cfg.controller);
        let out = ctl
            .step(&cam.render(&start, &world))
            .expect("a frame with ample parallax");
        let p = out.plane.expect("non-planar path");
        assert!(p.learned && !p.low_parallax);
        // Rotation error as an angle.
        let err = nalgebra::Rotation3::from_matrix_unchecked(out.selected.solution.r * truth.transpose()).angle();
        worst = worst.max(err);
    }
    eprintln!("Table I first frame, 0.2 px noise, 40 draws: worst rotation error {worst:.4} rad");
    // Measured 0.016 rad; the projective three-point construction this replaced gave up to 2.3.
    assert!(worst < 0.03, "worst rotation error {worst} rad");
}

/// Near the goal, a few pixels of parallax and some noise: the frames along the Table I
/// path where one homography leaves 3–6 px (from three quarters of the way on) at
/// 0.2 px noise, coarse calibration, each a run's first frame. Most of them must teach the
/// structure, and what they teach must give the true rotation. With only the essential
/// matrix's and the all-points homography's own starts, 11 of 30 taught (the refinement
/// stopped at about a third of the homography's residual); the rest were refused.
#[test]
fn frames_near_the_goal_with_a_few_pixels_of_parallax_teach_the_true_structure() {
    let k = TRUE_CAMERA;
    let coarse = Intrinsics {
        fx: 800.0,
        fy: 800.0,
        skew: 0.0,
        cx: 320.0,
        cy: 240.0,
    };
    let world = twelve_marks();
    let (desired_pose, start, _) = table_i_poses();
    let desired_px = Camera::new(k, SIZE, Imperfections::NONE, 0).render(&desired_pose, &world);
    let mut file = config_file(&desired_px, &coarse, 0.5, constant(0.1));
    file.target.plane_points = Some(vec![0, 1, 2]);
    let cfg = config(&file);
    let (mut taught, mut frames, mut errors) = (0, 0, Vec::new());
    for (j, f) in [0.75, 0.8, 0.85].into_iter().enumerate() {
        let pose = start.lerp_slerp(&desired_pose, f);
        let truth = (pose.inverse() * desired_pose).rotation.to_rotation_matrix();
        for seed in 0..10 {
            let noise = Imperfections {
                noise_px: 0.2,
                dropout: 0.0,
            };
            let frame = Camera::new(k, SIZE, noise, 100 * j as u64 + seed).render(&pose, &world);
            let mut ctl = Controller::new(cfg.controller);
            frames += 1;
            let Ok(out) = ctl.step(&frame) else { continue };
            let p = out.plane.expect("non-planar path");
            assert!(
                (2.5..6.0).contains(&p.parallax_rms_px),
                "f {f}: parallax {} px",
                p.parallax_rms_px
            );
            if p.learned {
                taught += 1;
                let r = nalgebra::Rotation3::from_matrix_unchecked(out.selected.solution.r);
                errors.push((r * truth.inverse()).angle().to_degrees());
            }
        }
    }
    errors.sort_by(f64::total_cmp);
    let (median, worst) = (errors.get(errors.len() / 2).copied(), errors.last().copied());
    eprintln!(
        "near the goal, 0.2 px: {taught} of {frames} frames taught; rotation error median {median:?} max {worst:?} deg"
    );
    assert!(taught >= 27, "{taught} of {frames} frames taught");
    // One homography for all points is off by 5–9 degrees on these frames.
    assert!(
        median.is_some_and(|m| m < 1.5) && worst.is_some_and(|w| w < 5.0),
        "{errors:?}"
    );
}

#[test]
fn with_pixel_noise_the_closed_loop_on_twelve_marks_converges_to_within_the_noise() {
    twelve_mark_loop(0.2, 1.0);
}

/// `servod replay` end to end on the twelve-mark target: frames rendered along a path from
/// the Table I pose to the goal (exact intrinsics, no noise) are replayed through the
/// binary; every command's rotation must be ω = −λ θu with θu of the true relative pose
/// (the 2½D law's eq. 23, second row), which only holds if π's homography was right.
#[test]
fn servod_replay_drives_a_non_planar_target_with_the_true_rotation() {
    use servod_sim::scenario::Scenario;
    use servod_sim::study::{variant, Calibration};
    let s = variant(&Scenario::twelve_marks_table_i(), Calibration::Exact, 0);
    let lambda = 0.3;
    let law = servod::config::LawSection {
        converged_tolerance: 1e-12,
        ..servod::config::LawSection::with_gain(constant(lambda))
    };
    let mut file = s
        .servod_config_file(servod::config::ServicesSection::under("replay"), law)
        .unwrap();
    // Wide limits, no acceleration limit: only the law is seen.
    file.safety = servod::config::SafetySection::new(150.0, 200.0, 5.0, 5.0);
    let text = file.to_ron();
    let dir = tempfile::tempdir().unwrap();
    let cfg_path = dir.path().join("twelve.ron");
    std::fs::write(&cfg_path, &text).unwrap();
    let (start, goal) = (s.initial.pose(), s.desired.pose());
    let mut cam = s.true_camera(0);
    cam.imperfections = Imperfections::NONE;
    let mut csv = servod::offline::replay::FramesWriter::new(Vec::new(), 12, false).unwrap();
    let mut truths = Vec::new();
    for k in 0..50u64 {
        let a = k as f64 / 49.0;
        let pose = start.lerp_slerp(&goal, a);
        // The straight path lets a mark or two leave the view on the way: written as nan.
        let px = cam.render(&pose, &s.world());
        csv.write(k + 1, 1_000_000_000 + k * 40_000_000, None, &px).unwrap();
        // x = R x* + t: R of current ← desired; the law's θu is that of Rᵀ.
        let r = (pose.inverse() * goal).rotation.to_rotation_matrix().into_inner();
        truths.push(servod_truth::paper::theta_u(&r.transpose()));
    }
    let frames = dir.path().join("frames.csv");
    std::fs::write(&frames, csv.into_inner().unwrap()).unwrap();
    let out = servod_testkit::output_within(
        std::process::Command::new(servod_cell::cell::binary("servod")).args([
            "replay",
            "--config",
            cfg_path.to_str().unwrap(),
            "--frames",
            frames.to_str().unwrap(),
        ]),
        std::time::Duration::from_secs(60),
    );
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .unwrap_or_else(|| panic!("{name} in {header:?}"))
    };
    let (wx, wy, wz, st) = (col("wx"), col("wy"), col("wz"), col("status"));
    let mut checked = 0;
    for (k, line) in lines.enumerate() {
        let f: Vec<&str> = line.split(',').collect();
        if f[st] != "ok" {
            continue; // a frame servod could not use (a plane point out of view): screw held
        }
        let w = Vector3::new(
            f[wx].parse().unwrap(),
            f[wy].parse().unwrap(),
            f[wz].parse::<f64>().unwrap(),
        );
        let want = -lambda * truths[k];
        assert!(
            (w - want).norm() <= 1e-7 * (1.0 + want.norm()),
            "frame {k}: ω {w:?} vs {want:?}"
        );
        checked += 1;
    }
    eprintln!("replay: {checked} of 50 commands checked against the true rotation");
    assert!(checked >= 40, "only {checked} frames usable");
}

/// 2D servoing with L(s, Ẑ) on a non-planar target uses every point's own depth, which the
/// learned parallax gives (Z*ᵢ = d*/(n*ᵀm*ᵢ + βᵢ), Zᵢ/Z*ᵢ = (H m*ᵢ + βᵢ t/d*)_z): with d̂* = d*
/// the screw is −λ L⁺(s − s*) with the scene's true depths.
#[test]
fn the_current_interaction_matrix_of_a_non_planar_target_uses_the_true_depths() {
    let mut checked = 0;
    for seed in 0..200 {
        let s = random_scene_with_relief(seed, 12, 0.08);
        if s.t_over_d.norm() * s.d_star < 0.1 {
            continue; // needs parallax to learn β from this one frame
        }
        let lambda = 0.5;
        let mut ctl = Controller::new(nonplanar_config(&s, Scheme::ImageBasedCurrent).controller);
        let Ok(out) = ctl.step(&s.current_px) else { continue };
        if !out.plane.is_some_and(|p| p.learned) {
            continue;
        }
        // Independent: L stacked from eq. 1 with the true depths, pseudo-inverse by SVD.
        let mut l = nalgebra::DMatrix::<f64>::zeros(24, 6);
        let mut err = nalgebra::DVector::<f64>::zeros(24);
        for i in 0..12 {
            let (m, ms) = (s.m(i), s.m_star(i));
            let z = s.depths(i).0;
            let (x, y) = (m.x, m.y);
            let rows = [
                [-1.0 / z, 0.0, x / z, x * y, -(1.0 + x * x), y],
                [0.0, -1.0 / z, y / z, 1.0 + y * y, -x * y, -x],
            ];
            for c in 0..6 {
                l[(2 * i, c)] = rows[0][c];
                l[(2 * i + 1, c)] = rows[1][c];
            }
            err[2 * i] = m.x - ms.x;
            err[2 * i + 1] = m.y - ms.y;
        }
        let want = -lambda * l.pseudo_inverse(1e-12).unwrap() * err;
        let rel = (out.screw - nalgebra::Vector6::from_column_slice(want.as_slice())).norm() / want.norm();
        assert!(rel < 1e-7, "seed {seed}: relative error {rel:e}");
        checked += 1;
    }
    assert!(checked > 50, "only {checked} scenes checked");
}
