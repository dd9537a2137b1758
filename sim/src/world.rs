//! A simulated eye-in-hand cell: a camera pose integrated on SE(3) from velocity screws,
//! and a camera (true intrinsics A, possibly different from servod's Â, and a lens) that
//! renders target points with noise, dropouts and field-of-view clipping.

use nalgebra::{Isometry3, Matrix3, Point3, Translation3, UnitQuaternion, Vector2, Vector3, Vector6};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};
use servod::core::{Intrinsics, PointSet, MAX_POINTS};

/// The SE(3) exponential of the twist ξ = (v, ω) (v linear, ω angular, body frame):
/// R = exp([ω]×), t = V v with V = I + (1 − cos θ)/θ² [ω]× + (θ − sin θ)/θ³ [ω]×².
pub fn se3_exp(xi: &Vector6<f64>) -> Isometry3<f64> {
    let v = Vector3::new(xi[0], xi[1], xi[2]);
    let w = Vector3::new(xi[3], xi[4], xi[5]);
    let th = w.norm();
    let k = w.cross_matrix();
    let (a, b) = if th < 1e-6 {
        // Taylor series of (1 − cos θ)/θ² and (θ − sin θ)/θ³.
        (0.5 - th * th / 24.0, 1.0 / 6.0 - th * th / 120.0)
    } else {
        ((1.0 - th.cos()) / (th * th), (th - th.sin()) / (th * th * th))
    };
    let vm = Matrix3::identity() + k * a + k * k * b;
    Isometry3::from_parts(Translation3::from(vm * v), UnitQuaternion::from_scaled_axis(w))
}

/// Advances a camera pose (camera → world) by the body-frame screw `screw` held for `dt` s:
/// ᵂT_c ← ᵂT_c · exp(ξ dt). A point fixed in the world then moves in the camera frame as
/// ẋ = −v − ω × x (paper eq. 13).
pub fn integrate(pose: &Isometry3<f64>, screw: &Vector6<f64>, dt: f64) -> Isometry3<f64> {
    pose * se3_exp(&(screw * dt))
}

/// Ad_X ξ: the twist ξ = (v, ω) of a frame B, expressed in frame A, where X = (R, p) maps
/// B coordinates to A coordinates: (R v + p × R ω, R ω).
pub fn adjoint(x: &Isometry3<f64>, xi: &Vector6<f64>) -> Vector6<f64> {
    let r = x.rotation;
    let p = x.translation.vector;
    let w = r * Vector3::new(xi[3], xi[4], xi[5]);
    let v = r * Vector3::new(xi[0], xi[1], xi[2]) + p.cross(&w);
    Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z)
}

/// A camera pose looking from `eye` at `target`, with `up` giving the image's −y direction.
/// Camera axes: z forward, x right, y down.
pub fn look_at(eye: Point3<f64>, target: Point3<f64>, up: Vector3<f64>) -> Isometry3<f64> {
    let z = (target - eye).normalize();
    let x = (-up).cross(&z).normalize();
    let y = z.cross(&x);
    let r = Matrix3::from_columns(&[x, y, z]);
    let q = UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(r));
    Isometry3::from_parts(Translation3::from(eye.coords), q)
}

/// What can go wrong with the picture, besides geometry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Imperfections {
    /// Standard deviation of Gaussian pixel noise, px.
    pub noise_px: f64,
    /// Probability that a visible point is not reported in a frame.
    pub dropout: f64,
}

impl Imperfections {
    /// A perfect camera.
    pub const NONE: Self = Self {
        noise_px: 0.0,
        dropout: 0.0,
    };
}

/// A lens's distortion in the Brown–Conrady model (OpenCV's five coefficients): radial
/// k1, k2, k3 and tangential p1, p2, acting on normalised coordinates (x, y) = A⁻¹ p:
/// x_d = x (1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2 x²), and y_d alike with
/// p1 (r² + 2 y²) + 2 p2 x y; the lens's pixel is A (x_d, y_d, 1).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Lens {
    /// Radial, r².
    pub k1: f64,
    /// Radial, r⁴.
    pub k2: f64,
    /// Tangential.
    pub p1: f64,
    /// Tangential.
    pub p2: f64,
    /// Radial, r⁶.
    pub k3: f64,
}

impl Lens {
    /// A pinhole camera.
    pub const NONE: Self = Self {
        k1: 0.0,
        k2: 0.0,
        p1: 0.0,
        p2: 0.0,
        k3: 0.0,
    };

