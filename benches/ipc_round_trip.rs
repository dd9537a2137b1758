//! Criterion group `ipc`: one round trip over iceoryx2 shared memory with servod's
//! latest-value QoS — a `VelocityCommand`-sized message out, echoed back by a busy-polling
//! thread on its own node. (servo-bench measures the same between two processes.)

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};
use servod_ipc::ports;

fn bench(c: &mut Criterion) {
    let prefix = format!("bench-ipc/{}", std::process::id());
    let stop = Arc::new(AtomicBool::new(false));
    let echo = {
        let (prefix, stop) = (prefix.clone(), Arc::clone(&stop));
        std::thread::spawn(move || {
            let node = ports::node("bench-pong").unwrap();
            let p = Duration::from_secs(3);
            let rx = ports::latest_subscriber(
                &ports::latest_value_service::<[u64; 12]>(&node, &format!("{prefix}/ping"), p).unwrap(),
            )
            .unwrap();
            let tx = ports::publisher(
                &ports::latest_value_service::<[u64; 12]>(&node, &format!("{prefix}/pong"), p).unwrap(),
            )
            .unwrap();
            while !stop.load(Ordering::Relaxed) {
                if let Ok(Some(s)) = rx.receive() {
                    let v = *s;
                    drop(s);
                    let _ = tx.send_copy(v);
                }
            }
        })
    };
    let node = ports::node("bench-ping").unwrap();
    let p = Duration::from_secs(3);
    let tx = ports::publisher(&ports::latest_value_service::<[u64; 12]>(&node, &format!("{prefix}/ping"), p).unwrap())
        .unwrap();
    let rx = ports::latest_subscriber(
        &ports::latest_value_service::<[u64; 12]>(&node, &format!("{prefix}/pong"), p).unwrap(),
    )
    .unwrap();
    let mut k = 0u64;
    let mut round_trip = || {
        k += 1;
        let mut msg = [0u64; 12];
        msg[0] = k;
        tx.send_copy(msg).unwrap();
        loop {
            if let Ok(Some(s)) = rx.receive() {
                if s[0] == k {
                    return;
                }
            }
        }
    };
    // Connect: wait for a first echo (with a deadline, so a broken set-up fails loudly).
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    'connected: loop {
        tx.send_copy([u64::MAX; 12]).unwrap();
        std::thread::sleep(Duration::from_millis(5));
        while let Ok(Some(s)) = rx.receive() {
            if s[0] == u64::MAX {
                break 'connected;
            }
        }
        assert!(std::time::Instant::now() < deadline, "the echo thread never answered");
    }
    let mut g = c.benchmark_group("ipc");
    g.bench_function("round_trip_96_bytes", |b| b.iter(&mut round_trip));
    g.finish();
    stop.store(true, Ordering::Relaxed);
    let _ = echo.join();
}

criterion_group!(benches, bench);
criterion_main!(benches);
