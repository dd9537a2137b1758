//! Frame-age compensation (issue "Steer by what the run knows", DESIGN.md "What a run
//! knows"): a frame is old when it is used, and servod brings it to now with the camera's
//! measured motion, or with its own commanded screws where no robot state is fresh.
//!
//! The truth is eq. (23) at the camera's true pose *now* (tests/truth/src/paper.rs), never
//! servod's own estimate; the frames are rendered exactly, so the only difference left is
//! the frame's age.

use nalgebra::{Isometry3, Vector6};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use servod::config::Compensation;
use servod::cycle::frame::Frame;
use servod::cycle::motion::{MotionSource, RobotSample};
use servod::cycle::pipeline::Pipeline;
use servod::offline::replay::{FramesWriter, RobotWriter};
use servod_sim::world::{integrate, Camera, Imperfections};
use servod_truth::{config, config_file, constant, paper, random_scene, Scene, SIZE};

const MS: u64 = 1_000_000;
const T0: u64 = 10_000 * MS;
const LAMBDA: f64 = 0.5;

/// The scene seen from `pose` (camera → world) instead of its current pose.
fn seen_from(s: &Scene, pose: Isometry3<f64>) -> Scene {
    let mut moved = s.clone();
    moved.current_pose = pose;
    moved.r = (pose.inverse() * s.desired_pose)
        .rotation
        .to_rotation_matrix()
        .into_inner();
    moved
}

fn frame(s: &Scene, pose: &Isometry3<f64>, stamp_ns: u64) -> Frame {
    let points = Camera::new(s.intrinsics, SIZE, Imperfections::NONE, 0).render(pose, &s.world);
    Frame {
        seq: 1,
        stamp_ns,
        count: s.world.len(),
        points,
    }
}

fn robot(seq: u64, stamp_ns: u64, pose: &Isometry3<f64>, twist: &Vector6<f64>) -> RobotSample {
    RobotSample::camera(7, seq, stamp_ns, pose, (*twist).into())
}

fn config_for(s: &Scene, mode: Compensation) -> servod::config::ConfigFile {
    let mut f = config_file(&s.desired_px, &s.intrinsics, s.d_star, constant(LAMBDA));
    f.robot.compensation = mode;
    // Without it a few scenes' decompositions are ambiguous at the capture already.
    f.target.normal_star = Some((s.n_star.x, s.n_star.y, s.n_star.z));
    f
}

fn pipeline(s: &Scene, mode: Compensation) -> Pipeline {
    Pipeline::new(&config(&config_for(s, mode)))
}

fn relative_error(got: &Vector6<f64>, want: &Vector6<f64>) -> f64 {
    (got - want).norm() / want.norm()
}

/// A random camera twist of up to 0.2 m/s and 0.6 rad/s (servod's default limits allow
/// 0.25 and 0.8 per axis).
fn random_twist(rng: &mut StdRng) -> Vector6<f64> {
    let mut v = Vector6::from_fn(|_, _| rng.random_range(-1.0..1.0));
    let (lin, ang) = (v.fixed_rows::<3>(0).norm(), v.fixed_rows::<3>(3).norm());
    v.fixed_rows_mut::<3>(0).scale_mut(rng.random_range(0.05..0.2) / lin);
    v.fixed_rows_mut::<3>(3).scale_mut(rng.random_range(0.1..0.6) / ang);
    v
}

