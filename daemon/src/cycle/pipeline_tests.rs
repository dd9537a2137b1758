//! The pipeline's unit tests: the watchdog, limits, validation and detectors on frames
//! built by hand.

use super::*;
use crate::config::ConfigFile;
use crate::core::PointSet;

const MS: u64 = 1_000_000;

fn config(file: &ConfigFile) -> Config {
    file.validate().unwrap()
}

/// deploy/servod.ron, as a typed file the tests change, with a constant λ of 0.1: these
/// tests judge screws that scale with λ from one frame (the shipped braking law shapes the
/// screw by the error's size and the limits; it has its own tests in gain.rs).
fn example() -> ConfigFile {
    let mut f = crate::config::shipped::file();
    f.law.gain = crate::config::GainSection::Constant(0.1);
    f
}

/// The shipped file without its acceleration limits: for the tests that judge a screw's
/// shape over single cycles (the limits have their own tests).
fn no_accel() -> ConfigFile {
    let mut f = example();
    let s = &mut f.safety;
    (
        s.max_linear_accel,
        s.max_angular_accel,
        s.max_linear_accel_norm,
        s.max_angular_accel_norm,
    ) = (None, None, None, None);
    f
}

/// The desired points shifted 20 px right and 10 px down: a plain translation of the image.
fn frame(seq: u64, stamp_ns: u64) -> Frame {
    let mut p = PointSet::from_slice(&[[270.0, 180.0], [410.0, 180.0], [410.0, 320.0], [270.0, 320.0]]);
    p.len = 4;
    Frame {
        seq,
        stamp_ns,
        count: 4,
        points: p,
    }
}

#[test]
fn watchdog_ramps_to_zero_within_the_stop_time_then_holds_zero() {
    // The watchdog alone: the held screw is not brought to now (compensation has its own tests).
    let mut f = no_accel();
    f.robot.compensation = crate::config::Compensation::Off;
    let cfg = config(&f);
    let mut p = Pipeline::new(&cfg);
    let t0 = 10_000 * MS;
    let first = p.tick(t0, Some(&frame(1, t0)));
    assert!(first.screw.norm() > 0.0);
    assert_ne!(first.status, StatusCode::Stale);
    // Fresh until the timeout (100 ms): the screw is held.
    let held = p.tick(t0 + 100 * MS, None);
    assert_eq!(held.screw, first.screw);
    // Half-way through the 200 ms ramp: half the screw, stale.
    let mid = p.tick(t0 + 200 * MS, None);
    assert_eq!(mid.status, StatusCode::Stale);
    assert!((mid.screw - first.screw * 0.5).norm() < 1e-12, "{:?}", mid.screw);
    // After timeout + stop time: exactly zero, and it stays there.
    for dt in [300, 301, 5000] {
        let c = p.tick(t0 + dt * MS, None);
        assert_eq!(c.screw, Screw::zeros());
        assert_eq!(c.status, StatusCode::Stale);
    }
    // A fresh frame resumes control.
    let back = p.tick(t0 + 6000 * MS, Some(&frame(2, t0 + 6000 * MS)));
    assert_ne!(back.status, StatusCode::Stale);
    assert!((back.screw - first.screw).norm() < 1e-12);
}

#[test]
fn before_any_frame_the_command_is_a_stale_zero() {
    let mut p = Pipeline::new(&config(&example()));
    let c = p.tick(123, None);
    assert_eq!((c.screw, c.status), (Screw::zeros(), StatusCode::Stale));
}

#[test]
fn resuming_after_a_timeout_goes_through_the_acceleration_limit() {
    let mut file = example();
    file.safety.max_linear_accel = Some(0.5);
    let mut p = Pipeline::new(&config(&file));
    let t0 = 10_000 * MS;
    p.tick(t0, Some(&frame(1, t0)));
    p.tick(t0 + 400 * MS, None); // stopped
    let c = p.tick(t0 + 401 * MS, Some(&frame(2, t0 + 401 * MS)));
    // 1 ms at 0.5 m/s²: at most 0.5 mm/s of change per axis.
    assert!(c.screw.fixed_rows::<3>(0).amax() <= 0.0005 + 1e-15, "{:?}", c.screw);
    assert_eq!(c.status, StatusCode::Saturated);
}

