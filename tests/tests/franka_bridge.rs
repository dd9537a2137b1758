//! The Franka bridge alone on franka-sim, driven by commands the test sends as servod would:
//! what it refuses, how it follows a step within Franka's limits, what it sends with a long
//! hand-eye and end effector, a dead relay, and a reflex that waits for the operator.
//! Judged on the poses and errors the robot itself reports.

use std::time::{Duration, Instant};

use ipc_types::{screw_frame, VelocityCommand};
use servod_cell::cell::Role;
use servod_cell::monitor::Monitor;
use servod_ipc::ports;
use servod_tests::franka_cell::{
    bridge_cell, bridge_summary, follower_stop_bound, franka_cell, position, send_for_robot_ms, time_to_rest, CycleLog,
    Run, ONE_AT_A_TIME,
};

fn command(seq: u64, stamp_ns: u64, valid_until_ns: u64, screw: [f64; 6]) -> VelocityCommand {
    servod_tests::forged_command(seq, stamp_ns, valid_until_ns, screw, screw_frame::FLANGE)
}

/// The cell's command service, opened by the test (as servod would send on it), with the
/// node that holds it.
fn command_service(
    run: &Run,
) -> (
    iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>,
    ports::Service<VelocityCommand>,
) {
    let node = ports::node("franka-test-sender").unwrap();
    let svc =
        ports::latest_value_service::<VelocityCommand>(&node, &run.cell.services.commands, Duration::from_secs(3))
            .unwrap();
    (node, svc)
}

#[test]
fn the_bridge_obeys_no_bad_command_and_follows_a_step_within_frankas_limits() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let mut run = franka_cell(dir.path(), "bad", false);
    let (_node, svc) = command_service(&run);
    let tx = ports::publisher(&svc).unwrap();
    let mut sender = servod_tests::Sender::new(&tx);
    let step = [0.0, 0.0, 0.2, 0.0, 0.0, 0.0];
    let start = position(&mut run.monitor);
    // 600 ms of robot time of each kind, 2 ms apart: the Python bridge judges the newest
    // sample of each of its cycles. Robot time, because franka-sim runs slower than real time
    // on a busy machine: the bridge's RobotState comes every 4 robot cycles, 150 of them.
    let bad: [&dyn Fn(u64, u64) -> VelocityCommand; 7] = [
        &|s, now| command(s, now, now + 50_000_000, [f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0]),
        &|s, now| command(s, now, now + 50_000_000, [0.0, 0.0, 0.0, f64::INFINITY, 0.0, 0.0]),
        &|s, now| command(s, now - 20_000_000, now - 10_000_000, step), // stale
        &|s, now| command(s, now, now + 50_000_000, [0.0, 0.0, 2.0, 0.0, 0.0, 0.0]), // above 0.5 m/s
        &|s, now| command(s, now, now + 50_000_000, [0.0, 0.0, 0.0, 0.0, 0.0, 3.0]), // above 1 rad/s
        &|s, now| command(s, now, now + 3_600_000_000_000, step),       // valid for an hour
        &|s, now| command(s, now + 1_000_000_000, now + 1_050_000_000, step), // stamped 1 s ahead
    ];
    for make in bad {
        run.monitor.poll();
        let seq0 = run.monitor.last_state.map_or(0, |s| s.seq);
        let monitor = &mut run.monitor;
        sender.send_until(10_000, make, || {
            monitor.poll();
            monitor.last_state.map_or(0, |s| s.seq) >= seq0 + 150
        });
    }
    let after = position(&mut run.monitor);
    assert!(
        (after - start).norm() < 1e-4,
        "the arm moved {:.2} mm on refused commands",
        (after - start).norm() * 1e3
    );
    // A step from rest to 0.2 m/s, honest otherwise: obeyed through the follower, no reflex.
    // Sent until the arm has gone 15 cm (0.95 s at full speed; franka-sim runs slower than
    // real time when the machine is busy), 6 s at most.
    sender.send_until(6000, &|s, now| command(s, now, now + 50_000_000, step), || {
        (position(&mut run.monitor) - after).norm() > 0.15
    });
    let moved = (position(&mut run.monitor) - after).norm();
    assert!(moved > 0.1, "an honest step moved the arm only {:.1} mm", moved * 1e3);
    assert!(
        time_to_rest(&mut run.monitor, Duration::from_secs(5)).is_some(),
        "no stop after the sender went quiet"
    );
    let summary = bridge_summary(&mut run);
    summary.no_reflex().unwrap();
    for (reason, at_least) in [
        ("non_finite", 300),
        ("expired", 150),
        ("over_limit", 300),
        ("validity_too_long", 150),
        ("future_stamp", 150),
    ] {
        let n = summary.refused.get(reason).copied().unwrap_or(0);
        assert!(n >= at_least, "{reason}: {n} refusals {summary:?}");
    }
    // The follower's discrete steps overshoot a step's target by 0.13 % (measured).
    assert!(summary.max_linear_sent <= 0.2 * 1.005, "{summary:?}");
    assert!(summary.accepted > 300, "{summary:?}");
}

