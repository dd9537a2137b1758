//! The configuration, tested: the shipped file, every bound check-config enforces with its
//! key and position, and the settings a reload refuses.

use super::*;
use nalgebra::Vector3;

pub(crate) const EXAMPLE: &str = shipped::TEXT;

#[test]
fn the_file_round_trips_through_its_types() {
    let f = ConfigFile::from_ron(EXAMPLE, Path::new("x.ron")).unwrap();
    let again = ConfigFile::from_ron(&f.to_ron(), Path::new("y.ron")).unwrap();
    assert_eq!(again, f);
    let (a, b) = (parse(EXAMPLE, Path::new("x.ron")).unwrap(), f.validate().unwrap());
    assert_eq!(Config { hash: 0, ..a }, Config { hash: 0, ..b });
}

#[test]
fn the_shipped_example_is_valid() {
    let c = parse(EXAMPLE, Path::new("servod.ron")).unwrap();
    assert_eq!(c.controller.desired_px.len, 4);
    assert_eq!(c.safety.frame_timeout_ns, 100_000_000);
    assert_eq!(c.run.period_ns, 1_000_000);
}

#[test]
fn a_cpu_idle_latency_request_is_bounded() {
    let mut f = example();
    f.run.cpu_dma_latency_us = Some(0);
    assert_eq!(f.validate().unwrap().run.cpu_dma_latency_us, Some(0));
    f.run.cpu_dma_latency_us = Some(100_001);
    let e = f.validate().unwrap_err().to_string();
    assert!(e.contains("run.cpu_dma_latency_us") && e.contains("100000"), "{e}");
}

#[test]
fn a_spin_phase_needs_the_frame_trigger_and_a_bounded_width() {
    let mut f = example();
    f.run.spin_us = 100.0;
    let e = f.validate().unwrap_err().to_string();
    assert!(e.contains("run.spin_us") && e.contains("Frame"), "{e}");
    f.run.trigger = Trigger::Frame;
    assert_eq!(f.validate().unwrap().run.spin_ns, 100_000);
    for bad in [-1.0, 5001.0, f64::NAN] {
        f.run.spin_us = bad;
        let e = f.validate().unwrap_err().to_string();
        assert!(e.contains("run.spin_us") && e.contains("[0, 5000]"), "{bad}: {e}");
    }
}

#[test]
fn a_hand_eye_transform_is_checked_and_selects_the_flange_frame() {
    let with = |rotation, translation| {
        let mut f = example();
        f.robot.camera_in_flange = Some(HandEyeSection { rotation, translation });
        f
    };
    let c = with((0.0, 0.0, std::f64::consts::FRAC_PI_2), (0.0, 0.05, 0.1))
        .validate()
        .unwrap();
    let h = c.hand_eye.expect("hand-eye kept");
    // 90° about z: the camera's x axis is the flange's y axis.
    assert!((h.rotation * Vector3::x() - Vector3::y()).norm() < 1e-12);
    assert!(c.to_string().contains("screw_frame 1"));
    assert!(example().validate().unwrap().hand_eye.is_none());
    for (edit, key) in [
        (
            with((f64::NAN, 0.0, 0.0), (0.0, 0.0, 0.0)),
            "robot.camera_in_flange.rotation",
        ),
        (
            with((4.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
            "robot.camera_in_flange.rotation",
        ),
        (
            with((0.0, 0.0, 0.0), (0.0, 3.0, 0.0)),
            "robot.camera_in_flange.translation",
        ),
        (
            with((0.0, 0.0, 0.0), (0.0, f64::INFINITY, 0.0)),
            "robot.camera_in_flange.translation",
        ),
    ] {
        let msg = parse(&edit.to_ron(), Path::new("x.ron")).unwrap_err().to_string();
        assert!(msg.contains(key), "{msg}");
    }
}

#[test]
fn a_reload_names_the_first_setting_that_only_a_restart_changes() {
    let running = example().validate().unwrap();
    let changed = |edit: &dyn Fn(&mut ConfigFile)| {
        let mut f = example();
        edit(&mut f);
        running.fixed_setting_changed(&f.validate().unwrap())
    };
    // What a reload applies.
    assert_eq!(changed(&|_| {}), None);
    assert_eq!(changed(&|f| f.law.gain = GainSection::Constant(0.3)), None);
    assert_eq!(changed(&|f| f.safety.max_linear = 0.1), None);
    assert_eq!(changed(&|f| f.safety.stop_time_ms = 900.0), None);
    assert_eq!(changed(&|f| f.law.converged_tolerance = 1e-3), None);
    // What it cannot: each named by its key.
    assert_eq!(changed(&|f| f.run.rate_hz = 500.0), Some("run"));
    assert_eq!(changed(&|f| f.run.command_validity_ms = 20.0), Some("run"));
    assert_eq!(
        changed(&|f| f.services.commands = "other/command".into()),
        Some("services")
    );
    assert_eq!(
        changed(&|f| {
            f.robot.camera_in_flange = Some(HandEyeSection {
                rotation: (0.0, 0.0, 0.1),
                translation: (0.0, 0.0, 0.1),
            })
        }),
        Some("robot.camera_in_flange")
    );
    assert_eq!(changed(&|f| f.camera.fx = 801.0), Some("camera"));
    assert_eq!(changed(&|f| f.target.d_star = 0.6), Some("target"));
    assert_eq!(
        changed(&|f| f.target.normal_star = Some((0.0, 0.0, 1.0))),
        Some("target")
    );
    assert_eq!(changed(&|f| f.cell = "other".into()), Some("cell"));
}

#[test]
fn an_unknown_key_is_refused_with_its_position() {
    // A misspelt key cannot be written through the typed file: this one test edits text.
    assert!(EXAMPLE.contains("max_linear: 0.25"));
    let text = EXAMPLE.replace("max_linear: 0.25", "max_linaer: 0.25");
    let e = parse(&text, Path::new("x.ron")).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, ConfigError::Parse { .. }), "{msg}");
    assert!(msg.contains("max_linaer"), "{msg}");
}

