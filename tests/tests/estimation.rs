//! Estimation at the one-frame limit: servod's screw under pixel noise against two
//! baselines computed here — the textbook normalized SVD DLT and a maximum-likelihood fit
//! (Levenberg–Marquardt on the transfer error in the current image, to convergence) — over
//! random scene families, the truth being eq. 23 at each scene's true pose.

use nalgebra::{Matrix3, Vector6};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use servod::core::homography::{estimate, HomographyOptions};
use servod_truth::baselines::{ml_fit, noisy, svd_dlt};
use servod_truth::{random_scene, ring_scene, Scene};

fn screw_from_g(s: &Scene, g: &Matrix3<f64>, cur: &servod::core::PointSet) -> Option<Vector6<f64>> {
    servod_truth::baselines::screw_from_g(s, g, cur, LAMBDA)
}

const LAMBDA: f64 = 0.5;

/// One condition of the study: a scene family and a noise level.
struct Condition {
    name: &'static str,
    make: fn(u64) -> Scene,
    sigma: f64,
}

fn ring(seed: u64) -> Scene {
    ring_scene(100_000 + seed, 8)
}

fn ring16(seed: u64) -> Scene {
    ring_scene(300_000 + seed, 16)
}

fn spread(seed: u64) -> Scene {
    random_scene(200_000 + seed, 8)
}

/// Scenes per condition. Median ratios between estimators move by ±1.5 % from one
/// 500-scene sample to the next on the ring family; 4000 resolve them to about ±0.6 %.
const SCENES: u64 = 4000;

const CONDITIONS: [Condition; 6] = [
    Condition {
        name: "ring of 10-25 % of d*, 8 points",
        make: ring,
        sigma: 0.5,
    },
    Condition {
        name: "ring of 10-25 % of d*, 8 points",
        make: ring,
        sigma: 1.0,
    },
    Condition {
        name: "ring of 10-25 % of d*, 16 points",
        make: ring16,
        sigma: 0.5,
    },
    Condition {
        name: "ring of 10-25 % of d*, 16 points",
        make: ring16,
        sigma: 1.0,
    },
    Condition {
        name: "spread quadrilateral, 8 points",
        make: spread,
        sigma: 0.5,
    },
    Condition {
        name: "spread quadrilateral, 8 points",
        make: spread,
        sigma: 1.0,
    },
];

/// Per scene of a condition: the screws from the SVD DLT, the ML fit and servod's estimator
/// (default options, no outlier elimination), the truth, and the two transfer-error costs.
struct Row {
    dlt: Vector6<f64>,
    ml: Vector6<f64>,
    servod: Vector6<f64>,
    truth: Vector6<f64>,
    cost_ml: f64,
    cost_servod: f64,
}

fn rows(c: &Condition, n: u64) -> Vec<Row> {
    let opts = HomographyOptions {
        max_outliers: 0,
        ..Default::default()
    };
    let mut rng = StdRng::seed_from_u64(77);
    let mut out = Vec::new();
    for seed in 0..n {
        let s = (c.make)(seed);
        let cur = noisy(&s, &mut rng, c.sigma);
        let cost = |g: &Matrix3<f64>| -> f64 {
            (0..cur.len)
                .map(|i| {
                    let p = g * s.desired_px.homogeneous(i);
                    (cur.xy[i] - p.xy() / p.z).norm_squared()
                })
                .sum()
        };
        let (gd, gm) = (svd_dlt(&s.desired_px, &cur), ml_fit(&s.desired_px, &cur));
        let Ok(fit) = estimate(&s.desired_px, &cur, &opts) else {
            continue;
        };
        let (Some(dlt), Some(ml), Some(servod)) = (
            screw_from_g(&s, &gd, &cur),
            screw_from_g(&s, &gm, &cur),
            screw_from_g(&s, &fit.g, &cur),
        ) else {
            continue;
        };
        out.push(Row {
            dlt,
            ml,
            servod,
            truth: servod_truth::paper::eq23(&s, s.d_star, LAMBDA),
            cost_ml: cost(&gm),
            cost_servod: cost(&fit.g),
        });
    }
    assert!(
        out.len() as u64 >= n * 98 / 100,
        "{}: only {} of {n} scenes",
        c.name,
        out.len()
    );
    out
}

fn relative(v: &Vector6<f64>, truth: &Vector6<f64>) -> f64 {
    (v - truth).norm() / truth.norm()
}

