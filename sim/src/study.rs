//! The paper's experiments (Sections VI and VII) replayed offline, and the
//! convergence-domain study over calibration errors. One run is the [`ClosedLoop`] at the
//! scenario's frame rate, one tick per frame, the robot executing each screw through its
//! hand-eye calibration; as in the paper, a run stops as soon as a point leaves the image.

use nalgebra::{Vector3, Vector6};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use servod::config::{GainSection, LawSection, SafetySection, Scheme, VisibilitySection};
use servod::cycle::status::StatusCode;

use crate::engine::ClosedLoop;
use crate::scenario::{CameraSpec, Offset, Scenario};
use crate::world::Imperfections;

/// One control law of the comparison.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LawChoice {
    /// 3D, 2D (two interaction matrices) or 2½D.
    pub scheme: Scheme,
    /// λ.
    pub gain: GainSection,
    /// D of eq. (52) on (2½D only): image bounds from the image size, servod's default shape
    /// m = 1, n = 2 (see the README for m = n = 1).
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

/// When a run ends.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimOptions {
    /// Converged when every point is this close to its desired pixel (noise-free), px.
    pub converged_px: f64,
    /// Give up after this much simulated time, s.
    pub max_time_s: f64,
    /// A stall: the worst pixel error fell by less than 1 % over this long, s.
    pub stall_window_s: f64,
    /// servod's own stall check (`safety.stall_time_ms`) at its default; `false` turns it
    /// off, to show that it changes no run that would otherwise converge.
    pub servod_stall_check: bool,
}

impl Default for SimOptions {
    fn default() -> Self {
        SimOptions {
            converged_px: 0.5,
            max_time_s: 900.0,
            stall_window_s: 60.0,
            servod_stall_check: true,
        }
    }
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Outcome {
    /// Every point within tolerance, every point always in view.
    Converged {
        /// Frames (control iterations) until convergence.
        iterations: usize,
    },
    /// A point left the image (or went behind the camera): the run was stopped.
    LeftImage {
        /// Which point.
        point: usize,
        /// At which iteration.
        iteration: usize,
    },
    /// The error stopped decreasing.
    Stalled {
        /// Iteration at which the stall was declared.
        iteration: usize,
        /// Worst pixel error then.
        error_px: f64,
        /// The smallest f_u·f_v of D over the stall window (1 with D = I): near 0 means D
        /// has switched the law off.
        min_d: f64,
    },
    /// servod refused every frame for a second (degenerate geometry or estimation).
    ControllerFailed {
        /// At which iteration.
        iteration: usize,
        /// The status servod reported.
        status: StatusCode,
    },
    /// Still moving when the time ran out.
    TimedOut {
        /// Worst pixel error at the end.
        error_px: f64,
    },
}

impl Outcome {
    /// Whether the run succeeded.
    pub fn converged(&self) -> bool {
        matches!(self, Outcome::Converged { .. })
    }

    /// A short description for tables.
    pub fn describe(&self) -> String {
        match *self {
            Outcome::Converged { iterations } => format!("converged after {iterations} iterations"),
            Outcome::LeftImage { point, iteration } => format!("point {point} left the image at iteration {iteration}"),
            Outcome::Stalled {
                iteration,
                error_px,
                min_d,
            } => format!("stalled at iteration {iteration}, {error_px:.1} px off, min f_u·f_v = {min_d:.3}"),
            Outcome::ControllerFailed { iteration, status } => {
                format!("servod refused the frames from iteration {iteration} ({status:?})")
            }
            Outcome::TimedOut { error_px } => format!("timed out {error_px:.1} px off"),
        }
    }
}

/// One control iteration of a run, for plots.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Simulated time, s.
    pub t: f64,
    /// Task function e (eq. 19) as servod estimated it.
    pub e: [f64; 6],
    /// The screw sent to the robot.
    pub screw: [f64; 6],
    /// f_u, f_v, f_w of D.
    pub gains: [f64; 3],
    /// True (noise-free) pixel of every point.
    pub pixels: Vec<(f64, f64)>,
}

/// A whole run.
#[derive(Debug, Clone, PartialEq)]
pub struct SimRun {
    /// How it ended.
    pub outcome: Outcome,
    /// One sample per iteration.
    pub trace: Vec<Sample>,
}

