//! One cycle of servod from a (possibly absent) frame to the command that goes to the robot:
//! validation → control core → watchdog → saturation → acceleration limit → the driver's
//! limits → non-finite guard.
//! The live loop and `servod replay` both drive this type, so they cannot fork; time is
//! injected (`now_ns`), which is what makes replay deterministic.

use crate::config::{Compensation, Config};
use crate::core::hand_eye::HandEye;
use crate::core::propagation::propagate;
use crate::core::step::NormalPrior;
use crate::core::{Controller, Law, PointSet, Screw, StepOutput};
use crate::cycle::diverge::DivergeWatch;
use crate::cycle::driver_limits::{Published, Standing};
use crate::cycle::frame::{validate, Frame, FrameReject, FrameRules};
use crate::cycle::frame_fusion::{FrameFusion, FusionState};
use crate::cycle::motion::{CameraMotion, MotionCounters, MotionSource, RobotReject, RobotSample};
use crate::cycle::safety::{limit_acceleration, saturate, SafetyLimits};
use crate::cycle::stall::{moves_a_camera, same_points, StallWatch};
pub use crate::cycle::status::Counters;
use crate::cycle::status::{Reason, StatusCode};

/// What the cycle sends.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// The screw, finite by construction.
    pub screw: Screw,
    /// Why the screw is what it is.
    pub status: StatusCode,
    /// ‖e‖ of the last valid frame (NaN before any).
    pub e_norm: f64,
    /// The reference point of the last valid frame (the configured one before any, and
    /// unless D's reference switch moved it).
    pub reference_point: u8,
    /// seq of the newest frame seen (0 before any).
    pub frame_seq: u64,
    /// The standing of a configured n* (whether it constrained the last fit, refuted).
    pub normal_prior: NormalPrior,
    /// How the frame was brought to now, and its age then, ns.
    pub compensation: (MotionSource, u64),
    /// The last frame's share of its fused task state, and d* as the run showed it.
    pub fusion: FusionState,
    /// Whether the robot driver's published limits bound this command.
    pub driver_limits: Standing,
}

/// The pipeline's state between cycles.
#[derive(Debug, Clone)]
pub struct Pipeline {
    controller: Controller,
    rules: FrameRules,
    limits: SafetyLimits,
    tolerance: f64,
    period_ns: u64,
    /// Screw computed from the last valid frame (held between frames).
    held: Screw,
    /// Status of the last frame processed (what the held screw stands for).
    frame_status: StatusCode,
    last_valid_stamp_ns: Option<u64>,
    last_seq: Option<u64>,
    last_sent: Screw,
    last_sent_ns: Option<u64>,
    /// The stop ramp under way (after a timeout, or a stall).
    ramp: Option<Ramp>,
    e_norm: f64,
    reference_point: u8,
    frame_seq: u64,
    last_output: Option<StepOutput>,
    counters: Counters,
    /// Points of the last valid frame and the stamp of the newest frame that repeated them
    /// (for the frozen-input check).
    last_points: Option<(PointSet, u64)>,
    stall: StallWatch,
    /// The divergence watchdog.
    diverge: DivergeWatch,
    /// The camera's measured and commanded motion, for the frame-age compensation.
    motion: CameraMotion,
    compensation: Compensation,
    /// Capture stamp of the frame behind `last_output`.
    steered_from: Option<u64>,
    /// This cycle's compensation: where the displacement came from, the age it covered.
    compensated: (MotionSource, u64),
    /// Each frame fused with the earlier ones (`robot.frame_weight`).
    fusion: FrameFusion,
    /// The hand-eye the command goes out through (flange twists), if any.
    hand_eye: Option<HandEye>,
    /// The robot driver's limits, as last published.
    driver: Standing,
    /// Since when more than one driver subscribes to the commands (latched), and how many
    /// did at the last look.
    second_driver_since: Option<u64>,
    command_subscribers: usize,
}

/// The compensation in force: only the 2½D law's inputs form a task state that can be
/// propagated.
fn compensation_for(cfg: &Config) -> Compensation {
    match cfg.controller.law {
        Law::TwoAndAHalfD => cfg.compensation.mode,
        _ => Compensation::Off,
    }
}

