//! The `servo-sim` command line: the paper's experiments offline, with servod's own control
//! core and no IPC. `run` plays one law on one scenario and writes the paper-style plots;
//! `study` runs every law over many calibration-error directions and prints the success
//! rates; `figures` writes the paper's figures.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use crate::study::{
    self, Calibration, LawChoice, SimOptions, SimRun, ADAPTIVE, BUILTIN_SCENARIOS, DEFAULT_PLAN, LAMBDA,
};
use crate::svg;
use anyhow::Context;
use clap::{Parser, Subcommand, ValueEnum};
use servod::config::Scheme;

#[derive(Parser)]
#[command(
    name = "servo-sim",
    version,
    about = "Offline visual-servoing experiments (paper Sections VI and VII)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, ValueEnum)]
enum LawName {
    /// 2½D visual servoing.
    #[value(name = "2.5d")]
    TwoAndAHalfD,
    /// 3D (position-based) servoing.
    #[value(name = "3d")]
    ThreeD,
    /// 2D servoing with L(s*, Z*).
    #[value(name = "2d-desired")]
    TwoDDesired,
    /// 2D servoing with L(s, Ẑ), Ẑ as 2½D estimates it.
    #[value(name = "2d-current")]
    TwoDCurrent,
}

#[derive(Clone, Copy, ValueEnum)]
enum CalibrationName {
    Exact,
    Coarse,
    Bad,
    #[value(name = "section-vii")]
    SectionVii,
}

impl From<CalibrationName> for Calibration {
    fn from(c: CalibrationName) -> Self {
        match c {
            CalibrationName::Exact => Calibration::Exact,
            CalibrationName::Coarse => Calibration::Coarse,
            CalibrationName::Bad => Calibration::Bad,
            CalibrationName::SectionVii => Calibration::SectionVii,
        }
    }
}

#[derive(Subcommand)]
enum Command {
    /// One run: outcome on stdout, plots (SVG) and the trace (CSV) in --out.
    Run {
        /// A built-in scenario (see `servo-sim scenarios`) or a scenario file.
        #[arg(long, default_value = "table-i-coarse")]
        scenario: String,
        /// The control law.
        #[arg(long, value_enum, default_value = "2.5d")]
        law: LawName,
        /// Adaptive λ instead of the constant λ = 0.1.
        #[arg(long)]
        adaptive: bool,
        /// D of Section VII (2½D only).
        #[arg(long)]
        visibility: bool,
        /// With --visibility: servod's reference switch when D holds the law near zero.
        #[arg(long, requires = "visibility")]
        switch_reference: bool,
        /// Pixel noise σ, px (overrides the scenario's).
        #[arg(long)]
        noise: Option<f64>,
        /// Seed of the noise.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output directory.
        #[arg(long, default_value = "servo-sim-out")]
        out: PathBuf,
    },
    /// The convergence-domain study: every law over many error directions.
    Study {
        /// Scenario and calibration pairs, as SCENARIO:CALIBRATION (default: Table I under
        /// exact, coarse and bad calibration, and section-vii under its hand-eye errors).
        #[arg(long = "case", value_name = "SCENARIO:CALIBRATION")]
        cases: Vec<String>,
        /// Perturbations per case and law (64 covers every sign pattern of the per-axis
        /// hand-eye errors).
        #[arg(long, default_value_t = 64)]
        variants: usize,
        /// Pixel noise σ, px (overrides the scenarios').
        #[arg(long)]
        noise: Option<f64>,
        /// Worker threads.
        #[arg(long, default_value_t = 2)]
        jobs: usize,
        /// Writes study.md, study.csv and runs.csv (every run's outcome) here.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// The paper's figures for the shipped scenarios (3D and 2D on Table I as Fig. 11, 2½D
    /// under coarse and bad calibration as Figs. 12-14, D in Section VII as Fig. 17).
    Figures {
        /// Output directory (one sub-directory per figure).
        #[arg(long, default_value = "servo-sim-figures")]
        out: PathBuf,
    },
    /// Lists the built-in scenarios.
    Scenarios,
}

fn law_choice(law: LawName, adaptive: bool, visibility: bool, switch_reference: bool) -> anyhow::Result<LawChoice> {
    let scheme = match law {
        LawName::TwoAndAHalfD => Scheme::TwoAndAHalfD,
        LawName::ThreeD => Scheme::PositionBased,
        LawName::TwoDDesired => Scheme::ImageBasedDesired,
        LawName::TwoDCurrent => Scheme::ImageBasedCurrent,
    };
    anyhow::ensure!(
        !visibility || scheme == Scheme::TwoAndAHalfD,
        "--visibility (D of eq. 52) applies to the 2½D law only"
    );
    Ok(LawChoice {
        scheme,
        gain: if adaptive {
            ADAPTIVE
        } else {
            servod::config::GainSection::Constant(LAMBDA)
        },
        visibility,
        switch_reference,
    })
}

fn create_dir(dir: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))
}

