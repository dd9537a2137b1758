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
use crate::cell::{Arm, Cell, Role};
use crate::franka::{FrankaSetup, FrankaSim, HandEye};
use crate::least_time::fastest_move;
use crate::monitor::Monitor;
use servoctl::report;
use servod_sim::scenario::Scenario;
use summary::{summarize, summarize_bridge, summarize_exits, summarize_tracker, write_plots};

mod summary;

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
    #[arg(long, value_enum, default_value_t = Camera::Mock)]
    tracker: Camera,
    /// The target file for `--tracker vision`: a tag board (default deploy/board.ron) or
    /// marks (with `--twelve-marks`, default deploy/marks-table-i.ron).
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
    #[arg(long, value_enum, default_value_t = Arm::Mock)]
    cell: Arm,
    /// With `--cell franka-sim`: how well servod knows the camera's mount on the flange.
    /// `coarse`: off by the scenario's hand-eye error (the demo's 1 cm and 3°), with the
    /// scenario's coarse intrinsics, servod steering at λ_goal 8 at the goal;
    /// `calibrated`: as `servod-vision hand-eye` leaves it (0.4 mm, 0.05°), the intrinsics as
    /// `calibrate` leaves them (0.1 %, 0.2 px), with the higher gain that allows. Both
    /// run the stiff follower (jerk 40 m/s³, 80 rad/s³).
    #[arg(long, value_enum, default_value_t = HandEyeArg::Coarse)]
    hand_eye: HandEyeArg,
}

/// How well servod knows the camera's mount (`--hand-eye`).
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum HandEyeArg {
    /// Off by the scenario's hand-eye error.
    Coarse,
    /// Off by what servod-vision's calibrate and hand-eye tools leave.
    Calibrated,
}

/// Who plays the camera.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Camera {
    /// mock-tracker.
    Mock,
    /// servod-vision on rendered images.
    Vision,
}

/// servo-demo's command line (after [`crate::roles::dispatch`] found no role to play).
pub fn main() -> ExitCode {
    servod::command_line::run("servo-demo", std::env::args_os(), run)
}

