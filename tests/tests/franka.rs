//! The Franka cell, for real: franka-sim (libfranka's network protocol, MuJoCo physics) on
//! 127.0.0.1, servod's Franka bridge through pylibfranka, servod, and servod-vision rendering
//! the board from the simulated FR3's flange camera — separate processes over iceoryx2 and
//! TCP/UDP. The arm's motion is judged on the poses the robot measures (O_T_EE through the
//! bridge's RobotState), its errors on what the robot itself reported to the bridge.
//!
//! libfranka always connects to port 1337, so these tests take turns.

use std::time::{Duration, Instant};

use servod_cell::cell::Role;
use servod_cell::vision;
use servod_tests::franka_cell::{bridge_summary, converge, franka_cell, time_to_rest, until, ONE_AT_A_TIME};

#[test]
fn the_cell_converges_from_30_cm_and_40_degrees_three_runs_of_three() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // The displacement, from the scenario's own poses.
    let board = vision::Board::load(&vision::shipped_board_file()).unwrap();
    let s = vision::scenario(&board);
    let d = s.initial.pose().inverse() * s.desired.pose();
    let (metres, degrees) = (d.translation.vector.norm(), d.rotation.angle().to_degrees());
    assert!(metres >= 0.30 && degrees >= 40.0, "{metres} m, {degrees}°");
    assert!(
        s.servod_camera != s.camera && s.d_star_guess != 0.6,
        "the calibration is not coarse"
    );
    for run_no in 1..=3 {
        let dir = tempfile::tempdir().unwrap();
        let mut run = franka_cell(dir.path(), &format!("converge-{run_no}"), true);
        // The claim is convergence, not its time (the demo measures that): franka-sim runs
        // at a quarter of real time on a contended 2-core machine.
        let t = converge(&mut run, 120.0);
        let status = run.monitor.last_status;
        let summary = bridge_summary(&mut run);
        let logs = format!("{}\n{}", run.cell.log(Role::Robot, 1), run.cell.log(Role::Servod, 1));
        assert!(t.is_some(), "run {run_no} did not converge\n{logs}");
        if let Err(e) = summary.no_reflex() {
            panic!("run {run_no}: {e}");
        }
        // servod kept its flange twists within the limits the bridge published (the end
        // effector's speed, 10 cm off the flange): the bridge refused none of them.
        assert_eq!(
            status.map(|s| s.driver_limits),
            Some(ipc_types::driver_limits::APPLIED),
            "run {run_no}: {status:?}"
        );
        for reason in ["over_limit", "validity_too_long"] {
            assert_eq!(
                summary.refused.get(reason).copied().unwrap_or(0),
                0,
                "run {run_no}: {summary:?}"
            );
        }
        eprintln!(
            "run {run_no}: converged at {:.1} s; bridge {} cycles, own work p50 {:.0} µs p99 {:.0} µs max {:.0} µs, {} late",
            t.unwrap(),
            summary.cycles,
            summary.callback_us_p50,
            summary.callback_us_p99,
            summary.callback_us_max,
            summary.late_cycles
        );
    }
}