#[test]
fn stale_and_old_frames_are_rejected_and_counted() {
    let mut p = Pipeline::new(&config(&example()));
    let t0 = 10_000 * MS;
    p.tick(t0, Some(&frame(5, t0)));
    let c = p.tick(t0 + MS, Some(&frame(5, t0 + MS)));
    assert_eq!(c.status, StatusCode::InvalidFrame);
    let c = p.tick(t0 + 300 * MS, Some(&frame(6, t0)));
    assert_eq!(
        c.status,
        StatusCode::Stale,
        "too old a frame does not feed the watchdog"
    );
    let c = p.tick(t0 + 301 * MS, Some(&frame(7, t0 + 400 * MS)));
    assert_eq!(c.status, StatusCode::Stale);
    let r = p.counters().reasons;
    assert_eq!(r[FrameReject::SeqNotIncreasing as usize], 1);
    assert_eq!(r[FrameReject::TooOld as usize], 1);
    assert_eq!(r[FrameReject::FromTheFuture as usize], 1);
}

#[test]
fn a_restarted_tracker_is_accepted_once_the_stream_has_timed_out() {
    let mut p = Pipeline::new(&config(&example()));
    let t0 = 10_000 * MS;
    p.tick(t0, Some(&frame(500, t0)));
    // Within the timeout a smaller seq is a replay or a bug: refused.
    let c = p.tick(t0 + 50 * MS, Some(&frame(1, t0 + 50 * MS)));
    assert_eq!(c.status, StatusCode::InvalidFrame);
    // After the timeout it is a new tracker session.
    let c = p.tick(t0 + 500 * MS, Some(&frame(1, t0 + 500 * MS)));
    assert_ne!(c.status, StatusCode::Stale);
    assert_ne!(c.status, StatusCode::InvalidFrame);
    assert_eq!(p.counters().seq_resets, 1);
    let c = p.tick(t0 + 501 * MS, Some(&frame(2, t0 + 501 * MS)));
    assert_ne!(c.status, StatusCode::InvalidFrame);
}

#[test]
fn reload_accepts_new_gains_and_refuses_a_new_geometry() {
    let cfg = config(&no_accel());
    let mut p = Pipeline::new(&cfg);
    let t0 = 10_000 * MS;
    let a = p.tick(t0, Some(&frame(1, t0)));
    let mut slower = no_accel();
    slower.law.gain = crate::config::GainSection::Constant(0.05);
    assert!(p.reload(&config(&slower)));
    let b = p.tick(t0 + MS, Some(&frame(2, t0 + MS)));
    assert!((b.screw - a.screw * 0.5).norm() < 1e-12);
    let mut moved = no_accel();
    moved.camera.cx = 321.0;
    assert!(!p.reload(&config(&moved)));
    let c = p.tick(t0 + 2 * MS, Some(&frame(3, t0 + 2 * MS)));
    assert!((c.screw - b.screw).norm() < 1e-15, "refused reload changed nothing");
}

/// The shipped file with the watchdog alone deciding (no compensation, no acceleration
/// limit: the ramp's own shape is what the tests judge).
fn bare_watchdog() -> ConfigFile {
    let mut f = no_accel();
    f.robot.compensation = crate::config::Compensation::Off;
    f
}

#[test]
fn a_reload_mid_ramp_never_raises_the_command_again() {
    let mut p = Pipeline::new(&config(&bare_watchdog()));
    let t0 = 10_000 * MS;
    let v0 = p.tick(t0, Some(&frame(1, t0))).screw;
    // 150 ms into the 200 ms ramp (after the 100 ms timeout): a quarter of the screw.
    let before = p.tick(t0 + 250 * MS, None);
    assert!((before.screw - v0 * 0.25).norm() < 1e-12, "{:?}", before.screw);
    // A ten times longer stop time and a longer timeout: the ramp keeps its factor, and
    // goes on down with the new slope.
    let mut longer = bare_watchdog();
    longer.safety.stop_time_ms = 2000.0;
    longer.safety.frame_timeout_ms = 200.0;
    assert!(p.reload(&config(&longer)));
    let mut last = before.screw.norm();
    for ms in 251..=2400 {
        let c = p.tick(t0 + ms * MS, None);
        assert_eq!(c.status, StatusCode::Stale);
        assert!(
            c.screw.norm() <= last + 1e-15,
            "{ms} ms: {} after {last}",
            c.screw.norm()
        );
        last = c.screw.norm();
    }
    assert_eq!(last, 0.0);
}

