//! Who may drive the robot, tried as an attacker of the same user would, over real
//! processes and real shared memory: a second publisher on servod's command or frame
//! service, a service pre-made to admit two publishers, and forged commands sent straight to
//! the robot. The attacker here uses plain iceoryx2, not servod's helpers.

use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use ipc_types::{robot_body, screw_frame, FeatureFrame, RobotState, VelocityCommand};
use servod_cell::cell::{Cell, Role};
use servod_cell::monitor::Monitor;
use servod_ipc::ports;
use servod_sim::scenario::Scenario;

static N: AtomicU32 = AtomicU32::new(0);

fn cell(dir: &std::path::Path) -> (Cell, Monitor) {
    let prefix = format!("bus-trust/{}/{}", std::process::id(), N.fetch_add(1, Ordering::SeqCst));
    let scenario = Scenario::default_demo();
    let cell = Cell::new(&scenario, dir, &prefix).unwrap();
    let monitor = Monitor::new(&cell.services, scenario.target.len()).unwrap();
    (cell, monitor)
}

fn until(m: &mut Monitor, limit: Duration, pred: impl FnMut(&Monitor) -> bool) -> bool {
    m.wait_until(limit, pred).is_some()
}

/// What an attacker would write: the service with iceoryx2's defaults, then a publisher.
fn rogue_publisher<T: std::fmt::Debug + ZeroCopySend + 'static>(node: &Node<ipc::Service>, name: &str) -> bool {
    let Ok(service) = node
        .service_builder(&ServiceName::new(name).unwrap())
        .publish_subscribe::<T>()
        .open_or_create()
    else {
        return false;
    };
    service.publisher_builder().create().is_ok()
}

fn attacker() -> Node<ipc::Service> {
    NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .unwrap()
}

#[test]
fn nobody_else_can_publish_on_servods_command_service() {
    let dir = tempfile::tempdir().unwrap();
    let (mut cell, mut m) = cell(dir.path());
    cell.start(Role::Servod).unwrap();
    assert!(
        until(&mut m, Duration::from_secs(10), |m| m.last_status.is_some()),
        "servod never reported: {}",
        cell.log(Role::Servod, 1)
    );
    let node = attacker();
    assert!(
        !rogue_publisher::<VelocityCommand>(&node, &cell.services.commands),
        "a second command publisher was admitted"
    );
    // servod's own helper says why.
    let svc =
        ports::latest_value_service::<VelocityCommand>(&node, &cell.services.commands, Duration::from_secs(1)).unwrap();
    let e = ports::publisher(&svc).unwrap_err();
    assert!(matches!(e, ports::IpcError::PublisherTaken { .. }), "{e}");
    // And servod reports one publisher on its command service.
    assert!(until(&mut m, Duration::from_secs(5), |m| m
        .last_status
        .is_some_and(|s| s.command_publishers == 1)));
}

#[test]
fn a_second_tracker_is_refused_while_the_first_lives_and_admitted_after_it_is_killed() {
    let dir = tempfile::tempdir().unwrap();
    let (mut cell, mut m) = cell(dir.path());
    cell.start(Role::Robot).unwrap();
    cell.start(Role::Tracker).unwrap();
    cell.start(Role::Servod).unwrap();
    assert!(
        until(&mut m, Duration::from_secs(10), |m| m
            .last_status
            .is_some_and(|s| s.frame_publishers == 1 && s.frames_used > 0)),
        "no frames used: {}",
        cell.log(Role::Servod, 1)
    );
    let node = attacker();
    assert!(
        !rogue_publisher::<FeatureFrame>(&node, &cell.services.frames),
        "a second frame publisher was admitted while the tracker lives"
    );
    // kill -9 the tracker (reaped by signal()): its place is freed by dead-node cleanup.
    cell.signal(Role::Tracker, libc::SIGKILL);
    let svc =
        ports::latest_value_service::<FeatureFrame>(&node, &cell.services.frames, Duration::from_secs(1)).unwrap();
    let publisher = ports::publisher(&svc);
    assert!(
        publisher.is_ok(),
        "a tracker restarted after kill -9 must get in: {:?}",
        publisher.err()
    );
}

