//! servod as a real process over real iceoryx2 shared memory: this test process publishes
//! frames and subscribes to the commands; servod runs as a child process.
//! Every test uses its own service names; every wait has a deadline.
//! This file: the process's life (rate, watchdog, signals, restart, reload).

mod live_support;

use live_support::*;
use servod::config::GainSection;

#[test]
fn commands_flow_at_the_configured_rate_with_increasing_seq() {
    let cell = Cell::new(500.0);
    let mut peer = Peer::new(&cell);
    let servod = cell.start_servod();
    let mut n = 0;
    let (first, _) = peer
        .wait_for(
            Duration::from_secs(10),
            |p| {
                n += 1;
                if n % 20 == 0 {
                    p.publish(20.0, 10.0)
                }
            },
            |c| c.status == status_code::OK || c.status == status_code::SATURATED,
        )
        .expect("servod answers frames");
    let status = peer.status(&cell);
    const PERIOD_NS: u64 = 2_000_000; // 500 Hz
    let t0 = Instant::now();
    let mut last = first;
    let mut seen = 0;
    while t0.elapsed() < Duration::from_secs(2) {
        if t0.elapsed().as_millis().is_multiple_of(10) {
            peer.publish(20.0, 10.0);
        }
        if let Some(c) = peer.latest() {
            assert!(c.seq > last.seq, "seq went from {} to {}", last.seq, c.seq);
            assert!(finite(&c));
            assert!(c.valid_until_ns > c.stamp_ns);
            // By servod's own clock, never more commands than grid slots between two of them
            // (each stamp lies within its slot: + 1).
            let slots = (c.stamp_ns - last.stamp_ns) / PERIOD_NS + 1;
            assert!(
                c.seq - last.seq <= slots,
                "{} commands in {slots} slots",
                c.seq - last.seq
            );
            last = c;
            seen += 1;
        }
        std::thread::sleep(Duration::from_micros(200));
    }
    let mut st = None;
    while let Ok(Some(s)) = status.receive() {
        st = Some(*s);
    }
    let st = st.expect("Status arrives");
    let (status_ok, err) = stop(servod, libc::SIGTERM);
    assert!(status_ok.success(), "{err}");
    // The grid identity of an absolute-deadline loop that skips and counts missed slots:
    // every slot since the first wake-up was either a cycle or a missed slot.
    let slots = st.uptime_ns / PERIOD_NS + 1;
    let accounted = st.cycles + st.missed_slots;
    eprintln!(
        "{} cycles + {} missed slots over {} slots of 2 ms; {seen} commands seen",
        st.cycles, st.missed_slots, slots
    );
    assert!(
        accounted.abs_diff(slots) <= 2,
        "{accounted} cycles + missed vs {slots} slots"
    );
    assert!(st.cycles > 500, "{st:?}");
}

#[test]
fn without_frames_the_screw_ramps_to_a_stale_zero_within_timeout_plus_stop_time() {
    let cell = Cell::new(1000.0);
    let mut peer = Peer::new(&cell);
    let servod = cell.start_servod();
    let moving = peer
        .wait_for(
            Duration::from_secs(10),
            |p| p.publish(30.0, -15.0),
            |c| c.status != status_code::STALE && c.screw.iter().any(|v| *v != 0.0),
        )
        .expect("servod moves on frames");
    assert!(finite(&moving.0));
    // Frames stop now.
    let (c, after) = peer
        .wait_for(
            Duration::from_secs(5),
            |_| {},
            |c| c.status == status_code::STALE && c.screw == [0.0; 6],
        )
        .expect("stale zero");
    let (status, err) = stop(servod, libc::SIGTERM);
    assert!(status.success(), "{err}");
    eprintln!("stale zero {after:?} after the last frame (timeout 100 ms + stop 200 ms)");
    // The claim: a stale zero exactly timeout + stop time (300 ms) after the last frame's
    // stamp, which precedes this clock's start by microseconds (10 ms allowed), and at most
    // one 1 ms cycle later; stated margin for scheduling on a loaded 2-core VM: 100 ms.
    assert!(after >= Duration::from_millis(300 - 10), "stopped too early: {after:?}");
    assert!(after <= Duration::from_millis(300 + 1 + 100), "too slow: {after:?}");
    assert_eq!(c.status, status_code::STALE);
}

#[test]
fn sigterm_sends_a_final_zero_command_marked_stopped_and_exits_zero() {
    let cell = Cell::new(1000.0);
    let mut peer = Peer::new(&cell);
    let servod = cell.start_servod();
    peer.wait_for(
        Duration::from_secs(10),
        |p| p.publish(30.0, 0.0),
        |c| c.status == status_code::OK || c.status == status_code::SATURATED,
    )
    .expect("running");
    let pid = servod.id() as i32;
    unsafe { libc::kill(pid, libc::SIGTERM) };
    let (last, _) = peer
        .wait_for(Duration::from_secs(5), |_| {}, |c| c.status == status_code::STOPPED)
        .expect("a stopped command");
    assert_eq!(last.screw, [0.0; 6]);
    let (status, err) = stop(servod, 0);
    assert!(status.success(), "{err}");
    assert!(err.contains("servod summary"), "{err}");
}

