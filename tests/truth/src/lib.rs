//! The ground truth servod's tests and benchmarks measure against, independent of
//! servod's own estimates: random planar and non-planar scenes with their true pose,
//! plane and pixels ([`Scene`] and the scene families), the paper's closed forms
//! ([`paper`]), the classic estimators to compare with ([`baselines`]), and the servod
//! configuration of a scene.

pub mod baselines;
pub mod paper;

use nalgebra::{Isometry3, Matrix3, Point3, Vector2, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use servod::config::{
    CameraSection, ConfigFile, GainSection, LawSection, RobotSection, RunSection, SafetySection, ServicesSection,
    TargetSection,
};
use servod::core::{Intrinsics, PointSet};
use servod_sim::world::{look_at, Camera, Imperfections};

/// Image size used by every scene, px.
pub const SIZE: (f64, f64) = (640.0, 480.0);

/// A planar scene with its ground truth. Convention: x = R x* + t (desired → current).
#[derive(Debug, Clone)]
pub struct Scene {
    /// True intrinsics.
    pub intrinsics: Intrinsics,
    /// Target points in the world (plane z = 0).
    pub world: Vec<Point3<f64>>,
    /// Desired camera pose (camera → world).
    pub desired_pose: Isometry3<f64>,
    /// Current camera pose.
    pub current_pose: Isometry3<f64>,
    /// Exact desired pixels.
    pub desired_px: PointSet,
    /// Exact current pixels.
    pub current_px: PointSet,
    /// R of x = R x* + t.
    pub r: Matrix3<f64>,
    /// t / d*.
    pub t_over_d: Vector3<f64>,
    /// n* in the desired frame, n*ᵀx* = d* > 0.
    pub n_star: Vector3<f64>,
    /// d*, metres.
    pub d_star: f64,
}

impl Scene {
    /// Depth of point `i` in the current and desired views.
    pub fn depths(&self, i: usize) -> (f64, f64) {
        let z = self.current_pose.inverse_transform_point(&self.world[i]).z;
        let zs = self.desired_pose.inverse_transform_point(&self.world[i]).z;
        (z, zs)
    }

    /// Normalized image of point `i` in the current view (exact).
    pub fn m(&self, i: usize) -> Vector2<f64> {
        let x = self.current_pose.inverse_transform_point(&self.world[i]);
        Vector2::new(x.x / x.z, x.y / x.z)
    }

    /// Normalized image of point `i` in the desired view (exact).
    pub fn m_star(&self, i: usize) -> Vector2<f64> {
        let x = self.desired_pose.inverse_transform_point(&self.world[i]);
        Vector2::new(x.x / x.z, x.y / x.z)
    }

    /// The relative pose desired → current.
    pub fn relative(&self) -> Isometry3<f64> {
        self.current_pose.inverse() * self.desired_pose
    }
}

/// Random intrinsics of a plausible camera for a 640×480 image.
pub fn random_intrinsics(rng: &mut StdRng) -> Intrinsics {
    let fx = rng.random_range(450.0..1200.0);
    Intrinsics {
        fx,
        fy: fx * rng.random_range(0.95..1.05),
        skew: rng.random_range(-1.0..1.0),
        cx: rng.random_range(290.0..350.0),
        cy: rng.random_range(210.0..270.0),
    }
}

/// A random camera pose looking at the target from `distance`, within `tilt` rad of the normal.
fn random_view(rng: &mut StdRng, distance: f64, tilt: f64) -> Isometry3<f64> {
    let az = rng.random_range(0.0..std::f64::consts::TAU);
    let el = rng.random_range(0.0..tilt);
    let eye = Point3::new(
        distance * el.sin() * az.cos(),
        distance * el.sin() * az.sin(),
        -distance * el.cos(),
    );
    let aim = Point3::new(rng.random_range(-0.03..0.03), rng.random_range(-0.03..0.03), 0.0);
    let roll = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
    let up = Vector3::new(roll.cos(), roll.sin(), 0.0);
    look_at(eye, aim, up)
}

/// A random planar scene with `n` points, every point visible in both views.
pub fn random_scene(seed: u64, n: usize) -> Scene {
    random_scene_with_relief(seed, n, 0.0)
}

/// A random scene whose points 0, 1, 2 lie on the plane π (world z = 0) and the others up to
/// `relief` metres off it: a non-planar target whose virtual plane is π. `n_star`, `d_star`
/// and `t_over_d` describe π.
pub fn random_scene_with_relief(seed: u64, n: usize, relief: f64) -> Scene {
    let mut rng = StdRng::seed_from_u64(seed);
    let intrinsics = random_intrinsics(&mut rng);
    let cam = Camera::new(intrinsics, SIZE, Imperfections::NONE, 0);
    loop {
        let side = rng.random_range(0.15..0.35);
        let world: Vec<Point3<f64>> = (0..n)
            .map(|k| {
                // The first four at the corners of a quadrilateral, the rest inside: never collinear.
                let corner = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)];
                let (a, b) = if k < 4 {
                    (
                        corner[k].0 * rng.random_range(0.8..1.0),
                        corner[k].1 * rng.random_range(0.8..1.0),
                    )
                } else {
                    (rng.random_range(-0.9..0.9), rng.random_range(-0.9..0.9))
                };
                let z = if k < 3 || relief == 0.0 {
                    0.0
                } else {
                    rng.random_range(-relief..relief)
                };
                Point3::new(a * side / 2.0, b * side / 2.0, z)
            })
            .collect();
        let (dd, dc) = (rng.random_range(0.45..0.9), rng.random_range(0.4..1.2));
        let desired_pose = random_view(&mut rng, dd, 0.5);
        let current_pose = random_view(&mut rng, dc, 0.9);
        if !(cam.all_visible(&desired_pose, &world) && cam.all_visible(&current_pose, &world)) {
            continue;
        }
        if let Some(scene) = scene_from(intrinsics, world, desired_pose, current_pose) {
            return scene;
        }
    }
}