fn run(args: Args) -> anyhow::Result<ExitCode> {
    let franka = args.cell == Arm::FrankaSim;
    anyhow::ensure!(
        franka || args.hand_eye == HandEyeArg::Coarse,
        "--hand-eye calibrated is for the Franka cell (--cell franka-sim)"
    );
    let vision = args.tracker == Camera::Vision || franka;
    let board_file = match &args.board {
        Some(b) => b.clone(),
        None if args.twelve_marks => crate::vision::shipped_marks_file(),
        None => crate::vision::shipped_board_file(),
    };
    let scenario = match &args.scenario {
        Some(p) => Scenario::load(p)?,
        None if vision => crate::vision::Target::load(&board_file)?.scenario(),
        None if args.twelve_marks => Scenario::twelve_marks_table_i(),
        None => Scenario::default_demo(),
    };
    if args.print_scenario {
        println!(
            "{}",
            ron::ser::to_string_pretty(&scenario, ron::ser::PrettyConfig::default())?
        );
        return Ok(ExitCode::SUCCESS);
    }
    let stop = servod::command_line::stop_flag()?;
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
    let setup = franka.then(|| match args.hand_eye {
        HandEyeArg::Coarse => FrankaSetup::for_scenario(&scenario),
        HandEyeArg::Calibrated => FrankaSetup::calibrated(&scenario),
    });
    if let Some(setup) = &setup {
        cell.use_franka(setup)?;
    }
    let fastest = introduce(&scenario, &cell, franka, vision, &prefix)?;
    if let Some(s) = &setup {
        let off = s.assumed_hand_eye.inverse() * s.true_hand_eye;
        let at_goal = match s.law().gain {
            servod::config::GainSection::Braking { at_goal, .. } => at_goal,
            _ => f64::NAN,
        };
        println!(
            "  servod's hand-eye: {:.1} mm, {:.2}° off the camera's mount ({}); gain at the goal {at_goal}",
            1e3 * off.translation.vector.norm(),
            off.rotation.angle().to_degrees(),
            match s.hand_eye {
                HandEye::Coarse => "coarse",
                HandEye::Calibrated => "as servod-vision hand-eye leaves it; the intrinsics as calibrate leaves them",
            }
        );
    }
    let mut monitor = Monitor::new(&cell.services, scenario.target.len())?;
    let sim = start(&mut cell, &mut monitor, &scenario, franka)?;
    let watched = watch(&args, &mut cell, &mut monitor, &scenario, setup.as_ref(), &stop);
    monitor.poll();
    let final_error = monitor.pixel_error(&scenario);
    let exits = cell.stop_all();
    summarize(
        &watched,
        final_error,
        monitor.last_status.as_ref(),
        fastest,
        args.tolerance_px,
    );
    let franka_errors = match sim {
        Some(sim) => {
            drop(sim);
            summarize_bridge(&cell)
        }
        None => 0,
    };
    summarize_exits(&cell, &exits);
    if vision {
        summarize_tracker(&cell);
    }
    write_plots(&args, &scenario, &monitor, &watched, franka)?;
    if args.keep {
        let kept = dir.keep();
        println!("  configuration and logs kept in {}", kept.display());
    }
    Ok(if watched.outcome == "converged" && franka_errors == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

/// Says what the demo is about to do; returns the least time servod's limits allow for the
/// translation and for the rotation, s.
fn introduce(scenario: &Scenario, cell: &Cell, franka: bool, vision: bool, prefix: &str) -> anyhow::Result<(f64, f64)> {
    println!("servo-demo: {}", scenario.description);
    let displacement = scenario.initial.pose().inverse() * scenario.desired.pose();
    println!(
        "  displacement to the goal: {:.3} m, {:.1}°",
        displacement.translation.vector.norm(),
        displacement.rotation.angle().to_degrees()
    );
    // The limits servod runs with (in the Franka cell, capped by the bridge's follower).
    let text = std::fs::read_to_string(&cell.config)?;
    let safety = servod::config::ConfigFile::from_ron(&text, &cell.config)?.safety;
    let fastest = fastest_move(&displacement, &safety);
    println!(
        "  the fastest move {} limits allow: {:.2} s ({:.2} s for the translation, {:.2} s for the rotation, rest to rest)",
        if franka {
            "servod's and the bridge's"
        } else {
            "servod's"
        },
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
    Ok(fastest)
}

/// Starts the robot side (franka-sim and the bridge at its start pose, or mock-robot), the
/// tracker and servod. Returns franka-sim, which runs until dropped.
fn start(
    cell: &mut Cell,
    monitor: &mut Monitor,
    scenario: &Scenario,
    franka: bool,
) -> anyhow::Result<Option<FrankaSim>> {
    let mut sim = None;
    if franka {
        sim = Some(FrankaSim::start(&cell.dir, Duration::from_secs(60))?);
        cell.start(Role::Robot)?;
        let moved = wait_for_start(monitor, scenario, Duration::from_secs(60));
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
    Ok(sim)
}

/// What the demo saw while the cell ran.
struct Watched {
    /// How it ended: "converged", "interrupted", "time limit", or which process exited.
    outcome: &'static str,
    /// When every point came within the tolerance for good, s, and servod's frames used then.
    converged_at: Option<(f64, u64)>,
    /// The first point error seen, px.
    initial_error: Option<f64>,
    /// Seconds taken.
    elapsed_s: f64,
    /// The flange's path in the world (franka-sim), s and metres.
    path: Vec<(f64, nalgebra::Vector3<f64>)>,
    /// When the camera first moved, s.
    moving_at: Option<f64>,
    /// How far the points (the true camera at the robot's pose) went past their goals.
    overshoot: crate::overshoot::Overshoot,
}

/// Watches the cell until every point has been within the tolerance for a second, the time
/// limit, Ctrl-C, or a process's exit; prints progress twice a second.
fn watch(
    args: &Args,
    cell: &mut Cell,
    monitor: &mut Monitor,
    scenario: &Scenario,
    setup: Option<&FrankaSetup>,
    stop: &std::sync::atomic::AtomicBool,
) -> Watched {
    let t0 = Instant::now();
    let mut within_since = None::<Instant>;
    let mut watched = Watched {
        outcome: "",
        converged_at: None,
        initial_error: None,
        elapsed_s: 0.0,
        path: Vec::new(),
        moving_at: None,
        overshoot: crate::overshoot::Overshoot::new(scenario.target.len()),
    };
    let goal = scenario.desired_pixels();
    let mut last_print = Instant::now() - Duration::from_secs(1);
    watched.outcome = loop {
        std::thread::sleep(Duration::from_millis(10));
        monitor.poll();
        if let (Some(p), Some(setup)) = (monitor.camera_pose(), setup) {
            let flange = p * setup.true_hand_eye.inverse();
            watched
                .path
                .push((t0.elapsed().as_secs_f64(), flange.translation.vector));
        }
        let err_px = monitor.pixel_error(scenario);
        watched.initial_error = watched.initial_error.or(err_px);
        if watched.moving_at.is_none() && monitor.speed() > 1e-3 {
            watched.moving_at = Some(t0.elapsed().as_secs_f64());
        }
        if let Some(now) = monitor.true_pixels(scenario) {
            let d: Vec<_> = (0..goal.len).map(|i| now.xy[i] - goal.xy[i]).collect();
            watched.overshoot.observe(&d);
        }
        let now = Instant::now();
        match err_px {
            Some(e) if e < args.tolerance_px => {
                let since = *within_since.get_or_insert(now);
                watched.converged_at = watched.converged_at.or(Some((
                    since.duration_since(t0).as_secs_f64(),
                    monitor.last_status.map_or(0, |s| s.frames_used),
                )));
                if now.duration_since(since) >= Duration::from_secs(1) {
                    break "converged";
                }
            }
            _ => (within_since, watched.converged_at) = (None, None),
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
        if let Some(exited) = exited(cell, setup.is_some()) {
            break exited;
        }
    };
    watched.elapsed_s = t0.elapsed().as_secs_f64();
    watched
}

/// A process that died ends the demo: which one (its log says why).
fn exited(cell: &mut Cell, franka: bool) -> Option<&'static str> {
    let role = [Role::Servod, Role::Robot, Role::Tracker]
        .into_iter()
        .find(|r| !cell.is_running(*r))?;
    Some(match role {
        Role::Servod => "servod exited",
        Role::Robot if franka => "the Franka bridge exited",
        Role::Robot => "mock-robot exited",
        Role::Tracker => "the tracker exited",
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
