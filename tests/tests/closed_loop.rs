//! The control core closing the loop on the simulator, without IPC: frames at the paper's
//! 25 Hz, the pipeline at 1 kHz, the screw integrated on SE(3).

use nalgebra::{Isometry3, Point3, Vector3};
use servod::config::Scheme;
use servod::core::Intrinsics;
use servod::cycle::status::StatusCode;
use servod_sim::engine::ClosedLoop;
use servod_sim::world::{look_at, planar_grid, Camera, Imperfections};
use servod_truth::{adaptive, config, config_file, SIZE};

const TRUE_K: Intrinsics = Intrinsics {
    fx: 812.0,
    fy: 795.0,
    skew: 0.0,
    cx: 331.0,
    cy: 247.0,
};

struct Run {
    converged_after_s: Option<f64>,
    final_px_error: f64,
    always_visible: bool,
}

fn servo(k_hat: Intrinsics, d_hat: f64, start: Isometry3<f64>, noise_px: f64, seconds: f64) -> Run {
    servo_with(k_hat, d_hat, start, noise_px, seconds, Scheme::TwoAndAHalfD)
}

fn servo_with(
    k_hat: Intrinsics,
    d_hat: f64,
    start: Isometry3<f64>,
    noise_px: f64,
    seconds: f64,
    scheme: Scheme,
) -> Run {
    let world = planar_grid(3, 0.2);
    let desired_pose = look_at(Point3::new(0.02, -0.01, -0.6), Point3::origin(), Vector3::y());
    let cam = Camera::new(TRUE_K, SIZE, Imperfections { noise_px, dropout: 0.0 }, 7);
    let desired_px = Camera::new(TRUE_K, SIZE, Imperfections::NONE, 0).render(&desired_pose, &world);
    assert_eq!(desired_px.count_valid(), 9);
    let mut file = config_file(&desired_px, &k_hat, d_hat, adaptive());
    file.law.scheme = scheme;
    (file.safety.max_linear, file.safety.max_angular) = (0.25, 0.8);
    let mut sim = ClosedLoop::new(&config(&file), cam, world.clone(), start, 1e-3, 40);
    let mut run = Run {
        converged_after_s: None,
        final_px_error: f64::INFINITY,
        always_visible: true,
    };
    for _ in 0..(seconds * 1000.0) as u64 {
        let tick = sim.tick();
        if let Some(f) = &tick.frame {
            run.always_visible &= f.points.count_valid() == world.len();
        }
        assert!(tick.command.screw.iter().all(|v| v.is_finite()));
        if tick.command.status == StatusCode::Converged && run.converged_after_s.is_none() {
            run.converged_after_s = Some(tick.t_s);
        }
    }
    let pose = sim.pose;
    let exact = Camera::new(TRUE_K, SIZE, Imperfections::NONE, 0).render(&pose, &world);
    run.final_px_error = (0..world.len())
        .map(|i| (exact.xy[i] - desired_px.xy[i]).norm())
        .fold(0.0, f64::max);
    run
}

/// A large displacement: 0.9 m away, 0.15 m off-axis, rotated 70° about the view axis and tilted.
fn far_start() -> Isometry3<f64> {
    let up = Vector3::new(70f64.to_radians().sin(), 70f64.to_radians().cos(), 0.0);
    look_at(Point3::new(0.15, 0.1, -0.9), Point3::new(0.02, 0.03, 0.0), up)
}

#[test]
fn converges_from_a_large_displacement_with_exact_calibration() {
    let r = servo(TRUE_K, 0.6, far_start(), 0.0, 30.0);
    assert!(r.always_visible, "a point left the image");
    assert!(r.final_px_error < 0.01, "final error {} px", r.final_px_error);
    assert!(r.converged_after_s.is_some());
    eprintln!("exact: converged after {:?} s", r.converged_after_s);
}

#[test]
fn converges_from_a_large_displacement_with_coarse_calibration() {
    // Section VI's coarse calibration: nominal focal length, image centre as principal point;
    // d̂* = 0.5 m for d* ≈ 0.6 m.
    let k_hat = Intrinsics {
        fx: 800.0,
        fy: 800.0,
        skew: 0.0,
        cx: 320.0,
        cy: 240.0,
    };
    let r = servo(k_hat, 0.5, far_start(), 0.0, 40.0);
    assert!(r.always_visible, "a point left the image");
    assert!(r.final_px_error < 0.01, "final error {} px", r.final_px_error);
    eprintln!("coarse: converged after {:?} s", r.converged_after_s);
}

#[test]
fn converges_with_pixel_noise_to_within_the_noise() {
    let k_hat = Intrinsics {
        fx: 800.0,
        fy: 800.0,
        skew: 0.0,
        cx: 320.0,
        cy: 240.0,
    };
    let r = servo(k_hat, 0.5, far_start(), 0.5, 40.0);
    assert!(r.always_visible);
    assert!(r.final_px_error < 1.0, "final error {} px", r.final_px_error);
}

