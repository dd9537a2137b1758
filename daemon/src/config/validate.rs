//! Validation of the raw file: every value checked against its unit and range, each
//! refusal naming its key, value, position and the reason; the result is a [`Config`].

use std::fmt;
use std::path::Path;

use nalgebra::Vector3;

use super::error::locate;
use super::*;
use crate::core::control_law::Interaction;
use crate::core::gain::Gain;
use crate::core::hand_eye::HandEye;
use crate::core::homography::HomographyOptions;
use crate::core::step::{ControllerConfig, Law};
use crate::core::visibility_gain::Visibility;
use crate::core::{Intrinsics, PointSet, MAX_POINTS};
use crate::cycle::motion::MotionRules;
use crate::cycle::safety::SafetyLimits;

/// The file's sections validated, in the order of the file.
pub(super) fn validate(raw: &ConfigFile, text: &str, path: &Path) -> Result<Config, ConfigError> {
    let c = Checker { path, text };
    let camera = camera(&c, &raw.camera)?;
    let target = target(&c, &raw.target, &raw.camera)?;
    let law = law(&c, &raw.law, &raw.camera)?;
    let controller = ControllerConfig {
        camera,
        desired_px: target.desired_px,
        reference_point: raw.target.reference_point,
        d_hat_star: target.d_star,
        normal_star_prior: target.normal_star_prior,
        learn_normal_star: raw.target.learn_normal_star && raw.target.plane_points.is_none(),
        gain: law.gain,
        visibility: law.visibility,
        homography: law.homography,
        plane_points: target.plane_points,
        min_parallax_px: law.min_parallax_px,
        law: law.law,
    };
    Ok(Config {
        cell: cell(&c, &raw.cell)?,
        image_size: (raw.camera.width, raw.camera.height),
        controller,
        scheme: raw.law.scheme,
        converged_tolerance: law.converged_tolerance,
        safety: safety(&c, &raw.safety)?,
        run: run(&c, &raw.run)?,
        services: services(&c, &raw.services)?,
        hand_eye: hand_eye(&c, &raw.robot)?,
        compensation: compensation(&c, &raw.robot, &raw.safety)?,
        hash: fnv1a(text.as_bytes()),
    })
}

struct Checker<'a> {
    path: &'a Path,
    text: &'a str,
}

impl Checker<'_> {
    fn fail(&self, key: &str, value: impl fmt::Debug, reason: &str) -> ConfigError {
        ConfigError::Invalid {
            path: self.path.to_path_buf(),
            position: locate(self.text, key),
            key: key.to_string(),
            value: format!("{value:?}"),
            reason: reason.to_string(),
        }
    }

    fn positive(&self, key: &str, v: f64) -> Result<f64, ConfigError> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(self.fail(key, v, "must be finite and > 0"))
        }
    }

    fn finite(&self, key: &str, v: f64) -> Result<f64, ConfigError> {
        if v.is_finite() {
            Ok(v)
        } else {
            Err(self.fail(key, v, "must be finite"))
        }
    }

    /// `v` in `(0, max]`; `why` says where the bound comes from.
    fn up_to(&self, key: &str, v: f64, max: f64, unit: &str, why: &str) -> Result<f64, ConfigError> {
        if v > 0.0 && v <= max {
            Ok(v)
        } else {
            Err(self.fail(key, v, &format!("must be in (0, {max}] {unit} ({why})")))
        }
    }

    fn interval(&self, key: &str, (a, b): (f64, f64)) -> Result<(f64, f64), ConfigError> {
        if a.is_finite() && b.is_finite() && a < b {
            Ok((a, b))
        } else {
            Err(self.fail(key, (a, b), "must be a finite interval (min, max) with min < max"))
        }
    }
}

/// Largest gain λ, 1/s: a time constant of 10 ms, shorter than any camera period.
const MAX_GAIN: f64 = 100.0;
const GAIN_WHY: &str = "a time constant of 10 ms at the most, shorter than any camera period";
const TIMEOUT_WHY: &str = "a watchdog slower than this does not guard anything";
/// The unit's WatchdogSec (deploy/servod.service) is 2 s; servod pings at the report interval.
pub const MAX_REPORT_INTERVAL_MS: f64 = 500.0;
/// A point within this distance of a line through two others is on it, px.
const MIN_SEPARATION_PX: f64 = 1.0;
/// Desired points closer than this are the same point, px.
const MIN_DISTINCT_PX: f64 = 1e-3;

