//! A simulated robot cell, as one RON file shared by the demo, mock-robot and mock-tracker:
//! the true camera, the target, the desired and initial camera poses, and the calibration
//! servod is given (which may be wrong, as in the paper's Section VI).

use std::path::Path;

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use servod::config::{
    ConfigFile, GainSection, LawSection, RobotSection, RunSection, SafetySection, ServicesSection, TargetSection,
};
use servod::core::PointSet;

use crate::world::{look_at, Camera, Imperfections, Lens};

/// Pinhole camera as written in the file (pixels): the same section as servod's
/// configuration file has, so a scenario's calibration is servod's `camera` as it is.
pub use servod::config::CameraSection as CameraSpec;

/// A camera placement: where it is, what it looks at, which way is up in the image.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct View {
    /// Camera centre, world, metres.
    pub eye: (f64, f64, f64),
    /// Point the optical axis goes through.
    pub look_at: (f64, f64, f64),
    /// Direction that appears upwards in the image.
    pub up: (f64, f64, f64),
}

impl View {
    /// Camera → world pose.
    pub fn pose(&self) -> Isometry3<f64> {
        let v = |t: (f64, f64, f64)| Vector3::new(t.0, t.1, t.2);
        look_at(Point3::from(v(self.eye)), Point3::from(v(self.look_at)), v(self.up))
    }
}

/// A rigid transform error: translation (metres) and rotation vector (degrees).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Offset {
    /// Translation, metres.
    pub translation: (f64, f64, f64),
    /// Rotation vector, degrees.
    pub rotation_deg: (f64, f64, f64),
}

impl Offset {
    /// As an isometry.
    pub fn isometry(&self) -> Isometry3<f64> {
        let r =
            Vector3::new(self.rotation_deg.0, self.rotation_deg.1, self.rotation_deg.2) * std::f64::consts::PI / 180.0;
        Isometry3::from_parts(
            Translation3::new(self.translation.0, self.translation.1, self.translation.2),
            UnitQuaternion::from_scaled_axis(r),
        )
    }
}

/// The whole cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Free text: what this scenario shows and the choices made.
    pub description: String,
    /// The true camera (renders the frames).
    pub camera: CameraSpec,
    /// The calibration servod is configured with (Â).
    pub servod_camera: CameraSpec,
    /// Target points in the world, metres.
    pub target: Vec<(f64, f64, f64)>,
    /// Index of the reference point.
    pub reference_point: usize,
    /// Non-planar target: the three points defining the virtual plane π (the reference
    /// point must be one of them); `None` for a planar target.
    #[serde(default)]
    pub plane_points: Option<Vec<usize>>,
    /// Where the camera should end up (defines the desired image).
    pub desired: View,
    /// Where the camera starts.
    pub initial: View,
    /// d̂* given to servod, metres.
    pub d_star_guess: f64,
    /// True hand-eye transform error: the camera sits at X·offset while servod's driver
    /// assumes X (the paper's hand-eye calibration error).
    #[serde(default)]
    pub hand_eye_error: Offset,
    /// The true camera's lens distortion (none by default): the points a tracker sees are
    /// distorted; servod's goal is taught through the same camera.
    #[serde(default)]
    pub lens: Lens,
    /// Pixel noise, px (σ).
    #[serde(default)]
    pub noise_px: f64,
    /// Probability that a visible point is missing from a frame.
    #[serde(default)]
    pub dropout: f64,
    /// Camera frame rate, Hz.
    pub frame_rate_hz: f64,
    /// Extra latency between exposure and publication, ms.
    #[serde(default)]
    pub latency_ms: f64,
}

