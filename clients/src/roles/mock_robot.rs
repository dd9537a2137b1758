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
//! `--max-validity-ms`, and its frame is the camera's; the screw is then scaled into the
//! arm's own limits, and followed no faster than the arm's own acceleration limits.
//!
//! Publishers are told apart by iceoryx2's publisher id: a restarted servod is a new
//! publisher and counts from 1 again, so it is judged without the old seq, and the
//! publisher before it is retired (never obeyed again).

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::Ordering;
use std::time::Duration;

use clap::Parser;
use ipc_types::{driver_state, services, DriverHealth, RobotState, VelocityCommand};
use nalgebra::Vector6;
use servod_ipc::clock::{now_ns, sleep_until};
use servod_ipc::ports;
use servod_sim::scenario::Scenario;
use servod_sim::world::{adjoint, integrate};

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
    /// Joint-space-like velocity limit of the arm, m/s per axis.
    #[arg(long, default_value_t = 0.5)]
    max_linear: f64,
    /// Velocity limit of the arm, rad/s per axis.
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
    crate::run_cli("mock-robot", args, |a| run(a).map(|()| ExitCode::SUCCESS))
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
    let health_pub = match &args.health {
        Some(name) => Some(ports::publisher(&ports::latest_value_service::<DriverHealth>(
            &node, name, patience,
        )?)?),
        None => None,
    };
    let mut health = DriverHealth {
        pid: std::process::id() as u64,
        ..DriverHealth::default()
    };
    let mut log = match &args.log {
        Some(p) => {
            let mut f = std::io::BufWriter::new(std::fs::File::create(p)?);
            writeln!(
                f,
                "t_s,x,y,z,qx,qy,qz,qw,vx,vy,vz,wx,wy,wz,commanded,seq,effector_vx,effector_vy,effector_vz,effector_wx,effector_wy,effector_wz"
            )?;
            Some(f)
        }
        None => None,
    };

    // Camera = effector · X_true; servod's driver assumes X = identity.
    let x_true = scenario.hand_eye_error.isometry();
    let mut effector = scenario.initial.pose() * x_true.inverse();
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
    let limits = ArmLimits {
        max_linear: args.max_linear,
        max_angular: args.max_angular,
        decel_linear: args.stop_decel_linear,
        decel_angular: args.stop_decel_angular,
        accel_linear: args.max_accel_linear,
        accel_angular: args.max_accel_angular,
    };
    if let Some(d) = args.duration_s {
        anyhow::ensure!(d.is_finite() && d > 0.0, "--duration-s must be positive and finite");
    }
    let period = (1e9 / args.rate) as u64;
    let dt = period as f64 * 1e-9;
    let gate = Gate {
        max_age_ns: (args.max_command_age_ms * 1e6) as u64,
        max_validity_ns: (args.max_validity_ms * 1e6) as u64,
        future_tolerance_ns: 1_000_000,
    };
    let mut refused = [0u64; Refusal::COUNT];
    let mut owner = Owner::default();
    let start = now_ns();
    // `as` saturates; the sum must not wrap either.
    let end = args.duration_s.map(|d| start.saturating_add((d * 1e9) as u64));
    let mut next = start + period;
    let mut newest: Option<VelocityCommand> = None;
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
        while let Ok(Some(s)) = commands.receive() {
            let c = *s;
            let publisher = s.header().publisher_id().value();
            // A new sample is judged once; a refused one leaves no command in force.
            match gate.admit(&c, now, &owner, publisher) {
                Ok(()) => {
                    owner.obeyed(publisher, c.seq);
                    newest = Some(c);
                    health.commands_accepted += 1;
                }
                Err(r) => {
                    refused[r as usize] += 1;
                    health.commands_refused += 1;
                    newest = None;
                }
            }
        }
        // Expiry and age are judged every cycle.
        let valid = newest.filter(|c| gate.still_valid(c, now));
        let target = match valid {
            Some(c) => limits.scale_into(&Vector6::from_column_slice(&c.screw)),
            None => Vector6::zeros(),
        };
        if guarded_before && valid.is_none() {
            self_stops += 1;
        }
        if !guarded_before && valid.is_some() {
            health.motions += 1;
        }
        guarded_before = valid.is_some();
        // Commands are followed within the arm's acceleration limits; stopping on its own
        // is bounded by its (gentler) stop deceleration.
        twist = if valid.is_some() {
            limits.approach(&twist, &target, dt)
        } else {
            limits.decelerate(&twist, dt)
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
            let p = camera.translation.vector;
            writeln!(
                f,
                "{t},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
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
                valid.is_some() as u8,
                valid.map_or(0, |c| c.seq),
                twist[0],
                twist[1],
                twist[2],
                twist[3],
                twist[4],
                twist[5]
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
    let counts: Vec<String> = Refusal::ALL
        .iter()
        .map(|r| format!("{}={}", r.name(), refused[*r as usize]))
        .collect();
    eprintln!("mock-robot: refused commands: {}", counts.join(" "));
    Ok(())
}

/// Why the robot refused a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Refusal {
    NonFinite = 0,
    SeqNotIncreasing,
    FromTheFuture,
    Expired,
    TooFarAhead,
    TooOld,
    WrongFrame,
    RetiredPublisher,
}