impl Pipeline {
    /// A pipeline at rest (no frame yet: the first commands are stale zeros).
    pub fn new(cfg: &Config) -> Self {
        let rules = FrameRules {
            point_count: cfg.controller.desired_px.len,
            reference_point: cfg.controller.reference_point,
            max_age_ns: cfg.safety.frame_timeout_ns,
            future_tolerance_ns: 1_000_000,
        };
        Self {
            controller: Controller::new(cfg.controller),
            rules,
            limits: cfg.safety,
            tolerance: cfg.converged_tolerance,
            period_ns: cfg.run.period_ns,
            held: Screw::zeros(),
            frame_status: StatusCode::Stale,
            last_valid_stamp_ns: None,
            last_seq: None,
            last_sent: Screw::zeros(),
            last_sent_ns: None,
            ramp: None,
            e_norm: f64::NAN,
            reference_point: cfg.controller.reference_point as u8,
            frame_seq: 0,
            last_output: None,
            counters: Counters::default(),
            last_points: None,
            stall: StallWatch::default(),
            diverge: DivergeWatch::default(),
            motion: CameraMotion::new(cfg.compensation.rules, cfg.hand_eye),
            compensation: compensation_for(cfg),
            steered_from: None,
            compensated: (MotionSource::Off, 0),
            fusion: FrameFusion::new(cfg.compensation.frame_weight),
            hand_eye: cfg.hand_eye,
            driver: Standing::Unknown,
            second_driver_since: None,
            command_subscribers: 0,
        }
    }

    /// Takes in how many subscribers the command service has: more than one means two arms
    /// would follow, and stops the commands (latched: a reload or a restart with one driver
    /// left releases it).
    pub fn observe_command_subscribers(&mut self, now_ns: u64, subscribers: usize) {
        self.command_subscribers = subscribers;
        if subscribers > 1 && self.second_driver_since.is_none() {
            self.second_driver_since = Some(now_ns);
            self.ramp = None; // the stop ramp starts from what is being sent now
        }
    }

    /// Takes in the limits the robot driver published (its DriverHealth), for every
    /// command from now on.
    pub fn observe_driver(&mut self, limits: &Published) {
        self.driver = Standing::judge(limits, self.hand_eye.is_some());
    }

    /// The longest validity a command may carry: `configured`, or less if the driver admits less.
    pub fn command_validity_ns(&self, configured: u64) -> u64 {
        match &self.driver {
            Standing::Applied(d) => configured.min(d.max_validity_ns),
            _ => configured,
        }
    }

    /// Takes in a robot state (the camera's measured pose), checked by servod's own rules;
    /// ignored unless the compensation uses robot states.
    pub fn observe_robot(&mut self, now_ns: u64, sample: &RobotSample) -> Result<(), RobotReject> {
        if self.compensation != Compensation::Auto {
            return Ok(());
        }
        self.motion.observe(now_ns, sample)
    }

    /// Robot states used and refused.
    pub fn motion_counters(&self) -> &MotionCounters {
        self.motion.counters()
    }

    /// Counters since start.
    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// The core's output for the last valid frame.
    pub fn last_output(&self) -> Option<&StepOutput> {
        self.last_output.as_ref()
    }

    /// Applies gains and limits from a reloaded configuration. The geometry (camera, target)
    /// must be unchanged; returns `false` (and changes nothing) otherwise.
    pub fn reload(&mut self, cfg: &Config) -> bool {
        let c = self.controller.config();
        let n = &cfg.controller;
        if c.camera != n.camera
            || c.desired_px != n.desired_px
            || c.reference_point != n.reference_point
            || c.law != n.law
        {
            return false;
        }
        self.controller.set_gain(n.gain, n.visibility);
        self.compensation = compensation_for(cfg);
        self.motion.set_rules(cfg.compensation.rules);
        self.fusion.set_frame_weight(cfg.compensation.frame_weight);
        self.limits = cfg.safety;
        // A reload is a person's decision: it releases a declared divergence, and a stop for
        // a second driver once only one is left.
        self.diverge = DivergeWatch::default();
        if self.command_subscribers <= 1 {
            self.second_driver_since = None;
        }
        self.rules.max_age_ns = cfg.safety.frame_timeout_ns;
        self.tolerance = cfg.converged_tolerance;
        true
    }

