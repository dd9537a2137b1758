//! The reporter thread: everything the loop must not do. Merges the loop's histograms,
//! publishes `Status`, prints summaries (SIGUSR1, exit, `--verbose`), reloads the
//! configuration on SIGHUP, and drops what the loop retires.

use std::sync::atomic::Ordering;
use std::time::Duration;

use hdrhistogram::serialization::interval_log::{IntervalLogWriter, IntervalLogWriterBuilder, Tag};
use hdrhistogram::serialization::V2DeflateSerializer;
use hdrhistogram::Histogram;
use ipc_types::{histogram, Status};

use servod_ipc::ports;

use super::metrics::{buckets, new_histogram, percentiles, Interval};
use super::{RunOptions, Shared, RELOAD_ACCEPTED, RELOAD_NONE, RELOAD_REFUSED};
use crate::config::{self, Config};
use crate::cycle::status::{Reason, StatusCode, REASON_COUNT};

const NAMES: [&str; histogram::COUNT] = ["wake-up latency", "compute", "frame age", "publish→send", "period"];
/// Tags of the histograms in the HDR interval log.
pub const LOG_TAGS: [&str; histogram::COUNT] = histogram::NAMES;

struct Totals {
    hist: [Histogram<u64>; histogram::COUNT],
    status: Status,
}

