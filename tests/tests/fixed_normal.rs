//! n* as a constant of the run: with `target.normal_star` given, servod fits each frame's
//! homography as R + t n*ᵀ with n* fixed. Its screw under pixel noise against the truth
//! (eq. 23 at each scene's true pose, `paper.rs`), beside servod's one-frame estimate (the
//! 8-dof fit) and the textbook SVD DLT; and a prior that is wrong is refuted along a path.

use nalgebra::{Rotation3, Vector3, Vector6};
use rand::rngs::StdRng;
use rand::SeedableRng;
use rand_distr::Distribution;
use servod::config::ConfigFile;
use servod::core::homography::{estimate, HomographyOptions};
use servod::core::Controller;
use servod_truth::baselines::{median, noisy, screw_from_g, svd_dlt};
use servod_truth::{config, config_file, constant, random_scene, ring_scene, Scene};

const LAMBDA: f64 = 0.5;
const SCENES: u64 = 2000;

fn file_for(s: &Scene, normal_star: Option<Vector3<f64>>) -> ConfigFile {
    let mut file = config_file(&s.desired_px, &s.intrinsics, s.d_star, constant(LAMBDA));
    file.target.normal_star = normal_star.map(|n| (n.x, n.y, n.z));
    file
}

fn relative(v: &Vector6<f64>, truth: &Vector6<f64>) -> f64 {
    (v - truth).norm() / truth.norm()
}

