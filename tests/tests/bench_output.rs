//! servo-bench's files as other tools read them: `summary.csv` is CSV a standard reader
//! splits into the same 8 columns on every row, whatever the series names hold.

use std::process::Command;

#[test]
fn servo_bench_latency_writes_a_summary_every_csv_reader_splits_into_8_columns() {
    let dir = tempfile::tempdir().unwrap();
    let out = servod_testkit::output_within(
        Command::new(servod_cell::cell::binary("servo-bench")).args([
            "latency",
            "--duration",
            "1",
            "--no-cyclictest",
            "--pings",
            "1000",
            "--spin-us",
            "0",
            "--out",
            dir.path().to_str().unwrap(),
        ]),
        std::time::Duration::from_secs(60),
    );
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let mut rdr = csv::ReaderBuilder::new()
        .flexible(true)
        .from_path(dir.path().join("summary.csv"))
        .unwrap();
    let header = rdr.headers().unwrap().clone();
    assert_eq!(
        header.iter().collect::<Vec<_>>(),
        ["series", "p50", "p90", "p99", "p99.9", "p99.99", "max", "samples"]
    );
    let rows: Vec<csv::StringRecord> = rdr.records().map(|r| r.unwrap()).collect();
    assert!(rows.len() >= 9, "{rows:?}");
    for r in &rows {
        assert_eq!(r.len(), 8, "{r:?}");
        for v in r.iter().skip(1) {
            assert!(v.parse::<f64>().is_ok_and(|x| x.is_finite()), "{r:?}");
        }
    }
    // A name with a comma came through whole.
    assert!(
        rows.iter()
            .any(|r| &r[0] == "timer: frame publish → command read, polling"),
        "{rows:?}"
    );
}