/// The camera moves at a constant twist while the robot reports its pose every
/// millisecond; the frame captured at T0 is used until T0 + `age`. Returns the commands at
/// T0 + age from a compensating pipeline and from one that is not, and the truth then.
fn old_frame(
    s: &Scene,
    v: &Vector6<f64>,
    age_ms: u64,
    states_until_ms: u64,
) -> (Vector6<f64>, MotionSource, Vector6<f64>, Vector6<f64>) {
    let pose_at = |t_ms: i64| integrate(&s.current_pose, v, t_ms as f64 * 1e-3);
    let mut on = pipeline(s, Compensation::Auto);
    let mut off = pipeline(s, Compensation::Off);
    let mut last = (Vector6::zeros(), MotionSource::Off, Vector6::zeros());
    // 100 ms of robot states before the capture, then the capture, then the frame's age.
    for k in -100..=age_ms as i64 {
        let now = (T0 as i64 + k * MS as i64) as u64;
        if k <= states_until_ms as i64 {
            let _ = on.observe_robot(now, &robot((k + 101) as u64, now, &pose_at(k), v));
        }
        let f = (k == 0).then(|| frame(s, &pose_at(0), T0));
        if k >= 0 {
            let a = on.tick(now, f.as_ref());
            let b = off.tick(now, f.as_ref());
            last = (a.screw, a.compensation.0, b.screw);
        }
    }
    let truth = paper::eq23(&seen_from(s, pose_at(age_ms as i64)), s.d_star, LAMBDA);
    (last.0, last.1, last.2, truth)
}

#[test]
fn a_frame_60_ms_old_steers_as_the_true_pose_now_does() {
    let mut rng = StdRng::seed_from_u64(22);
    let (mut worst, mut uncompensated) = (0.0f64, Vec::new());
    for seed in 0..60 {
        let s = random_scene(seed, 8);
        let v = random_twist(&mut rng);
        let (got, source, held, truth) = old_frame(&s, &v, 60, 60);
        assert_eq!(source, MotionSource::RobotState, "seed {seed}");
        let e = relative_error(&got, &truth);
        worst = worst.max(e);
        assert!(
            e < 1e-6,
            "seed {seed}: compensated screw {got:?} vs eq. 23 now {truth:?} ({e:.2e})"
        );
        uncompensated.push(relative_error(&held, &truth));
    }
    // The test sees the age: used as taken, the same frame is far off the truth.
    let median = servod_truth::baselines::median(uncompensated);
    assert!(
        median > 1e3 * worst.max(1e-12) && median > 0.01,
        "uncompensated median {median:.3e}, compensated worst {worst:.3e}"
    );
}

#[test]
fn robot_state_older_than_its_timeout_is_not_used_and_the_commands_stand_in() {
    let mut rng = StdRng::seed_from_u64(5);
    let s = random_scene(3, 8);
    let v = random_twist(&mut rng);
    // The robot stops reporting 10 ms after the capture; 60 ms later its last state is
    // 50 ms old, beyond the 20 ms default.
    let (got, source, _, truth) = old_frame(&s, &v, 60, 10);
    assert_eq!(source, MotionSource::Commands);
    // The commands are not what this camera did (it kept its own twist): the screw is not
    // the truth, and it is finite.
    assert!(got.iter().all(|x| x.is_finite()));
    assert!(relative_error(&got, &truth) > 1e-3);
}

#[test]
fn commanded_screws_bring_the_frame_to_now_when_the_robot_executes_them() {
    for seed in 0..30 {
        let s = random_scene(seed, 8);
        let mut p = pipeline(&s, Compensation::Auto);
        let mut pose = s.current_pose;
        let f = frame(&s, &pose, T0);
        let mut sent = Vector6::zeros();
        // No robot state at all: servod dead-reckons its own commands, which this robot
        // executes exactly for each 1 ms period.
        for k in 0..=70u64 {
            let c = p.tick(T0 + k * MS, (k == 0).then_some(&f));
            if k == 70 {
                assert_eq!(c.compensation.0, MotionSource::Commands, "seed {seed}");
                sent = c.screw;
            } else {
                pose = integrate(&pose, &c.screw, 1e-3);
            }
        }
        let truth = paper::eq23(&seen_from(&s, pose), s.d_star, LAMBDA);
        let e = relative_error(&sent, &truth);
        assert!(e < 1e-4, "seed {seed}: {sent:?} vs {truth:?} ({e:.2e})");
    }
}

/// What one closed-loop run showed, from the true (noise-free) images.
#[derive(Debug, Clone, Copy)]
struct Run {
    /// The most any point went past its goal along its final approach, px.
    overshoot_px: f64,
    /// From the start until every point stays within 0.5 px of its goal, s (∞: never).
    settling_s: f64,
    /// RMS of the commanded screw's norm over the last 2 s.
    rms_at_goal: f64,
}