#[test]
fn after_kill_9_a_restarted_servod_serves_again_without_manual_cleanup() {
    let cell = Cell::new(1000.0);
    let mut peer = Peer::new(&cell);
    let mut servod = cell.start_servod();
    let (before, _) = peer
        .wait_for(Duration::from_secs(10), |p| p.publish(10.0, 0.0), |c| c.seq > 300)
        .expect("running");
    servod.signal(libc::SIGKILL);
    servod.wait_within(Duration::from_secs(10)); // reaped: its lock is gone
    let status = peer.status(&cell);
    let servod = cell.start_servod();
    let new_pid = u64::from(servod.id());
    // Evidence from the new instance only: its seq starts again at 1 (below the killed
    // instance's), it controls (not stale), and its Status carries its own pid.
    let (c, _) = peer
        .wait_for(
            Duration::from_secs(10),
            |p| p.publish(10.0, 0.0),
            |c| c.seq < before.seq && c.status != status_code::STALE,
        )
        .expect("the new servod serves the same services");
    assert!(finite(&c));
    let t0 = Instant::now();
    let mut from_new = false;
    while !from_new && t0.elapsed() < Duration::from_secs(5) {
        while let Ok(Some(s)) = status.receive() {
            from_new |= s.pid == new_pid && s.frames_used > 0;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(from_new, "no Status from the restarted servod (pid {new_pid})");
    let (status, err) = stop(servod, libc::SIGINT);
    assert!(status.success(), "{err}");
}

#[test]
fn a_bad_config_is_refused_before_anything_starts() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bad.ron");
    let mut cfg = example();
    cfg.run.rate_hz = -3.0;
    std::fs::write(&p, cfg.to_ron()).unwrap();
    let out = servod_testkit::output_within(
        Command::new(env!("CARGO_BIN_EXE_servod")).args(["run", "--config", p.to_str().unwrap()]),
        std::time::Duration::from_secs(120),
    );
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("run.rate_hz"));
}

#[test]
fn sighup_reloads_gains_refuses_a_bad_file_and_sigusr1_prints_a_summary() {
    let cell = Cell::new(1000.0);
    let mut peer = Peer::new(&cell);
    let servod = cell.start_servod();
    let (before, _) = peer
        .wait_for(
            Duration::from_secs(10),
            |p| p.publish(4.0, 2.0),
            |c| c.status == status_code::OK,
        )
        .expect("running unsaturated");
    // Halve the gain: the same frame gives half the screw.
    let mut cfg = ConfigFile::from_ron(&std::fs::read_to_string(cell.config()).unwrap(), &cell.config()).unwrap();
    assert_eq!(cfg.law.gain, GainSection::Constant(0.1));
    cfg.law.gain = GainSection::Constant(0.05);
    std::fs::write(cell.config(), cfg.to_ron()).unwrap();
    unsafe { libc::kill(servod.id() as i32, libc::SIGHUP) };
    let ratio = |c: &VelocityCommand| c.screw[0] / before.screw[0];
    let (after, _) = peer
        .wait_for(
            Duration::from_secs(5),
            |p| p.publish(4.0, 2.0),
            |c| (ratio(c) - 0.5).abs() < 1e-9,
        )
        .expect("the new gain is in force");
    assert_eq!(after.status, status_code::OK);
    // A broken file is refused and the running configuration kept.
    std::fs::write(cell.config(), "( this is not a config").unwrap();
    unsafe { libc::kill(servod.id() as i32, libc::SIGHUP) };
    let (kept, _) = peer
        .wait_for(
            Duration::from_secs(5),
            |p| p.publish(4.0, 2.0),
            |c| c.status == status_code::OK && c.seq > after.seq + 300,
        )
        .unwrap();
    assert!((ratio(&kept) - 0.5).abs() < 1e-9, "{kept:?} vs {before:?}");
    unsafe { libc::kill(servod.id() as i32, libc::SIGUSR1) };
    peer.wait_for(Duration::from_millis(300), |p| p.publish(4.0, 2.0), |_| false);
    let (status, err) = stop(servod, libc::SIGTERM);
    assert!(status.success(), "{err}");
    assert!(err.contains("reload accepted"), "{err}");
    assert!(err.contains("reload refused"), "{err}");
    assert_eq!(
        err.matches("servod summary").count(),
        2,
        "one on SIGUSR1, one at exit:\n{err}"
    );
}
