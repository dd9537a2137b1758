//! n* learned over a run (planar target, no `target.normal_star`): along paths from a start
//! turned by 15–35° and moved by 8–20 cm towards the goal, under pixel noise, servod learns
//! n* from the frames with parallax and then fits each frame with it held fixed. The truth
//! is eq. 23 at each frame's true pose (tests/truth/src/paper.rs); the comparison is servod's
//! one-frame estimate on the same noisy frames (`target.learn_normal_star: false`).

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3, Vector6};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use servod::config::ConfigFile;
use servod::core::Controller;
use servod_truth::baselines::{median, noisy};
use servod_truth::{config, config_file, constant, random_scene, ring_scene, scene_from, Scene};

const LAMBDA: f64 = 0.5;
const FRAMES: usize = 80;
const PATHS: u64 = 150;

fn file_for(s: &Scene, learn: bool) -> ConfigFile {
    let mut file = config_file(&s.desired_px, &s.intrinsics, s.d_star, constant(LAMBDA));
    file.target.learn_normal_star = learn;
    file
}

fn relative(v: &Vector6<f64>, truth: &Vector6<f64>) -> f64 {
    (v - truth).norm() / truth.norm()
}

fn unit(rng: &mut StdRng) -> Vector3<f64> {
    loop {
        let v = Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0));
        if v.norm() > 0.1 && v.norm() < 1.0 {
            return v.normalize();
        }
    }
}

/// How a path goes from its start towards the goal.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Path {
    /// The first half of the straight path (lerp of the translation, slerp of the
    /// rotation), as in tests/tests/fixed_normal.rs: the displacement stays large.
    HalfWay,
    /// As a converging servo takes it: the displacement left shrinks as e^(−3k/FRAMES),
    /// 5 % at the end, where one frame says little about n*.
    Converging,
}

/// A path of `FRAMES` scenes from a start 15–35° / 8–20 cm off the desired pose of `base`
/// towards it. None when a point leaves the view on the way.
fn path(base: &Scene, rng: &mut StdRng, how: Path) -> Option<Vec<Scene>> {
    let angle = rng.random_range(15f64..35.0).to_radians();
    let rot = UnitQuaternion::from_scaled_axis(unit(rng) * angle);
    let shift = Translation3::from(unit(rng) * rng.random_range(0.08..0.20));
    let start = base.desired_pose * Isometry3::from_parts(shift, rot);
    (0..FRAMES)
        .map(|k| {
            let s = k as f64 / FRAMES as f64;
            let left = match how {
                Path::HalfWay => 1.0 - 0.5 * s,
                Path::Converging => (-3.0 * s).exp(),
            };
            let pose = base.desired_pose.lerp_slerp(&start, left);
            scene_from(base.intrinsics, base.world.clone(), base.desired_pose, pose)
        })
        .collect()
}

/// One frame's screw errors: learning, one-frame, and with the true n* configured (what
/// the constraint can give at best); and whether the learned n* constrained the fit.
#[derive(Debug, Clone, Copy)]
struct Errors {
    learned: f64,
    one_frame: f64,
    exact: f64,
    used: bool,
}

/// One path's frames, and whether its first frame's one-frame estimate took the right one of
/// the decomposition's two readings (eq. 6 gives two admissible (R, t/d*, n*) per frame).
/// Along a path whose camera centre moves on a line, as here, the frames cannot tell the two
/// readings apart: the other reading's n* stays within a degree or two of one constant
/// (docs/design.md), so a path that starts on the wrong one stays on it, learned or not.
struct PathErrors {
    frames: Vec<Errors>,
    reads_right: bool,
}

/// Whether an estimated n* is nearer the true one than the other readings of the exact
/// homography of `s`.
fn right_reading(s: &Scene, n_star: &Vector3<f64>) -> bool {
    let h = s.r + s.t_over_d * s.n_star.transpose();
    let c = servod::core::decomposition::candidates(&h).expect("an exact homography decomposes");
    let to_truth = n_star.angle(&s.n_star);
    c.solutions[..c.count]
        .iter()
        .filter(|o| o.n_star.angle(&s.n_star) > 1e-6)
        .all(|o| n_star.angle(&o.n_star) > to_truth)
}

