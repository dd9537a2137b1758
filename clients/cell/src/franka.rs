//! The Franka cell: franka-sim (a simulator that speaks libfranka's network protocol) and
//! servod's Franka bridge (clients/python/franka) in place of mock-robot. The bridge moves
//! the simulated FR3 to a start configuration, defines the scenario's world so that the
//! camera on its flange is at the scenario's initial pose, and then drives the arm with
//! servod's flange twists; servod-vision renders the board from the camera the bridge reports.

mod launch;
mod summary;

pub use launch::{
    realtime_allowed, realtime_command, servod_franka, FrankaSim, BRIDGE_FIFO_PRIORITY, FRANKA_PORT,
    SERVOD_FIFO_PRIORITY,
};
pub use summary::{BridgeSummary, LINK_ERRORS};

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use servod::config::{ConfigFile, HandEyeSection};

use servod_sim::scenario::{CameraSpec, Offset, Scenario};

/// The start configuration: the flange pointing down, 0.53 m in front of the base and 0.69 m
/// above it. Chosen so that the demo's goal (the camera 0.3 m lower, turned 70°) lies inside
/// the joint limits with the arm well conditioned (smallest singular value of the Jacobian
/// ≥ 0.17 along the way); from Franka's usual "ready" pose the goal needs joint 4 beyond its
/// limit. franka-sim refuses a Cartesian motion that starts at a singularity.
pub const START_Q: [f64; 7] = [0.0, -0.1, 0.0, -1.8, 0.0, 1.7, std::f64::consts::FRAC_PI_4];

/// The bridge's follower limits (`servod-franka bridge --max-linear …`): how fast, and how
/// quickly, the arm follows what servod asks. The bridge checks and limits on its own; the
/// cell tells servod the same figures so that what it commands is what the arm does.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FollowerLimits {
    /// ‖v‖, m/s.
    pub linear: f64,
    /// ‖ω‖, rad/s.
    pub angular: f64,
    /// ‖a‖, m/s².
    pub linear_accel: f64,
    /// ‖α‖, rad/s².
    pub angular_accel: f64,
    /// m/s³.
    pub linear_jerk: f64,
    /// rad/s³.
    pub angular_jerk: f64,
}

impl FollowerLimits {
    /// The bridge's defaults (servod-franka's `--help`), well inside Franka's own.
    pub const BRIDGE_DEFAULTS: Self = Self {
        linear: 0.5,
        angular: 1.0,
        linear_accel: 0.5,
        angular_accel: 1.0,
        linear_jerk: 5.0,
        angular_jerk: 10.0,
    };

    /// The bridge's defaults with eight times their jerk (40 m/s³, 80 rad/s³, about 1 % of
    /// Franka's own): the follower reaches its accelerations in 12.5 ms instead of 0.1 s,
    /// well inside the time constant of a calibrated cell's gain at the goal
    /// ([`CALIBRATED_AT_GOAL`]). With the defaults' 0.1 s, λ_goal 12 oscillated (5–8 px of
    /// overshoot, 14–26 s in two runs of three) where 10 still landed (docs/franka.md).
    pub const STIFF: Self = Self {
        linear_jerk: 40.0,
        angular_jerk: 80.0,
        ..Self::BRIDGE_DEFAULTS
    };
}

/// How well servod knows where the camera sits on the flange, and its intrinsics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum HandEye {
    /// Off by the scenario's `hand_eye_error` (the demo's: 1 cm and 3°), with the
    /// scenario's coarse intrinsics.
    #[default]
    Coarse,
    /// As `servod-vision calibrate` and `hand-eye` leave them (the hand-eye tool works from
    /// a calibrated camera): the mount off by [`CALIBRATED_RESIDUAL`], the intrinsics by
    /// [`CALIBRATED_FOCAL_ERROR`] and [`CALIBRATED_CENTRE_ERROR_PX`].
    Calibrated,
}

/// What `servod-vision calibrate` leaves of a focal length's error, relative
/// (docs/calibration.md: 0.004–0.067 % on rendered views), rounded up.
pub const CALIBRATED_FOCAL_ERROR: f64 = 1e-3;

