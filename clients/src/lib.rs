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
