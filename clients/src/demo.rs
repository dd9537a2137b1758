//! servo-demo: the whole chain in one command. Starts mock-robot, mock-tracker and servod as
//! separate processes on a scenario (the built-in one: a large displacement with coarse
//! calibration), shows progress, stops on convergence or a time limit, prints a summary and
//! writes an SVG of the points' image trajectories. Ctrl-C stops every process cleanly.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use clap::Parser;

/// servod's allocator, for when this executable runs the `servod` role (it counts the
/// loop thread's allocations that the summary reports).
use crate::cell::{Cell, Monitor, Role};
use crate::franka::{BridgeSummary, FrankaSetup, FrankaSim};
use crate::report;
use servod_sim::scenario::Scenario;

#[derive(Parser)]
#[command(
    name = "servo-demo",
    about = "servod, mock-robot and mock-tracker on a simulated cell"
)]
struct Args {
    /// Scenario file (default: the built-in large displacement with coarse calibration).
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Give up after this many seconds.
    #[arg(long, default_value_t = 60.0)]
    timeout_s: f64,
    /// Converged when every point is within this many pixels of its desired position for a second.
    #[arg(long, default_value_t = 0.5)]
    tolerance_px: f64,
    /// The directory the plots are written to (`trajectories.svg`, and `flange.svg` with
    /// `--cell franka-sim`); created if missing.
    #[arg(long, default_value = "servo-demo-out")]
    out: PathBuf,
    /// Keep the working directory (configs and process logs) and print its path.
    #[arg(long)]
    keep: bool,
    /// No progress lines.
    #[arg(long)]
    quiet: bool,
    /// Use the built-in non-planar scenario: twelve marks on three planes from the paper's
    /// Table I displacement (virtual plane through marks 0, 1, 2).
    #[arg(long, conflicts_with = "scenario")]
    twelve_marks: bool,
    /// Who plays the camera: `mock` (mock-tracker: exact projections plus noise) or `vision`
    /// (servod-vision renders the printed board from the robot's pose and detects its tags;
    /// needs the Python environment of README's install step).
    #[arg(long, default_value = "mock", value_parser = ["mock", "vision"])]
    tracker: String,
    /// The board file for `--tracker vision`.
    #[arg(long)]
    board: Option<PathBuf>,
    /// Hide a tag in the rendered images for a while: TAG_ID:START_S:DURATION_S (`--tracker vision`).
    #[arg(long)]
    occlude: Vec<String>,
    /// Print the built-in scenario (RON) and exit: a starting point for your own.
    #[arg(long)]
    print_scenario: bool,
    /// The arm: `mock` (mock-robot) or `franka-sim` (franka-sim, a simulated FR3 behind
    /// libfranka's own protocol on 127.0.0.1, driven by servod's Franka bridge; the camera is
    /// then servod-vision; needs README's `.venv-franka`).
    #[arg(long, default_value = "mock", value_parser = ["mock", "franka-sim"])]
    cell: String,
}

/// servo-demo's command line (after [`crate::roles::dispatch`] found no role to play).
pub fn main() -> ExitCode {
    crate::run_cli("servo-demo", std::env::args_os(), run)
}

