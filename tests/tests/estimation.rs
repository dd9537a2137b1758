//! Estimation at the one-frame limit: servod's screw under pixel noise against two
//! baselines computed here — the textbook normalized SVD DLT and a maximum-likelihood fit
//! (Levenberg–Marquardt on the transfer error in the current image, to convergence) — over
//! random scene families, the truth being eq. 23 at each scene's true pose.

use nalgebra::{Matrix3, Vector6};
use rand::rngs::StdRng;
use rand::SeedableRng;
use servod::core::homography::{estimate, HomographyOptions};
use servod_tests::baselines::{ml_fit, noisy, svd_dlt};
use servod_tests::{random_scene, ring_scene, Scene};

fn screw_from_g(s: &Scene, g: &Matrix3<f64>, cur: &servod::core::PointSet) -> Option<Vector6<f64>> {
    servod_tests::baselines::screw_from_g(s, g, cur, LAMBDA)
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

fn spread(seed: u64) -> Scene {
    random_scene(200_000 + seed, 8)
}

const CONDITIONS: [Condition; 4] = [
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
            truth: servod_tests::paper::eq23(&s, s.d_star, LAMBDA),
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
/// and the same screw to 1e-4 (a thousandth of the noise-induced error), in every scene.
#[test]
fn servods_refined_homography_is_the_maximum_likelihood_fit() {
    for c in &CONDITIONS {
        let rows = rows(c, 500);
        let same = rows
            .iter()
            .filter(|r| r.cost_servod <= r.cost_ml * (1.0 + 1e-6) && (r.servod - r.ml).norm() <= 1e-4 * r.ml.norm())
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

/// Median relative screw error against eq. 23 at the true pose, per condition: servod within
/// 1 % of the ML fit, and not more than 2 % worse than the SVD DLT. The ML fit is not the
/// best screw estimator everywhere: on the ring family it is 0.5-1.7 % worse than the DLT
/// (the transfer error is nearly flat along the directions that decide the plane's tilt;
/// DLT and ML costs differ by < 0.1 % where their screws differ by several per cent).
#[test]
fn the_screw_error_under_noise_against_the_truth_and_the_two_baselines() {
    for c in &CONDITIONS {
        let rows = rows(c, 500);
        let med = |f: &dyn Fn(&Row) -> f64| {
            let mut v: Vec<f64> = rows.iter().map(f).collect();
            v.sort_by(|a, b| a.partial_cmp(b).unwrap());
            v[v.len() / 2]
        };
        let d = med(&|r| relative(&r.dlt, &r.truth));
        let m = med(&|r| relative(&r.ml, &r.truth));
        let o = med(&|r| relative(&r.servod, &r.truth));
        eprintln!(
            "{} σ={}: median relative screw error DLT {d:.5}, ML {m:.5}, servod {o:.5}; servod/ML {:.4}, servod/DLT {:.4}, ML/DLT {:.4}",
            c.name,
            c.sigma,
            o / m,
            o / d,
            m / d
        );
        assert!(
            (o / m - 1.0).abs() <= 0.01,
            "{} σ={}: servod/ML {}",
            c.name,
            c.sigma,
            o / m
        );
        assert!(o <= 1.02 * d, "{} σ={}: servod/DLT {}", c.name, c.sigma, o / d);
    }
}
