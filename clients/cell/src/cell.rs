//! A whole simulated cell as separate processes — servod, mock-robot, mock-tracker — on
//! service names of its own (the monitor that watches it is [`crate::monitor`]). Used by
//! the demo, the bench and the end-to-end tests.

use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::Duration;

use servod_sim::scenario::Scenario;

/// A command that runs the role `name` (`servod`, `mock-robot`, `mock-tracker`): this very
/// executable with `--role NAME` when it is a multi-call launcher
/// ([`crate::roles::dispatch`]), else the sibling binary of that name.
pub fn role_command(name: &str) -> Command {
    if crate::roles::self_launch() {
        let mut c = Command::new(std::env::current_exe().expect("current executable"));
        c.args([crate::roles::ROLE_FLAG, name]);
        c
    } else {
        Command::new(binary(name))
    }
}

/// Where the binaries are: next to the running executable (tests run from `target/*/deps`).
pub fn binary(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("current executable");
    let mut dir = exe.parent().expect("executable directory").to_path_buf();
    if dir.ends_with("deps") {
        dir.pop();
    }
    dir.join(name)
}

/// The four service names of a cell.
#[derive(Debug, Clone)]
pub struct Services {
    /// Frames.
    pub frames: String,
    /// Commands.
    pub commands: String,
    /// servod status.
    pub status: String,
    /// Robot state (what servod reads).
    pub state: String,
    /// The true camera's state, which the simulated camera renders from and the monitor
    /// judges by: the robot state where the robot moves the camera itself (mock-robot), the
    /// bridge's `--simulated-camera-state` in a franka-sim cell (whose robot state is the
    /// flange's, or the camera placed by the assumed hand-eye, as on a real arm).
    pub camera: String,
    /// The robot driver's health (DriverHealth).
    pub health: String,
    /// The Franka bridge's flange pose in the robot's base (a RobotState), for hand-eye
    /// calibration.
    pub flange: String,
}

impl Services {
    /// Names under `prefix`, as servod's configuration names them
    /// ([`servod::config::ServicesSection::under`]).
    pub fn under(prefix: &str) -> Self {
        let s = servod::config::ServicesSection::under(prefix);
        Self {
            frames: s.frames,
            commands: s.commands,
            status: s.status,
            camera: s.robot_state.clone(),
            state: s.robot_state,
            health: s.driver_health,
            flange: format!("{prefix}/flange"),
        }
    }

    /// The names as servod's configuration section.
    pub fn section(&self) -> servod::config::ServicesSection {
        servod::config::ServicesSection {
            frames: self.frames.clone(),
            commands: self.commands.clone(),
            status: self.status.clone(),
            robot_state: self.state.clone(),
            driver_health: self.health.clone(),
        }
    }
}

/// One of the cell's processes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The controller.
    Servod,
    /// The simulated arm.
    Robot,
    /// The simulated camera.
    Tracker,
}

impl Role {
    fn name(self) -> &'static str {
        match self {
            Role::Servod => "servod",
            Role::Robot => "mock-robot",
            Role::Tracker => "mock-tracker",
        }
    }
}

/// The running cell. Dropping it stops every process (SIGTERM, then SIGKILL).
pub struct Cell {
    /// Working directory (configs and logs).
    pub dir: PathBuf,
    /// Service names.
    pub services: Services,
    /// servod's configuration file.
    pub config: PathBuf,
    /// The scenario file given to the mocks.
    pub scenario_file: PathBuf,
    /// Extra arguments per role.
    pub extra: [Vec<String>; 3],
    /// Which process plays the camera.
    pub tracker: Tracker,
    /// Which process drives the arm: mock-robot, or the Franka bridge with these arguments
    /// ([`crate::franka::FrankaSetup::bridge_args`]).
    pub franka: Option<Vec<String>>,
    /// servod's law when set by [`Cell::use_law`], else the cell's own ([`Cell::law`]).
    law: Option<servod::config::LawSection>,
    /// servod's goal is the ideal pinhole image ([`Cell::undistort_with_true_camera`]).
    ideal_goal: bool,
    children: [Option<Child>; 3],
    starts: [u32; 3],
}

/// Which arm a cell drives (the `--cell` of servo-demo and servo-bench).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Arm {
    /// mock-robot.
    Mock,
    /// franka-sim (a simulated FR3 behind libfranka's own protocol) through the Franka bridge.
    FrankaSim,
}

/// Which process plays the camera.
#[derive(Debug, Clone, PartialEq)]
pub enum Tracker {
    /// mock-tracker: exact projections of the target points (plus the scenario's noise).
    Mock,
    /// servod-vision's `sim` source: the board rendered from the robot's camera pose and
    /// detected, with these files.
    Vision {
        /// The board file.
        board: PathBuf,
        /// The sim description (JSON) in the cell's directory.
        sim: PathBuf,
    },
}

fn idx(r: Role) -> usize {
    r as usize
}

