//! servod-exporter next to a running demo cell, scraped by a real Prometheus server: what
//! Prometheus's own HTTP API reports while the cell converges, when servod is killed and
//! when it comes back; several servod instances behind one exporter; the dashboard's and
//! the rules' metric names against a real scrape.

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::time::{Duration, Instant, SystemTime};

use ipc_types::histogram;
use servod_cell::cell::{Cell, Role};
use servod_cell::monitor::Monitor;
use servod_sim::scenario::Scenario;
use servod_tests::prometheus::{exporter, http_get, sample_value, Prometheus};

const SCRAPE: Duration = Duration::from_secs(1);

fn deploy() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy")
}

fn now_unix() -> f64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

/// The series name of every sample in an exposition.
fn sample_names(exposition: &str) -> BTreeSet<String> {
    exposition
        .lines()
        .filter(|l| !l.starts_with('#') && !l.is_empty())
        .map(|l| l.split(['{', ' ']).next().unwrap().to_string())
        .collect()
}

/// Every `servod_…` identifier in `text`.
fn servod_names(text: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let b = text.as_bytes();
    let mut i = 0;
    while let Some(at) = text[i..].find("servod_") {
        let start = i + at;
        let mut end = start;
        while end < b.len() && (b[end].is_ascii_alphanumeric() || b[end] == b'_') {
            end += 1;
        }
        let before_ok = start == 0 || !(b[start - 1].is_ascii_alphanumeric() || b[start - 1] == b'_');
        if before_ok {
            out.insert(text[start..end].to_string());
        }
        i = end;
    }
    out
}

