//! servod-vision as a user runs it: real images through OpenCV's ArUco detector and the
//! edge-line refinement, against the ground truth of the homography that made each image;
//! the whole cell closed through rendered images; bad input. The truth never comes from the
//! detector: it is the projection of the board's corners by the camera that rendered them.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use servod_cell::cell::{Cell, Role};
use servod_cell::monitor::Monitor;
use servod_cell::vision::{self, Board};
use servod_sim::scenario::Scenario;
use servod_testkit::output_within;

static N: AtomicU32 = AtomicU32::new(0);

/// The closed cells judge frames by their age (servod's 100 ms frame timeout) and the
/// accuracy study renders hundreds of images: on two cores, run alongside each other, the
/// cells' frames come too late. These tests take turns.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn my_turn() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

fn servod_vision(args: &[&str]) -> Output {
    output_within(
        Command::new(vision::servod_vision())
            .args(args)
            .env("SERVOD_PYTHON", servod_tests::python())
            .env("SERVOD_BIN", servod_cell::cell::binary("servod")),
        Duration::from_secs(120),
    )
}

fn board_file() -> PathBuf {
    vision::shipped_board_file()
}

/// `"key": number` from servod-vision's JSON, after `after`.
fn num_after(text: &str, after: &str, key: &str) -> f64 {
    let at = text.find(after).unwrap_or_else(|| panic!("{after} in {text}"));
    let rest = &text[at..];
    let k = rest
        .find(&format!("\"{key}\": "))
        .unwrap_or_else(|| panic!("{key} after {after}"))
        + key.len()
        + 4;
    rest[k..]
        .split([',', '}', '\n'])
        .next()
        .unwrap()
        .trim()
        .parse()
        .unwrap()
}

