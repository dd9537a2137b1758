//! Validation of the raw file: every value checked against its unit and range, each
//! refusal naming its key, value, position and the reason; the result is a [`Config`].

use std::path::Path;

use nalgebra::Vector3;

use super::checker::Checker;
use super::validate_law::{camera, law, target};
use super::*;
use crate::core::hand_eye::HandEye;
use crate::core::step::ControllerConfig;
use crate::cycle::motion::MotionRules;
use crate::cycle::safety::SafetyLimits;

/// The file's sections validated, in the order of the file.
pub(super) fn validate(raw: &ConfigFile, text: &str, path: &Path) -> Result<Config, ConfigError> {
    let c = Checker::new(path, text);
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

const TIMEOUT_WHY: &str = "a watchdog slower than this does not guard anything";
/// The unit's WatchdogSec (deploy/servod.service) is 2 s; servod pings at the report interval.
pub const MAX_REPORT_INTERVAL_MS: f64 = 500.0;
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
        max_linear_accel_norm: opt(
            "safety.max_linear_accel_norm",
            s.max_linear_accel_norm,
            100.0,
            "m/s²",
            acc,
        )?,
        max_angular_accel_norm: opt(
            "safety.max_angular_accel_norm",
            s.max_angular_accel_norm,
            200.0,
            "rad/s²",
            acc,
        )?,
        stall_time_ns: opt(
            "safety.stall_time_ms",
            s.stall_time_ms,
            600_000.0,
            "ms",
            "None turns the stall check off",
        )?
        .map(ms_to_ns),
        divergence: s
            .divergence
            .map(|d| -> Result<(f64, u64), ConfigError> {
                let why = "None turns the divergence watchdog off";
                Ok((
                    c.up_to("safety.divergence.rise", d.rise, 10.0, "", why)?,
                    ms_to_ns(c.up_to("safety.divergence.time_ms", d.time_ms, 10_000.0, "ms", why)?),
                ))
            })
            .transpose()?,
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
        ("services.driver_health", &sv.driver_health),
    ] {
        if name.is_empty() || name.len() > 200 {
            return Err(c.fail(key, name, "must be a non-empty service name of at most 200 bytes"));
        }
    }
    let names = [&sv.frames, &sv.commands, &sv.status, &sv.robot_state, &sv.driver_health];
    if (0..5).any(|i| (i + 1..5).any(|j| names[i] == names[j])) {
        return Err(c.fail("services", names, "the five services need five different names"));
    }
    Ok(Services {
        frames: sv.frames.clone(),
        commands: sv.commands.clone(),
        status: sv.status.clone(),
        robot_state: sv.robot_state.clone(),
        driver_health: sv.driver_health.clone(),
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

/// `robot.compensation`, `robot.state_timeout_ms` and `robot.frame_weight`. Robot states are refused beyond the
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
    let frame_weight = c.up_to(
        "robot.frame_weight",
        robot.frame_weight,
        1.0,
        "",
        "the new frame's share of the fused task state; 1 lets each frame steer alone",
    )?;
    Ok(CompensationConfig {
        frame_weight,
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
