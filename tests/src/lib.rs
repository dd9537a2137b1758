//! The harness of servod's workspace tests: the Python environment, a pipeline's first
//! frame, forged commands and their sender, the image overshoot of an approach, the
//! installed cell's units and files ([`installed`]) and a real Prometheus server
//! ([`prometheus`]). The ground truth the tests judge by is servod-truth.

pub mod franka_cell;
pub mod installed;
pub mod prometheus;

use servod::core::PointSet;
/// The Python interpreter of the project's virtual environment (`.venv` at the repository
/// root, made by README's install step and by `.ci/run`); `$SERVOD_PYTHON` overrides it.
pub fn python() -> std::path::PathBuf {
    if let Some(p) = std::env::var_os("SERVOD_PYTHON") {
        return p.into();
    }
    let venv = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/python");
    assert!(
        venv.exists(),
        "no Python environment at {}: run `bash tests/setup.sh`",
        venv.display()
    );
    venv
}

/// A fresh pipeline on `cfg` given one frame of `points` (seq 1, stamped and processed at
/// t = 1 s): the command it sends, and the pipeline (for its last output).
pub fn first_frame(
    cfg: &servod::config::Config,
    points: &PointSet,
) -> (servod::cycle::pipeline::Command, servod::cycle::pipeline::Pipeline) {
    let mut pipe = servod::cycle::pipeline::Pipeline::new(cfg);
    let frame = servod::cycle::frame::Frame {
        seq: 1,
        stamp_ns: 1_000_000_000,
        count: points.len,
        points: *points,
    };
    let cmd = pipe.tick(frame.stamp_ns, Some(&frame));
    (cmd, pipe)
}

/// A velocity command as a test sender writes it straight onto a robot's command service.
pub fn forged_command(
    seq: u64,
    stamp_ns: u64,
    valid_until_ns: u64,
    screw: [f64; 6],
    frame: u8,
) -> ipc_types::VelocityCommand {
    ipc_types::VelocityCommand {
        seq,
        frame_seq: 0,
        stamp_ns,
        valid_until_ns,
        screw,
        error_norm: 0.0,
        status: 0,
        screw_frame: frame,
        reserved: [0; 6],
    }
}

/// A test's sender of commands: `send_for` publishes `make(seq, now)` every 2 ms, its seq
/// counting up across calls.
pub struct Sender<'a> {
    tx: &'a iceoryx2::port::publisher::Publisher<iceoryx2::prelude::ipc::Service, ipc_types::VelocityCommand, ()>,
    seq: u64,
}

impl<'a> Sender<'a> {
    /// Sends on `tx`, from seq 1.
    pub fn new(
        tx: &'a iceoryx2::port::publisher::Publisher<iceoryx2::prelude::ipc::Service, ipc_types::VelocityCommand, ()>,
    ) -> Self {
        Self { tx, seq: 0 }
    }

    /// Sends for `ms` milliseconds.
    pub fn send_for(&mut self, ms: u64, make: &dyn Fn(u64, u64) -> ipc_types::VelocityCommand) {
        let t0 = std::time::Instant::now();
        while t0.elapsed() < std::time::Duration::from_millis(ms) {
            self.seq += 1;
            self.tx.send_copy(make(self.seq, servod_ipc::clock::now_ns())).unwrap();
            std::thread::sleep(std::time::Duration::from_millis(2));
        }
    }

    /// Sends, 100 ms at a time, until `done` says so or `limit_ms` have passed: for a
    /// motion judged by how far the arm went, on a simulator that may run slower than real
    /// time when the machine is busy. Returns whether `done` said so.
    pub fn send_until(
        &mut self,
        limit_ms: u64,
        make: &dyn Fn(u64, u64) -> ipc_types::VelocityCommand,
        mut done: impl FnMut() -> bool,
    ) -> bool {
        let t0 = std::time::Instant::now();
        while t0.elapsed() < std::time::Duration::from_millis(limit_ms) {
            self.send_for(100, make);
            if done() {
                return true;
            }
        }
        false
    }
}

pub use servod_cell::overshoot::Overshoot;

/// Each world point's image offset from its goal (px) through `camera` at `pose`: what
/// [`Overshoot::observe`] takes. The closed-loop studies keep the target in front.
pub fn goal_offsets(
    camera: &servod_sim::world::Camera,
    pose: &nalgebra::Isometry3<f64>,
    world: &[nalgebra::Point3<f64>],
    desired: &servod::core::PointSet,
) -> Vec<nalgebra::Vector2<f64>> {
    world
        .iter()
        .enumerate()
        .map(|(i, p)| camera.project(pose, p).expect("in front").0 - desired.xy[i])
        .collect()
}

/// mock-robot's count of refusals for `reason` (`over_limit`, `non_finite`, …), from the
/// summary it prints at exit.
pub fn mock_robot_refusals(log: &str, reason: &str) -> u64 {
    log.split(&format!("{reason}="))
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("{reason} missing in {log}"))
}
