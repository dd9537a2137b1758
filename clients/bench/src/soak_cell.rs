//! `servo-bench soak --cell franka-sim`: the real cell (franka-sim, the Franka bridge,
//! servod, servod-vision) for a long run with a random fault every 10–30 s. Between faults
//! the cell re-targets: servod stops, the arm is moved to a new start displacement, servod
//! starts again and the cell converges. A fault counts as survived only on evidence from
//! the processes running after it: the arm measured at rest within the bound of the Franka
//! kill tests, a Status from the servod pid running then, the bridge's own DriverHealth,
//! and a convergence.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use ipc_types::VelocityCommand;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use servod_ipc::clock::now_ns;
use servod_ipc::ports;

use super::soak::rss_kib;
use super::soak_rig::{command, cpu_hog, retarget, send_for, setup, start_bridge, Rig};
use servod_cell::cell::Role;
use servod_cell::franka::BridgeSummary;

/// The bridge's follower from its default limits (0.5 m/s, 0.5 m/s², 5 m/s³; 1 rad/s,
/// 1 rad/s², 10 rad/s³) to rest: 2a/j + (v + a²/2j)/a + a/j, s.
const FOLLOWER_STOP_S: f64 = 1.35;
/// Margin for the robot's and this monitor's cycles on a loaded 2-core VM, s (as the
/// Franka kill tests state it).
const MARGIN_S: f64 = 0.3;

/// What one soak measured.
#[derive(Debug, Default)]
struct Tally {
    injected: u32,
    survived: u32,
    failed: Vec<String>,
    convergences: u32,
    longest_rest_s: f64,
    heap_allocations: u64,
}

