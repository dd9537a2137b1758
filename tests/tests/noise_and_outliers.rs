//! Accuracy of the screw under pixel noise and gross outliers, against the exact screw of
//! each scene (eq. 23 at the true pose, from `servod_truth::paper`) and against a textbook
//! Hartley-normalized SVD DLT as the baseline (`servod_truth::baselines`; the study against
//! the maximum-likelihood fit is `estimation.rs`).

use nalgebra::{Matrix3, Vector2, Vector6};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use servod::core::homography::{estimate, HomographyOptions};
use servod::core::PointSet;
use servod_truth::baselines::{self, median, noisy, svd_dlt};
use servod_truth::{random_scene, Scene};

const LAMBDA: f64 = 0.5;

/// The 2½D screw that a given pixel homography G leads to (prior n* = truth, D = I).
fn screw_from_g(s: &Scene, g: &Matrix3<f64>, current_px: &PointSet) -> Vector6<f64> {
    baselines::screw_from_g(s, g, current_px, LAMBDA).expect("decomposable and admissible")
}

fn rel_err(v: &Vector6<f64>, truth: &Vector6<f64>) -> f64 {
    (v - truth).norm() / truth.norm()
}

#[test]
fn with_half_a_pixel_of_noise_the_screw_is_as_accurate_as_with_the_plain_dlt() {
    let mut rng = StdRng::seed_from_u64(11);
    let (mut base, mut lin, mut refined) = (vec![], vec![], vec![]);
    let linear_only = HomographyOptions {
        refine_iterations: 0,
        max_outliers: 0,
        ..Default::default()
    };
    let full = HomographyOptions {
        max_outliers: 0,
        ..Default::default()
    };
    for seed in 0..400 {
        let s = random_scene(1000 + seed, 8);
        // The truth: eq. 23 at the scene's true pose (the test support's own formulas).
        let truth = servod_truth::paper::eq23(&s, s.d_star, LAMBDA);
        let cur = noisy(&s, &mut rng, 0.5);
        base.push(rel_err(&screw_from_g(&s, &svd_dlt(&s.desired_px, &cur), &cur), &truth));
        lin.push(rel_err(
            &screw_from_g(&s, &estimate(&s.desired_px, &cur, &linear_only).unwrap().g, &cur),
            &truth,
        ));
        refined.push(rel_err(
            &screw_from_g(&s, &estimate(&s.desired_px, &cur, &full).unwrap().g, &cur),
            &truth,
        ));
    }
    let (b, l, r) = (median(base), median(lin), median(refined));
    eprintln!("median relative screw error: homogeneous DLT {b:.5}, servod linear {l:.5}, servod refined {r:.5}");
    // Measured here: DLT 0.01794, linear 0.01794, refined 0.01807 — the normalized DLT is
    // already within a percent of the maximum-likelihood fit for 8 well-spread points.
    assert!(l <= b * 1.02, "linear stage worse than the plain DLT: {l} vs {b}");
    assert!(r <= b * 1.02, "refined fit worse than the plain DLT: {r} vs {b}");
}

#[test]
fn two_gross_outliers_among_ten_points_stay_within_twice_the_clean_error() {
    let mut rng = StdRng::seed_from_u64(12);
    let (mut clean, mut dirty) = (vec![], vec![]);
    let opts = HomographyOptions::default();
    for seed in 0..300 {
        let s = random_scene(5000 + seed, 10);
        // The truth: eq. 23 at the scene's true pose (the test support's own formulas).
        let truth = servod_truth::paper::eq23(&s, s.d_star, LAMBDA);
        let cur = noisy(&s, &mut rng, 0.5);
        clean.push(rel_err(
            &screw_from_g(&s, &estimate(&s.desired_px, &cur, &opts).unwrap().g, &cur),
            &truth,
        ));
        let mut bad = cur;
        // Two distinct points other than the reference point, pushed 30–60 px away.
        let a = rng.random_range(1..10);
        let b = (a + rng.random_range(1..9)) % 10;
        let b = if b == 0 { 1 + (a % 9) } else { b };
        for i in [a, b] {
            let ang: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let mag = rng.random_range(30.0..60.0);
            bad.xy[i] += Vector2::new(ang.cos(), ang.sin()) * mag;
        }
        let fit = estimate(&s.desired_px, &bad, &opts).unwrap();
        dirty.push(rel_err(&screw_from_g(&s, &fit.g, &bad), &truth));
    }
    let (c, d) = (median(clean), median(dirty));
    eprintln!(
        "median relative screw error: clean {c:.5}, with 2 outliers {d:.5} (ratio {:.2})",
        d / c
    );
    assert!(d <= 2.0 * c, "outliers: {d} vs clean {c}");
}

/// Mean distance, px, between G p* and the noise-free current points.
fn transfer_error(s: &Scene, g: &Matrix3<f64>) -> f64 {
    let n = s.current_px.len;
    (0..n)
        .map(|i| {
            let q = g * s.desired_px.homogeneous(i);
            (q.xy() / q.z - s.current_px.xy[i]).norm()
        })
        .sum::<f64>()
        / n as f64
}

#[test]
fn with_half_a_pixel_of_noise_refinement_brings_the_homography_closer_to_the_truth() {
    let mut rng = StdRng::seed_from_u64(13);
    let (mut base, mut refined) = (vec![], vec![]);
    let full = HomographyOptions {
        max_outliers: 0,
        ..Default::default()
    };
    for seed in 0..400 {
        let s = random_scene(9000 + seed, 8);
        let cur = noisy(&s, &mut rng, 0.5);
        base.push(transfer_error(&s, &svd_dlt(&s.desired_px, &cur)));
        refined.push(transfer_error(&s, &estimate(&s.desired_px, &cur, &full).unwrap().g));
    }
    let (b, r) = (median(base), median(refined));
    eprintln!("median transfer error to the noise-free points: homogeneous DLT {b:.4} px, servod refined {r:.4} px");
    assert!(r < b);
}
