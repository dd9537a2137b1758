//! What every binary of the project shares at its edges (feature `cli`): how a command line
//! ends, how a process learns it should stop, how a parent waits for a child.

use std::process::{Child, ExitCode, ExitStatus};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Parses `args` (argv[0] first) as `P` and runs `body`, the way every binary of the project
/// ends: clap's own message and exit code for bad arguments (2) or `--help` (0), and
/// `NAME: error` with exit code 2 for a failure.
pub fn run<P, I, T>(name: &str, args: I, body: impl FnOnce(P) -> anyhow::Result<ExitCode>) -> ExitCode
where
    P: clap::Parser,
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    let parsed = match P::try_parse_from(args) {
        Ok(p) => p,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() {
                ExitCode::from(2)
            } else {
                ExitCode::SUCCESS
            };
        }
    };
    body(parsed).unwrap_or_else(|e| {
        eprintln!("{name}: {e:#}");
        ExitCode::from(2)
    })
}

/// A flag that SIGINT and SIGTERM set: the clients' way to stop cleanly (and leave no
/// stale iceoryx2 resources behind).
pub fn stop_flag() -> std::io::Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))?;
    }
    Ok(stop)
}

/// How a child ended under [`wait_or_kill`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Ended {
    /// Its exit status (`None` only if waiting for it failed).
    pub status: Option<ExitStatus>,
    /// It was still running at the deadline and was killed (SIGKILL).
    pub killed: bool,
}

/// Waits up to `limit` for `child` to exit; past it, kills it. Either way the child is
/// reaped, so no zombie holds its resources.
pub fn wait_or_kill(child: &mut Child, limit: Duration) -> Ended {
    let deadline = Instant::now() + limit;
    loop {
        match child.try_wait() {
            Ok(Some(status)) => {
                return Ended {
                    status: Some(status),
                    killed: false,
                }
            }
            Ok(None) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(5)),
            _ => {
                let _ = child.kill();
                return Ended {
                    status: child.wait().ok(),
                    killed: true,
                };
            }
        }
    }
}
