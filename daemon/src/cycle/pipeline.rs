//! One cycle of servod from a (possibly absent) frame to the command that goes to the robot:
//! validation → control core → watchdog → saturation → acceleration limit → non-finite guard.
//! The live loop and `servod replay` both drive this type, so they cannot fork; time is
//! injected (`now_ns`), which is what makes replay deterministic.

use crate::config::{Compensation, Config};
use crate::core::propagation::propagate;
use crate::core::step::NormalPrior;
use crate::core::{Controller, Law, PointSet, Screw, StepOutput};
use crate::cycle::frame::{validate, Frame, FrameReject, FrameRules};
use crate::cycle::motion::{CameraMotion, MotionCounters, MotionSource, RobotReject, RobotSample};
use crate::cycle::safety::{limit_acceleration, ramp_factor, saturate, SafetyLimits};
use crate::cycle::status::{Reason, StatusCode, REASON_COUNT};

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
}

/// Counters reported in Status.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Counters {
    /// Commands per [`StatusCode`].
    pub status: [u64; StatusCode::ALL.len()],
    /// Rejections per [`Reason::index`].
    pub reasons: [u64; REASON_COUNT],
    /// Frames offered to the pipeline.
    pub frames_seen: u64,
    /// Frames that produced a fresh screw.
    pub frames_used: u64,
    /// Sequence numbers skipped by the tracker (sum of gaps).
    pub seq_gaps: u64,
    /// New tracker sessions accepted after a timeout (seq started again).
    pub seq_resets: u64,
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
    ramp_from: Option<Screw>,
    e_norm: f64,
    reference_point: u8,
    frame_seq: u64,
    last_output: Option<StepOutput>,
    counters: Counters,
    /// Points of the last valid frame and the stamp of the newest frame that repeated them
    /// (for the frozen-input check).
    last_points: Option<(PointSet, u64)>,
    stall: StallWatch,
    /// The camera's measured and commanded motion, for the frame-age compensation.
    motion: CameraMotion,
    compensation: Compensation,
    /// Capture stamp of the frame behind `last_output`.
    steered_from: Option<u64>,
    /// This cycle's compensation: where the displacement came from, the age it covered.
    compensated: (MotionSource, u64),
}

/// Speeds under which a screw counts as "no motion commanded" for the stall check: the
/// residual screw at the noise floor near the goal stays below them.
const STALL_MIN_LINEAR: f64 = 1e-3; // m/s
const STALL_MIN_ANGULAR: f64 = 5e-3; // rad/s
/// ‖e‖ (smoothed) must fall by this fraction of its best value within the stall time.
const STALL_MIN_DECREASE: f64 = 0.01;
/// Time constant of the ‖e‖ smoothing the stall check judges, ns: single noisy frames
/// neither make nor break progress.
const STALL_SMOOTHING_NS: f64 = 500e6;
/// ‖e‖ within this many times its own frame-to-frame spread is at the noise floor (near
/// the goal, where it does not decrease by design): the stall check watches only above it.
const STALL_FLOOR_SPREADS: f64 = 10.0;
/// Speeds under which a repeated image is no evidence of a frozen camera: the image of a
/// slower motion may not change by one bit between frames.
const FROZEN_MIN_LINEAR: f64 = 1e-4; // m/s
const FROZEN_MIN_ANGULAR: f64 = 1e-3; // rad/s
/// A stall is released when ‖e‖ moves by this fraction of its stalled value (the scene
/// changed: the target or the robot was moved).
const STALL_RELEASE: f64 = 0.05;

/// The stall check's state: the smoothed ‖e‖, its best value while motion was commanded
/// and when that was met.
#[derive(Debug, Clone, Copy, Default)]
struct StallWatch {
    smoothed: Option<(f64, u64)>,
    /// Smoothed |‖e‖ − smoothed ‖e‖|: the noise (and trend) of the measurement.
    spread: f64,
    best: Option<(f64, u64)>,
    /// ‖e‖ when the stall was declared, and when.
    stalled: Option<(f64, u64)>,
}

