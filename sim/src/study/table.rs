//! The study: every law over the variants of a scenario, as CSV and a Markdown table.

use super::*;
use crate::scenario::Scenario;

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

/// Every run of the study as CSV: law, calibration, variant, outcome.
pub fn runs_csv(rows: &[StudyRow]) -> String {
    let mut w = csv::Writer::from_writer(Vec::new());
    let _ = w.write_record(["law", "calibration", "variant", "converged", "outcome"]);
    for r in rows {
        for (k, o) in r.outcomes.iter().enumerate() {
            let _ = w.write_record([
                r.law.label(),
                r.calibration.name().to_string(),
                k.to_string(),
                o.converged().to_string(),
                o.describe(),
            ]);
        }
    }
    csv_text(w)
}

/// The study as CSV.
pub fn csv(rows: &[StudyRow]) -> String {
    let mut w = csv::Writer::from_writer(Vec::new());
    let _ = w.write_record([
        "law",
        "calibration",
        "runs",
        "converged",
        "success_rate",
        "median_iterations",
        "left_image",
        "stalled",
        "stalled_d_near_zero",
        "other",
    ]);
    for r in rows {
        let _ = w.write_record([
            r.law.label(),
            r.calibration.name().to_string(),
            r.runs.to_string(),
            r.converged.to_string(),
            format!("{:.4}", r.success_rate()),
            r.median_iterations.map_or(String::new(), |n| n.to_string()),
            r.left_image.to_string(),
            r.stalled.0.to_string(),
            r.stalled.1.to_string(),
            r.other.to_string(),
        ]);
    }
    csv_text(w)
}

/// The text a CSV writer into memory holds (writing to memory cannot fail).
fn csv_text(w: csv::Writer<Vec<u8>>) -> String {
    String::from_utf8(w.into_inner().unwrap_or_default()).unwrap_or_default()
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
