//! The `servoctl` command line: look at and prepare a running servod, through its services
//! only (status, the current frame, teaching the desired points into a configuration).

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::report;
use clap::{Parser, Subcommand};
use ipc_types::{services, FeatureFrame, Status};
use servod_ipc::ports;

#[derive(Parser)]
#[command(name = "servoctl", about = "Inspect and teach a running servod")]
struct Args {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Print servod's status once: rates, counters, percentiles.
    Status {
        /// Status service.
        #[arg(long, default_value = services::STATUS)]
        service: String,
        /// Give up after this many seconds without a status.
        #[arg(long, default_value_t = 3.0)]
        timeout_s: f64,
    },
    /// A live one-line view, refreshed five times a second, until Ctrl-C.
    Watch {
        /// Status service.
        #[arg(long, default_value = services::STATUS)]
        service: String,
        /// Stop after this many lines.
        #[arg(long)]
        count: Option<u64>,
    },
    /// Histogram summary (percentiles of every latency figure).
    Stats {
        /// Status service.
        #[arg(long, default_value = services::STATUS)]
        service: String,
        /// Give up after this many seconds without a status.
        #[arg(long, default_value_t = 3.0)]
        timeout_s: f64,
    },
    /// Capture the current frame as the desired image and write it into a configuration.
    Teach {
        /// The configuration to update (validated after the change).
        #[arg(long)]
        config: PathBuf,
        /// Frame service to capture from.
        #[arg(long, default_value = services::FRAMES)]
        frames: String,
        /// Where to write (default: the configuration itself, keeping a .bak copy).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Give up after this many seconds without a frame.
        #[arg(long, default_value_t = 3.0)]
        timeout_s: f64,
    },
}

/// servoctl's entry point: its exit code (2 on an error, with the reason on stderr).
pub fn main() -> ExitCode {
    servod::command_line::run("servoctl", std::env::args_os(), run)
}

fn wait_for<T: Copy + std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + 'static>(
    service: &str,
    timeout: Duration,
) -> anyhow::Result<T> {
    let node = ports::node("servoctl")?;
    let sub = ports::latest_subscriber(&ports::latest_value_service::<T>(
        &node,
        service,
        Duration::from_secs(3),
    )?)?;
    let t0 = Instant::now();
    loop {
        let mut last = None;
        while let Ok(Some(s)) = sub.receive() {
            last = Some(*s);
        }
        if let Some(v) = last {
            return Ok(v);
        }
        anyhow::ensure!(
            t0.elapsed() < timeout,
            "nothing on {service:?} within {:.1} s: is servod (or the tracker) running with these service names?",
            timeout.as_secs_f64()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn run(args: Args) -> anyhow::Result<ExitCode> {
    // servoctl acts as the cell's user; another user's node would leave files the cell cannot clean.
    servod_ipc::bus::check_caller_owns(&servod_ipc::bus::root())?;
    match args.command {
        Cmd::Status { service, timeout_s } => {
            let s: Status = wait_for(&service, Duration::from_secs_f64(timeout_s))?;
            print!("{}", report::full(&s));
        }
        Cmd::Stats { service, timeout_s } => {
            let s: Status = wait_for(&service, Duration::from_secs_f64(timeout_s))?;
            print!("{}", report::stats_table(&s));
        }
        Cmd::Watch { service, count } => {
            let stop = Arc::new(AtomicBool::new(false));
            signal_hook::flag::register(signal_hook::consts::SIGINT, Arc::clone(&stop))?;
            let node = ports::node("servoctl")?;
            let sub = ports::latest_subscriber(&ports::latest_value_service::<Status>(
                &node,
                &service,
                Duration::from_secs(3),
            )?)?;
            let mut lines = 0;
            let mut last_seq = 0;
            while !stop.load(Ordering::Relaxed) && count.is_none_or(|c| lines < c) {
                let mut last = None;
                while let Ok(Some(s)) = sub.receive() {
                    last = Some(*s);
                }
                match last {
                    Some(s) if s.seq != last_seq => {
                        last_seq = s.seq;
                        println!("{}", report::one_line(&s));
                    }
                    _ => println!("(no new status)"),
                }
                lines += 1;
                std::thread::sleep(Duration::from_millis(200));
            }
        }
        Cmd::Teach {
            config,
            frames,
            out,
            timeout_s,
        } => {
            let text = std::fs::read_to_string(&config).map_err(|e| anyhow::anyhow!("{}: {e}", config.display()))?;
            let current = servod::config::parse(&text, &config)?;
            let n = current.controller.desired_px.len;
            let f: FeatureFrame = wait_for(&frames, Duration::from_secs_f64(timeout_s))?;
            anyhow::ensure!(
                f.point_count as usize == n,
                "the frame has {} points, the configuration {n}",
                f.point_count
            );
            let missing: Vec<usize> = (0..n).filter(|i| (f.valid_mask >> i) & 1 == 0).collect();
            anyhow::ensure!(
                missing.is_empty(),
                "points {missing:?} are not seen: teach from a frame where every point is visible"
            );
            let pts: Vec<[f64; 2]> = (0..n).map(|i| f.points[i]).collect();
            let target = out.unwrap_or_else(|| config.clone());
            if target != config {
                std::fs::copy(&config, &target).map_err(|e| anyhow::anyhow!("{}: {e}", target.display()))?;
            }
            // Through servod's own configuration interface: only the list is replaced, the
            // file's comments stay, the previous file is kept as .bak.
            let json = serde_json::to_string(&pts)?;
            servod::config::data::set(&target, "target.desired", &json)?;
            println!(
                "taught {n} desired points from frame {} into {}",
                f.seq,
                target.display()
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}
