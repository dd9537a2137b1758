//! `servod run`: the real-time loop of DESIGN.md ("One cycle of the loop") around the
//! [`Pipeline`], with its set-up, signals, reload and the non-real-time reporter thread.
//!
//! Threads: the loop runs on the thread that calls [`run`] and owns the frame subscriber and
//! the command publisher; the reporter thread owns the status publisher, prints, reloads
//! the configuration and drops what the loop hands back. They share only atomics.

pub mod metrics;
pub mod reporter;
pub mod rt;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicPtr, AtomicU8, Ordering};
use std::sync::Arc;
use std::time::Duration;

use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use ipc_types::{histogram, FeatureFrame, RobotState, VelocityCommand};

use crate::alloc;
use crate::config::{self, Config, ConfigError, Trigger};
use crate::cycle::frame::Frame;
use crate::cycle::pipeline::Pipeline;
use crate::cycle::wire;
use metrics::{Exchange, Interval, Snapshot};
use rt::{now_ns, sleep_until, wait_readable_until, RtState};
use servod_ipc::ports;

/// Why `servod run` could not start.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The configuration was refused.
    #[error("{0}")]
    Config(#[from] ConfigError),
    /// iceoryx2 set-up failed.
    #[error("{0}")]
    Ipc(#[from] ports::IpcError),
    /// The iceoryx2 root, or something in it, belongs to another user.
    #[error("{0}")]
    BusOwner(#[from] servod_ipc::bus::BusOwnerError),
    /// Signal handlers could not be installed.
    #[error("installing signal handlers: {0}")]
    Signals(std::io::Error),
    /// The reporter thread could not be started.
    #[error("starting the reporter thread: {0}")]
    Thread(std::io::Error),
}

/// Options of `servod run` beyond the configuration file.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The RON configuration (re-read on SIGHUP).
    pub config_path: PathBuf,
    /// Print a status line every second.
    pub verbose: bool,
    /// Stop by itself after this long (tests, benchmarks).
    pub duration: Option<Duration>,
    /// Write every interval's histograms to this HDR interval log (V2, deflate; tags
    /// `wakeup`, `compute`, `frame_age`, `publish_to_send`, `period`; values in ns).
    pub histogram_log: Option<PathBuf>,
}

/// Outcome of a SIGHUP reload, as reported by the loop.
const RELOAD_NONE: u8 = 0;
const RELOAD_ACCEPTED: u8 = 1;
const RELOAD_REFUSED: u8 = 2;

/// State shared by the loop and the reporter: atomics only.
struct Shared {
    stop: Arc<AtomicBool>,
    hangup: Arc<AtomicBool>,
    dump: Arc<AtomicBool>,
    exchange: Exchange,
    /// A validated configuration waiting to be applied by the loop.
    reload: AtomicPtr<Config>,
    /// Configurations the loop is done with, to be dropped by the reporter.
    retired: AtomicPtr<Config>,
    reload_result: AtomicU8,
    rt_flags: AtomicU8,
    loop_started: AtomicBool,
    loop_done: AtomicBool,
}

impl Shared {
    fn take_ptr(slot: &AtomicPtr<Config>) -> Option<Box<Config>> {
        let p = slot.swap(std::ptr::null_mut(), Ordering::AcqRel);
        // SAFETY: the slots only ever hold pointers from Box::into_raw, owned by the slot.
        (!p.is_null()).then(|| unsafe { Box::from_raw(p) })
    }

    fn put_ptr(slot: &AtomicPtr<Config>, cfg: Box<Config>) -> Option<Box<Config>> {
        let p = slot.swap(Box::into_raw(cfg), Ordering::AcqRel);
        // SAFETY: as above.
        (!p.is_null()).then(|| unsafe { Box::from_raw(p) })
    }
}

impl Drop for Shared {
    fn drop(&mut self) {
        drop(Self::take_ptr(&self.reload));
        drop(Self::take_ptr(&self.retired));
    }
}

/// Runs servod until SIGINT/SIGTERM (or `duration`): returns after the final zero command.
pub fn run(opts: &RunOptions) -> Result<(), RunError> {
    let cfg = config::load(&opts.config_path)?;
    set_log_level_from_env_or(LogLevel::Error);
    let (exchange, interval) = Exchange::new();
    let shared = Arc::new(Shared {
        stop: Arc::new(AtomicBool::new(false)),
        hangup: Arc::new(AtomicBool::new(false)),
        dump: Arc::new(AtomicBool::new(false)),
        exchange,
        reload: AtomicPtr::new(std::ptr::null_mut()),
        retired: AtomicPtr::new(std::ptr::null_mut()),
        reload_result: AtomicU8::new(RELOAD_NONE),
        rt_flags: AtomicU8::new(0),
        loop_started: AtomicBool::new(false),
        loop_done: AtomicBool::new(false),
    });
    use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM, SIGUSR1};
    for (sig, flag) in [
        (SIGINT, &shared.stop),
        (SIGTERM, &shared.stop),
        (SIGHUP, &shared.hangup),
        (SIGUSR1, &shared.dump),
    ] {
        signal_hook::flag::register(sig, Arc::clone(flag)).map_err(RunError::Signals)?;
    }
    servod_ipc::bus::check_no_foreign_entries(&servod_ipc::bus::root())?;
    let removed = ports::clean_up_dead_nodes();
    if removed > 0 {
        eprintln!("servod: removed the stale resources of {removed} dead iceoryx2 node(s)");
    }
    let reporter = {
        let (cfg, shared, opts) = (cfg.clone(), Arc::clone(&shared), opts.clone());
        std::thread::Builder::new()
            .name("servod-report".into())
            .spawn(move || reporter::run(&cfg, &shared, &opts))
            .map_err(RunError::Thread)?
    };
    let result = control_loop(&cfg, &shared, interval, opts.duration);
    shared.loop_done.store(true, Ordering::Release);
    let _ = reporter.join();
    result
}

