//! `servo-bench latency`: servod with frames at every phase of its period, in timer and
//! frame-triggered mode, cyclictest beside each run; tables, CSV and the percentile plot.

use std::path::Path;
use std::process::{Child, Command, ExitCode, Stdio};
use std::time::{Duration, Instant};

use super::figures::{self as latency, at_us, TABLE_PERCENTILES};
use crate::cell::role_command;
use hdrhistogram::Histogram;
use ipc_types::{FeatureFrame, Status, VelocityCommand};
use nalgebra::Vector2;
use servod::config::Trigger;
use servod::cycle::wire::frame_to_wire;
use servod_ipc::clock::now_ns;
use servod_ipc::ports;
use servod_sim::scenario::Scenario;

pub(super) fn wait_exit(child: &mut Child, limit: Duration) -> Option<std::process::ExitStatus> {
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
pub(super) fn latency_bench(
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
    let floor = super::ping_pong::ping_pong(&format!("{prefix}/pingpong"), pings)?;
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
            let mut moved = desired;
            moved
                .xy
                .iter_mut()
                .for_each(|p| *p += Vector2::new(15.0 * k.sin(), 10.0 * k.cos()));
            let mut f = frame_to_wire(seq, desired.len, &moved);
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