#[test]
fn servod_refuses_a_command_service_made_to_admit_two_publishers() {
    let dir = tempfile::tempdir().unwrap();
    let (mut cell, _m) = cell(dir.path());
    let node = attacker();
    let _squatted = node
        .service_builder(&ServiceName::new(&cell.services.commands).unwrap())
        .publish_subscribe::<VelocityCommand>()
        .subscriber_max_buffer_size(1)
        .history_size(0)
        .enable_safe_overflow(true)
        .max_publishers(2)
        .create()
        .unwrap();
    cell.start(Role::Servod).unwrap();
    let t0 = Instant::now();
    while cell.is_running(Role::Servod) && t0.elapsed() < Duration::from_secs(15) {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(
        !cell.is_running(Role::Servod),
        "servod started on a service anyone can publish on"
    );
    let log = cell.log(Role::Servod, 1);
    assert!(log.contains("allows 2 publishers"), "{log}");
}

/// A forged command straight to mock-robot (the attacker is the only publisher: no servod).
fn command(seq: u64, stamp_ns: u64, valid_until_ns: u64, screw: [f64; 6]) -> VelocityCommand {
    servod_tests::forged_command(seq, stamp_ns, valid_until_ns, screw, screw_frame::CAMERA)
}

fn moved(a: &RobotState, b: &RobotState) -> f64 {
    (0..3)
        .map(|i| (a.position[i] - b.position[i]).abs())
        .fold(0.0, f64::max)
}

/// A refusal ends mock-robot's motion, as the Franka bridge's does: after each refused
/// command (a NaN) the arm brakes to rest before it obeys a valid one, even one sent while
/// it still brakes; and an over-limit screw is refused, not scaled. Judged on the robot's
/// own per-cycle log (which command each cycle obeyed, and the arm's twist), not on times.
#[test]
fn a_refused_command_ends_mock_robots_motion_and_an_over_limit_one_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (mut cell, mut m) = cell(dir.path());
    let robot_log = dir.path().join("robot.csv");
    cell.extra[Role::Robot as usize].extend(["--log".to_string(), robot_log.display().to_string()]);
    cell.start(Role::Robot).unwrap();
    assert!(until(&mut m, Duration::from_secs(10), |m| m.last_state.is_some()));
    let node = attacker();
    let svc =
        ports::latest_value_service::<VelocityCommand>(&node, &cell.services.commands, Duration::from_secs(3)).unwrap();
    let tx = ports::publisher(&svc).unwrap();
    let speed = |s: &RobotState| s.twist[..3].iter().map(|v| v * v).sum::<f64>().sqrt();
    let v = [0.05, 0.0, 0.0, 0.0, 0.0, 0.0];
    // In lock-step with the arm's states, so that every NaN reaches it (the service keeps
    // only the newest command): a valid command until the arm nears 0.05 m/s under it, a
    // NaN until the arm no longer obeys, then at once the next valid one. Braking from
    // 0.045 m/s at 1 m/s² takes 45 ms: the next command arrives while the arm still moves.
    let (rounds, patience) = (8, Duration::from_secs(20));
    let (mut seq, mut valid_seqs, mut sent_while_moving) = (0u64, Vec::new(), 0);
    for _ in 0..rounds {
        seq += 1;
        let go = seq;
        let now = servod_ipc::clock::now_ns();
        tx.send_copy(command(go, now, now + 150_000_000, v)).unwrap();
        valid_seqs.push(go);
        assert!(
            until(&mut m, patience, |m| m
                .last_state
                .is_some_and(|s| s.last_command_seq == go && speed(&s) > 0.045)),
            "command {go} did not move the arm"
        );
        seq += 1;
        let now = servod_ipc::clock::now_ns();
        tx.send_copy(command(
            seq,
            now,
            now + 150_000_000,
            [f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0],
        ))
        .unwrap();
        let sent = servod_ipc::clock::now_ns();
        assert!(
            until(&mut m, patience, |m| m
                .last_state
                .is_some_and(|s| s.stamp_ns > sent && s.last_command_seq == 0)),
            "the NaN after command {go} was not refused"
        );
        sent_while_moving += usize::from(m.last_state.is_some_and(|s| speed(&s) > 0.0));
    }
    assert!(sent_while_moving > 0, "the arm was never seen braking");
    // Over the arm's 0.5 m/s as a norm, though within it on each axis (the bridge's
    // contract): refused, the arm stays at rest.
    assert!(
        until(&mut m, patience, |m| m.last_state.is_some_and(|s| speed(&s) == 0.0)),
        "the arm did not come to rest"
    );
    let rest = m.last_state.unwrap();
    // Each sent only once the arm has cycled since the one before, so each reaches it.
    let over_limit_sent = 100;
    for _ in 0..over_limit_sent {
        seq += 1;
        let now = servod_ipc::clock::now_ns();
        tx.send_copy(command(seq, now, now + 50_000_000, [0.4, -0.4, 0.0, 0.0, 0.0, 0.0]))
            .unwrap();
        // A cycle stamped after this took it (each cycle reads its clock, then takes).
        let sent = servod_ipc::clock::now_ns();
        assert!(until(&mut m, patience, |m| m
            .last_state
            .is_some_and(|s| s.stamp_ns > sent)));
    }
    assert_eq!(
        moved(&rest, &m.last_state.unwrap()),
        0.0,
        "an over-limit command moved the arm"
    );
    cell.signal(Role::Robot, libc::SIGTERM);
    let log = cell.log(Role::Robot, 1);
    assert_eq!(
        servod_tests::mock_robot_refusals(&log, "over_limit"),
        over_limit_sent,
        "{log}"
    );
    // Every NaN reached the arm and was refused.
    assert_eq!(
        servod_tests::mock_robot_refusals(&log, "non_finite"),
        rounds as u64,
        "{log}"
    );
    // Between the last cycle that obeyed one valid command and the first that obeyed the
    // next, the arm came to rest.
    let rows: Vec<(u64, bool)> = csv::Reader::from_path(&robot_log)
        .unwrap()
        .records()
        .map(|r| {
            let r = r.unwrap();
            let at_rest = (16..22).all(|i| r[i].parse::<f64>().unwrap() == 0.0);
            (r[15].parse().unwrap(), at_rest)
        })
        .collect();
    for pair in valid_seqs.windows(2) {
        let last = rows.iter().rposition(|r| r.0 == pair[0]).unwrap();
        let first = rows.iter().position(|r| r.0 == pair[1]).unwrap();
        assert!(
            rows[last..first].iter().any(|r| r.1),
            "command {} was obeyed {} cycles after command {}, without a rest between",
            pair[1],
            first - last,
            pair[0]
        );
    }
}

