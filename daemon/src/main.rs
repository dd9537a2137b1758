//! The `servod` binary: a thin layer of argument parsing and presentation over the library.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};

/// Accounts for (and pools) the real-time thread's allocations; see `runtime::alloc`.
#[global_allocator]
static ALLOCATOR: servod::runtime::alloc::ServodAllocator = servod::runtime::alloc::ServodAllocator;

#[derive(Parser)]
#[command(
    name = "servod",
    version,
    about = "2½D visual-servoing controller (Malis, Chaumette & Boudet 1999)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Replays recorded frames through the control pipeline and prints the commands.
    Replay {
        /// RON configuration.
        #[arg(long)]
        config: PathBuf,
        /// FRAMES.csv: seq,stamp_ns,u0,v0,...
        #[arg(long)]
        frames: PathBuf,
        /// COMMANDS.csv to write (stdout when absent).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Runs the real-time loop: frames in, velocity commands out, until SIGINT/SIGTERM.
    Run {
        /// RON configuration (re-read on SIGHUP).
        #[arg(long)]
        config: PathBuf,
        /// Print a status line every second.
        #[arg(long)]
        verbose: bool,
        /// Stop by itself after this many seconds.
        #[arg(long)]
        duration_s: Option<f64>,
        /// Write the loop's histograms to this HDR interval log (V2, tags wakeup, compute,
        /// frame_age, publish_to_send, period; ns).
        #[arg(long)]
        histogram_log: Option<PathBuf>,
    },
    /// Validates a configuration and prints it.
    CheckConfig {
        /// RON configuration.
        #[arg(long)]
        config: PathBuf,
    },
}

fn run() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse();
    match cli.command {
        Command::Run {
            config,
            verbose,
            duration_s,
            histogram_log,
        } => {
            let duration = duration_s.map(std::time::Duration::from_secs_f64);
            servod::runtime::run(&servod::runtime::RunOptions {
                config_path: config,
                verbose,
                duration,
                histogram_log,
            })?;
        }
        Command::CheckConfig { config } => {
            let cfg = servod::config::load(&config)?;
            println!("{cfg}");
        }
        Command::Replay { config, frames, out } => {
            let cfg = servod::config::load(&config)?;
            let frames = servod::replay::read_frames(&frames, cfg.controller.desired_px.len)?;
            let commands = servod::replay::run(&cfg, &frames);
            // Everything is computed before anything is written: a failure leaves no partial file.
            let mut buf = Vec::with_capacity(frames.len() * 160);
            servod::replay::write_commands(&mut buf, &frames, &commands)?;
            match out {
                Some(p) => std::fs::write(&p, &buf).with_context(|| format!("writing {}", p.display()))?,
                None => std::io::stdout().lock().write_all(&buf)?,
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    match run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("servod: {e:#}");
            ExitCode::from(2)
        }
    }
}
