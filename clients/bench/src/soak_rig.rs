//! The rig of `servo-bench soak --cell franka-sim`: the cell with its monitor, the bridge's
//! health subscription, and the moves between faults (a new start, an arm at rest).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use ipc_types::{screw_frame, status_code, DriverHealth, VelocityCommand};
use nalgebra::Vector3;
use rand::rngs::StdRng;
use rand::Rng;
use servod_ipc::clock::now_ns;
use servod_ipc::ports;
use servod_sim::scenario::Scenario;

use servod_cell::cell::{Cell, Role};
use servod_cell::franka::{FrankaSetup, FrankaSim};
use servod_cell::monitor::Monitor;
use servod_cell::vision;

/// Every point within this of its goal for a second: converged (as in the cell tests).
pub(super) const TOLERANCE_PX: f64 = 0.5;

/// The cell and what watches it.
pub(super) struct Rig {
    pub(super) cell: Cell,
    pub(super) monitor: Monitor,
    pub(super) scenario: Scenario,
    pub(super) node: Node<ipc::Service>,
    pub(super) health: Subscriber<ipc::Service, DriverHealth, ()>,
    pub(super) last_health: Option<DriverHealth>,
    pub(super) sim_file: PathBuf,
    pub(super) sim: FrankaSim,
}

impl Rig {
    pub(super) fn poll(&mut self) {
        self.monitor.poll();
        while let Ok(Some(h)) = self.health.receive() {
            self.last_health = Some(*h);
        }
    }

    /// The bridge's reflex count as (its pid, the count).
    pub(super) fn reflexes(&self) -> (u64, u64) {
        self.last_health.map_or((0, 0), |h| (h.pid, h.reflexes))
    }