/// One arm per servod. A second mock-robot on the same commands refuses to start (exit 2,
/// saying why) without disturbing the first; a subscriber that does not check (plain
/// iceoryx2) makes servod stop its commands (status `second_driver`): the arm comes to rest
/// and stays there, the stranger gone or not, until a reload finds one driver again.
#[test]
fn a_second_driver_is_refused_and_one_that_slips_in_stops_servod_until_a_reload() {
    let dir = tempfile::tempdir().unwrap();
    let (mut cell, mut m) = cell(dir.path());
    for role in [Role::Robot, Role::Tracker, Role::Servod] {
        cell.start(role).unwrap();
    }
    assert!(
        until(&mut m, Duration::from_secs(30), |m| m.speed() > 0.01),
        "never moved"
    );
    let second = servod_cell::cell::role_command("mock-robot")
        .args(["--commands", &cell.services.commands, "--state"])
        .arg(format!("{}-second", cell.services.state))
        .args(["--duration-s", "20"])
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&second.stderr);
    assert_eq!(second.status.code(), Some(2), "{said}");
    assert!(said.contains("another subscriber"), "{said}");
    m.poll();
    let st = m.last_status.unwrap();
    assert_eq!(st.status_counts[ipc_types::status_code::SECOND_DRIVER as usize], 0);
    assert_eq!(st.command_subscribers, 1);
    // A stranger that joins without asking.
    let node = attacker();
    let svc = node
        .service_builder(&ServiceName::new(&cell.services.commands).unwrap())
        .publish_subscribe::<VelocityCommand>()
        .open()
        .unwrap();
    let stranger = svc.subscriber_builder().create().unwrap();
    assert!(
        until(&mut m, Duration::from_secs(10), |m| m
            .last_status
            .is_some_and(|s| s.last_status == ipc_types::status_code::SECOND_DRIVER)),
        "servod went on commanding beside a second driver"
    );
    assert!(
        until(&mut m, Duration::from_secs(5), |m| m.speed() == 0.0),
        "the arm never came to rest"
    );
    drop(stranger);
    // Latched: at rest for a second after the stranger left, and still saying why.
    let rest = m.last_state.unwrap();
    let t = Instant::now();
    while t.elapsed() < Duration::from_secs(1) {
        m.poll();
        std::thread::sleep(Duration::from_millis(10));
    }
    assert_eq!(moved(&rest, &m.last_state.unwrap()), 0.0, "moved before anyone acted");
    assert!(until(&mut m, Duration::from_secs(5), |m| m.last_status.is_some_and(
        |s| s.command_subscribers == 1 && s.last_status == ipc_types::status_code::SECOND_DRIVER
    )));
    // A person reloads: servod commands again.
    // SAFETY: plain kill(2) on our own child's pid.
    unsafe { libc::kill(cell.pid(Role::Servod).unwrap() as i32, libc::SIGHUP) };
    assert!(
        until(&mut m, Duration::from_secs(10), |m| m.speed() > 0.001),
        "no motion after the reload: {}",
        cell.log(Role::Servod, 1)
    );
}

