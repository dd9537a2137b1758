//! The `servod` binary's offline commands, run as a user would: `replay` and `check-config`.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use servod::config::ConfigFile;

const CONFIG: &str = servod::config::shipped::TEXT;

/// deploy/servod.ron as a typed file the tests change, with a constant λ of 0.1: a screw
/// within the limits at every frame, so what replay writes is the law's own (the shipped
/// braking law runs at the speed limits, acceleration-limited).
fn example() -> ConfigFile {
    let mut f = servod::config::shipped::file();
    f.law.gain = servod::config::GainSection::Constant(0.1);
    f
}
const DESIRED: [(f64, f64); 4] = [(250.0, 170.0), (390.0, 170.0), (390.0, 310.0), (250.0, 310.0)];

fn servod(args: &[&str]) -> Output {
    servod_testkit::output_within(
        Command::new(env!("CARGO_BIN_EXE_servod")).args(args),
        std::time::Duration::from_secs(60),
    )
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// p = G p* for a homography close to identity (a planar target seen after a small motion).
fn warp(k: f64) -> Vec<(f64, f64)> {
    DESIRED
        .iter()
        .map(|&(u, v)| {
            let (x, y) = (u - 320.0, v - 240.0);
            let c = (0.3 * k).cos();
            let s = (0.3 * k).sin();
            let w = 1.0 + 1e-4 * k * x;
            (
                (1.0 + 0.1 * k) * (c * x - s * y) / w + 320.0 + 20.0 * k,
                (1.0 + 0.1 * k) * (s * x + c * y) / w + 240.0,
            )
        })
        .collect()
}

/// (seq, stamp_ns, points) of one CSV row.
type Row = (u64, u64, Vec<(f64, f64)>);

fn frames_csv(rows: &[Row]) -> String {
    let mut w = servod::offline::replay::FramesWriter::new(Vec::new(), 4, false).unwrap();
    for (seq, t, pts) in rows {
        let mut set = servod::core::PointSet::default();
        for (i, (u, v)) in pts.iter().enumerate() {
            set.xy[i] = nalgebra::Vector2::new(*u, *v);
            set.valid |= 1 << i;
        }
        set.len = pts.len();
        w.write(*seq, *t, None, &set).unwrap();
    }
    String::from_utf8(w.into_inner().unwrap()).unwrap()
}

fn sequence() -> Vec<Row> {
    (0..50u64)
        .map(|i| (i + 1, 1_000_000_000 + i * 40_000_000, warp(1.0 - i as f64 / 49.0)))
        .collect()
}

#[test]
fn replay_writes_one_finite_command_per_frame_and_is_byte_for_byte_deterministic() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = write(dir.path(), "servod.ron", &example().to_ron());
    let frames = write(dir.path(), "frames.csv", &frames_csv(&sequence()));
    let a = servod(&[
        "replay",
        "--config",
        cfg.to_str().unwrap(),
        "--frames",
        frames.to_str().unwrap(),
    ]);
    assert!(a.status.success(), "{}", String::from_utf8_lossy(&a.stderr));
    let out = dir.path().join("commands.csv");
    let b = servod(&[
        "replay",
        "--config",
        cfg.to_str().unwrap(),
        "--frames",
        frames.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(b.status.success());
    assert_eq!(a.stdout, std::fs::read(&out).unwrap(), "stdout and --out differ");
    let text = String::from_utf8(a.stdout).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("seq,vx,vy,vz,wx,wy,wz,status"));
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 50);
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(r.len(), 8);
        assert_eq!(r[0].parse::<u64>().unwrap(), i as u64 + 1);
        for v in &r[1..7] {
            assert!(v.parse::<f64>().unwrap().is_finite(), "{v}");
        }
        assert!(["ok", "converged", "saturated"].contains(&r[7]), "{}", r[7]);
    }
    // The last frame is the desired image: zero screw, converged.
    let last = rows.last().unwrap();
    assert_eq!(last[7], "converged");
    assert!(
        last[1..7].iter().all(|v| v.parse::<f64>().unwrap().abs() < 1e-12),
        "{last:?}"
    );
}

