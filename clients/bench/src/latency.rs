//! `servo-bench latency`: servod with frames at every phase of its period, in timer and
//! frame-triggered mode, cyclictest beside each run; tables, CSV and the percentile plot.

use std::path::Path;
use std::process::{Command, ExitCode, Stdio};
use std::time::{Duration, Instant};

use super::figures::{self as latency, at_us, TABLE_PERCENTILES};
use super::processes::{start_cyclictest, wait_with_cpu, write_config, FifoGuard, Settings};
use hdrhistogram::Histogram;
use ipc_types::{FeatureFrame, Status, VelocityCommand};
use nalgebra::Vector2;
use servod::config::Trigger;
use servod::cycle::wire::frame_to_wire;
use servod_cell::cell::role_command;
use servod_ipc::clock::now_ns;
use servod_ipc::ports;
use servod_sim::scenario::Scenario;

/// One phase: servod in one trigger mode with frames, cyclictest beside it.
struct Phase {
    wake: Histogram<u64>,
    compute: Histogram<u64>,
    sent: Histogram<u64>,
    /// Odd frames: read by polling from the moment the frame is published, so the time at
    /// which the command is there to be read, with no wake-up of the reader.
    polled: Histogram<u64>,
    /// Even frames: read by a reader asleep on servod's command event (one wake-up).
    received: Histogram<u64>,
    cyclictest: Option<latency::Cyclictest>,
    status: Status,
    frames: (usize, usize),
    /// servod's CPU time (user + system) over its run, s.
    cpu_s: f64,
}

pub(super) fn latency_bench(mut settings: Settings, pings: u64, out: &Path) -> anyhow::Result<ExitCode> {
    let (rate, duration) = (settings.rate, settings.duration);
    anyhow::ensure!((1.0..=20_000.0).contains(&rate), "--rate must be in [1, 20000] Hz");
    anyhow::ensure!(
        duration > 0.0 && duration <= 3600.0,
        "--duration must be in (0, 3600] s"
    );
    std::fs::create_dir_all(out)?;
    let prefix = format!("servo-bench/{}", std::process::id());
    println!(
        "servo-bench latency: {rate} Hz for {duration} s per trigger mode (timer, frame{}), priority {:?}, cpu {:?}",
        if settings.spin_us > 0.0 {
            format!(", frame + {} µs spin", settings.spin_us)
        } else {
            String::new()
        },
        settings.priority,
        settings.cpu
    );
    if let Some(us) = settings.cpu_dma_latency_us {
        println!("  servod holds a CPU idle-latency limit of {us} µs (run.cpu_dma_latency_us)");
    }
    settings.cyclictest = settings.cyclictest
        && Command::new("cyclictest")
            .arg("--help")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .is_ok();
    if !settings.cyclictest {
        println!("  cyclictest not found (Debian package rt-tests): servod's figures only");
    }

    // 1. The IPC floor, alone on the machine.
    let floor = super::ping_pong::ping_pong(&format!("{prefix}/pingpong"), pings)?;
    // 2. servod in each trigger mode, cyclictest beside each.
    let mut runs = vec![("timer", Trigger::Timer, 0.0), ("frame", Trigger::Frame, 0.0)];
    if settings.spin_us > 0.0 {
        runs.push(("frame+spin", Trigger::Frame, settings.spin_us));
    }
    let mut phases = Vec::new();
    for (name, trigger, spin_us) in runs {
        let p = phase(
            &settings,
            trigger,
            spin_us,
            &format!("{prefix}/{name}"),
            &out.join(name),
        )?;
        phases.push((name, p));
    }

    // 3. Report.
    let modes: Vec<(&str, &Phase)> = phases.iter().map(|(n, p)| (*n, p)).collect();
    for &(name, p) in &modes {
        let st = &p.status;
        println!(
            "\n  {name}: servod {} cycles, {} overruns ({} slots skipped), loop-thread heap allocations {}; frames answered {} of {}; CPU {:.1} % of a core",
            st.cycles,
            st.overruns,
            st.missed_slots,
            st.rt_heap_allocations,
            p.frames.0,
            p.frames.1,
            100.0 * p.cpu_s / duration
        );
    }
    let mut header = format!("\n  {:<42}", "µs");
    for p in TABLE_PERCENTILES {
        header += &format!(" {:>9}", if p >= 100.0 { "max".to_string() } else { format!("p{p}") });
    }
    println!("{header}");
    // summary.csv through the csv crate: series names hold commas and arrows.
    let mut csv = csv::Writer::from_writer(Vec::new());
    csv.write_record(["series", "p50", "p90", "p99", "p99.9", "p99.99", "max", "samples"])?;
    let mut row = |name: &str, h: &Histogram<u64>| -> anyhow::Result<()> {
        let mut line = format!("  {name:<42}");
        let mut record = vec![name.to_string()];
        for p in TABLE_PERCENTILES {
            line += &format!(" {:>9.1}", at_us(h, p));
            record.push(at_us(h, p).to_string());
        }
        record.push(h.len().to_string());
        println!("{line}");
        csv.write_record(&record)?;
        Ok(())
    };
    for &(name, p) in &modes {
        row(&format!("{name}: servod wake-up latency"), &p.wake)?;
        if let Some(ct) = &p.cyclictest {
            row(&format!("{name}: cyclictest latency (same run)"), &ct.hist)?;
        }
        row(&format!("{name}: servod compute (wake → sent)"), &p.compute)?;
        row(&format!("{name}: frame publish → command sent"), &p.sent)?;
        row(&format!("{name}: frame publish → command read, polling"), &p.polled)?;
        row(&format!("{name}: frame publish → command received, event"), &p.received)?;
    }
    row("iceoryx2 ping-pong one-way", &floor)?;
    for &(name, p) in &modes {
        if let Some(ct) = &p.cyclictest {
            let mut ratio = format!("  {:<42}", format!("{name}: wake-up servod / cyclictest"));
            for q in TABLE_PERCENTILES {
                ratio += &format!(" {:>9.2}", at_us(&p.wake, q) / at_us(&ct.hist, q));
            }
            println!("{ratio}");
            for (what, h) in [("read, polling", &p.polled), ("received, event", &p.received)] {
                let mut diff = format!("  {:<42}", format!("{name}: {what} − cyclictest, µs"));
                for q in TABLE_PERCENTILES {
                    diff += &format!(" {:>9.1}", at_us(h, q) - at_us(&ct.hist, q));
                }
                println!("{diff}");
            }
            println!(
                "  {name}: cyclictest {} samples, {} beyond its 20 ms histogram, max {} µs",
                ct.hist.len(),
                ct.overflows,
                ct.max_us
            );
        }
    }
    std::fs::write(out.join("summary.csv"), csv.into_inner()?)?;
    let mut series: Vec<(String, &Histogram<u64>)> = Vec::new();
    for &(name, p) in &modes {
        series.push((format!("{name}: servod wake-up"), &p.wake));
        if let Some(ct) = &p.cyclictest {
            series.push((format!("{name}: cyclictest"), &ct.hist));
        }
        series.push((format!("{name}: publish → command read, polling"), &p.polled));
        series.push((format!("{name}: publish → command received, event"), &p.received));
    }
    series.push(("iceoryx2 one-way".to_string(), &floor));
    let named: Vec<(&str, &Histogram<u64>)> = series.iter().map(|(n, h)| (n.as_str(), *h)).collect();
    let svg = latency::percentile_plot(
        &format!("servod at {rate} Hz by trigger, vs cyclictest, {duration} s each"),
        &named,
    );
    std::fs::write(out.join("latency.svg"), svg)?;
    println!(
        "  written: {}/{{summary.csv, latency.svg}}, {}/{{{}}}/{{servod.hlog, cyclictest.txt, servod.log}}",
        out.display(),
        out.display(),
        modes.iter().map(|(n, _)| *n).collect::<Vec<_>>().join(",")
    );
    Ok(ExitCode::SUCCESS)
}