/// The scene of a planar target (points 0, 1, 2 on π) seen from two poses, with its true
/// R, t/d*, n*, d* and exact pixels; `None` when a point is out of either view.
pub fn scene_from(
    intrinsics: Intrinsics,
    world: Vec<Point3<f64>>,
    desired_pose: Isometry3<f64>,
    current_pose: Isometry3<f64>,
) -> Option<Scene> {
    let cam = Camera::new(intrinsics, SIZE, Imperfections::NONE, 0);
    if !(cam.all_visible(&desired_pose, &world) && cam.all_visible(&current_pose, &world)) {
        return None;
    }
    let rel = current_pose.inverse() * desired_pose;
    let r = rel.rotation.to_rotation_matrix().into_inner();
    let t = rel.translation.vector;
    // π through points 0, 1, 2 (world z = 0 for the planar families).
    let (a, b, c) = (world[0], world[1], world[2]);
    let mut n_world = (b - a).cross(&(c - a)).normalize();
    if !n_world.iter().all(|v| v.is_finite()) {
        n_world = Vector3::z();
    }
    let mut n_star = desired_pose.rotation.inverse() * n_world;
    let x0 = desired_pose.inverse_transform_point(&world[0]).coords;
    let mut d_star = n_star.dot(&x0);
    if d_star < 0.0 {
        n_star = -n_star;
        d_star = -d_star;
    }
    let mut cam = cam;
    let desired_px = cam.render(&desired_pose, &world);
    let current_px = cam.render(&current_pose, &world);
    Some(Scene {
        intrinsics,
        world,
        desired_pose,
        current_pose,
        desired_px,
        current_px,
        r,
        t_over_d: t / d_star,
        n_star,
        d_star,
    })
}

/// A camera with square pixels, focal 500–1000 px, centred in the 640×480 image.
fn square_intrinsics(rng: &mut StdRng) -> Intrinsics {
    let f = rng.random_range(500.0..1000.0);
    Intrinsics {
        fx: f,
        fy: f,
        skew: 0.0,
        cx: 320.0,
        cy: 240.0,
    }
}

/// A view of the plane z = 0 from distance `d_star` along a normal tilted up to `max_tilt`
/// from the optical axis, looking at the origin, rolled at random.
fn tilted_view(rng: &mut StdRng, d_star: f64, max_tilt: f64) -> Isometry3<f64> {
    let tilt = rng.random_range(0.0..max_tilt);
    let az = rng.random_range(0.0..std::f64::consts::TAU);
    let dist = d_star / tilt.cos();
    let eye = Point3::new(
        dist * tilt.sin() * az.cos(),
        dist * tilt.sin() * az.sin(),
        -dist * tilt.cos(),
    );
    let roll = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
    look_at(eye, Point3::origin(), Vector3::new(roll.cos(), roll.sin(), 0.0))
}

/// The ring family of planar scenes: focal 500–1000 px, square pixels, the plane
/// tilted up to 30° from the desired optical axis, `n` points on a ring of 10–25 % of d*
/// around the optical axis, the current pose the desired one moved by ~25° rms of rotation
/// and ~0.1 d* rms of translation.
pub fn ring_scene(seed: u64, n: usize) -> Scene {
    use rand_distr::{Distribution, Normal};
    let mut rng = StdRng::seed_from_u64(seed);
    loop {
        let intrinsics = square_intrinsics(&mut rng);
        let d_star = rng.random_range(0.4..0.8);
        let radius = d_star * rng.random_range(0.10..0.25);
        let phase = rng.random_range(0.0..std::f64::consts::TAU);
        let world: Vec<Point3<f64>> = (0..n)
            .map(|k| {
                let a = phase + std::f64::consts::TAU * k as f64 / n as f64 + rng.random_range(-0.2..0.2);
                Point3::new(radius * a.cos(), radius * a.sin(), 0.0)
            })
            .collect();
        let desired_pose = tilted_view(&mut rng, d_star, 30f64.to_radians());
        let rot = Normal::new(0.0, 25f64.to_radians() / 3f64.sqrt()).unwrap();
        let tr = Normal::new(0.0, 0.1 * d_star / 3f64.sqrt()).unwrap();
        let w = Vector3::new(rot.sample(&mut rng), rot.sample(&mut rng), rot.sample(&mut rng));
        let t = Vector3::new(tr.sample(&mut rng), tr.sample(&mut rng), tr.sample(&mut rng));
        let motion = Isometry3::from_parts(t.into(), nalgebra::UnitQuaternion::from_scaled_axis(w));
        let current_pose = desired_pose * motion;
        if let Some(s) = scene_from(intrinsics, world, desired_pose, current_pose) {
            return s;
        }
    }
}