/// servod's default refinement (two Gauss–Newton iterations from its linear estimate) ends
/// at the maximum-likelihood homography: a cost within 1e-6 of the converged LM fit's
/// and the same screw to 1e-4 of its norm or to a thousandth of the ML screw's own error,
/// in every scene. (In 4 of the 4000 1-px ring scenes the two costs agree to 1e-9 and the
/// screws still differ by 2e-5 to 1e-4: the cost is that flat along the plane's tilt.)
#[test]
fn servods_refined_homography_is_the_maximum_likelihood_fit() {
    for c in &CONDITIONS {
        let rows = rows(c, SCENES);
        let same = rows
            .iter()
            .filter(|r| {
                let gap = (r.servod - r.ml).norm();
                r.cost_servod <= r.cost_ml * (1.0 + 1e-6)
                    && (gap <= 1e-4 * r.ml.norm() || gap <= 1e-3 * (r.ml - r.truth).norm())
            })
            .count();
        let mut gaps: Vec<f64> = rows.iter().map(|r| (r.servod - r.ml).norm() / r.ml.norm()).collect();
        gaps.sort_by(|a, b| a.partial_cmp(b).unwrap());
        eprintln!(
            "{} σ={}: servod = ML in {same} of {} scenes; screw gap p50 {:.1e} p99 {:.1e} max {:.1e}",
            c.name,
            c.sigma,
            rows.len(),
            gaps[gaps.len() / 2],
            gaps[gaps.len() * 99 / 100],
            gaps[gaps.len() - 1]
        );
        assert_eq!(
            same,
            rows.len(),
            "{} σ={}: servod = ML in {same} of {}",
            c.name,
            c.sigma,
            rows.len()
        );
    }
}

/// Median relative screw error against eq. 23 at the true pose, per condition, with a paired
/// bootstrap 95 % interval of each ratio of medians: servod within 1 % of the ML fit, and
/// never worse than the SVD DLT — not beyond the sampling interval (its lower end ≤ 1) and
/// by at most 1 % at the point. On these families the ML fit and the DLT are equally good
/// screw estimators within ±0.6 %: over 500 scenes the ring family's ML/DLT ratio had
/// come out 1.0055 and 1.0166, over 4000 (these) it is 1.0027 and 0.9966, each interval
/// holding 1. Where the cost is flat (the plane's tilt, a small ring), the noise decides.
#[test]
fn the_screw_error_under_noise_against_the_truth_and_the_two_baselines() {
    for c in &CONDITIONS {
        let rows = rows(c, SCENES);
        let err =
            |f: fn(&Row) -> &Vector6<f64>| -> Vec<f64> { rows.iter().map(|r| relative(f(r), &r.truth)).collect() };
        let (d, m, o) = (err(|r| &r.dlt), err(|r| &r.ml), err(|r| &r.servod));
        let (o_m, o_m_lo, o_m_hi) = ratio_of_medians(&o, &m);
        let (o_d, o_d_lo, o_d_hi) = ratio_of_medians(&o, &d);
        let (m_d, m_d_lo, m_d_hi) = ratio_of_medians(&m, &d);
        eprintln!(
            "{} σ={}: median relative screw error DLT {:.5}, ML {:.5}, servod {:.5}; servod/ML {o_m:.4} ({o_m_lo:.4}–{o_m_hi:.4}), servod/DLT {o_d:.4} ({o_d_lo:.4}–{o_d_hi:.4}), ML/DLT {m_d:.4} ({m_d_lo:.4}–{m_d_hi:.4})",
            c.name,
            c.sigma,
            median(&d),
            median(&m),
            median(&o),
        );
        assert!((o_m - 1.0).abs() <= 0.01, "{} σ={}: servod/ML {o_m}", c.name, c.sigma);
        assert!(
            o_d <= 1.01 && o_d_lo <= 1.0,
            "{} σ={}: servod/DLT {o_d} ({o_d_lo}–{o_d_hi})",
            c.name,
            c.sigma
        );
    }
}

fn median(v: &[f64]) -> f64 {
    servod_truth::baselines::median(v.to_vec())
}

/// median(a) / median(b) over paired samples, and the 2.5 % and 97.5 % points of its
/// bootstrap distribution (400 resamples of the scenes).
fn ratio_of_medians(a: &[f64], b: &[f64]) -> (f64, f64, f64) {
    let mut rng = StdRng::seed_from_u64(1);
    let n = a.len();
    let (mut ra, mut rb) = (vec![0.0; n], vec![0.0; n]);
    let mut ratios: Vec<f64> = (0..400)
        .map(|_| {
            for k in 0..n {
                let i = rng.random_range(0..n);
                ra[k] = a[i];
                rb[k] = b[i];
            }
            median(&ra) / median(&rb)
        })
        .collect();
    ratios.sort_by(f64::total_cmp);
    (median(a) / median(b), ratios[10], ratios[389])
}
