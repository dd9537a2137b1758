//! The vision cell through a distorting lens (k1 = −0.3): servod-vision renders the board
//! through the lens, and with the camera file it undistorts the tag edges before fitting
//! them, so that servod gets the ideal pinhole image. It must then converge as fast as the
//! same cell through a pinhole camera; without the undistortion it does worse. The truth
//! is the simulated robot's camera pose against the desired pose, never what the tracker
//! reports.

use std::path::Path;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

use servod_cell::cell::{Cell, Role};
use servod_cell::monitor::Monitor;
use servod_cell::vision::{self, Board};
use servod_sim::scenario::Scenario;
use servod_sim::world::Lens;

static N: AtomicU32 = AtomicU32::new(0);

/// A webcam-like barrel distortion.
const LENS: Lens = Lens { k1: -0.3, ..Lens::NONE };

/// Every run at one frame rate the tracker sustains with the lens on this machine, so
/// that the runs differ by the lens and its handling, not by the renderer's cost.
const FPS: &str = "8";

#[derive(Clone, Copy, PartialEq, Debug)]
enum Handling {
    /// The camera file given: points undistorted, the goal the ideal image.
    Undistorted,
    /// No camera file; the goal taught through the same lens.
    RawGoalThroughLens,
    /// No camera file; the goal the ideal image (taught with the camera file, which was
    /// then left out of the tracker's command line).
    RawIdealGoal,
}

struct Run {
    settled_s: Option<f64>,
    /// At the end: the largest point error through the lens (px) and the camera's
    /// distance from the desired position (mm).
    final_px: f64,
    final_mm: f64,
}

fn run(dir: &Path, lens: Lens, handling: Handling, limit: Duration) -> Run {
    let board = Board::load(&vision::shipped_board_file()).unwrap();
    let scenario = Scenario {
        lens,
        ..vision::scenario(&board)
    };
    let prefix = format!("lens-test/{}/{}", std::process::id(), N.fetch_add(1, Ordering::SeqCst));
    let mut cell = Cell::new(&scenario, dir, &prefix).unwrap();
    cell.use_vision(&vision::shipped_board_file(), 0.5, 1.0).unwrap();
    // One law for every cell compared, the demo's: the claim is the lens's.
    cell.use_law(Scenario::demo_law()).unwrap();
    match handling {
        Handling::Undistorted => cell.undistort_with_true_camera().unwrap(),
        Handling::RawGoalThroughLens => {}
        Handling::RawIdealGoal => {
            let ideal = Scenario {
                lens: Lens::NONE,
                ..scenario.clone()
            };
            std::fs::write(&cell.config, ideal.servod_config(cell.services.section()).unwrap()).unwrap();
        }
    }
    cell.extra[Role::Tracker as usize].extend(["--fps".to_string(), FPS.to_string()]);
    let mut m = Monitor::new(&cell.services, scenario.target.len()).unwrap();
    cell.start(Role::Robot).unwrap();
    cell.start(Role::Tracker).unwrap();
    cell.start(Role::Servod).unwrap();
    // Timed from servod's first frame: the tracker's start-up (which computes the lens's
    // map for the renderer) is not the servoing's time.
    m.wait_until(Duration::from_secs(30), |m| {
        m.last_status.is_some_and(|s| s.frames_used > 0)
    })
    .expect("servod uses a first frame");
    let settled_s = m.settle(&scenario, 0.5, limit);
    if settled_s.is_none() {
        eprintln!("{handling:?}: tracker log:\n{}", cell.log(Role::Tracker, 1));
    }
    m.poll();
    let final_px = m.pixel_error(&scenario).unwrap_or(f64::NAN);
    let final_mm = m.camera_pose().map_or(f64::NAN, |p| {
        1e3 * (p.translation.vector - scenario.desired.pose().translation.vector).norm()
    });
    if handling == Handling::Undistorted {
        let log = cell.log(Role::Tracker, 1);
        let named = log.contains("camera file") && (lens == Lens::NONE || log.contains("undistorting"));
        assert!(
            named,
            "the tracker's log names the camera file and what it does:\n{log}"
        );
    }
    cell.stop_all();
    Run {
        settled_s,
        final_px,
        final_mm,
    }
}

