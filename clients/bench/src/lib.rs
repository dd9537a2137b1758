//! servo-bench: latency and jitter benchmarking of servod against cyclictest and a raw
//! iceoryx2 ping-pong (`latency`), and a fault-injecting soak of the whole chain (`soak`).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use servod_cell::cell::Arm;

pub mod figures;
mod latency;
mod ping_pong;
mod processes;
mod soak;
mod soak_cell;
mod soak_faults;
mod soak_rig;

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
        /// A third run, frame-triggered with `run.spin_us` at this value (µs; 0: no third run).
        #[arg(long, default_value_t = 100.0)]
        spin_us: f64,
        /// servod's `run.cpu_dma_latency_us` (none: servod leaves it; cyclictest, when it
        /// runs, holds 0 itself, which then applies to the whole machine).
        #[arg(long)]
        cpu_dma_latency_us: Option<u32>,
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
        /// Which cell: `mock` (mock-robot, mock-tracker) or `franka-sim` (the real cell:
        /// franka-sim, the Franka bridge, servod-vision).
        #[arg(long, value_enum, default_value_t = Arm::Mock)]
        cell: Arm,
        /// Seconds.
        #[arg(long, default_value_t = 60.0)]
        duration: f64,
        /// Random seed for the fault schedule.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Mean seconds between faults (default 5 for the mock cell, 15 for the real one:
        /// a fault every 10–30 s).
        #[arg(long)]
        fault_every: Option<f64>,
        /// Keep the logs here (default: a temporary directory, removed).
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

/// servo-bench's command line (after [`servod_cell::roles::dispatch`] found no role to play).
pub fn main() -> ExitCode {
    servod::command_line::run("servo-bench", std::env::args_os(), run)
}

fn run(args: Args) -> anyhow::Result<ExitCode> {
    match args.command {
        Cmd::Pong { prefix } => ping_pong::pong(&prefix),
        Cmd::Latency {
            rate,
            duration,
            priority,
            cpu,
            frame_rate,
            pings,
            no_cyclictest,
            spin_us,
            cpu_dma_latency_us,
            out,
        } => latency::latency_bench(
            processes::Settings {
                rate,
                duration,
                priority,
                cpu,
                frame_rate,
                cyclictest: !no_cyclictest,
                spin_us,
                cpu_dma_latency_us,
            },
            pings,
            &out,
        ),
        Cmd::Soak {
            cell,
            duration,
            seed,
            fault_every,
            out,
        } => match cell {
            Arm::Mock => soak::soak(duration, seed, fault_every.unwrap_or(5.0), out),
            Arm::FrankaSim => soak_cell::soak_franka(duration, seed, fault_every.unwrap_or(15.0), out),
        },
    }
}