fn run(make: fn(u64) -> Scene, sigma: f64, how: Path) -> Vec<PathErrors> {
    let mut rng = StdRng::seed_from_u64(23);
    let mut paths = vec![];
    for seed in 0..PATHS * 20 {
        if paths.len() as u64 == PATHS {
            break;
        }
        let base = make(seed);
        let Some(frames) = path(&base, &mut rng, how) else {
            continue;
        };
        let mut learn = Controller::new(config(&file_for(&base, true)).controller);
        let mut one = Controller::new(config(&file_for(&base, false)).controller);
        let mut given = file_for(&base, false);
        given.target.normal_star = Some((base.n_star.x, base.n_star.y, base.n_star.z));
        let mut exact = Controller::new(config(&given).controller);
        let mut errors = vec![];
        let mut reads_right = None;
        for f in &frames {
            let cur = noisy(f, &mut rng, sigma);
            let truth = servod_truth::paper::eq23(f, f.d_star, LAMBDA);
            let (Ok(a), Ok(b), Ok(c)) = (learn.step(&cur), one.step(&cur), exact.step(&cur)) else {
                continue;
            };
            assert!(!one.normal_prior().in_use && !one.normal_prior().learning);
            reads_right = reads_right.or(Some(right_reading(f, &b.selected.solution.n_star)));
            errors.push(Errors {
                learned: relative(&a.screw, &truth),
                one_frame: relative(&b.screw, &truth),
                exact: relative(&c.screw, &truth),
                used: learn.normal_prior().in_use,
            });
        }
        paths.push(PathErrors {
            frames: errors,
            reads_right: reads_right.unwrap_or(false),
        });
    }
    assert_eq!(paths.len() as u64, PATHS, "too few paths in view");
    paths
}

/// The 95 % interval of the mean over paths of (learned − one-frame) / one-frame per path
/// (each path's median errors), by a paired bootstrap over paths.
fn bootstrap_interval(paths: &[PathErrors]) -> (f64, f64) {
    let d: Vec<f64> = paths
        .iter()
        .map(|p| {
            let l = median(p.frames.iter().map(|e| e.learned).collect());
            let o = median(p.frames.iter().map(|e| e.one_frame).collect());
            (l - o) / o
        })
        .collect();
    let mut rng = StdRng::seed_from_u64(99);
    let mut means: Vec<f64> = (0..2000)
        .map(|_| (0..d.len()).map(|_| d[rng.random_range(0..d.len())]).sum::<f64>() / d.len() as f64)
        .collect();
    means.sort_by(f64::total_cmp);
    (means[50], means[1949])
}

type Family = (&'static str, fn(u64) -> Scene);

const FAMILIES: [Family; 3] = [
    ("ring of 10-25 % of d*, 8 points", |k| ring_scene(700_000 + k, 8)),
    ("ring of 10-25 % of d*, 16 points", |k| ring_scene(800_000 + k, 16)),
    ("spread quadrilateral, 8 points", |k| random_scene(900_000 + k, 8)),
];

/// Median screw errors after learning (from a quarter of the way on, on the frames the
/// learned n* constrained): learned, one-frame, true n* given.
#[derive(Debug, Clone, Copy)]
struct Medians {
    learned: f64,
    one_frame: f64,
    exact: f64,
}

impl Medians {
    fn of<'a>(frames: impl Iterator<Item = &'a Errors> + Clone) -> Self {
        let m = |f: fn(&Errors) -> f64| median(frames.clone().map(f).collect());
        Self {
            learned: m(|e| e.learned),
            one_frame: m(|e| e.one_frame),
            exact: m(|e| e.exact),
        }
    }
}

/// One family at one noise along one kind of path.
struct Outcome {
    name: String,
    /// Over every path.
    all: Medians,
    /// Over the paths whose first frame took the decomposition's right reading.
    right: Medians,
    /// 95 % bootstrap interval of the whole paths' relative difference, learned − one-frame.
    interval: (f64, f64),
}

/// The frames after learning: from a quarter of the way on, where the learned n* was used.
fn after_learning(p: &PathErrors) -> impl Iterator<Item = &Errors> + Clone {
    p.frames.iter().skip(FRAMES / 4).filter(|e| e.used)
}