#[test]
fn a_reload_that_lowers_the_limits_mid_ramp_bounds_the_ramp() {
    let mut p = Pipeline::new(&config(&bare_watchdog()));
    let t0 = 10_000 * MS;
    let v0 = p.tick(t0, Some(&frame(1, t0))).screw;
    p.tick(t0 + 110 * MS, None); // 10 ms into the ramp: 0.95 v0
    let bound = 0.1 * v0.fixed_rows::<3>(0).amax();
    let mut lower = bare_watchdog();
    lower.safety.max_linear = bound;
    assert!(p.reload(&config(&lower)));
    for ms in [111, 150, 250] {
        let c = p.tick(t0 + ms * MS, None);
        assert_eq!(c.status, StatusCode::Stale);
        assert!(
            c.screw.fixed_rows::<3>(0).amax() <= bound * (1.0 + 1e-12),
            "{ms} ms: {:?}",
            c.screw
        );
    }
}

#[test]
fn stop_sends_a_zero_screw_marked_stopped() {
    let mut p = Pipeline::new(&config(&example()));
    p.tick(10, Some(&frame(1, 10)));
    let s = p.stop();
    assert_eq!((s.screw, s.status), (Screw::zeros(), StatusCode::Stopped));
}

/// `frame(seq, stamp)` with every coordinate moved by `du` px.
fn shifted(seq: u64, stamp_ns: u64, du: f64) -> Frame {
    let mut f = frame(seq, stamp_ns);
    for i in 0..4 {
        f.points.xy[i].x += du;
    }
    f
}

fn recorded(frames: &[Frame]) -> Vec<crate::offline::replay::Recorded> {
    let at_capture = |f: &Frame| crate::offline::replay::Recorded {
        frame: *f,
        received_ns: None,
    };
    frames.iter().map(at_capture).collect()
}

#[test]
fn a_frozen_camera_goes_stale_within_timeout_and_stop_time() {
    // The finding: 750 identical frames with fresh seq and stamps, 25 Hz for 30 s.
    let cfg = config(&no_accel());
    let (timeout, stop) = (cfg.safety.frame_timeout_ns, cfg.safety.stop_time_ns);
    let frames: Vec<Frame> = (0..750).map(|k| frame(k + 1, 10_000 * MS + k * 40 * MS)).collect();
    let out = crate::offline::replay::run(&cfg, &recorded(&frames), &[]);
    // Moving commands only until timeout + stop time (+ one frame period) after the first frame.
    let limit = ((timeout + stop) / (40 * MS) + 1) as usize;
    let moving = out.iter().filter(|c| c.screw != Screw::zeros()).count();
    assert!(
        moving > 0 && moving <= limit,
        "{moving} moving commands, at most {limit}"
    );
    assert!(out[limit..]
        .iter()
        .all(|c| c.status == StatusCode::Stale && c.screw == Screw::zeros()));
    let mut p = Pipeline::new(&cfg);
    for f in &frames {
        p.tick(f.stamp_ns, Some(f));
    }
    assert!(p.counters().reasons[Reason::Frozen.index()] > 700);
    // The same stream with points that change (a live camera's noise) keeps servoing.
    let live: Vec<Frame> = (0..100)
        .map(|k| shifted(k + 1, 10_000 * MS + k * 40 * MS, 1e-6 * (k % 2) as f64))
        .collect();
    let out = crate::offline::replay::run(&cfg, &recorded(&live), &[]);
    assert!(out
        .iter()
        .all(|c| c.status == StatusCode::Ok && c.screw != Screw::zeros()));
}