    /// Processes the newest frame (if any) and returns the command for `now_ns`.
    pub fn tick(&mut self, now_ns: u64, frame: Option<&Frame>) -> Command {
        self.compensated = (MotionSource::Off, 0);
        if let Some(f) = frame {
            self.take_frame(now_ns, f);
        }
        let (mut screw, mut status) = self.watchdog(now_ns);
        // Every output, the stop ramps' included, within the limits in force now (a reload
        // may have lowered them mid-ramp).
        let (s, hit) = saturate(&screw, &self.limits);
        let dt_s = self.since_last_sent(now_ns);
        let (s, limited) = limit_acceleration(&s, &self.last_sent, dt_s, &self.limits);
        let (s, by_driver) = self.within_driver_limits(&s, dt_s);
        screw = s;
        if (hit || limited || by_driver) && matches!(status, StatusCode::Ok | StatusCode::Converged) {
            status = StatusCode::Saturated;
        }
        if !screw.iter().all(|v| v.is_finite()) {
            // Unreachable by construction; the guard stays because the robot must never see NaN.
            self.count_reason(Reason::Step(crate::core::StepError::NonFiniteOutput));
            screw = Screw::zeros();
            self.held = Screw::zeros();
            status = StatusCode::Degenerate;
        }
        self.last_sent = screw;
        self.last_sent_ns = Some(now_ns);
        self.motion.commanded(now_ns, &screw);
        self.counters.status[status as usize] += 1;
        Command {
            screw,
            status,
            e_norm: self.e_norm,
            reference_point: self.reference_point,
            frame_seq: self.frame_seq,
            normal_prior: self.controller.normal_prior(),
            compensation: self.compensated,
            fusion: self.fusion.state(),
            driver_limits: self.driver,
        }
    }

    /// `s` within the driver's limits, in the frame the command goes out in: the camera's
    /// screw, or the flange's twist through the hand-eye (a linear map, as the limits need).
    fn within_driver_limits(&mut self, s: &Screw, dt_s: f64) -> (Screw, bool) {
        let Standing::Applied(d) = &self.driver else {
            return (*s, false);
        };
        let hand_eye = self.hand_eye;
        let (out, hit) = d.apply(s, &self.last_sent, dt_s, |x| hand_eye.map_or(*x, |h| h.flange_twist(x)));
        if hit {
            self.counters.driver_limited += 1;
        }
        (out, hit)
    }

    /// The held frame's screw brought to `now_ns` (core/propagation.rs): the frame's task
    /// state moved through the camera's displacement since its capture, then the law. `None`
    /// (the frame steers as taken) when off, or when no history covers the capture.
    fn compensate(&mut self, now_ns: u64) -> Option<Screw> {
        self.compensated = (MotionSource::Off, 0);
        if self.compensation == Compensation::Off {
            return None;
        }
        let (out, from) = (self.last_output.as_ref()?, self.steered_from?);
        let age = now_ns.saturating_sub(from);
        // The translation's scale: d* as the run measured it, where it did (DepthScale).
        let d_hat_star = self.fusion.d_star(self.controller.config().d_hat_star);
        let moved = self.motion.displacement(from, now_ns).and_then(|(d, source)| {
            let task = propagate(&out.task, &d, d_hat_star).ok()?;
            Some((self.controller.law_at(&task, &out.factors)?, source))
        });
        match moved {
            Some((screw, source)) => {
                self.compensated = (source, age);
                Some(screw)
            }
            None => {
                self.compensated = (MotionSource::Unavailable, age);
                None
            }
        }
    }

    /// The command sent at shutdown.
    pub fn stop(&mut self) -> Command {
        self.last_sent = Screw::zeros();
        self.motion.forget_commands();
        self.counters.status[StatusCode::Stopped as usize] += 1;
        Command {
            screw: Screw::zeros(),
            status: StatusCode::Stopped,
            e_norm: self.e_norm,
            reference_point: self.reference_point,
            frame_seq: self.frame_seq,
            normal_prior: self.controller.normal_prior(),
            compensation: (MotionSource::Off, 0),
            fusion: self.fusion.state(),
            driver_limits: self.driver,
        }
    }

