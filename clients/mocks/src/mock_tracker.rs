//! mock-tracker: a simulated camera and tracker. Reads the camera pose published by the
//! robot, renders the scenario's target through the true intrinsics (noise, dropouts,
//! field of view, points behind the camera), and publishes `FeatureFrame`s at the frame
//! rate. Can also play back a FRAMES.csv in servod's replay format.

use std::collections::VecDeque;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::Ordering;
use std::time::Duration;

use clap::Parser;
use ipc_types::{robot_body, services, FeatureFrame, RobotState, MAX_POINTS};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use servod::cycle::wire::camera_pose_from_wire as camera_pose;
use servod::cycle::wire::frame_to_wire;
use servod_ipc::clock::{now_ns, sleep_until};
use servod_ipc::ports;
use servod_sim::scenario::Scenario;

#[derive(Parser)]
#[command(name = "mock-tracker", about = "Simulated camera and point tracker for servod")]
struct Args {
    /// Scenario (camera, target); the built-in demo scenario when absent.
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Frame service.
    #[arg(long, default_value = services::FRAMES)]
    frames: String,
    /// Robot state service (camera pose).
    #[arg(long, default_value = services::ROBOT_STATE)]
    state: String,
    /// Frame rate, Hz (default: the scenario's).
    #[arg(long)]
    rate: Option<f64>,
    /// Pixel noise σ, px (default: the scenario's).
    #[arg(long)]
    noise_px: Option<f64>,
    /// Per-point dropout probability (default: the scenario's).
    #[arg(long)]
    dropout: Option<f64>,
    /// Exposure → publication latency, ms (default: the scenario's).
    #[arg(long)]
    latency_ms: Option<f64>,
    /// Probability that a frame is corrupted on purpose (NaN, collinear, wrong count).
    #[arg(long, default_value_t = 0.0)]
    bad_frames: f64,
    /// Random seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Publish the rows of this FRAMES.csv (replay format) instead of rendering.
    #[arg(long)]
    from_csv: Option<PathBuf>,
    /// Stop after this many seconds.
    #[arg(long)]
    duration_s: Option<f64>,
}

/// Runs `mock-tracker` on `args` (the first one is the program name).
pub fn main(args: Vec<std::ffi::OsString>) -> ExitCode {
    servod::command_line::run("mock-tracker", args, |a| run(a).map(|()| ExitCode::SUCCESS))
}

fn run(args: Args) -> anyhow::Result<()> {
    let mut scenario = Scenario::load_or_default(args.scenario.as_deref())?;
    if let Some(n) = args.noise_px {
        scenario.noise_px = n;
    }
    if let Some(d) = args.dropout {
        scenario.dropout = d;
    }
    let rate = args.rate.unwrap_or(scenario.frame_rate_hz);
    anyhow::ensure!(
        (0.1..=10_000.0).contains(&rate),
        "frame rate must be in [0.1, 10000] Hz"
    );
    anyhow::ensure!(
        scenario.target.len() <= MAX_POINTS,
        "at most {MAX_POINTS} target points"
    );
    let latency_ns = (args.latency_ms.unwrap_or(scenario.latency_ms).max(0.0) * 1e6) as u64;
    let stop = servod::command_line::stop_flag()?;
    let node = ports::node("mock-tracker")?;
    let patience = Duration::from_secs(3);
    let frames = ports::publisher(&ports::latest_value_service::<FeatureFrame>(
        &node,
        &args.frames,
        patience,
    )?)?;
    // Announces each frame, for a servod with `run.trigger: Frame`.
    let arrived = ports::frame_notifier(&node, &args.frames, patience)?;
    let end = args.duration_s.map(|d| now_ns() + (d * 1e9) as u64);
    let running = || !stop.load(Ordering::Relaxed) && end.is_none_or(|e| now_ns() < e);

    if let Some(csv) = &args.from_csv {
        let rows = servod::offline::replay::read_frames(csv, scenario.target.len())?;
        let t0 = now_ns();
        let first = rows.first().map_or(0, |r| r.frame.stamp_ns);
        for (k, f) in rows.iter().map(|r| &r.frame).enumerate() {
            if !running() {
                break;
            }
            let at = t0 + f.stamp_ns.saturating_sub(first);
            sleep_until(at);
            let mut w = frame_to_wire(k as u64 + 1, f.count, &f.points);
            w.capture_stamp_ns = now_ns();
            w.publish_stamp_ns = w.capture_stamp_ns;
            frames.send_copy(w)?;
            let _ = arrived.notify();
        }
        eprintln!("mock-tracker: played {} frames from {}", rows.len(), csv.display());
        return Ok(());
    }

    let states = ports::latest_subscriber(&ports::latest_value_service::<RobotState>(
        &node,
        &args.state,
        patience,
    )?)?;
    let world = scenario.world();
    let mut camera = scenario.true_camera(args.seed);
    let mut rng = StdRng::seed_from_u64(args.seed ^ 0x5eed);
    let period = (1e9 / rate) as u64;
    let mut next = now_ns() + period;
    let mut pose: Option<RobotState> = None;
    let mut pending: VecDeque<FeatureFrame> = VecDeque::new();
    let (mut seq, mut corrupted, mut not_camera) = (0u64, 0u64, 0u64);
    while running() {
        sleep_until(next.min(pending.front().map_or(u64::MAX, |f| f.capture_stamp_ns + latency_ns)));
        let now = now_ns();
        while let Ok(Some(s)) = states.receive() {
            // It renders from the camera's pose: a flange's (or an unstated body's) is not one.
            if s.body == robot_body::CAMERA {
                pose = Some(*s);
            } else if not_camera == 0 {
                eprintln!(
                    "mock-tracker: ignoring robot states that do not describe the camera (body {})",
                    s.body
                );
                not_camera += 1;
            }
        }
        if now >= next {
            next += period;
            if let Some(state) = pose {
                let pts = camera.render(&camera_pose(&state), &world);
                seq += 1;
                let mut w = frame_to_wire(seq, world.len(), &pts);
                w.capture_stamp_ns = now;
                if args.bad_frames > 0.0 && rng.random::<f64>() < args.bad_frames {
                    corrupted += 1;
                    match rng.random_range(0..3) {
                        0 => w.points[1][0] = f64::NAN,
                        1 => (0..world.len()).for_each(|i| w.points[i] = [10.0 * i as f64, 5.0 * i as f64]),
                        _ => w.point_count += 1,
                    }
                }
                pending.push_back(w);
            }
        }
        while pending.front().is_some_and(|f| now >= f.capture_stamp_ns + latency_ns) {
            let mut w = pending.pop_front().expect("front exists");
            w.publish_stamp_ns = now_ns();
            frames.send_copy(w)?;
            let _ = arrived.notify();
        }
    }
    eprintln!("mock-tracker: published {seq} frames ({corrupted} corrupted on purpose)");
    Ok(())
}
