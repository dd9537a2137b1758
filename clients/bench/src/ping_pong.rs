//! A raw iceoryx2 ping-pong between two processes: the bus's own round trip, the floor
//! under every servod latency.

use std::process::{Command, ExitCode, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::figures::{self as latency};
use hdrhistogram::Histogram;
use servod_ipc::clock::now_ns;
use servod_ipc::ports;

pub(super) fn pong(prefix: &str) -> anyhow::Result<ExitCode> {
    let stop = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGTERM, Arc::clone(&stop))?;
    let node = ports::node("servo-bench-pong")?;
    let p = Duration::from_secs(3);
    let ping = ports::latest_subscriber(&ports::latest_value_service::<u64>(
        &node,
        &format!("{prefix}/ping"),
        p,
    )?)?;
    let pong = ports::publisher(&ports::latest_value_service::<u64>(
        &node,
        &format!("{prefix}/pong"),
        p,
    )?)?;
    let t0 = Instant::now();
    while !stop.load(Ordering::Relaxed) && t0.elapsed() < Duration::from_secs(120) {
        if let Ok(Some(s)) = ping.receive() {
            let v = *s;
            drop(s);
            let _ = pong.send_copy(v);
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// Busy-polled round trips to a pong process; one-way latency = RTT / 2.
pub(super) fn ping_pong(prefix: &str, n: u64) -> anyhow::Result<Histogram<u64>> {
    let mut child = Command::new(std::env::current_exe()?)
        .args(["pong", "--prefix", prefix])
        .stderr(Stdio::null())
        .spawn()?;
    let result = (|| {
        let node = ports::node("servo-bench-ping")?;
        let p = Duration::from_secs(3);
        let ping = ports::publisher(&ports::latest_value_service::<u64>(
            &node,
            &format!("{prefix}/ping"),
            p,
        )?)?;
        let pong = ports::latest_subscriber(&ports::latest_value_service::<u64>(
            &node,
            &format!("{prefix}/pong"),
            p,
        )?)?;
        let mut h = latency::histogram();
        let deadline = Instant::now() + Duration::from_secs(30);
        // Wait for the connection: the first echo.
        'connect: loop {
            ping.send_copy(0)?;
            let t = Instant::now();
            while t.elapsed() < Duration::from_millis(20) {
                if let Ok(Some(s)) = pong.receive() {
                    if *s == 0 {
                        break 'connect;
                    }
                }
            }
            anyhow::ensure!(Instant::now() < deadline, "pong never answered");
        }
        for k in 1..=n {
            let t = now_ns();
            ping.send_copy(k)?;
            loop {
                if let Ok(Some(s)) = pong.receive() {
                    if *s == k {
                        break;
                    }
                }
                anyhow::ensure!(Instant::now() < deadline, "ping-pong timed out");
            }
            h.saturating_record(((now_ns() - t) / 2).max(1));
        }
        Ok(h)
    })();
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let _ = child.wait();
    result
}