#[test]
fn detected_corners_are_within_the_claimed_accuracy_of_the_ground_truth() {
    let _turn = my_turn();
    let out = servod_vision(&[
        "accuracy",
        "--target",
        board_file().to_str().unwrap(),
        "--images",
        "400",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    eprintln!("{text}");
    for cond in [
        "sharp",
        "blur 0.5 px",
        "blur 1 px",
        "noise 2 grey",
        "blur 1 px + noise 2",
    ] {
        let at = format!("\"{cond}\"");
        assert!(num_after(&text, &at, "images") >= 50.0, "{cond}");
        let sv = &text[text.find(&at).unwrap()..];
        let rms = num_after(sv, "servod_vision", "rms_px");
        let max = num_after(sv, "servod_vision", "max_px");
        let cv_rms = num_after(sv, "cv2_aruco_subpix", "rms_px");
        assert!(rms <= 0.15 && max <= 0.5, "{cond}: rms {rms} max {max}");
        assert!(
            rms < cv_rms,
            "{cond}: not better than cv2.aruco's own refinement ({rms} vs {cv_rms})"
        );
        assert_eq!(num_after(sv, "servod_vision", "wrong_order"), 0.0, "{cond}");
        assert_eq!(num_after(sv, "servod_vision", "missed_corners"), 0.0, "{cond}");
    }
    // Beyond the claimed range (docs/vision.md gives the figures): every corner found and
    // in order, and still better than cv2.aruco's refinement.
    for cond in [
        "tilt 60 + blur 1.5 px + noise 3",
        "point-sampled",
        "point-sampled + noise 2",
    ] {
        let at = format!("\"{cond}\"");
        let sv = &text[text.find(&at).unwrap_or_else(|| panic!("{cond}"))..];
        assert!(
            num_after(sv, "servod_vision", "rms_px") < num_after(sv, "cv2_aruco_subpix", "rms_px"),
            "{cond}"
        );
        assert_eq!(num_after(sv, "servod_vision", "wrong_order"), 0.0, "{cond}");
        assert_eq!(num_after(sv, "servod_vision", "missed_corners"), 0.0, "{cond}");
    }
}

fn vision_cell(dir: &Path, occlude: Option<&str>) -> (Scenario, Cell, Monitor) {
    let target = board_file();
    let scenario = vision::Target::load(&target).unwrap().scenario();
    let prefix = format!(
        "vision-test/{}/{}",
        std::process::id(),
        N.fetch_add(1, Ordering::SeqCst)
    );
    let mut cell = Cell::new(&scenario, dir, &prefix).unwrap();
    cell.use_vision(&target, 0.5, 1.0).unwrap();
    if let Some(o) = occlude {
        cell.extra[Role::Tracker as usize].extend(["--occlude".to_string(), o.to_string()]);
    }
    let monitor = Monitor::new(&cell.services, scenario.target.len()).unwrap();
    cell.start(Role::Robot).unwrap();
    cell.start(Role::Tracker).unwrap();
    cell.start(Role::Servod).unwrap();
    (scenario, cell, monitor)
}

/// Polls until every point is within 0.5 px of the goal for a full second; calls `each`
/// on every poll.
fn converge(m: &mut Monitor, s: &Scenario, limit: Duration, mut each: impl FnMut(&Monitor)) -> bool {
    let t0 = Instant::now();
    let mut since: Option<Instant> = None;
    while t0.elapsed() < limit {
        m.poll();
        each(m);
        match m.pixel_error(s) {
            Some(e) if e < 0.5 => {
                if since.get_or_insert_with(Instant::now).elapsed() >= Duration::from_secs(1) {
                    return true;
                }
            }
            _ => since = None,
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    false
}

#[test]
fn the_cell_converges_through_rendered_images_with_coarse_calibration() {
    let _turn = my_turn();
    let dir = tempfile::tempdir().unwrap();
    let (s, mut cell, mut m) = vision_cell(dir.path(), None);
    assert_ne!(s.camera, s.servod_camera, "coarse calibration");
    let ok = converge(&mut m, &s, Duration::from_secs(90), |_| {});
    assert!(
        ok,
        "no convergence; tracker log:\n{}\nservod log:\n{}",
        cell.log(Role::Tracker, 1),
        cell.log(Role::Servod, 1)
    );
    let st = m.last_status.unwrap();
    assert_eq!(st.frame_publishers, 1);
    // Frames all along (the braking λ converges in 3–5 s at 12–25 fps; at 10 fps on a
    // contended host, 39 frames of 40 seen).
    assert!(
        st.frames_used >= 25 && st.frames_used as f64 >= 0.9 * st.frames_seen as f64,
        "{st:?}"
    );
    let exits = cell.stop_all();
    assert!(exits.iter().all(|e| e.is_some_and(|e| e.success())), "{exits:?}");
    // servod-vision's closing account: every frame servod used was one it published, held
    // for the sim camera's latency after its capture, which its own processing is not.
    let log = cell.log(Role::Tracker, 1);
    let t = servod_cell::vision::TrackerSummary::from_log(&log).unwrap_or_else(|| panic!("no summary:\n{log}"));
    eprintln!("the vision cell's tracker: {t:?}");
    assert!(t.frames >= st.frames_used, "{t:?} {st:?}");
    assert!(
        t.latency_ms > 0.0 && t.capture_to_publish_ms_p50 >= t.latency_ms,
        "{t:?}"
    );
    assert!(
        t.processing_ms_p50 < t.latency_ms && t.detection_ms_p50 <= t.processing_ms_p50,
        "{t:?}"
    );
}

#[test]
fn a_hidden_tag_drops_out_of_the_mask_and_the_run_still_converges() {
    let _turn = my_turn();
    let dir = tempfile::tempdir().unwrap();
    // Tag id 1 (points 4-7) hidden from 1.5 s to 2.5 s after the tracker starts.
    let (s, cell, mut m) = vision_cell(dir.path(), Some("1:1.5:1.0"));
    let (mut hidden_frames, mut used_while_hidden) = (0u32, None::<(u64, u64)>);
    let ok = converge(&mut m, &s, Duration::from_secs(90), |m| {
        if let (Some(f), Some(st)) = (m.last_frame, m.last_status) {
            if f.valid_mask == 0xFFFF & !0x00F0 {
                hidden_frames += 1;
                let e = used_while_hidden.get_or_insert((st.frames_used, st.frames_used));
                e.1 = st.frames_used;
            }
        }
    });
    assert!(
        ok,
        "no convergence after the occlusion:\n{}",
        cell.log(Role::Tracker, 1)
    );
    assert!(hidden_frames > 0, "the tag never dropped out of the mask");
    let (first, last) = used_while_hidden.unwrap();
    assert!(last > first, "servod did not servo on the remaining twelve points");
}

#[test]
fn recorded_images_go_through_detect_and_servod_replay() {
    let _turn = my_turn();
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path().join("images");
    std::fs::create_dir(&images).unwrap();
    // Three images of the board from known poses, and their true corners (from the renderer's
    // homography, not from the detector).
    let script = format!(
        r#"
import sys, json, numpy as np, cv2
from servod_py.vision.board import Board
from servod_py.vision.sim import Renderer, intrinsics, plane_homography, apply_homography
b = Board.load({board:?})
img, to_px = b.render(8.0)
r = Renderer(img, to_px, (640, 480))
k = intrinsics(812.0, 795.0, 0.0, 331.0, 247.0)
truth = []
for i, (x, z, roll) in enumerate([(0.02, -0.6, 0.1), (0.04, -0.65, 0.2), (0.06, -0.7, 0.3)]):
    rot = cv2.Rodrigues(np.array([0.1, 0.0, roll]))[0]
    h = plane_homography(k, rot, rot @ np.array([x, 0.0, z]), np.eye(4))
    cv2.imwrite({out:?} + f"/frame{{i:03d}}.png", r.render(h, blur_px=0.5, noise_grey=1.0, rng=np.random.default_rng(i)))
    truth.append(apply_homography(h, b.corners()).ravel().tolist())
print(json.dumps(truth))
"#,
        board = board_file().to_str().unwrap(),
        out = images.to_str().unwrap()
    );
    let made = Command::new(servod_tests::python())
        .args(["-c", &script])
        .output()
        .unwrap();
    assert!(made.status.success(), "{}", String::from_utf8_lossy(&made.stderr));
    let truth: Vec<Vec<f64>> = String::from_utf8(made.stdout)
        .unwrap()
        .trim()
        .trim_start_matches("[[")
        .trim_end_matches("]]")
        .split("], [")
        .map(|r| r.split(", ").map(|v| v.parse().unwrap()).collect())
        .collect();
    let csv = dir.path().join("frames.csv");
    let out = servod_vision(&[
        "detect",
        "--target",
        board_file().to_str().unwrap(),
        "--images",
        images.to_str().unwrap(),
        "--frames-out",
        csv.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = std::fs::read_to_string(&csv).unwrap();
    let rows: Vec<&str> = text.lines().collect();
    assert!(rows[0].starts_with("seq,stamp_ns,u0,v0,u1,v1,") && rows[0].ends_with("u15,v15"));
    assert_eq!(rows.len(), 4);
    for (row, want) in rows[1..].iter().zip(&truth) {
        let v: Vec<f64> = row.split(',').skip(2).map(|x| x.parse().unwrap()).collect();
        let worst = v.iter().zip(want).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(worst < 0.3, "detected vs true corners: {worst} px");
    }
    // The CSV is servod's replay input as it is.
    let board = Board::load(&board_file()).unwrap();
    let cfg = dir.path().join("servod.ron");
    std::fs::write(
        &cfg,
        vision::scenario(&board)
            .servod_config(servod::config::ServicesSection::under("a"))
            .unwrap(),
    )
    .unwrap();
    let replay = Command::new(servod_cell::cell::binary("servod"))
        .args([
            "replay",
            "--config",
            cfg.to_str().unwrap(),
            "--frames",
            csv.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(replay.status.success(), "{}", String::from_utf8_lossy(&replay.stderr));
    let cmds = String::from_utf8(replay.stdout).unwrap();
    assert_eq!(cmds.lines().count(), 4, "{cmds}");
    assert!(
        cmds.lines()
            .skip(1)
            .all(|l| l.ends_with(",ok") || l.ends_with(",saturated")),
        "{cmds}"
    );
}

#[test]
fn teach_writes_the_detected_corners_of_the_current_view_and_keeps_a_backup() {
    let dir = tempfile::tempdir().unwrap();
    let board = Board::load(&board_file()).unwrap();
    let scenario = vision::scenario(&board);
    let prefix = format!(
        "vision-teach/{}/{}",
        std::process::id(),
        N.fetch_add(1, Ordering::SeqCst)
    );
    let mut cell = Cell::new(&scenario, dir.path(), &prefix).unwrap();
    cell.use_vision(&board_file(), 0.0, 0.0).unwrap();
    cell.start(Role::Robot).unwrap(); // at rest at the initial pose: no commands
    let before = std::fs::read_to_string(&cell.config).unwrap();
    let sim = dir.path().join("vision-sim.json");
    let out = servod_vision(&[
        "teach",
        "--target",
        board_file().to_str().unwrap(),
        "--config",
        cell.config.to_str().unwrap(),
        "--source",
        "sim",
        "--sim",
        sim.to_str().unwrap(),
        "--state",
        &cell.services.state,
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let bak = std::fs::read_to_string(cell.config.with_extension("ron.bak")).unwrap();
    assert_eq!(bak, before);
    let taught = servod::config::load(&cell.config).unwrap();
    // The truth: the initial view's exact projection (the robot has not moved).
    let mut cam = scenario.true_camera(0);
    cam.imperfections = servod_sim::world::Imperfections::NONE;
    let want = cam.render(&scenario.initial.pose(), &scenario.world());
    for i in 0..16 {
        let d = (taught.controller.desired_px.xy[i] - want.xy[i]).norm();
        assert!(
            d < 0.3,
            "point {i}: taught {:?}, true {:?}",
            taught.controller.desired_px.xy[i],
            want.xy[i]
        );
    }
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn bad_input_is_refused_with_a_clear_error_and_nothing_is_written_or_published() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let tags = |t: &str| format!("(family: \"tag36h11\", tags: [{t}])");
    for (file, text, says) in [
        (
            "family.ron",
            "(family: \"tag99h99\", tags: [(id: 0, center: (0.0, 0.0), side: 0.08)])".to_string(),
            "unknown tag family",
        ),
        (
            "dup.ron",
            tags("(id: 3, center: (0.0, 0.0), side: 0.08), (id: 3, center: (0.2, 0.0), side: 0.08)"),
            "appears twice",
        ),
        (
            "overlap.ron",
            tags("(id: 0, center: (0.0, 0.0), side: 0.08), (id: 1, center: (0.05, 0.0), side: 0.08)"),
            "overlap",
        ),
    ] {
        let board = write(d, file, &text);
        let png = d.join(format!("{file}.png"));
        let out = servod_vision(&[
            "board",
            "--target",
            board.to_str().unwrap(),
            "--out",
            png.to_str().unwrap(),
        ]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{file}: {err}");
        assert!(err.contains(says), "{file}: {err}");
        assert!(!png.exists(), "{file}: an image was written");
    }
    // An unreadable image: detect fails and writes no CSV.
    let images = d.join("images");
    std::fs::create_dir(&images).unwrap();
    std::fs::write(images.join("broken.png"), b"not a png").unwrap();
    let csv = d.join("frames.csv");
    let out = servod_vision(&[
        "detect",
        "--target",
        board_file().to_str().unwrap(),
        "--images",
        images.to_str().unwrap(),
        "--frames-out",
        csv.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("broken.png") && err.contains("not a readable image"),
        "{err}"
    );
    assert!(!csv.exists());
    // A camera that cannot be opened: exit 2, and no publisher ever appeared on the frame service.
    let board = Board::load(&board_file()).unwrap();
    let frames = format!("vision-bad/{}/frames", std::process::id());
    let cfg = write(
        d,
        "servod.ron",
        &vision::scenario(&board)
            .servod_config(servod::config::ServicesSection {
                frames: frames.clone(),
                ..servod::config::ServicesSection::under("vision-bad")
            })
            .unwrap(),
    );
    let out = servod_vision(&[
        "run",
        "--target",
        board_file().to_str().unwrap(),
        "--config",
        cfg.to_str().unwrap(),
        "--source",
        "v4l2:97",
        "--duration",
        "2",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("cannot open v4l2 source 97"), "{err}");
    let node = servod_ipc::ports::node("vision-bad-check").unwrap();
    let svc =
        servod_ipc::ports::latest_value_service::<ipc_types::FeatureFrame>(&node, &frames, Duration::from_secs(1))
            .unwrap();
    assert_eq!(servod_ipc::ports::publisher_count(&svc), 0);
}