#[test]
fn motion_without_progress_stalls_then_resumes_when_the_error_changes() {
    let mut file = example();
    file.safety.stall_time_ms = Some(1000.0);
    let cfg = config(&file);
    let mut p = Pipeline::new(&cfg);
    let t0 = 10_000 * MS;
    // The image jitters by 1e-6 px but the error does not fall: the robot is not moving.
    let mut first_stalled = None;
    let mut last = None;
    for k in 0..75u64 {
        let t = t0 + k * 40 * MS;
        let c = p.tick(t, Some(&shifted(k + 1, t, 1e-6 * (k % 2) as f64)));
        if c.status == StatusCode::Stalled && first_stalled.is_none() {
            first_stalled = Some(t - t0);
        }
        last = Some((t, c));
    }
    let at = first_stalled.expect("never stalled");
    // Declared once the stall time has passed (plus one frame), not before.
    assert!(at > 1000 * MS && at <= 1000 * MS + 40 * MS, "stalled at {} ms", at / MS);
    let (t, c) = last.unwrap();
    assert_eq!((c.status, c.screw), (StatusCode::Stalled, Screw::zeros()));
    assert!(p.counters().reasons[Reason::Stalled.index()] > 0);
    // The target moved (the error changed by more than 5 %): servoing resumes.
    let c = p.tick(t + 40 * MS, Some(&shifted(100, t + 40 * MS, 20.0)));
    assert_eq!(c.status, StatusCode::Ok);
    assert!(c.screw.norm() > 0.0);
}

#[test]
fn seq_gaps_saturate_instead_of_overflowing() {
    let mut p = Pipeline::new(&config(&example()));
    let t0 = 10_000 * MS;
    p.tick(t0, Some(&frame(1, t0)));
    p.tick(t0 + MS, Some(&shifted(u64::MAX, t0 + MS, 1.0)));
    // After a timeout a new session may start at 1 again; a second huge jump would wrap.
    let t1 = t0 + 1000 * MS;
    p.tick(t1, Some(&frame(1, t1)));
    p.tick(t1 + MS, Some(&shifted(u64::MAX, t1 + MS, 1.0)));
    assert_eq!(p.counters().seq_gaps, u64::MAX);
}

#[test]
fn a_reload_switches_the_frame_age_compensation_on_and_off() {
    // No robot state: with `Auto` the commanded screws bring the held frame to now, so the
    // screw changes between frames; after a reload with `Off` it is held as computed.
    let cfg = config(&example());
    let mut p = Pipeline::new(&cfg);
    let t0 = 10_000 * MS;
    let first = p.tick(t0, Some(&frame(1, t0)));
    let later = p.tick(t0 + 50 * MS, None);
    assert_eq!(later.compensation.0, MotionSource::Commands);
    assert_ne!(later.screw, first.screw);
    let mut off = example();
    off.robot.compensation = crate::config::Compensation::Off;
    assert!(p.reload(&config(&off)));
    let held = p.tick(t0 + 60 * MS, Some(&frame(2, t0 + 60 * MS)));
    let after = p.tick(t0 + 90 * MS, None);
    assert_eq!(after.compensation.0, MotionSource::Off);
    assert_eq!(after.screw, held.screw);
}

/// The camera displacement (m, camera frame) the commands of `p` add up to from `t0` over
/// `ms` one-millisecond cycles, the frame `f` arriving at `t0` and none after it.
fn commanded_path(p: &mut Pipeline, t0: u64, f: &Frame, ms: u64) -> nalgebra::Vector3<f64> {
    let mut moved = nalgebra::Vector3::zeros();
    for k in 0..ms {
        let c = p.tick(t0 + k * MS, (k == 0).then_some(f));
        moved += c.screw.fixed_rows::<3>(0) * 1e-3;
    }
    moved
}

