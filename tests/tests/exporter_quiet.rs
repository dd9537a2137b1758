//! servod-exporter does not disturb servod: the demo cell runs 60 s at 1 kHz twice, once
//! alone and once with the exporter scraped every second; the loop allocates nothing in
//! either, and its overruns stay within the run-to-run noise. Its own test binary, so that
//! no other test shares the machine meanwhile.

use std::net::SocketAddr;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use ipc_types::{histogram, rt_flags, Status};
use servod_clients::cell::{binary, Cell, Monitor, Role};
use servod_sim::scenario::Scenario;
use servod_testkit::Guard;
use servod_tests::prometheus::{free_port, http_get};

const RUN: Duration = Duration::from_secs(60);

/// One 60-s run of the cell; with `scraped`, servod-exporter runs beside it and is scraped
/// every second. servod's last Status, and the scrapes that succeeded.
fn run(tag: &str, scraped: bool) -> (Status, u64) {
    let dir = tempfile::tempdir().unwrap();
    let scenario = Scenario::default_demo();
    let prefix = format!("exporter-quiet/{}/{tag}", std::process::id());
    let mut cell = Cell::new(&scenario, dir.path(), &prefix).unwrap();
    let mut monitor = Monitor::new(&cell.services, scenario.target.len()).unwrap();
    let scrapes = Arc::new(AtomicU64::new(0));
    let stop = Arc::new(AtomicBool::new(false));
    let mut side = None;
    if scraped {
        let addr: SocketAddr = format!("127.0.0.1:{}", free_port()).parse().unwrap();
        let health = cell.services.health.clone();
        let exporter = Guard::spawn(
            Command::new(binary("servod-exporter"))
                .arg("--servod-config")
                .arg(&cell.config)
                .args(["--driver-health", &health, "--listen", &addr.to_string()])
                .stdout(Stdio::null())
                .stderr(Stdio::null()),
        );
        let (scrapes, stop) = (Arc::clone(&scrapes), Arc::clone(&stop));
        let scraper = std::thread::spawn(move || {
            while !stop.load(Ordering::Relaxed) {
                if http_get(addr, "/metrics")
                    .is_some_and(|(code, body)| code == 200 && body.contains("servod_cycles_total"))
                {
                    scrapes.fetch_add(1, Ordering::Relaxed);
                }
                std::thread::sleep(Duration::from_secs(1));
            }
        });
        side = Some((exporter, scraper));
    }
    cell.start(Role::Robot).unwrap();
    cell.start(Role::Tracker).unwrap();
    cell.start(Role::Servod).unwrap();
    let t0 = Instant::now();
    monitor.wait_until(Duration::from_secs(10), |m| m.last_status.is_some_and(|s| s.cycles > 0));
    while t0.elapsed() < RUN {
        monitor.poll();
        std::thread::sleep(Duration::from_millis(100));
    }
    monitor.poll();
    let status = monitor.last_status.expect("servod's status");
    stop.store(true, Ordering::Relaxed);
    if let Some((_exporter, scraper)) = side {
        scraper.join().unwrap();
    }
    cell.stop_all();
    (status, scrapes.load(Ordering::Relaxed))
}

#[test]
fn scraping_every_second_leaves_servods_loop_undisturbed() {
    let (alone, _) = run("alone", false);
    let (beside, scrapes) = run("scraped", true);
    let show = |name: &str, s: &Status| {
        eprintln!(
            "{name}: {} cycles, {} overruns, wake-up p99 {:.1} µs, p99.9 {:.1} µs, loop heap allocations {}",
            s.cycles,
            s.overruns,
            s.percentiles_ns[histogram::WAKEUP_LATENCY][2] as f64 / 1e3,
            s.percentiles_ns[histogram::WAKEUP_LATENCY][3] as f64 / 1e3,
            s.rt_heap_allocations
        );
    };
    show("alone", &alone);
    show("scraped", &beside);
    eprintln!("scrapes answered: {scrapes}");
    assert!(scrapes >= 50, "the exporter answered {scrapes} scrapes in 60 s");
    for s in [&alone, &beside] {
        assert!(s.cycles >= 55_000, "{} cycles", s.cycles);
        assert!(s.rt_flags & rt_flags::ALLOCATIONS_COUNTED != 0);
        assert_eq!(s.rt_heap_allocations, 0);
    }
    // Noise on a shared 2-core VM: the same run twice differs by a few overruns; the bound
    // allows twice the quiet run's and ten more (one per 6 s), far below what a process
    // competing for servod's core would cause.
    assert!(
        beside.overruns <= 2 * alone.overruns + 10,
        "overruns: {} with the exporter, {} without",
        beside.overruns,
        alone.overruns
    );
}
