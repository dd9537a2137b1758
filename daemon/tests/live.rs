//! servod as a real process over real iceoryx2 shared memory: this test process publishes
//! frames and subscribes to the commands; servod runs as a child process.
//! Every test uses its own service names; every wait has a deadline.

use std::path::Path;
use std::process::{Command, Stdio};

use servod::config::{ConfigFile, GainSection, ServicesSection, Trigger};
use servod_testkit::Guard;

/// deploy/servod.ron as a typed file the tests change.
fn example() -> ConfigFile {
    ConfigFile::from_ron(include_str!("../../deploy/servod.ron"), Path::new("servod.ron")).unwrap()
}
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use ipc_types::{status_code, FeatureFrame, Status, VelocityCommand};

static COUNTER: AtomicU32 = AtomicU32::new(0);

const DESIRED: [(f64, f64); 4] = [(250.0, 170.0), (390.0, 170.0), (390.0, 310.0), (250.0, 310.0)];

struct Cell {
    dir: tempfile::TempDir,
    frames: String,
    commands: String,
    status: String,
}

impl Cell {
    fn new(rate_hz: f64) -> Self {
        Self::with(rate_hz, Trigger::Timer)
    }

    fn with(rate_hz: f64, trigger: Trigger) -> Self {
        Self::with_spin(rate_hz, trigger, 0.0, false)
    }

    /// With `run.spin_us` (frame trigger only) and `run.notify_commands`.
    fn with_spin(rate_hz: f64, trigger: Trigger, spin_us: f64, notify_commands: bool) -> Self {
        let n = COUNTER.fetch_add(1, Ordering::SeqCst);
        let prefix = format!("servod-test/{}/{n}", std::process::id());
        let cell = Cell {
            dir: tempfile::tempdir().unwrap(),
            frames: format!("{prefix}/frames"),
            commands: format!("{prefix}/command"),
            status: format!("{prefix}/status"),
        };
        let mut cfg = example();
        cfg.run.rate_hz = rate_hz;
        cfg.run.trigger = trigger;
        cfg.run.spin_us = spin_us;
        cfg.run.notify_commands = notify_commands;
        // The shipped file asks for a CPU idle-latency limit; only the test of it does here.
        cfg.run.cpu_dma_latency_us = None;
        // At 10 Hz one period is 100 ms: commands must stay valid for two.
        cfg.run.command_validity_ms = cfg.run.command_validity_ms.max(2000.0 / rate_hz);
        cfg.safety.frame_timeout_ms = cfg.safety.frame_timeout_ms.max(3000.0 / rate_hz);
        cfg.services = ServicesSection {
            frames: cell.frames.clone(),
            commands: cell.commands.clone(),
            status: cell.status.clone(),
            robot_state: format!("{}/robot-state", cell.frames),
        };
        // The loop's mechanics, with each frame's screw held as computed (the frame-age
        // compensation has its own tests).
        cfg.robot.compensation = servod::config::Compensation::Off;
        std::fs::write(cell.config(), cfg.to_ron()).unwrap();
        cell
    }

    fn config(&self) -> std::path::PathBuf {
        self.dir.path().join("servod.ron")
    }

    /// servod as a child that is killed if the test fails (the guard's drop).
    fn start_servod(&self) -> Guard {
        Guard::spawn(
            Command::new(env!("CARGO_BIN_EXE_servod"))
                .args(["run", "--config", self.config().to_str().unwrap()])
                .stdout(Stdio::null())
                .stderr(Stdio::piped()),
        )
    }
}

struct Peer {
    node: Node<ipc::Service>,
    frames: iceoryx2::port::publisher::Publisher<ipc::Service, FeatureFrame, ()>,
    commands: iceoryx2::port::subscriber::Subscriber<ipc::Service, VelocityCommand, ()>,
    seq: u64,
}

fn service<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
) -> iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()> {
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        match node
            .service_builder(&ServiceName::new(name).unwrap())
            .publish_subscribe::<T>()
            .subscriber_max_buffer_size(1)
            .history_size(0)
            .enable_safe_overflow(true)
            .max_publishers(1) // servod's services admit one publisher
            .open_or_create()
        {
            Ok(s) => return s,
            Err(e) if Instant::now() > deadline => panic!("{name}: {e:?}"),
            Err(_) => std::thread::sleep(Duration::from_millis(20)),
        }
    }
}

fn now_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

