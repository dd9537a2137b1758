//! The model behind `servod analyze` (eq. 32, ė = −λ Q(e) e) against the control core:
//! the screw the controller computes from pixels, applied to the true interaction matrix
//! of eq. (21), must give the task-function rate that Q predicts. The true e and L come from
//! the test support's own formulas (`servod_truth::paper`, checked against finite
//! differences of a true motion), never from servod's.

use nalgebra::{Matrix3, Vector3, Vector6};
use servod::offline::analysis::q_matrix;
use servod_tests::first_frame;
use servod_truth::{config, config_file, constant, paper, random_scene, Scene};

/// The true e (eq. 19) and ė = L v for the screw v, with L of eq. (21) at the true state.
fn true_rate(s: &Scene, v: &Vector6<f64>) -> (Vector6<f64>, Vector6<f64>) {
    (paper::task(s, 0), paper::interaction(s, 0, s.d_star) * v)
}

fn screw(s: &Scene, d_hat: f64, lambda: f64) -> Vector6<f64> {
    let mut file = config_file(&s.desired_px, &s.intrinsics, d_hat, constant(lambda));
    file.target.normal_star = Some((s.n_star.x, s.n_star.y, s.n_star.z));
    first_frame(&config(&file), &s.current_px).0.screw
}

#[test]
fn the_closed_loop_rate_is_minus_lambda_q_e_for_the_implemented_law() {
    let lambda = 0.4;
    for seed in 0..300 {
        let s = random_scene(seed, 8);
        // d̂* from a quarter to four times d*: ν = d̂*/d* since δA = I.
        let nu = 0.25 * 16f64.powf((seed % 7) as f64 / 6.0);
        let v = screw(&s, nu * s.d_star, lambda);
        let (e, e_dot) = true_rate(&s, &v);
        let tu = Vector3::new(e[3], e[4], e[5]);
        let q = q_matrix(&Matrix3::identity(), s.m(0), &tu.normalize(), tu.norm(), nu);
        let predicted = -lambda * q * e;
        let err = (e_dot - predicted).norm() / predicted.norm();
        assert!(err < 1e-8, "seed {seed}: ė = {e_dot:?}, −λQe = {predicted:?} ({err:e})");
    }
}

/// Eq. (31), first block, under intrinsics errors: the image part of ê is δA₁₁ (m − m*).
/// The other blocks of the paper's model (θ̂ = θ, û ∥ δA u, ρ̂₂ = ρ₂: eqs. 28–29) assume that
/// Ĥ∞ = δA R δA⁻¹ is extracted from Ĥ; a decomposition of Ĥ as if it were Euclidean (ours,
/// like Faugeras–Lustman or Zhang's) does not do that. For the errors below, θ̂ − θ reached
/// 0.12 rad and |log ρ̂₂ − log ρ₂| 0.09 over ten scenes: the bounds of `servod analyze` hold
/// for the paper's model of the estimator, and servo-sim measures the real one.
#[test]
fn the_image_part_of_the_task_function_is_delta_a11_times_the_true_one() {
    for seed in 0..100 {
        let s = random_scene(seed, 8);
        let mut est = s.intrinsics;
        est.fx *= 1.1;
        est.fy *= 0.95;
        est.skew += 3.0;
        est.cx += 15.0;
        est.cy -= 8.0;
        let da = servod::offline::analysis::delta_a(&est, &s.intrinsics);
        let (_, pipe) = first_frame(
            &config(&config_file(&s.desired_px, &est, s.d_star, constant(0.4))),
            &s.current_px,
        );
        let got = pipe.last_output().expect("a valid frame gives an output").task.e;
        let (e, _) = true_rate(&s, &Vector6::zeros());
        let want = da.fixed_view::<2, 2>(0, 0) * nalgebra::Vector2::new(e[0], e[1]);
        let err = (want - nalgebra::Vector2::new(got[0], got[1])).norm();
        assert!(err < 1e-12, "seed {seed}: {err:e}");
    }
}
