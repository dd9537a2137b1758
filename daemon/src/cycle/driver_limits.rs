//! The robot driver's own limits on what servod sends (`ipc_types::DriverHealth`): the
//! driver refuses a command beyond them, so servod keeps its commands inside, in the frame
//! and at the point the driver bounds (Franka's bridge bounds the end effector's speed, not
//! the camera's). Applied after servod's own limits; both hold.

use nalgebra::Vector3;

use crate::core::Screw;

/// A share of each driver bound servod aims at: the driver's check and ours round apart.
const MARGIN: f64 = 0.99;

/// The frame a driver's limits bound.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LimitsFrame {
    /// Camera-frame screws.
    Camera,
    /// Flange-frame twists.
    Flange,
}

/// Limits as a driver published them (wire::driver_limits_from_wire), not yet judged.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Published {
    /// `None`: the driver publishes none; `Some(Err(v))`: a frame value servod does not know.
    pub frame: Option<Result<LimitsFrame, u8>>,
    /// The point whose speed `max_linear` bounds, in that frame, m.
    pub point: [f64; 3],
    /// Bound on ‖v + ω × point‖, m/s.
    pub max_linear: f64,
    /// Bound on ‖ω‖, rad/s.
    pub max_angular: f64,
    /// Bound on the point's acceleration norm, m/s² (0: none).
    pub max_linear_accel: f64,
    /// Bound on ‖dω/dt‖, rad/s² (0: none).
    pub max_angular_accel: f64,
    /// Longest validity the driver admits, ns.
    pub max_validity_ns: u64,
}

/// Limits servod applies, checked.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriverLimits {
    point: Vector3<f64>,
    max_linear: f64,
    max_angular: f64,
    max_linear_accel: Option<f64>,
    max_angular_accel: Option<f64>,
    /// Longest validity the driver admits, ns.
    pub max_validity_ns: u64,
}

/// Whether the driver's limits apply (the values are `ipc_types::driver_limits`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Standing {
    /// No DriverHealth yet.
    Unknown,
    /// The driver publishes none: servod's own limits alone.
    NonePublished,
    /// Applied to every command.
    Applied(DriverLimits),
    /// They bound a frame servod does not send in.
    OtherFrame,
    /// Non-finite or not positive.
    Invalid,
}

impl Standing {
    /// The driver's `p`, for a servod that sends flange twists when `sends_flange`.
    pub fn judge(p: &Published, sends_flange: bool) -> Self {
        let frame = match p.frame {
            None => return Self::NonePublished,
            Some(Err(_)) => return Self::Invalid,
            Some(Ok(f)) => f,
        };
        if (frame == LimitsFrame::Flange) != sends_flange {
            return Self::OtherFrame;
        }
        let positive = |x: f64| x.is_finite() && x > 0.0;
        let optional = |x: f64| (x.is_finite() && x >= 0.0).then_some((x > 0.0).then_some(x));
        let (Some(lin_a), Some(ang_a)) = (optional(p.max_linear_accel), optional(p.max_angular_accel)) else {
            return Self::Invalid;
        };
        if !(positive(p.max_linear) && positive(p.max_angular) && p.point.iter().all(|x| x.is_finite()))
            || p.max_validity_ns == 0
        {
            return Self::Invalid;
        }
        Self::Applied(DriverLimits {
            point: Vector3::from(p.point),
            max_linear: p.max_linear,
            max_angular: p.max_angular,
            max_linear_accel: lin_a,
            max_angular_accel: ang_a,
            max_validity_ns: p.max_validity_ns,
        })
    }

    /// The value `Status::driver_limits` carries.
    pub fn code(&self) -> u8 {
        use ipc_types::driver_limits as d;
        match self {
            Self::Unknown => d::UNKNOWN,
            Self::NonePublished => d::NONE_PUBLISHED,
            Self::Applied(_) => d::APPLIED,
            Self::OtherFrame => d::OTHER_FRAME,
            Self::Invalid => d::INVALID,
        }
    }
}

/// The bounded point's velocity and ω of twist `t`: (v + ω × p, ω).
#[inline]
fn point_motion(t: &Screw, p: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let v = Vector3::new(t[0], t[1], t[2]);
    let w = Vector3::new(t[3], t[4], t[5]);
    (v + w.cross(p), w)
}

/// Largest k ≤ 1 with ‖k·a‖ ≤ bound.
#[inline]
fn scale_to(a: &Vector3<f64>, bound: Option<f64>) -> f64 {
    match bound {
        Some(b) if a.norm() > b => b / a.norm(),
        _ => 1.0,
    }
}

impl DriverLimits {
    /// Largest k ≤ 1 such that k·`t` (a twist in the driver's frame) moves the bounded point
    /// and turns within the speed bounds (with the margin).
    #[inline]
    pub fn speed_scale(&self, t: &Screw) -> f64 {
        let (v, w) = point_motion(t, &self.point);
        scale_to(&v, Some(MARGIN * self.max_linear)).min(scale_to(&w, Some(MARGIN * self.max_angular)))
    }