/// A small displacement: 2D and 3D servoing converge too (Sections II–III), which checks
/// their implementation independently of the 2½D law.
fn near_start() -> Isometry3<f64> {
    let up = Vector3::new(10f64.to_radians().sin(), 10f64.to_radians().cos(), 0.0);
    look_at(Point3::new(0.05, -0.03, -0.68), Point3::new(0.01, 0.0, 0.0), up)
}

#[test]
fn the_2d_and_3d_laws_converge_from_a_small_displacement() {
    for scheme in [
        Scheme::PositionBased,
        Scheme::ImageBasedDesired,
        Scheme::ImageBasedCurrent,
        Scheme::TwoAndAHalfD,
    ] {
        let r = servo_with(TRUE_K, 0.6, near_start(), 0.0, 30.0, scheme);
        assert!(
            r.final_px_error < 0.05,
            "{scheme:?}: final error {} px",
            r.final_px_error
        );
        eprintln!("{scheme:?}: converged after {:?} s", r.converged_after_s);
    }
}

/// A hand-eye transform inverted about the optical axis (the robot turns every command's x
/// and y the wrong way): ‖e‖ grows, and the divergence watchdog stops the loop, judged on the
/// simulator's clock, while every point is still in view and long before the camera has
/// turned far; the arm then stays at rest until a person reloads or restarts servod.
#[test]
fn an_inverted_hand_eye_is_stopped_by_the_divergence_watchdog_while_the_target_is_in_view() {
    let world = planar_grid(3, 0.06); // ±81 px about the centre: room to go the wrong way
    let desired_pose = look_at(Point3::new(0.02, -0.01, -0.6), Point3::origin(), Vector3::y());
    let mut exact = Camera::new(TRUE_K, SIZE, Imperfections::NONE, 0);
    let desired_px = exact.render(&desired_pose, &world);
    let mut file = config_file(&desired_px, &TRUE_K, 0.6, adaptive());
    (file.safety.max_linear, file.safety.max_angular) = (0.25, 0.8);
    let cfg = config(&file);
    let (rise, time_ns) = cfg.safety.divergence.expect("on by default");
    let stop_s = cfg.safety.stop_time_ns as f64 * 1e-9;
    let start = desired_pose * Isometry3::new(Vector3::new(0.04, -0.03, 0.05), Vector3::new(0.0, 0.0, 0.2));
    let cam = Camera::new(
        TRUE_K,
        SIZE,
        Imperfections {
            noise_px: 0.1,
            dropout: 0.0,
        },
        7,
    );
    let inverted = Isometry3::rotation(Vector3::new(0.0, 0.0, std::f64::consts::PI));
    let mut sim = ClosedLoop::new(&cfg, cam, world.clone(), start, 1e-3, 40).with_hand_eye_error(inverted);
    let (mut best, mut declared) = (f64::INFINITY, None);
    for _ in 0..20_000 {
        let tick = sim.tick();
        if let Some(f) = &tick.frame {
            assert_eq!(
                f.points.count_valid(),
                world.len(),
                "a point left the view at {} s",
                tick.t_s
            );
            best = best.min(tick.command.e_norm);
        }
        if tick.command.status == StatusCode::Diverged {
            declared = Some((tick.t_s, tick.command.e_norm, sim.pose));
            break;
        }
    }
    let (t_declared, e_declared, pose_declared) = declared.expect("the divergence was never declared");
    eprintln!("declared at {t_declared} s, ‖e‖ {e_declared} against a best of {best}");
    // Declared on evidence: the error had grown past the configured rise over its best.
    assert!(e_declared > best * (1.0 + rise), "‖e‖ {e_declared} vs best {best}");
    assert!(t_declared > time_ns as f64 * 1e-9);
    // The ramp ends within the stop time, and the arm stays where it stopped.
    let mut rest = None;
    for _ in 0..3000 {
        let tick = sim.tick();
        assert_eq!(tick.command.status, StatusCode::Diverged);
        if tick.command.screw == nalgebra::Vector6::zeros() {
            rest.get_or_insert((tick.t_s, sim.pose));
        } else {
            assert!(rest.is_none(), "moved again at {} s", tick.t_s);
        }
    }
    let (t_rest, pose_rest) = rest.expect("never at rest");
    assert!(
        t_rest - t_declared <= stop_s + 2e-3,
        "at rest {} s after",
        t_rest - t_declared
    );
    assert_eq!(sim.pose, pose_rest);
    // How far the wrong way it went, from the start to rest.
    let turned = (start.inverse() * pose_rest).rotation.angle();
    let moved = (start.inverse() * pose_declared).translation.vector.norm();
    eprintln!("turned {turned} rad, moved {moved} m");
    assert!(turned < 0.5 && moved < 0.2, "turned {turned} rad, moved {moved} m");
}
