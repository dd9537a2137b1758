//! One run of a law on a scenario, and how it ended.

use nalgebra::Vector6;
use servod::config::{SafetySection, ServicesSection};
use servod::cycle::status::StatusCode;

use super::*;
use crate::engine::ClosedLoop;
use crate::scenario::Scenario;
use crate::world::Imperfections;

/// When a run ends.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimOptions {
    /// Converged when every point is this close to its desired pixel (noise-free), px.
    pub converged_px: f64,
    /// Give up after this much simulated time, s.
    pub max_time_s: f64,
    /// A stall: the worst pixel error fell by less than 1 % over this long, s.
    pub stall_window_s: f64,
    /// servod's own stall check (`safety.stall_time_ms`) at its default; `false` turns it
    /// off, to show that it changes no run that would otherwise converge.
    pub servod_stall_check: bool,
}

impl Default for SimOptions {
    fn default() -> Self {
        SimOptions {
            converged_px: 0.5,
            max_time_s: 900.0,
            stall_window_s: 60.0,
            servod_stall_check: true,
        }
    }
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Outcome {
    /// Every point within tolerance, every point always in view.
    Converged {
        /// Frames (control iterations) until convergence.
        iterations: usize,
    },
    /// A point left the image (or went behind the camera): the run was stopped.
    LeftImage {
        /// Which point.
        point: usize,
        /// At which iteration.
        iteration: usize,
    },
    /// The error stopped decreasing.
    Stalled {
        /// Iteration at which the stall was declared.
        iteration: usize,
        /// Worst pixel error then.
        error_px: f64,
        /// The smallest f_u·f_v of D over the stall window (1 with D = I): near 0 means D
        /// has switched the law off.
        min_d: f64,
    },
    /// servod refused every frame for a second (degenerate geometry or estimation).
    ControllerFailed {
        /// At which iteration.
        iteration: usize,
        /// The status servod reported.
        status: StatusCode,
    },
    /// Still moving when the time ran out.
    TimedOut {
        /// Worst pixel error at the end.
        error_px: f64,
    },
}

impl Outcome {
    /// Whether the run succeeded.
    pub fn converged(&self) -> bool {
        matches!(self, Outcome::Converged { .. })
    }

    /// A short description for tables.
    pub fn describe(&self) -> String {
        match *self {
            Outcome::Converged { iterations } => format!("converged after {iterations} iterations"),
            Outcome::LeftImage { point, iteration } => format!("point {point} left the image at iteration {iteration}"),
            Outcome::Stalled {
                iteration,
                error_px,
                min_d,
            } => format!("stalled at iteration {iteration}, {error_px:.1} px off, min f_u·f_v = {min_d:.3}"),
            Outcome::ControllerFailed { iteration, status } => {
                format!("servod refused the frames from iteration {iteration} ({status:?})")
            }
            Outcome::TimedOut { error_px } => format!("timed out {error_px:.1} px off"),
        }
    }
}

/// One control iteration of a run, for plots.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Simulated time, s.
    pub t: f64,
    /// Task function e (eq. 19) as servod estimated it.
    pub e: [f64; 6],
    /// The screw sent to the robot.
    pub screw: [f64; 6],
    /// f_u, f_v, f_w of D.
    pub gains: [f64; 3],
    /// True (noise-free) pixel of every point.
    pub pixels: Vec<(f64, f64)>,
}

/// A whole run.
#[derive(Debug, Clone, PartialEq)]
pub struct SimRun {
    /// How it ended.
    pub outcome: Outcome,
    /// One sample per iteration.
    pub trace: Vec<Sample>,
}

