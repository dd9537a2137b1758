//! Human-readable views of servod's `Status` (for servoctl and the demo).

use ipc_types::{histogram, rt_flags, status_code, Status};
use servod::cycle::status::{Reason, StatusCode, REASON_COUNT};

const HIST_NAMES: [&str; histogram::COUNT] = ["wake-up latency", "compute", "frame age", "publish→send", "period"];

/// Name of a status code.
pub fn status_name(code: u8) -> &'static str {
    StatusCode::from_u8(code).map_or("unknown", |c| c.as_str())
}

/// One line: what an operator glances at.
pub fn one_line(s: &Status) -> String {
    format!(
        "{:>9} cycles {:>6.0} Hz  ‖e‖ {:>9.3e}  {:<13} frames {}/{}  overruns {}  listeners {}  wake p99 {:.0} µs",
        s.cycles,
        s.loop_rate_hz,
        s.error_norm,
        status_name(s.last_status),
        s.frames_used,
        s.frames_seen,
        s.overruns,
        s.command_subscribers,
        s.percentiles_ns[histogram::WAKEUP_LATENCY][2] as f64 / 1e3
    )
}

/// The percentile table of every histogram, µs.
pub fn stats_table(s: &Status) -> String {
    let mut out = format!(
        "{:<16} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>10}\n",
        "µs", "p50", "p90", "p99", "p99.9", "p99.99", "max", "samples"
    );
    for (k, name) in HIST_NAMES.iter().enumerate() {
        let p = s.percentiles_ns[k];
        out += &format!("{:<16}", name);
        for v in p {
            out += &format!(" {:>9.1}", v as f64 / 1e3);
        }
        out += &format!(" {:>10}\n", s.histogram_counts[k]);
    }
    out
}

