//! The `servod` command line: argument parsing and presentation over the library. The
//! binary, and any multi-call launcher that runs servod as one of its roles, calls [`main`].

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "servod",
    version,
    about = "2½D visual-servoing controller (Malis, Chaumette & Boudet 1999)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Replays recorded frames through the control pipeline and prints the commands.
    Replay {
        /// RON configuration.
        #[arg(long)]
        config: PathBuf,
        /// FRAMES.csv: seq,stamp_ns,u0,v0,... (with an optional received_ns after stamp_ns:
        /// when the frame reached servod; the frame is then used at that time)
        #[arg(long)]
        frames: PathBuf,
        /// ROBOT.csv: the camera poses the robot reported,
        /// seq,stamp_ns,px,py,pz,qx,qy,qz,qw,vx,vy,vz,wx,wy,wz (frame-age compensation
        /// uses them as it uses the robot-state service live)
        #[arg(long)]
        robot: Option<PathBuf>,
        /// COMMANDS.csv to write (stdout when absent).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Runs the real-time loop: frames in, velocity commands out, until SIGINT/SIGTERM.
    Run {
        /// RON configuration (re-read on SIGHUP).
        #[arg(long)]
        config: PathBuf,
        /// Print a status line every second.
        #[arg(long)]
        verbose: bool,
        /// Stop by itself after this many seconds.
        #[arg(long)]
        duration_s: Option<f64>,
        /// Write the loop's histograms to this HDR interval log (V2, tags wakeup, compute,
        /// frame_age, publish_to_send, period; ns).
        #[arg(long)]
        histogram_log: Option<PathBuf>,
    },
    /// Tells whether the configured Â and d̂* are safe by the paper's Section V: Theorem 1
    /// (34), Theorem 2 (35–39, eq. 51), Corollary 1 (40–49) and a numerical check of
    /// Q(e) + Q(e)ᵀ > 0 (eq. 32). Exit 1 when a condition that can be checked fails.
    Analyze {
        /// RON configuration.
        #[arg(long)]
        config: PathBuf,
        /// The true intrinsics, if known (default: the configured Â is exact).
        #[arg(long, value_name = "FX,FY,SKEW,CX,CY", value_delimiter = ',')]
        true_camera: Option<Vec<f64>>,
        /// The true d*, metres, if known.
        #[arg(long)]
        d_star_true: Option<f64>,
        /// Vision angle ψ in degrees (default: from Â and the image size).
        #[arg(long)]
        vision_angle: Option<f64>,
        /// States sampled by the numerical check.
        #[arg(long, default_value_t = 4000)]
        samples: usize,
    },
    /// Validates a configuration and prints it.
    CheckConfig {
        /// RON configuration.
        #[arg(long)]
        config: PathBuf,
    },
    /// The configuration as data for other programs: `get` prints a key (or the whole
    /// file) as JSON, `set` writes one from JSON if the result validates (the previous file
    /// kept as FILE.bak). Exit 2 on a bad file, key or value, with the reason.
    Config {
        #[command(subcommand)]
        action: ConfigAction,
    },
}

