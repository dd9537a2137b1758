//! `servo-bench soak`: the whole chain for a long run with faults injected at random.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use servod_cell::cell::{Cell, Role};
use servod_cell::monitor::Monitor;
use servod_ipc::clock::now_ns;
use servod_sim::scenario::Scenario;

/// A process's resident set, KiB.
pub(super) fn rss_kib(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines()
        .find(|l| l.starts_with("VmRSS:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

/// Where a soak keeps its logs: `out` (made if missing), else a temporary directory that
/// lives as long as the returned guard.
pub(super) fn work_dir(prefix: &str, out: Option<&std::path::Path>) -> anyhow::Result<(PathBuf, tempfile::TempDir)> {
    let tmp = tempfile::Builder::new().prefix(prefix).tempdir()?;
    let dir = match out {
        Some(d) => {
            std::fs::create_dir_all(d)?;
            d.to_path_buf()
        }
        None => tmp.path().to_path_buf(),
    };
    Ok((dir, tmp))
}

pub(super) fn soak(duration: f64, seed: u64, fault_every: f64, out: Option<PathBuf>) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(
        duration > 0.0 && duration <= 7.0 * 24.0 * 3600.0,
        "--duration must be in (0, 1 week]"
    );
    let stop = servod::command_line::stop_flag()?;
    let (dir, _tmp) = work_dir("servo-soak-", out.as_deref())?;
    let mut scenario = Scenario::default_demo();
    scenario.dropout = 0.01;
    let prefix = format!("servo-soak/{}", std::process::id());
    let mut cell = Cell::new(&scenario, &dir, &prefix)?;
    cell.extra[Role::Tracker as usize] = vec!["--bad-frames".into(), "0.02".into()];
    let mut monitor = Monitor::new(&cell.services, scenario.target.len())?;
    cell.start(Role::Robot)?;
    cell.start(Role::Tracker)?;
    cell.start(Role::Servod)?;
    let mut rng = StdRng::seed_from_u64(seed);
    let t0 = Instant::now();
    let end = Duration::from_secs_f64(duration);
    let mut next_fault = Duration::from_secs_f64(rng.random_range(0.5..1.5) * fault_every);
    let (mut injected, mut survived, mut failed) = (0u32, 0u32, Vec::<String>::new());
    let (mut cycles_done, mut overruns_done, mut heap_allocs) = (0u64, 0u64, 0u64);
    let (mut last_cycles, mut last_overruns) = (0u64, 0u64);
    let servod_pid = |cell: &Cell| cell.pid(Role::Servod);
    let rss_start = servod_pid(&cell).and_then(rss_kib);
    let mut rss_first_instance_end = None;
    let mut restarted_servod = false;
    println!(
        "servo-bench soak: {duration} s, faults every ~{fault_every} s (seed {seed}), logs in {}",
        dir.display()
    );
    while t0.elapsed() < end && !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(20));
        monitor.poll();
        if let Some(s) = monitor.last_status {
            if s.cycles < last_cycles {
                // servod restarted: bank the previous instance's counts.
                cycles_done += last_cycles;
                overruns_done += last_overruns;
            }
            last_cycles = s.cycles;
            last_overruns = s.overruns;
            heap_allocs = heap_allocs.max(s.rt_heap_allocations);
        }
        if t0.elapsed() < next_fault || t0.elapsed() + Duration::from_secs(6) > end {
            continue;
        }
        next_fault = t0.elapsed() + Duration::from_secs_f64(rng.random_range(0.5..1.5) * fault_every);
        injected += 1;
        let kind = rng.random_range(0..4);
        let what = match kind {
            0 => {
                cell.signal(Role::Tracker, libc::SIGKILL);
                std::thread::sleep(Duration::from_millis(rng.random_range(200..1500)));
                cell.start(Role::Tracker)?;
                "kill -9 mock-tracker, restart"
            }
            1 => {
                if !restarted_servod {
                    rss_first_instance_end = servod_pid(&cell).and_then(rss_kib);
                    restarted_servod = true;
                }
                cell.signal(Role::Servod, libc::SIGKILL);
                std::thread::sleep(Duration::from_millis(rng.random_range(100..800)));
                cell.start(Role::Servod)?;
                "kill -9 servod, restart"
            }
            2 => {
                let pid = cell.pid(Role::Tracker);
                if let Some(pid) = pid {
                    // SAFETY: signals to our own child.
                    unsafe { libc::kill(pid as i32, libc::SIGSTOP) };
                    std::thread::sleep(Duration::from_millis(rng.random_range(100..600)));
                    unsafe { libc::kill(pid as i32, libc::SIGCONT) };
                }
                "frame dropout (tracker paused)"
            }
            _ => {
                cell.signal(Role::Robot, libc::SIGTERM);
                std::thread::sleep(Duration::from_millis(rng.random_range(200..1000)));
                cell.start(Role::Robot)?;
                "robot driver restart"
            }
        };
        // Survived: within 5 s every process runs and servod is controlling again, shown
        // only by evidence produced after the fault: two Status messages stamped after it,
        // from the servod process running now (its pid), not stale, with frames used
        // between them (so frames flow again). A dead instance's last Status proves nothing.
        let fault_done_ns = now_ns();
        let ok = (|| {
            let t = Instant::now();
            let mut first_used: Option<u64> = None;
            while t.elapsed() < Duration::from_secs(5) {
                std::thread::sleep(Duration::from_millis(20));
                monitor.poll();
                let all = [Role::Servod, Role::Robot, Role::Tracker]
                    .iter()
                    .all(|r| cell.is_running(*r));
                let pid = cell.pid(Role::Servod).map(u64::from);
                let Some(s) = monitor
                    .last_status
                    .filter(|s| s.stamp_ns > fault_done_ns && Some(s.pid) == pid)
                else {
                    continue;
                };
                let base = *first_used.get_or_insert(s.frames_used);
                if all && s.last_status != ipc_types::status_code::STALE && s.frames_used > base {
                    return true;
                }
            }
            false
        })();
        if ok {
            survived += 1;
        } else {
            failed.push(format!("{what} at t={:.1}s", t0.elapsed().as_secs_f64()));
        }
        println!(
            "  t={:6.1}s  fault {injected}: {what} — {}",
            t0.elapsed().as_secs_f64(),
            if ok { "recovered" } else { "NOT recovered" }
        );
    }
    monitor.poll();
    let rss_end = servod_pid(&cell).and_then(rss_kib);
    let exits = cell.stop_all();
    // Every robot instance must have reported its longest unguarded motion: a missing
    // report is missing evidence, and fails the soak.
    let mut longest_ms: Option<f64> = Some(0.0);
    for n in 1.. {
        if !cell.dir.join(format!("mock-robot.{n}.log")).exists() {
            break;
        }
        let reported = cell
            .log(Role::Robot, n)
            .lines()
            .filter_map(|l| l.split("longest motion without a valid command ").nth(1))
            .find_map(|r| r.split_whitespace().next()?.parse::<f64>().ok());
        longest_ms = match (longest_ms, reported) {
            (Some(a), Some(b)) => Some(a.max(b)),
            _ => {
                failed.push(format!("robot instance {n} left no report of its unguarded motion"));
                None
            }
        };
    }
    cycles_done += last_cycles;
    overruns_done += last_overruns;
    println!("\nservo-bench soak: {:.1} s", t0.elapsed().as_secs_f64());
    println!("  cycles {cycles_done}, overruns {overruns_done}");
    println!(
        "  faults injected {injected}, survived {survived}{}",
        if failed.is_empty() {
            String::new()
        } else {
            format!(", failed: {}", failed.join("; "))
        }
    );
    let longest = longest_ms.map_or("missing".to_string(), |v| format!("{v:.1}"));
    println!(
        "  longest robot motion without a valid command: {longest} ms (robot stop bound: 100 ms command age + braking)"
    );
    let fmt = |v: Option<u64>| v.map_or("n/a".to_string(), |k| format!("{k} KiB"));
    println!(
        "  servod RSS: first instance {} → {}; last instance at end {}",
        fmt(rss_start),
        fmt(rss_first_instance_end.or(rss_end)),
        fmt(rss_end)
    );
    println!("  servod loop-thread heap allocations (max over instances): {heap_allocs}");
    println!(
        "  processes stopped cleanly: {}",
        exits.iter().all(|e| e.is_some_and(|s| s.success()))
    );
    println!("SOAK-RESULT injected={injected} survived={survived} longest_unguarded_ms={longest} heap_allocations={heap_allocs} cycles={cycles_done}");
    if let Some(d) = out {
        println!("  logs kept in {}", d.display());
    }
    Ok(if failed.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