#[test]
fn replay_formats_floats_for_an_exact_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = write(dir.path(), "servod.ron", &{
        let mut f = example();
        (f.safety.max_linear, f.safety.max_angular) = (5.0, 5.0);
        f.to_ron()
    });
    let frames = write(dir.path(), "frames.csv", &frames_csv(&sequence()[..3]));
    let o = servod(&[
        "replay",
        "--config",
        cfg.to_str().unwrap(),
        "--frames",
        frames.to_str().unwrap(),
    ]);
    // Empty output must not pass: the replay succeeded and wrote a row per frame.
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8(o.stdout).unwrap();
    assert_eq!(text.lines().count(), 1 + 3, "{text}");
    for l in text.lines().skip(1) {
        for v in l.split(',').skip(1).take(6) {
            let x: f64 = v.parse().unwrap();
            assert_eq!(format!("{x:?}"), v, "not the shortest round-trip form");
        }
    }
}

#[test]
fn a_frame_with_too_few_points_holds_the_last_screw_and_says_invalid_frame() {
    let dir = tempfile::tempdir().unwrap();
    // Held as it was computed: no frame-age compensation (which would bring it to now).
    let mut file = example();
    file.robot.compensation = servod::config::Compensation::Off;
    let cfg = write(dir.path(), "servod.ron", &file.to_ron());
    let mut rows = sequence()[..3].to_vec();
    let mut bad = rows[2].clone();
    bad.0 = 4;
    bad.1 += 40_000_000;
    bad.2[1] = (f64::NAN, f64::NAN);
    bad.2[2] = (f64::NAN, f64::NAN);
    rows.push(bad);
    let text = frames_csv(&rows).replace("NaN", "nan");
    let frames = write(dir.path(), "frames.csv", &text);
    let o = servod(&[
        "replay",
        "--config",
        cfg.to_str().unwrap(),
        "--frames",
        frames.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = String::from_utf8(o.stdout).unwrap();
    let lines: Vec<&str> = out.lines().collect();
    let prev: Vec<&str> = lines[3].split(',').collect();
    let last: Vec<&str> = lines[4].split(',').collect();
    assert_eq!(last[7], "invalid_frame");
    assert_eq!(prev[1..7], last[1..7], "the screw is held");
}

#[test]
fn text_in_a_number_is_refused_with_file_line_and_column_and_nothing_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = write(dir.path(), "servod.ron", CONFIG);
    let mut text = frames_csv(&sequence()[..4]);
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let mut cells: Vec<String> = lines[2].split(',').map(String::from).collect();
    cells[4] = "12x".into();
    lines[2] = cells.join(",");
    text = lines.join("\n") + "\n";
    let frames = write(dir.path(), "frames.csv", &text);
    let out = dir.path().join("commands.csv");
    let o = servod(&[
        "replay",
        "--config",
        cfg.to_str().unwrap(),
        "--frames",
        frames.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("frames.csv:3:5:") && err.contains("12x"), "{err}");
    assert!(!out.exists(), "a partial output was written");
    assert!(o.stdout.is_empty());
}

#[test]
fn a_wrong_column_count_is_refused_with_its_line() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = write(dir.path(), "servod.ron", CONFIG);
    let text = frames_csv(&sequence()[..3]) + "9,2000000000,1,2,3\n";
    let frames = write(dir.path(), "frames.csv", &text);
    let o = servod(&[
        "replay",
        "--config",
        cfg.to_str().unwrap(),
        "--frames",
        frames.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("frames.csv:5:") && err.contains("columns"), "{err}");
    // and a header for another number of points
    let frames = write(dir.path(), "frames2.csv", "seq,stamp_ns,u0,v0\n1,2,3,4\n");
    let o = servod(&[
        "replay",
        "--config",
        cfg.to_str().unwrap(),
        "--frames",
        frames.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("frames2.csv:1:"));
}

#[test]
fn a_missing_frames_file_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = write(dir.path(), "servod.ron", CONFIG);
    let o = servod(&[
        "replay",
        "--config",
        cfg.to_str().unwrap(),
        "--frames",
        dir.path().join("nope.csv").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("nope.csv"));
}

#[test]
fn check_config_prints_the_validated_configuration_or_the_error() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = write(dir.path(), "servod.ron", CONFIG);
    let o = servod(&["check-config", "--config", cfg.to_str().unwrap()]);
    assert!(o.status.success());
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("4 desired points") && text.contains("d*=0.5"), "{text}");
    let mut f = example();
    f.safety.frame_timeout_ms = 0.0;
    let bad_text = f.to_ron();
    let bad = write(dir.path(), "bad.ron", &bad_text);
    let o = servod(&["check-config", "--config", bad.to_str().unwrap()]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    let line = bad_text.lines().position(|l| l.contains("frame_timeout_ms")).unwrap() + 1;
    assert!(
        err.contains(&format!("bad.ron:{line}:")) && err.contains("safety.frame_timeout_ms"),
        "{err}"
    );
}

#[test]
fn analyze_reproduces_the_papers_example_1_and_flags_a_bad_guess() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = write(dir.path(), "servod.ron", CONFIG);
    // Paper, Example 1: a 20° vision angle gives 0.24 < d̂*/d* < 4.22, and for d* = 50 cm
    // d̂* between 12 and 211 cm.
    let o = servod(&[
        "analyze",
        "--config",
        cfg.to_str().unwrap(),
        "--vision-angle",
        "20",
        "--d-star-true",
        "0.5",
    ]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{text}");
    assert!(
        text.contains("0.237 < d̂*/d* < 4.223") && text.contains("inside the bound"),
        "{text}"
    );
    // d̂* = 0.5 m for a true 3 m: ν = 0.167, outside.
    let o = servod(&[
        "analyze",
        "--config",
        cfg.to_str().unwrap(),
        "--vision-angle",
        "20",
        "--d-star-true",
        "3.0",
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stdout).contains("OUTSIDE"));
}

#[test]
fn analyze_with_a_true_camera_reproduces_example_3() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = write(dir.path(), "servod.ron", CONFIG);
    // Paper, Example 3: α_u/α̂_u = 3/4, α_v/α̂_v = 4/3, δφ = 5°, ‖δp₀‖ = 0.0875 ⇒ 0.53 < ν < 1.51.
    // The configured Â is fx = fy = 800, centre (320, 240); the true A below realises those errors.
    let truth = format!("600,{},{},390,240", 800.0 * 4.0 / 3.0, 600.0 * 5f64.to_radians().tan());
    let run = |d: &str| {
        servod(&[
            "analyze",
            "--config",
            cfg.to_str().unwrap(),
            "--vision-angle",
            "20",
            "--true-camera",
            &truth,
            "--d-star-true",
            d,
        ])
    };
    let o = run("0.5");
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{text}");
    assert!(
        text.contains("Corollary 1") && text.contains("0.537 < ν < 1.511"),
        "{text}"
    );
    // d̂* = 0.5 m against a true 0.25 m: ν = 2, outside both closed-form bounds.
    let o = run("0.25");
    assert_eq!(o.status.code(), Some(1), "{}", String::from_utf8_lossy(&o.stdout));
    // A malformed camera is a usage error, not a result.
    let o = servod(&["analyze", "--config", cfg.to_str().unwrap(), "--true-camera", "1,2,3"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("five numbers"));
}

#[test]
fn config_get_and_set_read_and_write_the_file_as_data_through_servods_own_checks() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "servod.ron", CONFIG);
    let path = p.to_str().unwrap();
    let out = servod(&["config", "get", "--config", path, "target.desired"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let desired: Vec<(f64, f64)> = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(desired, DESIRED);
    // A negative value is a value, not a flag; it is refused by validation, exit 2, the
    // file untouched.
    let out = servod(&["config", "set", "--config", path, "camera.fx", "-800"]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("camera.fx") && err.contains("-800"), "{err}");
    assert_eq!(std::fs::read_to_string(&p).unwrap(), CONFIG);
    // A good value is written; the result loads as servod's configuration.
    let out = servod(&["config", "set", "--config", path, "--", "target.d_star", "0.62"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(servod::config::load(&p).unwrap().controller.d_hat_star, 0.62);
    assert_eq!(
        std::fs::read_to_string(dir.path().join("servod.ron.bak")).unwrap(),
        CONFIG
    );
    let out = servod(&["config", "get", "--config", path, "no.such.key"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no key `no.such.key`"));
}
