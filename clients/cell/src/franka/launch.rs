//! The Franka cell's processes: franka-sim on 127.0.0.1 and the real-time priorities the
//! units give the bridge and servod.

use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// libfranka connects to this port, always.
pub const FRANKA_PORT: u16 = 1337;

/// servod-franka's entry point in this checkout (it runs in `.venv-franka`).
pub fn servod_franka() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../python/servod-franka")
}

/// The bridge's SCHED_FIFO priority, as servod-franka-bridge.service gives it: libfranka's
/// 1 kHz cycle is the cell's hard deadline (20 cycles in a row unanswered abort the motion),
/// and on a 2-core machine shared with franka-sim, servod and the tracker a bridge of normal
/// priority loses its core for that long.
pub const BRIDGE_FIFO_PRIORITY: u32 = 80;

/// servod's SCHED_FIFO priority in the Franka cell, as deploy/servod.ron gives it: above the
/// bridge (its cycle is a few microseconds), so that neither the bridge nor franka-sim makes
/// it late (13 overruns at most in four runs, against 42-83 at normal priority).
pub const SERVOD_FIFO_PRIORITY: i32 = 90;

/// Whether this process may give a child real-time priority (root, or an RLIMIT_RTPRIO of
/// at least [`BRIDGE_FIFO_PRIORITY`]).
pub fn realtime_allowed() -> bool {
    static ALLOWED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *ALLOWED.get_or_init(|| {
        Command::new("chrt")
            .args(["-f", &BRIDGE_FIFO_PRIORITY.to_string(), "true"])
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    })
}

/// `program` run under SCHED_FIFO at `priority` where [`realtime_allowed`] (chrt execs it:
/// the child's pid is the program's), at normal priority elsewhere.
pub fn realtime_command(program: &Path, priority: u32) -> Command {
    match realtime_allowed() {
        true => {
            let mut c = Command::new("chrt");
            c.args(["-f", &priority.to_string()]).arg(program);
            c
        }
        false => Command::new(program),
    }
}

/// franka-sim as a child process on 127.0.0.1; stopped (SIGTERM, then SIGKILL) on drop.
pub struct FrankaSim {
    child: Option<Child>,
    /// Its log.
    pub log: PathBuf,
}

impl FrankaSim {
    /// Starts it and waits (up to `patience`) until it accepts connections.
    pub fn start(dir: &Path, patience: Duration) -> anyhow::Result<Self> {
        anyhow::ensure!(
            TcpStream::connect(("127.0.0.1", FRANKA_PORT)).is_err(),
            "something already listens on 127.0.0.1:{FRANKA_PORT} (another franka-sim?); libfranka always uses that port"
        );
        let log = dir.join("franka-sim.log");
        let child = Command::new(servod_franka())
            .args(["sim", "--port", &FRANKA_PORT.to_string()])
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log)?)
            .spawn()
            .map_err(|e| anyhow::anyhow!("starting franka-sim: {e}"))?;
        let mut sim = Self {
            child: Some(child),
            log,
        };
        let deadline = Instant::now() + patience;
        loop {
            if TcpStream::connect(("127.0.0.1", FRANKA_PORT)).is_ok() {
                return Ok(sim);
            }
            if let Some(c) = sim.child.as_mut() {
                if let Ok(Some(st)) = c.try_wait() {
                    anyhow::bail!(
                        "franka-sim exited ({st}): {}",
                        std::fs::read_to_string(&sim.log).unwrap_or_default()
                    );
                }
            }
            anyhow::ensure!(
                Instant::now() < deadline,
                "franka-sim did not listen within {patience:?}"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// Its process id, while it runs.
    pub fn pid(&self) -> Option<u32> {
        self.child.as_ref().map(Child::id)
    }

    /// The lines of its log that report aborted motions.
    pub fn aborts(&self) -> Vec<String> {
        std::fs::read_to_string(&self.log)
            .unwrap_or_default()
            .lines()
            .filter(|l| l.contains("aborting the motion"))
            .map(str::to_string)
            .collect()
    }
}

impl Drop for FrankaSim {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            // SAFETY: kill(2) on our own child.
            unsafe { libc::kill(c.id() as i32, libc::SIGTERM) };
            servod::command_line::wait_or_kill(&mut c, Duration::from_secs(5));
        }
    }
}
