//! servod's client processes, on its public library and the bus only (servod is a
//! dependency without its `runtime` feature): the mock robot and tracker ([`roles`]), the
//! cell that starts them with servod ([`cell`]), the vision tracker and the Franka bridge
//! ([`vision`], [`franka`]), servo-demo ([`demo`]), servo-bench ([`bench`]) and servoctl
//! ([`servoctl`]); the binaries are thin wrappers over these.
#![warn(missing_docs)]

pub mod bench;
pub mod cell;
pub mod demo;
pub mod franka;
pub mod report;
pub mod roles;
pub mod servoctl;
pub mod vision;

/// A flag that SIGINT and SIGTERM set: the clients' way to stop cleanly (and leave no
/// stale iceoryx2 resources behind).
pub fn stop_flag() -> std::io::Result<std::sync::Arc<std::sync::atomic::AtomicBool>> {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, std::sync::Arc::clone(&stop))?;
    }
    Ok(stop)
}

/// Parses a client's command line (argv[0] first) and runs `body`: clap's own output and
/// exit code (0 for `--help`, 2 for a usage error), `NAME: error` and 2 for a failure.
pub fn run_cli<P: clap::Parser>(
    name: &str,
    args: impl IntoIterator<Item = std::ffi::OsString>,
    body: impl FnOnce(P) -> anyhow::Result<std::process::ExitCode>,
) -> std::process::ExitCode {
    match P::try_parse_from(args) {
        Err(e) => {
            let _ = e.print();
            std::process::ExitCode::from(if e.use_stderr() { 2 } else { 0 })
        }
        Ok(parsed) => body(parsed).unwrap_or_else(|e| {
            eprintln!("{name}: {e:#}");
            std::process::ExitCode::from(2)
        }),
    }
}