pub(super) fn run(cfg: &Config, shared: &Shared, opts: &RunOptions) {
    let publisher = ports::node("servod-report")
        .and_then(|node| {
            let svc = ports::latest_value_service::<Status>(&node, &cfg.services.status, Duration::from_secs(3))?;
            let p = ports::publisher(&svc)?;
            Ok((node, svc, p))
        })
        .map_err(|e| eprintln!("servod: warning: no status service ({e}); status is only printed"))
        .ok();
    let mut totals = Totals {
        hist: std::array::from_fn(|_| new_histogram()),
        status: Status::default(),
    };
    totals.status.config_hash = cfg.hash;
    totals.status.pid = std::process::id() as u64;
    let mut started_ns = None;
    let mut last_print = std::time::Instant::now();
    let mut log_file = opts.histogram_log.as_ref().and_then(|p| {
        std::fs::File::create(p)
            .map_err(|e| eprintln!("servod: warning: histogram log {}: {e}", p.display()))
            .ok()
    });
    let mut serializer = V2DeflateSerializer::new();
    let mut log = log_file.as_mut().and_then(|f| {
        IntervalLogWriterBuilder::new()
            .add_comment("servod loop histograms, values in ns")
            .with_start_time(std::time::SystemTime::now())
            .begin_log_with(f, &mut serializer)
            .ok()
    });
    // systemd: READY once the loop runs; WATCHDOG pings only while its heartbeat advances,
    // so a hung loop lets systemd restart the service.
    let watchdog = sd_notify::watchdog_enabled();
    let (mut ready, mut last_ping, mut pinged_heartbeat) = (false, std::time::Instant::now(), 0u64);
    loop {
        let done = shared.loop_done.load(Ordering::Acquire);
        while let Some(iv) = shared.exchange.take() {
            absorb(&mut totals, &iv, &mut started_ns, shared);
            if let Some(w) = log.as_mut() {
                write_interval(w, &iv, started_ns.unwrap_or(0));
            }
            shared.exchange.give_back(iv);
            if let Some((_, _, p)) = &publisher {
                totals.status.seq += 1;
                let _ = p.send_copy(totals.status);
            }
        }
        let heartbeat = totals.status.cycles;
        if !ready && heartbeat > 0 {
            ready = true;
            let _ = sd_notify::notify(&[sd_notify::NotifyState::Ready]);
        }
        if let Some(period) = watchdog {
            if heartbeat > pinged_heartbeat && last_ping.elapsed() >= period / 3 {
                let _ = sd_notify::notify(&[sd_notify::NotifyState::Watchdog]);
                pinged_heartbeat = heartbeat;
                last_ping = std::time::Instant::now();
            }
        }
        if shared.hangup.swap(false, Ordering::AcqRel) && !reload(cfg, opts, shared) {
            totals.status.reloads_refused += 1;
        }
        match shared.reload_result.swap(RELOAD_NONE, Ordering::AcqRel) {
            RELOAD_ACCEPTED => {
                totals.status.reloads += 1;
                eprintln!("servod: reload accepted (gains, visibility, limits, timeouts)");
            }
            RELOAD_REFUSED => {
                totals.status.reloads_refused += 1;
                eprintln!(
                    "servod: reload refused: camera, target, law or hand-eye changed; restart servod to change them"
                );
            }
            _ => {}
        }
        drop(Shared::take_ptr(&shared.retired));
        if shared.dump.swap(false, Ordering::AcqRel) {
            print_summary(&totals);
        }
        if opts.verbose && last_print.elapsed() >= Duration::from_secs(1) {
            last_print = std::time::Instant::now();
            print_line(&totals.status);
        }
        if done {
            // `done` was read before the drain above, and the loop hands off its last
            // interval (with the `stopped` command) before setting it: nothing is left.
            let _ = sd_notify::notify(&[sd_notify::NotifyState::Stopping]);
            print_summary(&totals);
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn write_interval(w: &mut IntervalLogWriter<'_, '_, std::fs::File, V2DeflateSerializer>, iv: &Interval, start_ns: u64) {
    let begin = Duration::from_nanos(iv.span_ns.0.saturating_sub(start_ns));
    let length = Duration::from_nanos(iv.span_ns.1.saturating_sub(iv.span_ns.0));
    for (h, tag) in iv.hist.iter().zip(LOG_TAGS) {
        if !h.is_empty() {
            let _ = w.write_histogram(h, begin, length, Tag::new(tag));
        }
    }
}

fn absorb(t: &mut Totals, iv: &Interval, started_ns: &mut Option<u64>, shared: &Shared) {
    for (acc, h) in t.hist.iter_mut().zip(&iv.hist) {
        let _ = acc.add(h);
    }
    let s = &mut t.status;
    for (k, acc) in t.hist.iter().enumerate() {
        s.percentiles_ns[k] = percentiles(acc);
        s.histogram_counts[k] = acc.len();
        (s.bucket_counts[k], s.histogram_sums_ns[k]) = buckets(acc);
    }
    s.interval_cycles = iv.cycles;
    s.interval_overruns = iv.overruns;
    let span = iv.span_ns.1.saturating_sub(iv.span_ns.0);
    if iv.cycles > 1 && span > 0 {
        s.loop_rate_hz = (iv.cycles - 1) as f64 * 1e9 / span as f64;
    }
    s.rt_flags = shared.rt_flags.load(Ordering::Relaxed);
    if let Some(snap) = &iv.snapshot {
        let start = *started_ns.get_or_insert(iv.span_ns.0);
        s.stamp_ns = snap.now_ns;
        s.uptime_ns = snap.now_ns.saturating_sub(start);
        s.cycles = snap.cycles;
        s.overruns = snap.overruns;
        s.missed_slots = snap.missed_slots;
        s.frames_seen = snap.counters.frames_seen;
        s.frames_used = snap.counters.frames_used;
        s.seq_gaps = snap.counters.seq_gaps;
        s.command_subscribers = snap.command_subscribers;
        s.frame_publishers = snap.frame_publishers.min(255) as u8;
        s.command_publishers = snap.command_publishers.min(255) as u8;
        s.error_norm = snap.last.e_norm;
        s.last_status = snap.last.status as u8;
        s.reference_point = snap.last.reference_point;
        let p = snap.last.normal_prior;
        s.normal_star_source = {
            use ipc_types::normal_star_source::{LEARNED, LEARNED_REFUTED, LEARNING, NONE, PRIOR, PRIOR_REFUTED};
            match (p.in_use, p.learning, p.refuted) {
                (true, true, _) => LEARNED,
                (true, false, _) => PRIOR,
                (false, _, true) => PRIOR_REFUTED,
                (false, true, false) => LEARNING,
                (false, false, false) if p.relearned >= crate::core::step::RELEARN_AT_MOST => LEARNED_REFUTED,
                (false, false, false) => NONE,
            }
        };
        s.normal_star_sigma_rad = p.sigma_rad;
        s.compensation_source = snap.last.compensation.0 as u8;
        s.compensated_age_ns = snap.last.compensation.1;
        s.frames_fused = snap.counters.frames_fused;
        s.frame_weight = snap.last.fusion.weight;
        s.d_star_m = snap.last.fusion.d_star_m;
        s.d_star_relative = snap.last.fusion.d_star_relative;
        s.driver_limited = snap.counters.driver_limited;
        s.driver_limits = snap.last.driver_limits.code();
        s.robot_states_used = snap.motion.states_used;
        s.robot_rejects[..snap.motion.rejected.len()].copy_from_slice(&snap.motion.rejected);
        s.last_robot_reject = snap.motion.last_reject.map_or(0, |r| r as u8 + 1);
        s.last_screw.copy_from_slice(snap.last.screw.as_slice());
        s.status_counts.copy_from_slice(&snap.counters.status);
        s.reason_counts.copy_from_slice(&snap.counters.reasons);
        s.rt_heap_allocations = snap.allocations.heap;
        s.rt_pool_allocations = snap.allocations.pool;
        if snap.allocations.accounting {
            s.rt_flags |= ipc_types::rt_flags::ALLOCATIONS_COUNTED;
        }
    }
}

/// Reads the file again and hands it to the loop; `false` (refused, with the reason printed)
/// when it is invalid or changes a setting that only a restart applies.
fn reload(running: &Config, opts: &RunOptions, shared: &Shared) -> bool {
    match config::load(&opts.config_path) {
        Ok(new) => {
            if let Some(key) = running.fixed_setting_changed(&new) {
                eprintln!(
                    "servod: reload refused, keeping the running configuration: {key} changed, and it cannot change while servod runs; restart servod to change it"
                );
                return false;
            }
            // A reload still waiting is superseded by this one.
            drop(Shared::put_ptr(&shared.reload, Box::new(new)));
            true
        }
        Err(e) => {
            eprintln!("servod: reload refused, keeping the running configuration: {e}");
            false
        }
    }
}

fn print_line(s: &Status) {
    eprintln!(
        "servod: {} cycles, {:.0} Hz, {} overruns, frames {}/{} used, ‖e‖ {:.3e}, status {}, {} command subscriber(s), wake-up p99 {:.1} µs",
        s.cycles,
        s.loop_rate_hz,
        s.overruns,
        s.frames_used,
        s.frames_seen,
        s.error_norm,
        StatusCode::from_u8(s.last_status).map_or("?", |c| c.as_str()),
        s.command_subscribers,
        s.percentiles_ns[histogram::WAKEUP_LATENCY][2] as f64 / 1e3
    );
}

fn print_summary(t: &Totals) {
    let s = &t.status;
    eprintln!(
        "servod summary: {} cycles in {:.1} s, {} overruns ({} slots skipped), frames {} seen / {} used, {} seq gaps",
        s.cycles,
        s.uptime_ns as f64 / 1e9,
        s.overruns,
        s.missed_slots,
        s.frames_seen,
        s.frames_used,
        s.seq_gaps
    );
    eprintln!(
        "  {:<16} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>10}",
        "µs", "p50", "p90", "p99", "p99.9", "p99.99", "max", "samples"
    );
    for (k, name) in NAMES.iter().enumerate() {
        let p = s.percentiles_ns[k];
        eprintln!(
            "  {:<16} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>10}",
            name,
            p[0] as f64 / 1e3,
            p[1] as f64 / 1e3,
            p[2] as f64 / 1e3,
            p[3] as f64 / 1e3,
            p[4] as f64 / 1e3,
            p[5] as f64 / 1e3,
            s.histogram_counts[k]
        );
    }
    let codes: Vec<String> = StatusCode::ALL
        .iter()
        .map(|c| format!("{}={}", c.as_str(), s.status_counts[*c as usize]))
        .collect();
    eprintln!("  commands: {}", codes.join(" "));
    let reasons: Vec<String> = (0..REASON_COUNT)
        .filter(|&i| s.reason_counts[i] > 0)
        .map(|i| format!("{}={}", Reason::name_of(i), s.reason_counts[i]))
        .collect();
    if !reasons.is_empty() {
        eprintln!("  rejected: {}", reasons.join(" "));
    }
    if s.rt_flags & ipc_types::rt_flags::ALLOCATIONS_COUNTED != 0 {
        eprintln!(
            "  loop-thread allocations: {} from the heap, {} from the preallocated pool",
            s.rt_heap_allocations, s.rt_pool_allocations
        );
    }
}
