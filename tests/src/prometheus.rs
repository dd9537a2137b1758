//! A real Prometheus server for tests (Debian's `prometheus`), on 127.0.0.1 with its own
//! storage directory, asked through its HTTP API; and the plain HTTP GET both need.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use servod_testkit::Guard;

/// A port free on 127.0.0.1 now (the OS's pick; free again once the probe is dropped).
pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free local port")
}

/// GET `path` from `addr`: the status code and the body (HTTP/1.0, so the body ends at
/// the close). `None` if nothing answers.
pub fn http_get(addr: SocketAddr, path: &str) -> Option<(u16, String)> {
    let mut s = TcpStream::connect_timeout(&addr, Duration::from_secs(2)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(10))).ok()?;
    write!(s, "GET {path} HTTP/1.0\r\nHost: {addr}\r\n\r\n").ok()?;
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).ok()?;
    let text = String::from_utf8_lossy(&raw).into_owned();
    let (head, body) = text.split_once("\r\n\r\n")?;
    let code = head.split_whitespace().nth(1)?.parse().ok()?;
    Some((code, body.to_string()))
}

/// `text` percent-encoded for a URL's query.
pub fn url_encode(text: &str) -> String {
    text.bytes()
        .map(|b| match b {
            b'A'..=b'Z' | b'a'..=b'z' | b'0'..=b'9' | b'-' | b'_' | b'.' | b'~' => (b as char).to_string(),
            _ => format!("%{b:02X}"),
        })
        .collect()
}

/// servod-exporter watching `instances` (servod configuration, driver health service)
/// with a 300 ms freshness bound, serving on a free port; waits until it answers. Its
/// configuration and log (`exporter.log`) go into `dir`.
pub fn exporter(dir: &Path, instances: &[(&Path, Option<&str>)]) -> (Guard, SocketAddr) {
    let addr: SocketAddr = format!("127.0.0.1:{}", free_port()).parse().expect("an address");
    let entries: Vec<String> = instances
        .iter()
        .map(|(c, h)| format!("(servod_config: {:?}, driver_health: {:?})", c.display().to_string(), h))
        .collect();
    let config = dir.join("exporter.ron");
    std::fs::write(
        &config,
        format!(
            "(listen: \"{addr}\", stale_after_ms: 300.0, instances: [{}])",
            entries.join(", ")
        ),
    )
    .expect("writing exporter.ron");
    let log = std::fs::File::create(dir.join("exporter.log")).expect("exporter.log");
    let guard = Guard::spawn(
        Command::new(servod_cell::cell::binary("servod-exporter"))
            .arg("--config")
            .arg(&config)
            .stdout(Stdio::null())
            .stderr(log),
    );
    let t0 = Instant::now();
    while http_get(addr, "/metrics").is_none_or(|(code, _)| code != 200) {
        assert!(t0.elapsed() < Duration::from_secs(10), "the exporter does not answer");
        std::thread::sleep(Duration::from_millis(50));
    }
    (guard, addr)
}

/// The value of the sample `series` (name and labels as the exposition writes them).
pub fn sample_value(exposition: &str, series: &str) -> Option<f64> {
    exposition
        .lines()
        .find_map(|l| l.strip_prefix(series).and_then(|r| r.strip_prefix(' ')))
        .and_then(|v| v.trim().parse().ok())
}

/// One sample of an instant vector: its labels, time (Unix s) and value.
#[derive(Debug, Clone)]
pub struct Sample {
    /// The series' labels.
    pub labels: serde_json::Map<String, serde_json::Value>,
    /// Evaluation time, Unix seconds.
    pub time: f64,
    /// The value.
    pub value: f64,
}

/// A running Prometheus server, stopped when dropped.
pub struct Prometheus {
    _guard: Guard,
    /// Its HTTP address.
    pub addr: SocketAddr,
}

impl Prometheus {
    /// Starts Prometheus in `dir` scraping `targets` (job `servod-exporter`) every
    /// `interval`, evaluating `rule_files` as often; waits until it is ready.
    pub fn start(dir: &Path, targets: &[SocketAddr], interval: Duration, rule_files: &[&Path]) -> Self {
        let secs = format!("{}ms", interval.as_millis());
        let targets: Vec<String> = targets.iter().map(|t| format!("\"{t}\"")).collect();
        let rules: Vec<String> = rule_files.iter().map(|r| format!("  - \"{}\"", r.display())).collect();
        let config = format!(
            "global:\n  scrape_interval: {secs}\n  evaluation_interval: {secs}\nrule_files:\n{}\n\
             scrape_configs:\n  - job_name: servod-exporter\n    static_configs:\n      - targets: [{}]\n",
            rules.join("\n"),
            targets.join(", ")
        );
        let config_path = dir.join("prometheus.yml");
        std::fs::write(&config_path, config).expect("writing prometheus.yml");
        let addr: SocketAddr = format!("127.0.0.1:{}", free_port()).parse().expect("an address");
        let log = std::fs::File::create(dir.join("prometheus.log")).expect("prometheus.log");
        let guard = Guard::spawn(
            Command::new("prometheus")
                .arg(format!("--config.file={}", config_path.display()))
                .arg(format!("--storage.tsdb.path={}", dir.join("data").display()))
                .arg(format!("--web.listen-address={addr}"))
                .stdout(Stdio::null())
                .stderr(log),
        );
        let p = Self { _guard: guard, addr };
        let t0 = Instant::now();
        while http_get(addr, "/-/ready").is_none_or(|(code, _)| code != 200) {
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "Prometheus not ready within 30 s:\n{}",
                std::fs::read_to_string(dir.join("prometheus.log")).unwrap_or_default()
            );
            std::thread::sleep(Duration::from_millis(100));
        }
        p
    }

    /// The instant query `promql` evaluated now.
    pub fn query(&self, promql: &str) -> Vec<Sample> {
        let (code, body) = http_get(self.addr, &format!("/api/v1/query?query={}", url_encode(promql)))
            .unwrap_or_else(|| panic!("Prometheus did not answer {promql}"));
        let v: serde_json::Value = serde_json::from_str(&body).unwrap_or_else(|e| panic!("{e}: {body}"));
        assert!(code == 200 && v["status"] == "success", "{promql}: {body}");
        v["data"]["result"]
            .as_array()
            .map(|r| {
                r.iter()
                    .map(|s| Sample {
                        labels: s["metric"].as_object().cloned().unwrap_or_default(),
                        time: s["value"][0].as_f64().unwrap_or(f64::NAN),
                        value: s["value"][1].as_str().and_then(|x| x.parse().ok()).unwrap_or(f64::NAN),
                    })
                    .collect()
            })
            .unwrap_or_default()
    }

    /// The single sample of `promql`, if the result has exactly one.
    pub fn one(&self, promql: &str) -> Option<Sample> {
        let mut r = self.query(promql);
        (r.len() == 1).then(|| r.remove(0))
    }

    /// Polls `promql` (every 100 ms) until `pred` holds for its single sample, up to
    /// `limit`; that sample.
    pub fn wait_for(&self, promql: &str, limit: Duration, pred: impl Fn(f64) -> bool) -> Option<Sample> {
        let t0 = Instant::now();
        while t0.elapsed() < limit {
            if let Some(s) = self.one(promql).filter(|s| pred(s.value)) {
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        None
    }
}
