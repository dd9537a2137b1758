//! Decomposition of the Euclidean homography H = R + t_{d*} n*ᵀ (paper eq. 6),
//! with the solution choice servod applies.
//!
//! Convention: a point with coordinates x* in the desired camera frame F* has coordinates
//! x = R x* + t in the current frame F; the plane π is n*ᵀ x* = d* (d* > 0); then the
//! normalized images satisfy m ∝ H m*, and n = R n* is π's normal in F.
//!
//! Method: the SVD construction (H's right singular vectors from the eigenvectors of HᵀH) of Ma, Soatto, Košecká and Sastry, *An Invitation to 3-D
//! Vision*, §5.3.3 (equivalent to Faugeras–Lustman): with H scaled so that σ₂ = 1 and
//! det H > 0, and v₁, v₂, v₃ the right singular vectors,
//! u₁,₂ = (√(1−σ₃²) v₁ ± √(σ₁²−1) v₃) / √(σ₁²−σ₃²), R = [Hv₂, Hu, Hv₂×Hu][v₂, u, v₂×u]ᵀ,
//! n* = v₂ × u, t_{d*} = (H − R) n*, and the two sign-flipped twins (R, −n*, −t_{d*}).
//! H ≈ I up to a rotation (σ₁ ≈ σ₃, no translation) is handled explicitly: R = H, t = 0,
//! n* unobservable.

use nalgebra::{Matrix3, Vector3, SVD};

use super::eigen3::symmetric_eigen;
use super::points::selects;
use super::points::PointSet;

/// One candidate (R, t_{d*}, n*) of eq. (6).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Solution {
    /// Rotation with x = R x* + t.
    pub r: Matrix3<f64>,
    /// t / d*, in the current frame.
    pub t_over_d: Vector3<f64>,
    /// Unit normal of π in the desired frame.
    pub n_star: Vector3<f64>,
}

/// H normalized (σ₂ = 1, det > 0) and every candidate decomposition.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidates {
    /// The normalized Euclidean homography.
    pub h: Matrix3<f64>,
    /// Candidate solutions; the first `count` are meaningful.
    pub solutions: [Solution; 4],
    /// 4 in general, 1 when H is a pure rotation (then `n_star` is meaningless).
    pub count: usize,
    /// Singular values of the normalized H (σ₁ ≥ 1 ≥ σ₃).
    pub sigma: Vector3<f64>,
}

impl Candidates {
    /// Whether H was taken for a pure rotation (no measurable translation, n* unobservable).
    pub fn is_pure_rotation(&self) -> bool {
        self.count == 1
    }
}

/// Why H could not be decomposed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DecompositionError {
    /// H is singular, non-finite or its SVD failed.
    #[error("homography is singular or non-finite")]
    Singular,
    /// No candidate puts every point in front of both cameras.
    #[error("no decomposition puts every point in front of both cameras")]
    NoAdmissibleSolution,
}

/// Relative spread (σ₁ − σ₃) below which H counts as a pure rotation.
pub const PURE_ROTATION_SPREAD: f64 = 1e-9;

