//! Watches a cell through its services, as a user's monitoring would: servod's Status,
//! the robot's state, the frames; and where the points truly are against their goal.

use std::time::{Duration, Instant};

use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use ipc_types::{FeatureFrame, RobotState, Status};
use nalgebra::Isometry3;
use servod_ipc::ports;
use servod_sim::scenario::Scenario;

use crate::cell::Services;
use crate::overshoot::Overshoot;

/// Watches a cell through its services: servod's status, the robot's state, the frames.
pub struct Monitor {
    _node: Node<ipc::Service>,
    status: Subscriber<ipc::Service, Status, ()>,
    state: Subscriber<ipc::Service, RobotState, ()>,
    frames: Subscriber<ipc::Service, FeatureFrame, ()>,
    /// Newest status.
    pub last_status: Option<Status>,
    /// Newest robot state.
    pub last_state: Option<RobotState>,
    /// Newest frame.
    pub last_frame: Option<FeatureFrame>,
    /// Point tracks in the image (one entry per new frame where the point was seen).
    pub tracks: Vec<Vec<(f64, f64)>>,
}

impl Monitor {
    /// Subscribes to the cell's services.
    pub fn new(services: &Services, points: usize) -> anyhow::Result<Self> {
        let node = ports::node("servod-monitor")?;
        let p = Duration::from_secs(5);
        let status = ports::latest_subscriber(&ports::latest_value_service::<Status>(&node, &services.status, p)?)?;
        let state = ports::latest_subscriber(&ports::latest_value_service::<RobotState>(&node, &services.camera, p)?)?;
        let frames = ports::latest_subscriber(&ports::latest_value_service::<FeatureFrame>(
            &node,
            &services.frames,
            p,
        )?)?;
        Ok(Self {
            _node: node,
            status,
            state,
            frames,
            last_status: None,
            last_state: None,
            last_frame: None,
            tracks: vec![Vec::new(); points],
        })
    }

    /// Takes the newest of everything.
    pub fn poll(&mut self) {
        while let Ok(Some(s)) = self.status.receive() {
            self.last_status = Some(*s);
        }
        while let Ok(Some(s)) = self.state.receive() {
            self.last_state = Some(*s);
        }
        while let Ok(Some(f)) = self.frames.receive() {
            if self.last_frame.is_none_or(|l| l.seq != f.seq) {
                for (i, t) in self.tracks.iter_mut().enumerate() {
                    if i < 64 && (f.valid_mask >> i) & 1 == 1 {
                        t.push((f.points[i][0], f.points[i][1]));
                    }
                }
            }
            self.last_frame = Some(*f);
        }
    }

    /// The camera pose of the newest robot state.
    pub fn camera_pose(&self) -> Option<Isometry3<f64>> {
        self.last_state.as_ref().map(servod::cycle::wire::camera_pose_from_wire)
    }

    /// Largest distance (px) between where the points truly are now (noise-free) and the
    /// desired image; `None` before the first state or when a point is out of view.
    pub fn pixel_error(&self, scenario: &Scenario) -> Option<f64> {
        let now = self.true_pixels(scenario)?;
        let want = scenario.desired_pixels();
        Some(
            (0..now.len)
                .map(|i| (now.xy[i] - want.xy[i]).norm())
                .fold(0.0, f64::max),
        )
    }

    /// Where the points truly are now (noise-free, the true camera at the robot's pose);
    /// `None` before the first state or when a point is out of view.
    pub fn true_pixels(&self, scenario: &Scenario) -> Option<servod::core::PointSet> {
        let pose = self.camera_pose()?;
        let mut cam = scenario.true_camera(0);
        cam.imperfections = servod_sim::world::Imperfections::NONE;
        let now = cam.render(&pose, &scenario.world());
        (now.count_valid() == scenario.target.len()).then_some(now)
    }

    /// Polls until `pred` holds (every 2 ms), up to `limit`; how long it took.
    pub fn wait_until(&mut self, limit: Duration, mut pred: impl FnMut(&Monitor) -> bool) -> Option<Duration> {
        let t0 = Instant::now();
        while t0.elapsed() < limit {
            self.poll();
            if pred(self) {
                return Some(t0.elapsed());
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        None
    }

    /// Seconds until every point stayed within `tol_px` of its goal for 1 s (counted from
    /// now, to the start of that second), or `None` within `limit`.
    pub fn settle(&mut self, scenario: &Scenario, tol_px: f64, limit: Duration) -> Option<f64> {
        self.settle_watching(scenario, tol_px, limit, &mut Overshoot::new(scenario.target.len()))
    }

    /// [`Self::settle`], showing `overshoot` where the points truly are at every sample.
    pub fn settle_watching(
        &mut self,
        scenario: &Scenario,
        tol_px: f64,
        limit: Duration,
        overshoot: &mut Overshoot,
    ) -> Option<f64> {
        let t0 = Instant::now();
        let goal = scenario.desired_pixels();
        let mut since: Option<Instant> = None;
        while t0.elapsed() < limit {
            self.poll();
            if let Some(now) = self.true_pixels(scenario) {
                let d: Vec<_> = (0..goal.len).map(|i| now.xy[i] - goal.xy[i]).collect();
                overshoot.observe(&d);
            }
            match self.pixel_error(scenario) {
                Some(e) if e < tol_px => {
                    let s = *since.get_or_insert_with(Instant::now);
                    if s.elapsed() >= Duration::from_secs(1) {
                        return Some(s.duration_since(t0).as_secs_f64());
                    }
                }
                _ => since = None,
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        None
    }

    /// Seconds from `t0` until the measured camera came to rest: the start of the first
    /// 100 ms over which it moved less than 0.1 mm (1 mm/s), sampled every 10 ms; `None`
    /// if not by `t0 + limit`.
    pub fn time_to_rest(&mut self, t0: Instant, limit: Duration) -> Option<f64> {
        let mut track: Vec<(f64, nalgebra::Vector3<f64>)> = Vec::new();
        while t0.elapsed() < limit {
            self.poll();
            if let Some(p) = self.camera_pose().map(|p| p.translation.vector) {
                track.push((t0.elapsed().as_secs_f64(), p));
                let now = track.last().map_or(0.0, |t| t.0);
                if let Some(i) = track.iter().rposition(|(t, _)| *t <= now - 0.1) {
                    let (ts, ps) = track[i];
                    if track[i..].iter().all(|(_, p)| (p - ps).norm() < 1e-4) {
                        return Some(ts);
                    }
                }
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        None
    }

    /// Norm of the robot's current camera twist.
    pub fn speed(&self) -> f64 {
        self.last_state
            .map_or(0.0, |s| s.twist.iter().map(|v| v * v).sum::<f64>().sqrt())
    }
}