/// ... and of the principal point's, px (0.01–0.16 px there), rounded up.
pub const CALIBRATED_CENTRE_ERROR_PX: f64 = 0.2;

/// The intrinsics servod is given after `servod-vision calibrate` on the camera `truth`.
fn calibrated_camera(truth: &CameraSpec) -> CameraSpec {
    CameraSpec {
        fx: truth.fx * (1.0 + CALIBRATED_FOCAL_ERROR),
        fy: truth.fy * (1.0 - CALIBRATED_FOCAL_ERROR),
        cx: truth.cx + CALIBRATED_CENTRE_ERROR_PX,
        cy: truth.cy - CALIBRATED_CENTRE_ERROR_PX,
        ..*truth
    }
}

/// What `servod-vision hand-eye` leaves of the mount's error (docs/calibration.md): 0.37 mm
/// and 0.003° in franka-sim, 0.18 mm and 0.05° from recorded views through a lens; the
/// larger of each, rounded up.
pub const CALIBRATED_RESIDUAL: Offset = Offset {
    translation: (0.0004, 0.0, 0.0),
    rotation_deg: (0.0, 0.05, 0.0),
};

/// The gain at the goal (λ_goal) of a cell whose hand-eye is calibrated. A hand-eye error
/// bounds it: the bridge converts servod's camera screws to the flange with servod's
/// transform, so the camera moves off what servod asks by that error, and a high gain at the
/// goal turns that into overshoot. Calibrated, 10 lands in 1.18–1.22× the least time with
/// at most 0.11 px (docs/franka.md).
pub const CALIBRATED_AT_GOAL: f64 = 10.0;

/// The gain at the goal with the scenario's coarse hand-eye (the demo's 1 cm and 3°), through
/// the stiff follower: 8 landed in 1.23–1.28× the least time with 0.37–0.71 px of overshoot
/// (eight runs), where 10 calibrated gives at most 0.11 px; 6 through the bridge's default
/// follower overshot by 4.2 px once in three (docs/franka.md).
pub const COARSE_AT_GOAL: f64 = 8.0;

/// How long the follower takes to reach its acceleration limits at its jerk limits, s.
fn follower_ramp_s(f: &FollowerLimits) -> f64 {
    (f.linear_accel / f.linear_jerk).max(f.angular_accel / f.angular_jerk)
}

/// What the cell's arm is told and what servod is told.
#[derive(Debug, Clone)]
pub struct FrankaSetup {
    /// Joint angles the bridge moves to first, rad.
    pub start_q: [f64; 7],
    /// Where the camera really is on the flange (ᶠT_c): the bridge reports this camera.
    pub true_hand_eye: Isometry3<f64>,
    /// The hand-eye calibration servod is given.
    pub assumed_hand_eye: Isometry3<f64>,
    /// The camera's pose in the scenario's world at the start (row-major 4×4).
    pub anchor: [[f64; 4]; 4],
    /// How the bridge follows servod's commands.
    pub follower: FollowerLimits,
    /// How well `assumed_hand_eye` knows `true_hand_eye`; the law's gain at the goal follows.
    pub hand_eye: HandEye,
    /// The bridge's follower keeps the bridge's clock, not franka-sim's periods
    /// (`--follow-wall-clock`): franka-sim's physics keeps real time while its 1 kHz state
    /// stream falls behind on a loaded host. Off only where a test checks what the bridge
    /// sends per period as a real robot judges it.
    pub follow_wall_clock: bool,
}

impl FrankaSetup {
    /// A camera 5 cm beside and 4 cm ahead of the flange, looking along the flange's z; the
    /// scenario's `hand_eye_error` is the error of servod's hand-eye calibration.
    pub fn for_scenario(s: &Scenario) -> Self {
        let assumed = Isometry3::from_parts(Translation3::new(0.05, 0.0, 0.04), UnitQuaternion::identity());
        let pose = s.initial.pose().to_homogeneous();
        let mut anchor = [[0.0; 4]; 4];
        for (r, row) in anchor.iter_mut().enumerate() {
            for (c, x) in row.iter_mut().enumerate() {
                *x = pose[(r, c)];
            }
        }
        Self {
            start_q: START_Q,
            true_hand_eye: assumed * s.hand_eye_error.isometry(),
            assumed_hand_eye: assumed,
            anchor,
            follower: FollowerLimits::STIFF,
            hand_eye: HandEye::Coarse,
            follow_wall_clock: true,
        }
    }

