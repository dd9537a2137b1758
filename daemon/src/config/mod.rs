//! The RON configuration (DESIGN.md "Configuration"): parsed into raw serde structs that
//! refuse unknown keys, then validated into [`Config`] with typed units. Errors name the
//! file, the line and column, the key, the value and the reason.

use std::fmt;
use std::path::Path;

use nalgebra::Vector3;

use crate::core::control_law::Interaction;
use crate::core::gain::Gain;
use crate::core::hand_eye::HandEye;
use crate::core::homography::HomographyOptions;

mod error;
mod file;

use crate::core::step::{ControllerConfig, Law};
use crate::core::visibility_gain::Visibility;
use crate::core::{Intrinsics, PointSet, MAX_POINTS};
use crate::safety::SafetyLimits;
use error::locate;
pub use error::ConfigError;
pub use file::*;

// ---------------------------------------------------------------- validated

/// Real-time settings of the loop.
#[derive(Debug, Clone, PartialEq)]
pub struct RunConfig {
    /// Loop rate, Hz.
    pub rate_hz: f64,
    /// Loop period, ns.
    pub period_ns: u64,
    /// Core to pin the loop to.
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority (1–99).
    pub fifo_priority: Option<i32>,
    /// mlockall before the loop.
    pub lock_memory: bool,
    /// Each command's `valid_until` is its send time plus this, ns.
    pub command_validity_ns: u64,
    /// How often the loop hands its histograms to the reporter, ns.
    pub report_interval_ns: u64,
    /// What starts a cycle.
    pub trigger: Trigger,
}

/// iceoryx2 service names.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Services {
    /// Frames in.
    pub frames: String,
    /// Commands out.
    pub commands: String,
    /// Status out.
    pub status: String,
}

/// A validated configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    /// Image width and height, pixels.
    pub image_size: (u32, u32),
    /// What the control core needs.
    pub controller: ControllerConfig,
    /// The scheme as configured.
    pub scheme: Scheme,
    /// ‖e‖ below which the status is `converged`.
    pub converged_tolerance: f64,
    /// Watchdog and limits.
    pub safety: SafetyLimits,
    /// Loop settings.
    pub run: RunConfig,
    /// Service names.
    pub services: Services,
    /// ᶠT_c when configured: commands then carry the flange's twist (`screw_frame` 1).
    pub hand_eye: Option<HandEye>,
    /// FNV-1a hash of the file's bytes, reported in Status.
    pub hash: u64,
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

/// Parses and validates RON text; `path` is used in messages.
pub fn parse(text: &str, path: &Path) -> Result<Config, ConfigError> {
    let raw = ConfigFile::from_ron(text, path)?;
    let c = Checker { path, text };

    let cam = &raw.camera;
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

    let t = &raw.target;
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

    let l = &raw.law;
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

    let s = &raw.safety;
    let opt = |key: &str, v: Option<f64>, max: f64, unit: &str, why: &str| -> Result<Option<f64>, ConfigError> {
        v.map(|x| c.up_to(key, x, max, unit, why)).transpose()
    };
    // Every time is bounded, so nanosecond sums in the loop cannot overflow.
    let ms_to_ns = |ms: f64| (ms * 1e6).round() as u64;
    let lin = "faster than any arm servod drives (FR3: 3 m/s)";
    let ang = "faster than any arm servod drives (FR3: 2.5 rad/s)";
    let acc = "beyond any arm's Cartesian limits (FR3: 9 m/s², 17 rad/s²)";
    let safety = SafetyLimits {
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
    };

    let r = &raw.run;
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
    };
    if run.command_validity_ns < run.period_ns {
        return Err(c.fail(
            "run.command_validity_ms",
            r.command_validity_ms,
            "must be at least one loop period (1000 / run.rate_hz ms), or the robot drops commands between cycles",
        ));
    }
    let sv = &raw.services;
    for (key, name) in [
        ("services.frames", &sv.frames),
        ("services.commands", &sv.commands),
        ("services.status", &sv.status),
    ] {
        if name.is_empty() || name.len() > 200 {
            return Err(c.fail(key, name, "must be a non-empty service name of at most 200 bytes"));
        }
    }
    if sv.frames == sv.commands || sv.frames == sv.status || sv.commands == sv.status {
        return Err(c.fail(
            "services",
            (&sv.frames, &sv.commands, &sv.status),
            "the three services need three different names",
        ));
    }
    let services = Services {
        frames: sv.frames.clone(),
        commands: sv.commands.clone(),
        status: sv.status.clone(),
    };

    let hand_eye = match raw.robot.camera_in_flange {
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
    };

    let controller = ControllerConfig {
        camera,
        desired_px,
        reference_point: t.reference_point,
        d_hat_star: d_star,
        normal_star_prior,
        gain,
        visibility,
        homography,
        plane_points,
        min_parallax_px: c.positive("law.homography.min_parallax_px", h.min_parallax_px)?,
        law,
    };
    Ok(Config {
        image_size: (cam.width, cam.height),
        controller,
        scheme: l.scheme,
        converged_tolerance,
        safety,
        run,
        services,
        hand_eye,
        hash: fnv1a(text.as_bytes()),
    })
}

