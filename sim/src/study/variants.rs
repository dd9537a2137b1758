//! The calibration errors of Sections VI and VII as variants of a scenario, and the
//! scenarios servo-sim ships.

use nalgebra::Vector3;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::scenario::{CameraSpec, Offset, Scenario};

/// The calibrations of Sections VI and VII.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Calibration {
    /// Â = A, no hand-eye error.
    Exact,
    /// Section VI-1: the manufacturer's focal length and the image centre (the scenario's
    /// `servod_camera`), hand-eye within 1 cm and 5°.
    Coarse,
    /// Section VI-2: coarse plus 20 % on each intrinsic parameter, hand-eye 5 cm and 5° on
    /// each axis.
    Bad,
    /// Section VII: coarse intrinsics, hand-eye 20 cm and 20° on each axis.
    SectionVii,
}

impl Calibration {
    /// Every calibration.
    pub const ALL: [Calibration; 4] = [
        Calibration::Exact,
        Calibration::Coarse,
        Calibration::Bad,
        Calibration::SectionVii,
    ];

    /// Its name.
    pub fn name(&self) -> &'static str {
        match self {
            Calibration::Exact => "exact",
            Calibration::Coarse => "coarse",
            Calibration::Bad => "bad",
            Calibration::SectionVii => "section-vii",
        }
    }

    /// Parses [`Self::name`].
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|c| c.name() == s)
    }
}

/// The `k`-th perturbation of `base` for a calibration: the error *sizes* are the paper's,
/// their *directions* vary, and so does the reference point (among the plane points of a
/// non-planar target, among all points of a planar one). Per-axis errors go through all
/// sign patterns (hand-eye: 64, translation signs from k, rotation signs from k / 8;
/// intrinsics under `Bad`: 16, from 7k mod 16); "within" errors get random directions and
/// sizes. Variant 0 is the pattern with every sign positive and, for `Coarse`, `base` itself,
/// so that the shipped scenario files are the variants 0.
pub fn variant(base: &Scenario, calibration: Calibration, k: usize) -> Scenario {
    let mut s = base.clone();
    let mut rng = StdRng::seed_from_u64(0x5eed ^ (k as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15));
    let refs: Vec<usize> = match &base.plane_points {
        Some(p) => p.clone(),
        None => (0..base.target.len()).collect(),
    };
    let start = refs.iter().position(|&r| r == base.reference_point).unwrap_or(0);
    s.reference_point = refs[(start + k) % refs.len()];
    let sign = |bits: usize, i: usize| if bits >> i & 1 == 0 { 1.0 } else { -1.0 };
    let random_unit = |rng: &mut StdRng| loop {
        let v = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        if v.norm() > 0.1 && v.norm() <= 1.0 {
            return v.normalize();
        }
    };
    let per_axis = |metres: f64, degrees: f64| {
        let (a, b) = (k % 8, (k / 8) % 8);
        Offset {
            translation: (sign(a, 0) * metres, sign(a, 1) * metres, sign(a, 2) * metres),
            rotation_deg: (sign(b, 0) * degrees, sign(b, 1) * degrees, sign(b, 2) * degrees),
        }
    };
    match calibration {
        Calibration::Exact => {
            s.servod_camera = CameraSpec { ..base.camera };
            s.hand_eye_error = Offset::default();
        }
        Calibration::Coarse if k == 0 => {}
        Calibration::Coarse => {
            let t = random_unit(&mut rng) * rng.random_range(0.0..0.01);
            let r = random_unit(&mut rng) * rng.random_range(0.0..5.0);
            s.hand_eye_error = Offset {
                translation: (t.x, t.y, t.z),
                rotation_deg: (r.x, r.y, r.z),
            };
        }
        Calibration::Bad => {
            // 20 % on each intrinsic parameter, on top of the coarse Â of `base`.
            let bits = (7 * k) % 16;
            let f = |i: usize| 1.0 + 0.2 * sign(bits, i);
            let c = &mut s.servod_camera;
            c.fx *= f(0);
            c.fy *= f(1);
            c.cx *= f(2);
            c.cy *= f(3);
            s.hand_eye_error = per_axis(0.05, 5.0);
        }
        Calibration::SectionVii => {
            s.hand_eye_error = per_axis(0.2, 20.0);
        }
    }
    s
}

/// The scenario files shipped with servo-sim (`sim/scenarios/`), by name.
pub const BUILTIN_SCENARIOS: [(&str, &str); 4] = [
    ("table-i-exact", include_str!("../../scenarios/table_i_exact.ron")),
    ("table-i-coarse", include_str!("../../scenarios/table_i_coarse.ron")),
    ("table-i-bad", include_str!("../../scenarios/table_i_bad.ron")),
    ("section-vii", include_str!("../../scenarios/section_vii.ron")),
];

/// A built-in scenario by name, or a scenario file.
pub fn load_scenario(name_or_path: &str) -> anyhow::Result<Scenario> {
    match BUILTIN_SCENARIOS.iter().find(|(n, _)| *n == name_or_path) {
        Some((n, text)) => ron::from_str(text).map_err(|e| anyhow::anyhow!("built-in scenario {n}: {e}")),
        None => Scenario::load(std::path::Path::new(name_or_path)),
    }
}

/// The study servo-sim runs by default: Section VI's three calibrations on Table I, and
/// Section VII's hand-eye errors on its planar target.
pub const DEFAULT_PLAN: [(&str, Calibration); 4] = [
    ("table-i-coarse", Calibration::Exact),
    ("table-i-coarse", Calibration::Coarse),
    ("table-i-coarse", Calibration::Bad),
    ("section-vii", Calibration::SectionVii),
];
