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
    /// Checks the configured d̂* against the paper's stability bound with exact intrinsics
    /// (Theorem 2, eq. 51). Calibration-error conditions are not implemented yet.
    Analyze {
        /// RON configuration.
        #[arg(long)]
        config: PathBuf,
        /// Vision angle ψ in degrees (default: from Â and the image size).
        #[arg(long)]
        vision_angle: Option<f64>,
        /// The true d*, metres, if known.
        #[arg(long)]
        d_star_true: Option<f64>,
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
        Command::Analyze {
            config,
            vision_angle,
            d_star_true,
        } => {
            let cfg = servod::config::load(&config)?;
            let gamma = match vision_angle {
                Some(deg) => {
                    anyhow::ensure!(deg > 0.0 && deg < 90.0, "--vision-angle must be in (0, 90) degrees");
                    deg.to_radians().tan()
                }
                None => servod::analysis::vision_tangent(&cfg.controller.camera, cfg.image_size),
            };
            let (lo, hi) = servod::analysis::d_star_ratio_interval(gamma);
            let d_hat = cfg.controller.d_hat_star;
            println!(
                "vision angle ψ = {:.2}°, γ̄ = tan ψ = {gamma:.4}, g²(γ̄) = {:.4} (eq. 39)",
                gamma.atan().to_degrees(),
                servod::analysis::g_squared(gamma)
            );
            println!("Theorem 2 with exact intrinsics (eq. 51): {lo:.3} < d̂*/d* < {hi:.3}");
            println!(
                "d̂* = {d_hat} m is inside the bound for {:.3} m < d* < {:.3} m",
                d_hat / hi,
                d_hat / lo
            );
            if let Some(d) = d_star_true {
                let nu = d_hat / d;
                let ok = lo < nu && nu < hi;
                println!(
                    "with d* = {d} m: d̂*/d* = {nu:.3} — {}",
                    if ok { "inside the bound" } else { "OUTSIDE the bound" }
                );
                if !ok {
                    return Ok(ExitCode::from(1));
                }
            }
            println!(
                "not checked: calibration errors (Corollary 1, eqs. 40–49) and the field of view during the motion"
            );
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