fn camera_command(seq: u64, stamp_ns: u64, valid_until_ns: u64, screw: [f64; 6]) -> VelocityCommand {
    servod_tests::forged_command(seq, stamp_ns, valid_until_ns, screw, screw_frame::CAMERA)
}

#[test]
fn what_the_bridge_sends_never_exceeds_its_limits_with_a_20_cm_hand_eye_and_a_10_cm_end_effector() {
    use rand::{Rng, SeedableRng};
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("bridge-cycles.csv");
    let (max_v, max_w) = (0.15, 0.4);
    let extra: Vec<String> = [
        "--camera-in-flange",
        "0.3 -0.2 0.4 0.2 0.0 0.0", // 0.2 m and 31° from the flange: commands convert with it
        "--end-effector",
        "0.0 0.0 0.6 0.0 0.0 0.1", // the end effector 0.1 m beyond the flange, turned 34°
        "--max-linear",
        "0.15",
        "--max-angular",
        "0.4",
        "--log",
        log.to_str().unwrap(),
    ]
    .map(String::from)
    .to_vec();
    // The follower on the robot's periods, as on a real robot: what is sent is judged per
    // period below.
    let mut run = bridge_cell(dir.path(), "limits", false, &extra, false);
    assert!(run
        .cell
        .log(Role::Robot, 1)
        .contains("end effector [0.0, 0.0, 0.1] m from the flange"));
    let (_node, svc) = command_service(&run);
    let ms = 1_000_000;
    {
        // A stranger takes the publisher place first and sends seq = u64::MAX.
        let stranger = ports::publisher(&svc).unwrap();
        let now = servod_ipc::clock::now_ns();
        stranger
            .send_copy(camera_command(u64::MAX, now, now + 50 * ms, [0.0; 6]))
            .unwrap();
        std::thread::sleep(Duration::from_millis(100));
    }
    // Then a (restarted) servod, from seq 1: random camera screws, some of which the lever
    // arms take beyond the limits; alternating signs keep the arm near its start.
    let tx = ports::publisher(&svc).unwrap();
    let mut sender = servod_tests::Sender::new(&tx);
    let mut rng = rand::rngs::StdRng::seed_from_u64(28);
    for k in 0..16 {
        let sign = if k % 2 == 0 { 1.0 } else { -1.0 };
        let mut screw = [0.0; 6];
        for (i, x) in screw.iter_mut().enumerate() {
            *x = sign * rng.random_range(-1.0..1.0) * if i < 3 { 0.1 } else { 0.3 };
        }
        if k == 0 {
            screw = [0.02, 0.0, 0.0, 0.0, 0.0, 0.05]; // honest, to see who is obeyed
        }
        // 450 ms of robot time a screw: from rest the follower (0.5 m/s², 5 m/s³) passes
        // 0.09 m/s after 0.28 s, so a bridge whose cycles a busy machine delays still nears
        // the limit; robot time, because franka-sim runs slower than real time then.
        send_for_robot_ms(&mut sender, &mut run.monitor, 450, &|s, now| {
            camera_command(s, now, now + 50 * ms, screw)
        });
        if k == 0 {
            run.monitor.poll();
            let obeyed = run.monitor.last_state.unwrap().last_command_seq;
            assert!(
                obeyed > 0 && obeyed < 1000,
                "the restarted sender is locked out: obeyed seq {obeyed}"
            );
        }
    }
    // A moving command, then NaN: the target must be zero from that cycle on.
    send_for_robot_ms(&mut sender, &mut run.monitor, 600, &|s, now| {
        camera_command(s, now, now + 50 * ms, [0.0, 0.05, 0.0, 0.0, 0.0, 0.25])
    });
    send_for_robot_ms(&mut sender, &mut run.monitor, 300, &|s, now| {
        camera_command(s, now, now + 50 * ms, [f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0])
    });
    std::thread::sleep(Duration::from_millis(1500));
    let summary = bridge_summary(&mut run);
    let cycles = CycleLog::load(&log);
    let robot_log = run.cell.log(Role::Robot, 1);
    if let Err(e) = summary.no_reflex() {
        panic!("{e}\n{robot_log}");
    }
    let over = summary.refused.get("over_limit").copied().unwrap_or(0);
    assert!(summary.accepted > 1000 && over > 100, "{summary:?}");
    // What was sent, at 1 kHz, by the bridge's own log.
    let [v, w, a, alpha] = cycles.sent_extremes();
    eprintln!("sent: |v| ≤ {v:.4} m/s, |ω| ≤ {w:.4} rad/s, |a| ≤ {a:.3} m/s², |α| ≤ {alpha:.3} rad/s²");
    assert!(v <= max_v * 1.001 && w <= max_w * 1.001, "{v} m/s, {w} rad/s");
    assert!(v > 0.6 * max_v, "the screws never came near the limit: {v}");
    assert!(a <= 0.5 * 1.001 && alpha <= 1.0 * 1.001, "{a} m/s², {alpha} rad/s²");
    // Independently: the end effector's measured poses, differenced over 50 ms of the
    // bridge's clock. franka-sim's joint servo follows with a small lag and overshoot of
    // its own, and its physics runs apart from the cycle it reports, hence the 5 %.
    let (mv, mw) = cycles.measured_speeds(0.05);
    eprintln!("measured end effector: |v| ≤ {mv:.4} m/s, |ω| ≤ {mw:.4} rad/s");
    assert!(
        mv <= max_v * 1.05 && mw <= max_w * 1.05,
        "measured {mv} m/s, {mw} rad/s"
    );
    assert!(mv > 0.5 * max_v, "the measured path barely moved: {mv}");
    // The NaN: the last cycle with a target is followed by the refusal's cycle, target zero.
    let rows = &cycles.rows;
    let last_moving = rows
        .iter()
        .rposition(|r| (0..6).any(|i| r[CycleLog::TARGET + i] != 0.0))
        .unwrap();
    let nan_row = &rows[last_moving + 1];
    assert!(
        nan_row[CycleLog::REFUSED] > rows[last_moving][CycleLog::REFUSED],
        "the target fell to zero without a refusal (by expiry?)"
    );
    let v0 = CycleLog::norm(&rows[last_moving], CycleLog::SENT);
    let w0 = CycleLog::norm(&rows[last_moving], CycleLog::SENT + 3);
    let bound = follower_stop_bound(v0, 0.5, 5.0).max(follower_stop_bound(w0, 1.0, 10.0));
    let at_rest = rows[last_moving..]
        .iter()
        .position(|r| CycleLog::norm(r, CycleLog::SENT) < 1e-9 && CycleLog::norm(r, CycleLog::SENT + 3) < 1e-9)
        .expect("never at rest after the NaN");
    eprintln!(
        "NaN at {v0:.3} m/s, {w0:.3} rad/s: sent zero after {} ms (bound {:.0} ms)",
        at_rest,
        bound * 1e3
    );
    assert!(at_rest as f64 * 1e-3 <= bound, "{at_rest} ms, bound {bound} s");
}

