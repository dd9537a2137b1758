//! A short soak: the chain at 1 kHz for 30 s with faults injected at random times
//! (kill -9 and restart of tracker and servod, robot driver restarts, frame dropouts, 2 %
//! corrupt frames). `servo-bench soak` stops by itself and reports a result line.

use std::process::Command;

#[test]
fn thirty_seconds_of_faults_are_all_survived() {
    // 30 s of soak; the deadline leaves room for start-up and the final report.
    let out = servod_testkit::output_within(
        Command::new(servod_cell::cell::binary("servo-bench")).args([
            "soak",
            "--duration",
            "30",
            "--fault-every",
            "3",
            "--seed",
            "7",
        ]),
        std::time::Duration::from_secs(120),
    );
    let text = String::from_utf8_lossy(&out.stdout);
    eprintln!("{text}");
    let line = text
        .lines()
        .find(|l| l.starts_with("SOAK-RESULT"))
        .unwrap_or_else(|| panic!("no result line\n{}", String::from_utf8_lossy(&out.stderr)));
    let field = |k: &str| -> f64 {
        line.split_whitespace()
            .find_map(|kv| kv.strip_prefix(&format!("{k}=")))
            .unwrap_or_else(|| panic!("{k} in {line}"))
            .parse()
            .unwrap()
    };
    assert!(out.status.success(), "a fault was not survived: {line}");
    assert!(field("injected") >= 4.0, "{line}");
    assert_eq!(field("survived"), field("injected"));
    assert_eq!(field("heap_allocations"), 0.0);
    // The robot's own stop: 100 ms command age at most, then braking from ≤ 0.8 rad/s at 3 rad/s².
    assert!(field("longest_unguarded_ms") < 100.0 + 400.0, "{line}");
    assert!(field("cycles") > 20_000.0, "{line}");
}