impl Peer {
    /// A subscriber to servod's Status (the newest one).
    fn status(&self, cell: &Cell) -> iceoryx2::port::subscriber::Subscriber<ipc::Service, Status, ()> {
        service::<Status>(&self.node, &cell.status)
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .unwrap()
    }

    fn new(cell: &Cell) -> Self {
        let node = NodeBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .unwrap();
        let frames = service::<FeatureFrame>(&node, &cell.frames)
            .publisher_builder()
            .create()
            .unwrap();
        let commands = service::<VelocityCommand>(&node, &cell.commands)
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .unwrap();
        Peer {
            node,
            frames,
            commands,
            seq: 0,
        }
    }

    /// Publishes the desired image shifted by (du, dv) pixels.
    fn publish(&mut self, du: f64, dv: f64) {
        self.seq += 1;
        let mut f = FeatureFrame {
            seq: self.seq,
            point_count: 4,
            valid_mask: 0b1111,
            ..FeatureFrame::default()
        };
        // A live camera's points differ from frame to frame (servod stops on a frozen
        // stream): 1e-12 px of jitter keeps the same image.
        let jitter = 1e-12 * (self.seq % 2) as f64;
        for (i, (u, v)) in DESIRED.iter().enumerate() {
            f.points[i] = [u + du + jitter, v + dv];
        }
        f.capture_stamp_ns = now_ns();
        f.publish_stamp_ns = f.capture_stamp_ns;
        self.frames.send_copy(f).unwrap();
    }

    fn latest(&self) -> Option<VelocityCommand> {
        let mut last = None;
        while let Ok(Some(s)) = self.commands.receive() {
            last = Some(*s);
        }
        last
    }

    /// Polls until `pred` holds for a received command, or the deadline.
    fn wait_for(
        &mut self,
        deadline: Duration,
        mut publish: impl FnMut(&mut Self),
        pred: impl Fn(&VelocityCommand) -> bool,
    ) -> Option<(VelocityCommand, Duration)> {
        let t0 = Instant::now();
        while t0.elapsed() < deadline {
            publish(self);
            if let Some(c) = self.latest() {
                if pred(&c) {
                    return Some((c, t0.elapsed()));
                }
            }
            std::thread::sleep(Duration::from_micros(500));
        }
        None
    }
}

/// Sends `sig` and waits (10 s at most) for servod to exit; its stderr.
fn stop(child: Guard, sig: i32) -> (std::process::ExitStatus, String) {
    child.signal(sig);
    let out = child.output_within(Duration::from_secs(10));
    (out.status, String::from_utf8_lossy(&out.stderr).into_owned())
}

fn finite(c: &VelocityCommand) -> bool {
    c.screw.iter().all(|v| v.is_finite())
}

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
    let _ = Path::new("");
}

#[test]
fn twelve_thousand_cycles_of_the_real_loop_make_no_heap_allocation() {
    for (trigger, spin_us) in [(Trigger::Timer, 0.0), (Trigger::Frame, 0.0), (Trigger::Frame, 100.0)] {
        no_heap_allocation_over_twelve_thousand_cycles(trigger, spin_us);
    }
}