    /// Where the lens shows the ideal (pinhole) pixel `px` of a camera with intrinsics `a`.
    pub fn distort(&self, a: &Intrinsics, px: Vector2<f64>) -> Vector2<f64> {
        if *self == Self::NONE {
            return px;
        }
        let y = (px.y - a.cy) / a.fy;
        let x = (px.x - a.cx - a.skew * y) / a.fx;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        let xd = x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y;
        Vector2::new(a.fx * xd + a.skew * yd + a.cx, a.fy * yd + a.cy)
    }

    /// The five coefficients in OpenCV's order (k1, k2, p1, p2, k3).
    pub fn coefficients(&self) -> [f64; 5] {
        [self.k1, self.k2, self.p1, self.p2, self.k3]
    }
}

/// A simulated camera with true intrinsics, a lens and an image size.
#[derive(Debug, Clone)]
pub struct Camera {
    /// True intrinsics A.
    pub intrinsics: Intrinsics,
    /// The lens's distortion ([`Lens::NONE`]: a pinhole camera).
    pub lens: Lens,
    /// Image width and height, px: points outside are not seen.
    pub size: (f64, f64),
    /// Noise and dropouts.
    pub imperfections: Imperfections,
    rng: StdRng,
}

impl Camera {
    /// A camera with a seeded random source (deterministic runs).
    pub fn new(intrinsics: Intrinsics, size: (f64, f64), imperfections: Imperfections, seed: u64) -> Self {
        Self {
            intrinsics,
            lens: Lens::NONE,
            size,
            imperfections,
            rng: StdRng::seed_from_u64(seed),
        }
    }

    /// Noise-free pixel of a world point seen from `pose` (through the lens), with its
    /// depth; `None` behind the camera.
    pub fn project(&self, pose: &Isometry3<f64>, world: &Point3<f64>) -> Option<(Vector2<f64>, f64)> {
        let x = pose.inverse_transform_point(world);
        (x.z > 1e-9).then(|| {
            (
                self.lens.distort(&self.intrinsics, self.intrinsics.project(&x.coords)),
                x.z,
            )
        })
    }

    /// Renders a frame: the pixels of `points` seen from `pose`. Points behind the camera,
    /// outside the image or dropped out have their valid bit clear.
    pub fn render(&mut self, pose: &Isometry3<f64>, points: &[Point3<f64>]) -> PointSet {
        let mut out = PointSet {
            len: points.len().min(MAX_POINTS),
            ..PointSet::default()
        };
        let normal = Normal::new(0.0, self.imperfections.noise_px.max(0.0)).expect("finite σ");
        for (i, p) in points.iter().take(MAX_POINTS).enumerate() {
            let Some((mut px, _)) = self.project(pose, p) else {
                continue;
            };
            if self.imperfections.noise_px > 0.0 {
                px += Vector2::new(normal.sample(&mut self.rng), normal.sample(&mut self.rng));
            }
            let inside = (0.0..=self.size.0).contains(&px.x) && (0.0..=self.size.1).contains(&px.y);
            let dropped = self.imperfections.dropout > 0.0 && self.rng.random::<f64>() < self.imperfections.dropout;
            if inside && !dropped {
                out.xy[i] = px;
                out.valid |= 1 << i;
            }
        }
        out
    }

    /// Whether every point is in front of the camera and inside the image (noise-free).
    pub fn all_visible(&self, pose: &Isometry3<f64>, points: &[Point3<f64>]) -> bool {
        points.iter().all(|p| {
            self.project(pose, p)
                .is_some_and(|(px, _)| (0.0..=self.size.0).contains(&px.x) && (0.0..=self.size.1).contains(&px.y))
        })
    }
}