impl Cell {
    /// Writes the configuration and scenario into `dir`, with services under `prefix`.
    pub fn new(scenario: &Scenario, dir: &Path, prefix: &str) -> anyhow::Result<Self> {
        let services = Services::under(prefix);
        let config = dir.join("servod.ron");
        std::fs::write(&config, scenario.servod_config(services.section())?)?;
        let scenario_file = dir.join("scenario.ron");
        std::fs::write(
            &scenario_file,
            ron::ser::to_string_pretty(scenario, Default::default())?,
        )?;
        Ok(Self {
            dir: dir.to_path_buf(),
            services,
            config,
            scenario_file,
            extra: Default::default(),
            tracker: Tracker::Mock,
            franka: None,
            law: None,
            ideal_goal: false,
            children: [None, None, None],
            starts: [0; 3],
        })
    }

    /// Plays the camera with servod-vision on `board`, a board or a mark target file (the
    /// scenario's target must be its points: [`crate::vision::Target::scenario`]), images
    /// blurred by `blur_px` with `noise_grey` of noise. Marks are seeded with where they
    /// are in the first image, as a user clicks on them (a copy in the cell's directory).
    pub fn use_vision(&mut self, board: &Path, blur_px: f64, noise_grey: f64) -> anyhow::Result<()> {
        let scenario = Scenario::load(&self.scenario_file)?;
        let target = crate::vision::Target::load(board)?;
        let sim = self.dir.join("vision-sim.json");
        let description = crate::vision::sim_description(&scenario, &target.to_world(), blur_px, noise_grey);
        std::fs::write(&sim, description)?;
        let board = match &target {
            crate::vision::Target::Tags(_) => board.to_path_buf(),
            crate::vision::Target::Marks(m) => {
                let seeded = self.dir.join("marks.ron");
                let text = ron::ser::to_string_pretty(&m.seeded_for(&scenario)?, Default::default())?;
                std::fs::write(&seeded, text)?;
                seeded
            }
        };
        self.tracker = Tracker::Vision { board, sim };
        self.write_config()
    }

    /// servod steers with `law` (instead of the cell's own, [`Cell::law`]).
    pub fn use_law(&mut self, law: servod::config::LawSection) -> anyhow::Result<()> {
        self.law = Some(law);
        self.write_config()
    }

    /// servod.ron from the scenario, the law, and the goal (ideal or through the lens).
    fn write_config(&self) -> anyhow::Result<()> {
        let scenario = Scenario::load(&self.scenario_file)?;
        let law = self.law.clone().unwrap_or_else(|| self.law(&scenario));
        let goal = match self.ideal_goal {
            true => Scenario {
                lens: servod_sim::world::Lens::NONE,
                ..scenario
            },
            false => scenario,
        };
        std::fs::write(
            &self.config,
            goal.servod_config_file(self.services.section(), law)?.to_ron(),
        )?;
        Ok(())
    }

    /// servod's own law in this cell: with servod-vision on a planar target through a
    /// pinhole, the law for a tracker that jitters by hundredths of a pixel (λ 12 at the
    /// goal: 1.21-1.22× the least time in servo-demo, overshoot 0.72-0.97 px); else the
    /// demo's (λ 4: the mock tracker's 0.2 px). At λ 12 a non-planar target under coarse
    /// calibration overshot by 3.5-6.6 px (2.6-4.3 at λ 4), and through the lens test's
    /// k1 = -0.3, undistorted, the cell settled in 0.95-1.58× the time of the same cell
    /// through a pinhole (three runs; 1.00-1.04× at λ 4), measured while the lens renderer
    /// still remapped the whole frame (its frames older): worth measuring again.
    fn law(&self, scenario: &Scenario) -> servod::config::LawSection {
        let pinhole = scenario.lens == servod_sim::world::Lens::NONE;
        match self.tracker {
            Tracker::Vision { .. } if scenario.plane_points.is_none() && pinhole => Scenario::vision_law(),
            _ => Scenario::demo_law(),
        }
    }

    /// servod-vision undistorts what it sees with the scenario's true camera and lens (a
    /// camera file in the cell's directory, as after a perfect calibration), and servod's
    /// goal is the ideal pinhole image of the desired pose, as `teach` with that camera
    /// file gives it. Without this call, a scenario's lens reaches servod uncorrected and
    /// the goal is what the lens shows at the desired pose.
    pub fn undistort_with_true_camera(&mut self) -> anyhow::Result<()> {
        let scenario = Scenario::load(&self.scenario_file)?;
        let camera = self.dir.join("camera.ron");
        std::fs::write(&camera, crate::vision::camera_file(&scenario))?;
        self.extra[idx(Role::Tracker)].extend(["--camera".to_string(), camera.display().to_string()]);
        self.ideal_goal = true;
        self.write_config()
    }

    /// Drives the arm with servod's Franka bridge against franka-sim (which the caller
    /// starts: [`crate::franka::FrankaSim`]); servod gets the setup's hand-eye calibration.
    pub fn use_franka(&mut self, setup: &crate::franka::FrankaSetup) -> anyhow::Result<()> {
        let scenario = Scenario::load(&self.scenario_file)?;
        let s = &self.services;
        let file = setup.servod_config(&scenario, s.section())?;
        std::fs::write(&self.config, file.to_ron())?;
        self.services.camera = format!("{}/simulated_camera", self.services.health.trim_end_matches("/health"));
        self.franka = Some(setup.bridge_args());
        Ok(())
    }