/// The third mode also notifies `<commands>/sent` after every command (`run.notify_commands`):
/// a listener here must be woken for them, and the loop must still not allocate.
fn no_heap_allocation_over_twelve_thousand_cycles(trigger: Trigger, spin_us: f64) {
    let notify = spin_us > 0.0;
    let cell = Cell::with_spin(2000.0, trigger, spin_us, notify);
    let mut peer = Peer::new(&cell);
    let arrived = servod_ipc::ports::frame_notifier(&peer.node, &cell.frames, Duration::from_secs(5)).unwrap();
    let status = peer.status(&cell);
    let sent = servod_ipc::ports::event_service(
        &peer.node,
        &servod_ipc::ports::command_event_name(&cell.commands),
        Duration::from_secs(5),
    )
    .unwrap()
    .listener_builder()
    .create()
    .unwrap();
    let mut notified = 0u64;
    let servod = cell.start_servod();
    let t0 = Instant::now();
    let mut last: Option<Status> = None;
    let mut k = 0u64;
    while t0.elapsed() < Duration::from_secs(40) {
        k += 1;
        // Moving frames, with a corrupt one now and then so the rejection path runs too.
        let phase = (k as f64 * 0.01).sin();
        if k.is_multiple_of(50) {
            peer.publish(f64::NAN, 0.0);
        } else {
            peer.publish(25.0 * phase, 10.0 * phase);
        }
        let _ = arrived.notify();
        while let Ok(Some(s)) = status.receive() {
            last = Some(*s);
        }
        let _ = sent.try_wait(|_| notified += 1);
        if last.is_some_and(|s| s.cycles >= 12_000) {
            break;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let (st, err) = stop(servod, libc::SIGTERM);
    assert!(st.success(), "{err}");
    let s = last.expect("status arrives");
    eprintln!(
        "{trigger:?}, spin {spin_us} µs: {} cycles, {} frames used, {} rejected as invalid; loop-thread allocations: heap {}, pool {}",
        s.cycles,
        s.frames_used,
        s.status_counts[status_code::INVALID_FRAME as usize],
        s.rt_heap_allocations,
        s.rt_pool_allocations
    );
    assert!(s.cycles >= 12_000, "only {} cycles", s.cycles);
    // Notifications coalesce while nobody waits: at least one per 2 ms poll here.
    if notify {
        assert!(notified > 1000, "{notified} command notifications");
    } else {
        assert_eq!(notified, 0, "notified without run.notify_commands");
    }
    assert!(s.rt_flags & (1 << 3) != 0, "allocation accounting not active");
    assert!(s.frames_used > 1000 && s.status_counts[status_code::INVALID_FRAME as usize] > 0);
    assert_eq!(
        s.rt_heap_allocations, 0,
        "{trigger:?}: the loop allocated from the heap"
    );
    // iceoryx2's one Arc per loan, served by the pool: one per tick, and with the frame
    // trigger one more per frame answered at once.
    let extra = if trigger == Trigger::Frame { s.frames_seen } else { 0 };
    assert!(
        s.rt_pool_allocations >= s.cycles - 10 && s.rt_pool_allocations <= s.cycles + extra + 10,
        "{trigger:?}: {} pool allocations for {} cycles",
        s.rt_pool_allocations,
        s.cycles
    );
    if trigger == Trigger::Frame {
        // A spin window cut short by the tick leaves its frame to the tick: fewer at once.
        let at_once = if spin_us == 0.0 { 1000 } else { 500 };
        assert!(
            s.rt_pool_allocations > s.cycles + at_once,
            "no frame was answered at once"
        );
    }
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

/// For each frame (published every `gap`, announced on the frame event when `notify`), how
/// long after its publication the first command answering it was sent, by servod's stamp.
fn answer_delays(cell: &Cell, frames: usize, gap: Duration, notify: bool) -> Vec<Duration> {
    let mut peer = Peer::new(cell);
    let arrived = servod_ipc::ports::frame_notifier(&peer.node, &cell.frames, Duration::from_secs(5)).unwrap();
    let servod = cell.start_servod();
    // servod is up once it answers.
    peer.wait_for(Duration::from_secs(10), |p| p.publish(5.0, 0.0), |c| c.frame_seq > 0)
        .expect("servod answers");
    let mut delays = Vec::new();
    for k in 0..frames {
        // Off any phase relation with servod's ticks.
        std::thread::sleep(gap + Duration::from_micros(7_919 * (k as u64 % 11)));
        peer.publish(5.0 + 0.01 * k as f64, 0.0);
        let (seq, published) = (peer.seq, now_ns());
        if notify {
            arrived.notify().unwrap();
        }
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(1) {
            if let Some(c) = peer.latest() {
                if c.frame_seq == seq {
                    delays.push(Duration::from_nanos(c.stamp_ns.saturating_sub(published)));
                    break;
                }
            }
            std::thread::sleep(Duration::from_micros(200));
        }
    }
    let (status, err) = stop(servod, libc::SIGTERM);
    assert!(status.success(), "{err}");
    assert_eq!(delays.len(), frames, "some frames were never answered");
    delays.sort();
    delays
}

#[test]
fn with_the_frame_trigger_a_frame_is_answered_at_once_not_at_the_next_tick() {
    // At 10 Hz a tick comes every 100 ms: on the timer a frame waits 50 ms on average.
    let timer = answer_delays(&Cell::with(10.0, Trigger::Timer), 30, Duration::from_millis(20), true);
    let frame = answer_delays(&Cell::with(10.0, Trigger::Frame), 30, Duration::from_millis(20), true);
    // With a spin phase (frames every ~20 ms: it busy-waits 2 ms around each expected one).
    let spin = answer_delays(
        &Cell::with_spin(10.0, Trigger::Frame, 2000.0, false),
        30,
        Duration::from_millis(20),
        true,
    );
    eprintln!(
        "answer delay medians: timer {:?}, frame {:?}, frame + spin {:?}",
        timer[15], frame[15], spin[15]
    );
    assert!(spin[26] < Duration::from_millis(10), "frame + spin: {spin:?}");
    // Uniform over a 100 ms period, 30 frames: the median below 10 ms has a chance of ~1e-5.
    assert!(timer[15] > Duration::from_millis(10), "timer: {timer:?}");
    // The frame trigger: 27 of 30 answered within 10 ms (one process wake-up, not a period).
    assert!(frame[26] < Duration::from_millis(10), "frame: {frame:?}");
}

#[test]
fn with_the_frame_trigger_and_no_frames_the_watchdog_still_ramps_to_a_stale_zero() {
    let cell = Cell::with(1000.0, Trigger::Frame);
    let mut peer = Peer::new(&cell);
    let arrived = servod_ipc::ports::frame_notifier(&peer.node, &cell.frames, Duration::from_secs(5)).unwrap();
    let servod = cell.start_servod();
    peer.wait_for(
        Duration::from_secs(10),
        |p| {
            p.publish(30.0, -15.0);
            let _ = arrived.notify();
        },
        |c| c.status != status_code::STALE && c.screw.iter().any(|v| *v != 0.0),
    )
    .expect("servod moves on frames");
    // A notifier that announces nothing new: servod must not take it for a frame.
    let (c, after) = peer
        .wait_for(
            Duration::from_secs(5),
            |_| {
                let _ = arrived.notify();
            },
            |c| c.status == status_code::STALE && c.screw == [0.0; 6],
        )
        .expect("stale zero without frames");
    let (status, err) = stop(servod, libc::SIGTERM);
    assert!(status.success(), "{err}");
    assert!(
        after >= Duration::from_millis(290) && after <= Duration::from_millis(401),
        "{after:?}"
    );
    assert_eq!(c.status, status_code::STALE);
}

/// The aggregate PM QoS CPU latency limit now in force, µs (reading the device gives it).
fn cpu_dma_latency_now() -> Option<i32> {
    use std::io::Read;
    let mut b = [0u8; 4];
    std::fs::File::open("/dev/cpu_dma_latency")
        .ok()?
        .read_exact(&mut b)
        .ok()?;
    Some(i32::from_ne_bytes(b))
}

/// `run.cpu_dma_latency_us`: the kernel's limit is servod's value while servod runs, Status
/// says so, and the limit is gone when servod has exited (the request dies with its file).
#[test]
fn the_cpu_idle_latency_request_holds_while_servod_runs_and_ends_with_it() {
    const LIMIT: u32 = 321;
    let writable = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/cpu_dma_latency")
        .is_ok();
    let Some(before) = cpu_dma_latency_now().filter(|&v| writable && v > LIMIT as i32) else {
        eprintln!("skipped: /dev/cpu_dma_latency not writable here, or a lower limit is already held");
        return;
    };
    let cell = Cell::new(500.0);
    let mut cfg = ConfigFile::from_ron(&std::fs::read_to_string(cell.config()).unwrap(), &cell.config()).unwrap();
    cfg.run.cpu_dma_latency_us = Some(LIMIT);
    std::fs::write(cell.config(), cfg.to_ron()).unwrap();
    let peer = Peer::new(&cell);
    let status = peer.status(&cell);
    let servod = cell.start_servod();
    let t0 = Instant::now();
    let mut flags = None;
    while t0.elapsed() < Duration::from_secs(20) && flags.is_none() {
        if let Ok(Some(s)) = status.receive() {
            flags = Some(s.rt_flags);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let during = cpu_dma_latency_now();
    let (st, err) = stop(servod, libc::SIGTERM);
    assert!(st.success(), "{err}");
    let after = cpu_dma_latency_now();
    eprintln!("cpu_dma_latency: before {before} µs, while servod runs {during:?}, after {after:?}");
    let flags = flags.expect("a status arrives");
    assert!(
        flags & ipc_types::rt_flags::IDLE_LIMITED != 0,
        "Status does not report the request: {err}"
    );
    assert_eq!(during, Some(LIMIT as i32));
    assert!(
        after.is_some_and(|v| v > LIMIT as i32),
        "the request outlived servod: {after:?}"
    );
}