#[test]
fn mock_robot_obeys_no_forged_expired_or_non_finite_command() {
    let dir = tempfile::tempdir().unwrap();
    let (mut cell, mut m) = cell(dir.path());
    cell.start(Role::Robot).unwrap();
    assert!(until(&mut m, Duration::from_secs(10), |m| m.last_state.is_some()));
    let start = m.last_state.unwrap();
    let node = attacker();
    let svc =
        ports::latest_value_service::<VelocityCommand>(&node, &cell.services.commands, Duration::from_secs(3)).unwrap();
    let tx = ports::publisher(&svc).unwrap();
    let mut sender = servod_tests::Sender::new(&tx);
    let mut send_for = |ms: u64, make: &dyn Fn(u64, u64) -> VelocityCommand| sender.send_for(ms, make);
    let fast = [0.2, 0.0, 0.0, 0.0, 0.0, 0.0];
    // Stamp and valid_until at u64::MAX (the finding: 4.5 s of motion after the sender left).
    send_for(300, &|s, _| command(s, u64::MAX, u64::MAX, fast));
    // Valid until far ahead (1 h).
    send_for(300, &|s, now| command(s, now, now + 3_600_000_000_000, fast));
    // NaN and infinite screws with a good stamp.
    send_for(300, &|s, now| {
        command(s, now, now + 50_000_000, [f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0])
    });
    send_for(300, &|s, now| {
        command(s, now, now + 50_000_000, [0.0, 0.0, 0.0, 0.0, f64::INFINITY, 0.0])
    });
    // Already expired.
    send_for(300, &|s, now| command(s, now - 10_000_000, now - 5_000_000, fast));
    m.poll();
    let after = m.last_state.unwrap();
    assert!(after.seq > start.seq + 500, "the robot stopped publishing its state");
    assert!(
        after.position.iter().chain(&after.orientation).all(|v| v.is_finite()),
        "{after:?}"
    );
    assert_eq!(moved(&start, &after), 0.0, "the robot moved on a forged command");
    assert_eq!(after.last_command_seq, 0, "a forged command was obeyed");
    // The same sender with an honest command does move it: the check above can fail.
    send_for(300, &|s, now| {
        command(s, now, now + 50_000_000, [0.05, 0.0, 0.0, 0.0, 0.0, 0.0])
    });
    m.poll();
    let honest = m.last_state.unwrap();
    assert!(
        moved(&after, &honest) > 0.005,
        "an honest command did not move the robot"
    );
    cell.signal(Role::Robot, libc::SIGTERM);
    let log = cell.log(Role::Robot, 1);
    for reason in [
        "from_the_future=",
        "valid_until_too_far_ahead=",
        "non_finite=",
        "expired=",
    ] {
        let n: u64 = log
            .split(reason)
            .nth(1)
            .and_then(|r| r.split_whitespace().next())
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("{reason} missing in {log}"));
        assert!(n > 50, "{reason}{n} in {log}");
    }
}