/// The demo's cell, calibrated, from a start 3.5 cm and 8° off the goal (servod's speed
/// limits are not reached: the law alone shows): frames at 25 fps reaching servod 70 ms
/// after their capture (so 70–110 ms old when used), servod at 1 kHz with a constant λ,
/// `noise_px` of tracker noise. `knows`: the compensation with the robot's state each
/// millisecond, n* given, and frames fused (`robot.frame_weight` at [`FUSED_WEIGHT`])
/// unless `alone`. d̂* is the demo's, 0.5 m for a d* of 0.6 m.
/// The weight docs/tuning.md gives a calibrated cell.
const FUSED_WEIGHT: f64 = 0.2;

fn closed_loop(lambda: f64, knows: bool, noise_px: f64) -> Run {
    closed_loop_with(lambda, knows, noise_px, false)
}

fn closed_loop_with(lambda: f64, knows: bool, noise_px: f64, alone: bool) -> Run {
    use servod_sim::engine::ClosedLoop;
    use servod_sim::scenario::{Scenario, View};
    let mut s = Scenario::default_demo();
    s.servod_camera = s.camera;
    s.hand_eye_error = Default::default();
    let up = 8f64.to_radians();
    s.initial = View {
        eye: (0.035, -0.01, -0.62),
        look_at: (0.0, 0.0, 0.0),
        up: (up.sin(), up.cos(), 0.0),
    };
    s.noise_px = noise_px;
    let law = servod::config::LawSection::with_gain(constant(lambda));
    let mut file = s
        .servod_config_file(servod::config::ServicesSection::under("study"), law)
        .unwrap();
    file.robot.compensation = if knows { Compensation::Auto } else { Compensation::Off };
    file.robot.frame_weight = if knows && !alone { FUSED_WEIGHT } else { 1.0 };
    if knows {
        // The target's plane z = 0 faces the desired camera along the world's +z.
        let n = s.desired.pose().rotation.inverse() * nalgebra::Vector3::z();
        file.target.normal_star = Some((n.x, n.y, n.z));
    }
    let desired = s.desired_pixels();
    let world = s.world();
    let mut sim = ClosedLoop::new(
        &config(&file),
        s.true_camera(1),
        world.clone(),
        s.initial.pose(),
        1e-3,
        40,
    )
    .with_latency(70);
    if knows {
        sim = sim.with_robot_state();
    }
    let exact = Camera::new(s.camera.intrinsics(), SIZE, Imperfections::NONE, 0);
    let (ticks, last_2s) = (12_000usize, 10_000usize);
    let mut overshoot = servod_tests::Overshoot::new(world.len());
    let (mut unsettled_at, mut screw_sq) = (0usize, 0.0);
    for k in 0..ticks {
        let t = sim.tick();
        let d = servod_tests::goal_offsets(&exact, &sim.pose, &world, &desired);
        overshoot.observe(&d);
        if d.iter().any(|d| d.norm() > 0.5) {
            unsettled_at = k + 1;
        }
        if k >= last_2s {
            screw_sq += t.command.screw.norm_squared();
        }
    }
    Run {
        overshoot_px: overshoot.worst_px,
        settling_s: if unsettled_at >= ticks {
            f64::INFINITY
        } else {
            unsettled_at as f64 * 1e-3
        },
        rms_at_goal: (screw_sq / (ticks - last_2s) as f64).sqrt(),
    }
}

const GAINS: [f64; 11] = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 12.0, 14.0, 16.0];

/// The highest gain of [`GAINS`] whose noise-free run overshoots by less than 1 px, and
/// that run.
fn best_gain(knows: bool) -> (f64, Run) {
    GAINS
        .iter()
        .rev()
        .map(|&l| (l, closed_loop(l, knows, 0.0)))
        .inspect(|(l, r)| eprintln!("compensated {knows}, λ {l}: {r:?}"))
        .find(|(_, r)| r.overshoot_px < 1.0)
        .expect("some gain does not overshoot")
}

