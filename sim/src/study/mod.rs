//! The paper's experiments (Sections VI and VII) replayed offline, and the
//! convergence-domain study over calibration errors. One run is the [`ClosedLoop`] at the
//! scenario's frame rate, one tick per frame, the robot executing each screw through its
//! hand-eye calibration; as in the paper, a run stops as soon as a point leaves the image.
//! Here: the laws compared; [`simulate`] one run, [`variants`] the calibration errors and
//! the shipped scenarios, [`table`] the study over variants and its CSV and Markdown.

use servod::config::{GainSection, LawSection, Scheme, VisibilitySection};

mod simulate;
mod table;
mod variants;

pub use simulate::*;
pub use table::*;
pub use variants::*;

/// One control law of the comparison.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LawChoice {
    /// 3D, 2D (two interaction matrices) or 2½D.
    pub scheme: Scheme,
    /// λ.
    pub gain: GainSection,
    /// D of eq. (52) on (2½D only): image bounds from the image size, servod's default shape
    /// m = 1, n = 2 (see docs/paper.md for m = n = 1).
    pub visibility: bool,
    /// With D: servod's reference-point switch when D holds the law near zero (an extension).
    pub switch_reference: bool,
}

/// The default constant λ: slow, as in the paper's first experiments.
pub const LAMBDA: f64 = 0.1;
/// The default adaptive λ: 0.1 far from the goal, 0.5 at it.
pub const ADAPTIVE: GainSection = GainSection::Adaptive {
    at_zero: 0.5,
    at_infinity: 0.1,
    slope_at_zero: 2.0,
};

impl LawChoice {
    /// A law with constant λ = [`LAMBDA`] and D = I.
    pub const fn new(scheme: Scheme) -> Self {
        LawChoice {
            scheme,
            gain: GainSection::Constant(LAMBDA),
            visibility: false,
            switch_reference: false,
        }
    }

    /// The laws servo-sim compares by default.
    pub fn all() -> Vec<LawChoice> {
        let two_half = LawChoice::new(Scheme::TwoAndAHalfD);
        vec![
            LawChoice::new(Scheme::PositionBased),
            LawChoice {
                gain: ADAPTIVE,
                ..LawChoice::new(Scheme::PositionBased)
            },
            LawChoice::new(Scheme::ImageBasedDesired),
            LawChoice {
                gain: ADAPTIVE,
                ..LawChoice::new(Scheme::ImageBasedDesired)
            },
            LawChoice::new(Scheme::ImageBasedCurrent),
            LawChoice {
                gain: ADAPTIVE,
                ..LawChoice::new(Scheme::ImageBasedCurrent)
            },
            two_half,
            LawChoice {
                gain: ADAPTIVE,
                ..two_half
            },
            LawChoice {
                visibility: true,
                ..two_half
            },
            LawChoice {
                gain: ADAPTIVE,
                visibility: true,
                ..two_half
            },
            LawChoice {
                visibility: true,
                switch_reference: true,
                ..two_half
            },
            LawChoice {
                gain: ADAPTIVE,
                visibility: true,
                switch_reference: true,
                ..two_half
            },
        ]
    }

    /// A short name for tables and file names.
    pub fn label(&self) -> String {
        let scheme = match self.scheme {
            Scheme::PositionBased => "3D",
            Scheme::ImageBasedDesired => "2D L(s*,Z*)",
            Scheme::ImageBasedCurrent => "2D L(s,Ẑ)",
            Scheme::TwoAndAHalfD => "2½D",
        };
        let gain = match self.gain {
            GainSection::Constant(_) => "λ const",
            GainSection::Adaptive { .. } => "λ adaptive",
            GainSection::Braking { .. } => "λ braking",
        };
        let d = match (self.visibility, self.switch_reference) {
            (false, _) => "",
            (true, false) => ", D",
            (true, true) => ", D + switch",
        };
        format!("{scheme}, {gain}{d}")
    }

    /// The label as a file-name stem.
    pub fn slug(&self) -> String {
        self.label()
            .replace("2½D", "2.5d")
            .replace("L(s*,Z*)", "desired")
            .replace("L(s,Ẑ)", "current")
            .replace("λ ", "")
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '.' {
                    c.to_ascii_lowercase()
                } else {
                    '-'
                }
            })
            .collect::<String>()
            .split('-')
            .filter(|s| !s.is_empty())
            .collect::<Vec<_>>()
            .join("-")
    }

    /// The `law` section of a servod configuration.
    pub fn law(&self) -> LawSection {
        let gain = self.gain;
        LawSection {
            scheme: self.scheme,
            visibility: self.visibility.then(|| VisibilitySection {
                switch_reference: self.switch_reference,
                ..VisibilitySection::default()
            }),
            converged_tolerance: 1e-9,
            ..LawSection::with_gain(gain)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::Scenario;

    #[test]
    fn every_law_gives_a_valid_configuration() {
        let s = Scenario::default_demo();
        for law in LawChoice::all() {
            let cfg = s
                .servod_config_file(servod::config::ServicesSection::under("a"), law.law())
                .unwrap()
                .validate();
            let cfg = cfg.unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(cfg.scheme, law.scheme);
            assert!(!law.slug().is_empty() && !law.slug().contains(' '), "{}", law.slug());
        }
    }

    #[test]
    fn the_per_axis_errors_have_the_papers_size_in_every_sign_pattern() {
        let base = Scenario::default_demo();
        let mut seen = std::collections::HashSet::new();
        for k in 0..64 {
            let v = variant(&base, Calibration::SectionVii, k);
            let o = v.hand_eye_error;
            for x in [o.translation.0, o.translation.1, o.translation.2] {
                assert_eq!(x.abs(), 0.2);
            }
            for x in [o.rotation_deg.0, o.rotation_deg.1, o.rotation_deg.2] {
                assert_eq!(x.abs(), 20.0);
            }
            seen.insert(format!("{o:?}"));
        }
        assert_eq!(seen.len(), 64);
        let mut patterns = std::collections::HashSet::new();
        for k in 0..16 {
            let b = variant(&base, Calibration::Bad, k).servod_camera;
            for (got, nominal) in [(b.fx, 800.0), (b.fy, 800.0), (b.cx, 320.0), (b.cy, 240.0)] {
                assert!(((got / nominal - 1.0).abs() - 0.2).abs() < 1e-12, "{got} vs {nominal}");
            }
            patterns.insert(format!("{b:?}"));
        }
        assert_eq!(patterns.len(), 16);
        assert_eq!(variant(&base, Calibration::Coarse, 0), base);
    }

    #[test]
    fn exact_calibration_and_no_motion_needed_converges_at_once() {
        let mut s = variant(&Scenario::default_demo(), Calibration::Exact, 0);
        s.initial = s.desired;
        s.noise_px = 0.0;
        let r = run(&s, &LawChoice::new(Scheme::TwoAndAHalfD), &SimOptions::default(), 0).unwrap();
        assert_eq!(r.outcome, Outcome::Converged { iterations: 0 });
    }
}