    /// Largest k ≤ 1 such that the change k·`dt` (in the driver's frame) over `dt_s`
    /// seconds keeps within the acceleration bounds (with the margin).
    #[inline]
    pub fn accel_scale(&self, dt: &Screw, dt_s: f64) -> f64 {
        let (a, alpha) = point_motion(dt, &self.point);
        let lin = self.max_linear_accel.map(|x| MARGIN * x * dt_s);
        let ang = self.max_angular_accel.map(|x| MARGIN * x * dt_s);
        scale_to(&a, lin).min(scale_to(&alpha, ang))
    }

    /// `s` (servod's screw, `to_driver` maps it to the driver's frame, linearly) within the
    /// driver's limits, coming from `previous` (sent `dt_s` ago): scaled along itself for the
    /// speeds, then its change scaled for the accelerations. Both ends of that change lie
    /// within every speed bound, servod's own included, so the result does; the speeds win
    /// over the accelerations where a `previous` from before the limits exceeds them.
    /// Returns the screw and whether it changed.
    pub fn apply(&self, s: &Screw, previous: &Screw, dt_s: f64, to_driver: impl Fn(&Screw) -> Screw) -> (Screw, bool) {
        let k = self.speed_scale(&to_driver(s));
        let slowed = s * k;
        let change = slowed - previous;
        let ka = self.accel_scale(&to_driver(&change), dt_s);
        let mut out = previous + change * ka;
        let k_end = self.speed_scale(&to_driver(&out));
        out *= k_end;
        (out, k < 1.0 || ka < 1.0 || k_end < 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn published(frame: LimitsFrame) -> Published {
        Published {
            frame: Some(Ok(frame)),
            point: [0.0, 0.0, 0.1],
            max_linear: 0.2,
            max_angular: 0.5,
            max_linear_accel: 1.0,
            max_angular_accel: 0.0,
            max_validity_ns: 100_000_000,
        }
    }

    fn applied(p: &Published, flange: bool) -> DriverLimits {
        match Standing::judge(p, flange) {
            Standing::Applied(d) => d,
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_turn_about_the_flange_is_bounded_by_the_lever_arm_speed_it_gives_the_point() {
        let d = applied(&published(LimitsFrame::Flange), true);
        // ω = 0.4 rad/s about x is within 0.5 rad/s; with the point 0.1 m along z,
        // ω × p = (0, −0.04, 0), so with v = (0, −0.2, 0) the point moves at 0.24 m/s.
        let s = Screw::new(0.0, -0.2, 0.0, 0.4, 0.0, 0.0);
        let (out, hit) = d.apply(&s, &s, 1.0, |x| *x);
        assert!(hit);
        // The closed form: k = 0.99 · 0.2 / 0.24 on the whole screw.
        let k = 0.99 * 0.2 / 0.24;
        assert!((out - s * k).norm() < 1e-15, "{out:?}");
        // Bounding the origin instead (point 0), only the margin bites: ‖v‖ = 0.2 > 0.198.
        let d0 = applied(
            &Published {
                point: [0.0; 3],
                ..published(LimitsFrame::Camera)
            },
            false,
        );
        assert!((d0.speed_scale(&s) - 0.99).abs() < 1e-15);
    }

    #[test]
    fn the_change_is_limited_at_the_point_and_the_result_never_exceeds_the_speeds() {
        let d = applied(&published(LimitsFrame::Flange), true);
        // From rest towards a pure turn: the point's acceleration is ‖Δω × p‖/dt.
        let target = Screw::new(0.0, 0.0, 0.0, 0.3, 0.0, 0.0);
        let (out, hit) = d.apply(&target, &Screw::zeros(), 0.001, |x| *x);
        assert!(hit);
        // ‖Δω × p‖ = 0.1·Δω ≤ 0.99 · 1 m/s² · 1 ms ⇒ Δω = 0.0099 rad/s.
        assert!((out[3] - 0.0099).abs() < 1e-15, "{out:?}");
        // A previous screw above the speed bounds (limits that came mid-motion) is brought
        // within them at once.
        let fast = Screw::new(0.5, 0.0, 0.0, 0.0, 0.0, 0.0);
        let (out, _) = d.apply(&fast, &fast, 0.001, |x| *x);
        assert!((out[0] - 0.198).abs() < 1e-15, "{out:?}");
    }

    #[test]
    fn limits_for_another_frame_or_bad_numbers_are_not_applied() {
        assert_eq!(
            Standing::judge(&published(LimitsFrame::Flange), false),
            Standing::OtherFrame
        );
        assert_eq!(
            Standing::judge(&published(LimitsFrame::Camera), true),
            Standing::OtherFrame
        );
        let none = Published {
            frame: None,
            ..published(LimitsFrame::Camera)
        };
        assert_eq!(Standing::judge(&none, false), Standing::NonePublished);
        for bad in [
            Published {
                max_linear: f64::NAN,
                ..published(LimitsFrame::Camera)
            },
            Published {
                max_angular: 0.0,
                ..published(LimitsFrame::Camera)
            },
            Published {
                max_linear_accel: -1.0,
                ..published(LimitsFrame::Camera)
            },
            Published {
                point: [f64::INFINITY, 0.0, 0.0],
                ..published(LimitsFrame::Camera)
            },
            Published {
                max_validity_ns: 0,
                ..published(LimitsFrame::Camera)
            },
            Published {
                frame: Some(Err(9)),
                ..published(LimitsFrame::Camera)
            },
        ] {
            assert_eq!(Standing::judge(&bad, false), Standing::Invalid, "{bad:?}");
        }
    }
}