/// Runs `law` on `scenario`: frames at the scenario's rate, one pipeline tick per frame.
pub fn run(scenario: &Scenario, law: &LawChoice, opts: &SimOptions, seed: u64) -> anyhow::Result<SimRun> {
    let mut file = scenario.servod_config_file(("sim/frames", "sim/commands", "sim/status"), law.law())?;
    // The simulated arm's limits, and no acceleration limit (the paper's runs have none).
    file.safety = SafetySection {
        stall_time_ms: file.safety.stall_time_ms,
        ..SafetySection::new(150.0, 200.0, 0.5, 1.0)
    };
    let mut cfg = file.validate()?;
    if !opts.servod_stall_check {
        cfg.safety.stall_time_ns = None;
    }
    let world = scenario.world();
    let desired = scenario.desired_pixels();
    let mut exact = scenario.true_camera(seed);
    exact.imperfections = Imperfections::NONE;
    let (w, h) = (scenario.camera.width as f64, scenario.camera.height as f64);
    let dt = 1.0 / scenario.frame_rate_hz;
    // One tick per frame, the robot executing each screw through its (wrong) hand-eye.
    let mut sim = ClosedLoop::new(
        &cfg,
        scenario.true_camera(seed),
        world.clone(),
        scenario.initial.pose(),
        dt,
        1,
    )
    .with_hand_eye_error(scenario.hand_eye_error.isometry());
    let max_iter = (opts.max_time_s / dt).ceil() as usize;
    let window = (opts.stall_window_s / dt).ceil() as usize;
    let mut trace: Vec<Sample> = Vec::new();
    let mut worst: Vec<f64> = Vec::new();
    let mut refused = 0usize;
    let mut last_gains = [1.0; 3];
    for k in 0..max_iter {
        // Where the points really are (noise-free): the paper stops as soon as one leaves.
        let mut pixels = Vec::with_capacity(world.len());
        for (i, p) in world.iter().enumerate() {
            match exact.project(&sim.pose, p) {
                Some((px, _)) if (0.0..=w).contains(&px.x) && (0.0..=h).contains(&px.y) => {
                    pixels.push((px.x, px.y));
                }
                _ => {
                    return Ok(SimRun {
                        outcome: Outcome::LeftImage { point: i, iteration: k },
                        trace,
                    })
                }
            }
        }
        let err = (0..world.len())
            .map(|i| (pixels[i].0 - desired.xy[i].x).hypot(pixels[i].1 - desired.xy[i].y))
            .fold(0.0, f64::max);
        worst.push(err);
        if err < opts.converged_px {
            // The final pose, where no step is computed any more: e and the screw are NaN
            // (the plots skip them; nothing is made up).
            trace.push(Sample {
                t: k as f64 * dt,
                e: [f64::NAN; 6],
                screw: [f64::NAN; 6],
                gains: last_gains,
                pixels,
            });
            return Ok(SimRun {
                outcome: Outcome::Converged { iterations: k },
                trace,
            });
        }
        let cmd = sim.tick().command;
        if matches!(cmd.status, StatusCode::InvalidFrame | StatusCode::Degenerate) {
            refused += 1;
            if refused as f64 * dt >= 1.0 {
                return Ok(SimRun {
                    outcome: Outcome::ControllerFailed {
                        iteration: k,
                        status: cmd.status,
                    },
                    trace,
                });
            }
        } else {
            refused = 0;
        }
        let (e, gains) = sim.pipeline.last_output().map_or(([f64::NAN; 6], [1.0; 3]), |o| {
            let mut e = [0.0; 6];
            e.copy_from_slice(o.task.e.as_slice());
            (e, [o.factors.f_u, o.factors.f_v, o.factors.f_w])
        });
        last_gains = gains;
        let mut screw = [0.0; 6];
        screw.copy_from_slice(cmd.screw.as_slice());
        trace.push(Sample {
            t: k as f64 * dt,
            e,
            screw,
            gains,
            pixels,
        });
        if k >= window && worst[k] > 0.99 * worst[k - window] {
            let min_d = trace[k - window..]
                .iter()
                .map(|s| s.gains[0] * s.gains[1])
                .fold(f64::INFINITY, f64::min);
            return Ok(SimRun {
                outcome: Outcome::Stalled {
                    iteration: k,
                    error_px: err,
                    min_d,
                },
                trace,
            });
        }
    }
    Ok(SimRun {
        outcome: Outcome::TimedOut {
            error_px: *worst.last().unwrap_or(&f64::NAN),
        },
        trace,
    })
}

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

/// The success statistics of one law under one calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct StudyRow {
    /// The law.
    pub law: LawChoice,
    /// The calibration.
    pub calibration: Calibration,
    /// Runs.
    pub runs: usize,
    /// Converged runs.
    pub converged: usize,
    /// Median iterations of the converged runs.
    pub median_iterations: Option<usize>,
    /// Runs stopped because a point left the image.
    pub left_image: usize,
    /// Stalled runs, and how many of them with D near zero (f_u·f_v < 0.05).
    pub stalled: (usize, usize),
    /// Runs servod refused, or that timed out.
    pub other: usize,
    /// The first failure, described (which point left the image and when, or the stall).
    pub first_failure: Option<String>,
    /// Every run's outcome, by variant.
    pub outcomes: Vec<Outcome>,
}

impl StudyRow {
    /// Converged / runs.
    pub fn success_rate(&self) -> f64 {
        self.converged as f64 / self.runs.max(1) as f64
    }
}

