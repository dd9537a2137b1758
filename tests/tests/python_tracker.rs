//! A Python tracker (official iceoryx2 PyPI package, ctypes mirrors of the messages) drives
//! servod over shared memory, and servod's commands move its camera to the goal.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use servod_testkit::{output_within, Guard};

#[test]
fn a_python_tracker_drives_servod_and_converges() {
    let limit = Duration::from_secs(60);
    let probe = output_within(
        Command::new(servod_tests::python()).args(["-c", "import iceoryx2"]),
        limit,
    );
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
    let w = output_within(
        Command::new(servod_tests::python())
            .args(["-m", "servod_py.tracker"])
            .args([
                "--write-config",
                cfg.to_str().unwrap(),
                "--frames",
                &frames,
                "--commands",
                &commands,
                "--status",
                &status,
            ]),
        limit,
    );
    assert!(w.status.success(), "{}", String::from_utf8_lossy(&w.stderr));
    let servod = Guard::spawn(
        Command::new(servod_cell::cell::binary("servod"))
            .args(["run", "--config", cfg.to_str().unwrap()])
            .stderr(Stdio::piped()),
    );
    // servod is up once it reports (an event, not a fixed sleep).
    let node = servod_ipc::ports::node("python-test").unwrap();
    let st = servod_ipc::ports::latest_subscriber(
        &servod_ipc::ports::latest_value_service::<ipc_types::Status>(&node, &status, Duration::from_secs(3)).unwrap(),
    )
    .unwrap();
    let t0 = Instant::now();
    while st.receive().ok().flatten().is_none() {
        assert!(t0.elapsed() < Duration::from_secs(10), "servod never reported");
        std::thread::sleep(Duration::from_millis(10));
    }
    let out = output_within(
        Command::new(servod_tests::python())
            .args(["-m", "servod_py.tracker"])
            .args(["--frames", &frames, "--commands", &commands, "--duration", "8"]),
        limit,
    );
    servod.signal(libc::SIGTERM);
    let servod_out = servod.output_within(Duration::from_secs(10));
    assert!(
        out.status.success(),
        "python tracker failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        servod_out.status.success(),
        "{}",
        String::from_utf8_lossy(&servod_out.stderr)
    );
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
    // The same convergence bar as every other tracker's test: every point within 0.5 px.
    assert!(e0 > 50.0 && e1 < 0.5, "error {e0} px → {e1} px");
}
