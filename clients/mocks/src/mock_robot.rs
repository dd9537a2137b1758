//! mock-robot: a simulated velocity-controlled arm carrying the camera.
//!
//! Subscribes to servod's commands, integrates the effector on SE(3) with the exponential
//! map at its own rate, and publishes the camera pose. Like a real driver it stops by itself
//! (decelerating at a bounded rate) when the newest command is past its `valid_until` or
//! older than `--max-command-age-ms`. The camera sits on the effector at the hand-eye
//! transform X·E, where E is the scenario's hand-eye error that servod does not know about.
//!
//! It trusts nothing it receives, with checks of its own (no code shared with servod's
//! safety stage, so a bug there is not repeated here): a command is obeyed only when its
//! numbers are finite, its seq is newer than the last obeyed one of the same publisher, its
//! stamp is not in the future, `valid_until` is ahead but by no more than
//! `--max-validity-ms` (both capped at 1000 ms, as the Franka bridge caps them), its frame is
//! the camera's, and neither ‖v‖ nor ‖ω‖ is beyond the arm's own limits (refused, not
//! scaled, as the bridge refuses); it is followed no faster than the arm's own acceleration
//! limits. With `--health` it publishes those limits (DriverHealth), as the bridge does. A
//! refused command ends the motion: the arm brakes to rest before any command is obeyed
//! again, so alternating valid and refused commands cannot keep it moving.
//!
//! With `--flange-frame` it is a flange-commanded arm, as the Franka bridge without its own
//! hand-eye: it obeys flange-frame twists only, its states on `--state` are the flange's
//! (servod carries them to the camera with its own hand-eye), its limits bound the flange,
//! and the camera's true state goes to `--camera-state` for the simulated camera.
//!
//! Publishers are told apart by iceoryx2's publisher id: a restarted servod is a new
//! publisher and counts from 1 again, so it is judged without the old seq, and the
//! publisher before it is retired (never obeyed again).

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::Ordering;
use std::time::Duration;

use clap::Parser;
use ipc_types::{driver_state, robot_body, screw_frame, services, DriverHealth, RobotState, VelocityCommand};
use nalgebra::{Isometry3, Vector6};
use servod_ipc::clock::{now_ns, sleep_until};
use servod_ipc::ports;
use servod_sim::scenario::Scenario;
use servod_sim::world::{adjoint, integrate};

use crate::arm::{ArmLimits, Gate, Intake, Owner, Refusal};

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
    /// Obey flange-frame twists (not camera-frame screws) and publish the flange's state on
    /// `--state`; the camera's true state goes to `--camera-state`.
    #[arg(long, requires = "camera_state")]
    flange_frame: bool,
    /// With `--flange-frame`: the camera's true state, for the simulated camera.
    #[arg(long, requires = "flange_frame")]
    camera_state: Option<String>,
    /// Publish the arm's own counters (DriverHealth) on this service, ten times a second.
    #[arg(long)]
    health: Option<String>,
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
    /// Speed limit of the arm, m/s (the norm of v).
    #[arg(long, default_value_t = 0.5)]
    max_linear: f64,
    /// Turn-rate limit of the arm, rad/s (the norm of ω).
    #[arg(long, default_value_t = 1.5)]
    max_angular: f64,
    /// Refuse a command whose valid_until lies further ahead than this, ms.
    #[arg(long, default_value_t = 200.0)]
    max_validity_ms: f64,
    /// The arm's acceleration limit while following commands, m/s² per axis.
    #[arg(long, default_value_t = 4.0)]
    max_accel_linear: f64,
    /// The same for the rotation, rad/s² per axis.
    #[arg(long, default_value_t = 12.0)]
    max_accel_angular: f64,
    /// Write the camera trajectory (t, position, quaternion, twist) to this CSV.
    #[arg(long)]
    log: Option<PathBuf>,
    /// Stop after this many seconds.
    #[arg(long)]
    duration_s: Option<f64>,
}

/// Runs `mock-robot` on `args` (the first one is the program name).
pub fn main(args: Vec<std::ffi::OsString>) -> ExitCode {
    servod::command_line::run("mock-robot", args, |a| run(a).map(|()| ExitCode::SUCCESS))
}