    fn count_reason(&mut self, r: Reason) {
        self.counters.reasons[r.index()] += 1;
    }

    fn take_frame(&mut self, now_ns: u64, f: &Frame) {
        self.counters.frames_seen += 1;
        self.frame_seq = f.seq;
        // Sequence numbers are continuous within one tracker session. Once the stream has
        // timed out, a new session (a restarted tracker starts again at 1) is accepted.
        let timed_out = self
            .last_valid_stamp_ns
            .is_none_or(|t| now_ns.saturating_sub(t) > self.limits.frame_timeout_ns);
        if timed_out {
            // A stream back after a gap may show another scene: its ‖e‖ is not compared with
            // the best before.
            self.diverge.new_episode();
        }
        if timed_out && self.last_seq.is_some_and(|s| f.seq <= s) {
            self.last_seq = None;
            self.counters.seq_resets += 1;
        }
        // The reference point a frame must contain is the one in use (D's switch may move it).
        self.rules.reference_point = self.controller.reference_point();
        if let Err(r) = validate(f, &self.rules, now_ns, self.last_seq) {
            self.count_reason(Reason::Frame(r));
            self.frame_status = StatusCode::InvalidFrame;
            if !matches!(r, FrameReject::SeqNotIncreasing | FrameReject::WrongPointCount) {
                self.last_seq = Some(f.seq);
            }
            return;
        }
        if let Some(s) = self.last_seq {
            // A tracker that jumps far ahead must not overflow the counter.
            self.counters.seq_gaps = self.counters.seq_gaps.saturating_add(f.seq - s - 1);
        }
        self.last_seq = Some(f.seq);
        // Frozen input: the same points again while the screw moves the robot. Such a frame
        // does not refresh the watchdog, so after the frame timeout the screw ramps to zero.
        // A repetition counts only within a continuous stream: after a gap longer than the
        // frame timeout the frame starts afresh.
        let repeated = self.last_points.as_ref().is_some_and(|(p, t)| {
            same_points(p, &f.points) && f.stamp_ns.saturating_sub(*t) <= self.limits.frame_timeout_ns
        });
        if let Some((_, t)) = self.last_points.as_mut() {
            *t = f.stamp_ns;
        }
        let frozen = repeated && moves_a_camera(&self.held);
        if frozen {
            if self
                .last_valid_stamp_ns
                .is_some_and(|t| now_ns.saturating_sub(t) > self.limits.frame_timeout_ns)
            {
                self.count_reason(Reason::Frozen);
            }
        } else {
            self.last_points = Some((f.points, f.stamp_ns));
        }
        match self.controller.step(&f.points) {
            Ok(mut out) => {
                if out.plane.is_some_and(|p| p.refuted) {
                    self.count_reason(Reason::StructureRefuted);
                }
                let fused = if frozen {
                    self.fusion.forget();
                    None
                } else {
                    let (timeout, on) = (self.limits.frame_timeout_ns, self.compensation != Compensation::Off);
                    let fused = self
                        .fusion
                        .fuse(&mut out, f.stamp_ns, &self.controller, &self.motion, timeout, on);
                    self.counters.frames_fused += u64::from(fused.is_some());
                    fused
                };
                self.held = fused.unwrap_or(out.screw);
                self.e_norm = out.e_norm;
                self.reference_point = out.reference_point as u8; // < MAX_POINTS = 64
                if !frozen {
                    self.last_valid_stamp_ns = Some(f.stamp_ns);
                }
                self.frame_status = if out.e_norm < self.tolerance {
                    StatusCode::Converged
                } else {
                    StatusCode::Ok
                };
                self.counters.frames_used += 1;
                self.last_output = Some(out);
                self.steered_from = Some(f.stamp_ns);
                if !frozen {
                    self.watch_for_stall(f.stamp_ns);
                    self.watch_for_divergence(f.stamp_ns);
                }
            }
            Err(e) => {
                self.fusion.forget();
                let r = Reason::Step(e);
                self.count_reason(r);
                self.frame_status = r.status();
            }
        }
    }
}

#[path = "pipeline_watchdog.rs"]
mod watchdog;
use watchdog::Ramp;

#[cfg(test)]
#[path = "pipeline_tests.rs"]
mod tests;