/// A stranger who got the command service's one publisher place while servod was down and
/// sent seq = u64::MAX cannot lock a restarted servod out: the restarted servod is a new
/// publisher, judged without the stranger's seq, and the stranger is never obeyed again.
#[test]
fn a_strangers_seq_of_u64_max_does_not_lock_out_a_restarted_servod_at_mock_robot() {
    let dir = tempfile::tempdir().unwrap();
    let (mut cell, mut m) = cell(dir.path());
    cell.start(Role::Robot).unwrap();
    assert!(until(&mut m, Duration::from_secs(10), |m| m.last_state.is_some()));
    let node = attacker();
    let svc =
        ports::latest_value_service::<VelocityCommand>(&node, &cell.services.commands, Duration::from_secs(3)).unwrap();
    let slow = [0.02, 0.0, 0.0, 0.0, 0.0, 0.0];
    {
        let stranger = ports::publisher(&svc).unwrap();
        let now = servod_ipc::clock::now_ns();
        stranger
            .send_copy(command(u64::MAX, now, now + 150_000_000, slow))
            .unwrap();
        let obeyed = until(&mut m, Duration::from_millis(140), |m| {
            m.last_state.is_some_and(|st| st.last_command_seq == u64::MAX)
        });
        assert!(
            obeyed,
            "the stranger was not obeyed at all: the test would prove nothing"
        );
    }
    // The stranger is gone; a servod (re)starts from seq 1.
    let restarted = ports::publisher(&svc).unwrap();
    let mut sender = servod_tests::Sender::new(&restarted);
    let before = {
        m.poll();
        m.last_state.unwrap()
    };
    sender.send_for(500, &|s, now| command(s, now, now + 50_000_000, slow));
    m.poll();
    let after = m.last_state.unwrap();
    assert!(
        after.last_command_seq > 0 && after.last_command_seq < 1000,
        "the restarted servod's seq {} is not the one obeyed",
        after.last_command_seq
    );
    assert!(
        moved(&before, &after) > 0.005,
        "the restarted servod did not move the robot"
    );
}

