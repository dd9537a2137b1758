//! Unit tests of metrics.rs.

use super::*;
use std::sync::Mutex;

fn instance(cell: &str, service: &str, health: Option<&str>) -> Instance {
    Instance {
        cell: cell.into(),
        status_service: service.into(),
        driver_health: health.map(Into::into),
        servod_config: "x.ron".into(),
    }
}

/// The value of the sample `name{labels}` in `text` (labels as written, in order).
fn sample(text: &str, series: &str) -> Option<f64> {
    text.lines()
        .find_map(|l| l.strip_prefix(series).and_then(|rest| rest.strip_prefix(' ')))
        .map(|v| v.trim().parse().unwrap())
}

#[test]
fn a_status_becomes_labelled_families_with_cumulative_buckets() {
    let mut s = Status {
        seq: 3,
        frames_used: 41,
        last_status: status_code::CONVERGED,
        ..Status::default()
    };
    s.reason_counts[3] = 2;
    // 10 frame ages: 4 at or below 40 ms, 9 at or below 100 ms, 1 above 500 ms.
    let k = histogram::FRAME_AGE;
    for (i, b) in histogram::BUCKET_BOUNDS_NS.iter().enumerate() {
        s.bucket_counts[k][i] = match *b {
            b if b < 40_000_000 => 0,
            b if b < 100_000_000 => 4,
            _ => 9,
        };
    }
    s.histogram_counts[k] = 10;
    s.histogram_sums_ns[k] = 2_000_000_000;
    let board: Board = Arc::new(Mutex::new(vec![
        View::default(),
        View {
            status: watch::Seen {
                last: Some(s),
                changed_at: Some(Instant::now()),
                connected: true,
            },
            ..View::default()
        },
    ]));
    let instances = Arc::new(vec![
        instance("a", "a/status", None),
        instance("b", "b/status", Some("b/health")),
    ]);
    let text = render(Arc::new(Exporter::new(instances, board, Duration::from_secs(1)))).unwrap();
    let b = r#"cell="b",service="b/status""#;
    assert_eq!(
        sample(&text, r#"servod_status_fresh{cell="a",service="a/status"}"#),
        Some(0.0)
    );
    assert_eq!(sample(&text, &format!("servod_status_fresh{{{b}}}")), Some(1.0));
    assert_eq!(sample(&text, &format!("servod_frames_used_total{{{b}}}")), Some(41.0));
    assert_eq!(
        sample(&text, &format!(r#"servod_status{{{b},status="converged"}}"#)),
        Some(1.0)
    );
    assert_eq!(
        sample(&text, &format!(r#"servod_status{{{b},status="ok"}}"#)),
        Some(0.0)
    );
    assert_eq!(
        sample(
            &text,
            &format!(r#"servod_frames_rejected_total{{{b},reason="too_few_points"}}"#)
        ),
        Some(2.0)
    );
    let bucket = |le: &str| sample(&text, &format!(r#"servod_frame_age_seconds_bucket{{{b},le="{le}"}}"#));
    assert_eq!(bucket("0.02"), Some(0.0));
    assert_eq!(bucket("0.04"), Some(4.0));
    assert_eq!(bucket("0.08"), Some(4.0));
    assert_eq!(bucket("0.1"), Some(9.0));
    assert_eq!(bucket("0.5"), Some(9.0));
    assert_eq!(bucket("+Inf"), Some(10.0));
    assert_eq!(
        sample(&text, &format!("servod_frame_age_seconds_count{{{b}}}")),
        Some(10.0)
    );
    assert_eq!(
        sample(&text, &format!("servod_frame_age_seconds_sum{{{b}}}")),
        Some(2.0)
    );
    // Instance a has no Status yet: only its freshness; b's driver never spoke.
    assert!(!text.contains(r#"servod_frames_used_total{cell="a""#));
    assert_eq!(
        sample(&text, r#"servod_driver_fresh{cell="b",service="b/health"}"#),
        Some(0.0)
    );
    assert!(!text.contains("servod_driver_reflexes_total"));
}
