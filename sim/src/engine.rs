//! The closed loop in simulated time, without IPC: the camera renders a frame every
//! `frame_every` ticks, servod's cycle ([`Pipeline::tick`]) turns it into a screw, and the
//! robot moves the camera by that screw for one tick. servo-sim's study and the closed-loop
//! tests all run this one loop; the live cell runs the same pieces in separate processes.
//! A frame may reach servod some ticks after its capture (a real camera's exposure,
//! transfer and detection), and the robot may report the camera's pose every tick.

use std::collections::VecDeque;

use nalgebra::{Isometry3, Point3, Vector6};
use servod::config::Config;
use servod::cycle::frame::Frame;
use servod::cycle::motion::RobotSample;
use servod::cycle::pipeline::{Command, Pipeline};

use crate::world::{adjoint, integrate, Camera};

/// The time of the first tick, ns (any positive instant: the pipeline only uses differences).
pub const T0_NS: u64 = 1_000_000_000;

/// Camera, controller and robot closed on one another.
#[derive(Debug)]
pub struct ClosedLoop {
    /// servod's cycle, as the live loop runs it.
    pub pipeline: Pipeline,
    /// The camera the tracker sees through (its noise and dropout apply).
    pub camera: Camera,
    /// The target's points in the world frame.
    pub world: Vec<Point3<f64>>,
    /// The camera's true pose in the world.
    pub pose: Isometry3<f64>,
    tick_s: f64,
    tick_ns: u64,
    frame_every: u64,
    /// Inverse of the hand-eye error: how the robot's camera twist differs from the command.
    hand_eye_inv: Isometry3<f64>,
    ticks: u64,
    frames: u64,
    /// Ticks from a frame's capture to its delivery to servod.
    latency_ticks: u64,
    /// Frames captured, not yet delivered.
    in_flight: VecDeque<Frame>,
    /// The robot reports the camera's pose to servod every tick.
    robot_state: bool,
    /// The twist the robot executed last tick, in the camera frame it believes in.
    twist: Vector6<f64>,
}

/// What one tick did.
#[derive(Debug, Clone, Copy)]
pub struct Tick {
    /// Simulated time of the tick, s from the start.
    pub t_s: f64,
    /// The frame delivered to servod at this tick (captured `latency` ticks before), if any.
    pub frame: Option<Frame>,
    /// The command servod sent (the robot executed its screw).
    pub command: Command,
}

impl ClosedLoop {
    /// A loop from `start`, ticking every `tick_s` seconds, a frame every `frame_every` ticks
    /// (1: one tick per frame, as the paper's experiments run).
    pub fn new(
        config: &Config,
        camera: Camera,
        world: Vec<Point3<f64>>,
        start: Isometry3<f64>,
        tick_s: f64,
        frame_every: u64,
    ) -> Self {
        ClosedLoop {
            pipeline: Pipeline::new(config),
            camera,
            world,
            pose: start,
            tick_s,
            tick_ns: (tick_s * 1e9).round() as u64,
            frame_every: frame_every.max(1),
            hand_eye_inv: Isometry3::identity(),
            ticks: 0,
            frames: 0,
            latency_ticks: 0,
            in_flight: VecDeque::new(),
            robot_state: false,
            twist: Vector6::zeros(),
        }
    }

    /// Each frame reaches servod `ticks` ticks after its capture (stamped at the capture).
    pub fn with_latency(mut self, ticks: u64) -> Self {
        self.latency_ticks = ticks;
        self
    }

    /// The robot reports the camera's true pose and twist to servod every tick, as the
    /// Franka bridge and mock-robot publish robot state.
    pub fn with_robot_state(mut self) -> Self {
        self.robot_state = true;
        self
    }

    /// The robot executes every screw through a hand-eye transform that is off by `error`
    /// (the camera's true pose in the frame the robot believes is the camera's).
    pub fn with_hand_eye_error(mut self, error: Isometry3<f64>) -> Self {
        self.hand_eye_inv = error.inverse();
        self
    }

    /// Ticks run so far.
    pub fn ticks(&self) -> u64 {
        self.ticks
    }

    /// The clock of the next tick, ns.
    pub fn now_ns(&self) -> u64 {
        T0_NS + self.ticks * self.tick_ns
    }

    /// One tick: render (when a frame is due), deliver the frame whose latency has passed,
    /// report the robot's state, run the cycle, move the camera.
    pub fn tick(&mut self) -> Tick {
        let now = self.now_ns();
        if self.ticks.is_multiple_of(self.frame_every) {
            self.frames += 1;
            let f = Frame {
                seq: self.frames,
                stamp_ns: now,
                count: self.world.len(),
                points: self.camera.render(&self.pose, &self.world),
            };
            self.in_flight.push_back(f);
        }
        let due = self.latency_ticks * self.tick_ns;
        let mut frame = None;
        while self.in_flight.front().is_some_and(|f| f.stamp_ns + due <= now) {
            frame = self.in_flight.pop_front(); // a newer one supersedes it, as on the bus
        }
        if self.robot_state {
            // The robot reports where it believes the camera is: the true camera moved
            // back by the hand-eye error (true = believed · error).
            let believed = self.pose * self.hand_eye_inv;
            let sample = RobotSample::camera(1, self.ticks + 1, now, &believed, self.twist.into());
            let _ = self.pipeline.observe_robot(now, &sample);
        }
        let command = self.pipeline.tick(now, frame.as_ref());
        let camera_twist = adjoint(&self.hand_eye_inv, &command.screw);
        self.twist = command.screw; // the believed camera's twist is the one commanded
        self.pose = integrate(&self.pose, &camera_twist, self.tick_s);
        let t_s = self.ticks as f64 * self.tick_s;
        self.ticks += 1;
        Tick { t_s, frame, command }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::Scenario;
    use crate::study::LawChoice;
    use crate::world::Imperfections;
    use servod::config::Scheme;

    #[test]
    fn frames_come_every_n_ticks_and_the_camera_moves_by_the_screw() {
        let s: Scenario = ron::from_str(crate::study::BUILTIN_SCENARIOS[0].1).unwrap();
        let file = s
            .servod_config_file(
                servod::config::ServicesSection::under("t"),
                LawChoice::new(Scheme::TwoAndAHalfD).law(),
            )
            .unwrap();
        let mut cam = s.true_camera(0);
        cam.imperfections = Imperfections::NONE;
        let mut l = ClosedLoop::new(&file.validate().unwrap(), cam, s.world(), s.initial.pose(), 1e-3, 4);
        let mut moved = 0.0;
        for k in 0..40u64 {
            let before = l.pose;
            let t = l.tick();
            assert_eq!(t.frame.is_some(), k % 4 == 0, "tick {k}");
            // The pose changed by exp(screw·dt): its displacement is |v|·dt to first order.
            let v = t.command.screw.fixed_rows::<3>(0).norm();
            let d = (l.pose.translation.vector - before.translation.vector).norm();
            assert!(
                (d - v * 1e-3).abs() <= 0.05 * v * 1e-3 + 1e-12,
                "tick {k}: {d} vs {}",
                v * 1e-3
            );
            moved += d;
        }
        assert!(moved > 0.0, "the camera never moved");
        assert_eq!(l.ticks(), 40);
    }
}