fn example() -> ConfigFile {
    shipped::file()
}

/// The example changed by `edit`, written out and parsed as the file `x.ron`; the
/// refusal's message (a typed edit cannot silently miss its key, as a text patch can).
fn refused(edit: impl FnOnce(&mut ConfigFile)) -> (String, String) {
    let mut f = example();
    edit(&mut f);
    let text = f.to_ron();
    match parse(&text, Path::new("x.ron")) {
        Ok(_) => panic!("accepted:\n{text}"),
        Err(e) => (e.to_string(), text),
    }
}

#[test]
fn a_negative_limit_is_refused_naming_key_and_line() {
    let (msg, text) = refused(|f| f.safety.max_angular = -0.8);
    let line = text.lines().position(|l| l.contains("max_angular: -0.8")).unwrap() + 1;
    assert!(msg.contains("safety.max_angular") && msg.contains("-0.8"), "{msg}");
    assert!(msg.starts_with(&format!("x.ron:{line}:")), "{msg}");
}

#[test]
fn every_time_gain_and_limit_is_bounded() {
    // The values each once accepted (the watchdog off, wrapping ns sums, pings 5 s apart
    // against WatchdogSec=2s, limits that limit nothing).
    type Edit = Box<dyn FnOnce(&mut ConfigFile)>;
    let cases: Vec<(Edit, &str)> = vec![
        (
            Box::new(|f| f.safety.frame_timeout_ms = 1e300),
            "safety.frame_timeout_ms",
        ),
        (Box::new(|f| f.safety.stop_time_ms = 1e15), "safety.stop_time_ms"),
        (Box::new(|f| f.safety.max_linear = 1e308), "safety.max_linear"),
        (Box::new(|f| f.safety.max_angular = 1e3), "safety.max_angular"),
        (
            Box::new(|f| f.safety.max_linear_accel = Some(1e9)),
            "safety.max_linear_accel",
        ),
        (
            Box::new(|f| f.safety.max_angular_accel_norm = Some(-1.0)),
            "safety.max_angular_accel_norm",
        ),
        (Box::new(|f| f.law.gain = GainSection::Constant(1e300)), "law.gain"),
        (
            Box::new(|f| {
                f.law.gain = GainSection::Adaptive {
                    at_zero: 1e300,
                    at_infinity: 0.4,
                    slope_at_zero: 30.0,
                }
            }),
            "law.gain.at_zero",
        ),
        (
            Box::new(|f| {
                f.law.gain = GainSection::Braking {
                    at_goal: 4.0,
                    decel_linear: 2.0,
                    decel_angular: 6.0,
                    lag_s: 0.25,
                }
            }),
            "law.gain.lag_s",
        ),
        (Box::new(|f| f.target.d_star = 1e9), "target.d_star"),
        (
            Box::new(|f| f.run.command_validity_ms = 1e300),
            "run.command_validity_ms",
        ),
        (
            Box::new(|f| f.run.report_interval_ms = 5000.0),
            "run.report_interval_ms",
        ),
        (Box::new(|f| f.run.command_validity_ms = 0.5), "run.command_validity_ms"),
    ];
    for (edit, key) in cases {
        let (msg, _) = refused(edit);
        assert!(msg.contains(key) && msg.contains("x.ron:"), "{key}: {msg}");
    }
}

