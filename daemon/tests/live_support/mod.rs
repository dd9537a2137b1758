//! What the live tests share: a cell of service names and a configuration for servod, a
//! peer that plays the tracker and the robot driver, and servod's child process.
#![allow(dead_code)] // each test binary uses its own part of it

pub use std::process::{Command, Stdio};

pub use servod::config::{ConfigFile, ServicesSection, Trigger};
pub use servod_testkit::Guard;

/// deploy/servod.ron as a typed file the tests change.
pub fn example() -> ConfigFile {
    // A constant λ of 0.1: the live tests judge screws that scale with λ.
    let mut f = servod::config::shipped::file();
    f.law.gain = servod::config::GainSection::Constant(0.1);
    f
}
pub use std::sync::atomic::{AtomicU32, Ordering};
pub use std::time::{Duration, Instant};

pub use iceoryx2::prelude::*;
pub use ipc_types::{status_code, FeatureFrame, Status, VelocityCommand};

static COUNTER: AtomicU32 = AtomicU32::new(0);

pub const DESIRED: [(f64, f64); 4] = [(250.0, 170.0), (390.0, 170.0), (390.0, 310.0), (250.0, 310.0)];

pub struct Cell {
    pub dir: tempfile::TempDir,
    pub frames: String,
    pub commands: String,
    pub status: String,
}

impl Cell {
    pub fn new(rate_hz: f64) -> Self {
        Self::with(rate_hz, Trigger::Timer)
    }

    pub fn with(rate_hz: f64, trigger: Trigger) -> Self {
        Self::with_spin(rate_hz, trigger, 0.0, false)
    }

    /// With `run.spin_us` (frame trigger only) and `run.notify_commands`.
    pub fn with_spin(rate_hz: f64, trigger: Trigger, spin_us: f64, notify_commands: bool) -> Self {
        let n = COUNTER.fetch_add(1, Ordering::SeqCst);
        let prefix = format!("servod-test/{}/{n}", std::process::id());
        let cell = Cell {
            dir: tempfile::tempdir().unwrap(),
            frames: format!("{prefix}/frames"),
            commands: format!("{prefix}/command"),
            status: format!("{prefix}/status"),
        };
        let mut cfg = example();
        cfg.run.rate_hz = rate_hz;
        cfg.run.trigger = trigger;
        cfg.run.spin_us = spin_us;
        cfg.run.notify_commands = notify_commands;
        // The shipped file asks for a CPU idle-latency limit; only the test of it does here.
        cfg.run.cpu_dma_latency_us = None;
        // At 10 Hz one period is 100 ms: commands must stay valid for two.
        cfg.run.command_validity_ms = cfg.run.command_validity_ms.max(2000.0 / rate_hz);
        cfg.safety.frame_timeout_ms = cfg.safety.frame_timeout_ms.max(3000.0 / rate_hz);
        cfg.services = ServicesSection {
            frames: cell.frames.clone(),
            commands: cell.commands.clone(),
            status: cell.status.clone(),
            robot_state: format!("{}/robot-state", cell.frames),
            driver_health: format!("{}/health", cell.frames),
        };
        // The loop's mechanics, with each frame's screw held as computed (the frame-age
        // compensation has its own tests).
        cfg.robot.compensation = servod::config::Compensation::Off;
        std::fs::write(cell.config(), cfg.to_ron()).unwrap();
        cell
    }

    pub fn config(&self) -> std::path::PathBuf {
        self.dir.path().join("servod.ron")
    }

    /// servod as a child that is killed if the test fails (the guard's drop).
    pub fn start_servod(&self) -> Guard {
        Guard::spawn(
            Command::new(env!("CARGO_BIN_EXE_servod"))
                .args(["run", "--config", self.config().to_str().unwrap()])
                .stdout(Stdio::null())
                .stderr(Stdio::piped()),
        )
    }
}

pub struct Peer {
    pub node: Node<ipc::Service>,
    pub frames: iceoryx2::port::publisher::Publisher<ipc::Service, FeatureFrame, ()>,
    pub commands: iceoryx2::port::subscriber::Subscriber<ipc::Service, VelocityCommand, ()>,
    pub seq: u64,
}

pub fn service<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
) -> iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()> {
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        match node
            .service_builder(&ServiceName::new(name).unwrap())
            .publish_subscribe::<T>()
            .subscriber_max_buffer_size(1)
            .history_size(0)
            .enable_safe_overflow(true)
            .max_publishers(1) // servod's services admit one publisher
            .open_or_create()
        {
            Ok(s) => return s,
            Err(e) if Instant::now() > deadline => panic!("{name}: {e:?}"),
            Err(_) => std::thread::sleep(Duration::from_millis(20)),
        }
    }
}

pub fn now_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

impl Peer {
    /// A subscriber to servod's Status (the newest one).
    pub fn status(&self, cell: &Cell) -> iceoryx2::port::subscriber::Subscriber<ipc::Service, Status, ()> {
        service::<Status>(&self.node, &cell.status)
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .unwrap()
    }

    pub fn new(cell: &Cell) -> Self {
        let node = NodeBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .unwrap();
        let frames = service::<FeatureFrame>(&node, &cell.frames)
            .publisher_builder()
            .create()
            .unwrap();
        let commands = service::<VelocityCommand>(&node, &cell.commands)
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .unwrap();
        Peer {
            node,
            frames,
            commands,
            seq: 0,
        }
    }

    /// Publishes the desired image shifted by (du, dv) pixels.
    pub fn publish(&mut self, du: f64, dv: f64) {
        self.seq += 1;
        let mut f = FeatureFrame {
            seq: self.seq,
            point_count: 4,
            valid_mask: 0b1111,
            ..FeatureFrame::default()
        };
        // A live camera's points differ from frame to frame (servod stops on a frozen
        // stream): 1e-12 px of jitter keeps the same image.
        let jitter = 1e-12 * (self.seq % 2) as f64;
        for (i, (u, v)) in DESIRED.iter().enumerate() {
            f.points[i] = [u + du + jitter, v + dv];
        }
        f.capture_stamp_ns = now_ns();
        f.publish_stamp_ns = f.capture_stamp_ns;
        self.frames.send_copy(f).unwrap();
    }

    pub fn latest(&self) -> Option<VelocityCommand> {
        let mut last = None;
        while let Ok(Some(s)) = self.commands.receive() {
            last = Some(*s);
        }
        last
    }

    /// Polls until `pred` holds for a received command, or the deadline.
    pub fn wait_for(
        &mut self,
        deadline: Duration,
        mut publish: impl FnMut(&mut Self),
        pred: impl Fn(&VelocityCommand) -> bool,
    ) -> Option<(VelocityCommand, Duration)> {
        let t0 = Instant::now();
        while t0.elapsed() < deadline {
            publish(self);
            if let Some(c) = self.latest() {
                if pred(&c) {
                    return Some((c, t0.elapsed()));
                }
            }
            std::thread::sleep(Duration::from_micros(500));
        }
        None
    }
}

/// Sends `sig` and waits (10 s at most) for servod to exit; its stderr.
pub fn stop(child: Guard, sig: i32) -> (std::process::ExitStatus, String) {
    child.signal(sig);
    let out = child.output_within(Duration::from_secs(10));
    (out.status, String::from_utf8_lossy(&out.stderr).into_owned())
}

pub fn finite(c: &VelocityCommand) -> bool {
    c.screw.iter().all(|v| v.is_finite())
}
