//! The real cell's systemd units: their order and dependency semantics read from the files
//! as systemd would, their hardening scores, and their ExecStart command lines run as the
//! cell would run them (paths mapped to this build, configurations staged), with the bad
//! inputs a user meets first: no camera, no robot, a configuration servod refuses.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use ipc_types::status_code;
use servod_testkit::Guard;
use servod_tests::installed::{
    command_line, deploy, env_file, exec_start, parse_unit, replace_in, service_value, spawn_line, staged_etc,
    status_within, Unit,
};

/// Every unit named by `key` in `[Unit]` (space-separated lists, repeated keys).
fn names(u: &Unit, key: &str) -> Vec<String> {
    u.get("Unit")
        .and_then(|s| s.get(key))
        .map(|vs| vs.iter().flat_map(|v| v.split_whitespace().map(String::from)).collect())
        .unwrap_or_default()
}

const CELL: [&str; 4] = [
    "servod-franka-bridge.service",
    "servod.service",
    "servod-vision.service",
    "servod-exporter.service",
];

#[test]
fn the_cell_starts_bridge_servod_tracker_in_order_and_stops_in_reverse() {
    let units: BTreeMap<&str, Unit> = CELL.iter().map(|n| (*n, parse_unit(n))).collect();
    let target = parse_unit("servod-cell.target");
    // The target pulls in every service and is reached after all of them.
    for n in CELL {
        assert!(names(&target, "Wants").contains(&n.to_string()), "the target wants {n}");
        assert!(
            names(&target, "After").contains(&n.to_string()),
            "the target is after {n}"
        );
        assert!(
            names(&units[n], "PartOf").contains(&"servod-cell.target".to_string()),
            "{n} is PartOf the target: stopping the target stops it"
        );
    }
    // "a after b" as systemd derives it: an After= on a, or a Before= on b.
    let after = |a: &str, b: &str| {
        names(&units[a], "After").contains(&b.to_string()) || names(&units[b], "Before").contains(&a.to_string())
    };
    assert!(after("servod.service", "servod-franka-bridge.service"));
    assert!(after("servod-vision.service", "servod.service"));
    assert!(after("servod-exporter.service", "servod.service"));
    assert!(!after("servod-franka-bridge.service", "servod.service"), "no cycle");
    // A topological order of the four (systemd stops in the reverse of it).
    let mut order: Vec<&str> = Vec::new();
    let mut left: Vec<&str> = CELL.to_vec();
    while !left.is_empty() {
        let next = *left
            .iter()
            .find(|a| left.iter().all(|b| a == &b || !after(a, b)))
            .expect("the ordering has no cycle");
        order.push(next);
        left.retain(|x| *x != next);
    }
    assert_eq!(order[0], "servod-franka-bridge.service", "start order {order:?}");
    assert_eq!(order[1], "servod.service", "start order {order:?}");
    // Stopping servod must not stop the bridge: the bridge brings the arm to rest by its own
    // stop when servod's last command expires. Nothing binds the bridge to servod.
    let bridge = &units["servod-franka-bridge.service"];
    for key in ["BindsTo", "Requires", "PartOf", "Requisite"] {
        assert!(
            !names(bridge, key).contains(&"servod.service".to_string()),
            "the bridge has {key}=servod.service"
        );
    }
    for n in ["servod-vision.service", "servod-exporter.service"] {
        assert!(!names(&units[n], "BindsTo").contains(&"servod-franka-bridge.service".to_string()));
    }
    // The bridge stops by braking on SIGTERM: it must get the time for its stop from the
    // configured limits before a SIGKILL. The follower's worst stop from speed V at
    // acceleration A and jerk J is 3A/J + V/A + A/(2J) (+ 2 ms), the start move's 0.66 s at
    // its own limits; then up to 2 s for its log and its relay, on a stream as slow as half
    // of real time (franka-sim on a busy machine).
    assert_eq!(service_value(bridge, "KillSignal").as_deref(), Some("SIGTERM"));
    let stop_s: f64 = service_value(bridge, "TimeoutStopSec")
        .unwrap()
        .trim_end_matches('s')
        .parse()
        .unwrap();
    let env = env_file(&deploy().join("franka-bridge.env"));
    let args: Vec<&str> = env["FRANKA_BRIDGE_ARGS"].split_whitespace().collect();
    let arg = |flag: &str, default: f64| {
        args.iter()
            .position(|a| *a == flag)
            .map_or(default, |i| args[i + 1].parse().unwrap())
    };
    let stop = |v: f64, a: f64, j: f64| 3.0 * a / j + v / a + a / (2.0 * j) + 0.002;
    let braking_s = stop(
        arg("--max-linear", 0.5),
        arg("--linear-accel", 0.5),
        arg("--linear-jerk", 5.0),
    )
    .max(stop(
        arg("--max-angular", 1.0),
        arg("--angular-accel", 1.0),
        arg("--angular-jerk", 10.0),
    ))
    .max(0.66);
    assert!(
        stop_s >= braking_s / 0.5 + 2.0,
        "TimeoutStopSec={stop_s} against a stop of {braking_s:.2} s at the env file's limits"
    );
    // A fault stops the arm until a person acts: systemd never starts the bridge again by
    // itself (every exit of the bridge is an operator's stop or a fault, exit 1–4).
    assert_eq!(service_value(bridge, "Restart").as_deref(), Some("no"));
    // Real time: the bridge on its own core under SCHED_FIFO, servod on another.
    assert_eq!(service_value(bridge, "CPUSchedulingPolicy").as_deref(), Some("fifo"));
    let servod = &units["servod.service"];
    assert_ne!(
        service_value(bridge, "CPUAffinity"),
        service_value(servod, "CPUAffinity"),
        "bridge and servod share a core"
    );
    // servod.ron asks for the unit's core and for SCHED_FIFO (which the unit permits).
    let shipped = servod::config::ConfigFile::from_ron(
        &std::fs::read_to_string(deploy().join("servod.ron")).unwrap(),
        &deploy().join("servod.ron"),
    )
    .unwrap();
    assert_eq!(
        shipped.run.cpu.map(|c| c.to_string()),
        service_value(servod, "CPUAffinity"),
        "run.cpu and the unit's CPUAffinity differ"
    );
    assert!(
        shipped.run.fifo_priority.is_some()
            && service_value(servod, "AmbientCapabilities")
                .unwrap()
                .contains("CAP_SYS_NICE")
    );
    // The tracker, off servod's core, goes before ordinary load (servod and the bridge are
    // SCHED_FIFO: no ordinary process delays them).
    let vision = &units["servod-vision.service"];
    let nice = service_value(vision, "Nice").unwrap().parse::<i32>().unwrap();
    assert!(nice < 0, "Nice={nice}");
    assert_eq!(
        nice,
        servod_cell::vision::TRACKER_NICE,
        "the cells run the tracker as the unit does"
    );
    assert_ne!(
        service_value(vision, "CPUAffinity"),
        service_value(servod, "CPUAffinity")
    );
    assert_eq!(service_value(vision, "RestrictRealtime").as_deref(), Some("yes"));
}