#[test]
fn desired_points_must_be_distinct_inside_the_image_and_not_collinear() {
    for (points, why) in [
        (
            vec![(250.0, 170.0), (390.0, 170.0), (390.0, 310.0), (250.0, 170.0)],
            "distinct",
        ),
        (
            vec![(250.0, 170.0), (390.0, 170.0), (390.0, 310.0), (250.0, 170.0004)],
            "distinct",
        ),
        (
            vec![(250.0, 170.0), (390.0, 170.0), (390.0, 310.0), (250.0, 481.5)],
            "inside the image",
        ),
        (
            vec![(-3.0, 170.0), (390.0, 170.0), (390.0, 310.0), (250.0, 310.0)],
            "inside the image",
        ),
        (
            vec![(100.0, 100.0), (200.0, 200.0), (300.0, 300.0), (400.0, 400.0)],
            "collinear",
        ),
        // Three on one line and a fourth off it: no four in general position.
        (
            vec![(100.0, 100.0), (200.0, 100.0), (300.0, 100.0), (200.0, 300.0)],
            "collinear",
        ),
    ] {
        let (msg, _) = refused(|f| f.target.desired = points.clone());
        assert!(msg.contains("target.desired") && msg.contains(why), "{points:?}: {msg}");
    }
    // A grid (three in a row on each side, as on a tag board) has general quadruples.
    let mut f = example();
    f.target.desired = vec![
        (100.0, 100.0),
        (200.0, 100.0),
        (300.0, 100.0),
        (100.0, 300.0),
        (300.0, 300.0),
    ];
    f.validate().unwrap();
}

#[test]
fn two_services_with_one_name_are_refused() {
    let (msg, _) = refused(|f| f.services.commands = f.services.frames.clone());
    assert!(msg.contains("services") && msg.contains("different names"), "{msg}");
}

#[test]
fn the_stall_check_is_on_by_default_and_can_be_turned_off() {
    let c = parse(EXAMPLE, Path::new("x.ron")).unwrap();
    assert_eq!(c.safety.stall_time_ns, Some(10_000_000_000));
    let mut off = example();
    off.safety.stall_time_ms = None;
    assert_eq!(off.validate().unwrap().safety.stall_time_ns, None);
}

#[test]
fn nan_values_fail_containment_checks() {
    let (msg, _) = refused(|f| f.target.d_star = f64::NAN);
    assert!(msg.contains("target.d_star"), "{msg}");
}

#[test]
fn plane_points_are_validated() {
    // The example has 4 points: a virtual plane needs 8.
    let (msg, _) = refused(|f| f.target.plane_points = Some(vec![0, 1, 2]));
    assert!(msg.contains("at least 8 points"), "{msg}");
    let (msg, _) = refused(|f| f.target.plane_points = Some(vec![0, 1]));
    assert!(msg.contains("exactly three"), "{msg}");
    let (msg, _) = refused(|f| f.target.plane_points = Some(vec![1, 2, 3]));
    assert!(msg.contains("reference point"), "{msg}");
}

#[test]
fn reference_point_out_of_range_is_refused() {
    let (msg, _) = refused(|f| f.target.reference_point = 4);
    assert!(msg.contains("target.reference_point"), "{msg}");
}