/// The relay process (the bridge's iceoryx2 side) of the bridge with process id `bridge`.
fn relay_of(bridge: u32) -> Option<i32> {
    for e in std::fs::read_dir("/proc").ok()?.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        let stat = std::fs::read_to_string(e.path().join("stat")).unwrap_or_default();
        let ppid = stat
            .rsplit(')')
            .next()
            .and_then(|r| r.split_whitespace().nth(1))
            .and_then(|p| p.parse::<u32>().ok());
        let cmdline = std::fs::read_to_string(e.path().join("cmdline")).unwrap_or_default();
        if ppid == Some(bridge) && cmdline.contains("relay") {
            return Some(pid);
        }
    }
    None
}

#[test]
fn killing_the_bridges_relay_mid_motion_rests_the_arm_and_the_bridge_exits_non_zero_saying_so() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("bridge-cycles.csv");
    let extra = vec!["--log".to_string(), log.display().to_string()];
    let mut run = bridge_cell(dir.path(), "relay", false, &extra, false); // its stop, counted in periods
    let relay = relay_of(run.cell.pid(Role::Robot).unwrap()).expect("the bridge's relay process");
    let (_node, svc) = command_service(&run);
    let tx = ports::publisher(&svc).unwrap();
    let t0 = Instant::now();
    let mut seq = 0;
    let mut killed = false;
    // servod keeps sending throughout: only the relay's death can stop the arm. The relay
    // dies once the arm is at the commanded speed (its state says so: franka-sim may run
    // slower than real time), 10 s at most, and servod goes on for 1.8 s after.
    let mut killed_at: Option<Instant> = None;
    while killed_at.is_none_or(|k| k.elapsed() < Duration::from_millis(1800)) && t0.elapsed() < Duration::from_secs(12)
    {
        seq += 1;
        let now = servod_ipc::clock::now_ns();
        tx.send_copy(command(seq, now, now + 50_000_000, [0.0, 0.15, 0.0, 0.0, 0.0, 0.0]))
            .unwrap();
        run.monitor.poll();
        if !killed && (run.monitor.speed() > 0.145 || t0.elapsed() > Duration::from_secs(10)) {
            // SAFETY: kill(2) on the relay's pid.
            unsafe { libc::kill(relay, libc::SIGKILL) };
            killed = true;
            killed_at = Some(Instant::now());
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let deadline = Instant::now() + Duration::from_secs(10);
    while run.cell.is_running(Role::Robot) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    let status = run.cell.signal(Role::Robot, libc::SIGTERM).expect("an exit status");
    let robot_log = run.cell.log(Role::Robot, 1);
    assert_eq!(status.code(), Some(4), "{status:?}\n{robot_log}");
    assert!(robot_log.contains("fault: relay_gone; stopping the arm"), "{robot_log}");
    let cycles = CycleLog::load(&log);
    let rows = &cycles.rows;
    let fastest = rows
        .iter()
        .map(|r| CycleLog::norm(r, CycleLog::SENT))
        .fold(0.0, f64::max);
    assert!(fastest > 0.14, "the arm was not moving when the relay died: {fastest}");
    // From the last cycle with a target: zero sent within the follower's stop bound, and the
    // measured end effector still after it.
    let last_moving = rows
        .iter()
        .rposition(|r| (0..6).any(|i| r[CycleLog::TARGET + i] != 0.0))
        .unwrap();
    let v0 = CycleLog::norm(&rows[last_moving], CycleLog::SENT);
    let rest = rows[last_moving..]
        .iter()
        .position(|r| CycleLog::norm(r, CycleLog::SENT) < 1e-9)
        .expect("never at rest");
    let bound = follower_stop_bound(v0, 0.5, 5.0);
    assert!(rest as f64 * 1e-3 <= bound, "{rest} ms, bound {bound} s");
    let last = rows.last().unwrap();
    let settled = &rows[(last_moving + rest).min(rows.len() - 1)];
    let drift = (0..3)
        .map(|i| (last[CycleLog::EE_POSITION + i] - settled[CycleLog::EE_POSITION + i]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(
        drift < 2e-3,
        "the end effector moved {drift} m after the bridge sent zero"
    );
    eprintln!(
        "relay killed at {v0:.3} m/s: zero sent after {rest} ms (bound {:.0} ms)",
        bound * 1e3
    );
}

#[test]
fn after_a_reflex_the_bridge_obeys_nothing_until_the_operator_acknowledges() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    // The cell runs the bridge with --recover.
    let mut run = bridge_cell(dir.path(), "reflex", false, &[], true);
    let (_node, svc) = command_service(&run);
    let tx = ports::publisher(&svc).unwrap();
    let mut sender = servod_tests::Sender::new(&tx);
    let ms = 1_000_000;
    // Turning the flange about its own axis at 1 rad/s drives joint 7 into its limit: the
    // robot's safety controller aborts the motion (a reflex; franka-sim's contacts are off,
    // so this is the reflex it can give).
    let waiting = "waiting for the operator's acknowledgement";
    let t0 = Instant::now();
    while !run.cell.log(Role::Robot, 1).contains(waiting) && t0.elapsed() < Duration::from_secs(15) {
        sender.send_for(100, &|s, now| {
            command(s, now, now + 50 * ms, [0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
        });
    }
    assert!(
        run.cell.log(Role::Robot, 1).contains(waiting),
        "{}",
        run.cell.log(Role::Robot, 1)
    );
    // The bridge's counters reach monitoring through its relay: the reflex, the waiting.
    let health = run.cell.services.health.clone();
    let (_exporter, metrics) = servod_tests::prometheus::exporter(dir.path(), &[(&run.cell.config, Some(&health))]);
    let labels = format!("cell=\"servod\",service=\"{health}\"");
    let scrape = |series: &str| {
        let t0 = Instant::now();
        loop {
            let text = servod_tests::prometheus::http_get(metrics, "/metrics")
                .map(|(_, t)| t)
                .unwrap_or_default();
            let v = servod_tests::prometheus::sample_value(&text, series);
            if v.is_some() || t0.elapsed() > Duration::from_secs(5) {
                return v;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    };
    assert_eq!(scrape(&format!("servod_driver_reflexes_total{{{labels}}}")), Some(1.0));
    assert_eq!(
        scrape(&format!(
            "servod_driver_state{{{labels},state=\"waiting_for_operator\"}}"
        )),
        Some(1.0)
    );
    std::thread::sleep(Duration::from_millis(300));
    let rotation = |m: &mut Monitor| {
        m.poll();
        m.camera_pose().expect("robot state").rotation
    };
    let before = rotation(&mut run.monitor);
    // Honest commands away from the limit: nothing moves before the acknowledgement.
    sender.send_for(2000, &|s, now| {
        command(s, now, now + 50 * ms, [0.0, 0.0, 0.0, 0.0, 0.0, -0.5])
    });
    let unacknowledged = before.angle_to(&rotation(&mut run.monitor));
    assert!(
        unacknowledged < 1e-3,
        "the arm turned {unacknowledged} rad before the acknowledgement"
    );
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(run.cell.pid(Role::Robot).unwrap() as i32, libc::SIGUSR1) };
    let t1 = Instant::now();
    while !run.cell.log(Role::Robot, 1).contains("error recovery done") && t1.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(20));
    }
    // Until it has turned 0.3 rad (0.6 s at full speed; franka-sim runs slower than real
    // time when the machine is busy), 6 s at most.
    sender.send_until(
        6000,
        &|s, now| command(s, now, now + 50 * ms, [0.0, 0.0, 0.0, 0.0, 0.0, -0.5]),
        || before.angle_to(&rotation(&mut run.monitor)) > 0.3,
    );
    let acknowledged = before.angle_to(&rotation(&mut run.monitor));
    let summary = bridge_summary(&mut run);
    let log = run.cell.log(Role::Robot, 1);
    assert!(
        acknowledged > 0.2,
        "the arm turned only {acknowledged} rad after the acknowledgement\n{log}"
    );
    assert_eq!(summary.reflex_count(), 1, "{summary:?}");
    let links = summary.link_error_count();
    assert_eq!(
        (summary.recoveries, summary.acknowledged),
        (1 + links, 1),
        "{summary:?}"
    );
    eprintln!(
        "reflex {:?}: {unacknowledged:.5} rad before the acknowledgement, {acknowledged:.3} rad after",
        summary.franka_errors
    );
}
