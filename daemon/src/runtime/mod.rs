//! `servod run`: the real-time loop of DESIGN.md ("One cycle of the loop") around the
//! [`Pipeline`], with its set-up, signals, reload and the non-real-time reporter thread.
//!
//! Threads: the loop runs on the thread that calls [`run`] and owns the frame subscriber and
//! the command publisher; the reporter thread owns the status publisher, prints, reloads
//! the configuration and drops what the loop hands back. They share only atomics.

mod cycle;
pub mod metrics;
pub mod reporter;
pub mod rt;
mod setup;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicPtr, AtomicU8, Ordering};
use std::sync::Arc;
use std::time::Duration;

use iceoryx2::prelude::*;
use ipc_types::{histogram, FeatureFrame, VelocityCommand};

use crate::alloc;
use crate::config::{self, Config, ConfigError};
use crate::cycle::frame::Frame;
use crate::cycle::pipeline::Pipeline;
use cycle::{send, Cycle, FramePace};
use metrics::{Exchange, Interval, Snapshot};
use rt::{now_ns, sleep_until};
use servod_ipc::ports;
use setup::{open_ports, real_time_setup};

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

/// The absolute-deadline grid and what it counted.
struct Schedule {
    period: u64,
    next: u64,
    last_wake: Option<u64>,
    cycles: u64,
    overruns: u64,
    missed: u64,
}

impl Schedule {
    fn starting_now(period: u64) -> Self {
        Schedule {
            period,
            next: now_ns() + period,
            last_wake: None,
            cycles: 0,
            overruns: 0,
            missed: 0,
        }
    }

    /// Step 1: sleeps to the deadline, records the wake-up latency and the period, skips
    /// (and counts) the slots an overrun missed. Returns the wake-up time.
    #[inline]
    fn sleep(&mut self, interval: &mut Interval) -> u64 {
        sleep_until(self.next);
        let wake = now_ns();
        let late = wake.saturating_sub(self.next);
        interval.record(histogram::WAKEUP_LATENCY, late);
        if let Some(prev) = self.last_wake {
            interval.record(histogram::PERIOD, wake - prev);
        }
        if interval.cycles == 0 {
            interval.span_ns.0 = wake;
        }
        self.last_wake = Some(wake);
        if late >= self.period {
            let skipped = late / self.period;
            self.overruns += 1;
            interval.overruns += 1;
            self.missed += skipped;
            self.next += skipped * self.period;
        }
        wake
    }
}

/// Set-up, then the fixed-rate cycle; returns after sending the final `stopped` command.
fn control_loop(
    cfg: &Config,
    shared: &Shared,
    mut interval: Box<Interval>,
    duration: Option<Duration>,
) -> Result<(), RunError> {
    // Ports first, so that mlockall(MCL_FUTURE) also covers their mappings.
    let ports = open_ports(cfg)?;
    let rt = real_time_setup(cfg);
    shared.rt_flags.store(rt.flags(), Ordering::Relaxed);
    let mut cycle = Cycle {
        frames: &ports.frames,
        states: ports.states.as_ref().map(|(_, sub)| sub),
        health: ports.health.as_ref().map(|(_, sub)| sub),
        commands: &ports.commands,
        cfg,
        pipeline: Pipeline::new(cfg),
        frame: Frame::default(),
        seq: 0,
        sent: ports.sent.as_ref(),
        pace: FramePace::default(),
    };
    let services = (&ports.frames_service, &ports.commands_service);
    let hand_off_every = (cfg.run.report_interval_ns / cfg.run.period_ns).max(1);
    let driver_check_every = (100_000_000 / cfg.run.period_ns).max(1);
    let mut grid = Schedule::starting_now(cfg.run.period_ns);
    let end = duration.map(|d| now_ns() + d.as_nanos() as u64);
    shared.loop_started.store(true, Ordering::Release);
    alloc::set_real_time_thread(true);
    loop {
        // 0. Frame-triggered: until the deadline, answer each announced frame at once.
        if let Some(event) = &ports.frame_event {
            cycle.answer_frames_until(event, grid.next, &mut interval);
        }
        // 1. Sleep to the absolute deadline.
        let wake = grid.sleep(&mut interval);
        // 2–5. Frames, law, safety, send (the watchdog runs on every tick).
        // Every 100 ms: one driver may follow the commands, never two.
        if grid.cycles.is_multiple_of(driver_check_every) {
            cycle
                .pipeline
                .observe_command_subscribers(wake, ports::subscriber_count(&ports.commands_service));
        }
        let fresh = cycle.drain();
        let cmd = cycle.compute_and_send(wake, fresh, &mut interval);
        grid.cycles += 1;
        interval.cycles += 1;
        interval.span_ns.1 = wake;
        apply_reload(shared, cfg, &mut cycle.pipeline);
        // 6. Every interval, hand the histograms and counters to the reporter.
        if grid.cycles.is_multiple_of(hand_off_every) {
            interval.snapshot = Some(snapshot(&cycle.pipeline, services, &cmd, &grid, now_ns()));
            shared.exchange.hand_off(&mut interval);
        }
        if shared.stop.load(Ordering::Relaxed) || end.is_some_and(|e| wake >= e) {
            break;
        }
        grid.next += grid.period;
    }
    alloc::set_real_time_thread(false);
    shut_down(cycle, services, &grid, shared, interval);
    Ok(())
}

