//! A Python tracker (official iceoryx2 PyPI package, ctypes mirrors of the messages) drives
//! servod over shared memory, and servod's commands move its camera to the goal.

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::Duration;

fn script() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../clients/python/servod_tracker.py")
}

#[test]
fn a_python_tracker_drives_servod_and_converges() {
    let probe = Command::new(servod_tests::python())
        .args(["-c", "import iceoryx2"])
        .output()
        .expect("python3 runs");
    assert!(
        probe.status.success(),
        "the Python iceoryx2 package is missing from the environment ({})",
        String::from_utf8_lossy(&probe.stderr)
    );
    let dir = tempfile::tempdir().unwrap();
    let prefix = format!("python-test/{}", std::process::id());
    let (frames, commands, status) = (
        format!("{prefix}/frames"),
        format!("{prefix}/command"),
        format!("{prefix}/status"),
    );
    let cfg = dir.path().join("servod.ron");
    let w = Command::new(servod_tests::python())
        .arg(script())
        .args([
            "--write-config",
            cfg.to_str().unwrap(),
            "--frames",
            &frames,
            "--commands",
            &commands,
            "--status",
            &status,
        ])
        .status()
        .unwrap();
    assert!(w.success());
    let mut servod = Command::new(servod_clients::cell::binary("servod"))
        .args(["run", "--config", cfg.to_str().unwrap()])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let out = Command::new(servod_tests::python())
        .arg(script())
        .args(["--frames", &frames, "--commands", &commands, "--duration", "8"])
        .output()
        .unwrap();
    unsafe { libc::kill(servod.id() as i32, libc::SIGTERM) };
    let st = servod.wait().unwrap();
    assert!(
        out.status.success(),
        "python tracker failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(st.success());
    let text = String::from_utf8(out.stdout).unwrap();
    eprintln!("python tracker: {text}");
    let num = |key: &str| -> f64 {
        let at = text
            .find(&format!("\"{key}\": "))
            .unwrap_or_else(|| panic!("{key} in {text}"))
            + key.len()
            + 4;
        text[at..].split([',', '}']).next().unwrap().trim().parse().unwrap()
    };
    assert!(num("frames_published") > 300.0);
    assert!(num("commands_received") > 300.0);
    let (e0, e1) = (num("initial_error_px"), num("final_error_px"));
    assert!(e0 > 50.0 && e1 < 2.0, "error {e0} px → {e1} px");
}
