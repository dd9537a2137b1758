//! What servo-demo prints and draws at the end of a run: the outcome, servod's own figures,
//! the Franka bridge's summary, the processes' exits, and the SVG plots.

use ipc_types::Status;
use servoctl::report;
use servod_sim::scenario::Scenario;

use super::{Args, Watched};
use crate::cell::{Cell, Role};
use crate::franka::BridgeSummary;
use crate::monitor::Monitor;

/// The run's outcome, its point errors, and servod's own figures.
pub(super) fn summarize(
    watched: &Watched,
    final_error: Option<f64>,
    status: Option<&Status>,
    fastest: (f64, f64),
    tolerance_px: f64,
) {
    println!("\nservo-demo: {} after {:.1} s", watched.outcome, watched.elapsed_s);
    if let Some((t, frames)) = watched.converged_at.filter(|_| watched.outcome == "converged") {
        let least = fastest.0.max(fastest.1);
        println!(
            "  converged (every point within {} px) at t = {t:.1} s, after {frames} camera frames: {:.2}× the fastest move",
            tolerance_px,
            t / least
        );
        if let Some(m) = watched.moving_at {
            println!(
                "  from the first motion (t = {m:.2} s, after the processes started): {:.2} s, {:.2}× the fastest move",
                t - m,
                (t - m) / least
            );
        }
        println!(
            "  overshoot: {:.2} px at most (a point past its goal along its final approach)",
            watched.overshoot.worst_px
        );
    }
    println!(
        "  point error: initial {}, final {}",
        watched.initial_error.map_or("n/a".into(), |e| format!("{e:.1} px")),
        final_error.map_or("n/a".into(), |e| format!("{e:.3} px"))
    );
    let Some(s) = status else {
        return;
    };
    println!(
        "  servod: {} cycles, {} overruns, frames {} seen / {} used, final ‖e‖ {:.3e}",
        s.cycles, s.overruns, s.frames_seen, s.frames_used, s.error_norm
    );
    println!("  latency (servod's own histograms):");
    for line in report::stats_table(s).lines() {
        println!("    {line}");
    }
    let rejected: u64 = s.reason_counts.iter().sum();
    let why: Vec<String> = s
        .reason_counts
        .iter()
        .zip(ipc_types::reason::NAMES)
        .filter(|(n, _)| **n > 0)
        .map(|(n, name)| format!("{name} {n}"))
        .collect();
    let why = if why.is_empty() {
        String::new()
    } else {
        format!(" ({})", why.join(", "))
    };
    println!(
        "  faults: {rejected} frames rejected{why}, loop-thread heap allocations {}",
        s.rt_heap_allocations
    );
    print!("  {}", report::compensation_line(s));
    println!("  {}", report::normal_star(s));
}

/// The Franka bridge's own summary; returns its count of reflexes and unrecovered errors
/// (`u64::MAX` without a summary).
pub(super) fn summarize_bridge(cell: &Cell) -> u64 {
    match BridgeSummary::load(&cell.bridge_stats(1)) {
        Ok(b) => {
            if let Some(r) = b.realtime_factor() {
                // franka-sim's physics keeps real time; its state stream runs as often as it
                // gets a core, and the bridge's follower steps by the time that passed
                // (`--follow-wall-clock`), so the arm keeps the cell's clock either way.
                println!("  franka-sim's state stream ran at {r:.2} of its 1 kHz in the motions (the follower keeps real time)");
            }
            let errors = b.error_count();
            let unrecovered = b.link_error_count().saturating_sub(b.recoveries);
            println!(
                "  Franka bridge: {} cycles at 1 kHz, own work per cycle p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs; {} late cycles",
                b.cycles, b.callback_us_p50, b.callback_us_p99, b.callback_us_max, b.late_cycles
            );
            println!(
                "  Franka errors (reflexes, communication): {errors} {:?}; commands obeyed {}, refused {:?}",
                b.franka_errors, b.accepted, b.refused
            );
            b.reflex_count() + unrecovered
        }
        Err(e) => {
            println!("  Franka bridge: no summary ({e})");
            u64::MAX
        }
    }
}

/// servod-vision's own account of its frames: the time it adds to the camera's, apart from
/// the renderer's and from the latency the sim models.
pub(super) fn summarize_tracker(cell: &Cell) {
    match crate::vision::TrackerSummary::from_log(&cell.log(Role::Tracker, 1)) {
        Some(t) => println!(
            "  servod-vision: {} frames; image in hand -> on the bus {:.2} ms p50, {:.2} ms p99 (tracking {:.2} ms p50); \
             the renderer {:.2} ms p50; capture -> publication {:.1} ms p50 with {:.0} ms of camera latency modelled",
            t.frames,
            t.processing_ms_p50,
            t.processing_ms_p99,
            t.detection_ms_p50,
            t.source_ms_p50,
            t.capture_to_publish_ms_p50,
            t.latency_ms
        ),
        None => println!("  servod-vision: no summary in its log"),
    }
}

/// Whether every process stopped cleanly, and the last words of those that did not.
pub(super) fn summarize_exits(cell: &Cell, exits: &[Option<std::process::ExitStatus>]) {
    let clean = exits.iter().all(|e| e.is_some_and(|s| s.success()));
    println!("  processes stopped cleanly: {}", if clean { "yes" } else { "no" });
    for ((name, role), exit) in [
        ("servod", Role::Servod),
        ("tracker", Role::Tracker),
        ("robot driver", Role::Robot),
    ]
    .iter()
    .zip(exits)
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
}

/// The image trajectories, and with franka-sim the flange's path, as SVG in `--out`.
pub(super) fn write_plots(
    args: &Args,
    scenario: &Scenario,
    monitor: &Monitor,
    watched: &Watched,
    franka: bool,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(&args.out)?;
    if franka && !watched.path.is_empty() {
        let axis = |k: usize| -> Vec<(f64, f64)> { watched.path.iter().map(|(t, p)| (*t, p[k] * 1000.0)).collect() };
        let svg = servod_sim::svg::time_series(
            "servo-demo: the flange's position in the scenario's world (mm)",
            "time (s)",
            &[
                ("x".to_string(), axis(0)),
                ("y".to_string(), axis(1)),
                ("z".to_string(), axis(2)),
            ],
        );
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
        &format!("servo-demo: image trajectories ({})", watched.outcome),
    );
    let file = args.out.join("trajectories.svg");
    std::fs::write(&file, svg)?;
    println!("  image trajectories: {}", file.display());
    Ok(())
}