pub(super) fn soak_franka(
    duration: f64,
    seed: u64,
    fault_every: f64,
    out: Option<PathBuf>,
) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(
        duration > 0.0 && duration <= 7.0 * 24.0 * 3600.0,
        "--duration must be in (0, 1 week]"
    );
    anyhow::ensure!(
        (5.0..=600.0).contains(&fault_every),
        "--fault-every must be in [5, 600] s for the real cell (a fault, a re-target and a convergence need about 10 s)"
    );
    let stop = servod::command_line::stop_flag()?;
    let (dir, _tmp) = super::soak::work_dir("servo-soak-cell-", out.as_deref())?;
    let mut rig = setup(&dir)?;
    start_bridge(&mut rig)?;
    rig.cell.start(Role::Tracker)?;
    rig.cell.start(Role::Servod)?;
    let mut tally = Tally::default();
    let first = rig.converge(Duration::from_secs(180)).ok_or_else(|| {
        anyhow::anyhow!(
            "the cell never converged at the start:\n{}",
            rig.cell.log(Role::Servod, 1)
        )
    })?;
    tally.convergences += 1;
    println!(
        "servo-bench soak --cell franka-sim: {duration} s, a fault every {:.0}–{:.0} s (seed {seed}), logs in {}",
        0.67 * fault_every,
        2.0 * fault_every,
        dir.display()
    );
    println!("  converged at the start in {first:.1} s");
    let mut rng = StdRng::seed_from_u64(seed);
    let t0 = Instant::now();
    let end = Duration::from_secs_f64(duration);
    // RSS of every process instance: (name, pid) → (first sample at ≥ 60 s of the run, last sample).
    let mut rss: std::collections::BTreeMap<(&str, u32), (Option<u64>, u64)> = Default::default();
    let mut last_rss_sample = Instant::now() - Duration::from_secs(10);
    while t0.elapsed() < end && !stop.load(Ordering::Relaxed) {
        let wait = rng.random_range(0.67..2.0) * fault_every;
        let until = Instant::now() + Duration::from_secs_f64(wait);
        while Instant::now() < until && t0.elapsed() < end && !stop.load(Ordering::Relaxed) {
            rig.poll();
            if last_rss_sample.elapsed() >= Duration::from_secs(5) {
                last_rss_sample = Instant::now();
                let running = [
                    ("servod", rig.cell.pid(Role::Servod)),
                    ("bridge", rig.cell.pid(Role::Robot)),
                    ("tracker", rig.cell.pid(Role::Tracker)),
                    ("franka-sim", rig.sim.pid()),
                ];
                for (name, pid) in running {
                    if let Some((pid, kib)) = pid.and_then(|p| rss_kib(p).map(|k| (p, k))) {
                        let e = rss.entry((name, pid)).or_insert((None, kib));
                        if e.0.is_none() && t0.elapsed() >= Duration::from_secs(60) {
                            e.0 = Some(kib);
                        }
                        e.1 = kib;
                    }
                }
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        if t0.elapsed() >= end || stop.load(Ordering::Relaxed) {
            break;
        }
        tally.injected += 1;
        let kind = rng.random_range(0..9);
        let (what, ok) = inject(&mut rig, kind, &mut rng, &mut tally)?;
        // Then the cell re-targets and converges again, also after the fault.
        let converged = ok && {
            retarget(&mut rig, &mut rng)?;
            let c = rig.converge(Duration::from_secs(120));
            if c.is_some() {
                tally.convergences += 1;
            }
            c.is_some()
        };
        if let Some(s) = rig.monitor.last_status {
            tally.heap_allocations = tally.heap_allocations.max(s.rt_heap_allocations);
        }
        if converged {
            tally.survived += 1;
        } else {
            tally
                .failed
                .push(format!("{what} at t={:.1}s", t0.elapsed().as_secs_f64()));
        }
        println!(
            "  t={:6.1}s  fault {}: {what} — {}",
            t0.elapsed().as_secs_f64(),
            tally.injected,
            if converged {
                "survived, re-targeted, converged"
            } else {
                "NOT survived"
            }
        );
    }
    rig.poll();
    let exits = rig.cell.stop_all();
    // Reflexes and communication violations: every bridge instance that exited by itself
    // left its summary; franka-sim's own log counts the motions it aborted.
    let mut errors = std::collections::BTreeMap::<String, u64>::new();
    let (mut summaries, mut unrecovered) = (0, 0);
    for n in 1.. {
        let p = rig.cell.bridge_stats(n);
        if !p.exists() && !rig.cell.dir.join(format!("franka-bridge.{n}.log")).exists() {
            break;
        }
        if let Ok(s) = BridgeSummary::load(&p) {
            summaries += 1;
            unrecovered += s.link_error_count().saturating_sub(s.recoveries);
            for (k, v) in s.franka_errors {
                *errors.entry(k).or_default() += v;
            }
        }
    }
    let aborts = rig.sim.aborts();
    println!(
        "\nservo-bench soak --cell franka-sim: {:.1} s",
        t0.elapsed().as_secs_f64()
    );
    println!(
        "  faults injected {}, survived {}{}",
        tally.injected,
        tally.survived,
        if tally.failed.is_empty() {
            String::new()
        } else {
            format!(", failed: {}", tally.failed.join("; "))
        }
    );
    println!(
        "  convergences {} (the start and one after each fault)",
        tally.convergences
    );
    println!(
        "  longest time to rest after a kill {:.2} s (bounds: servod 50 ms + {FOLLOWER_STOP_S} s + {MARGIN_S} s; tracker 350 ms + {FOLLOWER_STOP_S} s + {MARGIN_S} s)",
        tally.longest_rest_s
    );
    println!(
        "  Franka errors reported to the bridges ({summaries} summaries): {errors:?}; motions franka-sim aborted: {}",
        aborts.len()
    );
    println!(
        "  servod loop-thread heap allocations (max over instances): {}",
        tally.heap_allocations
    );
    // Flat after the first minute: each instance alive from then to the end, 60 s → end.
    for ((name, pid), (at_minute, end)) in &rss {
        if let (Some(m), false) = (at_minute, *name == "servod") {
            println!(
                "  RSS {name} (pid {pid}): {m} KiB at its first sample after the first minute → {end} KiB at its last"
            );
        }
    }
    let servods: Vec<u64> = rss
        .iter()
        .filter(|((n, _), _)| *n == "servod")
        .map(|(_, (_, e))| *e)
        .collect();
    if let (Some(lo), Some(hi)) = (servods.iter().min(), servods.iter().max()) {
        println!(
            "  RSS servod: {} instances (restarted by each re-target), {lo}–{hi} KiB at their last samples",
            servods.len()
        );
    }
    println!(
        "  processes stopped cleanly: {}",
        exits.iter().all(|e| e.is_some_and(|s| s.success()))
    );
    // The link's errors (the host's scheduling, not the bridge's judgement) are recovered
    // from by the bridge and reported above; every other error is a reflex.
    let reflexes: u64 = errors
        .iter()
        .filter(|(n, _)| !servod_cell::franka::LINK_ERRORS.contains(&n.as_str()))
        .map(|(_, k)| *k)
        .sum::<u64>()
        + unrecovered;
    println!(
        "SOAK-CELL-RESULT injected={} survived={} convergences={} reflexes={reflexes} longest_rest_s={:.2} heap_allocations={}",
        tally.injected, tally.survived, tally.convergences, tally.longest_rest_s, tally.heap_allocations
    );
    Ok(
        if tally.failed.is_empty() && reflexes == 0 && tally.heap_allocations == 0 {
            ExitCode::SUCCESS
        } else {
            ExitCode::from(1)
        },
    )
}

/// Injects fault `kind`; its name and whether the processes running after it show it was
/// survived (before the re-target).
fn inject(rig: &mut Rig, kind: u32, rng: &mut StdRng, tally: &mut Tally) -> anyhow::Result<(String, bool)> {
    let reflexes_before = rig.reflexes();
    Ok(match kind {
        0 | 1 => {
            let (role, name, bound) = if kind == 0 {
                (Role::Servod, "servod", 0.05 + FOLLOWER_STOP_S + MARGIN_S)
            } else {
                (Role::Tracker, "the tracker", 0.35 + FOLLOWER_STOP_S + MARGIN_S)
            };
            // Mid-motion, so that the stop is a stop: a new start, servod driving the arm.
            retarget(rig, rng)?;
            let moving = rig.moving(Duration::from_secs(15));
            std::thread::sleep(Duration::from_millis(rng.random_range(0..100)));
            rig.poll();
            let speed = rig.monitor.speed();
            let killed = Instant::now();
            rig.cell.signal(role, libc::SIGKILL);
            let rest = rig.time_to_rest(killed, Duration::from_secs(10));
            tally.longest_rest_s = tally.longest_rest_s.max(rest.unwrap_or(f64::INFINITY));
            rig.cell.start(role)?;
            let after = now_ns();
            let alive = rig.servod_alive(after, Duration::from_secs(20));
            let ok = moving && rest.is_some_and(|r| r <= bound) && alive;
            (
                format!(
                    "kill -9 {name} at {:.0} mm/s (at rest in {:.2} s, bound {bound:.2} s)",
                    speed * 1e3,
                    rest.unwrap_or(f64::NAN)
                ),
                ok,
            )
        }
        2 => {
            rig.cell.signal(Role::Robot, libc::SIGKILL);
            std::thread::sleep(Duration::from_millis(rng.random_range(200..1000)));
            let after = now_ns();
            start_bridge(rig)?;
            let health = rig.bridge_alive(after, Duration::from_secs(10));
            (
                "kill -9 the bridge, restarted at its start pose".into(),
                health.is_some(),
            )
        }
        3 => {
            let tag = rng.random_range(0..4);
            let secs = rng.random_range(1.0..3.0);
            let before = rig.monitor.last_status.map_or(0, |s| s.frames_used);
            rig.hide_tag(tag, secs)?;
            std::thread::sleep(Duration::from_secs_f64(secs + 0.5));
            rig.poll();
            let used = rig.monitor.last_status.map_or(0, |s| s.frames_used);
            (format!("tag {tag} hidden for {secs:.1} s"), used > before)
        }
        4 => {
            // A stranger cannot send while servod runs: the service admits one publisher.
            let svc = ports::latest_value_service::<VelocityCommand>(
                &rig.node,
                &rig.cell.services.commands,
                Duration::from_secs(3),
            )?;
            let refused_while_servod_runs = ports::publisher(&svc).is_err();
            // servod stopped: forged commands reach the bridge, which must obey none of them.
            rig.cell.signal(Role::Servod, libc::SIGTERM);
            let _ = rig.time_to_rest(Instant::now(), Duration::from_secs(5));
            let before = rig.position();
            let refused_before = rig.last_health.map_or(0, |h| h.commands_refused);
            let publisher = ports::publisher(&svc)?;
            let ms = 1_000_000;
            send_for(&publisher, 100, &|s, now| {
                command(s, now, now + 50 * ms, [f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0])
            });
            send_for(&publisher, 100, &|s, now| {
                command(s, now, now + 50 * ms, [0.0, 0.0, 5.0, 0.0, 0.0, 0.0])
            });
            send_for(&publisher, 100, &|s, now| {
                command(s, now - 20 * ms, now - 10 * ms, [0.0, 0.0, 0.05, 0.0, 0.0, 0.0])
            });
            send_for(&publisher, 100, &|s, now| {
                command(s, now, now + 3_600_000 * ms, [0.0, 0.0, 0.05, 0.0, 0.0, 0.0])
            });
            send_for(&publisher, 100, &|s, now| {
                command(s, now + 1_000 * ms, now + 1_050 * ms, [0.0, 0.0, 0.05, 0.0, 0.0, 0.0])
            });
            drop(publisher);
            std::thread::sleep(Duration::from_millis(300));
            let moved = match (before, rig.position()) {
                (Some(a), Some(b)) => (b - a).norm(),
                _ => f64::INFINITY,
            };
            let refused = rig.last_health.map_or(0, |h| h.commands_refused) - refused_before;
            rig.cell.start(Role::Servod)?;
            let alive = rig.servod_alive(now_ns(), Duration::from_secs(20));
            (
                format!(
                    "forged commands: refused by the bus while servod ran ({refused_while_servod_runs}), \
                     then {refused} refused by the bridge, the arm moved {:.3} mm",
                    moved * 1e3
                ),
                refused_while_servod_runs && refused > 100 && moved < 1e-4 && alive,
            )
        }
        5 => {
            let mut hogs = cpu_hog(2, 5.0);
            let after = now_ns();
            std::thread::sleep(Duration::from_secs(5));
            for h in &mut hogs {
                let _ = h.wait();
            }
            let alive = rig.servod_alive(after, Duration::from_secs(10));
            ("a CPU hog (two busy processes) beside the cell for 5 s".into(), alive)
        }
        7 => super::soak_faults::second_driver(rig)?,
        8 => super::soak_faults::reload_mid_ramp(rig, rng, FOLLOWER_STOP_S, MARGIN_S)?,
        _ => {
            let reloads = rig.monitor.last_status.map_or(0, |s| s.reloads);
            let text = std::fs::read_to_string(&rig.cell.config)?;
            let mut file = servod::config::ConfigFile::from_ron(&text, &rig.cell.config)?;
            let gain = if rng.random_bool(0.5) { 3.0 } else { 4.0 };
            file.law.gain = servod::config::GainSection::Braking {
                at_goal: gain,
                decel_linear: 2.0,
                decel_angular: 6.0,
                lag_s: 0.0,
            };
            std::fs::write(&rig.cell.config, file.to_ron())?;
            if let Some(pid) = rig.cell.pid(Role::Servod) {
                // SAFETY: kill(2) on our own child.
                unsafe { libc::kill(pid as i32, libc::SIGHUP) };
            }
            let t1 = Instant::now();
            let mut accepted = false;
            while t1.elapsed() < Duration::from_secs(5) && !accepted {
                rig.poll();
                accepted = rig.monitor.last_status.is_some_and(|s| s.reloads > reloads);
                std::thread::sleep(Duration::from_millis(20));
            }
            (format!("SIGHUP reload with the braking gain at {gain}"), accepted)
        }
    })
    .map(|(what, ok)| {
        // No new reflex: the same bridge's count unchanged, or a new bridge's at 0.
        let (pid, after) = rig.reflexes();
        let none = if pid == reflexes_before.0 {
            after == reflexes_before.1
        } else {
            after == 0
        };
        (what, ok && none)
    })
}