#[derive(Subcommand)]
enum ConfigAction {
    /// Prints the value of a dotted key (e.g. target.desired), or the whole file, as JSON.
    Get {
        /// RON configuration.
        #[arg(long)]
        config: PathBuf,
        /// Dotted key; the whole file when absent.
        key: Option<String>,
    },
    /// Sets a dotted key to a JSON value and rewrites the file (as servod writes it: every
    /// key, no comments), if the result validates.
    Set {
        /// RON configuration.
        #[arg(long)]
        config: PathBuf,
        /// Dotted key, e.g. camera.fx.
        key: String,
        /// JSON value, e.g. 812.5 or [[250, 170], [390, 170], [390, 310], [250, 310]].
        #[arg(allow_hyphen_values = true)]
        value: String,
    },
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Run {
            config,
            verbose,
            duration_s,
            histogram_log,
        } => {
            let duration = duration_s.map(std::time::Duration::from_secs_f64);
            crate::runtime::run(&crate::runtime::RunOptions {
                config_path: config,
                verbose,
                duration,
                histogram_log,
            })?;
        }
        Command::Analyze {
            config,
            true_camera,
            d_star_true,
            vision_angle,
            samples,
        } => {
            let cfg = crate::config::load(&config)?;
            let truth = match true_camera.as_deref() {
                Some(&[fx, fy, skew, cx, cy]) => crate::core::Intrinsics { fx, fy, skew, cx, cy },
                Some(_) => anyhow::bail!("--true-camera takes five numbers: fx,fy,skew,cx,cy"),
                None => cfg.controller.camera,
            };
            anyhow::ensure!(
                [truth.fx, truth.fy, truth.skew, truth.cx, truth.cy]
                    .iter()
                    .all(|v| v.is_finite())
                    && truth.fx != 0.0
                    && truth.fy != 0.0,
                "--true-camera: finite numbers with non-zero fx and fy expected"
            );
            if let Some(d) = d_star_true {
                anyhow::ensure!(d.is_finite() && d > 0.0, "--d-star-true must be a positive distance");
            }
            let gamma = match vision_angle {
                Some(deg) => {
                    anyhow::ensure!(deg > 0.0 && deg < 90.0, "--vision-angle must be in (0, 90) degrees");
                    deg.to_radians().tan()
                }
                None => crate::offline::analysis::vision_tangent(&cfg.controller.camera, cfg.image_size),
            };
            let report = analyze_report(&cfg, &truth, gamma, d_star_true, samples.max(1));
            print!("{}", report.text);
            if !report.safe {
                return Ok(ExitCode::from(1));
            }
        }
        Command::Config { action } => {
            use crate::config::data;
            let result = match action {
                ConfigAction::Get { config, key } => data::get(&config, key.as_deref()).map(|v| v.to_string()),
                ConfigAction::Set { config, key, value } => data::set(&config, &key, &value).map(|w| {
                    if !w.in_place {
                        eprintln!(
                            "servod: note: `{key}` was not written in {}: the file was written in full, \
                             without its comments (the previous one is {}.bak)",
                            config.display(),
                            config.display()
                        );
                    }
                    w.summary
                }),
            };
            match result {
                Ok(text) => println!("{text}"),
                Err(e) => {
                    eprintln!("servod: {e}");
                    return Ok(ExitCode::from(2));
                }
            }
        }
        Command::CheckConfig { config } => {
            let cfg = crate::config::load(&config)?;
            println!("{cfg}");
        }
        Command::Replay {
            config,
            frames,
            robot,
            out,
        } => {
            let cfg = crate::config::load(&config)?;
            let frames = crate::offline::replay::read_frames(&frames, cfg.controller.desired_px.len)?;
            let robot = match robot {
                Some(p) => crate::offline::replay::read_robot(&p)?,
                None => Vec::new(),
            };
            let commands = crate::offline::replay::run(&cfg, &frames, &robot);
            // Everything is computed before anything is written: a failure leaves no partial file.
            let mut buf = Vec::with_capacity(frames.len() * 160);
            crate::offline::replay::write_commands(&mut buf, &frames, &commands)?;
            match out {
                Some(p) => std::fs::write(&p, &buf).with_context(|| format!("writing {}", p.display()))?,
                None => std::io::stdout().lock().write_all(&buf)?,
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

struct AnalyzeReport {
    text: String,
    safe: bool,
}

/// The text of `servod analyze`, and whether every condition that could be checked holds.
fn analyze_report(
    cfg: &crate::config::Config,
    truth: &crate::core::Intrinsics,
    gamma: f64,
    d_star_true: Option<f64>,
    samples: usize,
) -> AnalyzeReport {
    use crate::offline::analysis as a;
    use std::fmt::Write as _;
    let mut t = String::new();
    let est = &cfg.controller.camera;
    let d_hat = cfg.controller.d_hat_star;
    let da = a::delta_a(est, truth);
    let exact = da == nalgebra::Matrix3::identity();
    let interval = |i: Option<(f64, f64)>| match i {
        Some((lo, hi)) => format!("{lo:.3} < ν < {hi:.3}"),
        None => "no admissible ν".to_string(),
    };
    let _ = writeln!(
        t,
        "vision angle ψ = {:.2}°, γ̄ = tan ψ = {gamma:.4}, g²(γ̄) = {:.4} (eq. 39)",
        gamma.atan().to_degrees(),
        a::g_squared(gamma)
    );
    if exact {
        let _ = writeln!(
            t,
            "intrinsics: taken as exact (δA = I); give --true-camera to analyse an error"
        );
    } else {
        let _ = writeln!(t, "δA = Â⁻¹A (eq. 25):");
        for r in 0..3 {
            let _ = writeln!(t, "  [{:9.5} {:9.5} {:9.5}]", da[(r, 0)], da[(r, 1)], da[(r, 2)]);
        }
    }
    // ν = (d̂*/d*)‖δA⁻ᵀn*‖ (eq. 33): n* from the configured prior, else the optical axis.
    let n_star = cfg
        .controller
        .normal_star_prior
        .unwrap_or(nalgebra::Vector3::z())
        .normalize();
    let n_factor = da.try_inverse().map_or(f64::NAN, |i| (i.transpose() * n_star).norm());
    let nu = d_star_true.map(|d| d_hat / d * n_factor);

    let t1 = a::Theorem1::new(est, truth, d_star_true.map(|d| d_hat / d));
    let _ = writeln!(
        t,
        "Theorem 1 (34), local stability: α̂u/αu = {:.3}, α̂v/αv = {:.3}{} — {}",
        t1.alpha_u_ratio,
        t1.alpha_v_ratio,
        t1.d_ratio.map_or(String::new(), |r| format!(", d̂*/d* = {r:.3}")),
        if t1.holds() { "holds" } else { "FAILS" }
    );
    let mut safe = t1.holds();
    if exact {
        let (lo, hi) = a::d_star_ratio_interval(gamma);
        let _ = writeln!(t, "Theorem 2 with exact intrinsics (eq. 51): {lo:.3} < d̂*/d* < {hi:.3}");
        let _ = writeln!(
            t,
            "d̂* = {d_hat} m is inside the bound for {:.3} m < d* < {:.3} m",
            d_hat / hi,
            d_hat / lo
        );
    }
    let t2 = a::theorem_2(&da, gamma);
    let _ = writeln!(
        t,
        "Theorem 2 (35–38), worst rotation axis (μ ≤ {:.3}): σ = {:.3}, σ1 = {:.3}, σ2 = {:.3}: {}",
        t2.mu_max,
        t2.sigma,
        t2.sigma1,
        t2.sigma2,
        interval(t2.interval)
    );
    let c1 = a::corollary_1(&da, gamma);
    let _ = writeln!(
        t,
        "Corollary 1 (40–49): σ = {:.3}, σ3 = {:.3}, k1 = {:.3}, k2 = {:.3} (printed form {:.3}), σ' = {:.3}: {}",
        c1.sigma,
        c1.sigma3,
        c1.k1,
        c1.k2,
        c1.k2_printed,
        c1.sigma_prime,
        interval(c1.interval)
    );
    let numeric = a::numeric_nu_interval(&da, gamma, samples);
    let _ = writeln!(
        t,
        "numerical check, Q(e) + Q(e)ᵀ > 0 (eq. 32) at {samples} sampled states: {}",
        interval(numeric)
    );
    if let (Some(d), Some(nu)) = (d_star_true, nu) {
        let inside = |i: Option<(f64, f64)>| i.is_some_and(|(lo, hi)| lo < nu && nu < hi);
        let proven = inside(t2.interval) || inside(c1.interval);
        let _ = writeln!(
            t,
            "with d* = {d} m: d̂*/d* = {:.3}, ν = {nu:.3} — {}{}",
            d_hat / d,
            if proven {
                "inside the bound"
            } else {
                "OUTSIDE the bound of Theorem 2 / Corollary 1"
            },
            if inside(numeric) {
                ""
            } else {
                "; Q + Qᵀ is not positive everywhere"
            }
        );
        safe &= proven;
    }
    let _ = writeln!(
        t,
        "not covered: hand-eye errors, and whether the target stays in the field of view (see servo-sim)"
    );
    AnalyzeReport { text: t, safe }
}

/// Runs the `servod` command line on `args` (the first one is the program name).
pub fn main<I, T>(args: I) -> ExitCode
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    crate::command_line::run("servod", args, run)
}
