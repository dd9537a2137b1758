//! servo-bench: latency and jitter benchmarking of servod against cyclictest and a raw
//! iceoryx2 ping-pong (`latency`), and a fault-injecting soak of the whole chain (`soak`).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use clap::{Parser, Subcommand};

/// servod's allocator, for when this executable runs the `servod` role.
#[global_allocator]
static ALLOCATOR: servod::alloc::ServodAllocator = servod::alloc::ServodAllocator;
use hdrhistogram::Histogram;
use ipc_types::{FeatureFrame, Status, VelocityCommand};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use servod::config::Trigger;
use servod_clients::cell::{role_command, Cell, Monitor, Role};
use servod_clients::latency::{self, at_us, TABLE_PERCENTILES};
use servod_clients::scenario::Scenario;
use servod_ipc::clock::now_ns;
use servod_ipc::ports;

#[derive(Parser)]
#[command(name = "servo-bench", about = "Latency, jitter and soak benchmarks for servod")]
struct Args {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// servod's loop latency beside cyclictest and the iceoryx2 floor, in one run.
    Latency {
        /// servod loop rate, Hz (cyclictest runs at the same interval).
        #[arg(long, default_value_t = 1000.0)]
        rate: f64,
        /// Seconds of measurement.
        #[arg(long, default_value_t = 10.0)]
        duration: f64,
        /// SCHED_FIFO priority for servod and cyclictest (none: default scheduler).
        #[arg(long)]
        priority: Option<i32>,
        /// Pin servod (and cyclictest) to this core.
        #[arg(long)]
        cpu: Option<usize>,
        /// Frames per second published to servod.
        #[arg(long, default_value_t = 200.0)]
        frame_rate: f64,
        /// Round trips of the raw iceoryx2 ping-pong.
        #[arg(long, default_value_t = 20_000)]
        pings: u64,
        /// Skip cyclictest even if installed.
        #[arg(long)]
        no_cyclictest: bool,
        /// Output directory (HDR logs, SVG plot, summary CSV, raw cyclictest output).
        #[arg(long, default_value = "servo-bench-out")]
        out: PathBuf,
    },
    /// Echo side of the ping-pong (started by `latency`).
    Pong {
        /// Service prefix.
        #[arg(long)]
        prefix: String,
    },
    /// Runs the chain at 1 kHz with faults injected at random times; stops by itself.
    Soak {
        /// Seconds.
        #[arg(long, default_value_t = 60.0)]
        duration: f64,
        /// Random seed for the fault schedule.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Mean seconds between faults.
        #[arg(long, default_value_t = 5.0)]
        fault_every: f64,
        /// Keep the logs here (default: a temporary directory, removed).
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

fn main() -> ExitCode {
    if let Some(code) = servod_clients::roles::dispatch() {
        return code;
    }
    match run(Args::parse()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("servo-bench: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run(args: Args) -> anyhow::Result<ExitCode> {
    match args.command {
        Cmd::Pong { prefix } => pong(&prefix),
        Cmd::Latency {
            rate,
            duration,
            priority,
            cpu,
            frame_rate,
            pings,
            no_cyclictest,
            out,
        } => latency_bench(rate, duration, priority, cpu, frame_rate, pings, !no_cyclictest, &out),
        Cmd::Soak {
            duration,
            seed,
            fault_every,
            out,
        } => soak(duration, seed, fault_every, out),
    }
}

// ------------------------------------------------------------------ ping-pong

fn pong(prefix: &str) -> anyhow::Result<ExitCode> {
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
fn ping_pong(prefix: &str, n: u64) -> anyhow::Result<Histogram<u64>> {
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

// ------------------------------------------------------------------ latency

fn wait_exit(child: &mut Child, limit: Duration) -> Option<std::process::ExitStatus> {
    let t0 = Instant::now();
    loop {
        if let Ok(Some(s)) = child.try_wait() {
            return Some(s);
        }
        if t0.elapsed() > limit {
            let _ = child.kill();
            return child.wait().ok();
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[allow(clippy::too_many_arguments)]
/// What `servo-bench latency` measures, for one run of servod.
struct Settings {
    rate: f64,
    duration: f64,
    priority: Option<i32>,
    cpu: Option<usize>,
    frame_rate: f64,
    cyclictest: bool,
}

/// One phase: servod in one trigger mode with frames, cyclictest beside it.
struct Phase {
    wake: Histogram<u64>,
    compute: Histogram<u64>,
    sent: Histogram<u64>,
    received: Histogram<u64>,
    cyclictest: Option<latency::Cyclictest>,
    status: Status,
    frames: (usize, usize),
}

#[allow(clippy::too_many_arguments)]
fn latency_bench(
    rate: f64,
    duration: f64,
    priority: Option<i32>,
    cpu: Option<usize>,
    frame_rate: f64,
    pings: u64,
    with_cyclictest: bool,
    out: &Path,
) -> anyhow::Result<ExitCode> {
    anyhow::ensure!((1.0..=20_000.0).contains(&rate), "--rate must be in [1, 20000] Hz");
    anyhow::ensure!(
        duration > 0.0 && duration <= 3600.0,
        "--duration must be in (0, 3600] s"
    );
    std::fs::create_dir_all(out)?;
    let prefix = format!("servo-bench/{}", std::process::id());
    println!(
        "servo-bench latency: {rate} Hz for {duration} s per trigger mode (timer, then frame), priority {priority:?}, cpu {cpu:?}"
    );
    let cyclictest = with_cyclictest
        && Command::new("cyclictest")
            .arg("--help")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .is_ok();
    if !cyclictest {
        println!("  cyclictest not found (Debian package rt-tests): servod's figures only");
    }
    let settings = Settings {
        rate,
        duration,
        priority,
        cpu,
        frame_rate,
        cyclictest,
    };

    // 1. The IPC floor, alone on the machine.
    let floor = ping_pong(&format!("{prefix}/pingpong"), pings)?;
    // 2. servod in each trigger mode, cyclictest beside each.
    let timer = phase(
        &settings,
        Trigger::Timer,
        &format!("{prefix}/timer"),
        &out.join("timer"),
    )?;
    let frame = phase(
        &settings,
        Trigger::Frame,
        &format!("{prefix}/frame"),
        &out.join("frame"),
    )?;

    // 3. Report.
    let modes = [("timer", &timer), ("frame", &frame)];
    for (name, p) in modes {
        let st = &p.status;
        println!(
            "\n  {name}: servod {} cycles, {} overruns ({} slots skipped), loop-thread heap allocations {}; frames answered {} of {}",
            st.cycles, st.overruns, st.missed_slots, st.rt_heap_allocations, p.frames.0, p.frames.1
        );
    }
    let mut header = format!("\n  {:<42}", "µs");
    for p in TABLE_PERCENTILES {
        header += &format!(" {:>9}", if p >= 100.0 { "max".to_string() } else { format!("p{p}") });
    }
    println!("{header}");
    let mut csv = String::from("series,p50,p90,p99,p99.9,p99.99,max,samples\n");
    let mut row = |name: &str, h: &Histogram<u64>| {
        let mut line = format!("  {name:<42}");
        let mut c = name.to_string();
        for p in TABLE_PERCENTILES {
            line += &format!(" {:>9.1}", at_us(h, p));
            c += &format!(",{}", at_us(h, p));
        }
        println!("{line}");
        csv += &format!("{c},{}\n", h.len());
    };
    for (name, p) in modes {
        row(&format!("{name}: servod wake-up latency"), &p.wake);
        if let Some(ct) = &p.cyclictest {
            row(&format!("{name}: cyclictest latency (same run)"), &ct.hist);
        }
        row(&format!("{name}: servod compute (wake → sent)"), &p.compute);
        row(&format!("{name}: frame publish → command sent"), &p.sent);
        row(&format!("{name}: frame publish → command received"), &p.received);
    }
    row("iceoryx2 ping-pong one-way", &floor);
    for (name, p) in modes {
        if let Some(ct) = &p.cyclictest {
            let mut ratio = format!("  {:<42}", format!("{name}: wake-up servod / cyclictest"));
            for q in TABLE_PERCENTILES {
                ratio += &format!(" {:>9.2}", at_us(&p.wake, q) / at_us(&ct.hist, q));
            }
            println!("{ratio}");
            let mut diff = format!("  {:<42}", format!("{name}: publish→received − cyclictest, µs"));
            for q in TABLE_PERCENTILES {
                diff += &format!(" {:>9.1}", at_us(&p.received, q) - at_us(&ct.hist, q));
            }
            println!("{diff}");
            println!(
                "  {name}: cyclictest {} samples, {} beyond its 20 ms histogram, max {} µs",
                ct.hist.len(),
                ct.overflows,
                ct.max_us
            );
        }
    }
    std::fs::write(out.join("summary.csv"), csv)?;
    let mut series: Vec<(String, &Histogram<u64>)> = Vec::new();
    for (name, p) in modes {
        series.push((format!("{name}: servod wake-up"), &p.wake));
        if let Some(ct) = &p.cyclictest {
            series.push((format!("{name}: cyclictest"), &ct.hist));
        }
        series.push((format!("{name}: publish → command received"), &p.received));
    }
    series.push(("iceoryx2 one-way".to_string(), &floor));
    let named: Vec<(&str, &Histogram<u64>)> = series.iter().map(|(n, h)| (n.as_str(), *h)).collect();
    let svg = latency::percentile_plot(
        &format!("servod at {rate} Hz, timer- and frame-triggered, vs cyclictest, {duration} s each"),
        &named,
    );
    std::fs::write(out.join("latency.svg"), svg)?;
    println!(
        "  written: {}/{{summary.csv, latency.svg}}, {}/{{timer,frame}}/{{servod.hlog, cyclictest.txt, servod.log}}",
        out.display(),
        out.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// servod with `trigger`, fed frames at the frame rate (each announced on the frame event),
/// with cyclictest beside it at the loop's interval.
fn phase(s: &Settings, trigger: Trigger, prefix: &str, out: &Path) -> anyhow::Result<Phase> {
    std::fs::create_dir_all(out)?;
    let scenario = Scenario::default_demo();
    let services = (
        format!("{prefix}/frames"),
        format!("{prefix}/command"),
        format!("{prefix}/status"),
    );
    let mut file = scenario.servod_config_file((&services.0, &services.1, &services.2), Scenario::demo_law())?;
    file.run.rate_hz = s.rate;
    file.run.fifo_priority = s.priority;
    file.run.cpu = s.cpu;
    file.run.trigger = trigger;
    file.validate()?; // refuse a bad rate or priority before anything starts
    let cfg_path = out.join("servod.ron");
    std::fs::write(&cfg_path, file.to_ron())?;
    let hlog = out.join("servod.hlog");
    let node = ports::node("servo-bench")?;
    let p = Duration::from_secs(3);
    let frames = ports::publisher(&ports::latest_value_service::<FeatureFrame>(&node, &services.0, p)?)?;
    let arrived = ports::frame_notifier(&node, &services.0, p)?;
    let commands = ports::latest_subscriber(&ports::latest_value_service::<VelocityCommand>(&node, &services.1, p)?)?;
    let status = ports::latest_subscriber(&ports::latest_value_service::<Status>(&node, &services.2, p)?)?;
    let duration = s.duration;

    let mut ct_child = if s.cyclictest {
        let mut c = Command::new("cyclictest");
        c.args(["-m", "-q", "-h", "20000"])
            .arg(format!("-i{}", (1e6 / s.rate).round() as u64))
            .arg(format!("-D{}", duration.ceil() as u64 + 1));
        match s.priority {
            Some(p) => c.arg(format!("-p{p}")),
            None => c.arg("-p0"),
        };
        if let Some(cpu) = s.cpu {
            c.arg(format!("-a{cpu}"));
        }
        // To a file: the histogram is larger than a pipe's buffer.
        let f = std::fs::File::create(out.join("cyclictest.txt"))?;
        Some(c.stdout(f).stderr(Stdio::null()).spawn()?)
    } else {
        None
    };
    let log = std::fs::File::create(out.join("servod.log"))?;
    let mut servod = role_command("servod")
        .args(["run", "--config"])
        .arg(&cfg_path)
        .arg("--histogram-log")
        .arg(&hlog)
        .args(["--duration-s", &format!("{duration}")])
        .stderr(log)
        .spawn()?;

    // Frames at the frame rate; commands answering them timed here, in another process.
    // "received" includes this loop's polling (a 20 µs sleep, ~70 µs with the default timer
    // slack; polling faster takes the CPU servod needs on a 2-core machine); "sent" is
    // servod's own send stamp, on the same clock.
    let desired = scenario.desired_pixels();
    let mut stamps: Vec<u64> = Vec::with_capacity((s.frame_rate * duration * 1.5) as usize + 16);
    let mut answered: Vec<bool> = Vec::with_capacity(stamps.capacity());
    let (mut received, mut sent) = (latency::histogram(), latency::histogram());
    let mut last_status = None;
    let t0 = Instant::now();
    let mut next_frame = Instant::now();
    while t0.elapsed() < Duration::from_secs_f64(duration + 0.5) {
        if Instant::now() >= next_frame && t0.elapsed() < Duration::from_secs_f64(duration - 0.2) {
            let seq = stamps.len() as u64 + 1;
            // Frames at every phase of servod's period (a golden-ratio sequence), as a camera
            // that is not synchronised with servod would send them.
            let phase = ((seq as f64 * 0.618_033_988_75).fract() - 0.5) / s.rate;
            next_frame = t0 + Duration::from_secs_f64((seq as f64 / s.frame_rate + phase).max(0.0));
            let k = seq as f64 * 0.01;
            let mut f = FeatureFrame {
                seq,
                point_count: desired.len as u32,
                valid_mask: desired.valid,
                ..FeatureFrame::default()
            };
            for i in 0..desired.len {
                f.points[i] = [desired.xy[i].x + 15.0 * k.sin(), desired.xy[i].y + 10.0 * k.cos()];
            }
            f.capture_stamp_ns = now_ns();
            f.publish_stamp_ns = f.capture_stamp_ns;
            stamps.push(f.publish_stamp_ns);
            answered.push(false);
            let _ = frames.send_copy(f);
            let _ = arrived.notify();
        }
        while let Ok(Some(c)) = commands.receive() {
            let now = now_ns();
            let i = c.frame_seq as usize;
            if i >= 1 && i <= stamps.len() && !answered[i - 1] {
                answered[i - 1] = true;
                received.saturating_record(now.saturating_sub(stamps[i - 1]).max(1));
                sent.saturating_record(c.stamp_ns.saturating_sub(stamps[i - 1]).max(1));
            }
        }
        while let Ok(Some(st)) = status.receive() {
            last_status = Some(*st);
        }
        std::thread::sleep(Duration::from_micros(20));
    }
    let servod_exit = wait_exit(&mut servod, Duration::from_secs(10));
    while let Ok(Some(st)) = status.receive() {
        last_status = Some(*st);
    }
    let cyclictest = match ct_child.as_mut() {
        Some(c) => {
            wait_exit(c, Duration::from_secs(duration as u64 + 30));
            Some(latency::parse_cyclictest(&std::fs::read_to_string(
                out.join("cyclictest.txt"),
            )?)?)
        }
        None => None,
    };
    anyhow::ensure!(
        servod_exit.is_some_and(|st| st.success()),
        "servod failed: see {}",
        out.join("servod.log").display()
    );
    let mut hists = latency::read_interval_log(&std::fs::read(&hlog)?)?;
    Ok(Phase {
        wake: hists.remove("wakeup").unwrap_or_else(latency::histogram),
        compute: hists.remove("compute").unwrap_or_else(latency::histogram),
        sent,
        received,
        cyclictest,
        status: last_status.unwrap_or_default(),
        frames: (answered.iter().filter(|a| **a).count(), stamps.len()),
    })
}

// ------------------------------------------------------------------ soak

fn rss_kib(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines()
        .find(|l| l.starts_with("VmRSS:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

fn soak(duration: f64, seed: u64, fault_every: f64, out: Option<PathBuf>) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(
        duration > 0.0 && duration <= 7.0 * 24.0 * 3600.0,
        "--duration must be in (0, 1 week]"
    );
    let stop = servod_clients::stop_flag()?;
    let tmp = tempfile::Builder::new().prefix("servo-soak-").tempdir()?;
    let dir = match &out {
        Some(d) => {
            std::fs::create_dir_all(d)?;
            d.clone()
        }
        None => tmp.path().to_path_buf(),
    };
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