/// Runs `law` on `scenario`: frames at the scenario's rate, one pipeline tick per frame.
pub fn run(scenario: &Scenario, law: &LawChoice, opts: &SimOptions, seed: u64) -> anyhow::Result<SimRun> {
    let mut file = scenario.servod_config_file(ServicesSection::under("sim"), law.law())?;
    // The simulated arm's limits, and no acceleration limit (the paper's runs have none).
    file.safety = SafetySection {
        stall_time_ms: file.safety.stall_time_ms,
        ..SafetySection::new(150.0, 200.0, 0.5, 1.0)
    };
    let mut cfg = file.validate()?;
    // The laws as the paper ran them: the 2D laws that drive points out of view, and the
    // 2½D runs whose ‖e‖ rises on the way, are what the study classifies, so servod's
    // divergence watchdog (which would stop them first) is off.
    cfg.safety.divergence = None;
    if !opts.servod_stall_check {
        cfg.safety.stall_time_ns = None;
    }
    let world = scenario.world();
    let desired = scenario.desired_pixels();
    let mut exact = scenario.true_camera(seed);
    exact.imperfections = Imperfections::NONE;
    let (w, h) = (scenario.camera.width as f64, scenario.camera.height as f64);
    let dt = 1.0 / scenario.frame_rate_hz;
    // One tick per frame, the robot executing each screw through its (wrong) hand-eye.
    let mut sim = ClosedLoop::new(
        &cfg,
        scenario.true_camera(seed),
        world.clone(),
        scenario.initial.pose(),
        dt,
        1,
    )
    .with_hand_eye_error(scenario.hand_eye_error.isometry());
    let max_iter = (opts.max_time_s / dt).ceil() as usize;
    let window = (opts.stall_window_s / dt).ceil() as usize;
    let mut trace: Vec<Sample> = Vec::new();
    let mut worst: Vec<f64> = Vec::new();
    let mut refused = 0usize;
    let mut last_gains = [1.0; 3];
    for k in 0..max_iter {
        // Where the points really are (noise-free): the paper stops as soon as one leaves.
        let mut pixels = Vec::with_capacity(world.len());
        for (i, p) in world.iter().enumerate() {
            match exact.project(&sim.pose, p) {
                Some((px, _)) if (0.0..=w).contains(&px.x) && (0.0..=h).contains(&px.y) => {
                    pixels.push((px.x, px.y));
                }
                _ => {
                    return Ok(SimRun {
                        outcome: Outcome::LeftImage { point: i, iteration: k },
                        trace,
                    })
                }
            }
        }
        let err = (0..world.len())
            .map(|i| (pixels[i].0 - desired.xy[i].x).hypot(pixels[i].1 - desired.xy[i].y))
            .fold(0.0, f64::max);
        worst.push(err);
        if err < opts.converged_px {
            // The final pose, where no step is computed any more: e and the screw are NaN
            // (the plots skip them; nothing is made up).
            trace.push(Sample {
                t: k as f64 * dt,
                e: [f64::NAN; 6],
                screw: [f64::NAN; 6],
                gains: last_gains,
                pixels,
            });
            return Ok(SimRun {
                outcome: Outcome::Converged { iterations: k },
                trace,
            });
        }
        let cmd = sim.tick().command;
        if matches!(cmd.status, StatusCode::InvalidFrame | StatusCode::Degenerate) {
            refused += 1;
            if refused as f64 * dt >= 1.0 {
                return Ok(SimRun {
                    outcome: Outcome::ControllerFailed {
                        iteration: k,
                        status: cmd.status,
                    },
                    trace,
                });
            }
        } else {
            refused = 0;
        }
        let (e, gains) = sim.pipeline.last_output().map_or(([f64::NAN; 6], [1.0; 3]), |o| {
            let mut e = [0.0; 6];
            e.copy_from_slice(o.task.e.as_slice());
            (e, [o.factors.f_u, o.factors.f_v, o.factors.f_w])
        });
        last_gains = gains;
        let mut screw = [0.0; 6];
        screw.copy_from_slice(cmd.screw.as_slice());
        trace.push(Sample {
            t: k as f64 * dt,
            e,
            screw,
            gains,
            pixels,
        });
        if k >= window && worst[k] > 0.99 * worst[k - window] {
            let min_d = trace[k - window..]
                .iter()
                .map(|s| s.gains[0] * s.gains[1])
                .fold(f64::INFINITY, f64::min);
            return Ok(SimRun {
                outcome: Outcome::Stalled {
                    iteration: k,
                    error_px: err,
                    min_d,
                },
                trace,
            });
        }
    }
    Ok(SimRun {
        outcome: Outcome::TimedOut {
            error_px: *worst.last().unwrap_or(&f64::NAN),
        },
        trace,
    })
}

/// The screw as a vector (for plotting helpers).
pub fn screw_of(s: &Sample) -> Vector6<f64> {
    Vector6::from_row_slice(&s.screw)
}
