//! The processes around one latency phase: servod's configuration and cyclictest started
//! beside it, this thread's real-time priority, and servod's exit with its CPU time.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use servod::config::Trigger;
use servod_sim::scenario::Scenario;

/// What `servo-bench latency` measures.
pub(super) struct Settings {
    pub rate: f64,
    pub duration: f64,
    pub priority: Option<i32>,
    pub cpu: Option<usize>,
    pub frame_rate: f64,
    /// Run cyclictest beside servod (when it is installed).
    pub cyclictest: bool,
    /// The third run's `run.spin_us` (0: no third run).
    pub spin_us: f64,
    /// servod's `run.cpu_dma_latency_us`.
    pub cpu_dma_latency_us: Option<u32>,
}

/// servod's configuration for one phase, validated (a bad rate or priority is refused
/// before anything starts) and written to `out/servod.ron`.
pub(super) fn write_config(
    s: &Settings,
    scenario: &Scenario,
    services: &servod::config::ServicesSection,
    trigger: Trigger,
    spin_us: f64,
    out: &Path,
) -> anyhow::Result<PathBuf> {
    let mut file = scenario.servod_config_file(services.clone(), Scenario::demo_law())?;
    file.run.rate_hz = s.rate;
    file.run.fifo_priority = s.priority;
    file.run.cpu = s.cpu;
    file.run.trigger = trigger;
    file.run.spin_us = spin_us;
    file.run.cpu_dma_latency_us = s.cpu_dma_latency_us;
    // servo-bench waits on servod's command event like an event-driven robot driver.
    file.run.notify_commands = true;
    file.validate()?;
    let cfg_path = out.join("servod.ron");
    std::fs::write(&cfg_path, file.to_ron())?;
    Ok(cfg_path)
}

/// cyclictest at servod's interval, priority and CPU, its histogram to
/// `out/cyclictest.txt` (a file: the histogram is larger than a pipe's buffer).
pub(super) fn start_cyclictest(s: &Settings, out: &Path) -> anyhow::Result<Child> {
    let mut c = Command::new("cyclictest");
    c.args(["-m", "-q", "-h", "20000"])
        .arg(format!("-i{}", (1e6 / s.rate).round() as u64))
        .arg(format!("-D{}", s.duration.ceil() as u64 + 1));
    match s.priority {
        Some(p) => c.arg(format!("-p{p}")),
        None => c.arg("-p0"),
    };
    if let Some(cpu) = s.cpu {
        c.arg(format!("-a{cpu}"));
    }
    let f = std::fs::File::create(out.join("cyclictest.txt"))?;
    Ok(c.stdout(f).stderr(Stdio::null()).spawn()?)
}

/// SCHED_FIFO for the calling thread while alive; the default scheduler again on drop.
pub(super) struct FifoGuard(bool);

impl FifoGuard {
    pub(super) fn enter(priority: i32) -> Self {
        let param = libc::sched_param {
            sched_priority: priority,
        };
        // SAFETY: plain call on the calling thread with a valid parameter block.
        let ok = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) } == 0;
        if !ok {
            eprintln!("servo-bench: warning: SCHED_FIFO {priority} refused for the frame/command thread");
        }
        Self(ok)
    }
}

impl Drop for FifoGuard {
    fn drop(&mut self) {
        if self.0 {
            let param = libc::sched_param { sched_priority: 0 };
            // SAFETY: as in `enter`.
            unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_OTHER, &param) };
        }
    }
}

/// Reaps `child` (killed past `limit`) with the CPU time it used, user + system, s.
pub(super) fn wait_with_cpu(child: &mut Child, limit: Duration) -> (Option<std::process::ExitStatus>, f64) {
    use std::os::unix::process::ExitStatusExt;
    let pid = child.id() as libc::pid_t;
    let t0 = Instant::now();
    loop {
        let mut status = 0;
        // SAFETY: plain syscall on our own child; `usage` is written by the kernel.
        let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
        let r = unsafe { libc::wait4(pid, &mut status, libc::WNOHANG, &mut usage) };
        if r == pid {
            let secs = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
            return (
                Some(std::process::ExitStatus::from_raw(status)),
                secs(usage.ru_utime) + secs(usage.ru_stime),
            );
        }
        if r < 0 {
            return (None, f64::NAN);
        }
        if t0.elapsed() > limit {
            let _ = child.kill();
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}
