//! Shared pieces of servod's client processes: the simulated robot and camera that the
//! mock clients, the demo and the closed-loop tests are built on.
#![warn(missing_docs)]

pub mod cell;
pub mod franka;
pub mod latency;
pub mod report;
pub mod roles;
pub mod scenario;
pub mod sim;
pub mod study;
pub mod svg;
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
