//! servo-sim as a user runs it: its plots, its study table, its exit codes and errors.

use std::process::Command;

fn run(cmd: &mut Command) -> std::process::Output {
    servod_testkit::output_within(cmd, std::time::Duration::from_secs(60))
}

#[test]
fn servo_sim_run_writes_the_papers_plots_and_study_writes_its_table() {
    let dir = tempfile::tempdir().unwrap();
    let sim = env!("CARGO_BIN_EXE_servo-sim");
    let o = run(Command::new(sim)
        .args([
            "run",
            "--scenario",
            "section-vii",
            "--visibility",
            "--adaptive",
            "--out",
        ])
        .arg(dir.path()));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("2½D, λ adaptive, D on section-vii"), "{text}");
    for f in ["image", "e", "screw", "gains"] {
        let svg = std::fs::read_to_string(dir.path().join(format!("2.5d-adaptive-d-{f}.svg"))).unwrap();
        assert!(svg.starts_with("<svg") && svg.ends_with("</svg>\n"), "{f}");
    }
    let trace = std::fs::read_to_string(dir.path().join("2.5d-adaptive-d-trace.csv")).unwrap();
    assert!(trace.lines().count() > 10 && trace.starts_with("iteration,t,e0"));
    // Exit status: 0 when the run converged, 1 when it did not (2D with L(s*,Z*) on Table I).
    let o = run(Command::new(sim)
        .args(["run", "--law", "2d-desired", "--out"])
        .arg(dir.path()));
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stdout).contains("left the image"));

    let o = run(Command::new(sim)
        .args(["study", "--case", "table-i-coarse:coarse", "--variants", "2", "--out"])
        .arg(dir.path()));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let md = std::fs::read_to_string(dir.path().join("study.md")).unwrap();
    assert_eq!(md.lines().count(), 2 + 12, "{md}");
    let csv = std::fs::read_to_string(dir.path().join("study.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 12);

    let runs = std::fs::read_to_string(dir.path().join("runs.csv")).unwrap();
    assert_eq!(runs.lines().count(), 1 + 12 * 2, "{runs}");

    let figs = dir.path().join("figures");
    let o = run(Command::new(sim).args(["figures", "--out"]).arg(&figs));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for d in [
        "fig11b-2d",
        "fig12-coarse",
        "fig13-bad",
        "fig17-section-vii-d",
        "fig17-variant-d",
    ] {
        assert!(figs.join(d).read_dir().unwrap().count() >= 4, "{d}");
    }
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("fig11b-2d") && text.contains("left the image"), "{text}");

    // Bad input: a precise error, no panic.
    let o = run(Command::new(sim).args(["study", "--case", "table-i-coarse:awful"]));
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("calibration is exact, coarse, bad or section-vii"));
    let o = run(Command::new(sim).args(["run", "--scenario", "/nonexistent.ron"]));
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("/nonexistent.ron"));
    let o = run(Command::new(sim).args(["run", "--law", "3d", "--visibility"]));
    assert!(String::from_utf8_lossy(&o.stderr).contains("2½D law only"));
}