/// A square planar target of `n` × `n` marks with the given side (metres), in the plane
/// z = 0 of the world, centred on the origin.
pub fn planar_grid(n: usize, side: f64) -> Vec<Point3<f64>> {
    let mut v = Vec::with_capacity(n * n);
    for i in 0..n {
        for j in 0..n {
            let s = |k: usize| {
                if n == 1 {
                    0.0
                } else {
                    side * (k as f64 / (n - 1) as f64 - 0.5)
                }
            };
            v.push(Point3::new(s(j), s(i), 0.0));
        }
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_twist_carried_through_the_adjoint_moves_the_rigidly_attached_frame_identically() {
        // Effector E carries camera C at X (C → E). Moving E by exp(Ad_X ξ) moves C by exp(ξ).
        let x = Isometry3::from_parts(
            Translation3::new(0.1, -0.05, 0.2),
            UnitQuaternion::from_scaled_axis(Vector3::new(0.3, 0.1, -0.2)),
        );
        let xi = Vector6::new(0.02, -0.01, 0.03, 0.1, 0.2, -0.1);
        let e0 = look_at(Point3::new(0.0, 0.0, -1.0), Point3::origin(), Vector3::y());
        let c_direct = integrate(&(e0 * x), &xi, 0.5);
        let c_via_e = integrate(&e0, &adjoint(&x, &xi), 0.5) * x;
        assert!((c_direct.to_homogeneous() - c_via_e.to_homogeneous()).norm() < 1e-12);
    }

    #[test]
    fn se3_exp_of_a_pure_translation_translates() {
        let g = se3_exp(&Vector6::new(0.1, -0.2, 0.3, 0.0, 0.0, 0.0));
        assert!((g.translation.vector - Vector3::new(0.1, -0.2, 0.3)).norm() < 1e-15);
    }

    #[test]
    fn se3_exp_of_a_screw_about_an_axis_closes_after_a_full_turn() {
        // Rotation about the z axis through (1, 0, 0): v = −ω × q = (0, −1, 0)·ω for q = (1,0,0), ω = ẑ.
        let two_pi = 2.0 * std::f64::consts::PI;
        let g = se3_exp(&(Vector6::new(0.0, -1.0, 0.0, 0.0, 0.0, 1.0) * two_pi));
        assert!(g.translation.vector.norm() < 1e-12);
        assert!(g.rotation.angle() < 1e-12);
        let half = se3_exp(&(Vector6::new(0.0, -1.0, 0.0, 0.0, 0.0, 1.0) * std::f64::consts::PI));
        assert!((half.translation.vector - Vector3::new(2.0, 0.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn points_move_in_the_camera_frame_as_eq_13_says() {
        let pose = look_at(Point3::new(0.1, 0.2, -1.0), Point3::origin(), Vector3::y());
        let p = Point3::new(0.05, -0.02, 0.0);
        let xi = Vector6::new(0.01, -0.03, 0.02, 0.2, -0.1, 0.3);
        let dt = 1e-6;
        let x0 = pose.inverse_transform_point(&p).coords;
        let x1 = integrate(&pose, &xi, dt).inverse_transform_point(&p).coords;
        let v = Vector3::new(xi[0], xi[1], xi[2]);
        let w = Vector3::new(xi[3], xi[4], xi[5]);
        let predicted = -v - w.cross(&x0);
        assert!(((x1 - x0) / dt - predicted).norm() < 1e-5);
    }

    #[test]
    fn the_lens_moves_points_as_the_model_written_out_by_hand_does() {
        let a = Intrinsics {
            fx: 800.0,
            fy: 700.0,
            skew: 0.0,
            cx: 320.0,
            cy: 240.0,
        };
        // Radial only, on the x axis: x_d = x (1 + k1 x² + k2 x⁴ + k3 x⁶).
        let radial = Lens {
            k1: -0.3,
            k2: 0.1,
            k3: 0.02,
            ..Lens::NONE
        };
        let x: f64 = 0.25;
        let xd = x * (1.0 - 0.3 * x.powi(2) + 0.1 * x.powi(4) + 0.02 * x.powi(6));
        let p = radial.distort(&a, Vector2::new(320.0 + 800.0 * x, 240.0));
        assert!((p - Vector2::new(320.0 + 800.0 * xd, 240.0)).norm() < 1e-9, "{p}");
        // Tangential only, at (x, y) = (0.1, 0.2): r² = 0.05, x_d = x + 2 p1 x y + p2 (r² + 2x²),
        // y_d = y + p1 (r² + 2y²) + 2 p2 x y.
        let tangential = Lens {
            p1: 0.01,
            p2: -0.02,
            ..Lens::NONE
        };
        let p = tangential.distort(&a, Vector2::new(320.0 + 80.0, 240.0 + 140.0));
        let (xd, yd) = (0.1 + 2e-2 * 0.02 - 0.02 * 0.07, 0.2 + 0.01 * 0.13 - 0.04 * 0.02);
        assert!(
            (p - Vector2::new(320.0 + 800.0 * xd, 240.0 + 700.0 * yd)).norm() < 1e-9,
            "{p}"
        );
        // The principal point never moves, and no lens is the identity.
        assert_eq!(
            radial.distort(&a, Vector2::new(320.0, 240.0)),
            Vector2::new(320.0, 240.0)
        );
        assert_eq!(Lens::NONE.distort(&a, Vector2::new(1.5, 2.5)), Vector2::new(1.5, 2.5));
    }
}