/// A scene family: its name and its scene of a seed.
type Family = (&'static str, fn(u64) -> Scene);

struct Errors {
    fixed: Vec<f64>,
    one_frame: Vec<f64>,
    dlt: Vec<f64>,
}

fn study(make: fn(u64) -> Scene, sigma: f64) -> Errors {
    let mut rng = StdRng::seed_from_u64(22);
    let opts = HomographyOptions::default();
    let mut e = Errors {
        fixed: vec![],
        one_frame: vec![],
        dlt: vec![],
    };
    for seed in 0..SCENES {
        let s = make(seed);
        let cur = noisy(&s, &mut rng, sigma);
        let truth = servod_truth::paper::eq23(&s, s.d_star, LAMBDA);
        let mut ctl = Controller::new(config(&file_for(&s, Some(s.n_star))).controller);
        let (Ok(out), Ok(fit)) = (ctl.step(&cur), estimate(&s.desired_px, &cur, &opts)) else {
            continue;
        };
        let (Some(one), Some(dlt)) = (
            screw_from_g(&s, &fit.g, &cur, LAMBDA),
            screw_from_g(&s, &svd_dlt(&s.desired_px, &cur), &cur, LAMBDA),
        ) else {
            continue;
        };
        assert!(
            ctl.normal_prior().in_use,
            "the fit with n* fixed was not used: {:?}",
            ctl.normal_prior()
        );
        e.fixed.push(relative(&out.screw, &truth));
        e.one_frame.push(relative(&one, &truth));
        e.dlt.push(relative(&dlt, &truth));
    }
    assert!(e.fixed.len() as u64 >= SCENES * 98 / 100, "{} scenes", e.fixed.len());
    e
}

#[test]
fn with_n_star_given_the_screw_error_is_at_most_half_the_one_frame_estimates_and_the_dlts() {
    let families: [Family; 3] = [
        ("ring of 10-25 % of d*, 8 points", |k| ring_scene(100_000 + k, 8)),
        ("ring of 10-25 % of d*, 16 points", |k| ring_scene(300_000 + k, 16)),
        ("spread quadrilateral, 8 points", |k| random_scene(200_000 + k, 8)),
    ];
    for (name, make) in families {
        for sigma in [0.5, 1.0] {
            let e = study(make, sigma);
            let (f, o, d) = (
                median(e.fixed.clone()),
                median(e.one_frame.clone()),
                median(e.dlt.clone()),
            );
            eprintln!(
                "{name} σ={sigma}: median relative screw error n* fixed {f:.5}, one-frame {o:.5}, DLT {d:.5}: ×{:.3} and ×{:.3}",
                f / o,
                f / d
            );
            assert!(
                f <= 0.5 * o && f <= 0.5 * d,
                "{name} σ={sigma}: {f} against {o} and {d}"
            );
        }
    }
}

/// Frame k of `frames` along the first half of the straight path (lerp of the translation,
/// slerp of the rotation) from the scene's start towards its goal, where the displacement is
/// large enough to show n*: the scene there, with its exact truth.
fn along_path(s: &Scene, k: usize, frames: usize) -> Option<Scene> {
    let pose = s
        .current_pose
        .lerp_slerp(&s.desired_pose, 0.5 * k as f64 / frames as f64);
    servod_truth::scene_from(s.intrinsics, s.world.clone(), s.desired_pose, pose)
}

/// The prior's evidence along 25-frame paths (0.5 px): the true n* must stay (no false
/// refutation), a 10° wrong one is refuted where the frames show it, and where they do not,
/// holding the wrong n* must be no worse than having no prior at all.
#[test]
fn a_prior_ten_degrees_off_is_refuted_where_the_frames_show_it_and_the_right_one_is_kept() {
    const FRAMES: usize = 25;
    let mut rng = StdRng::seed_from_u64(5);
    let noise = rand_distr::Normal::new(0.0, 0.5).unwrap();
    let (mut refuted, mut kept, mut paths) = (0, 0, 0);
    let (mut wrong_errors, mut none_errors) = (vec![], vec![]);
    for seed in 0..200 {
        let s = ring_scene(500_000 + seed, 8);
        let axis = nalgebra::Unit::new_normalize(s.n_star.cross(&Vector3::x()));
        let wrong = Rotation3::from_axis_angle(&axis, 10f64.to_radians()) * s.n_star;
        let mut bad = Controller::new(config(&file_for(&s, Some(wrong))).controller);
        let mut good = Controller::new(config(&file_for(&s, Some(s.n_star))).controller);
        let mut none = Controller::new(config(&file_for(&s, None)).controller);
        let Some(frames) = (0..FRAMES)
            .map(|k| along_path(&s, k, FRAMES))
            .collect::<Option<Vec<_>>>()
        else {
            continue;
        };
        for (k, f) in frames.iter().enumerate() {
            let mut cur = f.current_px;
            for i in 0..cur.len {
                cur.xy[i] += nalgebra::Vector2::new(noise.sample(&mut rng), noise.sample(&mut rng));
            }
            let truth = servod_truth::paper::eq23(f, f.d_star, LAMBDA);
            let (b, _, n) = (bad.step(&cur), good.step(&cur), none.step(&cur));
            if let (Ok(b), Ok(n), true) = (b, n, k >= FRAMES - 10) {
                wrong_errors.push(relative(&b.screw, &truth));
                none_errors.push(relative(&n.screw, &truth));
            }
        }
        paths += 1;
        refuted += bad.normal_prior().refuted as u32;
        kept += !good.normal_prior().refuted as u32;
    }
    let (w, n) = (median(wrong_errors), median(none_errors));
    eprintln!(
        "10° off: refuted in {refuted} of {paths} paths of {FRAMES} frames; the true n* kept in {kept}; \
         median screw error over the last 10 frames with the wrong prior {w:.5}, without a prior {n:.5}"
    );
    assert!(paths >= 150, "{paths} paths");
    assert!(
        kept as f64 >= 0.99 * paths as f64,
        "the true n* refuted in {} of {paths}",
        paths - kept
    );
    assert!(refuted as f64 >= 0.4 * paths as f64, "{refuted} of {paths}");
    assert!(w <= 1.05 * n, "with the wrong prior {w}, without {n}");
}

/// What servod reports (Status's `normal_star_source`) comes from the command the pipeline
/// makes: with n* given it constrained the fit; without, nothing did.
#[test]
fn the_pipelines_command_says_whether_n_star_constrained_the_fit() {
    let s = ring_scene(7, 8);
    let (with, _) = servod_tests::first_frame(&config(&file_for(&s, Some(s.n_star))), &s.current_px);
    let (without, _) = servod_tests::first_frame(&config(&file_for(&s, None)), &s.current_px);
    assert!(with.normal_prior.in_use && !with.normal_prior.refuted);
    assert!(!without.normal_prior.in_use);
}

/// Steady frames (core/step.rs, `FULL_FIT_EVERY`): with the true n* given, most frames of a
/// path are fitted from the last frame's solution alone (one Gauss–Newton step), and their
/// screws are as close to the truth (eq. 23 at the frame's true pose) as the full fit's (the
/// 8-dof fit, its decomposition, then two steps with n* fixed) on the same frames, as a fresh
/// controller makes it.
#[test]
fn steady_frames_are_as_accurate_as_the_full_fit() {
    const FRAMES: usize = 40;
    let mut rng = StdRng::seed_from_u64(9);
    let noise = rand_distr::Normal::new(0.0, 0.5).unwrap();
    let (mut frames_seen, mut refuted) = (0, 0);
    let (mut steady, mut full) = (vec![], vec![]);
    for seed in 0..100 {
        let s = ring_scene(700_000 + seed, 8);
        let file = file_for(&s, Some(s.n_star));
        let mut ctl = Controller::new(config(&file).controller);
        let Some(path) = (0..FRAMES)
            .map(|k| along_path(&s, k, FRAMES))
            .collect::<Option<Vec<_>>>()
        else {
            continue;
        };
        for f in &path {
            let mut cur = f.current_px;
            for i in 0..cur.len {
                cur.xy[i] += nalgebra::Vector2::new(noise.sample(&mut rng), noise.sample(&mut rng));
            }
            let before = ctl.steady_frames();
            let Ok(out) = ctl.step(&cur) else { continue };
            frames_seen += 1;
            if ctl.steady_frames() == before {
                continue;
            }
            let Ok(fresh) = Controller::new(config(&file).controller).step(&cur) else {
                continue;
            };
            let truth = servod_truth::paper::eq23(f, f.d_star, LAMBDA);
            steady.push(relative(&out.screw, &truth));
            full.push(relative(&fresh.screw, &truth));
        }
        refuted += ctl.normal_prior().refuted as u32;
    }
    let n = steady.len();
    assert!(frames_seen >= 3000, "{frames_seen} frames");
    assert!(n as f64 >= 0.6 * frames_seen as f64, "{n} steady of {frames_seen}");
    let (st, fu) = (median(steady), median(full));
    eprintln!(
        "steady frames: {n} of {frames_seen}; median relative screw error {st:.5} against the full fit's {fu:.5} \
         on the same frames (×{:.3}); the true n* refuted in {refuted} of 100 paths",
        st / fu
    );
    assert!(st <= 1.02 * fu, "steady frames {st} against the full fit's {fu}");
    // As often as with the full fit on every frame (one path in a hundred, at 40 frames).
    assert!(refuted <= 2, "the true n* refuted in {refuted} of 100 paths");
}

/// Exact frames along a long smooth path (400 frames, 16 s at 25 fps), the true n* given:
/// every steady frame's fit with n* fixed stays exact. The steady frames start from the last
/// two frames' rotations moved on by their turn; a product of rotation matrices there, kept
/// from frame to frame, drifts off the rotations (its rounding doubles at each frame), and
/// the fit then stops fitting exact points.
#[test]
fn steady_frames_stay_exact_along_a_long_path() {
    const FRAMES: usize = 400;
    let s = ring_scene(800_001, 8);
    let mut ctl = Controller::new(config(&file_for(&s, Some(s.n_star))).controller);
    let (mut steady, mut worst) = (0, 0.0f64);
    for k in 0..FRAMES {
        let f = along_path(&s, k, FRAMES).expect("the path stays in view");
        let before = ctl.steady_frames();
        let out = ctl.step(&f.current_px).unwrap();
        if ctl.steady_frames() > before {
            steady += 1;
            worst = worst.max(out.fit.rms_px);
        }
    }
    assert!(steady >= FRAMES * 3 / 4, "{steady} steady frames");
    assert!(worst < 1e-9, "a steady frame's fit left {worst} px RMS on exact points");
    assert!(!ctl.normal_prior().refuted);
}