/// Whether `c` lies within 1 px of the line through `a` and `b` (or `a`, `b` coincide).
fn collinear(a: (f64, f64), b: (f64, f64), c: (f64, f64)) -> bool {
    let cross = (b.0 - a.0) * (c.1 - a.1) - (b.1 - a.1) * (c.0 - a.0);
    let base = (b.0 - a.0).hypot(b.1 - a.1);
    !(cross.abs() > MIN_SEPARATION_PX * base)
}

/// Whether some four of the points have no three collinear (what a homography needs).
fn has_general_quadruple(p: &[(f64, f64)]) -> bool {
    let n = p.len();
    // The target has at most 64 points: the search is small and runs once at load.
    for i in 0..n {
        for j in i + 1..n {
            for k in j + 1..n {
                if collinear(p[i], p[j], p[k]) {
                    continue;
                }
                let ok = (k + 1..n).any(|l| {
                    !collinear(p[i], p[j], p[l]) && !collinear(p[i], p[k], p[l]) && !collinear(p[j], p[k], p[l])
                });
                if ok {
                    return true;
                }
            }
        }
    }
    false
}

fn camera(c: &Checker, cam: &CameraSection) -> Result<Intrinsics, ConfigError> {
    let camera = Intrinsics {
        fx: c.up_to("camera.fx", cam.fx, 1e6, "px", "a focal length in pixels")?,
        fy: c.up_to("camera.fy", cam.fy, 1e6, "px", "a focal length in pixels")?,
        skew: c.finite("camera.skew", cam.skew)?,
        cx: c.finite("camera.cx", cam.cx)?,
        cy: c.finite("camera.cy", cam.cy)?,
    };
    if !(1..=100_000).contains(&cam.width) {
        return Err(c.fail("camera.width", cam.width, "must be in [1, 100000] px"));
    }
    if !(1..=100_000).contains(&cam.height) {
        return Err(c.fail("camera.height", cam.height, "must be in [1, 100000] px"));
    }

    Ok(camera)
}

/// The target's validated parts.
struct Target {
    desired_px: PointSet,
    plane_points: Option<[usize; 3]>,
    d_star: f64,
    normal_star_prior: Option<Vector3<f64>>,
}

fn target(c: &Checker, t: &TargetSection, cam: &CameraSection) -> Result<Target, ConfigError> {
    if !(4..=MAX_POINTS).contains(&t.desired.len()) {
        return Err(c.fail("target.desired", t.desired.len(), "needs between 4 and 64 points"));
    }
    // OpenCV's pixel convention: the image covers [-0.5, width - 0.5] × [-0.5, height - 0.5].
    // (half a pixel more on each side is tolerated: a corner on the border).
    let (w, h) = (cam.width as f64, cam.height as f64);
    for (i, p) in t.desired.iter().enumerate() {
        if !(p.0.is_finite() && p.1.is_finite()) {
            return Err(c.fail("target.desired", (i, p), "every desired point must be finite"));
        }
        if !((-1.0..=w).contains(&p.0) && (-1.0..=h).contains(&p.1)) {
            return Err(c.fail(
                "target.desired",
                (i, p),
                "every desired point must be inside the image (camera.width × camera.height)",
            ));
        }
        if let Some(j) = t.desired[..i]
            .iter()
            .position(|q| (q.0 - p.0).hypot(q.1 - p.1) < MIN_DISTINCT_PX)
        {
            return Err(c.fail(
                "target.desired",
                (j, i, p),
                "two desired points closer than 0.001 px: each point must be distinct",
            ));
        }
    }
    if t.reference_point >= t.desired.len() {
        return Err(c.fail(
            "target.reference_point",
            t.reference_point,
            "must index a desired point",
        ));
    }
    let plane_points = match &t.plane_points {
        None => None,
        Some(v) => match v.as_slice() {
            [a, b, d] => Some([*a, *b, *d]),
            _ => return Err(c.fail("target.plane_points", v, "needs exactly three point indices")),
        },
    };
    if let Some(pp) = plane_points {
        let key = "target.plane_points";
        if pp.iter().any(|&i| i >= t.desired.len()) {
            return Err(c.fail(key, pp, "every index must name a desired point"));
        }
        if pp[0] == pp[1] || pp[1] == pp[2] || pp[0] == pp[2] {
            return Err(c.fail(key, pp, "the three points must be distinct"));
        }
        if !pp.contains(&t.reference_point) {
            return Err(c.fail(
                key,
                pp,
                "the reference point must be one of the plane points (eqs. 8-9 hold on the plane)",
            ));
        }
        if t.desired.len() < 8 {
            return Err(c.fail(
                key,
                pp,
                "a non-planar target needs at least 8 points (3 on the plane, 5 off it)",
            ));
        }
        let [a, b, d] = pp.map(|i| t.desired[i]);
        if collinear(a, b, d) {
            return Err(c.fail(key, pp, "the three plane points are collinear in the desired image"));
        }
    } else if !has_general_quadruple(&t.desired) {
        return Err(c.fail(
            "target.desired",
            t.desired.len(),
            "a planar target needs four desired points of which no three are collinear (a homography needs them)",
        ));
    }
    let d_star = c.up_to(
        "target.d_star",
        t.d_star,
        100.0,
        "m",
        "the desired distance to the plane",
    )?;
    let normal_star_prior = match t.normal_star {
        None => None,
        Some(n) => {
            let v = Vector3::new(n.0, n.1, n.2);
            if !(v.iter().all(|x| x.is_finite()) && v.norm() > 1e-9) {
                return Err(c.fail("target.normal_star", n, "must be a finite non-zero vector"));
            }
            Some(v.normalize())
        }
    };
    let pts: Vec<[f64; 2]> = t.desired.iter().map(|p| [p.0, p.1]).collect();
    let desired_px = PointSet::from_slice(&pts);

    Ok(Target {
        desired_px,
        plane_points,
        d_star,
        normal_star_prior,
    })
}

