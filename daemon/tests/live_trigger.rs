//! servod as a real process over real iceoryx2 shared memory: this test process publishes
//! frames and subscribes to the commands; servod runs as a child process.
//! Every test uses its own service names; every wait has a deadline.
//! This file: the loop's allocations, the frame trigger, the CPU idle-latency request.

mod live_support;

use live_support::*;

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
