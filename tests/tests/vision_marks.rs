//! The paper's own features through images, as a user's cell would see them: servod-vision
//! renders twelve white marks on three plates from the robot's camera pose and tracks their
//! centres of gravity from seeds in the first image; servod steers with the non-planar law.
//! Rendering and tracking twelve marks takes 40-50 ms a frame on a 2-core machine: while
//! the tracker ran at Nice=10, two busy loops beside it left it 1-2 fps and servod rightly
//! refused its frames as too old, so the test was kept out of the default run. At its
//! unit's Nice=-5 it converged in 4.9-5.0 s in six runs of six beside two busy loops. It
//! used to fail now and then on an idle machine too: marks
//! crossing by parallax were re-acquired on a neighbour's blob, and servod refused the
//! swapped points; the tracker's projective-camera check mends that (test_marks.py).

use std::time::{Duration, Instant};

use servod_cell::cell::{Cell, Role};
use servod_cell::monitor::Monitor;
use servod_cell::vision;

/// The paper's own features through images: twelve white marks on three planes (the
/// virtual plane through marks 0, 1, 2), the Table I displacement, coarse calibration,
/// rendered plates tracked by their centres of gravity from seeds in the first image.
#[test]
fn the_cell_converges_on_twelve_marks_on_three_planes_through_rendered_images() {
    let dir = tempfile::tempdir().unwrap();
    let target = vision::shipped_marks_file();
    let s = vision::Target::load(&target).unwrap().scenario();
    let mut cell = Cell::new(&s, dir.path(), &format!("vision-marks-test/{}", std::process::id())).unwrap();
    cell.use_vision(&target, 0.5, 1.0).unwrap();
    let mut m = Monitor::new(&cell.services, s.target.len()).unwrap();
    cell.start(Role::Robot).unwrap();
    cell.start(Role::Tracker).unwrap();
    cell.start(Role::Servod).unwrap();
    assert!(s.plane_points.is_some() && s.target.iter().any(|p| p.2 != 0.0));
    let t0 = Instant::now();
    // Every point within 0.5 px for a full second.
    let ok = m.settle(&s, 0.5, Duration::from_secs(90)).is_some();
    assert!(
        ok,
        "no convergence; servod's last status: {}\ntracker log:\n{}",
        m.last_status.map_or("none".into(), |st| format!(
            "code {} ‖e‖ {:.3e}, commands per code {:?}, frames rejected per reason {:?}, frames {}/{}",
            st.last_status, st.error_norm, st.status_counts, st.reason_counts, st.frames_used, st.frames_seen
        )),
        cell.log(Role::Tracker, 1),
    );
    eprintln!("twelve marks through images: converged to 0.5 px in {:?}", t0.elapsed());
    let st = m.last_status.unwrap();
    assert!(st.frames_used > 40, "{st:?}");
    assert_eq!(st.rt_heap_allocations, 0);
    let exits = cell.stop_all();
    assert!(exits.iter().all(|e| e.is_some_and(|e| e.success())), "{exits:?}");
}