/// Reads and validates a configuration file.
pub fn load(path: &Path) -> Result<Config, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse(&text, path)
}

fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ *b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}

impl fmt::Display for Config {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let c = &self.controller;
        writeln!(
            f,
            "camera: fx={} fy={} skew={} cx={} cy={} size={}x{}",
            c.camera.fx, c.camera.fy, c.camera.skew, c.camera.cx, c.camera.cy, self.image_size.0, self.image_size.1
        )?;
        writeln!(
            f,
            "target: {} desired points, reference point {}, d*={} m, n* prior {:?}",
            c.desired_px.len,
            c.reference_point,
            c.d_hat_star,
            c.normal_star_prior.map(|v| (v.x, v.y, v.z))
        )?;
        writeln!(
            f,
            "law: {:?}, gain {:?}, visibility {:?}, converged below {}",
            self.scheme, c.gain, c.visibility, self.converged_tolerance
        )?;
        writeln!(f, "homography: {:?}", c.homography)?;
        writeln!(f, "safety: {:?}", self.safety)?;
        writeln!(f, "run: {:?}", self.run)?;
        writeln!(
            f,
            "services: frames={:?} commands={:?} status={:?}",
            self.services.frames, self.services.commands, self.services.status
        )?;
        match &self.hand_eye {
            None => writeln!(f, "commands: the camera's twist (screw_frame 0)")?,
            Some(h) => writeln!(
                f,
                "commands: the flange's twist (screw_frame 1), camera in flange at t={:?} m",
                (h.translation.x, h.translation.y, h.translation.z)
            )?,
        }
        write!(f, "hash: {:016x}", self.hash)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) const EXAMPLE: &str = include_str!("../../../deploy/servod.ron");

    #[test]
    fn the_file_round_trips_through_its_types() {
        let f = ConfigFile::from_ron(EXAMPLE, Path::new("x.ron")).unwrap();
        let again = ConfigFile::from_ron(&f.to_ron(), Path::new("y.ron")).unwrap();
        assert_eq!(again, f);
        let (a, b) = (parse(EXAMPLE, Path::new("x.ron")).unwrap(), f.validate().unwrap());
        assert_eq!(Config { hash: 0, ..a }, Config { hash: 0, ..b });
    }

    #[test]
    fn the_shipped_example_is_valid() {
        let c = parse(EXAMPLE, Path::new("servod.ron")).unwrap();
        assert_eq!(c.controller.desired_px.len, 4);
        assert_eq!(c.safety.frame_timeout_ns, 100_000_000);
        assert_eq!(c.run.period_ns, 1_000_000);
    }

    #[test]
    fn a_hand_eye_transform_is_checked_and_selects_the_flange_frame() {
        let with = |rotation, translation| {
            let mut f = example();
            f.robot.camera_in_flange = Some(HandEyeSection { rotation, translation });
            f
        };
        let c = with((0.0, 0.0, std::f64::consts::FRAC_PI_2), (0.0, 0.05, 0.1))
            .validate()
            .unwrap();
        let h = c.hand_eye.expect("hand-eye kept");
        // 90° about z: the camera's x axis is the flange's y axis.
        assert!((h.rotation * Vector3::x() - Vector3::y()).norm() < 1e-12);
        assert!(c.to_string().contains("screw_frame 1"));
        assert!(example().validate().unwrap().hand_eye.is_none());
        for (edit, key) in [
            (
                with((f64::NAN, 0.0, 0.0), (0.0, 0.0, 0.0)),
                "robot.camera_in_flange.rotation",
            ),
            (
                with((4.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
                "robot.camera_in_flange.rotation",
            ),
            (
                with((0.0, 0.0, 0.0), (0.0, 3.0, 0.0)),
                "robot.camera_in_flange.translation",
            ),
            (
                with((0.0, 0.0, 0.0), (0.0, f64::INFINITY, 0.0)),
                "robot.camera_in_flange.translation",
            ),
        ] {
            let msg = parse(&edit.to_ron(), Path::new("x.ron")).unwrap_err().to_string();
            assert!(msg.contains(key), "{msg}");
        }
    }

    #[test]
    fn an_unknown_key_is_refused_with_its_position() {
        // A misspelt key cannot be written through the typed file: this one test edits text.
        assert!(EXAMPLE.contains("max_linear: 0.25"));
        let text = EXAMPLE.replace("max_linear: 0.25", "max_linaer: 0.25");
        let e = parse(&text, Path::new("x.ron")).unwrap_err();
        let msg = e.to_string();
        assert!(matches!(e, ConfigError::Parse { .. }), "{msg}");
        assert!(msg.contains("max_linaer"), "{msg}");
    }

    fn example() -> ConfigFile {
        ConfigFile::from_ron(EXAMPLE, Path::new("servod.ron")).unwrap()
    }

    /// The example changed by `edit`, written out and parsed as the file `x.ron`; the
    /// refusal's message (a typed edit cannot silently miss its key, as a text patch can).
    fn refused(edit: impl FnOnce(&mut ConfigFile)) -> (String, String) {
        let mut f = example();
        edit(&mut f);
        let text = f.to_ron();
        match parse(&text, Path::new("x.ron")) {
            Ok(_) => panic!("accepted:\n{text}"),
            Err(e) => (e.to_string(), text),
        }
    }

    #[test]
    fn a_negative_limit_is_refused_naming_key_and_line() {
        let (msg, text) = refused(|f| f.safety.max_angular = -0.8);
        let line = text.lines().position(|l| l.contains("max_angular: -0.8")).unwrap() + 1;
        assert!(msg.contains("safety.max_angular") && msg.contains("-0.8"), "{msg}");
        assert!(msg.starts_with(&format!("x.ron:{line}:")), "{msg}");
    }

    #[test]
    fn every_time_gain_and_limit_is_bounded() {
        // The values each once accepted (the watchdog off, wrapping ns sums, pings 5 s apart
        // against WatchdogSec=2s, limits that limit nothing).
        type Edit = Box<dyn FnOnce(&mut ConfigFile)>;
        let cases: Vec<(Edit, &str)> = vec![
            (
                Box::new(|f| f.safety.frame_timeout_ms = 1e300),
                "safety.frame_timeout_ms",
            ),
            (Box::new(|f| f.safety.stop_time_ms = 1e15), "safety.stop_time_ms"),
            (Box::new(|f| f.safety.max_linear = 1e308), "safety.max_linear"),
            (Box::new(|f| f.safety.max_angular = 1e3), "safety.max_angular"),
            (
                Box::new(|f| f.safety.max_linear_accel = Some(1e9)),
                "safety.max_linear_accel",
            ),
            (Box::new(|f| f.law.gain = GainSection::Constant(1e300)), "law.gain"),
            (
                Box::new(|f| {
                    f.law.gain = GainSection::Adaptive {
                        at_zero: 1e300,
                        at_infinity: 0.4,
                        slope_at_zero: 30.0,
                    }
                }),
                "law.gain.at_zero",
            ),
            (Box::new(|f| f.target.d_star = 1e9), "target.d_star"),
            (
                Box::new(|f| f.run.command_validity_ms = 1e300),
                "run.command_validity_ms",
            ),
            (
                Box::new(|f| f.run.report_interval_ms = 5000.0),
                "run.report_interval_ms",
            ),
            (Box::new(|f| f.run.command_validity_ms = 0.5), "run.command_validity_ms"),
        ];
        for (edit, key) in cases {
            let (msg, _) = refused(edit);
            assert!(msg.contains(key) && msg.contains("x.ron:"), "{key}: {msg}");
        }
    }

    #[test]
    fn desired_points_must_be_distinct_inside_the_image_and_not_collinear() {
        for (points, why) in [
            (
                vec![(250.0, 170.0), (390.0, 170.0), (390.0, 310.0), (250.0, 170.0)],
                "distinct",
            ),
            (
                vec![(250.0, 170.0), (390.0, 170.0), (390.0, 310.0), (250.0, 170.0004)],
                "distinct",
            ),
            (
                vec![(250.0, 170.0), (390.0, 170.0), (390.0, 310.0), (250.0, 481.5)],
                "inside the image",
            ),
            (
                vec![(-3.0, 170.0), (390.0, 170.0), (390.0, 310.0), (250.0, 310.0)],
                "inside the image",
            ),
            (
                vec![(100.0, 100.0), (200.0, 200.0), (300.0, 300.0), (400.0, 400.0)],
                "collinear",
            ),
            // Three on one line and a fourth off it: no four in general position.
            (
                vec![(100.0, 100.0), (200.0, 100.0), (300.0, 100.0), (200.0, 300.0)],
                "collinear",
            ),
        ] {
            let (msg, _) = refused(|f| f.target.desired = points.clone());
            assert!(msg.contains("target.desired") && msg.contains(why), "{points:?}: {msg}");
        }
        // A grid (three in a row on each side, as on a tag board) has general quadruples.
        let mut f = example();
        f.target.desired = vec![
            (100.0, 100.0),
            (200.0, 100.0),
            (300.0, 100.0),
            (100.0, 300.0),
            (300.0, 300.0),
        ];
        f.validate().unwrap();
    }

    #[test]
    fn two_services_with_one_name_are_refused() {
        let (msg, _) = refused(|f| f.services.commands = f.services.frames.clone());
        assert!(msg.contains("services") && msg.contains("different names"), "{msg}");
    }

    #[test]
    fn the_stall_check_is_on_by_default_and_can_be_turned_off() {
        let c = parse(EXAMPLE, Path::new("x.ron")).unwrap();
        assert_eq!(c.safety.stall_time_ns, Some(10_000_000_000));
        let mut off = example();
        off.safety.stall_time_ms = None;
        assert_eq!(off.validate().unwrap().safety.stall_time_ns, None);
    }

    #[test]
    fn nan_values_fail_containment_checks() {
        let (msg, _) = refused(|f| f.target.d_star = f64::NAN);
        assert!(msg.contains("target.d_star"), "{msg}");
    }

    #[test]
    fn plane_points_are_validated() {
        // The example has 4 points: a virtual plane needs 8.
        let (msg, _) = refused(|f| f.target.plane_points = Some(vec![0, 1, 2]));
        assert!(msg.contains("at least 8 points"), "{msg}");
        let (msg, _) = refused(|f| f.target.plane_points = Some(vec![0, 1]));
        assert!(msg.contains("exactly three"), "{msg}");
        let (msg, _) = refused(|f| f.target.plane_points = Some(vec![1, 2, 3]));
        assert!(msg.contains("reference point"), "{msg}");
    }

    #[test]
    fn reference_point_out_of_range_is_refused() {
        let (msg, _) = refused(|f| f.target.reference_point = 4);
        assert!(msg.contains("target.reference_point"), "{msg}");
    }
}
