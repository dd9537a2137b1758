//! servod-exporter does not disturb servod: the demo cell runs at 1 kHz four times 30 s, in
//! turns alone and with the exporter (niced as its unit runs it) scraped every second; the
//! loop allocates nothing in any, the exporter uses under 1 % of a core, and servod's
//! overruns with the exporter stay within the run-to-run noise. A burst of the shared
//! machine's noise lands in one window; the exporter would be in both of its own, so the
//! quieter scraped window is judged against the noisier quiet one. Its own test binary, so
//! that no other test shares the machine meanwhile.

use std::net::SocketAddr;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use ipc_types::{histogram, rt_flags, Status};
use servod_cell::cell::{binary, Cell, Role};
use servod_cell::monitor::Monitor;
use servod_sim::scenario::Scenario;
use servod_testkit::Guard;
use servod_tests::prometheus::{free_port, http_get};

const RUN: Duration = Duration::from_secs(30);

/// CPU time (user + system) a process has used, s.
fn cpu_seconds(pid: u32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the command name (which may hold spaces), from field 3 on.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    Some(ticks / hz)
}

/// What one run measured.
struct Run {
    status: Status,
    scrapes: u64,
    exporter_cpu_s: Option<f64>,
}

/// One run of the cell for RUN; with `scraped`, servod-exporter runs beside it and is scraped
/// every second.
fn run(tag: &str, scraped: bool) -> Run {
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
        // As deploy/servod-exporter.service runs it: Nice=19.
        let exporter = Guard::spawn(
            Command::new("nice")
                .args(["-n", "19"])
                .arg(binary("servod-exporter"))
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
    let mut exporter_cpu_s = None;
    if let Some((exporter, scraper)) = side {
        scraper.join().unwrap();
        // `nice` execs the exporter: same pid.
        exporter_cpu_s = cpu_seconds(exporter.id());
    }
    cell.stop_all();
    Run {
        status,
        scrapes: scrapes.load(Ordering::Relaxed),
        exporter_cpu_s,
    }
}

#[test]
fn scraping_every_second_leaves_servods_loop_undisturbed() {
    let runs: Vec<(bool, Run)> = [false, true, false, true]
        .into_iter()
        .enumerate()
        .map(|(k, scraped)| (scraped, run(&format!("{k}"), scraped)))
        .collect();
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
    for (scraped, r) in &runs {
        show(if *scraped { "scraped" } else { "alone" }, &r.status);
        let s = &r.status;
        assert!(
            s.cycles as f64 >= 0.9 * RUN.as_secs_f64() * 1000.0,
            "{} cycles",
            s.cycles
        );
        assert!(s.rt_flags & rt_flags::ALLOCATIONS_COUNTED != 0);
        assert_eq!(s.rt_heap_allocations, 0);
        if *scraped {
            let cpu = r.exporter_cpu_s.expect("the exporter's CPU time");
            eprintln!(
                "  scrapes answered: {}; the exporter used {:.3} s of CPU in {} s ({:.2} % of a core)",
                r.scrapes,
                cpu,
                RUN.as_secs(),
                100.0 * cpu / RUN.as_secs_f64()
            );
            assert!(
                r.scrapes as f64 >= 0.8 * RUN.as_secs_f64(),
                "the exporter answered {} scrapes in {} s",
                r.scrapes,
                RUN.as_secs()
            );
            assert!(cpu < 0.01 * RUN.as_secs_f64(), "the exporter used {cpu} s of CPU");
        }
    }
    let overruns = |scraped: bool| {
        runs.iter()
            .filter(move |(s, _)| *s == scraped)
            .map(|(_, r)| r.status.overruns)
    };
    let (alone, beside) = (overruns(false).max().unwrap(), overruns(true).min().unwrap());
    // Noise on a shared 2-core VM: two quiet minutes measured 32 and 61 overruns; the bound
    // allows three times the quiet run's and 15 more (one per 2 s), far below what a process
    // competing for servod's core would cause.
    assert!(
        beside <= 3 * alone + 15,
        "overruns: {beside} in the quieter window with the exporter, {alone} in the noisier one without"
    );
}