#[test]
fn prometheus_follows_the_cell_through_convergence_a_kill_and_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    // Without pixel noise ‖e‖ settles under the tolerance and the status stays converged,
    // so a scrape every second cannot miss it.
    let scenario = Scenario {
        noise_px: 0.0,
        ..Scenario::default_demo()
    };
    let prefix = format!("exporter-test/{}/a", std::process::id());
    let mut cell = Cell::new(&scenario, dir.path(), &prefix).unwrap();
    let mut monitor = Monitor::new(&cell.services, scenario.target.len()).unwrap();
    let health = cell.services.health.clone();
    let (_exporter, exporter_addr) = exporter(dir.path(), &[(&cell.config, Some(&health))]);
    let rules = deploy().join("prometheus/servod-alerts.yml");
    let prom = Prometheus::start(dir.path(), &[exporter_addr], SCRAPE, &[&rules]);
    let sel = format!("{{service=\"{}\"}}", cell.services.status);
    let status_code = format!("servod_status_code{sel}");

    // Before servod runs, the exporter reports it as not fresh.
    let s = prom
        .wait_for(&format!("servod_status_fresh{sel}"), Duration::from_secs(10), |v| {
            v == 0.0
        })
        .expect("freshness 0 before servod starts");
    assert_eq!(s.labels["cell"], "servod");
    cell.start(Role::Robot).unwrap();
    cell.start(Role::Tracker).unwrap();
    cell.start(Role::Servod).unwrap();

    // Frames used increase, the status goes through ok to converged.
    let used = format!("servod_frames_used_total{sel}");
    let first = prom
        .wait_for(&used, Duration::from_secs(30), |v| v > 0.0)
        .expect("frames used");
    let later = prom
        .wait_for(&used, Duration::from_secs(10), |v| v > first.value)
        .expect("frames used increasing");
    eprintln!(
        "frames used: {} then {} ({:.1} s apart)",
        first.value,
        later.value,
        later.time - first.time
    );
    prom.wait_for(&status_code, Duration::from_secs(60), |v| v == 1.0)
        .unwrap_or_else(|| {
            panic!(
                "no converged status; scraped {:?}; servod log:\n{}",
                prom_range_values(&prom, &status_code),
                cell.log(Role::Servod, 1)
            )
        });
    // The timeline as Prometheus stored it (one point per scrape): ok before converged.
    let codes: Vec<f64> = prom_range_values(&prom, &status_code);
    let first_ok = codes.iter().position(|&c| c == 0.0);
    let first_converged = codes.iter().position(|&c| c == 1.0);
    eprintln!("status codes scraped: {codes:?}");
    assert!(
        matches!((first_ok, first_converged), (Some(o), Some(c)) if o < c),
        "ok then converged: {codes:?}"
    );

    // The frame-age histogram's count equals servod's own, within a scrape interval: servod's
    // counts over the last 2.5 s, then Prometheus's newest sample, then servod's again.
    let mut history: Vec<(Instant, u64)> = Vec::new();
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_millis(2500) {
        monitor.poll();
        if let Some(st) = monitor.last_status {
            history.push((Instant::now(), st.histogram_counts[histogram::FRAME_AGE]));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let asked = Instant::now();
    let in_prom = prom
        .one(&format!("servod_frame_age_seconds_count{sel}"))
        .expect("frame age count");
    monitor.wait_until(Duration::from_millis(300), |_| false);
    let after = monitor.last_status.expect("servod's status").histogram_counts[histogram::FRAME_AGE];
    let oldest_allowed = asked - SCRAPE - Duration::from_millis(200);
    let before = history
        .iter()
        .rev()
        .find(|(t, _)| *t <= oldest_allowed)
        .map(|(_, c)| *c)
        .expect("a status older than a scrape interval");
    eprintln!(
        "frame-age count: Prometheus {}, servod's Status {before} a scrape interval before the query, {after} after",
        in_prom.value
    );
    assert!(
        before as f64 <= in_prom.value && in_prom.value <= after as f64,
        "Prometheus {} outside servod's [{before}, {after}]",
        in_prom.value
    );

    // The dashboard and the rules name only metrics the exporter serves.
    let (_, exposition) = http_get(exporter_addr, "/metrics").unwrap();
    let served = sample_names(&exposition);
    for file in ["grafana/servod-dashboard.json", "prometheus/servod-alerts.yml"] {
        let text = std::fs::read_to_string(deploy().join(file)).unwrap();
        if file.ends_with(".json") {
            serde_json::from_str::<serde_json::Value>(&text).expect("the dashboard is JSON");
        }
        let named = servod_names(&text);
        assert!(named.len() >= 5, "{file}: {named:?}");
        let unknown: Vec<&String> = named.iter().filter(|n| !served.contains(*n)).collect();
        assert!(
            unknown.is_empty(),
            "{file} names metrics the exporter does not serve: {unknown:?}"
        );
    }

    // Every dashboard query is valid PromQL to this Prometheus, with Grafana's variables set.
    let dashboard: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(deploy().join("grafana/servod-dashboard.json")).unwrap())
            .unwrap();
    let mut answered = 0;
    for panel in dashboard["panels"].as_array().unwrap() {
        for target in panel["targets"].as_array().unwrap() {
            let expr = target["expr"].as_str().unwrap();
            let promql = expr.replace("$__rate_interval", "10s").replace("$cell", ".*");
            // `query` fails the test on anything but a successful evaluation.
            if !prom.query(&promql).is_empty() {
                answered += 1;
            }
        }
    }
    assert!(answered >= 10, "only {answered} dashboard queries returned data");

    // kill -9: within two scrape intervals Prometheus has freshness 0, and the alert fires.
    let fresh = format!("servod_status_fresh{sel}");
    let killed_at = now_unix();
    cell.signal(Role::Servod, libc::SIGKILL);
    let zero = prom
        .wait_for(&fresh, Duration::from_secs(10), |v| v == 0.0)
        .expect("freshness 0 after the kill");
    let after = zero.time - killed_at;
    eprintln!("freshness 0 in Prometheus {after:.2} s after the kill");
    let alerts = format!(
        "ALERTS{{alertname=\"ServodDown\",alertstate=\"firing\",service=\"{}\"}}",
        cell.services.status
    );
    let fired = prom
        .wait_for(&alerts, Duration::from_secs(20), |v| v == 1.0)
        .expect("ServodDown fires");
    eprintln!("ServodDown firing {:.2} s after the kill", fired.time - killed_at);
    assert!(
        after <= 2.0 * SCRAPE.as_secs_f64(),
        "freshness 0 only {after:.2} s after the kill"
    );
    assert!(fired.time - killed_at >= 5.0, "the alert must wait its 5 s");

    // Restart: the same series continue; the counters reset as Prometheus expects.
    cell.start(Role::Servod).unwrap();
    prom.wait_for(&fresh, Duration::from_secs(20), |v| v == 1.0)
        .expect("fresh again after the restart");
    let cycles = format!("servod_cycles_total{sel}");
    prom.wait_for(&format!("resets({cycles}[2m])"), Duration::from_secs(10), |v| v >= 1.0)
        .expect("Prometheus sees the counter reset");
    let rate = prom
        .wait_for(&format!("rate({cycles}[5s])"), Duration::from_secs(10), |v| v > 100.0)
        .expect("the cycle rate after the restart");
    eprintln!("cycle rate after the restart: {:.0}/s", rate.value);
    assert_eq!(prom.query(&cycles).len(), 1, "one series across the restart");
    let over_run = prom
        .one(&format!("count_over_time({cycles}[2m])"))
        .expect("the series' samples");
    assert!(over_run.value >= 10.0, "{over_run:?}");
    prom.wait_for(&format!("count({alerts}) or vector(0)"), Duration::from_secs(15), |v| {
        v == 0.0
    })
    .expect("ServodDown resolves after the restart");
    let exits = cell.stop_all();
    assert!(exits[0].is_some_and(|e| e.success()), "{exits:?}");
}

