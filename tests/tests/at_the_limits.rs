//! Convergence at servod's own limits (law.gain `Braking`): with frame-age compensation,
//! the demo's cell moves at its velocity limits, brakes within its acceleration limits and
//! lands without overshoot, in little more than the least time those limits allow
//! (`servod_cell::least_time::fastest_move`, from the displacement and the limits alone).
//! The sim engine: the demo's scenario (coarse calibration, hand-eye error, 0.2 px noise),
//! frames at 25 fps reaching servod 70 ms after their capture, robot state every ms.

use servod::config::{Compensation, GainSection, LawSection, ServicesSection};
use servod_sim::engine::ClosedLoop;
use servod_sim::scenario::Scenario;
use servod_sim::world::{Camera, Imperfections};
use servod_truth::{config, SIZE};

/// What a run shows.
#[derive(Debug)]
struct Run {
    /// The start of the first second during which every point stays within 0.5 px of its
    /// goal (servo-demo's rule), s (∞: never).
    settling_s: f64,
    /// The most any point went past its goal along its final approach, px.
    overshoot_px: f64,
    /// The largest commanded |v| and |ω| components, as fractions of the per-axis limits.
    peak: (f64, f64),
    /// The least time the limits allow, s.
    fastest_s: f64,
}

fn run(gain: GainSection, compensated: bool, noise_px: f64) -> Run {
    let mut s = Scenario::default_demo();
    s.noise_px = noise_px;
    let law = LawSection {
        converged_tolerance: 1e-3,
        ..LawSection::with_gain(gain)
    };
    let mut file = s.servod_config_file(ServicesSection::under("limits"), law).unwrap();
    file.robot.compensation = if compensated {
        Compensation::Auto
    } else {
        Compensation::Off
    };
    let safety = file.safety.clone();
    let displacement = s.initial.pose().inverse() * s.desired.pose();
    let fastest = servod_cell::least_time::fastest_move(&displacement, &safety);
    let mut sim = ClosedLoop::new(&config(&file), s.true_camera(1), s.world(), s.initial.pose(), 1e-3, 40)
        .with_latency(70)
        .with_hand_eye_error(s.hand_eye_error.isometry());
    if compensated {
        sim = sim.with_robot_state();
    }
    let (desired, world) = (s.desired_pixels(), s.world());
    let exact = Camera::new(s.camera.intrinsics(), SIZE, Imperfections::NONE, 0);
    let ticks = 20_000usize;
    let mut overshoot = servod_tests::Overshoot::new(world.len());
    let (mut within_since, mut settled, mut peak) = (None, None, (0.0f64, 0.0f64));
    for k in 0..ticks {
        let t = sim.tick();
        let v = t.command.screw;
        peak.0 = peak.0.max(v.fixed_rows::<3>(0).amax() / safety.max_linear);
        peak.1 = peak.1.max(v.fixed_rows::<3>(3).amax() / safety.max_angular);
        let d = servod_tests::goal_offsets(&exact, &sim.pose, &world, &desired);
        overshoot.observe(&d);
        let within = d.iter().all(|d| d.norm() <= 0.5);
        within_since = if within { within_since.or(Some(k)) } else { None };
        if let (None, Some(since)) = (settled, within_since) {
            if k - since >= 1000 {
                settled = Some(since);
            }
        }
    }
    Run {
        settling_s: settled.map_or(f64::INFINITY, |k| k as f64 * 1e-3),
        overshoot_px: overshoot.worst_px,
        peak,
        fastest_s: fastest.0.max(fastest.1),
    }
}

fn braking(at_goal: f64) -> GainSection {
    // Braking at the demo's own acceleration limits (2 m/s², 6 rad/s²).
    GainSection::Braking {
        at_goal,
        decel_linear: 2.0,
        decel_angular: 6.0,
        lag_s: 0.0,
    }
}

#[test]
fn the_braking_gain_moves_at_the_limits_and_lands_in_twice_the_least_time_without_overshoot() {
    // The demo's law before: adaptive λ from 2 to 0.4.
    let adaptive = GainSection::Adaptive {
        at_zero: 2.0,
        at_infinity: 0.4,
        slope_at_zero: 30.0,
    };
    let demo = run(adaptive, true, 0.2);
    let fast = run(braking(4.0), true, 0.2);
    assert_eq!(Scenario::demo_law().gain, braking(4.0), "the demo runs this law");
    let blind = run(braking(4.0), false, 0.2);
    for (name, r) in [
        ("adaptive (the demo's law before)", &demo),
        ("braking, λ 4", &fast),
        ("braking, λ 4, uncompensated", &blind),
    ] {
        eprintln!("{name}: {r:?}, ×{:.2} the least time", r.settling_s / r.fastest_s);
    }
    // At the limits on the way: the rotation, the longer move, saturates.
    assert!(fast.peak.1 > 0.99, "{:?}", fast.peak);
    assert!(fast.overshoot_px < 1.0, "{fast:?}");
    assert!(fast.settling_s <= 2.1 * fast.fastest_s, "{fast:?}");
    assert!(fast.settling_s <= 0.4 * demo.settling_s, "{fast:?} against {demo:?}");
    // The same gain without compensation: the 70–110 ms old frames make it slower to land.
    assert!(blind.settling_s > 1.1 * fast.settling_s, "{blind:?} against {fast:?}");
}

/// Without tracker noise the gain near the goal can be high: the tail shortens to within
/// 1.4× the least time. With noise, a high λ at the goal keeps the image jittering by more
/// than the 0.5 px tolerance (measured: λ 8 settles later than λ 4 at 0.2 px).
#[test]
fn noise_free_a_high_gain_at_the_goal_lands_within_1_4_times_the_least_time() {
    let r = run(braking(16.0), true, 0.0);
    let blind = run(braking(16.0), false, 0.0);
    eprintln!("braking, λ 16, no noise: {r:?}, ×{:.2}", r.settling_s / r.fastest_s);
    eprintln!("the same, uncompensated: {blind:?}");
    // The test sees the frames' age: uncompensated, the same gain overshoots.
    assert!(blind.overshoot_px > 1.0, "{blind:?}");
    assert!(r.overshoot_px < 1.0, "{r:?}");
    assert!(r.settling_s <= 1.4 * r.fastest_s, "{r:?}");
}

/// A tracker of hundredths of a pixel (servod-vision's corners are 0.017 px RMS) lets the
/// gain at the goal be high: servo-demo's vision cell steers with `Scenario::vision_law`.
#[test]
fn at_two_hundredths_of_a_pixel_the_vision_law_lands_within_1_45_times_the_least_time() {
    let vision = Scenario::vision_law().gain;
    assert!(matches!(vision, GainSection::Braking { at_goal, .. } if at_goal == 12.0));
    let fast = run(vision, true, 0.02);
    let demo = run(braking(4.0), true, 0.02);
    eprintln!(
        "vision law, 0.02 px: {fast:?}, ×{:.2}",
        fast.settling_s / fast.fastest_s
    );
    eprintln!("demo law, 0.02 px: {demo:?}, ×{:.2}", demo.settling_s / demo.fastest_s);
    // Measured ×1.38 (λ 4: ×1.93); the engine counts from the start, 70 ms before the
    // first frame reaches servod.
    assert!(fast.settling_s <= 1.45 * fast.fastest_s, "{fast:?}");
    assert!(fast.overshoot_px < 1.0, "{fast:?}");
    assert!(fast.settling_s < 0.8 * demo.settling_s, "{fast:?} against {demo:?}");
}