/// Normalizes H and lists every decomposition.
pub fn candidates(h: &Matrix3<f64>) -> Result<Candidates, DecompositionError> {
    if !h.iter().all(|v| v.is_finite()) {
        return Err(DecompositionError::Singular);
    }
    // HᵀH = V Σ² Vᵀ: the right singular vectors and squared singular values of H.
    let (lambda, v) = symmetric_eigen(&(h.transpose() * h)).ok_or(DecompositionError::Singular)?;
    if !(lambda[1] > 1e-300 && lambda[2] > 0.0) {
        return Err(DecompositionError::Singular);
    }
    let s = lambda.map(f64::sqrt);
    let s2 = s[1];
    let mut hn = h / s2;
    if hn.determinant() < 0.0 {
        hn = -hn;
    }
    let (s1, s3) = (s[0] / s2, s[2] / s2);
    let sigma = Vector3::new(s1, 1.0, s3);
    let zero = Solution {
        r: Matrix3::identity(),
        t_over_d: Vector3::zeros(),
        n_star: Vector3::z(),
    };
    let mut out = Candidates {
        h: hn,
        solutions: [zero; 4],
        count: 0,
        sigma,
    };

    if s1 - s3 < PURE_ROTATION_SPREAD {
        out.solutions[0] = Solution {
            r: nearest_rotation(&hn),
            ..zero
        };
        out.count = 1;
        return Ok(out);
    }
    let (v1, v2, v3) = (
        v.column(0).into_owned(),
        v.column(1).into_owned(),
        v.column(2).into_owned(),
    );
    let a = (1.0 - s3 * s3).max(0.0).sqrt();
    let b = (s1 * s1 - 1.0).max(0.0).sqrt();
    let c = (s1 * s1 - s3 * s3).sqrt();
    let hv2 = hn * v2;
    for (k, sign) in [1.0, -1.0].into_iter().enumerate() {
        let u = (v1 * a + v3 * (sign * b)) / c;
        let hu = hn * u;
        let basis = Matrix3::from_columns(&[v2, u, v2.cross(&u)]);
        let image = Matrix3::from_columns(&[hv2, hu, hv2.cross(&hu)]);
        let r = image * basis.transpose();
        let n = v2.cross(&u).normalize();
        let t = (hn - r) * n;
        out.solutions[2 * k] = Solution {
            r,
            t_over_d: t,
            n_star: n,
        };
        out.solutions[2 * k + 1] = Solution {
            r,
            t_over_d: -t,
            n_star: -n,
        };
    }
    out.count = 4;
    Ok(out)
}

/// The rotation closest to `m` in the Frobenius norm (U Vᵀ of its SVD, det forced to +1).
pub fn nearest_rotation(m: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = SVD::new(*m, true, true);
    match (svd.u, svd.v_t) {
        (Some(u), Some(v_t)) => {
            let mut r = u * v_t;
            if r.determinant() < 0.0 {
                let mut u2 = u;
                u2.column_mut(2).neg_mut();
                r = u2 * v_t;
            }
            r
        }
        _ => Matrix3::identity(),
    }
}

/// How the admissible solution was picked among several.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Choice {
    /// Only one candidate passed the visibility test (or H was a pure rotation).
    Unique,
    /// The configured prior n* decided.
    Prior,
    /// Closest to the previous step's n*.
    Continuity,
    /// Closest to the optical axis of the desired view (no prior, no history).
    OpticalAxis,
}

/// The selected decomposition.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Selected {
    /// The chosen (R, t/d*, n*).
    pub solution: Solution,
    /// r = d/d* = det H (eq. 7).
    pub r: f64,
    /// How many candidates passed the visibility test.
    pub admissible: usize,
    /// What decided.
    pub choice: Choice,
    /// Whether H was a pure rotation, in which case n* came from the prior or history.
    pub pure_rotation: bool,
}

/// Least value of nᵀm accepted as "in front of the camera".
const MIN_COSINE: f64 = 1e-9;