/// Set-up, then the fixed-rate cycle; returns after sending the final `stopped` command.
fn control_loop(
    cfg: &Config,
    shared: &Shared,
    mut interval: Box<Interval>,
    duration: Option<Duration>,
) -> Result<(), RunError> {
    // Ports first, so that mlockall(MCL_FUTURE) also covers their mappings.
    let node = ports::node("servod")?;
    let patience = Duration::from_secs(3);
    let frames_service = ports::latest_value_service::<FeatureFrame>(&node, &cfg.services.frames, patience)?;
    let commands_service = ports::latest_value_service::<VelocityCommand>(&node, &cfg.services.commands, patience)?;
    let frames = ports::latest_subscriber(&frames_service)?;
    let commands = ports::publisher(&commands_service)?;
    // Robot state is optional: without it the frame-age compensation uses the commanded
    // screws (`robot.compensation`), so a service servod cannot join is a warning.
    let states = ports::latest_value_service::<RobotState>(&node, &cfg.services.robot_state, patience)
        .and_then(|service| ports::latest_subscriber(&service).map(|sub| (service, sub)))
        .map_err(|e| {
            eprintln!(
                "servod: warning: no robot state on {:?} ({e}); frames are brought to now with the commanded screws",
                cfg.services.robot_state
            )
        })
        .ok();
    let _ = frames.update_connections();
    let _ = commands.update_connections();
    if let Some((_, sub)) = &states {
        let _ = sub.update_connections();
    }

    let rt = real_time_setup(cfg);
    shared.rt_flags.store(rt.flags(), Ordering::Relaxed);

    let sent = if cfg.run.notify_commands {
        Some(ports::notifier(
            &node,
            &ports::command_event_name(&cfg.services.commands),
            patience,
        )?)
    } else {
        None
    };
    let mut cycle = Cycle {
        frames: &frames,
        states: states.as_ref().map(|(_, sub)| sub),
        commands: &commands,
        cfg,
        pipeline: Pipeline::new(cfg),
        frame: Frame::default(),
        seq: 0,
        sent,
    };
    // `run.trigger: Frame`: the event trackers notify after publishing a frame.
    let frame_event = match cfg.run.trigger {
        Trigger::Timer => None,
        Trigger::Frame => {
            let listener = ports::event_service(&node, &ports::frame_event_name(&cfg.services.frames), patience)?
                .listener_builder()
                .create()
                .map_err(|e| ports::IpcError::Iceoryx {
                    what: "creating the frame-event listener".into(),
                    detail: format!("{e:?}"),
                })?;
            // Waited on with ppoll: the listener's own timed wait ends up to a jiffy (4 ms
            // measured) late, too coarse for the 1 kHz deadline.
            // SAFETY: the descriptor stays open as long as the listener, which outlives the loop.
            let fd = unsafe { listener.file_descriptor().native_handle() };
            Some((listener, fd))
        }
    };
    let period = cfg.run.period_ns;
    let hand_off_every = (cfg.run.report_interval_ns / period).max(1);
    let (mut cycles, mut overruns, mut missed) = (0u64, 0u64, 0u64);
    let start = now_ns();
    let end = duration.map(|d| start + d.as_nanos() as u64);
    let mut next = start + period;
    let mut last_wake: Option<u64> = None;
    shared.loop_started.store(true, Ordering::Release);
    alloc::set_real_time_thread(true);

    let mut pace = FramePace::default();
    loop {
        // 0. Frame-triggered: until the deadline, answer each announced frame at once
        //    (with `spin_us`, busy-waiting around the frame's expected arrival).
        if let Some((listener, fd)) = &frame_event {
            // ppoll right up to the deadline: a frame is answered wherever it falls in the
            // period. (A 50 µs margin slept out with clock_nanosleep made frames in it wait
            // for the tick: publish → sent p99 was cyclictest's + 20–37 µs. ppoll's timeout
            // is as precise as clock_nanosleep's, provided nothing sleeps again on a deadline
            // already past: `sleep_until` returns at once there.)
            let wait_end = next;
            loop {
                let spin = pace.spin_window(cfg.run.spin_ns).filter(|&(from, _)| from < wait_end);
                let readable = wait_readable_until(*fd, spin.map_or(wait_end, |(from, _)| from));
                let arrived = if readable {
                    let mut woke = false;
                    let _ = listener.try_wait(|_| woke = true);
                    woke
                } else if let Some((_, to)) = spin {
                    pace.spun();
                    // Shared memory only: a new sample shows without a system call.
                    let to = to.min(wait_end);
                    while !frames.has_samples().unwrap_or(false) && now_ns() < to {
                        std::hint::spin_loop();
                    }
                    let _ = listener.try_wait(|_| {});
                    true
                } else {
                    break;
                };
                // A wake-up without a new frame (a stranger's notifier) sends nothing.
                if let Some(published) = arrived.then(|| cycle.drain()).flatten() {
                    let now = now_ns();
                    pace.published(published);
                    cycle.compute_and_send(now, Some(published), &mut interval);
                }
            }
        }

        // 1. Sleep to the absolute deadline; measure the wake-up latency; skip missed slots.
        sleep_until(next);
        let wake = now_ns();
        let late = wake.saturating_sub(next);
        interval.record(histogram::WAKEUP_LATENCY, late);
        if let Some(prev) = last_wake {
            interval.record(histogram::PERIOD, wake - prev);
        }
        if interval.cycles == 0 {
            interval.span_ns.0 = wake;
        }
        last_wake = Some(wake);
        if late >= period {
            let skipped = late / period;
            overruns += 1;
            interval.overruns += 1;
            missed += skipped;
            next += skipped * period;
        }

        // 2–5. Frames, law, safety, send (the watchdog runs on every tick).
        let fresh = cycle.drain();
        if let Some(published) = fresh {
            pace.published(published);
        }
        let cmd = cycle.compute_and_send(wake, fresh, &mut interval);
        cycles += 1;
        interval.cycles += 1;
        interval.span_ns.1 = wake;

        // A reloaded configuration prepared by the reporter.
        if !shared.reload.load(Ordering::Relaxed).is_null() {
            if let Some(new) = Shared::take_ptr(&shared.reload) {
                // The screw's frame is the robot's contract: a new hand-eye needs a restart.
                let ok = new.hand_eye == cfg.hand_eye && cycle.pipeline.reload(&new);
                shared
                    .reload_result
                    .store(if ok { RELOAD_ACCEPTED } else { RELOAD_REFUSED }, Ordering::Release);
                drop(Shared::put_ptr(&shared.retired, new)); // an older retiree cannot exist: the reporter empties the slot first
            }
        }

        // 6. Every interval, hand the histograms and counters to the reporter.
        if cycles % hand_off_every == 0 {
            interval.snapshot = Some(snapshot(
                &cycle.pipeline,
                (&frames_service, &commands_service),
                &cmd,
                cycles,
                overruns,
                missed,
                now_ns(),
            ));
            shared.exchange.hand_off(&mut interval);
        }
        if shared.stop.load(Ordering::Relaxed) || end.is_some_and(|e| wake >= e) {
            break;
        }
        next += period;
    }

    alloc::set_real_time_thread(false);

    // Shutdown: one zero screw with status `stopped`, then the last statistics.
    let stop = cycle.pipeline.stop();
    cycle.seq += 1;
    send(
        &commands,
        &stop,
        cfg.hand_eye.as_ref(),
        cycle.seq,
        cfg.run.command_validity_ns,
    );
    interval.snapshot = Some(snapshot(
        &cycle.pipeline,
        (&frames_service, &commands_service),
        &stop,
        cycles,
        overruns,
        missed,
        now_ns(),
    ));
    let deadline = now_ns() + 500_000_000;
    while !shared.exchange.hand_off(&mut interval) && now_ns() < deadline {
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok(())
}

/// When the next frame is expected, for the spin phase: the last frame's publish stamp (the
/// tracker's CLOCK_MONOTONIC, whichever path took the frame) plus a running mean of the
/// frame period (frames closer than 100 µs or further than 1 s apart are not counted).
#[derive(Default)]
struct FramePace {
    last: Option<u64>,
    period: Option<u64>,
    /// The window around the current expectation has been spun already.
    spun: bool,
}

impl FramePace {
    fn published(&mut self, now: u64) {
        if let Some(gap) = self
            .last
            .map(|l| now.saturating_sub(l))
            .filter(|g| (100_000..1_000_000_000).contains(g))
        {
            // A mean over ~8 frames: follows a changed camera rate within a few frames.
            self.period = Some(self.period.map_or(gap, |p| p - p / 8 + gap / 8));
        }
        self.last = Some(now);
        self.spun = false;
    }

    fn spun(&mut self) {
        self.spun = true;
    }

    /// [from, to] to busy-wait in, `spin_ns` on each side of the expected arrival.
    fn spin_window(&self, spin_ns: u64) -> Option<(u64, u64)> {
        let expected = self.last? + self.period?;
        (spin_ns > 0 && !self.spun).then(|| (expected.saturating_sub(spin_ns), expected + spin_ns))
    }
}

/// Steps 2–5 of a cycle: the loop's ports, pipeline and frame buffer.
struct Cycle<'a> {
    frames: &'a iceoryx2::port::subscriber::Subscriber<ipc::Service, FeatureFrame, ()>,
    states: Option<&'a iceoryx2::port::subscriber::Subscriber<ipc::Service, RobotState, ()>>,
    commands: &'a iceoryx2::port::publisher::Publisher<ipc::Service, VelocityCommand, ()>,
    cfg: &'a Config,
    pipeline: Pipeline,
    frame: Frame,
    seq: u64,
    /// `run.notify_commands`: the notifier of `<commands>/sent`.
    sent: Option<iceoryx2::port::notifier::Notifier<ipc::Service>>,
}