/// The robot-state service as servod reads it: servod checks every state with its own rules
/// and refuses the bad ones for its frame-age compensation, each for its reason, while its
/// commands stay finite and within its limits. The test plays the robot (a still camera at
/// the scenario's start, which mock-tracker renders), mixing in bad states.
#[test]
fn servod_refuses_bad_robot_states_each_for_its_reason_and_its_commands_stay_within_its_limits() {
    use ipc_types::robot_reject;
    let dir = tempfile::tempdir().unwrap();
    let (mut cell, mut m) = cell(dir.path());
    cell.start(Role::Servod).unwrap();
    let node = attacker();
    let state_service =
        ports::latest_value_service::<RobotState>(&node, &cell.services.state, Duration::from_secs(5)).unwrap();
    let states = ports::publisher(&state_service).unwrap();
    let commands = ports::latest_subscriber(
        &ports::latest_value_service::<VelocityCommand>(&node, &cell.services.commands, Duration::from_secs(5))
            .unwrap(),
    )
    .unwrap();
    cell.start(Role::Tracker).unwrap();
    let pose = Scenario::default_demo().initial.pose();
    let (t, q) = (pose.translation.vector, pose.rotation);
    let honest = |seq: u64| RobotState {
        seq,
        stamp_ns: servod_ipc::clock::now_ns(),
        position: [t.x, t.y, t.z],
        orientation: [q.i, q.j, q.k, q.w],
        twist: [0.0; 6],
        last_command_seq: 0,
        camera_in_flange_rotation: [0.0, 0.0, 0.0, 1.0],
        body: robot_body::CAMERA,
        ..RobotState::default()
    };
    let (mut seq, mut sent, mut worst) = (0u64, 0u64, 0.0f64);
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(6) {
        seq += 1;
        let mut s = honest(seq);
        match seq % 10 {
            1 => s.position[0] = f64::NAN,
            2 => s.stamp_ns += 1_000_000_000, // a second in the future
            3 => s.orientation = [0.5, 0.5, 0.5, 0.6],
            4 => s.twist[2] = 50.0,
            5 => s.position[2] += 0.5,        // half a metre in 2 ms: a jump
            6 => s.body = robot_body::FLANGE, // a flange, and servod has no hand-eye
            7 => s.body = robot_body::UNSTATED,
            _ => {}
        }
        states.send_copy(s).unwrap();
        while let Ok(Some(c)) = commands.receive() {
            sent += 1;
            assert!(c.screw.iter().all(|v| v.is_finite()), "{c:?}");
            worst = worst.max(c.screw[..3].iter().fold(0.0, |a, v| a.max(v.abs())));
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    assert!(until(&mut m, Duration::from_secs(3), |m| m
        .last_status
        .is_some_and(|s| s.stamp_ns > 0 && s.frames_used > 20)));
    let st = m.last_status.unwrap();
    let count = |name: &str| st.robot_rejects[robot_reject::NAMES.iter().position(|n| *n == name).unwrap()];
    for name in [
        "non_finite",
        "from_the_future",
        "not_unit",
        "too_fast",
        "jump",
        "wrong_body",
    ] {
        assert!(count(name) > 50, "{name}: {:?}", st.robot_rejects);
    }
    assert!(st.robot_states_used > 500, "{}", st.robot_states_used);
    assert_eq!(count("second_publisher"), 0);
    // The demo's limits are 0.25 m/s per axis.
    assert!(
        sent > 1000 && worst <= 0.25 + 1e-12,
        "{sent} commands, largest |v| {worst}"
    );
}

/// A robot-state service servod cannot join (here pre-made by a stranger with another
/// payload type) costs the measured compensation only: servod warns, runs, and brings frames
/// to now with its commanded screws.
#[test]
fn a_robot_state_service_servod_cannot_join_leaves_it_running_on_its_commands() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = format!("bus-trust/{}/{}", std::process::id(), N.fetch_add(1, Ordering::SeqCst));
    let mut cell = Cell::new(&Scenario::default_demo(), dir.path(), &prefix).unwrap();
    let node = attacker();
    let _wrong = node
        .service_builder(&ServiceName::new(&cell.services.state).unwrap())
        .publish_subscribe::<FeatureFrame>()
        .create()
        .unwrap();
    cell.start(Role::Servod).unwrap();
    let status = ports::latest_subscriber(
        &ports::latest_value_service::<ipc_types::Status>(&node, &cell.services.status, Duration::from_secs(5))
            .unwrap(),
    )
    .unwrap();
    let start = Instant::now();
    let mut last = None;
    while last.is_none() && start.elapsed() < Duration::from_secs(10) {
        while let Ok(Some(s)) = status.receive() {
            last = Some(*s);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let st = last.unwrap_or_else(|| panic!("servod never reported: {}", cell.log(Role::Servod, 1)));
    let log = cell.log(Role::Servod, 1);
    assert!(log.contains("warning: no robot state"), "{log}");
    assert_eq!(st.robot_states_used, 0);
    assert!(st.cycles > 0);
}