/// Everything in a Status, as text.
pub fn full(s: &Status) -> String {
    let mut out = format!(
        "servod pid {}  up {:.1} s  config {:016x}  rt: fifo={} mlock={} pinned={} idle-limited={}\n",
        s.pid,
        s.uptime_ns as f64 / 1e9,
        s.config_hash,
        s.rt_flags & rt_flags::FIFO != 0,
        s.rt_flags & rt_flags::MEMORY_LOCKED != 0,
        s.rt_flags & rt_flags::PINNED != 0,
        s.rt_flags & rt_flags::IDLE_LIMITED != 0
    );
    out += &format!(
        "loop: {} cycles at {:.1} Hz, {} overruns ({} slots skipped; {} in the last interval)\n",
        s.cycles, s.loop_rate_hz, s.overruns, s.missed_slots, s.interval_overruns
    );
    out += &format!(
        "frames: {} seen, {} used, {} seq gaps; command subscribers: {}{}\n",
        s.frames_seen,
        s.frames_used,
        s.seq_gaps,
        s.command_subscribers,
        if s.command_subscribers == 0 {
            "  (nobody receives the commands)"
        } else {
            ""
        }
    );
    out += &format!(
        "publishers: frames {}, commands {} (each service admits exactly one)\n",
        s.frame_publishers, s.command_publishers
    );
    out += &format!(
        "last: status {}, ‖e‖ {:.4e}, reference point {}, {}, screw [{}]\n",
        status_name(s.last_status),
        s.error_norm,
        s.reference_point,
        normal_star(s),
        s.last_screw
            .iter()
            .map(|v| format!("{v:+.4}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    out += &compensation_line(s);
    out += &fusion_line(s);
    let codes: Vec<String> = (0..status_code::COUNT)
        .map(|i| format!("{}={}", status_name(i as u8), s.status_counts[i]))
        .collect();
    out += &format!("commands: {}\n", codes.join(" "));
    let reasons: Vec<String> = (0..REASON_COUNT)
        .filter(|&i| s.reason_counts[i] > 0)
        .map(|i| format!("{}={}", Reason::name_of(i), s.reason_counts[i]))
        .collect();
    out += &format!(
        "rejected: {}\n",
        if reasons.is_empty() {
            "none".to_string()
        } else {
            reasons.join(" ")
        }
    );
    if s.rt_flags & rt_flags::ALLOCATIONS_COUNTED != 0 {
        out += &format!(
            "loop-thread allocations: heap {}, pool {}\n",
            s.rt_heap_allocations, s.rt_pool_allocations
        );
    }
    out += &format!("reloads: {} accepted, {} refused\n", s.reloads, s.reloads_refused);
    out += &format!(
        "driver limits: {} ({} commands scaled to them)\n",
        ipc_types::driver_limits::NAMES
            .get(s.driver_limits as usize)
            .unwrap_or(&"unknown value"),
        s.driver_limited
    );
    out += &stats_table(s);
    out
}

/// Where n* comes from and, when it is learned, how well it is known:
/// "n* from learned (±0.41°)".
pub fn normal_star(s: &Status) -> String {
    use ipc_types::normal_star_source::{LEARNED, LEARNING, NAMES};
    let source = NAMES.get(s.normal_star_source as usize).unwrap_or(&"?");
    let known = match s.normal_star_source {
        LEARNED | LEARNING if s.normal_star_sigma_rad.is_finite() => {
            format!(" (±{:.2}°)", s.normal_star_sigma_rad.to_degrees())
        }
        LEARNING => " (not yet known)".to_string(),
        _ => String::new(),
    };
    format!("n* from {source}{known}")
}

/// How the last command's frame was brought to now, and what robot states were refused.
pub fn compensation_line(s: &Status) -> String {
    use ipc_types::{compensation_source, robot_reject};
    let source = compensation_source::NAMES
        .get(s.compensation_source as usize)
        .unwrap_or(&"?");
    let refused: Vec<String> = (0..robot_reject::NAMES.len())
        .filter(|&i| s.robot_rejects[i] > 0)
        .map(|i| format!("{}={}", robot_reject::NAMES[i], s.robot_rejects[i]))
        .collect();
    let last = match s.last_robot_reject {
        0 => String::new(),
        k => format!(
            ", last refused: {}",
            robot_reject::NAMES.get(k as usize - 1).unwrap_or(&"?")
        ),
    };
    format!(
        "frame age compensated: {source}, {:.1} ms; robot states used {}, refused {}{last}\n",
        s.compensated_age_ns as f64 / 1e6,
        s.robot_states_used,
        if refused.is_empty() {
            "none".to_string()
        } else {
            refused.join(" ")
        },
    )
}

/// What the frame fusion did: "frames fused: 812 of 930, last at 0.20; d* 0.612 m ±5.0 %".
pub fn fusion_line(s: &Status) -> String {
    let d_star = if s.d_star_m > 0.0 {
        format!("d* {:.3} m ±{:.1} %", s.d_star_m, 100.0 * s.d_star_relative)
    } else {
        "d* not yet shown by the motion".to_string()
    };
    format!(
        "frames fused: {} of {}, last at {:.2}; {d_star}\n",
        s.frames_fused, s.frames_used, s.frame_weight
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::normal_star_source::{LEARNED, LEARNING, PRIOR};

    #[test]
    fn the_status_says_where_n_star_comes_from_and_how_well_it_is_known() {
        let mut s = Status {
            normal_star_source: LEARNED,
            normal_star_sigma_rad: 0.41f64.to_radians(),
            ..Status::default()
        };
        assert!(full(&s).contains("n* from learned (±0.41°)"), "{}", full(&s));
        s.normal_star_source = LEARNING;
        s.normal_star_sigma_rad = f64::INFINITY;
        assert_eq!(normal_star(&s), "n* from learning (not yet known)");
        s.normal_star_source = PRIOR;
        s.normal_star_sigma_rad = 0.0;
        assert_eq!(normal_star(&s), "n* from prior");
    }

    #[test]
    fn the_status_says_how_many_frames_were_fused_and_what_d_star_the_motion_showed() {
        let mut s = Status {
            frames_used: 930,
            ..Status::default()
        };
        assert_eq!(
            fusion_line(&s),
            "frames fused: 0 of 930, last at 1.00; d* not yet shown by the motion\n"
        );
        (s.frames_fused, s.frame_weight, s.d_star_m, s.d_star_relative) = (812, 0.2, 0.6124, 0.05);
        assert!(
            full(&s).contains("frames fused: 812 of 930, last at 0.20; d* 0.612 m ±5.0 %"),
            "{}",
            full(&s)
        );
    }
}
