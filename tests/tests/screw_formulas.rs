//! The screw from the homography: which reference-point image m enters e (eq. 19) and
//! ρ₁, ρ₂ (eqs. 8–9). servod takes m = H m* (normalized), the
//! fitted homography's image of the desired reference point; ViSP's computeDisplacement
//! path takes the measured point, with ρ₁ = r/(nᵀm) and ρ₂ = ρ₁ n*ᵀm*. The same frames and
//! the same decomposition feed both; the truth is eq. 23 at each scene's true pose.

use nalgebra::{Vector2, Vector6};
use rand::rngs::StdRng;
use rand::SeedableRng;
use servod::core::control_law::two_and_a_half_d;
use servod::core::task_function::task_state;
use servod::core::Controller;
use servod_truth::baselines::{median, noisy};
use servod_truth::{config, config_file, constant, random_scene, ring_scene, Scene};

const LAMBDA: f64 = 0.5;
const SCENES: u64 = 2000;

fn relative(v: &Vector6<f64>, truth: &Vector6<f64>) -> f64 {
    (v - truth).norm() / truth.norm()
}

/// Median screw errors (fitted m, measured m) over a family at `sigma` px, with or without
/// n* given.
fn study(make: fn(u64) -> Scene, sigma: f64, prior: bool) -> (f64, f64) {
    let mut rng = StdRng::seed_from_u64(8);
    let (mut fitted, mut measured) = (vec![], vec![]);
    for seed in 0..SCENES {
        let s = make(seed);
        let mut file = config_file(&s.desired_px, &s.intrinsics, s.d_star, constant(LAMBDA));
        if prior {
            file.target.normal_star = Some((s.n_star.x, s.n_star.y, s.n_star.z));
        }
        let mut ctl = Controller::new(config(&file).controller);
        let cur = noisy(&s, &mut rng, sigma);
        let Ok(out) = ctl.step(&cur) else {
            continue;
        };
        let truth = servod_truth::paper::eq23(&s, s.d_star, LAMBDA);
        let k = &s.intrinsics;
        let m_star = k.normalize(s.desired_px.xy[0]);
        let m_meas: Vector2<f64> = k.normalize(cur.xy[0]);
        let Ok(t) = task_state(&out.selected, m_meas, m_star) else {
            continue;
        };
        let measured_m = two_and_a_half_d(&t.e, t.m, t.rho1, s.d_star, LAMBDA, &Vector6::repeat(1.0));
        fitted.push(relative(&out.screw, &truth));
        measured.push(relative(&measured_m, &truth));
    }
    (median(fitted), median(measured))
}

type Family = (&'static str, fn(u64) -> Scene);

const FAMILIES: [Family; 3] = [
    ("ring of 10-25 % of d*, 8 points", |k| ring_scene(100_000 + k, 8)),
    ("ring of 10-25 % of d*, 16 points", |k| ring_scene(300_000 + k, 16)),
    ("spread quadrilateral, 8 points", |k| random_scene(200_000 + k, 8)),
];

/// Under Gaussian noise the two give the same screw error (within 1 % in every family):
/// the screw's noise comes from R and t/d*, not from the reference point's image. servod
/// keeps m = H m* (core/step.rs): the same noise, and consistent with the R, t/d*, n* the
/// screw is formed from.
#[test]
fn under_noise_the_fitted_and_the_measured_reference_point_give_the_same_screw_error() {
    for (name, make) in FAMILIES {
        for sigma in [0.5, 1.0] {
            for prior in [false, true] {
                let (f, m) = study(make, sigma, prior);
                eprintln!(
                    "{name} σ={sigma}, n* {}: median screw error with m = H m* {f:.5}, with the measured m {m:.5} (×{:.3})",
                    if prior { "given" } else { "not given" },
                    f / m
                );
                assert!(
                    (f / m - 1.0).abs() < 0.02,
                    "{name} σ={sigma} prior {prior}: {f} against {m}"
                );
            }
        }
    }
}