#[test]
fn through_a_distorting_lens_the_undistorted_cell_converges_as_fast_and_without_undistortion_it_does_worse() {
    let limit = Duration::from_secs(60);
    let dirs: Vec<_> = (0..8).map(|_| tempfile::tempdir().unwrap()).collect();
    // Three runs of each, in turns, and the best of each: a burst of the shared machine's
    // load lands in one run (a CI run saw 1.24× where 1.03–1.04× is usual).
    let (mut pinhole, mut undistorted) = (Vec::new(), Vec::new());
    for k in 0..3 {
        let dir = [dirs[0].path(), dirs[4].path(), dirs[6].path()][k];
        pinhole.push(run(dir, Lens::NONE, Handling::Undistorted, limit));
        let dir = [dirs[1].path(), dirs[5].path(), dirs[7].path()][k];
        undistorted.push(run(dir, LENS, Handling::Undistorted, limit));
    }
    let best = |runs: &[Run], what: &str| {
        runs.iter()
            .map(|r| r.settled_s.expect(what))
            .fold(f64::INFINITY, f64::min)
    };
    let t0 = best(&pinhole, "the pinhole cell converges to 0.5 px");
    let t1 = best(&undistorted, "the undistorted cell converges to 0.5 px");
    let undistorted = &undistorted[0];
    eprintln!(
        "pinhole: {t0:.2} s; k1 = {}, undistorted: {t1:.2} s ({:.2}×), final {:.2} px, {:.2} mm",
        LENS.k1,
        t1 / t0,
        undistorted.final_px,
        undistorted.final_mm
    );
    // 1.00–1.04× on an idle machine; a contended one (franka-sim at a quarter of real time
    // the same hour) gave 1.11×, so the bound leaves room for the machine, not the lens:
    // without the undistortion the goal is not reached at all (below). Both renderers warp
    // only the board's box: while the pinhole's did and the lens's still remapped the whole
    // frame (75 ms against 40), the lens cell's older frames gave 1.09–1.40×.
    assert!(
        t1 <= 1.25 * t0,
        "through the lens {t1:.2} s, through a pinhole {t0:.2} s"
    );

    // Without the undistortion, a goal taught with the camera file (ideal) is never
    // reached: the lens moves every corner by up to a few pixels.
    let ideal_goal = run(
        dirs[2].path(),
        LENS,
        Handling::RawIdealGoal,
        Duration::from_secs_f64(2.0 * t0 + 5.0),
    );
    eprintln!(
        "raw points, ideal goal: {} after {:.0} s: {:.2} px, {:.2} mm from the desired pose",
        ideal_goal
            .settled_s
            .map_or("not converged".to_string(), |t| format!("converged in {t:.2} s")),
        2.0 * t0 + 5.0,
        ideal_goal.final_px,
        ideal_goal.final_mm
    );
    assert!(
        ideal_goal.settled_s.is_none() && ideal_goal.final_px > 0.5,
        "{:?}",
        ideal_goal.settled_s
    );
    // A goal taught through the same lens is reached (the image matches only at the
    // desired pose), but the distorted points are not a homography of the goal's on the
    // way: reported, for the README.
    let lens_goal = run(dirs[3].path(), LENS, Handling::RawGoalThroughLens, limit);
    eprintln!(
        "raw points, goal through the lens: {}, final {:.2} px, {:.2} mm",
        lens_goal
            .settled_s
            .map_or("not converged".to_string(), |t| format!("{t:.2} s ({:.2}×)", t / t0)),
        lens_goal.final_px,
        lens_goal.final_mm
    );
}