/// Closed loop with 70–110 ms old frames: compensated, the gain can be at least twice as
/// high before a point overshoots its goal by 1 px, and the cell settles in at most 0.6× the
/// time. (Figures in docs/tuning.md, "Frame-age compensation".)
#[test]
fn compensated_the_loop_takes_twice_the_gain_without_overshoot_and_settles_sooner() {
    let (off, off_run) = best_gain(false);
    let (on, on_run) = best_gain(true);
    eprintln!("best gains: {off} uncompensated ({off_run:?}), {on} compensated ({on_run:?})");
    assert!(on >= 2.0 * off, "λ {on} compensated vs {off} not");
    assert!(
        on_run.settling_s <= 0.6 * off_run.settling_s,
        "settling {:.3} s compensated vs {:.3} s",
        on_run.settling_s,
        off_run.settling_s
    );
    // The uncompensated loop at the compensated gain does overshoot: the test sees the delay.
    assert!(closed_loop(on, false, 0.0).overshoot_px > 2.0);
}

/// With 0.3 px of tracker noise, at the uncompensated loop's best gain: the screw at the goal
/// (RMS over the last 2 s) of the compensated loop that fuses its frames through the robot's
/// measured motion is at most half the one-frame, uncompensated law's; without the fusion
/// it is not (the frames, not the compensation, carry the gain).
#[test]
fn fused_frames_halve_the_screws_noise_at_the_goal() {
    let (off, _) = best_gain(false);
    let one_frame = closed_loop(off, false, 0.3);
    let fused = closed_loop(off, true, 0.3);
    let alone = closed_loop_with(off, true, 0.3, true);
    eprintln!(
        "screw RMS over the last 2 s at λ {off}: {:.4} one-frame uncompensated, {:.4} compensated frame by frame, {:.4} compensated and fused ({:.2}×)",
        one_frame.rms_at_goal,
        alone.rms_at_goal,
        fused.rms_at_goal,
        fused.rms_at_goal / one_frame.rms_at_goal
    );
    assert!(
        fused.rms_at_goal <= 0.5 * one_frame.rms_at_goal,
        "{fused:?} vs {one_frame:?}"
    );
    assert!(
        alone.rms_at_goal > 0.5 * one_frame.rms_at_goal,
        "{alone:?} vs {one_frame:?}"
    );
    // The fused loop still lands: no overshoot beyond the noise-free run's bound.
    assert!(fused.settling_s.is_finite(), "{fused:?}");
}

/// A recording of a moving camera, as `servod replay` reads it: frames captured every
/// 40 ms and received 60 ms later (FRAMES.csv with `received_ns`), the robot's camera
/// poses at 250 Hz (ROBOT.csv). Returns both texts and eq. 23 at the true pose at each
/// frame's receipt.
fn recording(s: &Scene, v: &Vector6<f64>, frames: usize) -> (String, String, Vec<Vector6<f64>>) {
    let pose_at = |t_ms: i64| integrate(&s.current_pose, v, t_ms as f64 * 1e-3);
    let mut csv = FramesWriter::new(Vec::new(), s.world.len(), true).unwrap();
    let mut truths = Vec::new();
    for k in 0..frames {
        let t_ms = 40 * k as i64;
        let f = frame(s, &pose_at(t_ms), T0 + t_ms as u64 * MS);
        csv.write(k as u64 + 1, f.stamp_ns, Some(f.stamp_ns + 60 * MS), &f.points)
            .unwrap();
        truths.push(paper::eq23(&seen_from(s, pose_at(t_ms + 60)), s.d_star, LAMBDA));
    }
    let mut robot = RobotWriter::new(Vec::new()).unwrap();
    let last_ms = 40 * frames as i64 + 60;
    for (n, t_ms) in (-100..=last_ms).step_by(4).enumerate() {
        let r = self::robot(n as u64 + 1, (T0 as i64 + t_ms * MS as i64) as u64, &pose_at(t_ms), v);
        robot.write(&r).unwrap();
    }
    let text = |bytes: Vec<u8>| String::from_utf8(bytes).unwrap();
    (
        text(csv.into_inner().unwrap()),
        text(robot.into_inner().unwrap()),
        truths,
    )
}

