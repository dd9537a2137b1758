//! The field-of-view gain matrix D (paper Section VII, eqs. 52–55).
//!
//! Eq. (54) as printed, (x − x_m)^{2n} / ((x − x₁)^m (x₂ − x)^m), is 0 at the centre and
//! unbounded at the bounds, which contradicts the text's 0 ≤ f ≤ 1 and its description of
//! D as gains that fall to zero at the image border. We read it as the bell curve
//! f(x) = exp(−s^{2n} / (1 − s²)^m) with s = (x − x_m)/((x₂ − x₁)/2): the printed ratio
//! (exactly, when 2n = 2m) inside an exponential, with x scaled to the half-range so that
//! m and n carry no units. f(x_m) = 1, f → 0 at x₁ and x₂, f = 0 outside.

use nalgebra::Vector6;

use super::points::selects;
use super::points::PointSet;

/// Bounds and shape of D.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Visibility {
    /// [u_min, u_max], pixels (eq. 55).
    pub u_bounds: (f64, f64),
    /// [v_min, v_max], pixels.
    pub v_bounds: (f64, f64),
    /// [w_min, w_max]: bounds on the reference point's estimated depth Z = ρ₁·d̂*, metres;
    /// `None` leaves the depth unconstrained (f_w = 1).
    pub depth_bounds: Option<(f64, f64)>,
    /// Exponent m of eq. (54).
    pub m: f64,
    /// Exponent n of eq. (54).
    pub n: f64,
    /// servod's extension (not in the paper): when D has held f_u·f_v near zero for a while,
    /// make the point nearest the border the reference point (see [`Controller`]).
    ///
    /// [`Controller`]: super::step::Controller
    pub switch_reference: bool,
}

/// The bell curve of eq. (54) (see the module notes).
#[inline]
pub fn bell(x: f64, (x1, x2): (f64, f64), m: f64, n: f64) -> f64 {
    let half = 0.5 * (x2 - x1);
    let s = (x - 0.5 * (x1 + x2)) / half;
    if !(s.abs() < 1.0) {
        return 0.0;
    }
    (-(s * s).powf(n) / (1.0 - s * s).powf(m)).exp()
}

/// The factors f_u, f_v, f_w for a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VisibilityFactors {
    /// f_u at the point nearest a u-bound.
    pub f_u: f64,
    /// f_v at the point nearest a v-bound.
    pub f_v: f64,
    /// f_w at the reference point's depth.
    pub f_w: f64,
}

impl VisibilityFactors {
    /// All ones: D = I.
    pub const ONE: Self = Self {
        f_u: 1.0,
        f_v: 1.0,
        f_w: 1.0,
    };

    /// Diagonal of D (eq. 53): (1, f_u, f_u f_v, f_u f_v f_w · I₃).
    pub fn diagonal(&self) -> Vector6<f64> {
        let uv = self.f_u * self.f_v;
        let uvw = uv * self.f_w;
        Vector6::new(1.0, self.f_u, uv, uvw, uvw, uvw)
    }
}

impl Visibility {
    /// f_u, f_v from the valid pixel points (the minimum over points is the value at the one
    /// nearest the bound, f being symmetric and decreasing from the centre) and f_w from `depth`.
    pub fn factors(&self, pixels: &PointSet, depth: f64) -> VisibilityFactors {
        let mut f = VisibilityFactors {
            f_u: 1.0,
            f_v: 1.0,
            f_w: self.depth_bounds.map_or(1.0, |b| bell(depth, b, self.m, self.n)),
        };
        for i in pixels.valid_indices() {
            f.f_u = f.f_u.min(bell(pixels.xy[i].x, self.u_bounds, self.m, self.n));
            f.f_v = f.f_v.min(bell(pixels.xy[i].y, self.v_bounds, self.m, self.n));
        }
        f
    }
}

impl Visibility {
    /// Among the points of `candidates`, the one whose f_u or f_v is smallest: the point
    /// nearest a bound.
    pub fn critical_point(&self, pixels: &PointSet, candidates: u64) -> Option<usize> {
        pixels
            .valid_indices()
            .filter(|&i| selects(candidates, i))
            .map(|i| {
                let p = pixels.xy[i];
                let f = bell(p.x, self.u_bounds, self.m, self.n).min(bell(p.y, self.v_bounds, self.m, self.n));
                (i, f)
            })
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(i, _)| i)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bell_is_one_at_the_centre_zero_at_and_beyond_the_bounds() {
        assert_eq!(bell(320.0, (0.0, 640.0), 1.0, 1.0), 1.0);
        assert_eq!(bell(0.0, (0.0, 640.0), 1.0, 1.0), 0.0);
        assert_eq!(bell(700.0, (0.0, 640.0), 1.0, 1.0), 0.0);
        assert_eq!(bell(f64::NAN, (0.0, 640.0), 1.0, 1.0), 0.0);
        // n = m = 1 at s = 0.5: exp(−0.25 / 0.75).
        let v = bell(480.0, (0.0, 640.0), 1.0, 1.0);
        assert!((v - (-1.0f64 / 3.0).exp()).abs() < 1e-15);
        // symmetric
        assert_eq!(bell(100.0, (0.0, 640.0), 2.0, 3.0), bell(540.0, (0.0, 640.0), 2.0, 3.0));
    }
}