/// The law's validated parts.
struct LawParts {
    gain: Gain,
    visibility: Option<Visibility>,
    converged_tolerance: f64,
    homography: HomographyOptions,
    min_parallax_px: f64,
    law: Law,
}

fn law(c: &Checker, l: &LawSection, cam: &CameraSection) -> Result<LawParts, ConfigError> {
    let gain = match l.gain {
        GainSection::Constant(g) => Gain::Constant(c.up_to("law.gain", g, MAX_GAIN, "1/s", GAIN_WHY)?),
        GainSection::Adaptive {
            at_zero,
            at_infinity,
            slope_at_zero,
        } => {
            let g0 = c.up_to("law.gain.at_zero", at_zero, MAX_GAIN, "1/s", GAIN_WHY)?;
            let gi = c.up_to("law.gain.at_infinity", at_infinity, MAX_GAIN, "1/s", GAIN_WHY)?;
            let s = c.finite("law.gain.slope_at_zero", slope_at_zero)?;
            if !((0.0..=1e6).contains(&s)) {
                return Err(c.fail("law.gain.slope_at_zero", s, "must be in [0, 1e6]"));
            }
            if !(g0 >= gi) {
                return Err(c.fail(
                    "law.gain.at_zero",
                    g0,
                    "must be >= at_infinity (the gain rises as the error falls)",
                ));
            }
            Gain::Adaptive {
                at_zero: g0,
                at_infinity: gi,
                slope_at_zero: s,
            }
        }
        GainSection::Braking {
            at_goal,
            decel_linear,
            decel_angular,
        } => {
            let why = "the deceleration the camera brakes at: at most safety's bound on any arm";
            Gain::Braking {
                at_goal: c.up_to("law.gain.at_goal", at_goal, MAX_GAIN, "1/s", GAIN_WHY)?,
                decel_linear: c.up_to("law.gain.decel_linear", decel_linear, 100.0, "m/s²", why)?,
                decel_angular: c.up_to("law.gain.decel_angular", decel_angular, 200.0, "rad/s²", why)?,
            }
        }
    };
    let visibility = match l.visibility {
        None => None,
        Some(v) => Some(Visibility {
            u_bounds: c.interval("law.visibility.u_bounds", v.u_bounds.unwrap_or((0.0, cam.width as f64)))?,
            v_bounds: c.interval(
                "law.visibility.v_bounds",
                v.v_bounds.unwrap_or((0.0, cam.height as f64)),
            )?,
            depth_bounds: match v.depth_bounds {
                Some(b) => Some(c.interval("law.visibility.depth_bounds", b)?),
                None => None,
            },
            m: c.up_to("law.visibility.m", v.m, 100.0, "", "an exponent of eq. 54")?,
            n: c.up_to("law.visibility.n", v.n, 100.0, "", "an exponent of eq. 54")?,
            switch_reference: v.switch_reference,
        }),
    };
    let converged_tolerance = c.up_to(
        "law.converged_tolerance",
        l.converged_tolerance,
        1.0,
        "",
        "a norm of e, eq. 19",
    )?;
    let h = l.homography;
    if !(1.0..=1e4).contains(&h.outlier_threshold_px) {
        return Err(c.fail(
            "law.homography.outlier_threshold_px",
            h.outlier_threshold_px,
            "must be in [1, 1e4] pixels",
        ));
    }
    if h.refine_iterations > 50 {
        return Err(c.fail("law.homography.refine_iterations", h.refine_iterations, "must be <= 50"));
    }
    let homography = HomographyOptions {
        refine_iterations: h.refine_iterations,
        outlier_threshold_px: h.outlier_threshold_px,
        max_outliers: h.max_outliers,
    };
    let law = match l.scheme {
        Scheme::TwoAndAHalfD => Law::TwoAndAHalfD,
        Scheme::ImageBasedDesired => Law::ImageBased(Interaction::Desired),
        Scheme::ImageBasedCurrent => Law::ImageBased(Interaction::Current),
        Scheme::PositionBased => Law::PositionBased,
    };

    Ok(LawParts {
        gain,
        visibility,
        converged_tolerance,
        homography,
        min_parallax_px: c.positive("law.homography.min_parallax_px", h.min_parallax_px)?,
        law,
    })
}