/// The status codes Prometheus stored for `series` over the last five minutes, in order.
fn prom_range_values(prom: &Prometheus, series: &str) -> Vec<f64> {
    let (_, body) = http_get(
        prom.addr,
        &format!(
            "/api/v1/query?query={}",
            servod_tests::prometheus::url_encode(&format!("{series}[5m]"))
        ),
    )
    .unwrap();
    let v: serde_json::Value = serde_json::from_str(&body).unwrap();
    v["data"]["result"][0]["values"]
        .as_array()
        .map(|a| a.iter().filter_map(|p| p[1].as_str()?.parse().ok()).collect())
        .unwrap_or_default()
}

#[test]
fn one_exporter_watches_two_servods_with_one_label_set_each() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = Scenario::default_demo();
    let mut cells: Vec<Cell> = ["left", "right"]
        .iter()
        .map(|side| {
            let d = dir.path().join(side);
            std::fs::create_dir_all(&d).unwrap();
            let prefix = format!("exporter-test/{}/{side}", std::process::id());
            let cell = Cell::new(&scenario, &d, &prefix).unwrap();
            // Each cell has its own name in its servod.ron.
            let text = std::fs::read_to_string(&cell.config).unwrap();
            std::fs::write(
                &cell.config,
                text.replacen("cell: \"servod\"", &format!("cell: \"press-{side}\""), 1),
            )
            .unwrap();
            cell
        })
        .collect();
    for c in &mut cells {
        c.start(Role::Servod).unwrap();
    }
    let (_exporter, addr) = exporter(dir.path(), &[(&cells[0].config, None), (&cells[1].config, None)]);
    let value = sample_value;
    let services: Vec<String> = cells.iter().map(|c| c.services.status.clone()).collect();
    let labels = |i: usize| format!("cell=\"press-{}\",service=\"{}\"", ["left", "right"][i], services[i]);
    let t0 = Instant::now();
    let text = loop {
        let (_, text) = http_get(addr, "/metrics").unwrap();
        let both = (0..2).all(|i| value(&text, &format!("servod_status_fresh{{{}}}", labels(i))) == Some(1.0));
        if both {
            break text;
        }
        assert!(t0.elapsed() < Duration::from_secs(20), "both servods fresh:\n{text}");
        std::thread::sleep(Duration::from_millis(100));
    };
    for i in 0..2 {
        let cycles = value(&text, &format!("servod_cycles_total{{{}}}", labels(i))).expect("cycles");
        assert!(cycles > 0.0, "{}", labels(i));
    }
    assert_eq!(
        text.matches("servod_cycles_total{").count(),
        2,
        "one series per instance"
    );
    // Killing one leaves the other fresh.
    cells[0].signal(Role::Servod, libc::SIGKILL);
    std::thread::sleep(Duration::from_millis(800));
    let (_, text) = http_get(addr, "/metrics").unwrap();
    assert_eq!(
        value(&text, &format!("servod_status_fresh{{{}}}", labels(0))),
        Some(0.0)
    );
    assert_eq!(
        value(&text, &format!("servod_status_fresh{{{}}}", labels(1))),
        Some(1.0)
    );
}