impl Scenario {
    /// Reads a scenario file.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        ron::from_str(&text).map_err(|e| anyhow::anyhow!("{}:{}: {}", path.display(), e.span.start, e.code))
    }

    /// The scenario in `path`, or the built-in demo scenario when there is none.
    pub fn load_or_default(path: Option<&Path>) -> anyhow::Result<Self> {
        path.map_or_else(|| Ok(Self::default_demo()), Self::load)
    }

    /// The built-in default: a large displacement (0.9 m away, 70° about the view axis,
    /// tilted) with coarse calibration (nominal focal length and image centre for the true
    /// 812/795 px and (331, 247); d̂* = 0.5 m for d* ≈ 0.6 m; hand-eye off by 1 cm and 3°).
    pub fn default_demo() -> Self {
        let up = (70f64.to_radians().sin(), 70f64.to_radians().cos(), 0.0);
        Scenario {
            description: "Large displacement with coarse calibration (servod's demo).".into(),
            camera: CameraSpec {
                fx: 812.0,
                fy: 795.0,
                skew: 0.0,
                cx: 331.0,
                cy: 247.0,
                width: 640,
                height: 480,
            },
            servod_camera: CameraSpec {
                fx: 800.0,
                fy: 800.0,
                skew: 0.0,
                cx: 320.0,
                cy: 240.0,
                width: 640,
                height: 480,
            },
            target: vec![
                (-0.1, -0.1, 0.0),
                (0.1, -0.1, 0.0),
                (0.1, 0.1, 0.0),
                (-0.1, 0.1, 0.0),
                (0.0, -0.05, 0.0),
                (0.05, 0.04, 0.0),
            ],
            reference_point: 0,
            plane_points: None,
            desired: View {
                eye: (0.02, -0.01, -0.6),
                look_at: (0.0, 0.0, 0.0),
                up: (0.0, 1.0, 0.0),
            },
            initial: View {
                eye: (0.15, 0.1, -0.9),
                look_at: (0.02, 0.03, 0.0),
                up,
            },
            d_star_guess: 0.5,
            hand_eye_error: Offset {
                translation: (0.01, 0.0, 0.0),
                rotation_deg: (0.0, 3.0, 0.0),
            },
            lens: Lens::NONE,
            noise_px: 0.2,
            dropout: 0.0,
            frame_rate_hz: 25.0,
            latency_ms: 60.0,
        }
    }

    /// The paper's main experiment, as far as it is specified: twelve marks on three planes
    /// (here three parallel planes 4 cm apart, four marks each — the paper does not give the
    /// geometry), π through marks 0, 1, 2, d* = 0.6 m, d̂* = 0.5 m, and the Table I
    /// displacement uθ = (28.1, −33.8, 96.1)°, t/‖t‖ = (−0.11, 0.99, 0.10) for x = R x* + t
    /// with ‖t‖ = 0.4 m (not given; the smallest tried that keeps all marks in view).
    pub fn twelve_marks_table_i() -> Self {
        let mut target = Vec::new();
        for (k, z) in [0.0, 0.04, -0.04].into_iter().enumerate() {
            let x0 = -0.09 + 0.07 * k as f64;
            for (dx, dy) in [(0.0, -0.06), (0.05, -0.06), (0.0, 0.06), (0.05, 0.06)] {
                target.push((x0 + dx, dy, z));
            }
        }
        let desired = View {
            eye: (0.0, 0.0, -0.6),
            look_at: (0.0, 0.0, 0.0),
            up: (0.0, 1.0, 0.0),
        };
        let tu = Vector3::new(28.1f64, -33.8, 96.1).map(f64::to_radians);
        let t = Vector3::new(-0.11, 0.99, 0.10).normalize() * 0.4;
        let current_from_desired = Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_scaled_axis(tu));
        let start = desired.pose() * current_from_desired.inverse();
        let eye = start.translation.vector;
        let ahead = start * Point3::new(0.0, 0.0, 1.0);
        let up = start.rotation * Vector3::new(0.0, -1.0, 0.0);
        Scenario {
            description: "Twelve marks on three planes, Table I displacement, coarse calibration.".into(),
            target,
            plane_points: Some(vec![0, 1, 2]),
            desired,
            initial: View {
                eye: (eye.x, eye.y, eye.z),
                look_at: (ahead.x, ahead.y, ahead.z),
                up: (up.x, up.y, up.z),
            },
            hand_eye_error: Offset::default(),
            ..Self::default_demo()
        }
    }

    /// Target points as world points.
    pub fn world(&self) -> Vec<Point3<f64>> {
        self.target.iter().map(|t| Point3::new(t.0, t.1, t.2)).collect()
    }

    /// The true camera with this scenario's imperfections.
    pub fn true_camera(&self, seed: u64) -> Camera {
        let size = (self.camera.width as f64, self.camera.height as f64);
        let mut camera = Camera::new(
            self.camera.intrinsics(),
            size,
            Imperfections {
                noise_px: self.noise_px,
                dropout: self.dropout,
            },
            seed,
        );
        camera.lens = self.lens;
        camera
    }

    /// The desired image (noise-free, true camera), pixels.
    pub fn desired_pixels(&self) -> PointSet {
        let mut cam = self.true_camera(0);
        cam.imperfections = Imperfections::NONE;
        cam.render(&self.desired.pose(), &self.world())
    }

    /// A servod configuration (RON text) for this scenario, using `services` = (frames,
    /// commands, status), with the demo's adaptive gain.
    pub fn servod_config(&self, services: ServicesSection) -> anyhow::Result<String> {
        Ok(self.servod_config_file(services, Self::demo_law())?.to_ron())
    }

    /// The demo's law: the braking λ (4 at the goal, braking at the demo's acceleration
    /// limits of 2 m/s² and 6 rad/s²: at its velocity limits on the way, then landing; see
    /// tests/tests/at_the_limits.rs), no D, converged below ‖e‖ = 1e-3.
    pub fn demo_law() -> LawSection {
        LawSection {
            converged_tolerance: 1e-3,
            ..LawSection::with_gain(GainSection::Braking {
                at_goal: 4.0,
                decel_linear: 2.0,
                decel_angular: 6.0,
                lag_s: 0.0,
            })
        }
    }

    /// The law for a camera whose points jitter by hundredths of a pixel (servod-vision's
    /// corners: 0.017 px RMS tracked): the demo's braking law with λ 12 at the goal. The
    /// gain at the goal is bounded by the tracker's noise, not by the frames' age once that
    /// is compensated: with the mock tracker's 0.2 px a λ of 8 already settles later than 4,
    /// at 0.02 px λ 12 lands within 1.4× the least time (tests/tests/at_the_limits.rs).
    pub fn vision_law() -> LawSection {
        LawSection {
            converged_tolerance: 1e-3,
            ..LawSection::with_gain(GainSection::Braking {
                at_goal: 12.0,
                decel_linear: 2.0,
                decel_angular: 6.0,
                lag_s: 0.0,
            })
        }
    }

    /// The servod configuration of this scenario as a typed file, with the given `law`.
    pub fn servod_config_file(&self, services: ServicesSection, law: LawSection) -> anyhow::Result<ConfigFile> {
        let d = self.desired_pixels();
        anyhow::ensure!(
            d.count_valid() == self.target.len(),
            "a target point is not visible from the desired pose"
        );
        Ok(ConfigFile {
            cell: "servod".into(),
            camera: self.servod_camera,
            target: TargetSection {
                desired: (0..d.len).map(|i| (d.xy[i].x, d.xy[i].y)).collect(),
                reference_point: self.reference_point,
                plane_points: self.plane_points.clone(),
                d_star: self.d_star_guess,
                normal_star: None,
                learn_normal_star: true,
            },
            law,
            safety: SafetySection {
                max_linear_accel: Some(2.0),
                max_angular_accel: Some(6.0),
                ..SafetySection::new(150.0, 200.0, 0.25, 0.8)
            },
            run: RunSection::default(),
            services,
            robot: RobotSection::default(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_scenario_gives_a_valid_servod_config() {
        let s = Scenario::default_demo();
        let text = s.servod_config(ServicesSection::under("a")).unwrap();
        let cfg = servod::config::parse(&text, Path::new("demo.ron")).unwrap();
        assert_eq!(cfg.controller.desired_px.len, 6);
        // The initial view sees every point too.
        let cam = s.true_camera(0);
        assert!(cam.all_visible(&s.initial.pose(), &s.world()));
    }

    // (That its start is the Table I displacement is checked on the shipped scenario files,
    // tests/tests/paper_claims.rs; recovering it here would only recover the constructor's input.)
    #[test]
    fn the_twelve_mark_scenario_gives_a_non_planar_config_and_starts_with_every_mark_in_view() {
        let s = Scenario::twelve_marks_table_i();
        let text = s.servod_config(ServicesSection::under("a")).unwrap();
        let cfg = servod::config::parse(&text, Path::new("twelve.ron")).unwrap();
        assert_eq!(cfg.controller.plane_points, Some([0, 1, 2]));
        assert!(s.true_camera(0).all_visible(&s.initial.pose(), &s.world()));
    }

    #[test]
    fn a_scenario_round_trips_through_ron() {
        let s = Scenario::default_demo();
        let text = ron::ser::to_string_pretty(&s, Default::default()).unwrap();
        let back: Scenario = ron::from_str(&text).unwrap();
        assert_eq!(back, s);
    }
}
