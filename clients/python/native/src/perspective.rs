//! The perspective bias of a disc's centroid, and its correction. The image of a circle
//! through a plane's homography H is an ellipse, and the centroid of a filled ellipse is its
//! centre; that centre is not H of the circle's centre (perspective moves it by about
//! f (r/Z)² tan θ). Where four or more marks of a plane are seen, H is fitted to their
//! centroids and each is corrected by the offset between its ellipse's centre and H of its
//! centre. The offset is smooth in H, so the centroids' own bias in H leaves no visible
//! error.

use nalgebra::{Matrix2, Matrix3, SMatrix, SymmetricEigen, Vector2, Vector3};

/// The marks' image areas against those the target's geometry predicts through the fitted
/// homography (median over a plane): outside these ratios the target's file does not
/// describe the target seen, and its plane is left uncorrected.
pub const AREA_AGREES: (f64, f64) = (0.8, 1.25);

/// The homography H (plane to image, up to scale) that takes each `from` to its `to`: the
/// normalised direct linear transform (Hartley & Zisserman, Alg. 4.2) over four or more
/// correspondences; None when they do not fix it (fewer than four, three in a line).
pub fn homography(from: &[[f64; 2]], to: &[[f64; 2]]) -> Option<Matrix3<f64>> {
    if from.len() < 4 || from.len() != to.len() {
        return None;
    }
    let (t_from, t_to) = (normaliser(from)?, normaliser(to)?);
    // AᵀA of the DLT's 2n×9 system, whose least eigenvector is H in normalised coordinates.
    let mut ata = SMatrix::<f64, 9, 9>::zeros();
    for (p, q) in from.iter().zip(to) {
        let x = t_from * Vector3::new(p[0], p[1], 1.0);
        let y = t_to * Vector3::new(q[0], q[1], 1.0);
        let (u, v) = (y[0] / y[2], y[1] / y[2]);
        let rows = [
            [0.0, 0.0, 0.0, -x[0], -x[1], -x[2], v * x[0], v * x[1], v * x[2]],
            [x[0], x[1], x[2], 0.0, 0.0, 0.0, -u * x[0], -u * x[1], -u * x[2]],
        ];
        for r in rows {
            let r = SMatrix::<f64, 9, 1>::from_row_slice(&r);
            ata += r * r.transpose();
        }
    }
    let eig = SymmetricEigen::new(ata);
    let mut order: [usize; 9] = std::array::from_fn(|i| i);
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let largest = eig.eigenvalues[order[8]];
    let second = eig.eigenvalues[order[1]];
    if second.is_nan() || second <= 1e-12 * largest {
        return None; // a second null direction: the points do not fix H
    }
    let hn = eig.eigenvectors.column(order[0]);
    let hn = Matrix3::new(hn[0], hn[1], hn[2], hn[3], hn[4], hn[5], hn[6], hn[7], hn[8]);
    let h = t_to.try_inverse()? * hn * t_from;
    (h.iter().all(|v| v.is_finite()) && h.determinant().abs() > 0.0).then_some(h)
}

/// The similarity that moves points to their centroid and scales their mean distance to √2.
fn normaliser(pts: &[[f64; 2]]) -> Option<Matrix3<f64>> {
    let n = pts.len() as f64;
    let (cx, cy) = pts.iter().fold((0.0, 0.0), |(x, y), p| (x + p[0] / n, y + p[1] / n));
    let d = pts.iter().map(|p| (p[0] - cx).hypot(p[1] - cy)).sum::<f64>() / n;
    if !d.is_finite() || d <= 1e-12 {
        return None;
    }
    let s = std::f64::consts::SQRT_2 / d;
    Some(Matrix3::new(s, 0.0, -s * cx, 0.0, s, -s * cy, 0.0, 0.0, 1.0))
}

fn apply(h: &Matrix3<f64>, p: [f64; 2]) -> Vector2<f64> {
    let q = h * Vector3::new(p[0], p[1], 1.0);
    Vector2::new(q[0] / q[2], q[1] / q[2])
}

