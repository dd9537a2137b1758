//! Criterion group `control_step`: the whole step from pixels (`full/N`, N = 4, 8, 16, 64,
//! with 0.5 px noise so the refinement does real work), the law alone from e (`law`), and a
//! cycle between frames with and without the frame-age compensation (`held/on`, `held/off`).
//! The step's result is kept where it was returned and only its address escapes, as the
//! pipeline reads a few fields of it in place (a copy of the 0.5 kB output per call, e.g.
//! through `Result::ok`, would be the benchmark's own cost).

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use nalgebra::{Vector2, Vector6};
use rand::rngs::StdRng;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use servod::config::Compensation;
use servod::core::control_law::two_and_a_half_d;
use servod::core::{Controller, PointSet};
use servod::cycle::frame::Frame;
use servod::cycle::motion::RobotSample;
use servod::cycle::pipeline::Pipeline;
use servod_truth::{config, config_file, constant, random_scene};

fn noisy_frames(current: &PointSet, count: usize, seed: u64) -> Vec<PointSet> {
    let mut rng = StdRng::seed_from_u64(seed);
    let n = Normal::new(0.0, 0.5).unwrap();
    (0..count)
        .map(|_| {
            let mut p = *current;
            for i in 0..p.len {
                p.xy[i] += Vector2::new(n.sample(&mut rng), n.sample(&mut rng));
            }
            p
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("control_step");
    for n in [4usize, 8, 16, 64] {
        let s = random_scene(42, n);
        // The one-frame step: n* neither given nor learned.
        let mut file = config_file(&s.desired_px, &s.intrinsics, s.d_star, constant(0.5));
        file.target.learn_normal_star = false;
        let mut ctl = Controller::new(config(&file).controller);
        let frames = noisy_frames(&s.current_px, 64, n as u64);
        let mut k = 0;
        g.bench_with_input(BenchmarkId::new("full", n), &n, |b, _| {
            b.iter(|| {
                k = (k + 1) & 63;
                std::hint::black_box(&ctl.step(std::hint::black_box(&frames[k])));
            })
        });
    }
    // The 8-point step with n* given (target.normal_star): the 8-dof fit, its decomposition,
    // then the fit with n* fixed (core/fixed_normal.rs).
    {
        let s = random_scene(42, 8);
        let mut file = config_file(&s.desired_px, &s.intrinsics, s.d_star, constant(0.5));
        file.target.normal_star = Some((s.n_star.x, s.n_star.y, s.n_star.z));
        let mut ctl = Controller::new(config(&file).controller);
        let frames = noisy_frames(&s.current_px, 64, 8);
        let mut k = 0;
        g.bench_function("full_fixed_normal/8", |b| {
            b.iter(|| {
                k = (k + 1) & 63;
                std::hint::black_box(&ctl.step(std::hint::black_box(&frames[k])));
            })
        });
    }
    // The 8-point step learning n* (target.learn_normal_star, the default): once learned the
    // fit with n* fixed, and the learner's update on every frame (core/normal_learner.rs).
    {
        let s = random_scene(42, 8);
        let file = config_file(&s.desired_px, &s.intrinsics, s.d_star, constant(0.5));
        let mut ctl = Controller::new(config(&file).controller);
        let frames = noisy_frames(&s.current_px, 64, 8);
        for f in &frames {
            let _ = ctl.step(f);
        }
        assert!(ctl.normal_prior().in_use, "learned: {:?}", ctl.normal_prior());
        let mut k = 0;
        g.bench_function("full_learned_normal/8", |b| {
            b.iter(|| {
                k = (k + 1) & 63;
                std::hint::black_box(&ctl.step(std::hint::black_box(&frames[k])));
            })
        });
    }
    // The 8-point step with a single Gauss–Newton iteration (law.homography.refine_iterations: 1).
    {
        let s = random_scene(42, 8);
        let mut file = config_file(&s.desired_px, &s.intrinsics, s.d_star, constant(0.5));
        file.law.homography.refine_iterations = 1;
        file.target.learn_normal_star = false;
        let mut ctl = Controller::new(config(&file).controller);
        let frames = noisy_frames(&s.current_px, 64, 8);
        let mut k = 0;
        g.bench_function("full_1_iteration/8", |b| {
            b.iter(|| {
                k = (k + 1) & 63;
                std::hint::black_box(&ctl.step(std::hint::black_box(&frames[k])));
            })
        });
    }
    // Non-planar targets: the virtual plane through points 0, 1, 2. `nonplanar/N` is the
    // steady state (structure learned: one linear solve); `nonplanar_learning/N` a step of a
    // fresh controller, which learns the structure (essential matrix, multi-start
    // refinement, triangulation) as the first 25 frames with parallax do.
    for n in [12usize, 32] {
        let s = servod_truth::random_scene_with_relief(42, n, 0.08);
        let mut file = config_file(&s.desired_px, &s.intrinsics, s.d_star, constant(0.5));
        file.target.plane_points = Some(vec![0, 1, 2]);
        let mut ctl = Controller::new(config(&file).controller);
        let frames = noisy_frames(&s.current_px, 64, n as u64);
        let mut k = 0;
        let fresh = ctl.clone();
        g.bench_with_input(BenchmarkId::new("nonplanar", n), &n, |b, _| {
            b.iter(|| {
                k = (k + 1) & 63;
                std::hint::black_box(&ctl.step(std::hint::black_box(&frames[k])));
            })
        });
        g.bench_with_input(BenchmarkId::new("nonplanar_learning", n), &n, |b, _| {
            b.iter(|| {
                k = (k + 1) & 63;
                let mut c = fresh.clone();
                std::hint::black_box(&c.step(std::hint::black_box(&frames[k])));
            })
        });
    }
    // One cycle between frames (`held/on`, `held/off`): the last frame, 60 ms old, brought to
    // now through 100 ms of robot states (history lookup, interpolation, propagation, the
    // law), or held as computed; then the safety layer, as every cycle.
    for (name, mode) in [("held/on", Compensation::Auto), ("held/off", Compensation::Off)] {
        let s = random_scene(42, 8);
        let mut file = config_file(&s.desired_px, &s.intrinsics, s.d_star, constant(0.5));
        file.robot.compensation = mode;
        let mut p = Pipeline::new(&config(&file));
        const MS: u64 = 1_000_000;
        let t0 = 10_000 * MS;
        for k in 0..100u64 {
            let t = t0 + k * MS;
            let pose = s.current_pose * nalgebra::Isometry3::translation(0.0, 0.0, 1e-4 * k as f64);
            let twist = [0.0, 0.0, 0.1, 0.0, 0.0, 0.0];
            let _ = p.observe_robot(t, &RobotSample::camera(1, k + 1, t, &pose, twist));
            let frame = Frame {
                seq: 1,
                stamp_ns: t0 + 39 * MS,
                count: 8,
                points: s.current_px,
            };
            p.tick(t, (k == 39).then_some(&frame));
        }
        let now = t0 + 99 * MS;
        g.bench_function(name, |b| {
            b.iter(|| std::hint::black_box(p.tick(std::hint::black_box(now), None)))
        });
    }
    let e = Vector6::new(0.05, -0.03, 0.2, 0.3, -0.2, 0.5);
    let d = Vector6::repeat(1.0);
    let m = Vector2::new(0.1, -0.05);
    g.bench_function("law", |b| {
        b.iter(|| two_and_a_half_d(std::hint::black_box(&e), m, std::hint::black_box(1.2), 0.5, 0.1, &d))
    });
    g.finish();

    // The parts of the 8-point step, to see where the time goes.
    let mut p = c.benchmark_group("control_step_parts");
    let s = random_scene(42, 8);
    let frames = noisy_frames(&s.current_px, 64, 8);
    let mut k = 0;
    for it in [0u32, 1, 5] {
        let opts = servod::core::homography::HomographyOptions {
            refine_iterations: it,
            ..Default::default()
        };
        p.bench_function(BenchmarkId::new("homography_8_iterations", it), |b| {
            b.iter(|| {
                k = (k + 1) & 63;
                servod::core::homography::estimate(&s.desired_px, std::hint::black_box(&frames[k]), &opts).ok()
            })
        });
    }
    let fit = servod::core::homography::estimate(&s.desired_px, &frames[0], &Default::default()).unwrap();
    let h = s.intrinsics.inverse_matrix() * fit.g * s.intrinsics.matrix();
    p.bench_function("decomposition_candidates", |b| {
        b.iter(|| servod::core::decomposition::candidates(std::hint::black_box(&h)).ok())
    });
    let hth = h.transpose() * h;
    p.bench_function("jacobi_eigen_3", |b| {
        b.iter(|| servod::core::eigen3::symmetric_eigen(std::hint::black_box(&hth)))
    });
    p.bench_function("theta_u", |b| {
        b.iter(|| servod::core::rotation::theta_u(std::hint::black_box(&h)))
    });
    p.bench_function("nalgebra_symmetric_eigen_3", |b| {
        b.iter(|| nalgebra::SymmetricEigen::new(std::hint::black_box(hth)))
    });
    p.bench_function("nalgebra_svd_3", |b| {
        b.iter(|| nalgebra::SVD::new(std::hint::black_box(h), true, true))
    });
    p.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
