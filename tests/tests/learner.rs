//! The non-planar learner on the ring family of non-planar targets (`servod_truth::relief_ring`): the camera
//! moved along a straight path from the start to the goal in 80 frames while servod learns
//! the target's structure. The truth: eq. 23 at the true pose of every frame, and the true
//! βᵢ = (d* − n*ᵀx*ᵢ)/Z*ᵢ of the scene.

use nalgebra::Isometry3;
use servod::core::{Controller, Intrinsics};
use servod_sim::world::{Camera, Imperfections};
use servod_truth::{config, config_file, constant, paper, relief_ring, scene_from, SIZE};

const FRAMES: usize = 80;
const LAMBDA: f64 = 0.5;
/// The frames after which learning is over (25 learning frames and a margin).
const LEARNED_BY: usize = 30;

/// What one run along the path gave.
#[derive(Debug, Default)]
struct Run {
    /// Worst relative error of ω, and of v, against eq. 23 over the frames after
    /// [`LEARNED_BY`] that used a learned structure (servod's own screw, this frame's pixels).
    worst_w: f64,
    worst_v: f64,
    /// Frames after [`LEARNED_BY`] that used one homography for all points.
    fallback_frames: usize,
    /// Frames that gave no screw.
    failed: usize,
    /// Largest all-points RMS over the run, px (the parallax).
    max_parallax_px: f64,
    /// Times servod refuted its learned structure.
    refutations: u32,
    /// Worst |β̂ᵢ − βᵢ| of the structure at the end (None: nothing learned).
    beta_error: Option<f64>,
    /// The structure at the end applied to the exact (noise-free) image of the start pose:
    /// its RMS transfer residual, px, and the relative error of ω against eq. 23 there.
    at_start_exact: Option<(f64, f64)>,
}

fn true_beta(k: Intrinsics, world: &[nalgebra::Point3<f64>], desired: Isometry3<f64>, i: usize) -> f64 {
    let s = scene_from(k, world.to_vec(), desired, desired).expect("in view");
    let x = desired.inverse_transform_point(&world[i]).coords;
    (s.d_star - s.n_star.dot(&x)) / x.z
}

fn run(seed: u64, noise_px: f64) -> Run {
    let (k, world, desired, start) = relief_ring(seed);
    let mut cam = Camera::new(k, SIZE, Imperfections { noise_px, dropout: 0.0 }, seed);
    let s0 = scene_from(k, world.clone(), desired, start).expect("in view");
    let mut file = config_file(&s0.desired_px, &k, s0.d_star, constant(LAMBDA));
    file.target.plane_points = Some(vec![0, 1, 2]);
    let mut ctl = Controller::new(config(&file).controller);
    let mut r = Run::default();
    for f in 0..FRAMES {
        let pose: Isometry3<f64> = start.lerp_slerp(&desired, f as f64 / FRAMES as f64);
        let s = scene_from(k, world.clone(), desired, pose).expect("in view");
        let out = ctl.step(&cam.render(&pose, &world));
        let debug = std::env::var_os("LEARNER_DEBUG").is_some();
        let Ok(out) = out else {
            if debug {
                eprintln!("frame {f}: {out:?}");
            }
            r.failed += 1;
            continue;
        };
        let plane = out.plane.expect("a non-planar target");
        if debug {
            let truth = paper::eq23(&s, s.d_star, LAMBDA);
            eprintln!(
                "frame {f}: learned {} low {} refuted {} parallax {:.3} residual {:.3} ω err {:.2e} n* {:?} true n* {:?}",
                plane.learned,
                plane.low_parallax,
                plane.refuted,
                plane.parallax_rms_px,
                plane.residual_px,
                (out.screw.fixed_rows::<3>(3) - truth.fixed_rows::<3>(3)).norm() / truth.fixed_rows::<3>(3).norm(),
                out.selected.solution.n_star.as_slice(),
                s.n_star.as_slice()
            );
        }
        r.max_parallax_px = r.max_parallax_px.max(plane.parallax_rms_px);
        if f < LEARNED_BY {
            continue;
        }
        if plane.low_parallax {
            r.fallback_frames += 1;
            continue;
        }
        let truth = paper::eq23(&s, s.d_star, LAMBDA);
        let rel = |a: usize| {
            (out.screw.fixed_rows::<3>(a) - truth.fixed_rows::<3>(a)).norm()
                / truth.fixed_rows::<3>(a).norm().max(1e-12)
        };
        r.worst_w = r.worst_w.max(rel(3));
        r.worst_v = r.worst_v.max(rel(0));
    }
    if ctl.structure().known() {
        let exact = Camera::new(k, SIZE, Imperfections::NONE, 0).render(&start, &world);
        let truth = paper::eq23(&s0, s0.d_star, LAMBDA);
        r.at_start_exact = ctl.clone().step(&exact).ok().and_then(|o| {
            let p = o.plane?;
            (!p.low_parallax).then(|| {
                let w =
                    (o.screw.fixed_rows::<3>(3) - truth.fixed_rows::<3>(3)).norm() / truth.fixed_rows::<3>(3).norm();
                (p.residual_px, w)
            })
        });
    }
    let st = ctl.structure();
    r.refutations = st.refutations();
    r.beta_error = st.known().then(|| {
        (3..world.len())
            .map(|i| (st.beta(i).unwrap_or(f64::NAN) - true_beta(k, &world, desired, i)).abs())
            .fold(0.0, f64::max)
    });
    r
}

