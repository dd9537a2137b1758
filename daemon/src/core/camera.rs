//! Camera intrinsics Â and the pixel ↔ normalized-coordinate maps (paper eqs. 3–4).

use nalgebra::{Matrix3, Vector2, Vector3};

use super::points::PointSet;

/// Pinhole intrinsics of eq. (3): `fx = α_u`, `fy = α_v`, `skew = α_uv`, `cx = u0`, `cy = v0`, in pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// α_u, pixels.
    pub fx: f64,
    /// α_v, pixels.
    pub fy: f64,
    /// α_uv, pixels.
    pub skew: f64,
    /// u0, pixels.
    pub cx: f64,
    /// v0, pixels.
    pub cy: f64,
}

impl Intrinsics {
    /// The matrix A of eq. (3).
    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, self.skew, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// A⁻¹ in closed form (A is upper triangular with a unit corner).
    pub fn inverse_matrix(&self) -> Matrix3<f64> {
        let (fx, fy, s, cx, cy) = (self.fx, self.fy, self.skew, self.cx, self.cy);
        Matrix3::new(
            1.0 / fx,
            -s / (fx * fy),
            (s * cy - cx * fy) / (fx * fy),
            0.0,
            1.0 / fy,
            -cy / fy,
            0.0,
            0.0,
            1.0,
        )
    }

    /// m = A⁻¹ p (eq. 4) for one pixel point; returns the first two coordinates (the third is 1).
    #[inline]
    pub fn normalize(&self, p: Vector2<f64>) -> Vector2<f64> {
        let y = (p.y - self.cy) / self.fy;
        let x = (p.x - self.cx - self.skew * y) / self.fx;
        Vector2::new(x, y)
    }

    /// p = A m (eq. 4).
    #[inline]
    pub fn project_normalized(&self, m: Vector2<f64>) -> Vector2<f64> {
        Vector2::new(self.fx * m.x + self.skew * m.y + self.cx, self.fy * m.y + self.cy)
    }

    /// Pixel projection of a 3D point given in the camera frame (`z > 0` expected).
    #[inline]
    pub fn project(&self, x: &Vector3<f64>) -> Vector2<f64> {
        self.project_normalized(Vector2::new(x.x / x.z, x.y / x.z))
    }

    /// Normalizes every point of a set (validity kept).
    pub fn normalize_set(&self, pixels: &PointSet, out: &mut PointSet) {
        out.len = pixels.len;
        out.valid = pixels.valid;
        let (ifx, ify) = (1.0 / self.fx, 1.0 / self.fy);
        for i in 0..pixels.len {
            let p = pixels.xy[i];
            let y = (p.y - self.cy) * ify;
            out.xy[i] = Vector2::new((p.x - self.cx - self.skew * y) * ifx, y);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const K: Intrinsics = Intrinsics {
        fx: 812.0,
        fy: 790.5,
        skew: 3.2,
        cx: 318.0,
        cy: 244.0,
    };

    #[test]
    fn inverse_matrix_inverts_the_intrinsics() {
        let k = K;
        let err = (k.matrix() * k.inverse_matrix() - Matrix3::identity()).norm();
        assert!(err < 1e-13, "{err}");
    }

    #[test]
    fn normalize_and_project_round_trip() {
        let k = K;
        let p = Vector2::new(101.25, 403.5);
        let back = k.project_normalized(k.normalize(p));
        assert!((back - p).norm() < 1e-12);
        let m = k.inverse_matrix() * Vector3::new(p.x, p.y, 1.0);
        assert!((k.normalize(p) - m.xy()).norm() < 1e-15);
    }
}