    /// Waits until servod drives the arm (the camera faster than 1 cm/s).
    pub(super) fn moving(&mut self, limit: Duration) -> bool {
        let t0 = Instant::now();
        while t0.elapsed() < limit {
            self.poll();
            if self.monitor.speed() > 0.01 {
                return true;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        false
    }

    pub(super) fn position(&mut self) -> Option<Vector3<f64>> {
        self.poll();
        self.monitor.camera_pose().map(|p| p.translation.vector)
    }

    pub(super) fn converge(&mut self, limit: Duration) -> Option<f64> {
        self.poll();
        let r = self.monitor.settle(&self.scenario, TOLERANCE_PX, limit);
        self.poll();
        r
    }

    pub(super) fn time_to_rest(&mut self, t0: Instant, limit: Duration) -> Option<f64> {
        let r = self.monitor.time_to_rest(t0, limit);
        self.poll();
        r
    }

    /// Waits for a Status from the servod running now, stamped after `after_ns`, not stale.
    pub(super) fn servod_alive(&mut self, after_ns: u64, limit: Duration) -> bool {
        let t0 = Instant::now();
        while t0.elapsed() < limit {
            self.poll();
            let pid = self.cell.pid(Role::Servod).map(u64::from);
            if self
                .monitor
                .last_status
                .is_some_and(|s| s.stamp_ns > after_ns && Some(s.pid) == pid && s.last_status != status_code::STALE)
            {
                return true;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        false
    }

    /// Waits for the bridge running now to report its health, stamped after `after_ns`.
    pub(super) fn bridge_alive(&mut self, after_ns: u64, limit: Duration) -> Option<DriverHealth> {
        let t0 = Instant::now();
        while t0.elapsed() < limit {
            self.poll();
            let pid = self.cell.pid(Role::Robot).map(u64::from);
            if let Some(h) = self.last_health.filter(|h| h.stamp_ns > after_ns && Some(h.pid) == pid) {
                return Some(h);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }

    /// Hides tag `tag` in the rendered images from now for `seconds` (servod-vision re-reads
    /// its sim description when it changes).
    pub(super) fn hide_tag(&self, tag: u32, seconds: f64) -> anyhow::Result<()> {
        let mut spec: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&self.sim_file)?)?;
        let at = now_ns() as f64 * 1e-9;
        spec["occlude_at"] = serde_json::json!([[tag, at, seconds]]);
        let tmp = self.sim_file.with_extension("json.tmp");
        std::fs::write(&tmp, spec.to_string())?;
        std::fs::rename(&tmp, &self.sim_file)?;
        Ok(())
    }
}

/// Sends `make(seq, now)` every millisecond for `ms` from a publisher of its own on the
/// command service (servod must not be running: the service admits one publisher).
pub(super) fn send_for(
    publisher: &iceoryx2::port::publisher::Publisher<ipc::Service, VelocityCommand, ()>,
    ms: u64,
    make: &dyn Fn(u64, u64) -> VelocityCommand,
) {
    let t0 = Instant::now();
    let mut seq = 0;
    while t0.elapsed() < Duration::from_millis(ms) {
        seq += 1;
        let _ = publisher.send_copy(make(seq, now_ns()));
        std::thread::sleep(Duration::from_millis(1));
    }
}

pub(super) fn command(seq: u64, stamp_ns: u64, valid_until_ns: u64, screw: [f64; 6]) -> VelocityCommand {
    VelocityCommand {
        seq,
        frame_seq: 0,
        stamp_ns,
        valid_until_ns,
        screw,
        error_norm: f64::NAN,
        status: status_code::OK,
        screw_frame: screw_frame::CAMERA,
        reserved: [0; 6],
    }
}

/// `n` busy processes beside the cell for `seconds` (a CPU hog, as another program would be).
pub(super) fn cpu_hog(n: usize, seconds: f64) -> Vec<Child> {
    (0..n)
        .filter_map(|_| {
            Command::new("timeout")
                .arg(format!("{seconds}"))
                .args(["sh", "-c", "while :; do :; done"])
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .ok()
        })
        .collect()
}

pub(super) fn setup(dir: &Path) -> anyhow::Result<Rig> {
    let board = vision::Board::load(&vision::shipped_board_file())?;
    let scenario = vision::scenario(&board);
    let prefix = format!("servo-soak-cell/{}", std::process::id());
    let mut cell = Cell::new(&scenario, dir, &prefix)?;
    cell.use_vision(&vision::shipped_board_file(), 0.5, 1.0)?;
    cell.use_franka(&FrankaSetup::for_scenario(&scenario))?;
    let monitor = Monitor::new(&cell.services, scenario.target.len())?;
    let node = ports::node("servo-soak-cell")?;
    let health = ports::latest_subscriber(&ports::latest_value_service::<DriverHealth>(
        &node,
        &cell.services.health,
        Duration::from_secs(5),
    )?)?;
    let sim = FrankaSim::start(dir, Duration::from_secs(60))?;
    let sim_file = dir.join("vision-sim.json");
    Ok(Rig {
        cell,
        monitor,
        scenario,
        node,
        health,
        last_health: None,
        sim_file,
        sim,
    })
}

/// Starts the bridge and waits until the arm is at the scenario's start pose.
pub(super) fn start_bridge(rig: &mut Rig) -> anyhow::Result<()> {
    rig.cell.start(Role::Robot)?;
    let want = rig.scenario.initial.pose();
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(60) {
        rig.poll();
        if rig
            .monitor
            .camera_pose()
            .is_some_and(|p| (want.inverse() * p).translation.vector.norm() < 2e-3)
        {
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    anyhow::bail!(
        "the bridge never reached its start pose:\n{}\nfranka-sim's aborts: {:?}",
        rig.cell.log(Role::Robot, 1),
        rig.sim.aborts()
    )
}

/// servod stopped, the arm moved for 1–2 s by an honest random screw, brought to rest,
/// servod started again: a new start displacement to converge from.
pub(super) fn retarget(rig: &mut Rig, rng: &mut StdRng) -> anyhow::Result<()> {
    rig.cell.signal(Role::Servod, libc::SIGTERM);
    let svc =
        ports::latest_value_service::<VelocityCommand>(&rig.node, &rig.cell.services.commands, Duration::from_secs(3))?;
    let publisher = ports::publisher(&svc)?;
    // Sideways and back (the camera's z looks at the board), and a turn about the optical
    // axis: 3–6 cm and up to 0.4 rad, which keeps the board in view.
    let dir = Vector3::new(
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..0.0),
    );
    let v = dir.normalize() * 0.03;
    let w = Vector3::new(0.0, 0.0, rng.random_range(-0.2..0.2));
    let ms = rng.random_range(1000..2000);
    send_for(&publisher, ms, &|s, now| {
        command(s, now, now + 50_000_000, [v.x, v.y, v.z, w.x, w.y, w.z])
    });
    drop(publisher);
    let _ = rig.time_to_rest(Instant::now(), Duration::from_secs(5));
    rig.cell.start(Role::Servod)
}