/// servod with `trigger`, fed frames at the frame rate (each announced on the frame event),
/// with cyclictest beside it at the loop's interval.
fn phase(s: &Settings, trigger: Trigger, spin_us: f64, prefix: &str, out: &Path) -> anyhow::Result<Phase> {
    std::fs::create_dir_all(out)?;
    let scenario = Scenario::default_demo();
    let services = servod::config::ServicesSection::under(prefix);
    let cfg_path = write_config(s, &scenario, &services, trigger, spin_us, out)?;
    let hlog = out.join("servod.hlog");
    let node = ports::node("servo-bench")?;
    let p = Duration::from_secs(3);
    let frames = ports::publisher(&ports::latest_value_service::<FeatureFrame>(
        &node,
        &services.frames,
        p,
    )?)?;
    let arrived = ports::frame_notifier(&node, &services.frames, p)?;
    let commands = ports::latest_subscriber(&ports::latest_value_service::<VelocityCommand>(
        &node,
        &services.commands,
        p,
    )?)?;
    let status = ports::latest_subscriber(&ports::latest_value_service::<Status>(&node, &services.status, p)?)?;
    let sent_event = ports::event_service(&node, &ports::command_event_name(&services.commands), p)?
        .listener_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("creating the command-event listener: {e:?}"))?;
    // SAFETY: the descriptor stays open as long as the listener, which outlives the loop.
    let sent_fd = unsafe { iceoryx2::prelude::FileDescriptorBased::file_descriptor(&sent_event).native_handle() };
    let duration = s.duration;

    let mut ct_child = if s.cyclictest {
        Some(start_cyclictest(s, out)?)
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

    // Frames at the frame rate; commands answering them timed here, in another process, by
    // two readers taking turns frame by frame in the same run: after an odd frame this thread
    // polls the command subscriber until the answer is there ("read, polling": when a robot
    // driver could have it, with no wake-up of its own); after an even one it sleeps on
    // servod's command event (`run.notify_commands`) with ppoll, as an event-driven driver
    // would ("received, event": one more wake-up, of this process). "sent" is servod's own
    // send stamp, same clock. A 1 ns timer slack keeps the waits' deadlines exact.
    // SAFETY: prctl on the calling thread with an integer argument.
    unsafe {
        libc::prctl(libc::PR_SET_TIMERSLACK, 1u64);
    }
    // With --priority, this thread (camera and driver in one) runs SCHED_FIFO one level below
    // servod, as a tracker's publisher and a robot driver would: else any ordinary process
    // may preempt it between a frame's stamp and its notification, or delay its wake-up on
    // the command, and the figures would time the machine's other load.
    let _fifo = s.priority.map(|p| FifoGuard::enter((p - 1).max(1)));
    let desired = scenario.desired_pixels();
    let mut stamps: Vec<u64> = Vec::with_capacity((s.frame_rate * duration * 1.5) as usize + 16);
    let mut answered: Vec<bool> = Vec::with_capacity(stamps.capacity());
    let (mut received, mut polled, mut sent) = (latency::histogram(), latency::histogram(), latency::histogram());
    // Polling for an answer ends at the latest this long after the frame.
    let poll_limit_ns = 2_000_000u64;
    let mut last_status = None;
    let t0 = Instant::now();
    let mut next_frame = Instant::now();
    while t0.elapsed() < Duration::from_secs_f64(duration + 0.5) {
        if Instant::now() >= next_frame && t0.elapsed() < Duration::from_secs_f64(duration - 0.2) {
            let seq = stamps.len() as u64 + 1;
            // A regular camera that is not synchronised with servod: the frame period is a
            // little longer than 1 / frame_rate, so the frames' phase in servod's period sweeps
            // it 7 times over the run (a period that is a multiple of servod's would fix the
            // phase, and with it the timer mode's median).
            let drift = 7.0 / (s.rate * s.frame_rate * duration);
            next_frame = t0 + Duration::from_secs_f64(seq as f64 * (1.0 / s.frame_rate + drift));
            let mut f = moving_frame(&desired, seq);
            f.capture_stamp_ns = now_ns();
            f.publish_stamp_ns = f.capture_stamp_ns;
            stamps.push(f.publish_stamp_ns);
            answered.push(false);
            let _ = frames.send_copy(f);
            let _ = arrived.notify();
        }
        let newest = stamps.len();
        let polling = newest % 2 == 1 && !answered[newest - 1];
        loop {
            while let Ok(Some(c)) = commands.receive() {
                let now = now_ns();
                let i = c.frame_seq as usize;
                if i >= 1 && i <= stamps.len() && !answered[i - 1] {
                    answered[i - 1] = true;
                    let h = if i % 2 == 1 { &mut polled } else { &mut received };
                    record_answer(h, &mut sent, stamps[i - 1], now, c.stamp_ns);
                }
            }
            if !polling || answered[newest - 1] || now_ns() > stamps[newest - 1] + poll_limit_ns {
                break;
            }
            std::hint::spin_loop();
        }
        while let Ok(Some(st)) = status.receive() {
            last_status = Some(*st);
        }
        // Until the next frame is due (or 1 ms), or servod announces a command.
        let until = next_frame
            .saturating_duration_since(Instant::now())
            .min(Duration::from_millis(1));
        if servod_ipc::clock::wait_readable_until(sent_fd, now_ns() + until.as_nanos() as u64) {
            let _ = sent_event.try_wait(|_| {});
        }
    }
    let (servod_exit, cpu_s) = wait_with_cpu(&mut servod, Duration::from_secs(10));
    while let Ok(Some(st)) = status.receive() {
        last_status = Some(*st);
    }
    let cyclictest = match ct_child.as_mut() {
        Some(c) => {
            servod::command_line::wait_or_kill(c, Duration::from_secs(duration as u64 + 30));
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
        polled,
        received,
        cyclictest,
        status: last_status.unwrap_or_default(),
        frames: (answered.iter().filter(|a| **a).count(), stamps.len()),
        cpu_s,
    })
}

/// Frame `seq`: the desired image moved along a slow circle, so that every frame differs.
fn moving_frame(desired: &servod::core::PointSet, seq: u64) -> FeatureFrame {
    let k = seq as f64 * 0.01;
    let mut moved = *desired;
    moved
        .xy
        .iter_mut()
        .for_each(|p| *p += Vector2::new(15.0 * k.sin(), 10.0 * k.cos()));
    frame_to_wire(seq, desired.len, &moved)
}

/// One frame's answer: publish → this reader (`reader`), publish → servod's send stamp (`sent`).
fn record_answer(reader: &mut Histogram<u64>, sent: &mut Histogram<u64>, published_ns: u64, now_ns: u64, sent_ns: u64) {
    reader.saturating_record(now_ns.saturating_sub(published_ns).max(1));
    sent.saturating_record(sent_ns.saturating_sub(published_ns).max(1));
}