/// The centre of the ellipse that `h` (plane to pixels) makes of the circle of `centre` and
/// `radius`: the circle's conic C maps to H⁻ᵀ C H⁻¹, whose centre x solves C'₂ₓ₂ x = −c'.
/// None for a degenerate image.
pub fn ellipse_centre(h: &Matrix3<f64>, centre: [f64; 2], radius: f64) -> Option<Vector2<f64>> {
    let (cx, cy) = (centre[0], centre[1]);
    let c = Matrix3::new(
        1.0,
        0.0,
        -cx,
        0.0,
        1.0,
        -cy,
        -cx,
        -cy,
        cx * cx + cy * cy - radius * radius,
    );
    let h_inv = h.try_inverse()?;
    let image = h_inv.transpose() * c * h_inv;
    let a = Matrix2::new(image[(0, 0)], image[(0, 1)], image[(1, 0)], image[(1, 1)]);
    let x = a.try_inverse()? * -Vector2::new(image[(0, 2)], image[(1, 2)]);
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// The image area of a small disc through `h`: π r² |det J| of the homography's Jacobian at
/// the disc's centre.
pub fn image_area(h: &Matrix3<f64>, centre: [f64; 2], radius: f64) -> f64 {
    let q = h * Vector3::new(centre[0], centre[1], 1.0);
    let w = q[2];
    let j = Matrix2::from_fn(|r, c| (h[(r, c)] * w - q[r] * h[(2, c)]) / (w * w));
    std::f64::consts::PI * radius * radius * j.determinant().abs()
}

/// The marks of a target: each one's centre on its plane (x, y), the plane's height z (one
/// plane per distinct z) and radius, in the target's units.
pub struct Marks<'a> {
    pub centres: &'a [[f64; 3]],
    pub radii: &'a [f64],
}