fn run(args: Args) -> anyhow::Result<()> {
    let scenario = Scenario::load_or_default(args.scenario.as_deref())?;
    let limits = checked_limits(&args)?;
    let stop = servod::command_line::stop_flag()?;
    let node = ports::node("mock-robot")?;
    let patience = Duration::from_secs(3);
    let command_service = ports::latest_value_service::<VelocityCommand>(&node, &args.commands, patience)?;
    // One arm per servod: refused beside another driver (and servod stops when it sees two).
    let commands = ports::sole_subscriber(&command_service)?;
    let state_pub = ports::publisher(&ports::latest_value_service::<RobotState>(
        &node,
        &args.state,
        patience,
    )?)?;
    let camera_pub = match &args.camera_state {
        Some(name) => Some(ports::publisher(&ports::latest_value_service::<RobotState>(
            &node, name, patience,
        )?)?),
        None => None,
    };
    let (frame, body, limits_frame) = match args.flange_frame {
        true => (screw_frame::FLANGE, robot_body::FLANGE, ipc_types::limits_frame::FLANGE),
        false => (screw_frame::CAMERA, robot_body::CAMERA, ipc_types::limits_frame::CAMERA),
    };
    let health_pub = match &args.health {
        Some(name) => Some(ports::publisher(&ports::latest_value_service::<DriverHealth>(
            &node, name, patience,
        )?)?),
        None => None,
    };
    // The limits a command is admitted within, for servod to keep to: the commanded frame's
    // (the camera's, or the flange's), bounded at its origin; the per-axis acceleration as a
    // norm bound (a change within the norm is within every axis, so the arm follows it
    // exactly).
    let mut health = DriverHealth {
        pid: std::process::id() as u64,
        limits_frame,
        max_linear: args.max_linear,
        max_angular: args.max_angular,
        max_linear_accel: args.max_accel_linear,
        max_angular_accel: args.max_accel_angular,
        max_validity_ns: (args.max_validity_ms * 1e6) as u64,
        max_age_ns: (args.max_command_age_ms * 1e6) as u64,
        ..DriverHealth::default()
    };
    let mut log = args.log.as_deref().map(open_log).transpose()?;

    // Camera = effector · X_true; servod's driver assumes X = identity.
    let x_true = scenario.hand_eye_error.isometry();
    let mut effector = scenario.initial.pose() * x_true.inverse();
    let period = (1e9 / args.rate) as u64;
    let dt = period as f64 * 1e-9;
    let mut intake = Intake {
        gate: Gate {
            max_speed: (args.max_linear, args.max_angular),
            frame,
            max_age_ns: (args.max_command_age_ms * 1e6) as u64,
            max_validity_ns: (args.max_validity_ms * 1e6) as u64,
            future_tolerance_ns: 1_000_000,
        },
        owner: Owner::default(),
        refused: [0; Refusal::COUNT],
        newest: None,
        motion_ended: false,
    };
    let start = now_ns();
    // `as` saturates; the sum must not wrap either.
    let end = args.duration_s.map(|d| start.saturating_add((d * 1e9) as u64));
    let mut next = start + period;
    let mut twist = Vector6::zeros(); // effector twist being executed
    let mut seq = 0;
    let (mut unguarded_since, mut longest_unguarded_ns, mut self_stops) = (None::<u64>, 0u64, 0u64);
    let mut guarded_before = false;
    while !stop.load(Ordering::Relaxed) && end.is_none_or(|e| now_ns() < e) {
        sleep_until(next);
        let now = now_ns();
        if now > next + period {
            health.late_cycles += 1;
        }
        next += period;
        intake.receive(&commands, now, &mut health);
        // Expiry and age are judged every cycle; after a refusal nothing is obeyed until the
        // arm has come to rest (the refusal ended the motion).
        let valid = intake
            .newest
            .filter(|c| !intake.motion_ended && intake.gate.still_valid(c, now));
        if guarded_before && valid.is_none() {
            self_stops += 1;
        }
        if !guarded_before && valid.is_some() {
            health.motions += 1;
        }
        guarded_before = valid.is_some();
        // Commands are followed within the arm's acceleration limits; stopping on its own
        // is bounded by its (gentler) stop deceleration.
        twist = match valid {
            Some(c) => limits.approach(&twist, &Vector6::from_column_slice(&c.screw), dt),
            None => limits.decelerate(&twist, dt),
        };
        if intake.motion_ended && twist == Vector6::zeros() {
            intake.motion_ended = false; // at rest: the next valid command starts a new motion
        }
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
        let last_command_seq = valid.map_or(0, |c| c.seq);
        // The commanded body's state; in the flange mode the camera's goes to the simulated
        // camera alone.
        let _ = match body {
            robot_body::FLANGE => {
                state_pub.send_copy(state_message(seq, now, &effector, &twist, last_command_seq, body))
            }
            _ => state_pub.send_copy(state_message(seq, now, &camera, &camera_twist, last_command_seq, body)),
        };
        if let Some(p) = &camera_pub {
            let _ = p.send_copy(state_message(
                seq,
                now,
                &camera,
                &camera_twist,
                last_command_seq,
                robot_body::CAMERA,
            ));
        }
        if let Some(p) = &health_pub {
            if (seq - 1) % (args.rate / 10.0).ceil().max(1.0) as u64 == 0 {
                health.seq += 1;
                health.stamp_ns = now;
                health.cycles = seq;
                health.state = if valid.is_some() {
                    driver_state::MOVING
                } else {
                    driver_state::IDLE
                };
                let _ = p.send_copy(health);
            }
        }
        if let Some(f) = log.as_mut() {
            let t = (now - start) as f64 * 1e-9;
            log_row(f, t, &camera, &camera_twist, valid.is_some(), last_command_seq, &twist)?;
        }
    }
    if let Some(mut f) = log {
        f.flush()?;
    }
    eprintln!(
        "mock-robot: {seq} cycles; stopped on its own {self_stops} time(s); longest motion without a valid command {:.1} ms",
        longest_unguarded_ns as f64 / 1e6
    );
    let counts: Vec<String> = Refusal::ALL
        .iter()
        .map(|r| format!("{}={}", r.name(), intake.refused[*r as usize]))
        .collect();
    eprintln!("mock-robot: refused commands: {}", counts.join(" "));
    Ok(())
}