    /// The bridge's summary of its n-th run (1-based), written when it exits.
    pub fn bridge_stats(&self, n: u32) -> PathBuf {
        self.dir.join(format!("franka-bridge.{n}.json"))
    }

    fn label(&self, role: Role) -> &'static str {
        match (role, &self.franka) {
            (Role::Robot, Some(_)) => "franka-bridge",
            _ => role.name(),
        }
    }

    /// The command line the cell runs `role` with (the soak starts a second bridge by
    /// mistake with it).
    pub fn command(&self, role: Role) -> Command {
        let s = &self.services;
        if let (Role::Robot, Some(args)) = (role, &self.franka) {
            let mut c =
                crate::franka::realtime_command(&crate::franka::servod_franka(), crate::franka::BRIDGE_FIFO_PRIORITY);
            c.args([
                "bridge",
                "--commands",
                &s.commands,
                "--state",
                &s.state,
                "--health",
                &s.health,
                "--flange",
                &s.flange,
                "--simulated-camera-state",
                &s.camera,
                "--recover",
                "--stats",
            ])
            .arg(self.bridge_stats(self.starts[idx(role)]))
            .args(args);
            c.args(&self.extra[idx(role)]);
            return c;
        }
        if let (Role::Tracker, Tracker::Vision { board, sim }) = (role, &self.tracker) {
            // At servod-vision.service's niceness ([`crate::vision::TRACKER_NICE`]): before
            // the host's ordinary load, which would otherwise starve servod of frames.
            let mut c = Command::new("nice");
            c.args(["-n", &crate::vision::TRACKER_NICE.to_string()])
                .arg(crate::vision::servod_vision());
            // servod-vision reads servod.ron through `servod config get`.
            c.env("SERVOD_BIN", binary("servod"));
            c.args(["run", "--target"])
                .arg(board)
                .arg("--config")
                .arg(&self.config)
                .args(["--source", "sim", "--sim"])
                .arg(sim)
                .args(["--state", &s.camera]);
            c.args(&self.extra[idx(role)]);
            return c;
        }
        let mut c = role_command(role.name());
        match role {
            Role::Servod => {
                c.args(["run", "--config"]).arg(&self.config);
            }
            Role::Robot => {
                c.arg("--scenario").arg(&self.scenario_file).args([
                    "--commands",
                    &s.commands,
                    "--state",
                    &s.state,
                    "--health",
                    &s.health,
                ]);
            }
            Role::Tracker => {
                c.arg("--scenario")
                    .arg(&self.scenario_file)
                    .args(["--frames", &s.frames, "--state", &s.camera]);
            }
        }
        c.args(&self.extra[idx(role)]);
        c
    }

    /// Starts (or restarts) a process; its stderr and stdout go to `<role>.<n>.log` in the
    /// directory (servod-vision closes a run with a JSON summary on stdout).
    pub fn start(&mut self, role: Role) -> anyhow::Result<()> {
        let i = idx(role);
        self.starts[i] += 1;
        let log = std::fs::File::create(self.dir.join(format!("{}.{}.log", self.label(role), self.starts[i])))?;
        let child = self
            .command(role)
            .stdout(log.try_clone()?)
            .stderr(log)
            .spawn()
            .map_err(|e| anyhow::anyhow!("starting {}: {e}", self.label(role)))?;
        self.children[i] = Some(child);
        Ok(())
    }

    /// Sends `signal` and waits (up to 10 s) for the process to exit; it is reaped, so a
    /// successor's node creation can clean up after a `kill -9`.
    pub fn signal(&mut self, role: Role, signal: i32) -> Option<std::process::ExitStatus> {
        let mut child = self.children[idx(role)].take()?;
        // SAFETY: plain kill(2) on our own child's pid.
        unsafe { libc::kill(child.id() as i32, signal) };
        servod::command_line::wait_or_kill(&mut child, Duration::from_secs(10)).status
    }

    /// Process id of a running role.
    pub fn pid(&self, role: Role) -> Option<u32> {
        self.children[idx(role)].as_ref().map(|c| c.id())
    }

    /// Whether the process is running.
    pub fn is_running(&mut self, role: Role) -> bool {
        matches!(self.children[idx(role)].as_mut().map(|c| c.try_wait()), Some(Ok(None)))
    }

    /// The text of a role's n-th log (1-based).
    pub fn log(&self, role: Role, n: u32) -> String {
        std::fs::read_to_string(self.dir.join(format!("{}.{n}.log", self.label(role)))).unwrap_or_default()
    }

    /// Stops every process with SIGTERM; returns their exit statuses (servod, robot, tracker).
    pub fn stop_all(&mut self) -> [Option<std::process::ExitStatus>; 3] {
        [
            self.signal(Role::Servod, libc::SIGTERM),
            self.signal(Role::Tracker, libc::SIGTERM),
            self.signal(Role::Robot, libc::SIGTERM),
        ]
    }
}

impl Drop for Cell {
    fn drop(&mut self) {
        self.stop_all();
    }
}