#[test]
fn killing_servod_or_the_tracker_stops_the_arm_smoothly_and_a_restart_converges() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let mut run = franka_cell(dir.path(), "kill", true);
    // The bridge's stop from speed v with its follower still accelerating at up to a: bring
    // the acceleration to zero (a / j, gaining a² / 2j of speed), ramp to −a (a / j), brake,
    // ramp back (a / j): at most 2a/j + (v + a²/2j) / a. Its defaults: a = 0.5 m/s²,
    // j = 5 m/s³; 1 rad/s², 10 rad/s³ for the rotation (the same a/j of 0.1 s).
    let stop_bound = |v: f64, w: f64| 0.2 + (v / 0.5 + 0.05).max(w / 1.0 + 0.05);
    for (role, before_robot_sees_it) in [(Role::Servod, 0.05), (Role::Tracker, 0.15 + 0.2)] {
        // Mid-motion: wait until the bridge drives the camera at 50 mm/s or more.
        assert!(
            until(&mut run.monitor, Duration::from_secs(30), |m| m.speed() > 0.05),
            "{role:?}: the arm never moved"
        );
        // What the bridge is sending (its RobotState carries its own output).
        let t = run.monitor.last_state.unwrap().twist;
        let (v, w) = (
            (t[0] * t[0] + t[1] * t[1] + t[2] * t[2]).sqrt(),
            (t[3] * t[3] + t[4] * t[4] + t[5] * t[5]).sqrt(),
        );
        // franka-sim runs slower than real time when the machine is busy, and the bridge's
        // stop takes robot cycles: the bound is in robot time, turned into wall time by
        // franka-sim's pace over the stop itself (robot states: one every 4 robot cycles,
        // the bridge's motion lasting past the rest).
        let (seq0, kill) = (run.monitor.last_state.map_or(0, |s| s.seq), Instant::now());
        run.cell.signal(role, libc::SIGKILL);
        let rest = time_to_rest(&mut run.monitor, Duration::from_secs(10));
        let robot_s = run.monitor.last_state.map_or(0, |s| s.seq).saturating_sub(seq0) as f64 * 0.004;
        let rtf = (robot_s / kill.elapsed().as_secs_f64()).clamp(0.05, 2.0);
        // + 0.3 s: the 100 ms rest window and franka-sim's joint servo settling after the
        // last command.
        let bound = (before_robot_sees_it + stop_bound(v, w) + 0.3) / rtf.min(1.0);
        eprintln!("{role:?}: franka-sim at {rtf:.2}× real time over the stop");
        assert!(
            rest.is_some_and(|t| t <= bound),
            "{role:?} killed at {v:.3} m/s: at rest after {rest:?} s, bound {bound:.2} s"
        );
        eprintln!(
            "{role:?} killed at {v:.3} m/s, {w:.3} rad/s: the arm was at rest {:.2} s later (bound {bound:.2} s)",
            rest.unwrap()
        );
        if role == Role::Servod {
            // The bridge ends its motion by itself once no valid command came for its idle
            // time and its follower is at rest; a servod restarted before that would only
            // continue the motion (the arm measured at rest can precede the follower's own
            // rest by a few tens of ms).
            let t0 = std::time::Instant::now();
            while !run.cell.log(Role::Robot, 1).contains("motion 1 finished") && t0.elapsed() < Duration::from_secs(5) {
                std::thread::sleep(Duration::from_millis(10));
            }
            assert!(
                run.cell.log(Role::Robot, 1).contains("motion 1 finished"),
                "the bridge did not end its motion without servod\n{}",
                run.cell.log(Role::Robot, 1)
            );
        }
        run.cell.start(role).unwrap();
        if role == Role::Servod {
            // Enough progress to know the cell works again; the full convergence follows
            // after the tracker's turn.
            assert!(
                until(&mut run.monitor, Duration::from_secs(30), |m| m.speed() > 0.02),
                "no motion after servod's restart"
            );
        }
    }
    let t = converge(&mut run, 120.0);
    let summary = bridge_summary(&mut run);
    assert!(
        t.is_some(),
        "no convergence after the restarts\n{}",
        run.cell.log(Role::Robot, 1)
    );
    summary.no_reflex().unwrap();
    assert!(summary.motions >= 2, "the bridge never ended a motion: {summary:?}");
}

/// `servo-bench soak --cell franka-sim` for 60 s (the 600 s run is a benchmark, README): a
/// fault every 10–30 s through the real path, each survived on evidence from the processes
/// running after it, the cell converging again each time, no Franka error, and a loop
/// without heap allocations.
#[test]
fn the_real_cell_survives_a_60_s_soak_with_faults() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let out = tempfile::tempdir().unwrap();
    let o = servod_testkit::output_within(
        std::process::Command::new(servod_cell::cell::binary("servo-bench"))
            .args([
                "soak",
                "--cell",
                "franka-sim",
                "--duration",
                "60",
                "--seed",
                "3",
                "--out",
            ])
            .arg(out.path()),
        Duration::from_secs(600),
    );
    let text = String::from_utf8_lossy(&o.stdout).to_string();
    eprintln!("{text}");
    assert!(o.status.success(), "{text}\n{}", String::from_utf8_lossy(&o.stderr));
    let result = text
        .lines()
        .find_map(|l| l.strip_prefix("SOAK-CELL-RESULT "))
        .expect("the soak's result line");
    let field = |k: &str| -> f64 {
        result
            .split_whitespace()
            .find_map(|kv| kv.strip_prefix(&format!("{k}=")))
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("{k} in {result}"))
    };
    assert!(field("injected") >= 2.0, "{result}");
    assert_eq!(field("survived"), field("injected"), "{result}");
    assert_eq!(field("convergences"), field("injected") + 1.0, "{result}");
    assert_eq!(field("reflexes"), 0.0, "{result}");
    assert_eq!(field("heap_allocations"), 0.0, "{result}");
}