/// The arm's limits from the command line, each checked.
fn checked_limits(args: &Args) -> anyhow::Result<ArmLimits> {
    anyhow::ensure!(
        (1.0..=100_000.0).contains(&args.rate),
        "--rate must be in [1, 100000] Hz"
    );
    for (name, v) in [
        ("--max-linear", args.max_linear),
        ("--max-angular", args.max_angular),
        ("--stop-decel-linear", args.stop_decel_linear),
        ("--stop-decel-angular", args.stop_decel_angular),
        ("--max-command-age-ms", args.max_command_age_ms),
        ("--max-validity-ms", args.max_validity_ms),
        ("--max-accel-linear", args.max_accel_linear),
        ("--max-accel-angular", args.max_accel_angular),
    ] {
        anyhow::ensure!(v.is_finite() && v > 0.0 && v <= 1e4, "{name} must be in (0, 10000]");
    }
    // The Franka bridge's caps, and servod's own on command_validity_ms.
    for (name, v) in [
        ("--max-command-age-ms", args.max_command_age_ms),
        ("--max-validity-ms", args.max_validity_ms),
    ] {
        anyhow::ensure!(
            v <= 1000.0,
            "{name} must be at most 1000 ms (the bridge's and servod's cap)"
        );
    }
    if let Some(d) = args.duration_s {
        anyhow::ensure!(d.is_finite() && d > 0.0, "--duration-s must be positive and finite");
    }
    Ok(ArmLimits {
        decel_linear: args.stop_decel_linear,
        decel_angular: args.stop_decel_angular,
        accel_linear: args.max_accel_linear,
        accel_angular: args.max_accel_angular,
    })
}

/// The per-cycle log (`--log`), its header written.
fn open_log(path: &std::path::Path) -> anyhow::Result<csv::Writer<std::fs::File>> {
    let mut f = csv::Writer::from_path(path)?;
    f.write_record(
        "t_s,x,y,z,qx,qy,qz,qw,vx,vy,vz,wx,wy,wz,commanded,seq,effector_vx,effector_vy,effector_vz,effector_wx,effector_wy,effector_wz"
            .split(','),
    )?;
    Ok(f)
}

/// One row of the per-cycle log: the camera's pose and twist, whether a command was in
/// force and which, and the effector's twist.
fn log_row(
    f: &mut csv::Writer<std::fs::File>,
    t: f64,
    camera: &Isometry3<f64>,
    camera_twist: &Vector6<f64>,
    commanded: bool,
    command_seq: u64,
    twist: &Vector6<f64>,
) -> csv::Result<()> {
    let (p, q) = (camera.translation.vector, camera.rotation);
    for v in [t, p.x, p.y, p.z, q.i, q.j, q.k, q.w].iter().chain(camera_twist.iter()) {
        f.write_field(v.to_string())?;
    }
    f.write_field((commanded as u8).to_string())?;
    f.write_field(command_seq.to_string())?;
    for v in twist.iter() {
        f.write_field(v.to_string())?;
    }
    f.write_record(None::<&[u8]>)
}

/// The robot state of cycle `seq`: `body`'s pose in the world and its twist in its own
/// frame.
fn state_message(
    seq: u64,
    now: u64,
    pose: &Isometry3<f64>,
    twist: &Vector6<f64>,
    last_command_seq: u64,
    body: u8,
) -> RobotState {
    let q = pose.rotation;
    let mut state = RobotState {
        seq,
        stamp_ns: now,
        position: [pose.translation.x, pose.translation.y, pose.translation.z],
        orientation: [q.i, q.j, q.k, q.w],
        twist: [0.0; 6],
        last_command_seq,
        // mock-robot moves the camera or the flange itself: no hand-eye transform of its own.
        camera_in_flange_rotation: [0.0, 0.0, 0.0, 1.0],
        body,
        ..RobotState::default()
    };
    state.twist.copy_from_slice(twist.as_slice());
    state
}