/// Every time is bounded, so nanosecond sums in the loop cannot overflow.
fn ms_to_ns(ms: f64) -> u64 {
    (ms * 1e6).round() as u64
}

fn safety(c: &Checker, s: &SafetySection) -> Result<SafetyLimits, ConfigError> {
    let opt = |key: &str, v: Option<f64>, max: f64, unit: &str, why: &str| -> Result<Option<f64>, ConfigError> {
        v.map(|x| c.up_to(key, x, max, unit, why)).transpose()
    };
    let lin = "faster than any arm servod drives (FR3: 3 m/s)";
    let ang = "faster than any arm servod drives (FR3: 2.5 rad/s)";
    let acc = "beyond any arm's Cartesian limits (FR3: 9 m/s², 17 rad/s²)";
    Ok(SafetyLimits {
        frame_timeout_ns: ms_to_ns(c.up_to(
            "safety.frame_timeout_ms",
            s.frame_timeout_ms,
            5_000.0,
            "ms",
            TIMEOUT_WHY,
        )?),
        stop_time_ns: ms_to_ns(c.up_to("safety.stop_time_ms", s.stop_time_ms, 5_000.0, "ms", TIMEOUT_WHY)?),
        max_linear: c.up_to("safety.max_linear", s.max_linear, 5.0, "m/s", lin)?,
        max_angular: c.up_to("safety.max_angular", s.max_angular, 5.0, "rad/s", ang)?,
        max_linear_norm: opt("safety.max_linear_norm", s.max_linear_norm, 5.0, "m/s", lin)?,
        max_angular_norm: opt("safety.max_angular_norm", s.max_angular_norm, 5.0, "rad/s", ang)?,
        max_linear_accel: opt("safety.max_linear_accel", s.max_linear_accel, 100.0, "m/s²", acc)?,
        max_angular_accel: opt("safety.max_angular_accel", s.max_angular_accel, 200.0, "rad/s²", acc)?,
        stall_time_ns: opt(
            "safety.stall_time_ms",
            s.stall_time_ms,
            600_000.0,
            "ms",
            "None turns the stall check off",
        )?
        .map(ms_to_ns),
    })
}

fn run(c: &Checker, r: &RunSection) -> Result<RunConfig, ConfigError> {
    if !(1.0..=100_000.0).contains(&r.rate_hz) {
        return Err(c.fail("run.rate_hz", r.rate_hz, "must be in [1, 100000] Hz"));
    }
    if let Some(p) = r.fifo_priority {
        if !(1..=99).contains(&p) {
            return Err(c.fail("run.fifo_priority", p, "must be in 1..=99"));
        }
    }
    let run = RunConfig {
        rate_hz: r.rate_hz,
        period_ns: (1e9 / r.rate_hz).round() as u64,
        cpu: r.cpu,
        fifo_priority: r.fifo_priority,
        lock_memory: r.lock_memory,
        command_validity_ns: ms_to_ns(c.up_to(
            "run.command_validity_ms",
            r.command_validity_ms,
            1_000.0,
            "ms",
            "how long a robot may act on one command after servod stopped sending",
        )?),
        report_interval_ns: ms_to_ns(c.up_to(
            "run.report_interval_ms",
            r.report_interval_ms,
            MAX_REPORT_INTERVAL_MS,
            "ms",
            "the reporter pings systemd's watchdog at this interval: a quarter of servod.service's WatchdogSec=2s at most",
        )?),
        trigger: r.trigger,
        spin_ns: ms_to_ns(spin_us(c, r)? / 1000.0),
        notify_commands: r.notify_commands,
        cpu_dma_latency_us: match r.cpu_dma_latency_us {
            Some(us) if us > 100_000 => {
                return Err(c.fail(
                    "run.cpu_dma_latency_us",
                    us,
                    "must be at most 100000 µs (larger requests limit nothing)",
                ))
            }
            other => other,
        },
    };
    if run.command_validity_ns < run.period_ns {
        return Err(c.fail(
            "run.command_validity_ms",
            r.command_validity_ms,
            "must be at least one loop period (1000 / run.rate_hz ms), or the robot drops commands between cycles",
        ));
    }
    Ok(run)
}