fn run(args: Args) -> anyhow::Result<ExitCode> {
    let franka = args.cell == "franka-sim";
    let tolerance_px = args.tolerance_px;
    let vision = args.tracker == "vision" || franka;
    let board_file = args.board.clone().unwrap_or_else(crate::vision::shipped_board_file);
    let scenario = match &args.scenario {
        Some(p) => Scenario::load(p)?,
        None if args.twelve_marks => Scenario::twelve_marks_table_i(),
        None if vision => crate::vision::scenario(&crate::vision::Board::load(&board_file)?),
        None => Scenario::default_demo(),
    };
    if args.print_scenario {
        println!(
            "{}",
            ron::ser::to_string_pretty(&scenario, ron::ser::PrettyConfig::default())?
        );
        return Ok(ExitCode::SUCCESS);
    }
    let stop = crate::stop_flag()?;
    let dir = tempfile::Builder::new().prefix("servo-demo-").tempdir()?;
    let prefix = format!("servo-demo/{}", std::process::id());
    let mut cell = Cell::new(&scenario, dir.path(), &prefix)?;
    if vision {
        // Images with 0.5 px of blur and 1 grey level of noise, as a decent camera gives.
        cell.use_vision(&board_file, 0.5, 1.0)?;
        for o in &args.occlude {
            cell.extra[Role::Tracker as usize].extend(["--occlude".to_string(), o.clone()]);
        }
    }
    let setup = franka.then(|| FrankaSetup::for_scenario(&scenario));
    let mut sim = None;
    if let Some(setup) = &setup {
        cell.use_franka(setup)?;
    }
    println!("servo-demo: {}", scenario.description);
    let displacement = scenario.initial.pose().inverse() * scenario.desired.pose();
    println!(
        "  displacement to the goal: {:.3} m, {:.1}°",
        displacement.translation.vector.norm(),
        displacement.rotation.angle().to_degrees()
    );
    let s = &cell.services;
    let safety = scenario.servod_config_file(s.section(), Scenario::demo_law())?.safety;
    let fastest = fastest_move(&displacement, &safety);
    println!(
        "  the fastest move servod's limits allow: {:.2} s ({:.2} s for the translation, {:.2} s for the rotation, rest to rest)",
        fastest.0.max(fastest.1),
        fastest.0,
        fastest.1
    );
    println!(
        "  processes: {}, {} ({} Hz camera), servod (1 kHz) on services {prefix}/*",
        if franka {
            "franka-sim (127.0.0.1:1337), the Franka bridge"
        } else {
            "mock-robot"
        },
        if vision { "servod-vision" } else { "mock-tracker" },
        scenario.frame_rate_hz
    );
    let mut monitor = Monitor::new(&cell.services, scenario.target.len())?;
    if franka {
        sim = Some(FrankaSim::start(dir.path(), Duration::from_secs(60))?);
        cell.start(Role::Robot)?;
        let moved = wait_for_start(&mut monitor, &scenario, Duration::from_secs(60));
        anyhow::ensure!(
            moved,
            "the Franka bridge did not reach its start pose; see {}",
            cell.dir.display()
        );
        println!("  the FR3 is at its start configuration; the camera is at the scenario's initial pose");
    } else {
        cell.start(Role::Robot)?;
    }
    cell.start(Role::Tracker)?;
    cell.start(Role::Servod)?;

    let t0 = Instant::now();
    let (mut within_since, mut converged_at) = (None::<Instant>, None::<(f64, u64)>);
    let mut last_print = Instant::now() - Duration::from_secs(1);
    let mut initial_error = None;
    let mut path = Vec::new();
    let outcome = loop {
        std::thread::sleep(Duration::from_millis(10));
        monitor.poll();
        if let (Some(p), Some(setup)) = (monitor.camera_pose(), &setup) {
            let flange = p * setup.true_hand_eye.inverse();
            path.push((t0.elapsed().as_secs_f64(), flange.translation.vector));
        }
        let err_px = monitor.pixel_error(&scenario);
        initial_error = initial_error.or(err_px);
        let now = Instant::now();
        match err_px {
            Some(e) if e < tolerance_px => {
                let since = *within_since.get_or_insert(now);
                if converged_at.is_none() {
                    converged_at = Some((
                        since.duration_since(t0).as_secs_f64(),
                        monitor.last_status.map_or(0, |s| s.frames_used),
                    ));
                }
                if now.duration_since(since) >= Duration::from_secs(1) {
                    break "converged";
                }
            }
            _ => {
                within_since = None;
                converged_at = None;
            }
        }
        if !args.quiet && now.duration_since(last_print) >= Duration::from_millis(500) {
            last_print = now;
            match monitor.last_status {
                Some(s) => println!(
                    "  t={:5.1}s  max point error {:>7}  {}",
                    t0.elapsed().as_secs_f64(),
                    err_px.map_or("(out)".into(), |e| format!("{e:.2}px")),
                    report::one_line(&s)
                ),
                None => println!("  t={:5.1}s  waiting for servod…", t0.elapsed().as_secs_f64()),
            }
        }
        if stop.load(Ordering::Relaxed) {
            break "interrupted";
        }
        if t0.elapsed().as_secs_f64() > args.timeout_s {
            break "time limit";
        }
        // A process that died ends the demo, and says which (its log says why).
        if let Some(role) = [Role::Servod, Role::Robot, Role::Tracker]
            .into_iter()
            .find(|r| !cell.is_running(*r))
        {
            break match role {
                Role::Servod => "servod exited",
                Role::Robot if franka => "the Franka bridge exited",
                Role::Robot => "mock-robot exited",
                Role::Tracker => "the tracker exited",
            };
        }
    };
    monitor.poll();
    let final_error = monitor.pixel_error(&scenario);
    let status = monitor.last_status;
    let exits = cell.stop_all();

    println!("\nservo-demo: {outcome} after {:.1} s", t0.elapsed().as_secs_f64());
    if let Some((t, frames)) = converged_at.filter(|_| outcome == "converged") {
        println!(
            "  converged (every point within {} px) at t = {t:.1} s, after {frames} camera frames: {:.2}× the fastest move",
            tolerance_px,
            t / fastest.0.max(fastest.1)
        );
    }
    println!(
        "  point error: initial {}, final {}",
        initial_error.map_or("n/a".into(), |e| format!("{e:.1} px")),
        final_error.map_or("n/a".into(), |e| format!("{e:.3} px"))
    );
    if let Some(s) = status {
        println!(
            "  servod: {} cycles, {} overruns, frames {} seen / {} used, final ‖e‖ {:.3e}",
            s.cycles, s.overruns, s.frames_seen, s.frames_used, s.error_norm
        );
        println!("  latency (servod's own histograms):");
        for line in report::stats_table(&s).lines() {
            println!("    {line}");
        }
        let rejected: u64 = s.reason_counts.iter().sum();
        println!(
            "  faults: {rejected} frames rejected, loop-thread heap allocations {}",
            s.rt_heap_allocations
        );
        print!("  {}", report::compensation_line(&s));
        println!("  {}", report::normal_star(&s));
    }
    let mut franka_errors = 0;
    if franka {
        drop(sim.take());
        match BridgeSummary::load(&cell.bridge_stats(1)) {
            Ok(b) => {
                franka_errors = b.error_count();
                println!(
                    "  Franka bridge: {} cycles at 1 kHz, own work per cycle p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs; {} late cycles",
                    b.cycles, b.callback_us_p50, b.callback_us_p99, b.callback_us_max, b.late_cycles
                );
                println!(
                    "  Franka errors (reflexes, communication): {franka_errors} {:?}; commands obeyed {}, refused {:?}",
                    b.franka_errors, b.accepted, b.refused
                );
            }
            Err(e) => {
                franka_errors = u64::MAX;
                println!("  Franka bridge: no summary ({e})");
            }
        }
    }
    let clean = exits.iter().all(|e| e.is_some_and(|s| s.success()));
    println!("  processes stopped cleanly: {}", if clean { "yes" } else { "no" });
    for ((name, role), exit) in [
        ("servod", Role::Servod),
        ("tracker", Role::Tracker),
        ("robot driver", Role::Robot),
    ]
    .iter()
    .zip(&exits)
    {
        if let Some(e) = exit.filter(|e| !e.success()) {
            let log = cell.log(*role, 1);
            let tail: Vec<&str> = log.lines().rev().take(3).collect();
            println!("    {name}: {e}; its last words:");
            for line in tail.iter().rev() {
                println!("      {line}");
            }
        }
    }
    if franka && !path.is_empty() {
        let axis = |k: usize| -> Vec<(f64, f64)> { path.iter().map(|(t, p)| (*t, p[k] * 1000.0)).collect() };
        let svg = servod_sim::svg::time_series(
            "servo-demo: the flange's position in the scenario's world (mm)",
            "time (s)",
            &[
                ("x".to_string(), axis(0)),
                ("y".to_string(), axis(1)),
                ("z".to_string(), axis(2)),
            ],
        );
        std::fs::create_dir_all(&args.out)?;
        let file = args.out.join("flange.svg");
        std::fs::write(&file, svg)?;
        println!("  flange path: {}", file.display());
    }
    let desired: Vec<(f64, f64)> = {
        let d = scenario.desired_pixels();
        (0..d.len).map(|i| (d.xy[i].x, d.xy[i].y)).collect()
    };
    let svg = servod_sim::svg::image_trajectories(
        scenario.camera.width as f64,
        scenario.camera.height as f64,
        &monitor.tracks,
        &desired,
        &format!("servo-demo: image trajectories ({outcome})"),
    );
    std::fs::create_dir_all(&args.out)?;
    let file = args.out.join("trajectories.svg");
    std::fs::write(&file, svg)?;
    println!("  image trajectories: {}", file.display());
    if args.keep {
        let kept = dir.keep();
        println!("  configuration and logs kept in {}", kept.display());
    }
    Ok(if outcome == "converged" && franka_errors == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

/// Waits until the robot reports the camera at the scenario's initial pose (the bridge has
/// moved the arm to its start configuration and anchored the world there).
fn wait_for_start(monitor: &mut Monitor, scenario: &Scenario, patience: Duration) -> bool {
    let want = scenario.initial.pose();
    let deadline = Instant::now() + patience;
    while Instant::now() < deadline {
        monitor.poll();
        if let Some(p) = monitor.camera_pose() {
            let d = want.inverse() * p;
            if d.translation.vector.norm() < 2e-3 && d.rotation.angle() < 0.5f64.to_radians() {
                return true;
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    false
}

/// Rest to rest along a straight line of length `d` at most speed `v` and acceleration `a`
/// (None: unlimited): accelerate, cruise, brake (or accelerate and brake when `d` is too short
/// to reach `v`), s.
pub fn rest_to_rest_time(d: f64, v: f64, a: Option<f64>) -> f64 {
    match a {
        None => d / v,
        Some(a) if d * a >= v * v => d / v + v / a,
        Some(a) => 2.0 * (d / a).sqrt(),
    }
}

/// The least time servod's limits allow for a displacement of the camera (its own initial
/// frame), translation and rotation each taken alone along a straight line: the per-axis
/// limits scaled to the line's direction (servod keeps the direction when it saturates), and
/// the norm limits. The cell cannot converge faster than the larger of the two.
pub fn fastest_move(d: &nalgebra::Isometry3<f64>, safety: &servod::config::SafetySection) -> (f64, f64) {
    let along = |x: nalgebra::Vector3<f64>, per_axis: f64, norm: Option<f64>, accel: Option<f64>| -> f64 {
        let len = x.norm();
        if len == 0.0 {
            return 0.0;
        }
        let widest = x.iter().fold(0.0f64, |m, c| m.max(c.abs())) / len;
        let v = (per_axis / widest).min(norm.unwrap_or(f64::INFINITY));
        rest_to_rest_time(len, v, accel.map(|a| a / widest))
    };
    (
        along(
            d.translation.vector,
            safety.max_linear,
            safety.max_linear_norm,
            safety.max_linear_accel,
        ),
        along(
            d.rotation.scaled_axis(),
            safety.max_angular,
            safety.max_angular_norm,
            safety.max_angular_accel,
        ),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The closed form against a direct simulation: full acceleration while the remaining
    /// distance exceeds the braking distance, then full braking.
    #[test]
    fn the_rest_to_rest_time_is_that_of_a_simulated_bang_coast_bang_move() {
        for (d, v, a) in [(0.9, 0.25, 2.0), (0.01, 0.25, 2.0), (1.2, 0.8, 6.0), (0.05, 0.8, 0.5)] {
            let dt = 1e-6;
            let (mut x, mut s, mut t) = (0.0f64, 0.0f64, 0.0f64);
            while x < d {
                let braking = s * s / (2.0 * a);
                s = if d - x <= braking {
                    (s - a * dt).max(1e-9)
                } else {
                    (s + a * dt).min(v)
                };
                x += s * dt;
                t += dt;
            }
            let closed = rest_to_rest_time(d, v, Some(a));
            assert!(
                (t - closed).abs() < 1e-3,
                "{d} {v} {a}: simulated {t}, closed form {closed}"
            );
        }
        assert_eq!(rest_to_rest_time(1.0, 0.5, None), 2.0);
    }
}
