//! The real cell's safety faults for `servo-bench soak --cell franka-sim`: a
//! second driver started by mistake, and a reload during a stop ramp. Each is judged on
//! what the processes decided and did: exit codes and messages, servod's Status, the arm's
//! measured motion.

use std::io::Read;
use std::process::Stdio;
use std::time::{Duration, Instant};

use ipc_types::status_code;
use servod_cell::cell::Role;

use rand::rngs::StdRng;

use super::soak_rig::{retarget, Rig};

/// A second bridge started with the running one's own command line: it must refuse (exit
/// 2, "another subscriber") before it touches the robot, and servod must never have seen
/// two drivers follow its commands.
pub(super) fn second_driver(rig: &mut Rig) -> anyhow::Result<(String, bool)> {
    rig.poll();
    let seen = |rig: &Rig| {
        rig.monitor
            .last_status
            .map(|s| s.status_counts[status_code::SECOND_DRIVER as usize])
    };
    let before = seen(rig);
    let mut child = rig
        .cell
        .command(Role::Robot)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()?;
    let ended = servod::command_line::wait_or_kill(&mut child, Duration::from_secs(30));
    let mut said = String::new();
    if let Some(mut e) = child.stderr.take() {
        let _ = e.read_to_string(&mut said);
    }
    std::thread::sleep(Duration::from_millis(300)); // a Status or two after it
    rig.poll();
    let code = ended.status.and_then(|s| s.code());
    let ok = code == Some(2)
        && said.contains("another subscriber")
        && seen(rig) == before
        && rig.monitor.last_status.is_some_and(|s| s.command_subscribers == 1);
    Ok((
        format!(
            "a second bridge started by mistake: exit {code:?}, {}; servod saw one driver throughout",
            if said.contains("another subscriber") {
                "\"another subscriber\""
            } else {
                "without the reason"
            }
        ),
        ok,
    ))
}

/// The tracker frozen (SIGSTOP) mid-motion and, about 50 ms into servod's stale ramp, a
/// reload with ten times the stop time: servod's command (Status `last_screw`) must never
/// grow again from the reload on, and the arm must come to rest within the longer ramp and
/// the follower's stop. The original file is restored and reloaded afterwards.
pub(super) fn reload_mid_ramp(
    rig: &mut Rig,
    rng: &mut StdRng,
    follower_stop_s: f64,
    margin_s: f64,
) -> anyhow::Result<(String, bool)> {
    let original = std::fs::read_to_string(&rig.cell.config)?;
    let mut file = servod::config::ConfigFile::from_ron(&original, &rig.cell.config)?;
    let (timeout_ms, stop_ms) = (file.safety.frame_timeout_ms, file.safety.stop_time_ms);
    file.safety.stop_time_ms = (10.0 * stop_ms).min(5000.0);
    let longer = file.safety.stop_time_ms;
    // Mid-motion, so that the ramp stops something: a new start, servod driving the arm.
    retarget(rig, rng)?;
    let moving = rig.moving(Duration::from_secs(15));
    let (tracker, servod) = (rig.cell.pid(Role::Tracker), rig.cell.pid(Role::Servod));
    let (Some(tracker), Some(servod)) = (tracker, servod) else {
        anyhow::bail!("the tracker or servod is not running");
    };
    // The reloads this servod has accepted so far, by a Status of its own.
    let alive = rig.servod_alive(servod_ipc::clock::now_ns(), Duration::from_secs(20));
    let reloads = rig.monitor.last_status.map_or(0, |s| s.reloads);
    std::fs::write(&rig.cell.config, file.to_ron())?;
    // SAFETY: kill(2) on our own children.
    unsafe { libc::kill(tracker as i32, libc::SIGSTOP) };
    std::thread::sleep(Duration::from_secs_f64((timeout_ms + 50.0) * 1e-3));
    let reloaded = Instant::now();
    unsafe { libc::kill(servod as i32, libc::SIGHUP) };
    // servod's decisions, Status by Status, until its command is zero; then the arm's rest.
    let (mut last_seq, mut last_norm, mut grew) = (0u64, f64::INFINITY, false);
    let mut accepted = false;
    let bound = (timeout_ms + longer) * 1e-3 + follower_stop_s + margin_s;
    let limit = Duration::from_secs_f64(bound + 5.0);
    while reloaded.elapsed() < limit && !(accepted && last_norm == 0.0) {
        rig.poll();
        if let Some(s) = rig
            .monitor
            .last_status
            .filter(|s| s.pid == u64::from(servod) && s.seq != last_seq && s.reloads > reloads)
        {
            accepted = true;
            let norm = s.last_screw.iter().map(|x| x * x).sum::<f64>().sqrt();
            grew |= norm > last_norm + 1e-12;
            (last_seq, last_norm) = (s.seq, norm);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let rest = rig.time_to_rest(reloaded, limit);
    std::fs::write(&rig.cell.config, &original)?;
    unsafe { libc::kill(servod as i32, libc::SIGHUP) };
    unsafe { libc::kill(tracker as i32, libc::SIGCONT) };
    let ok = moving && alive && accepted && !grew && rest.is_some_and(|r| r <= bound);
    Ok((
        format!(
            "a reload to a {longer:.0} ms stop time mid-ramp: accepted {accepted}, the command grew {grew}, \
             at rest in {:.2} s (bound {bound:.2} s)",
            rest.unwrap_or(f64::NAN)
        ),
        ok,
    ))
}