    /// The same cell after `servod-vision calibrate` and `hand-eye`: the camera where
    /// [`Self::for_scenario`] mounts it, servod's transform off by [`CALIBRATED_RESIDUAL`]
    /// only and its intrinsics by the calibration's residual ([`HandEye::Calibrated`]), and
    /// the law at [`CALIBRATED_AT_GOAL`].
    pub fn calibrated(s: &Scenario) -> Self {
        let coarse = Self::for_scenario(s);
        Self {
            assumed_hand_eye: coarse.true_hand_eye * CALIBRATED_RESIDUAL.isometry().inverse(),
            hand_eye: HandEye::Calibrated,
            ..coarse
        }
    }

    /// servod's configuration for the scenario, with the assumed hand-eye transform, and
    /// servod's limits no wider than the follower's: the norms of its speeds and of its
    /// accelerations capped by the follower's (servod's per-axis bounds stay), and its
    /// braking law ([`Self::law`]) within them.
    pub fn servod_config(&self, s: &Scenario, services: servod::config::ServicesSection) -> anyhow::Result<ConfigFile> {
        let mut file = s.servod_config_file(services, self.law())?;
        file.robot.camera_in_flange = Some(hand_eye_section(&self.assumed_hand_eye));
        file.run.fifo_priority = realtime_allowed().then_some(SERVOD_FIFO_PRIORITY);
        if self.hand_eye == HandEye::Calibrated {
            file.camera = calibrated_camera(&s.camera);
        }
        let f = &self.follower;
        let safety = &mut file.safety;
        let capped = |x: Option<f64>, cap: f64| Some(x.map_or(cap, |x| x.min(cap)));
        safety.max_linear_norm = capped(safety.max_linear_norm, f.linear);
        safety.max_angular_norm = capped(safety.max_angular_norm, f.angular);
        safety.max_linear_accel_norm = capped(safety.max_linear_accel_norm, f.linear_accel);
        safety.max_angular_accel_norm = capped(safety.max_angular_accel_norm, f.angular_accel);
        Ok(file)
    }

    /// servod's law in this cell: the demo's braking law (with [`COARSE_AT_GOAL`] at the goal,
    /// [`CALIBRATED_AT_GOAL`] once the hand-eye is calibrated), braking at `BRAKE_SHARE` of the follower's
    /// accelerations, with a reserve for the follower's lag: it reaches an acceleration only
    /// at its jerk limit (a/j, 0.1 s with the bridge's defaults), and the camera's offset on
    /// the flange adds ω̇ × r to the flange's linear acceleration, so a law that braked at
    /// the follower's full acceleration, without the reserve, would be followed late and
    /// overshoot (docs/franka.md: 2.0–9.6 px at 0.7 without it).
    pub fn law(&self) -> servod::config::LawSection {
        const BRAKE_SHARE: f64 = 0.7;
        let f = &self.follower;
        let mut law = Scenario::demo_law();
        if let servod::config::GainSection::Braking {
            at_goal,
            decel_linear,
            decel_angular,
            lag_s,
        } = &mut law.gain
        {
            *at_goal = match self.hand_eye {
                HandEye::Coarse => COARSE_AT_GOAL,
                HandEye::Calibrated => CALIBRATED_AT_GOAL,
            };
            *decel_linear = decel_linear.min(BRAKE_SHARE * f.linear_accel);
            *decel_angular = decel_angular.min(BRAKE_SHARE * f.angular_accel);
            // At most half the time constant at the goal, where the curve still meets the
            // line λ_goal·x (a follower that takes longer is mostly exponential there).
            *lag_s = follower_ramp_s(f).min(0.5 / *at_goal);
        }
        law
    }