/// The ring family of non-planar targets: twelve points on a ring of 10–20 % of d*,
/// points 0, 1, 2 on π spanning a 60° arc, the nine others within ±5 cm of π; π tilted up
/// to 11° from the desired optical axis; the start pose the desired one turned by 15–35°
/// and moved by 8–20 cm. Returns the intrinsics, the world points (π is z = 0), the desired
/// and the start pose; every point in view of both.
pub fn relief_ring(seed: u64) -> (Intrinsics, Vec<Point3<f64>>, Isometry3<f64>, Isometry3<f64>) {
    use std::f64::consts::TAU;
    let mut rng = StdRng::seed_from_u64(seed);
    loop {
        let intrinsics = square_intrinsics(&mut rng);
        let d_star = rng.random_range(0.4..0.8);
        let radius = d_star * rng.random_range(0.10..0.20);
        let phase = rng.random_range(0.0..TAU);
        let world: Vec<Point3<f64>> = (0..12)
            .map(|k| {
                // 0, 1, 2 at 0°, 30°, 60°; the nine others spread over the remaining 300°.
                let a = if k < 3 {
                    phase + (30.0 * k as f64).to_radians()
                } else {
                    phase + (60.0 + 300.0 * (k - 2) as f64 / 10.0).to_radians() + rng.random_range(-0.1..0.1)
                };
                let z = if k < 3 { 0.0 } else { rng.random_range(-0.05..0.05) };
                Point3::new(radius * a.cos(), radius * a.sin(), z)
            })
            .collect();
        let desired_pose = tilted_view(&mut rng, d_star, 11f64.to_radians());
        let unit = |rng: &mut StdRng| loop {
            let v = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            );
            if (0.1..=1.0).contains(&v.norm()) {
                return v.normalize();
            }
        };
        let w = unit(&mut rng) * rng.random_range(15f64..35.0).to_radians();
        let t = unit(&mut rng) * rng.random_range(0.08..0.20);
        let start = desired_pose * Isometry3::from_parts(t.into(), nalgebra::UnitQuaternion::from_scaled_axis(w));
        let cam = Camera::new(intrinsics, SIZE, Imperfections::NONE, 0);
        if cam.all_visible(&desired_pose, &world) && cam.all_visible(&start, &world) {
            return (intrinsics, world, desired_pose, start);
        }
    }
}

/// A servod configuration (typed, as the file is written) for a scene with the given Â,
/// d̂* and gain. Limits are wide so that only the law is seen; tests change fields of it.
pub fn config_file(desired_px: &PointSet, camera: &Intrinsics, d_hat_star: f64, gain: GainSection) -> ConfigFile {
    ConfigFile {
        cell: "servod".into(),
        camera: CameraSection {
            fx: camera.fx,
            fy: camera.fy,
            skew: camera.skew,
            cx: camera.cx,
            cy: camera.cy,
            width: 640,
            height: 480,
        },
        target: TargetSection {
            desired: desired_px
                .valid_indices()
                .map(|i| (desired_px.xy[i].x, desired_px.xy[i].y))
                .collect(),
            reference_point: 0,
            plane_points: None,
            d_star: d_hat_star,
            normal_star: None,
            learn_normal_star: true,
        },
        law: LawSection {
            converged_tolerance: 1e-6,
            ..LawSection::with_gain(gain)
        },
        safety: SafetySection::new(100.0, 200.0, 5.0, 5.0),
        run: RunSection::default(),
        services: ServicesSection::default(),
        robot: RobotSection::default(),
    }
}

/// λ constant.
pub fn constant(lambda: f64) -> GainSection {
    GainSection::Constant(lambda)
}

/// The adaptive λ most tests use: 4 at zero, 0.4 at infinity, slope 30.
pub fn adaptive() -> GainSection {
    GainSection::Adaptive {
        at_zero: 4.0,
        at_infinity: 0.4,
        slope_at_zero: 30.0,
    }
}

/// Validates a configuration file (panics with the reason and the file).
pub fn config(file: &ConfigFile) -> servod::config::Config {
    file.validate().unwrap_or_else(|e| panic!("{e}\n{}", file.to_ron()))
}
