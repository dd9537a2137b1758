//! Validation of the sections the law reads: the camera Â, the target (its desired image
//! in general position, d̂*, n*, the virtual plane's points), and the law (gain schedule,
//! visibility D, estimator tuning).

use super::checker::{Checker, GAIN_WHY, MAX_GAIN};
use super::*;
use crate::core::control_law::Interaction;
use crate::core::gain::Gain;
use crate::core::homography::HomographyOptions;
use crate::core::step::Law;
use crate::core::visibility_gain::Visibility;
use crate::core::{Intrinsics, PointSet, MAX_POINTS};
use nalgebra::Vector3;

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

pub(super) fn camera(c: &Checker, cam: &CameraSection) -> Result<Intrinsics, ConfigError> {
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
pub(super) struct Target {
    pub(super) desired_px: PointSet,
    pub(super) plane_points: Option<[usize; 3]>,
    pub(super) d_star: f64,
    pub(super) normal_star_prior: Option<Vector3<f64>>,
}

pub(super) fn target(c: &Checker, t: &TargetSection, cam: &CameraSection) -> Result<Target, ConfigError> {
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
pub(super) struct LawParts {
    pub(super) gain: Gain,
    pub(super) visibility: Option<Visibility>,
    pub(super) converged_tolerance: f64,
    pub(super) homography: HomographyOptions,
    pub(super) min_parallax_px: f64,
    pub(super) law: Law,
}

pub(super) fn law(c: &Checker, l: &LawSection, cam: &CameraSection) -> Result<LawParts, ConfigError> {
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
            lag_s,
        } => {
            let why = "the deceleration the camera brakes at: at most safety's bound on any arm";
            let at_goal = c.up_to("law.gain.at_goal", at_goal, MAX_GAIN, "1/s", GAIN_WHY)?;
            if !(lag_s >= 0.0 && lag_s * at_goal < 1.0) {
                let why = "the braking curve meets the line at_goal·x only if lag_s·at_goal < 1";
                return Err(c.fail(
                    "law.gain.lag_s",
                    lag_s,
                    &format!("must be in [0, {}) s ({why})", 1.0 / at_goal),
                ));
            }
            Gain::Braking {
                at_goal,
                decel_linear: c.up_to("law.gain.decel_linear", decel_linear, 100.0, "m/s²", why)?,
                decel_angular: c.up_to("law.gain.decel_angular", decel_angular, 200.0, "rad/s²", why)?,
                lag_s,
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