fn wait_exit(g: &mut Guard, limit: Duration) -> std::process::ExitStatus {
    g.wait_within(limit)
}

/// servod.service's ExecStart with the staged `etc`, logging into `dir`.
fn start_servod(etc: &Path, dir: &Path) -> Guard {
    let line = exec_start("servod.service", &BTreeMap::new(), etc);
    spawn_line(&line, "servod.service", &[], &dir.join("servod.log"))
}

#[test]
fn servods_and_the_exporters_command_lines_start_them_with_the_shipped_configuration() {
    let dir = tempfile::tempdir().unwrap();
    let (etc, services) = staged_etc(dir.path(), &format!("units-test/{}/ok", std::process::id()));
    let port = servod_tests::prometheus::free_port();
    replace_in(
        &etc.join("exporter.ron"),
        "127.0.0.1:9753",
        &format!("127.0.0.1:{port}"),
    );
    let no_env = BTreeMap::new();
    let mut servod = start_servod(&etc, dir.path());
    let s = status_within(&services.status, Duration::from_secs(10), |s| s.cycles > 100)
        .unwrap_or_else(|| panic!("no Status from servod.service's command line"));
    assert_eq!(s.last_status, status_code::STALE, "no tracker: stale");
    let exporter_line = exec_start("servod-exporter.service", &no_env, &etc);
    // ExecStartPre's check, then the exporter itself.
    let pre = service_value(&parse_unit("servod-exporter.service"), "ExecStartPre").unwrap();
    assert!(pre.ends_with("--check"), "{pre}");
    let o = servod_testkit::output_within(
        Command::new(&exporter_line[0]).args(&exporter_line[1..]).arg("--check"),
        Duration::from_secs(20),
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let _exporter = spawn_line(
        &exporter_line,
        "servod-exporter.service",
        &[],
        &dir.path().join("exporter.log"),
    );
    let addr = format!("127.0.0.1:{port}").parse().unwrap();
    let t0 = Instant::now();
    let metrics = loop {
        let text = servod_tests::prometheus::http_get(addr, "/metrics")
            .map(|(_, t)| t)
            .unwrap_or_default();
        let series = format!(
            "servod_status_fresh{{cell=\"servod\",service=\"{}\"}} 1",
            services.status
        );
        if text.contains(&series) || t0.elapsed() > Duration::from_secs(10) {
            break text;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(metrics.contains("servod_status_fresh{cell=\"servod\""), "{metrics}");
    servod.signal(libc::SIGTERM);
    assert!(wait_exit(&mut servod, Duration::from_secs(10)).success());
}

#[test]
fn a_configuration_servod_refuses_stops_its_unit_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let (etc, _) = staged_etc(dir.path(), &format!("units-test/{}/bad", std::process::id()));
    replace_in(&etc.join("servod.ron"), "max_linear: 0.25", "max_linear: -0.25");
    let no_env = BTreeMap::new();
    // ExecStartPre checks the file first, so the journal says why before anything starts;
    // `servod run` itself refuses it the same way.
    let pre = command_line("servod.service", "ExecStartPre", &no_env, &etc);
    assert!(pre.contains(&"check-config".to_string()), "{pre:?}");
    for line in [pre, exec_start("servod.service", &no_env, &etc)] {
        let o = servod_testkit::output_within(Command::new(&line[0]).args(&line[1..]), Duration::from_secs(20));
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{line:?}: {err}");
        assert!(
            err.contains("servod.ron:") && err.contains("safety.max_linear"),
            "{err}"
        );
    }
}

#[test]
fn without_a_camera_the_tracker_fails_clearly_and_servod_stays_stale() {
    let dir = tempfile::tempdir().unwrap();
    let (etc, services) = staged_etc(dir.path(), &format!("units-test/{}/cam", std::process::id()));
    // servod.ron taught for the shipped board (16 corners), as an integrator would.
    let board = servod_cell::vision::Board::load(&etc.join("board.ron")).unwrap();
    let scenario = servod_cell::vision::scenario(&board);
    std::fs::write(
        etc.join("servod.ron"),
        scenario.servod_config(services.section()).unwrap(),
    )
    .unwrap();
    let mut servod = start_servod(&etc, dir.path());
    let mut env = env_file(&etc.join("vision.env"));
    env.insert("SERVOD_VISION_SOURCE".into(), "v4l2:63".into()); // no /dev/video63 here
    let line = exec_start("servod-vision.service", &env, &etc);
    let log = dir.path().join("vision.log");
    let mut tracker = spawn_line(&line, "servod-vision.service", &[], &log);
    let st = wait_exit(&mut tracker, Duration::from_secs(60));
    let said = std::fs::read_to_string(&log).unwrap();
    assert_eq!(st.code(), Some(2), "{line:?}: {said}");
    assert!(said.contains("cannot open v4l2 source 63"), "{said}");
    let s = status_within(&services.status, Duration::from_secs(10), |s| s.cycles > 100).expect("servod runs");
    assert_eq!((s.last_status, s.frames_seen), (status_code::STALE, 0));
    assert_eq!(s.last_screw, [0.0; 6], "stale: the arm is commanded to rest");
    servod.signal(libc::SIGTERM);
    assert!(wait_exit(&mut servod, Duration::from_secs(10)).success());
}

#[test]
fn without_a_robot_the_bridge_fails_clearly_and_servod_has_no_command_subscriber() {
    let dir = tempfile::tempdir().unwrap();
    let (etc, services) = staged_etc(dir.path(), &format!("units-test/{}/arm", std::process::id()));
    let mut servod = start_servod(&etc, dir.path());
    let mut env = env_file(&etc.join("franka-bridge.env"));
    // Nothing listens on this port of this host: no robot, no franka-sim.
    env.insert("FRANKA_ROBOT".into(), "127.0.0.1".into());
    env.insert(
        "FRANKA_BRIDGE_ARGS".into(),
        format!("{} --connect-timeout-s 2", env["FRANKA_BRIDGE_ARGS"]),
    );
    let mut line = exec_start("servod-franka-bridge.service", &env, &etc);
    // The unit's service names, as staged for this test.
    for (flag, name) in [
        ("--commands", &services.commands),
        ("--state", &services.state),
        ("--health", &services.health),
        ("--flange", &services.flange),
    ] {
        let i = line.iter().position(|w| w == flag).unwrap();
        line[i + 1] = name.clone();
    }
    let log = dir.path().join("bridge.log");
    let mut bridge = spawn_line(&line, "servod-franka-bridge.service", &[], &log);
    let st = wait_exit(&mut bridge, Duration::from_secs(60));
    let said = std::fs::read_to_string(&log).unwrap();
    assert_eq!(st.code(), Some(2), "{line:?}: {said}");
    assert!(said.contains("cannot reach the robot at 127.0.0.1"), "{said}");
    let s = status_within(&services.status, Duration::from_secs(10), |s| {
        s.cycles > 100 && s.command_subscribers == 0
    });
    assert!(
        s.is_some(),
        "servod reports 0 command subscribers once the bridge is gone"
    );
    servod.signal(libc::SIGTERM);
    assert!(wait_exit(&mut servod, Duration::from_secs(10)).success());
}