/// A reloaded configuration prepared by the reporter, if one waits: applied, or refused.
#[inline]
fn apply_reload(shared: &Shared, cfg: &Config, pipeline: &mut Pipeline) {
    if shared.reload.load(Ordering::Relaxed).is_null() {
        return;
    }
    if let Some(new) = Shared::take_ptr(&shared.reload) {
        // The screw's frame is the robot's contract: a new hand-eye needs a restart.
        let ok = new.hand_eye == cfg.hand_eye && pipeline.reload(&new);
        shared
            .reload_result
            .store(if ok { RELOAD_ACCEPTED } else { RELOAD_REFUSED }, Ordering::Release);
        drop(Shared::put_ptr(&shared.retired, new)); // an older retiree cannot exist: the reporter empties the slot first
    }
}

/// Shutdown: one zero screw with status `stopped`, then the last statistics.
fn shut_down(
    mut cycle: Cycle<'_>,
    services: (&ports::Service<FeatureFrame>, &ports::Service<VelocityCommand>),
    grid: &Schedule,
    shared: &Shared,
    mut interval: Box<Interval>,
) {
    let cfg = cycle.cfg;
    let stop = cycle.pipeline.stop();
    cycle.seq += 1;
    send(
        cycle.commands,
        &stop,
        cfg.hand_eye.as_ref(),
        cycle.seq,
        cycle.pipeline.command_validity_ns(cfg.run.command_validity_ns),
    );
    interval.snapshot = Some(snapshot(&cycle.pipeline, services, &stop, grid, now_ns()));
    let deadline = now_ns() + 500_000_000;
    while !shared.exchange.hand_off(&mut interval) && now_ns() < deadline {
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn snapshot(
    pipeline: &Pipeline,
    (frames, commands): (&ports::Service<FeatureFrame>, &ports::Service<VelocityCommand>),
    last: &crate::cycle::pipeline::Command,
    grid: &Schedule,
    now: u64,
) -> Snapshot {
    Snapshot {
        counters: *pipeline.counters(),
        motion: *pipeline.motion_counters(),
        cycles: grid.cycles,
        overruns: grid.overruns,
        missed_slots: grid.missed,
        last: *last,
        now_ns: now,
        command_subscribers: ports::subscriber_count(commands) as u64,
        frame_publishers: ports::publisher_count(frames) as u64,
        command_publishers: ports::publisher_count(commands) as u64,
        heartbeat: grid.cycles,
        allocations: alloc::rt_allocations(),
    }
}