    /// The bridge's arguments (`servod-franka bridge …`) besides services and stats.
    pub fn bridge_args(&self) -> Vec<String> {
        let join = |v: &[f64]| v.iter().map(|x| format!("{x:?}")).collect::<Vec<_>>().join(" ");
        let pose = |h: &Isometry3<f64>| {
            let HandEyeSection {
                rotation: r,
                translation: t,
            } = hand_eye_section(h);
            join(&[r.0, r.1, r.2, t.0, t.1, t.2])
        };
        let mut args = vec![
            // The calibration converts commands; the true mount renders the camera.
            "--camera-in-flange".into(),
            pose(&self.assumed_hand_eye),
            "--simulated-camera-in-flange".into(),
            pose(&self.true_hand_eye),
            "--start-q".into(),
            join(&self.start_q),
            "--anchor".into(),
            join(&self.anchor.concat()),
        ];
        if self.follow_wall_clock {
            args.push("--follow-wall-clock".into());
        }
        let f = &self.follower;
        for (flag, value) in [
            ("--max-linear", f.linear),
            ("--max-angular", f.angular),
            ("--linear-accel", f.linear_accel),
            ("--angular-accel", f.angular_accel),
            ("--linear-jerk", f.linear_jerk),
            ("--angular-jerk", f.angular_jerk),
        ] {
            args.extend([flag.to_string(), format!("{value:?}")]);
        }
        args
    }
}