/// Noise-free, a structure servod learned is the true one, and servod learns it whenever
/// the points leave more than `min_parallax_px` (0.5 px) to one homography: after the
/// learning frames every screw is eq. 23 of the true pose. Before the self-checks, 42 of
/// the first 200 scenes kept the all-points homography (0.17–2.0 px of parallax) and a
/// rotation 1–92 % off for the whole run, with an `ok` status.
#[test]
fn noise_free_the_learned_structure_is_never_wrong() {
    let (mut learned, mut below_threshold) = (0, 0);
    for seed in 0..500 {
        let r = run(seed, 0.0);
        assert_eq!(r.failed, 0, "seed {seed}: {r:?}");
        if r.max_parallax_px <= 0.5 {
            // Within the configured noise floor the target counts as planar (documented).
            below_threshold += 1;
            continue;
        }
        assert_eq!(r.fallback_frames, 0, "seed {seed}: parallax, yet one homography: {r:?}");
        assert!(r.worst_w < 1e-9 && r.worst_v < 1e-9, "seed {seed}: {r:?}");
        assert!(r.beta_error.is_some_and(|e| e < 1e-9), "seed {seed}: {r:?}");
        assert_eq!(r.refutations, 0, "seed {seed}: a true structure was refuted: {r:?}");
        learned += 1;
    }
    eprintln!("noise-free: {learned} of 500 scenes learned and exact, {below_threshold} below 0.5 px of parallax");
    assert!(learned >= 450, "only {learned} scenes had parallax to learn from");
}

/// At 0.2 px of noise: how often the structure servod ends with is wrong — applied to the
/// exact image of the start pose it leaves more than 0.5 px (`min_parallax_px`) — how often
/// nothing was learned, how often a structure was refuted, and the structure's own effect
/// on the screw (ω against eq. 23 from that exact image).
#[test]
fn at_a_fifth_of_a_pixel_the_rate_of_wrong_structures() {
    let n = 500usize;
    let (mut wrong, mut refuted, mut unlearned, mut failed) = (0, 0, 0, 0);
    let (mut residual, mut w_err) = (Vec::new(), Vec::new());
    for seed in 0..n as u64 {
        let r = run(seed, 0.2);
        failed += r.failed;
        refuted += (r.refutations > 0) as usize;
        match r.at_start_exact {
            None => unlearned += 1,
            Some((res, w)) => {
                wrong += (res > 0.5) as usize;
                residual.push(res);
                w_err.push(w);
            }
        }
    }
    let pct = |v: &mut Vec<f64>, q: f64| {
        v.sort_by(f64::total_cmp);
        v[((v.len() - 1) as f64 * q) as usize]
    };
    eprintln!(
        "0.2 px, {n} scenes: wrong structures {wrong}, nothing learned {unlearned}, refuted in {refuted}, frames refused {failed}; \
         the final structure on the exact start image: residual p50 {:.3} p99 {:.3} max {:.3} px, ω error p50 {:.4} p99 {:.4} max {:.4}",
        pct(&mut residual, 0.5),
        pct(&mut residual, 0.99),
        pct(&mut residual, 1.0),
        pct(&mut w_err, 0.5),
        pct(&mut w_err, 0.99),
        pct(&mut w_err, 1.0),
    );
    // Measured: 11 of 500 (docs/tuning.md); the bound leaves room for noise in the measure.
    assert!(wrong * 25 <= n, "{wrong} of {n} wrong structures");
    assert!(unlearned * 20 <= n, "nothing learned in {unlearned} of {n} scenes");
}

/// One scene frame by frame, to look into a failure: `SEED=6 NOISE=0.2 LEARNER_DEBUG=1
/// cargo test --release -p servod-tests --test learner one_scene -- --ignored --nocapture`.
#[test]
#[ignore]
fn one_scene() {
    let seed = std::env::var("SEED").map_or(0, |s| s.parse().expect("SEED: a number"));
    let noise = std::env::var("NOISE").map_or(0.0, |n| n.parse().expect("NOISE: px"));
    eprintln!("{:?}", run(seed, noise));
}