/// Runs every law over `variants` perturbations of `base` for a calibration, on `jobs`
/// threads (one law per task).
pub fn study(
    base: &Scenario,
    calibration: Calibration,
    laws: &[LawChoice],
    variants: usize,
    opts: &SimOptions,
    jobs: usize,
) -> anyhow::Result<Vec<StudyRow>> {
    let scenarios: Vec<Scenario> = (0..variants).map(|k| variant(base, calibration, k)).collect();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let rows: std::sync::Mutex<Vec<Option<anyhow::Result<StudyRow>>>> =
        std::sync::Mutex::new((0..laws.len()).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..jobs.clamp(1, laws.len().max(1)) {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                if i >= laws.len() {
                    break;
                }
                let row = study_one(&scenarios, calibration, &laws[i], opts);
                rows.lock().expect("no worker panics while holding the lock")[i] = Some(row);
            });
        }
    });
    rows.into_inner()
        .expect("workers joined")
        .into_iter()
        .map(|r| r.expect("every law ran"))
        .collect()
}

fn study_one(
    scenarios: &[Scenario],
    calibration: Calibration,
    law: &LawChoice,
    opts: &SimOptions,
) -> anyhow::Result<StudyRow> {
    let mut row = StudyRow {
        law: *law,
        calibration,
        runs: 0,
        converged: 0,
        median_iterations: None,
        left_image: 0,
        stalled: (0, 0),
        other: 0,
        first_failure: None,
        outcomes: Vec::with_capacity(scenarios.len()),
    };
    let mut iterations = Vec::new();
    for (k, s) in scenarios.iter().enumerate() {
        let r = run(s, law, opts, k as u64)?;
        row.runs += 1;
        match r.outcome {
            Outcome::Converged { iterations: n } => {
                row.converged += 1;
                iterations.push(n);
            }
            Outcome::LeftImage { .. } => row.left_image += 1,
            Outcome::Stalled { min_d, .. } => {
                row.stalled.0 += 1;
                if min_d < 0.05 {
                    row.stalled.1 += 1;
                }
            }
            Outcome::ControllerFailed { .. } | Outcome::TimedOut { .. } => row.other += 1,
        }
        if !r.outcome.converged() && row.first_failure.is_none() {
            row.first_failure = Some(format!("variant {k}: {}", r.outcome.describe()));
        }
        row.outcomes.push(r.outcome);
    }
    iterations.sort_unstable();
    row.median_iterations = iterations.get(iterations.len() / 2).copied();
    Ok(row)
}

/// The scenario files shipped with servo-sim (`sim/scenarios/`), by name.
pub const BUILTIN_SCENARIOS: [(&str, &str); 4] = [
    ("table-i-exact", include_str!("../scenarios/table_i_exact.ron")),
    ("table-i-coarse", include_str!("../scenarios/table_i_coarse.ron")),
    ("table-i-bad", include_str!("../scenarios/table_i_bad.ron")),
    ("section-vii", include_str!("../scenarios/section_vii.ron")),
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

/// Every run of the study as CSV: law, calibration, variant, outcome.
pub fn runs_csv(rows: &[StudyRow]) -> String {
    let mut t = String::from("law,calibration,variant,converged,outcome\n");
    for r in rows {
        for (k, o) in r.outcomes.iter().enumerate() {
            t.push_str(&format!(
                "\"{}\",{},{k},{},\"{}\"\n",
                r.law.label(),
                r.calibration.name(),
                o.converged(),
                o.describe()
            ));
        }
    }
    t
}

/// The study as CSV.
pub fn csv(rows: &[StudyRow]) -> String {
    let mut t = String::from(
        "law,calibration,runs,converged,success_rate,median_iterations,left_image,stalled,stalled_d_near_zero,other\n",
    );
    for r in rows {
        t.push_str(&format!(
            "\"{}\",{},{},{},{:.4},{},{},{},{},{}\n",
            r.law.label(),
            r.calibration.name(),
            r.runs,
            r.converged,
            r.success_rate(),
            r.median_iterations.map_or(String::new(), |n| n.to_string()),
            r.left_image,
            r.stalled.0,
            r.stalled.1,
            r.other
        ));
    }
    t
}

/// The study as a Markdown table.
pub fn table(rows: &[StudyRow]) -> String {
    let mut t = String::from(
        "| law | calibration | runs | success | median iterations | left image | stalled (D≈0) | other | first failure |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        t.push_str(&format!(
            "| {} | {} | {} | {:.0} % | {} | {} | {} ({}) | {} | {} |\n",
            r.law.label(),
            r.calibration.name(),
            r.runs,
            100.0 * r.success_rate(),
            r.median_iterations.map_or("–".into(), |n| n.to_string()),
            r.left_image,
            r.stalled.0,
            r.stalled.1,
            r.other,
            r.first_failure.as_deref().unwrap_or("–")
        ));
    }
    t
}

/// The screw as a vector (for plotting helpers).
pub fn screw_of(s: &Sample) -> Vector6<f64> {
    Vector6::from_row_slice(&s.screw)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_law_gives_a_valid_configuration() {
        let s = Scenario::default_demo();
        for law in LawChoice::all() {
            let cfg = s.servod_config_file(("a", "b", "c"), law.law()).unwrap().validate();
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