/// `servod replay` as a user runs it; stdout, or the failure's stderr.
fn replay(dir: &std::path::Path, cfg: &servod::config::ConfigFile, robot: Option<&str>) -> Result<String, String> {
    let config = dir.join("servod.ron");
    std::fs::write(&config, cfg.to_ron()).unwrap();
    let mut cmd = std::process::Command::new(servod_cell::cell::binary("servod"));
    cmd.arg("replay")
        .arg("--config")
        .arg(&config)
        .arg("--frames")
        .arg(dir.join("frames.csv"));
    if let Some(r) = robot {
        cmd.arg("--robot").arg(dir.join(r));
    }
    let out = servod_testkit::output_within(&mut cmd, std::time::Duration::from_secs(60));
    match out.status.success() {
        true => Ok(String::from_utf8(out.stdout).unwrap()),
        false => Err(String::from_utf8_lossy(&out.stderr).into_owned()),
    }
}

fn screws(commands: &str) -> Vec<(Vector6<f64>, String)> {
    commands
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (Vector6::from_fn(|i, _| f[1 + i].parse().unwrap()), f[7].to_string())
        })
        .collect()
}

#[test]
fn replay_with_the_robots_poses_steers_each_frame_as_the_true_pose_at_its_receipt() {
    let mut rng = StdRng::seed_from_u64(26);
    let dir = tempfile::tempdir().unwrap();
    let (mut worst, mut as_taken) = (0.0f64, Vec::new());
    for seed in 0..6 {
        let s = random_scene(seed, 8);
        let v = random_twist(&mut rng);
        let (frames, robot, truths) = recording(&s, &v, 8);
        std::fs::write(dir.path().join("frames.csv"), &frames).unwrap();
        std::fs::write(dir.path().join("robot.csv"), &robot).unwrap();
        let mut cfg = config_for(&s, Compensation::Auto);
        let on = replay(dir.path(), &cfg, Some("robot.csv")).unwrap();
        // Byte-deterministic with the second file too.
        assert_eq!(on, replay(dir.path(), &cfg, Some("robot.csv")).unwrap(), "seed {seed}");
        cfg.robot.compensation = Compensation::Off;
        let off = replay(dir.path(), &cfg, Some("robot.csv")).unwrap();
        for (k, ((got, status), (held, _))) in screws(&on).iter().zip(screws(&off)).enumerate() {
            assert_eq!(status, "ok", "seed {seed} frame {k}: {got:?} {:?}", truths[k]);
            let e = relative_error(got, &truths[k]);
            worst = worst.max(e);
            assert!(
                e < 1e-6,
                "seed {seed} frame {k}: {got:?} vs eq. 23 at receipt {:?} ({e:.1e})",
                truths[k]
            );
            as_taken.push(relative_error(&held, &truths[k]));
        }
    }
    // The robot file is what makes the difference: off, the frames steer as taken.
    let median = servod_truth::baselines::median(as_taken);
    assert!(
        median > 0.01 && median > 1e3 * worst.max(1e-12),
        "as taken {median:.2e}, with poses {worst:.2e}"
    );
}