impl Cycle<'_> {
    /// Step 2: drains the frames into the buffer, keeping the newest; its publish stamp if
    /// a new frame came.
    #[inline]
    fn drain(&mut self) -> Option<u64> {
        let mut published = None;
        while let Ok(Some(sample)) = self.frames.receive() {
            wire::frame_from_wire(&sample, &mut self.frame);
            published = Some(sample.publish_stamp_ns);
        }
        published
    }

    /// Steps 3–5 at `now`: the law and the safety (the same code as `servod replay`), the
    /// command sent, compute time and frame age recorded. `published`: the new frame's
    /// publish stamp, if one came.
    #[inline]
    fn compute_and_send(
        &mut self,
        now: u64,
        published: Option<u64>,
        interval: &mut Interval,
    ) -> crate::cycle::pipeline::Command {
        // The camera's measured pose (latest value: at most one new state per cycle).
        if let Some(states) = self.states {
            while let Ok(Some(s)) = states.receive() {
                let sample = wire::robot_from_wire(&s, s.header().publisher_id().value());
                let _ = self.pipeline.observe_robot(now, &sample);
            }
        }
        let cmd = self.pipeline.tick(now, published.is_some().then_some(&self.frame));
        self.seq += 1;
        let cfg = self.cfg;
        send(
            self.commands,
            &cmd,
            cfg.hand_eye.as_ref(),
            self.seq,
            cfg.run.command_validity_ns,
        );
        let sent = now_ns();
        if let Some(n) = &self.sent {
            let _ = n.notify();
        }
        interval.record(histogram::COMPUTE, sent - now);
        if let Some(p) = published {
            interval.record(histogram::FRAME_AGE, sent.saturating_sub(self.frame.stamp_ns));
            interval.record(histogram::PUBLISH_TO_SEND, sent.saturating_sub(p));
        }
        cmd
    }
}

