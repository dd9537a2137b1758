//! Unit tests of homography.rs.

use super::*;
use nalgebra::Vector3;

fn apply(g: &Matrix3<f64>, p: &Vector2<f64>) -> Vector2<f64> {
    let q = g * Vector3::new(p.x, p.y, 1.0);
    Vector2::new(q.x / q.z, q.y / q.z)
}

fn scene() -> (Matrix3<f64>, PointSet, PointSet) {
    let g = Matrix3::new(1.1, 0.05, 12.0, -0.03, 0.95, -7.0, 2e-4, -1e-4, 1.0);
    let des = PointSet::from_slice(&[
        [250.0, 170.0],
        [390.0, 170.0],
        [390.0, 310.0],
        [250.0, 310.0],
        [320.0, 240.0],
        [300.0, 200.0],
        [350.0, 280.0],
    ]);
    let mut cur = des;
    for i in 0..des.len {
        cur.xy[i] = apply(&g, &des.xy[i]);
    }
    (g, des, cur)
}

#[test]
fn exact_correspondences_give_the_generating_homography() {
    let (g, des, cur) = scene();
    let fit = estimate(&des, &cur, &HomographyOptions::default()).unwrap();
    let err = (fit.g / fit.g[(2, 2)] - g).norm();
    assert!(err < 1e-9, "{err}");
    assert!(fit.rms_px < 1e-9);
}

#[test]
fn collinear_points_are_degenerate() {
    let des = PointSet::from_slice(&[[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [3.0, 3.0], [5.0, 5.0]]);
    let r = estimate(&des, &des, &HomographyOptions::default());
    assert_eq!(r.unwrap_err(), HomographyError::Degenerate);
}

#[test]
fn three_points_are_too_few() {
    let (_, des, mut cur) = scene();
    cur.valid = 0b0000111;
    assert_eq!(
        estimate(&des, &cur, &HomographyOptions::default()).unwrap_err(),
        HomographyError::TooFewPoints
    );
}

#[test]
fn one_gross_outlier_is_dropped() {
    let (g, des, mut cur) = scene();
    cur.xy[2].x += 45.0;
    let fit = estimate(&des, &cur, &HomographyOptions::default()).unwrap();
    assert_eq!(fit.inliers, 0b1111011);
    assert!((fit.g / fit.g[(2, 2)] - g).norm() < 1e-8);
}