/// Per mark, its centroid `pts[i]` less the image of its centre under its plane's
/// homography fitted to the seen centroids (written to `offsets`, zero for a mark whose
/// plane has fewer than four marks seen or whose marks' `areas` (pixels) disagree with the
/// target's geometry); and whether a plane was left uncorrected for that disagreement.
/// `seen` has bit i set for a mark seen (64 marks at most).
pub fn perspective_offsets(
    marks: &Marks,
    pts: &[[f64; 2]],
    seen: u64,
    areas: &[f64],
    offsets: &mut [[f64; 2]],
) -> bool {
    let n = marks
        .centres
        .len()
        .min(pts.len())
        .min(areas.len())
        .min(offsets.len())
        .min(64);
    offsets.iter_mut().for_each(|o| *o = [0.0, 0.0]);
    let mut disagrees = false;
    let mut planes: Vec<f64> = marks.centres[..n].iter().map(|c| c[2]).collect();
    planes.sort_by(f64::total_cmp);
    planes.dedup();
    for z in planes {
        let on: Vec<usize> = (0..n)
            .filter(|&i| marks.centres[i][2] == z && seen >> i & 1 == 1)
            .collect();
        if on.len() < 4 {
            continue;
        }
        let from: Vec<[f64; 2]> = on.iter().map(|&i| [marks.centres[i][0], marks.centres[i][1]]).collect();
        let to: Vec<[f64; 2]> = on.iter().map(|&i| pts[i]).collect();
        let Some(h) = homography(&from, &to) else {
            continue;
        };
        let mut ratios: Vec<f64> = on
            .iter()
            .zip(&from)
            .map(|(&i, &c)| areas[i] / image_area(&h, c, marks.radii[i]))
            .collect();
        ratios.sort_by(f64::total_cmp);
        let m = ratios.len();
        let median = if m % 2 == 1 {
            ratios[m / 2]
        } else {
            0.5 * (ratios[m / 2 - 1] + ratios[m / 2])
        };
        if !(AREA_AGREES.0..=AREA_AGREES.1).contains(&median) {
            disagrees = true;
            continue;
        }
        for (&i, &c) in on.iter().zip(&from) {
            if let Some(e) = ellipse_centre(&h, c, marks.radii[i]) {
                let d = e - apply(&h, c);
                offsets[i] = [d[0], d[1]];
            }
        }
    }
    disagrees
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A camera 0.4 m from a plane tilted by `tilt` about its x axis, focal 800 px: the
    /// plane's (x, y) metres to pixels.
    fn view(tilt: f64) -> Matrix3<f64> {
        let (c, s) = (tilt.cos(), tilt.sin());
        // K [r1 r2 t] with R a rotation about x, t along the optical axis.
        let k = Matrix3::new(800.0, 0.0, 320.0, 0.0, 800.0, 240.0, 0.0, 0.0, 1.0);
        k * Matrix3::new(1.0, 0.0, 0.01, 0.0, c, -0.02, 0.0, s, 0.4)
    }

    /// The area centroid of the image of a circle (its boundary's shoelace centroid, the
    /// boundary mapped by `h` at 20 000 points): an independent truth for the ellipse's centre.
    fn shoelace_centroid(h: &Matrix3<f64>, centre: [f64; 2], r: f64) -> Vector2<f64> {
        let n = 20_000;
        let pts: Vec<Vector2<f64>> = (0..n)
            .map(|k| {
                let a = k as f64 / n as f64 * std::f64::consts::TAU;
                apply(h, [centre[0] + r * a.cos(), centre[1] + r * a.sin()])
            })
            .collect();
        let (mut area, mut c) = (0.0, Vector2::zeros());
        for k in 0..n {
            let (p, q) = (pts[k], pts[(k + 1) % n]);
            let cross = p[0] * q[1] - q[0] * p[1];
            area += cross / 2.0;
            c += (p + q) * cross / 6.0;
        }
        c / area
    }

    #[test]
    fn the_dlt_recovers_a_homography_from_four_and_from_more_points() {
        let h = view(0.7);
        for pts in [
            vec![[-0.05, -0.05], [0.05, -0.05], [0.05, 0.05], [-0.05, 0.05]],
            vec![
                [-0.05, -0.05],
                [0.05, -0.05],
                [0.05, 0.05],
                [-0.05, 0.05],
                [0.01, 0.03],
                [-0.02, 0.0],
            ],
        ] {
            let img: Vec<[f64; 2]> = pts.iter().map(|&p| apply(&h, p).into()).collect();
            let fit = homography(&pts, &img).unwrap();
            for p in [[0.0, 0.0], [0.1, -0.07], [-0.03, 0.2]] {
                let e = (apply(&fit, p) - apply(&h, p)).norm();
                assert!(e < 1e-8, "{} points: {e} px at {p:?}", pts.len());
            }
        }
        let line = [[0.0, 0.0], [0.01, 0.0], [0.02, 0.0], [0.03, 0.0]];
        assert!(homography(&line, &line).is_none(), "points in a line do not fix H");
    }

    #[test]
    fn the_ellipse_centre_is_the_centroid_of_the_imaged_disc() {
        for tilt in [0.0, 0.5, 1.0] {
            let h = view(tilt);
            for centre in [[0.0, 0.0], [0.05, -0.04], [-0.06, 0.07]] {
                let e = ellipse_centre(&h, centre, 0.008).unwrap();
                let truth = shoelace_centroid(&h, centre, 0.008);
                assert!(
                    (e - truth).norm() < 1e-6,
                    "tilt {tilt}, {centre:?}: {} px",
                    (e - truth).norm()
                );
                // The bias itself: zero facing the camera, growing with the tilt.
                let bias = (e - apply(&h, centre)).norm();
                assert!(
                    if tilt == 0.0 && centre == [0.0, 0.0] {
                        bias < 1e-9
                    } else {
                        bias < 1.0
                    },
                    "{bias}"
                );
            }
        }
    }

    #[test]
    fn the_image_area_of_a_small_disc_is_its_areas_through_the_jacobian() {
        let h = view(0.6);
        let c = [0.02, 0.01];
        let truth = {
            // The shoelace area of the mapped boundary.
            let n = 20_000;
            let pts: Vec<Vector2<f64>> = (0..n)
                .map(|k| {
                    let a = k as f64 / n as f64 * std::f64::consts::TAU;
                    apply(&h, [c[0] + 0.002 * a.cos(), c[1] + 0.002 * a.sin()])
                })
                .collect();
            (0..n)
                .map(|k| pts[k][0] * pts[(k + 1) % n][1] - pts[(k + 1) % n][0] * pts[k][1])
                .sum::<f64>()
                / 2.0
        };
        assert!((image_area(&h, c, 0.002) / truth - 1.0).abs() < 1e-3);
    }

    #[test]
    fn offsets_correct_each_plane_with_four_marks_seen_and_leave_a_disagreeing_one() {
        let h = view(0.9);
        let centres = [
            [-0.05, -0.05, 0.0],
            [0.05, -0.05, 0.0],
            [0.05, 0.05, 0.0],
            [-0.05, 0.05, 0.0],
            [0.0, 0.0, 0.0],
        ];
        let radii = [0.008; 5];
        let marks = Marks {
            centres: &centres,
            radii: &radii,
        };
        // The true centroids (ellipse centres) and areas.
        let pts: Vec<[f64; 2]> = centres
            .iter()
            .map(|c| shoelace_centroid(&h, [c[0], c[1]], 0.008).into())
            .collect();
        let areas: Vec<f64> = centres.iter().map(|c| image_area(&h, [c[0], c[1]], 0.008)).collect();
        let mut offsets = [[0.0; 2]; 5];
        assert!(!perspective_offsets(&marks, &pts, 0b11111, &areas, &mut offsets));
        for i in 0..5 {
            let corrected = Vector2::new(pts[i][0] - offsets[i][0], pts[i][1] - offsets[i][1]);
            let truth = apply(&h, [centres[i][0], centres[i][1]]);
            assert!(
                (corrected - truth).norm() < 0.01,
                "mark {i}: {} px",
                (corrected - truth).norm()
            );
            assert!(offsets[i] != [0.0, 0.0]);
        }
        // Three seen: nothing fixes H.
        assert!(!perspective_offsets(&marks, &pts, 0b00111, &areas, &mut offsets));
        assert!(offsets.iter().all(|o| *o == [0.0, 0.0]));
        // Areas twice those the geometry predicts: the file is not this target.
        let twice: Vec<f64> = areas.iter().map(|a| 2.0 * a).collect();
        assert!(perspective_offsets(&marks, &pts, 0b11111, &twice, &mut offsets));
        assert!(offsets.iter().all(|o| *o == [0.0, 0.0]));
    }
}