#[test]
fn a_stop_ramp_that_starts_near_the_goal_lands_on_it_instead_of_coasting_past() {
    // The braking law at the vision cell's λ_goal 12, a frame 20 px right and 10 px down of
    // the goal (a plain image translation of the fronto-parallel square), then no frame:
    // after a 5 ms timeout the command ramps to zero over the shipped 200 ms. Near the goal
    // the law asks λ_goal times the distance, and the plain ramp covers half of that times
    // the stop time, blind: 1.2 times the distance. Brought to now by the commanded motion,
    // the ramp slows to the law's speed from where the camera is and stops at the goal. The
    // truth: the square is back on its goal when the camera has moved d̂* (20/fx, 10/fy) =
    // (12.5, 6.25) mm along x, y.
    let mut f = no_accel();
    f.law.gain = crate::config::GainSection::Braking {
        at_goal: 12.0,
        decel_linear: 2.0,
        decel_angular: 6.0,
        lag_s: 0.0,
    };
    f.safety.frame_timeout_ms = 5.0;
    let goal = nalgebra::Vector3::new(0.5 * 20.0 / 800.0, 0.5 * 10.0 / 800.0, 0.0);
    let t0 = 10_000 * MS;
    let mut blind = f.clone();
    blind.robot.compensation = crate::config::Compensation::Off;
    let plain = commanded_path(&mut Pipeline::new(&config(&blind)), t0, &frame(1, t0), 400);
    let landing = commanded_path(&mut Pipeline::new(&config(&f)), t0, &frame(1, t0), 400);
    eprintln!(
        "goal {:.2} mm away; the plain ramp moved {:.2} mm, the landing one {:.2} mm",
        goal.norm() * 1e3,
        plain.norm() * 1e3,
        landing.norm() * 1e3
    );
    // Without it the camera would coast past the goal.
    assert!(plain.norm() > 1.1 * goal.norm(), "{plain:?}");
    // Towards the goal and not past it (2 % allowed); the ramp's end stops it a little short.
    assert!(landing.normalize().dot(&goal.normalize()) > 0.99, "{landing:?}");
    assert!(landing.norm() <= 1.02 * goal.norm(), "{landing:?} against {goal:?}");
    assert!(landing.norm() >= 0.8 * goal.norm(), "{landing:?} against {goal:?}");
}

#[test]
fn a_second_driver_stops_the_commands_until_a_reload_finds_one_again() {
    let mut p = Pipeline::new(&config(&bare_watchdog()));
    let t0 = 10_000 * MS;
    p.observe_command_subscribers(t0, 1);
    // Live frames: each a little different (a frozen stream goes stale on its own).
    let live = |seq: u64, t: u64| shifted(seq, t, 1e-3 * (seq % 7) as f64);
    let v0 = p.tick(t0, Some(&live(1, t0))).screw;
    assert!(v0.norm() > 0.0);
    // A second subscriber: ramped to zero over the 200 ms stop time though fresh frames
    // keep coming, then held at zero.
    p.observe_command_subscribers(t0 + 10 * MS, 2);
    let mut last = f64::INFINITY;
    for ms in (10..=600).step_by(10) {
        let t = t0 + ms * MS;
        let c = p.tick(t, Some(&live(1 + ms, t)));
        assert_eq!(c.status, StatusCode::SecondDriver, "{ms} ms");
        assert!(c.screw.norm() <= last, "{ms} ms");
        if ms >= 210 {
            assert_eq!(c.screw, Screw::zeros(), "{ms} ms");
        }
        last = c.screw.norm();
    }
    // Latched: the second driver leaving changes nothing by itself…
    p.observe_command_subscribers(t0 + 610 * MS, 1);
    let t = t0 + 620 * MS;
    assert_eq!(p.tick(t, Some(&live(700, t))).status, StatusCode::SecondDriver);
    // …a reload while two listen releases nothing…
    p.observe_command_subscribers(t0 + 630 * MS, 2);
    assert!(p.reload(&config(&bare_watchdog())));
    let t = t0 + 640 * MS;
    assert_eq!(p.tick(t, Some(&live(701, t))).status, StatusCode::SecondDriver);
    // …a reload (a person's decision) with one driver left does.
    p.observe_command_subscribers(t0 + 650 * MS, 1);
    assert!(p.reload(&config(&bare_watchdog())));
    let t = t0 + 660 * MS;
    let c = p.tick(t, Some(&live(702, t)));
    assert_ne!(c.status, StatusCode::SecondDriver);
    assert!(c.screw.norm() > 0.0, "{c:?}");
}