/// Runs every family at 0.5 and 1 px along `how`.
fn study(how: Path) -> Vec<Outcome> {
    let mut out = vec![];
    for (name, make) in FAMILIES {
        for sigma in [0.5, 1.0] {
            let paths = run(make, sigma, how);
            let used = paths.iter().map(|p| after_learning(p).count()).sum::<usize>();
            let frames = paths.iter().map(|p| p.frames.len()).sum::<usize>();
            let right = paths.iter().filter(|p| p.reads_right).count();
            // The frame from which each path used the learned n*.
            let from = median(
                paths
                    .iter()
                    .filter_map(|p| p.frames.iter().position(|e| e.used).map(|k| k as f64))
                    .collect(),
            );
            let o = Outcome {
                name: format!("{how:?}, {name} σ={sigma}"),
                all: Medians::of(paths.iter().flat_map(after_learning)),
                right: Medians::of(paths.iter().filter(|p| p.reads_right).flat_map(after_learning)),
                interval: bootstrap_interval(&paths),
            };
            let (a, r) = (o.all, o.right);
            eprintln!(
                "{}: learned n* used on {used} of {frames} frames (median from frame {from}); after learning the median \
                 screw error {:.5}, one-frame {:.5}, true n* given {:.5} (learned ×{:.3} of one-frame, ×{:.3} of the \
                 true n*'s); on the {right} of {PATHS} paths whose first frame reads the decomposition right ×{:.3} \
                 of one-frame, ×{:.3} of the true n*'s; whole paths, learned vs one-frame: [{:+.3}, {:+.3}] (95 % \
                 bootstrap)",
                o.name,
                a.learned,
                a.one_frame,
                a.exact,
                a.learned / a.one_frame,
                a.learned / a.exact,
                r.learned / r.one_frame,
                r.learned / r.exact,
                o.interval.0,
                o.interval.1
            );
            assert!(used * 2 > frames, "{}: learned on {used} of {frames}", o.name);
            out.push(o);
        }
    }
    out
}

/// The paired bootstrap interval over whole paths does not say worse than one-frame.
fn assert_never_worse(o: &Outcome) {
    assert!(
        o.interval.0 <= 0.0,
        "{}: worse than one-frame, {:?}",
        o.name,
        o.interval
    );
}

#[test]
fn learned_n_star_cuts_the_screw_error_after_learning_and_is_never_worse_than_one_frame() {
    for o in study(Path::HalfWay) {
        // Over every path, those that stay on the decomposition's wrong reading included
        // (one-frame stays on it too): the ring families (the estimation study's) at most
        // 0.6× one-frame. On the spread quadrilateral even the true n* gives only 0.53–0.55×
        // there (measured here); there, learning must come within 25 % of what the true n*
        // gives, as everywhere. The paths that start on the right reading are reported: about
        // half of the learned n*'s gap to the true one is the others'.
        let a = o.all;
        let bound = match o.name.contains("ring") {
            true => 0.6 * a.one_frame,
            false => 1.25 * a.exact,
        };
        assert!(a.learned <= bound, "{}: {} against {}", o.name, a.learned, bound);
        assert!(
            a.learned <= 1.25 * a.exact,
            "{}: {} against the true n*'s {}",
            o.name,
            a.learned,
            a.exact
        );
        assert_never_worse(&o);
    }
}

/// Where the path converges, the frames near the goal say little about n* and the
/// constraint helps less (reported), but it never makes things worse.
#[test]
fn along_a_converging_path_learned_n_star_is_no_worse_than_one_frame() {
    for o in study(Path::Converging) {
        assert!(
            o.all.learned <= o.all.one_frame,
            "{}: {} against {}",
            o.name,
            o.all.learned,
            o.all.one_frame
        );
        assert_never_worse(&o);
    }
}