/// Picks a solution: every point of `mask` in front of both views (n*ᵀm* > 0 and nᵀm > 0),
/// then the prior n*, then continuity with `previous` n*, then the desired view's optical
/// axis. `desired` and `current` are normalized coordinates.
pub fn select(
    cands: &Candidates,
    desired: &PointSet,
    current: &PointSet,
    mask: u64,
    prior: Option<Vector3<f64>>,
    previous: Option<Vector3<f64>>,
) -> Result<Selected, DecompositionError> {
    let r_det = cands.h.determinant();
    if cands.is_pure_rotation() {
        let n_star = prior.or(previous).unwrap_or_else(Vector3::z);
        let sol = Solution {
            n_star,
            ..cands.solutions[0]
        };
        return Ok(Selected {
            solution: sol,
            r: r_det,
            admissible: 1,
            choice: Choice::Unique,
            pure_rotation: true,
        });
    }
    let mut ok = [false; 4];
    let mut admissible = 0;
    for (k, s) in cands.solutions[..cands.count].iter().enumerate() {
        let n = s.r * s.n_star;
        let visible = (0..current.len.min(desired.len)).all(|i| {
            !(current.is_valid(i) && desired.is_valid(i) && selects(mask, i))
                || (s.n_star.dot(&desired.homogeneous(i)) > MIN_COSINE && n.dot(&current.homogeneous(i)) > MIN_COSINE)
        });
        ok[k] = visible;
        admissible += visible as usize;
    }
    if admissible == 0 {
        return Err(DecompositionError::NoAdmissibleSolution);
    }
    let (reference, choice) = match (admissible, prior, previous) {
        (1, _, _) => (Vector3::z(), Choice::Unique),
        (_, Some(p), _) => (p, Choice::Prior),
        (_, None, Some(p)) => (p, Choice::Continuity),
        _ => (Vector3::z(), Choice::OpticalAxis),
    };
    let mut best = (f64::NEG_INFINITY, 0);
    for (k, sol) in cands.solutions[..cands.count].iter().enumerate() {
        let score = sol.n_star.dot(&reference);
        if ok[k] && score > best.0 {
            best = (score, k);
        }
    }
    Ok(Selected {
        solution: cands.solutions[best.1],
        r: r_det,
        admissible,
        choice,
        pure_rotation: false,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// OpenCV's own test vector for decomposeHomographyMat (test_homography_decomp.cpp).
    #[test]
    #[allow(clippy::excessive_precision)] // the digits as published
    fn opencv_test_vector_is_among_the_solutions() {
        let k = Matrix3::new(640.0, 0.0, 320.0, 0.0, 640.0, 240.0, 0.0, 0.0, 1.0);
        let g = Matrix3::new(
            2.649157564634028,
            4.583875997496426,
            70.694447785121326,
            -1.072756858861583,
            3.533262150437228,
            1513.656999614321649,
            0.001303887589576,
            0.003042206876298,
            1.0,
        );
        let h = k.try_inverse().unwrap() * g * k;
        let c = candidates(&h).unwrap();
        let t_ref = Vector3::new(1.826751712278038, 1.264718492450820, 0.195080809998819);
        let n_ref = Vector3::new(0.244875830334816, 0.480857890778889, 0.841909446789566);
        // OpenCV's expected rotation, row by row (the test's _R).
        let r_ref = Matrix3::new(
            0.43307983549125,
            0.545749113549648,
            -0.717356090899523,
            -0.85630229674426,
            0.497582023798831,
            -0.138414255706431,
            0.281404038139784,
            0.67421809131173,
            0.682818960388909,
        );
        let best = c.solutions[..c.count]
            .iter()
            .map(|s| {
                (s.r - r_ref)
                    .norm()
                    .max((s.t_over_d - t_ref).norm())
                    .max((s.n_star - n_ref).norm())
            })
            .fold(f64::INFINITY, f64::min);
        eprintln!("OpenCV vector: max(|ΔR|, |Δt|, |Δn|) = {best:e}");
        assert!(best < 1e-6, "{best}");
    }

    #[test]
    fn a_rotation_alone_is_a_pure_rotation() {
        let r = nalgebra::Rotation3::from_scaled_axis(Vector3::new(0.1, -0.2, 0.3)).into_inner();
        let c = candidates(&(r * 2.5)).unwrap();
        assert!(c.is_pure_rotation());
        assert!((c.solutions[0].r - r).norm() < 1e-12);
    }

    #[test]
    fn non_finite_homography_is_singular() {
        let mut h = Matrix3::identity();
        h[(0, 1)] = f64::NAN;
        assert_eq!(candidates(&h).unwrap_err(), DecompositionError::Singular);
        assert_eq!(candidates(&Matrix3::zeros()).unwrap_err(), DecompositionError::Singular);
    }
}