/// Bit-for-bit the same valid points (a frozen camera repeats its last image exactly).
fn same_points(a: &PointSet, b: &PointSet) -> bool {
    let valid = a.valid;
    a.len == b.len
        && valid == b.valid
        && (0..a.len).all(|i| {
            (valid >> i) & 1 == 0
                || (a.xy[i].x.to_bits() == b.xy[i].x.to_bits() && a.xy[i].y.to_bits() == b.xy[i].y.to_bits())
        })
}

fn faster_than(v: &Screw, linear: f64, angular: f64) -> bool {
    v.fixed_rows::<3>(0).norm() > linear || v.fixed_rows::<3>(3).norm() > angular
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
            ramp_from: None,
            e_norm: f64::NAN,
            reference_point: cfg.controller.reference_point as u8,
            frame_seq: 0,
            last_output: None,
            counters: Counters::default(),
            last_points: None,
            stall: StallWatch::default(),
            motion: CameraMotion::new(cfg.compensation.rules),
            // Only the 2½D law's inputs form a task state that can be propagated.
            compensation: match cfg.controller.law {
                Law::TwoAndAHalfD => cfg.compensation.mode,
                _ => Compensation::Off,
            },
            steered_from: None,
            compensated: (MotionSource::Off, 0),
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
        self.limits = cfg.safety;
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
        if !matches!(status, StatusCode::Stale | StatusCode::Stalled) {
            let (s, hit) = saturate(&screw, &self.limits);
            let dt = self.last_sent_ns.map_or(self.period_ns, |t| now_ns.saturating_sub(t)) as f64 * 1e-9;
            let (s, limited) = limit_acceleration(&s, &self.last_sent, dt, &self.limits);
            screw = s;
            if (hit || limited) && matches!(status, StatusCode::Ok | StatusCode::Converged) {
                status = StatusCode::Saturated;
            }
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
        }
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
        let d_hat_star = self.controller.config().d_hat_star;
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
        let frozen = repeated && faster_than(&self.held, FROZEN_MIN_LINEAR, FROZEN_MIN_ANGULAR);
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
            Ok(out) => {
                if out.plane.is_some_and(|p| p.refuted) {
                    self.count_reason(Reason::StructureRefuted);
                }
                self.held = out.screw;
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
                }
            }
            Err(e) => {
                let r = Reason::Step(e);
                self.count_reason(r);
                self.frame_status = r.status();
            }
        }
    }

    /// The stall check (safety.stall_time_ns) on a fresh ‖e‖ measured at `stamp_ns`.
    fn watch_for_stall(&mut self, stamp_ns: u64) {
        let Some(stall_time) = self.limits.stall_time_ns else {
            return;
        };
        let e_now = self.e_norm;
        let e = match self.stall.smoothed {
            Some((s, t)) => {
                let a = (stamp_ns.saturating_sub(t) as f64 / STALL_SMOOTHING_NS).min(1.0);
                self.stall.spread += a * ((e_now - s).abs() - self.stall.spread);
                s + a * (e_now - s)
            }
            None => e_now,
        };
        self.stall.smoothed = Some((e, stamp_ns));
        if let Some((e_stalled, _)) = self.stall.stalled {
            if (e_now - e_stalled).abs() > STALL_RELEASE * e_stalled {
                self.stall = StallWatch::default();
            } else {
                self.count_reason(Reason::Stalled);
                self.frame_status = StatusCode::Stalled;
                return;
            }
        }
        if !faster_than(&self.held, STALL_MIN_LINEAR, STALL_MIN_ANGULAR) || e < STALL_FLOOR_SPREADS * self.stall.spread
        {
            self.stall.best = None;
            return;
        }
        match self.stall.best {
            Some((best, _)) if e < best * (1.0 - STALL_MIN_DECREASE) => self.stall.best = Some((e, stamp_ns)),
            Some((_, since)) if stamp_ns.saturating_sub(since) > stall_time => {
                self.stall.stalled = Some((e_now, stamp_ns));
                self.ramp_from = None; // the stop ramp starts from what is being sent now
                self.count_reason(Reason::Stalled);
                self.frame_status = StatusCode::Stalled;
            }
            Some(_) => {}
            None => self.stall.best = Some((e, stamp_ns)),
        }
    }

    /// The screw before limits: held while fresh, ramped to zero after the frame timeout or
    /// once a stall was declared.
    fn watchdog(&mut self, now_ns: u64) -> (Screw, StatusCode) {
        let Some(t) = self.last_valid_stamp_ns else {
            return (Screw::zeros(), StatusCode::Stale);
        };
        if let Some((_, since)) = self.stall.stalled {
            let from = *self.ramp_from.get_or_insert(self.last_sent);
            let k = ramp_factor(now_ns.saturating_sub(since), self.limits.stop_time_ns);
            return (from * k, StatusCode::Stalled);
        }
        let age = now_ns.saturating_sub(t);
        if age <= self.limits.frame_timeout_ns {
            self.ramp_from = None;
            let screw = self.compensate(now_ns).unwrap_or(self.held);
            return (screw, self.frame_status);
        }
        let from = *self.ramp_from.get_or_insert(self.last_sent);
        let k = ramp_factor(age - self.limits.frame_timeout_ns, self.limits.stop_time_ns);
        (from * k, StatusCode::Stale)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ConfigFile;
    use crate::core::PointSet;
    use std::path::Path;

    const MS: u64 = 1_000_000;

    fn config(file: &ConfigFile) -> Config {
        file.validate().unwrap()
    }

    /// deploy/servod.ron, as a typed file the tests change.
    fn example() -> ConfigFile {
        ConfigFile::from_ron(include_str!("../../../deploy/servod.ron"), Path::new("servod.ron")).unwrap()
    }

    /// The desired points shifted 20 px right and 10 px down: a plain translation of the image.
    fn frame(seq: u64, stamp_ns: u64) -> Frame {
        let mut p = PointSet::from_slice(&[[270.0, 180.0], [410.0, 180.0], [410.0, 320.0], [270.0, 320.0]]);
        p.len = 4;
        Frame {
            seq,
            stamp_ns,
            count: 4,
            points: p,
        }
    }

    #[test]
    fn watchdog_ramps_to_zero_within_the_stop_time_then_holds_zero() {
        // The watchdog alone: the held screw is not brought to now (compensation has its own tests).
        let mut f = example();
        f.robot.compensation = crate::config::Compensation::Off;
        let cfg = config(&f);
        let mut p = Pipeline::new(&cfg);
        let t0 = 10_000 * MS;
        let first = p.tick(t0, Some(&frame(1, t0)));
        assert!(first.screw.norm() > 0.0);
        assert_ne!(first.status, StatusCode::Stale);
        // Fresh until the timeout (100 ms): the screw is held.
        let held = p.tick(t0 + 100 * MS, None);
        assert_eq!(held.screw, first.screw);
        // Half-way through the 200 ms ramp: half the screw, stale.
        let mid = p.tick(t0 + 200 * MS, None);
        assert_eq!(mid.status, StatusCode::Stale);
        assert!((mid.screw - first.screw * 0.5).norm() < 1e-12, "{:?}", mid.screw);
        // After timeout + stop time: exactly zero, and it stays there.
        for dt in [300, 301, 5000] {
            let c = p.tick(t0 + dt * MS, None);
            assert_eq!(c.screw, Screw::zeros());
            assert_eq!(c.status, StatusCode::Stale);
        }
        // A fresh frame resumes control.
        let back = p.tick(t0 + 6000 * MS, Some(&frame(2, t0 + 6000 * MS)));
        assert_ne!(back.status, StatusCode::Stale);
        assert!((back.screw - first.screw).norm() < 1e-12);
    }

    #[test]
    fn before_any_frame_the_command_is_a_stale_zero() {
        let mut p = Pipeline::new(&config(&example()));
        let c = p.tick(123, None);
        assert_eq!((c.screw, c.status), (Screw::zeros(), StatusCode::Stale));
    }

    #[test]
    fn resuming_after_a_timeout_goes_through_the_acceleration_limit() {
        let mut file = example();
        file.safety.max_linear_accel = Some(0.5);
        let mut p = Pipeline::new(&config(&file));
        let t0 = 10_000 * MS;
        p.tick(t0, Some(&frame(1, t0)));
        p.tick(t0 + 400 * MS, None); // stopped
        let c = p.tick(t0 + 401 * MS, Some(&frame(2, t0 + 401 * MS)));
        // 1 ms at 0.5 m/s²: at most 0.5 mm/s of change per axis.
        assert!(c.screw.fixed_rows::<3>(0).amax() <= 0.0005 + 1e-15, "{:?}", c.screw);
        assert_eq!(c.status, StatusCode::Saturated);
    }

    #[test]
    fn stale_and_old_frames_are_rejected_and_counted() {
        let mut p = Pipeline::new(&config(&example()));
        let t0 = 10_000 * MS;
        p.tick(t0, Some(&frame(5, t0)));
        let c = p.tick(t0 + MS, Some(&frame(5, t0 + MS)));
        assert_eq!(c.status, StatusCode::InvalidFrame);
        let c = p.tick(t0 + 300 * MS, Some(&frame(6, t0)));
        assert_eq!(
            c.status,
            StatusCode::Stale,
            "too old a frame does not feed the watchdog"
        );
        let c = p.tick(t0 + 301 * MS, Some(&frame(7, t0 + 400 * MS)));
        assert_eq!(c.status, StatusCode::Stale);
        let r = p.counters().reasons;
        assert_eq!(r[FrameReject::SeqNotIncreasing as usize], 1);
        assert_eq!(r[FrameReject::TooOld as usize], 1);
        assert_eq!(r[FrameReject::FromTheFuture as usize], 1);
    }

    #[test]
    fn a_restarted_tracker_is_accepted_once_the_stream_has_timed_out() {
        let mut p = Pipeline::new(&config(&example()));
        let t0 = 10_000 * MS;
        p.tick(t0, Some(&frame(500, t0)));
        // Within the timeout a smaller seq is a replay or a bug: refused.
        let c = p.tick(t0 + 50 * MS, Some(&frame(1, t0 + 50 * MS)));
        assert_eq!(c.status, StatusCode::InvalidFrame);
        // After the timeout it is a new tracker session.
        let c = p.tick(t0 + 500 * MS, Some(&frame(1, t0 + 500 * MS)));
        assert_ne!(c.status, StatusCode::Stale);
        assert_ne!(c.status, StatusCode::InvalidFrame);
        assert_eq!(p.counters().seq_resets, 1);
        let c = p.tick(t0 + 501 * MS, Some(&frame(2, t0 + 501 * MS)));
        assert_ne!(c.status, StatusCode::InvalidFrame);
    }

    #[test]
    fn reload_accepts_new_gains_and_refuses_a_new_geometry() {
        let cfg = config(&example());
        let mut p = Pipeline::new(&cfg);
        let t0 = 10_000 * MS;
        let a = p.tick(t0, Some(&frame(1, t0)));
        let mut slower = example();
        slower.law.gain = crate::config::GainSection::Constant(0.05);
        assert!(p.reload(&config(&slower)));
        let b = p.tick(t0 + MS, Some(&frame(2, t0 + MS)));
        assert!((b.screw - a.screw * 0.5).norm() < 1e-12);
        let mut moved = example();
        moved.camera.cx = 321.0;
        assert!(!p.reload(&config(&moved)));
        let c = p.tick(t0 + 2 * MS, Some(&frame(3, t0 + 2 * MS)));
        assert!((c.screw - b.screw).norm() < 1e-15, "refused reload changed nothing");
    }

    #[test]
    fn stop_sends_a_zero_screw_marked_stopped() {
        let mut p = Pipeline::new(&config(&example()));
        p.tick(10, Some(&frame(1, 10)));
        let s = p.stop();
        assert_eq!((s.screw, s.status), (Screw::zeros(), StatusCode::Stopped));
    }

    /// `frame(seq, stamp)` with every coordinate moved by `du` px.
    fn shifted(seq: u64, stamp_ns: u64, du: f64) -> Frame {
        let mut f = frame(seq, stamp_ns);
        for i in 0..4 {
            f.points.xy[i].x += du;
        }
        f
    }

    #[test]
    fn a_frozen_camera_goes_stale_within_timeout_and_stop_time() {
        // The finding: 750 identical frames with fresh seq and stamps, 25 Hz for 30 s.
        let cfg = config(&example());
        let (timeout, stop) = (cfg.safety.frame_timeout_ns, cfg.safety.stop_time_ns);
        let frames: Vec<Frame> = (0..750).map(|k| frame(k + 1, 10_000 * MS + k * 40 * MS)).collect();
        let out = crate::offline::replay::run(&cfg, &frames);
        // Moving commands only until timeout + stop time (+ one frame period) after the first frame.
        let limit = ((timeout + stop) / (40 * MS) + 1) as usize;
        let moving = out.iter().filter(|c| c.screw != Screw::zeros()).count();
        assert!(
            moving > 0 && moving <= limit,
            "{moving} moving commands, at most {limit}"
        );
        assert!(out[limit..]
            .iter()
            .all(|c| c.status == StatusCode::Stale && c.screw == Screw::zeros()));
        let mut p = Pipeline::new(&cfg);
        for f in &frames {
            p.tick(f.stamp_ns, Some(f));
        }
        assert!(p.counters().reasons[Reason::Frozen.index()] > 700);
        // The same stream with points that change (a live camera's noise) keeps servoing.
        let live: Vec<Frame> = (0..100)
            .map(|k| shifted(k + 1, 10_000 * MS + k * 40 * MS, 1e-6 * (k % 2) as f64))
            .collect();
        let out = crate::offline::replay::run(&cfg, &live);
        assert!(out
            .iter()
            .all(|c| c.status == StatusCode::Ok && c.screw != Screw::zeros()));
    }

    #[test]
    fn motion_without_progress_stalls_then_resumes_when_the_error_changes() {
        let mut file = example();
        file.safety.stall_time_ms = Some(1000.0);
        let cfg = config(&file);
        let mut p = Pipeline::new(&cfg);
        let t0 = 10_000 * MS;
        // The image jitters by 1e-6 px but the error does not fall: the robot is not moving.
        let mut first_stalled = None;
        let mut last = None;
        for k in 0..75u64 {
            let t = t0 + k * 40 * MS;
            let c = p.tick(t, Some(&shifted(k + 1, t, 1e-6 * (k % 2) as f64)));
            if c.status == StatusCode::Stalled && first_stalled.is_none() {
                first_stalled = Some(t - t0);
            }
            last = Some((t, c));
        }
        let at = first_stalled.expect("never stalled");
        // Declared once the stall time has passed (plus one frame), not before.
        assert!(at > 1000 * MS && at <= 1000 * MS + 40 * MS, "stalled at {} ms", at / MS);
        let (t, c) = last.unwrap();
        assert_eq!((c.status, c.screw), (StatusCode::Stalled, Screw::zeros()));
        assert!(p.counters().reasons[Reason::Stalled.index()] > 0);
        // The target moved (the error changed by more than 5 %): servoing resumes.
        let c = p.tick(t + 40 * MS, Some(&shifted(100, t + 40 * MS, 20.0)));
        assert_eq!(c.status, StatusCode::Ok);
        assert!(c.screw.norm() > 0.0);
    }

    #[test]
    fn seq_gaps_saturate_instead_of_overflowing() {
        let mut p = Pipeline::new(&config(&example()));
        let t0 = 10_000 * MS;
        p.tick(t0, Some(&frame(1, t0)));
        p.tick(t0 + MS, Some(&shifted(u64::MAX, t0 + MS, 1.0)));
        // After a timeout a new session may start at 1 again; a second huge jump would wrap.
        let t1 = t0 + 1000 * MS;
        p.tick(t1, Some(&frame(1, t1)));
        p.tick(t1 + MS, Some(&shifted(u64::MAX, t1 + MS, 1.0)));
        assert_eq!(p.counters().seq_gaps, u64::MAX);
    }
}