#[inline]
fn send(
    publisher: &iceoryx2::port::publisher::Publisher<ipc::Service, VelocityCommand, ()>,
    cmd: &crate::cycle::pipeline::Command,
    hand_eye: Option<&crate::core::hand_eye::HandEye>,
    seq: u64,
    validity_ns: u64,
) {
    let now = now_ns();
    if let Ok(sample) = publisher.loan_uninit() {
        let _ = sample
            .write_payload(wire::command_to_wire(
                cmd,
                hand_eye,
                seq,
                now,
                now.saturating_add(validity_ns),
            ))
            .send();
    }
}

fn snapshot(
    pipeline: &Pipeline,
    (frames, commands): (&ports::Service<FeatureFrame>, &ports::Service<VelocityCommand>),
    last: &crate::cycle::pipeline::Command,
    cycles: u64,
    overruns: u64,
    missed_slots: u64,
    now: u64,
) -> Snapshot {
    Snapshot {
        counters: *pipeline.counters(),
        motion: *pipeline.motion_counters(),
        cycles,
        overruns,
        missed_slots,
        last: *last,
        now_ns: now,
        command_subscribers: ports::subscriber_count(commands) as u64,
        frame_publishers: ports::publisher_count(frames) as u64,
        command_publishers: ports::publisher_count(commands) as u64,
        heartbeat: cycles,
        allocations: alloc::rt_allocations(),
    }
}