/// Status's view of it: learning, then learned with its uncertainty; and a target that
/// stops being the plane learned (the run's constant broken) refutes the learned n*, which
/// is then learned again.
#[test]
fn a_learned_n_star_that_stops_fitting_is_refuted_and_learned_again() {
    let mut rng = StdRng::seed_from_u64(4);
    let base = ring_scene(1_000_000, 8);
    let frames = (0..50)
        .find_map(|_| path(&base, &mut rng, Path::HalfWay))
        .expect("a path in view");
    let mut ctl = Controller::new(config(&file_for(&base, true)).controller);
    let first = ctl.step(&noisy(&frames[0], &mut rng, 0.5)).unwrap();
    let _ = first;
    assert!(ctl.normal_prior().learning && !ctl.normal_prior().in_use);
    for f in &frames[1..40] {
        ctl.step(&noisy(f, &mut rng, 0.5)).unwrap();
    }
    let p = ctl.normal_prior();
    assert!(p.in_use && p.learning && p.sigma_rad < 3f64.to_radians(), "{p:?}");
    // A target that gives the same desired image but lies on a plane tilted 25° from the
    // learned one (as if another print of the pattern were mounted, tilted, where the
    // first was): each point moved along its desired-view ray onto the new plane.
    let to_desired = base.desired_pose.inverse();
    let x0 = to_desired * base.world[0];
    let axis = nalgebra::Unit::new_normalize(base.n_star.cross(&Vector3::x()));
    let tilted = UnitQuaternion::from_axis_angle(&axis, 25f64.to_radians()) * base.n_star;
    let world: Vec<Point3<f64>> = base
        .world
        .iter()
        .map(|p| {
            let x = to_desired * p;
            base.desired_pose * Point3::from(x.coords * (tilted.dot(&x0.coords) / tilted.dot(&x.coords)))
        })
        .collect();
    let relearned = (0..40).any(|k| {
        let pose = frames[k % 20 + 1].current_pose;
        let Some(f) = scene_from(base.intrinsics, world.clone(), base.desired_pose, pose) else {
            return false;
        };
        let _ = ctl.step(&noisy(&f, &mut rng, 0.5));
        ctl.normal_prior().relearned > 0
    });
    assert!(relearned, "{:?}", ctl.normal_prior());
}

/// Past `SPARSE_AFTER` frames learned, the learner takes one frame in `SPARSE_STRIDE`: over a
/// long run (1200 frames, 0.5 px, along the first half of the way from a start 15–35° /
/// 8–20 cm off the goal, so that every frame has parallax), the learned n* must stay within
/// 10 % of the true one given. Measured: ×1.064 with the stride, ×1.064 learning from every
/// frame. What is left is one run of the twelve, whose first frames' two decompositions
/// lie 13° apart: the learner took the wrong one and holds it, 10° off with a σ of 0.6°,
/// never refuted. (Held at one pose, the frames could not tell them apart at all: the same
/// homography, the same cost.)
#[test]
fn over_a_long_run_the_learned_n_star_is_as_good_as_the_true_one() {
    use servod::core::normal_learner::{SPARSE_AFTER, SPARSE_STRIDE};
    const LONG: usize = 1200;
    let mut rng = StdRng::seed_from_u64(31);
    let (mut learned, mut exact) = (vec![], vec![]);
    let mut runs = 0;
    for seed in 0..200 {
        if runs == 12 {
            break;
        }
        let base = ring_scene(2_000_000 + seed, 8);
        let Some(frames) = path(&base, &mut rng, Path::HalfWay) else {
            continue;
        };
        let (from, to) = (frames[0].current_pose, frames[FRAMES - 1].current_pose);
        let Some(long) = (0..LONG)
            .map(|k| {
                scene_from(
                    base.intrinsics,
                    base.world.clone(),
                    base.desired_pose,
                    from.lerp_slerp(&to, k as f64 / LONG as f64),
                )
            })
            .collect::<Option<Vec<_>>>()
        else {
            continue;
        };
        let mut learn = Controller::new(config(&file_for(&base, true)).controller);
        let mut given = file_for(&base, false);
        given.target.normal_star = Some((base.n_star.x, base.n_star.y, base.n_star.z));
        let mut true_n = Controller::new(config(&given).controller);
        for (k, f) in long.iter().enumerate() {
            let cur = noisy(f, &mut rng, 0.5);
            let truth = servod_truth::paper::eq23(f, f.d_star, LAMBDA);
            let (Ok(a), Ok(b)) = (learn.step(&cur), true_n.step(&cur)) else {
                continue;
            };
            if k >= LONG - 400 {
                learned.push(relative(&a.screw, &truth));
                exact.push(relative(&b.screw, &truth));
            }
        }
        // The run reached the sparse phase, and learned on in it.
        let p = learn.normal_prior();
        let sparse = (LONG as u32).saturating_sub(SPARSE_AFTER) / SPARSE_STRIDE;
        assert!(p.in_use, "{p:?}");
        assert!(
            p.learned_frames > SPARSE_AFTER + sparse / 2 && p.learned_frames < LONG as u32 - sparse,
            "{p:?}"
        );
        runs += 1;
    }
    assert_eq!(runs, 12, "too few paths in view");
    let (l, e) = (median(learned), median(exact));
    eprintln!(
        "long run: median screw error over the last 400 of {LONG} frames: learned n* {l:.5}, true n* {e:.5} (×{:.3})",
        l / e
    );
    assert!(l <= 1.10 * e, "learned {l} against the true n*'s {e}");
}