/// `run.spin_us`: in [0, 5000] µs, and only with the frame trigger (the timer has nothing
/// to wait for).
fn spin_us(c: &Checker, r: &RunSection) -> Result<f64, ConfigError> {
    let v = r.spin_us;
    if !(0.0..=5000.0).contains(&v) {
        return Err(c.fail("run.spin_us", v, "must be in [0, 5000] µs"));
    }
    if v > 0.0 && r.trigger != Trigger::Frame {
        return Err(c.fail("run.spin_us", v, "needs run.trigger: Frame (it waits for frames)"));
    }
    Ok(v)
}

fn cell(c: &Checker, name: &str) -> Result<String, ConfigError> {
    let fits = |ch: char| ch.is_ascii_alphanumeric() || "_.-".contains(ch);
    if name.is_empty() || name.len() > 64 || !name.chars().all(fits) {
        return Err(c.fail(
            "cell",
            name,
            "must be 1 to 64 characters of A-Z, a-z, 0-9, '_', '.' or '-' (it labels the cell's metrics)",
        ));
    }
    Ok(name.to_string())
}

fn services(c: &Checker, sv: &ServicesSection) -> Result<Services, ConfigError> {
    for (key, name) in [
        ("services.frames", &sv.frames),
        ("services.commands", &sv.commands),
        ("services.status", &sv.status),
        ("services.robot_state", &sv.robot_state),
    ] {
        if name.is_empty() || name.len() > 200 {
            return Err(c.fail(key, name, "must be a non-empty service name of at most 200 bytes"));
        }
    }
    let names = [&sv.frames, &sv.commands, &sv.status, &sv.robot_state];
    if (0..4).any(|i| (i + 1..4).any(|j| names[i] == names[j])) {
        return Err(c.fail("services", names, "the four services need four different names"));
    }
    Ok(Services {
        frames: sv.frames.clone(),
        commands: sv.commands.clone(),
        status: sv.status.clone(),
        robot_state: sv.robot_state.clone(),
    })
}

fn hand_eye(c: &Checker, robot: &RobotSection) -> Result<Option<HandEye>, ConfigError> {
    Ok(match robot.camera_in_flange {
        None => None,
        Some(he) => {
            let key = "robot.camera_in_flange";
            let (r, t) = (
                Vector3::new(he.rotation.0, he.rotation.1, he.rotation.2),
                Vector3::new(he.translation.0, he.translation.1, he.translation.2),
            );
            if !(r.iter().all(|x| x.is_finite()) && r.norm() <= std::f64::consts::PI + 1e-9) {
                return Err(c.fail(
                    &format!("{key}.rotation"),
                    he.rotation,
                    "must be a finite rotation vector θu with θ ≤ π (radians)",
                ));
            }
            if !(t.iter().all(|x| x.is_finite()) && t.norm() <= 2.0) {
                return Err(c.fail(
                    &format!("{key}.translation"),
                    he.translation,
                    "must be finite and within 2 m of the flange (metres)",
                ));
            }
            Some(HandEye::from_rotation_vector(r, t))
        }
    })
}

/// `robot.compensation` and `robot.state_timeout_ms`. Robot states are refused beyond the
/// speeds servod's own limits allow (the norm of the per-axis bounds, or the norm bounds),
/// with a factor of two for a driver's own motion: a camera faster than that is a
/// corrupted state, not a motion servod commanded.
fn compensation(c: &Checker, robot: &RobotSection, safety: &SafetySection) -> Result<CompensationConfig, ConfigError> {
    let timeout = c.up_to(
        "robot.state_timeout_ms",
        robot.state_timeout_ms,
        100.0,
        "ms",
        "a robot state older than this does not describe the camera's motion now",
    )?;
    let linear = safety.max_linear_norm.unwrap_or(safety.max_linear * 3f64.sqrt());
    let angular = safety.max_angular_norm.unwrap_or(safety.max_angular * 3f64.sqrt());
    Ok(CompensationConfig {
        mode: robot.compensation,
        rules: MotionRules {
            state_timeout_ns: ms_to_ns(timeout),
            future_tolerance_ns: 1_000_000,
            max_speed: (2.0 * linear, 2.0 * angular),
        },
    })
}

fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ *b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}
