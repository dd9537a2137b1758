//! The Python ctypes mirrors (`clients/python/servod_py/messages.py`) against the Rust wire
//! types, field by field: name, offset and size, as Python itself reports them.

use std::mem::{offset_of, size_of_val};
use std::process::Command;

use ipc_types::{DriverHealth, FeatureFrame, RobotState, VelocityCommand};

macro_rules! fields {
    ($t:ty, $v:expr, $($f:ident),+) => {
        vec![$((stringify!($f).to_string(), offset_of!($t, $f), size_of_val(&$v.$f))),+]
    };
}

fn python_layout() -> String {
    let out = servod_testkit::output_within(
        Command::new(servod_tests::python()).args(["-m", "servod_py.messages"]),
        std::time::Duration::from_secs(120),
    );
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

/// `[["name", offset, size], ...]` of one type in the JSON the script prints.
fn python_fields(json: &str, type_name: &str) -> Vec<(String, usize, usize)> {
    let key = format!("\"{type_name}\": [");
    let at = json
        .find(&key)
        .unwrap_or_else(|| panic!("{type_name} missing from {json}"))
        + key.len();
    let body = &json[at..at + json[at..].find("]]").expect("end of list") + 1];
    body.split("], [")
        .map(|f| {
            let f = f.trim_matches(|c| c == '[' || c == ']');
            let mut parts = f.split(", ");
            let name = parts.next().unwrap().trim_matches('"').to_string();
            let off = parts.next().unwrap().parse().unwrap();
            let size = parts.next().unwrap().parse().unwrap();
            (name, off, size)
        })
        .collect()
}

#[test]
fn python_mirrors_match_the_rust_layout_field_by_field() {
    let json = python_layout();
    let f = FeatureFrame::default();
    let rust_frame = fields!(
        FeatureFrame,
        f,
        seq,
        capture_stamp_ns,
        publish_stamp_ns,
        valid_mask,
        point_count,
        reserved,
        points
    );
    assert_eq!(python_fields(&json, "servod::FeatureFrame"), rust_frame);
    let c = VelocityCommand {
        seq: 0,
        frame_seq: 0,
        stamp_ns: 0,
        valid_until_ns: 0,
        screw: [0.0; 6],
        error_norm: 0.0,
        status: 0,
        screw_frame: 0,
        reserved: [0; 6],
    };
    let rust_command = fields!(
        VelocityCommand,
        c,
        seq,
        frame_seq,
        stamp_ns,
        valid_until_ns,
        screw,
        error_norm,
        status,
        screw_frame,
        reserved
    );
    assert_eq!(python_fields(&json, "servod::VelocityCommand"), rust_command);
    let r = RobotState::default();
    let rust_state = fields!(
        RobotState,
        r,
        seq,
        stamp_ns,
        position,
        orientation,
        twist,
        last_command_seq,
        camera_in_flange_translation,
        camera_in_flange_rotation,
        body,
        reserved
    );
    assert_eq!(python_fields(&json, "servod::RobotState"), rust_state);
    let h = DriverHealth::default();
    let rust_health = fields!(
        DriverHealth,
        h,
        seq,
        stamp_ns,
        pid,
        cycles,
        late_cycles,
        missed_periods,
        commands_accepted,
        commands_refused,
        reflexes,
        recoveries,
        faults,
        motions,
        state,
        limits_frame,
        reserved,
        limit_point,
        max_linear,
        max_angular,
        max_linear_accel,
        max_angular_accel,
        max_validity_ns,
        max_age_ns
    );
    assert_eq!(python_fields(&json, "servod::DriverHealth"), rust_health);
}