impl Refusal {
    const COUNT: usize = 8;
    const ALL: [Refusal; Self::COUNT] = [
        Refusal::NonFinite,
        Refusal::SeqNotIncreasing,
        Refusal::FromTheFuture,
        Refusal::Expired,
        Refusal::TooFarAhead,
        Refusal::TooOld,
        Refusal::WrongFrame,
        Refusal::RetiredPublisher,
    ];
    fn name(self) -> &'static str {
        match self {
            Refusal::NonFinite => "non_finite",
            Refusal::SeqNotIncreasing => "seq_not_increasing",
            Refusal::FromTheFuture => "from_the_future",
            Refusal::Expired => "expired",
            Refusal::TooFarAhead => "valid_until_too_far_ahead",
            Refusal::TooOld => "too_old",
            Refusal::WrongFrame => "wrong_screw_frame",
            Refusal::RetiredPublisher => "retired_publisher",
        }
    }
}

/// The robot's own admission rules for a command.
struct Gate {
    max_age_ns: u64,
    max_validity_ns: u64,
    future_tolerance_ns: u64,
}

/// Who sends the commands being obeyed, by iceoryx2's publisher id.
#[derive(Default)]
struct Owner {
    current: Option<u128>,
    last_seq: u64,
    /// Publishers replaced by a newer one, the most recent `RETIRED` of them.
    retired: [Option<u128>; Owner::RETIRED],
    next: usize,
}

impl Owner {
    const RETIRED: usize = 16;

    fn is_retired(&self, publisher: u128) -> bool {
        self.retired.contains(&Some(publisher))
    }

    /// The last seq obeyed from `publisher`, if it is the one being obeyed.
    fn last_seq_of(&self, publisher: u128) -> Option<u64> {
        (self.current == Some(publisher)).then_some(self.last_seq)
    }

    fn obeyed(&mut self, publisher: u128, seq: u64) {
        if self.current != Some(publisher) {
            if let Some(old) = self.current {
                self.retired[self.next] = Some(old);
                self.next = (self.next + 1) % Self::RETIRED;
            }
            self.current = Some(publisher);
        }
        self.last_seq = seq;
    }
}

impl Gate {
    fn admit(&self, c: &VelocityCommand, now: u64, owner: &Owner, publisher: u128) -> Result<(), Refusal> {
        if !c.screw.iter().all(|v| v.is_finite()) {
            return Err(Refusal::NonFinite);
        }
        if c.screw_frame != ipc_types::screw_frame::CAMERA {
            return Err(Refusal::WrongFrame);
        }
        if owner.is_retired(publisher) {
            return Err(Refusal::RetiredPublisher);
        }
        if owner.last_seq_of(publisher).is_some_and(|last| c.seq <= last) {
            return Err(Refusal::SeqNotIncreasing);
        }
        if c.stamp_ns > now.saturating_add(self.future_tolerance_ns) {
            return Err(Refusal::FromTheFuture);
        }
        if c.valid_until_ns.saturating_sub(now) > self.max_validity_ns {
            return Err(Refusal::TooFarAhead);
        }
        if now > c.valid_until_ns {
            return Err(Refusal::Expired);
        }
        if now.saturating_sub(c.stamp_ns) > self.max_age_ns {
            return Err(Refusal::TooOld);
        }
        Ok(())
    }

    fn still_valid(&self, c: &VelocityCommand, now: u64) -> bool {
        now <= c.valid_until_ns && now.saturating_sub(c.stamp_ns) <= self.max_age_ns
    }
}

/// The arm's own limits (not servod's), per axis.
struct ArmLimits {
    max_linear: f64,
    max_angular: f64,
    decel_linear: f64,
    decel_angular: f64,
    accel_linear: f64,
    accel_angular: f64,
}

impl ArmLimits {
    /// One factor for the whole (finite) screw so that every axis is within its limit.
    fn scale_into(&self, v: &Vector6<f64>) -> Vector6<f64> {
        let over = (0..6)
            .map(|i| v[i].abs() / if i < 3 { self.max_linear } else { self.max_angular })
            .fold(1.0_f64, f64::max);
        v / over
    }

    /// One step towards `target`: each axis changes by at most its acceleration · dt.
    fn approach(&self, v: &Vector6<f64>, target: &Vector6<f64>, dt: f64) -> Vector6<f64> {
        Vector6::from_fn(|i, _| {
            let step = dt * if i < 3 { self.accel_linear } else { self.accel_angular };
            v[i] + (target[i] - v[i]).clamp(-step, step)
        })
    }

    /// One step of a stop: each axis moves towards zero by at most its deceleration · dt.
    fn decelerate(&self, v: &Vector6<f64>, dt: f64) -> Vector6<f64> {
        Vector6::from_fn(|i, _| {
            let step = dt * if i < 3 { self.decel_linear } else { self.decel_angular };
            v[i].signum() * (v[i].abs() - step).max(0.0)
        })
    }
}