fn hand_eye_section(h: &Isometry3<f64>) -> HandEyeSection {
    let r: Vector3<f64> = h.rotation.scaled_axis();
    let t = h.translation.vector;
    HandEyeSection {
        rotation: (r.x, r.y, r.z),
        translation: (t.x, t.y, t.z),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use servod::config::ServicesSection;
    use servod::core::gain::Gain;
    use std::path::Path;

    /// servod in the Franka cell asks no more than the bridge's follower does: its speed and
    /// acceleration norms within the follower's, braking at 0.7 of the follower's
    /// accelerations with a reserve for its lag, and the bridge told the same figures. A follower wider than servod's own limits leaves
    /// them as they are.
    #[test]
    fn servod_in_the_franka_cell_stays_within_the_followers_limits() {
        let s = Scenario::default_demo();
        let own = s
            .servod_config_file(ServicesSection::under("own"), Scenario::demo_law())
            .unwrap();
        let wide = FollowerLimits {
            linear: 1.5,
            angular: 4.0,
            linear_accel: 10.0,
            angular_accel: 30.0,
            ..FollowerLimits::BRIDGE_DEFAULTS
        };
        for follower in [FollowerLimits::BRIDGE_DEFAULTS, wide] {
            let setup = FrankaSetup {
                follower,
                ..FrankaSetup::for_scenario(&s)
            };
            let file = setup.servod_config(&s, ServicesSection::under("franka")).unwrap();
            // What servod runs with, as it reads the file.
            let cfg = servod::config::parse(&file.to_ron(), Path::new("franka.ron")).unwrap();
            let l = &cfg.safety;
            assert_eq!(l.max_linear_norm, Some(follower.linear));
            assert_eq!(l.max_angular_norm, Some(follower.angular));
            assert_eq!(l.max_linear_accel_norm, Some(follower.linear_accel));
            assert_eq!(l.max_angular_accel_norm, Some(follower.angular_accel));
            // servod's own per-axis bounds stay.
            assert_eq!(
                (l.max_linear, l.max_angular),
                (own.safety.max_linear, own.safety.max_angular)
            );
            assert_eq!(l.max_linear_accel, own.safety.max_linear_accel);
            let Gain::Braking {
                decel_linear,
                decel_angular,
                lag_s,
                ..
            } = cfg.controller.gain
            else {
                panic!("the cell's law brakes: {:?}", cfg.controller.gain);
            };
            // 0.7 of the follower's accelerations, and never beyond the demo's own 2 m/s²,
            // 6 rad/s², with a reserve for the time the follower takes to reach them.
            assert_eq!(decel_linear, (0.7 * follower.linear_accel).min(2.0));
            assert_eq!(decel_angular, (0.7 * follower.angular_accel).min(6.0));
            let ramp =
                (follower.linear_accel / follower.linear_jerk).max(follower.angular_accel / follower.angular_jerk);
            assert_eq!(lag_s, ramp.min(0.5 / COARSE_AT_GOAL));
            // The bridge is told the same follower.
            let args = setup.bridge_args();
            let value = |flag: &str| -> f64 {
                let i = args.iter().position(|a| a == flag).unwrap();
                args[i + 1].parse().unwrap()
            };
            assert_eq!(value("--max-linear"), follower.linear);
            assert_eq!(value("--max-angular"), follower.angular);
            assert_eq!(value("--linear-accel"), follower.linear_accel);
            assert_eq!(value("--angular-accel"), follower.angular_accel);
            assert_eq!(value("--linear-jerk"), follower.linear_jerk);
            assert_eq!(value("--angular-jerk"), follower.angular_jerk);
        }
    }

    /// franka-sim's physics keeps real time while its state stream may fall behind it: the
    /// cell's bridge steps its follower by the time that passed, whatever the hand-eye.
    #[test]
    fn the_simulated_arm_follows_by_the_wall_clock() {
        let s = Scenario::default_demo();
        for setup in [FrankaSetup::for_scenario(&s), FrankaSetup::calibrated(&s)] {
            assert!(setup.bridge_args().iter().any(|a| a == "--follow-wall-clock"));
        }
    }

    /// After calibration the camera sits where it did, servod knows it to the tool's residual,
    /// and the cell steers with the calibrated gain through the stiffer follower.
    #[test]
    fn a_calibrated_cell_knows_its_mount_and_steers_with_a_higher_gain_at_the_goal() {
        let s = Scenario::default_demo();
        let (coarse, calibrated) = (FrankaSetup::for_scenario(&s), FrankaSetup::calibrated(&s));
        assert_eq!(calibrated.true_hand_eye, coarse.true_hand_eye);
        let off = |x: &FrankaSetup| {
            let e = x.assumed_hand_eye.inverse() * x.true_hand_eye;
            (e.translation.vector.norm(), e.rotation.angle().to_degrees())
        };
        let (mm, deg) = off(&calibrated);
        assert!(mm < 0.5e-3 && deg < 0.06, "{mm} m, {deg}°");
        let (mm, deg) = off(&coarse);
        assert!(mm > 5e-3 && deg > 2.0, "the demo's coarse mount: {mm} m, {deg}°");
        let gain = |x: &FrankaSetup| {
            let file = x.servod_config(&s, ServicesSection::under("franka")).unwrap();
            let cfg = servod::config::parse(&file.to_ron(), Path::new("franka.ron")).unwrap();
            match cfg.controller.gain {
                Gain::Braking { at_goal, lag_s, .. } => (at_goal, lag_s),
                other => panic!("the cell's law brakes: {other:?}"),
            }
        };
        assert_eq!(gain(&coarse).0, COARSE_AT_GOAL);
        let (at_goal, lag_s) = gain(&calibrated);
        assert_eq!(at_goal, CALIBRATED_AT_GOAL);
        // The stiff follower reaches 1 rad/s² at 80 rad/s³ in 12.5 ms: that is the reserve.
        assert!((lag_s - 1.0 / 80.0).abs() < 1e-12, "{lag_s}");
        let args = calibrated.bridge_args();
        let i = args.iter().position(|a| a == "--angular-jerk").unwrap();
        assert_eq!(args[i + 1].parse::<f64>().unwrap(), 80.0);
        // The intrinsics: calibrated within the tool's residual of the camera that renders.
        let camera = |x: &FrankaSetup| x.servod_config(&s, ServicesSection::under("franka")).unwrap().camera;
        let (truth, got) = (s.camera, camera(&calibrated));
        assert!((got.fx / truth.fx - 1.0).abs() <= 1.0001e-3 && (got.fy / truth.fy - 1.0).abs() <= 1.0001e-3);
        assert!((got.cx - truth.cx).abs() <= 0.2001 && (got.cy - truth.cy).abs() <= 0.2001);
        assert!(
            (camera(&coarse).fx / truth.fx - 1.0).abs() > 1e-2,
            "the coarse cell keeps the scenario's intrinsics"
        );
    }
}