fn write(path: &Path, text: &str) -> anyhow::Result<()> {
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// The paper-style figures of one run: image trajectories (Figs. 11, 12f), e (12a-b), the
/// screw (12c-d) and, with D, its gains (17e).
fn plots(
    scenario: &crate::scenario::Scenario,
    law: &LawChoice,
    run: &SimRun,
    out: &Path,
) -> anyhow::Result<Vec<PathBuf>> {
    let stem = law.slug();
    let mut files = Vec::new();
    let n = scenario.target.len();
    let tracks: Vec<Vec<(f64, f64)>> = (0..n)
        .map(|i| run.trace.iter().map(|s| s.pixels[i]).collect())
        .collect();
    let d = scenario.desired_pixels();
    let desired: Vec<(f64, f64)> = (0..n).map(|i| (d.xy[i].x, d.xy[i].y)).collect();
    let title = format!("{}: {}", law.label(), run.outcome.describe());
    let image = svg::image_trajectories(
        scenario.camera.width as f64,
        scenario.camera.height as f64,
        &tracks,
        &desired,
        &title,
    );
    let series = |names: [&str; 6], pick: &dyn Fn(&study::Sample) -> [f64; 6]| -> Vec<(String, Vec<(f64, f64)>)> {
        (0..6)
            .map(|c| {
                let pts = run
                    .trace
                    .iter()
                    .enumerate()
                    .map(|(k, s)| (k as f64, pick(s)[c]))
                    .collect();
                (names[c].to_string(), pts)
            })
            .collect()
    };
    let e = svg::time_series(
        &format!("task function e (eq. 19) — {}", law.label()),
        "iterations",
        &series(["x − x*", "y − y*", "log ρ₂", "θu_x", "θu_y", "θu_z"], &|s| {
            s.e
        }),
    );
    let v = svg::time_series(
        &format!("velocity screw (m/s, rad/s) — {}", law.label()),
        "iterations",
        &series(["v_x", "v_y", "v_z", "ω_x", "ω_y", "ω_z"], &|s| s.screw),
    );
    for (name, text) in [("image", image), ("e", e), ("screw", v)] {
        let p = out.join(format!("{stem}-{name}.svg"));
        write(&p, &text)?;
        files.push(p);
    }
    if law.visibility {
        let g =
            |f: &dyn Fn(&study::Sample) -> f64| run.trace.iter().enumerate().map(|(k, s)| (k as f64, f(s))).collect();
        let gains = svg::time_series(
            "gains of D (eq. 53)",
            "iterations",
            &[
                ("f_u".into(), g(&|s| s.gains[0])),
                ("f_v".into(), g(&|s| s.gains[1])),
                ("f_u·f_v".into(), g(&|s| s.gains[0] * s.gains[1])),
            ],
        );
        let p = out.join(format!("{stem}-gains.svg"));
        write(&p, &gains)?;
        files.push(p);
    }
    let mut csv = csv::Writer::from_writer(Vec::new());
    let mut header: Vec<String> = "iteration,t,e0,e1,e2,e3,e4,e5,vx,vy,vz,wx,wy,wz,f_u,f_v,f_w"
        .split(',')
        .map(str::to_string)
        .collect();
    for i in 0..n {
        header.extend([format!("u{i}"), format!("v{i}")]);
    }
    csv.write_record(&header)?;
    for (k, s) in run.trace.iter().enumerate() {
        let mut row = vec![k.to_string(), format!("{:?}", s.t)];
        row.extend(s.e.iter().chain(&s.screw).chain(&s.gains).map(|x| format!("{x:?}")));
        row.extend(
            s.pixels
                .iter()
                .flat_map(|p| [format!("{:?}", p.0), format!("{:?}", p.1)]),
        );
        csv.write_record(&row)?;
    }
    let csv = String::from_utf8(csv.into_inner()?)?;
    let p = out.join(format!("{stem}-trace.csv"));
    write(&p, &csv)?;
    files.push(p);
    Ok(files)
}

fn first_line(s: &str) -> &str {
    s.lines().next().unwrap_or(s)
}

/// servo-sim's entry point: 0 on success, 1 when `run`'s law did not converge, 2 on an error.
pub fn main() -> ExitCode {
    // Piped into `head`: end quietly like other command-line tools, not with a panic.
    // SAFETY: restoring the default disposition of SIGPIPE before any thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    servod::command_line::run("servo-sim", std::env::args_os(), |cli: Cli| match cli.command {
        Command::Figures { out } => figures(&out).map(|()| ExitCode::SUCCESS),
        Command::Scenarios => scenarios().map(|()| ExitCode::SUCCESS),
        Command::Run {
            scenario,
            law,
            adaptive,
            visibility,
            switch_reference,
            noise,
            seed,
            out,
        } => run(
            &scenario,
            law_choice(law, adaptive, visibility, switch_reference),
            noise,
            seed,
            &out,
        ),
        Command::Study {
            cases,
            variants,
            noise,
            jobs,
            out,
        } => run_study(&cases, variants, noise, jobs, out.as_deref()).map(|()| ExitCode::SUCCESS),
    })
}

