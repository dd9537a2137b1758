//! mock-robot: a simulated velocity-controlled arm carrying the camera.
//!
//! Subscribes to servod's commands, integrates the effector on SE(3) with the exponential
//! map at its own rate, and publishes the camera pose. Like a real driver it stops by itself
//! (decelerating at a bounded rate) when the newest command is past its `valid_until` or
//! older than `--max-command-age-ms`. The camera sits on the effector at the hand-eye
//! transform X·E, where E is the scenario's hand-eye error that servod does not know about.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::Ordering;
use std::time::Duration;

use crate::scenario::Scenario;
use crate::sim::{adjoint, integrate};
use clap::Parser;
use ipc_types::{services, RobotState, VelocityCommand};
use nalgebra::Vector6;
use servod::safety::{limit_acceleration, saturate, SafetyLimits};
use servod_ipc::clock::{now_ns, sleep_until};
use servod_ipc::ports;

#[derive(Parser)]
#[command(name = "mock-robot", about = "Simulated velocity-controlled arm for servod")]
struct Args {
    /// Scenario (initial pose, hand-eye error); the built-in demo scenario when absent.
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Command service.
    #[arg(long, default_value = services::COMMANDS)]
    commands: String,
    /// Robot state service.
    #[arg(long, default_value = services::ROBOT_STATE)]
    state: String,
    /// Control rate, Hz.
    #[arg(long, default_value_t = 1000.0)]
    rate: f64,
    /// Stop when the newest command is older than this, ms (besides its valid_until).
    #[arg(long, default_value_t = 100.0)]
    max_command_age_ms: f64,
    /// Deceleration when stopping on its own, m/s² per axis.
    #[arg(long, default_value_t = 1.0)]
    stop_decel_linear: f64,
    /// Deceleration when stopping on its own, rad/s² per axis.
    #[arg(long, default_value_t = 3.0)]
    stop_decel_angular: f64,
    /// Joint-space-like velocity limit of the arm, m/s per axis.
    #[arg(long, default_value_t = 0.5)]
    max_linear: f64,
    /// Velocity limit of the arm, rad/s per axis.
    #[arg(long, default_value_t = 1.5)]
    max_angular: f64,
    /// Write the camera trajectory (t, position, quaternion, twist) to this CSV.
    #[arg(long)]
    log: Option<PathBuf>,
    /// Stop after this many seconds.
    #[arg(long)]
    duration_s: Option<f64>,
}

/// Runs `mock-robot` on `args` (the first one is the program name).
pub fn main<I, T>(args: I) -> ExitCode
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    let args = match Args::try_parse_from(args) {
        Ok(a) => a,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() {
                ExitCode::from(2)
            } else {
                ExitCode::SUCCESS
            };
        }
    };
    match run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("mock-robot: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run(args: Args) -> anyhow::Result<()> {
    let scenario = Scenario::load_or_default(args.scenario.as_deref())?;
    anyhow::ensure!(
        (1.0..=100_000.0).contains(&args.rate),
        "--rate must be in [1, 100000] Hz"
    );
    let stop = crate::stop_flag()?;
    let node = ports::node("mock-robot")?;
    let patience = Duration::from_secs(3);
    let commands = ports::latest_subscriber(&ports::latest_value_service::<VelocityCommand>(
        &node,
        &args.commands,
        patience,
    )?)?;
    let state_pub = ports::publisher(&ports::latest_value_service::<RobotState>(
        &node,
        &args.state,
        patience,
    )?)?;
    let mut log = match &args.log {
        Some(p) => {
            let mut f = std::io::BufWriter::new(std::fs::File::create(p)?);
            writeln!(f, "t_s,x,y,z,qx,qy,qz,qw,vx,vy,vz,wx,wy,wz,commanded")?;
            Some(f)
        }
        None => None,
    };

    // Camera = effector · X_true; servod's driver assumes X = identity.
    let x_true = scenario.hand_eye_error.isometry();
    let mut effector = scenario.initial.pose() * x_true.inverse();
    let arm = SafetyLimits {
        frame_timeout_ns: 0,
        stop_time_ns: 0,
        max_linear: args.max_linear,
        max_angular: args.max_angular,
        max_linear_norm: None,
        max_angular_norm: None,
        max_linear_accel: Some(args.stop_decel_linear),
        max_angular_accel: Some(args.stop_decel_angular),
    };
    let period = (1e9 / args.rate) as u64;
    let dt = period as f64 * 1e-9;
    let max_age = (args.max_command_age_ms * 1e6) as u64;
    let start = now_ns();
    let end = args.duration_s.map(|d| start + (d * 1e9) as u64);
    let mut next = start + period;
    let mut newest: Option<VelocityCommand> = None;
    let mut twist = Vector6::zeros(); // effector twist being executed
    let mut seq = 0;
    let (mut unguarded_since, mut longest_unguarded_ns, mut self_stops) = (None::<u64>, 0u64, 0u64);
    let mut guarded_before = false;
    while !stop.load(Ordering::Relaxed) && end.is_none_or(|e| now_ns() < e) {
        sleep_until(next);
        next += period;
        let now = now_ns();
        while let Ok(Some(s)) = commands.receive() {
            newest = Some(*s);
        }
        let valid = newest.filter(|c| now <= c.valid_until_ns && now.saturating_sub(c.stamp_ns) <= max_age);
        let target = match valid {
            Some(c) => saturate(&Vector6::from_column_slice(&c.screw), &arm).0,
            None => Vector6::zeros(),
        };
        if guarded_before && valid.is_none() {
            self_stops += 1;
        }
        guarded_before = valid.is_some();
        // Commands are followed at once; stopping on its own is bounded by the deceleration.
        twist = if valid.is_some() {
            target
        } else {
            limit_acceleration(&target, &twist, dt, &arm).0
        };
        // How long the arm keeps moving without a valid command.
        if valid.is_none() && twist.norm() > 0.0 {
            let since = *unguarded_since.get_or_insert(now);
            longest_unguarded_ns = longest_unguarded_ns.max(now - since);
        } else {
            unguarded_since = None;
        }
        effector = integrate(&effector, &twist, dt);
        let camera = effector * x_true;
        let camera_twist = adjoint(&x_true.inverse(), &twist);
        seq += 1;
        let q = camera.rotation;
        let mut state = RobotState {
            seq,
            stamp_ns: now,
            position: [camera.translation.x, camera.translation.y, camera.translation.z],
            orientation: [q.i, q.j, q.k, q.w],
            twist: [0.0; 6],
            last_command_seq: valid.map_or(0, |c| c.seq),
        };
        state.twist.copy_from_slice(camera_twist.as_slice());
        let _ = state_pub.send_copy(state);
        if let Some(f) = log.as_mut() {
            let t = (now - start) as f64 * 1e-9;
            let p = camera.translation.vector;
            writeln!(
                f,
                "{t},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                p.x,
                p.y,
                p.z,
                q.i,
                q.j,
                q.k,
                q.w,
                camera_twist[0],
                camera_twist[1],
                camera_twist[2],
                camera_twist[3],
                camera_twist[4],
                camera_twist[5],
                valid.is_some() as u8
            )?;
        }
    }
    if let Some(mut f) = log {
        f.flush()?;
    }
    eprintln!(
        "mock-robot: {seq} cycles; stopped on its own {self_stops} time(s); longest motion without a valid command {:.1} ms",
        longest_unguarded_ns as f64 / 1e6
    );
    Ok(())
}
