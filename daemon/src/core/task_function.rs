//! Scaled Euclidean reconstruction and the 2½D task function
//! (paper eqs. 7–9, 14 and 19).

use nalgebra::{Vector2, Vector3, Vector6};

use super::decomposition::Selected;
use super::rotation::theta_u;

/// Everything the 2½D law needs from one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TaskState {
    /// e = (m_e − m_e*, θu), eq. (19).
    pub e: Vector6<f64>,
    /// Current normalized coordinates (x, y) of the reference point.
    pub m: Vector2<f64>,
    /// r = d/d* (eq. 7).
    pub r: f64,
    /// ρ₁ = Z/d* of the reference point (eq. 8).
    pub rho1: f64,
    /// ρ₂ = Z/Z* of the reference point (eq. 9).
    pub rho2: f64,
    /// n = R n*, the plane's unit normal in the current frame.
    pub normal: Vector3<f64>,
}

/// Why the task function cannot be formed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum TaskError {
    /// r, ρ₁ or ρ₂ is not positive and finite: the camera is not in front of π.
    #[error("reference point or camera not in front of the reference plane")]
    BehindPlane,
}

/// Builds e from the selected decomposition and the reference point's current image `m`
/// and desired image `m_star` (normalized coordinates).
pub fn task_state(sel: &Selected, m: Vector2<f64>, m_star: Vector2<f64>) -> Result<TaskState, TaskError> {
    let s = &sel.solution;
    let n = s.r * s.n_star;
    let r = sel.r;
    let rho1 = r / n.dot(&Vector3::new(m.x, m.y, 1.0)); // eq. (8)
    let rho2 = rho1 * s.n_star.dot(&Vector3::new(m_star.x, m_star.y, 1.0)); // eq. (9)
    if !(r > 0.0 && rho1 > 0.0 && rho2 > 0.0 && rho1.is_finite() && rho2.is_finite()) {
        return Err(TaskError::BehindPlane);
    }
    // θu of the rotation taking F to F*: Rᵀ in our x = R x* + t convention, so that
    // d(θu)/dt = L_ω ω with L_ω ≈ I near θ = 0 (eq. 10); see decomposition.rs.
    let tu = theta_u(&s.r.transpose());
    let e = Vector6::new(m.x - m_star.x, m.y - m_star.y, rho2.ln(), tu.x, tu.y, tu.z);
    Ok(TaskState {
        e,
        m,
        r,
        rho1,
        rho2,
        normal: n,
    })
}