fn figures(out: &Path) -> anyhow::Result<()> {
    let two_half = LawChoice::new(Scheme::TwoAndAHalfD);
    let figures = [
        ("fig11a-3d", "table-i-coarse", LawChoice::new(Scheme::PositionBased)),
        ("fig11b-2d", "table-i-coarse", LawChoice::new(Scheme::ImageBasedDesired)),
        ("fig12-coarse", "table-i-coarse", two_half),
        ("fig13-bad", "table-i-bad", two_half),
        (
            "fig14-bad-adaptive",
            "table-i-bad",
            LawChoice {
                gain: ADAPTIVE,
                ..two_half
            },
        ),
        (
            "fig17-section-vii-d",
            "section-vii",
            LawChoice {
                visibility: true,
                ..two_half
            },
        ),
        ("section-vii-without-d", "section-vii", two_half),
    ];
    for (name, scenario, law) in figures {
        let s = study::load_scenario(scenario)?;
        let run = study::run(&s, &law, &SimOptions::default(), 0)?;
        let dir = out.join(name);
        create_dir(&dir)?;
        plots(&s, &law, &run, &dir)?;
        println!("{name:22} {} on {scenario}: {}", law.label(), run.outcome.describe());
    }
    // Fig. 17's point: an error pattern where D = I loses the target and D converges.
    let vii = study::load_scenario("section-vii")?;
    let with_d = LawChoice {
        visibility: true,
        ..two_half
    };
    for k in 0..64 {
        let s = study::variant(&vii, Calibration::SectionVii, k);
        let (a, b) = (
            study::run(&s, &two_half, &SimOptions::default(), 0)?,
            study::run(&s, &with_d, &SimOptions::default(), 0)?,
        );
        if b.outcome.converged() && matches!(a.outcome, study::Outcome::LeftImage { .. }) {
            for (name, law, run) in [("fig17-variant-d", with_d, b), ("fig17-variant-without-d", two_half, a)] {
                let dir = out.join(name);
                create_dir(&dir)?;
                plots(&s, &law, &run, &dir)?;
                println!(
                    "{name:22} {} on section-vii variant {k}: {}",
                    law.label(),
                    run.outcome.describe()
                );
            }
            break;
        }
    }
    Ok(())
}

fn scenarios() -> anyhow::Result<()> {
    for (name, text) in BUILTIN_SCENARIOS {
        let s: crate::scenario::Scenario = ron::from_str(text)?;
        println!("{name:16} {}", first_line(&s.description));
    }
    Ok(())
}

fn run(
    scenario: &str,
    law: anyhow::Result<LawChoice>,
    noise: Option<f64>,
    seed: u64,
    out: &Path,
) -> anyhow::Result<ExitCode> {
    let mut s = study::load_scenario(scenario)?;
    if let Some(n) = noise {
        anyhow::ensure!(n >= 0.0 && n.is_finite(), "--noise must be a finite σ ≥ 0");
        s.noise_px = n;
    }
    let law = law?;
    let run = study::run(&s, &law, &SimOptions::default(), seed)?;
    create_dir(out)?;
    let files = plots(&s, &law, &run, out)?;
    println!("{} on {scenario}: {}", law.label(), run.outcome.describe());
    for f in files {
        println!("  wrote {}", f.display());
    }
    Ok(if run.outcome.converged() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

fn run_study(
    cases: &[String],
    variants: usize,
    noise: Option<f64>,
    jobs: usize,
    out: Option<&Path>,
) -> anyhow::Result<()> {
    let plan: Vec<(String, Calibration)> = if cases.is_empty() {
        DEFAULT_PLAN.iter().map(|(s, c)| (s.to_string(), *c)).collect()
    } else {
        cases
            .iter()
            .map(|c| {
                let (s, cal) = c
                    .rsplit_once(':')
                    .with_context(|| format!("--case {c}: expected SCENARIO:CALIBRATION"))?;
                let cal = Calibration::parse(cal)
                    .with_context(|| format!("--case {c}: calibration is exact, coarse, bad or section-vii"))?;
                Ok((s.to_string(), cal))
            })
            .collect::<anyhow::Result<_>>()?
    };
    anyhow::ensure!(variants > 0, "--variants must be at least 1");
    let mut rows = Vec::new();
    for (name, cal) in &plan {
        let mut base = study::load_scenario(name)?;
        if let Some(n) = noise {
            base.noise_px = n;
        }
        let t0 = std::time::Instant::now();
        let r = study::study(&base, *cal, &LawChoice::all(), variants, &SimOptions::default(), jobs)?;
        eprintln!(
            "{name} / {}: {} runs in {:.1} s",
            cal.name(),
            variants * r.len(),
            t0.elapsed().as_secs_f64()
        );
        rows.extend(r);
    }
    let table = study::table(&rows);
    print!("{table}");
    if let Some(dir) = out {
        create_dir(dir)?;
        write(&dir.join("study.md"), &table)?;
        write(&dir.join("study.csv"), &study::csv(&rows))?;
        write(&dir.join("runs.csv"), &study::runs_csv(&rows))?;
    }
    Ok(())
}