/// Memory locking, stack prefault, pinning and SCHED_FIFO, each with a clear warning when
/// not permitted (the loop still runs, with a weaker timing guarantee).
fn real_time_setup(cfg: &Config) -> RtState {
    let mut rt = RtState::default();
    if cfg.run.lock_memory {
        match rt::lock_memory() {
            Ok(()) => rt.memory_locked = true,
            Err(e) => eprintln!("servod: warning: mlockall failed ({e}); page faults may add latency"),
        }
    }
    rt::prefault_stack(512 * 1024);
    if let Err(e) = rt::no_timer_slack() {
        eprintln!("servod: warning: timer slack unchanged ({e}); wake-ups may be up to 50 µs late");
    }
    if let Some(cpu) = cfg.run.cpu {
        match rt::pin_to(cpu) {
            Ok(()) => rt.pinned = true,
            Err(e) => eprintln!("servod: warning: {e}; running unpinned"),
        }
    }
    if let Some(p) = cfg.run.fifo_priority {
        match rt::set_fifo(p) {
            Ok(()) => rt.fifo = true,
            Err(e) => {
                eprintln!("servod: warning: SCHED_FIFO priority {p} refused ({e}); running with the default scheduler")
            }
        }
    }
    if let Some(us) = cfg.run.cpu_dma_latency_us {
        match rt::limit_cpu_idle_latency(us) {
            Ok(f) => rt.idle_request = Some(f),
            Err(e) => eprintln!(
                "servod: warning: /dev/cpu_dma_latency refused ({e}); idle CPUs may take longer to wake (deploy/60-servod-cpu-dma-latency.rules gives the servod group access)"
            ),
        }
    }
    rt
}