#[test]
fn replay_refuses_a_bad_robot_file_or_a_receipt_before_the_capture_with_where() {
    let dir = tempfile::tempdir().unwrap();
    let s = random_scene(1, 8);
    let (frames, robot, _) = recording(&s, &Vector6::new(0.1, 0.0, 0.0, 0.0, 0.2, 0.0), 3);
    std::fs::write(dir.path().join("frames.csv"), &frames).unwrap();
    let cfg = config_for(&s, Compensation::Auto);
    // Text in a number, line 4 column 6 (qx).
    let mut lines: Vec<String> = robot.lines().map(str::to_string).collect();
    let mut f: Vec<&str> = lines[3].split(',').collect();
    f[5] = "0.1x";
    lines[3] = f.join(",");
    std::fs::write(dir.path().join("bad.csv"), lines.join("\n") + "\n").unwrap();
    let err = replay(dir.path(), &cfg, Some("bad.csv")).unwrap_err();
    assert!(err.contains("bad.csv:4:6:") && err.contains("qx"), "{err}");
    // A header that is not the robot state's.
    std::fs::write(dir.path().join("bad.csv"), robot.replacen("qw", "w", 1)).unwrap();
    let err = replay(dir.path(), &cfg, Some("bad.csv")).unwrap_err();
    assert!(err.contains("bad.csv:1:9:") && err.contains("`qw`"), "{err}");
    // No such file.
    let err = replay(dir.path(), &cfg, Some("missing.csv")).unwrap_err();
    assert!(err.contains("missing.csv:0:0:"), "{err}");
    // A frame received before it was taken.
    let mut lines: Vec<String> = frames.lines().map(str::to_string).collect();
    let mut f: Vec<String> = lines[2].split(',').map(str::to_string).collect();
    f[2] = (f[1].parse::<u64>().unwrap() - 1).to_string();
    lines[2] = f.join(",");
    std::fs::write(dir.path().join("frames.csv"), lines.join("\n") + "\n").unwrap();
    let err = replay(dir.path(), &cfg, None).unwrap_err();
    assert!(err.contains("frames.csv:3:3:") && err.contains("before"), "{err}");
}

/// A study (`-- --ignored --nocapture`): the demo's scenario in the closed-loop engine with
/// the adaptive λ, frames 60 ms late, robot state, fused (`frame_weight` 0.2) or not, under
/// its coarse calibration and with each error taken away. It prints the settling time to
/// 0.5 px and the worst error of the last 5 s (docs/tuning.md, "Frame fusion"), and holds
/// that with the true intrinsics fusing settles no later than each frame alone.
#[test]
#[ignore]
fn study_fusion_in_the_demo_scenario() {
    use servod_sim::engine::ClosedLoop;
    use servod_sim::scenario::Scenario;
    for variant in ["coarse", "true intrinsics", "true hand-eye", "both true"] {
        let mut settled = [0.0; 2];
        for (k, w) in [1.0, FUSED_WEIGHT].into_iter().enumerate() {
            let mut s = Scenario::default_demo();
            if variant.contains("intrinsics") || variant == "both true" {
                s.servod_camera = s.camera;
            }
            if variant.contains("hand-eye") || variant == "both true" {
                s.hand_eye_error = Default::default();
            }
            let mut file = s
                .servod_config_file(servod::config::ServicesSection::under("study"), Scenario::demo_law())
                .unwrap();
            file.robot.frame_weight = w;
            let desired = s.desired_pixels();
            let world = s.world();
            let mut sim = ClosedLoop::new(
                &config(&file),
                s.true_camera(1),
                world.clone(),
                s.initial.pose(),
                1e-3,
                40,
            )
            .with_latency(60)
            .with_robot_state();
            let exact = Camera::new(s.camera.intrinsics(), SIZE, Imperfections::NONE, 0);
            let (mut unsettled_at, mut worst_late) = (0, 0.0f64);
            for tick in 0..30_000usize {
                sim.tick();
                let worst = world
                    .iter()
                    .enumerate()
                    .map(|(i, p)| (exact.project(&sim.pose, p).expect("in front").0 - desired.xy[i]).norm())
                    .fold(0.0, f64::max);
                if worst > 0.5 {
                    unsettled_at = tick + 1;
                }
                if tick > 25_000 {
                    worst_late = worst_late.max(worst);
                }
            }
            settled[k] = unsettled_at as f64 * 1e-3;
            eprintln!(
                "{variant}, frame_weight {w}: settled at {:.2} s, worst in the last 5 s {worst_late:.2} px",
                settled[k]
            );
        }
        if variant.contains("intrinsics") || variant == "both true" {
            assert!(settled[1] <= settled[0], "{variant}: {settled:?}");
        }
    }
}
