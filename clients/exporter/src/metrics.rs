//! What a scrape sees: the board's views encoded as Prometheus metric families by
//! prometheus-client, at scrape time. Every servod metric carries the labels `cell` and
//! `service` (servod's Status service); every driver metric `cell` and `service` (the
//! driver's health service). Counters are servod's own since its start: a restarted
//! servod starts them again, which Prometheus's `rate()` and `increase()` take as a reset.

use std::fmt;
use std::sync::Arc;
use std::time::{Duration, Instant};

use ipc_types::{
    compensation_source, driver_state, histogram, normal_star_source, reason, robot_reject, status_code, DriverHealth,
    Status,
};
use prometheus_client::collector::Collector;
use prometheus_client::encoding::{DescriptorEncoder, MetricEncoder, NoLabelSet};
use prometheus_client::metrics::MetricType;

use crate::families::{DRIVER_COUNTERS, HISTOGRAMS, RT_FLAGS, SERVOD_COUNTERS, SERVOD_GAUGES};
use crate::settings::Instance;
use crate::watch::{self, Board, View};

/// A scrape's source: the instances, the board and the freshness bound.
#[derive(Debug)]
pub struct Exporter {
    instances: Arc<Vec<Instance>>,
    board: Board,
    stale_after: Duration,
}

impl Exporter {
    /// An exporter of `board`, whose views follow `instances`.
    pub fn new(instances: Arc<Vec<Instance>>, board: Board, stale_after: Duration) -> Self {
        Self {
            instances,
            board,
            stale_after,
        }
    }
}

type Labels<'a> = Vec<(&'a str, &'a str)>;

/// One sample of a family: its labels and what it encodes.
struct Row<'a, V> {
    labels: Labels<'a>,
    value: V,
}

/// Writes the family `name` of `kind` with one sample per row.
fn family<V>(
    enc: &mut DescriptorEncoder,
    name: &str,
    help: &str,
    kind: MetricType,
    rows: &[Row<'_, V>],
    put: impl Fn(MetricEncoder<'_>, &V) -> fmt::Result,
) -> fmt::Result {
    if rows.is_empty() {
        return Ok(());
    }
    let mut m = enc.encode_descriptor(name, help, None, kind)?;
    for r in rows {
        put(m.encode_family(&r.labels)?, &r.value)?;
    }
    Ok(())
}

fn gauges(enc: &mut DescriptorEncoder, name: &str, help: &str, rows: &[Row<'_, f64>]) -> fmt::Result {
    family(enc, name, help, MetricType::Gauge, rows, |mut m, v| m.encode_gauge(v))
}

fn counters(enc: &mut DescriptorEncoder, name: &str, help: &str, rows: &[Row<'_, u64>]) -> fmt::Result {
    family(enc, name, help, MetricType::Counter, rows, |mut m, v| {
        m.encode_counter::<NoLabelSet, _, f64>(v, None)
    })
}

/// A histogram's sample: per-bucket (not cumulative) counts, the sum and the count.
struct Hist {
    buckets: [(f64, u64); histogram::BUCKETS],
    sum_s: f64,
    count: u64,
}

fn hist_of(s: &Status, k: usize) -> Hist {
    let cumulative = s.bucket_counts[k];
    let mut buckets = [(0.0, 0); histogram::BUCKETS];
    for (i, b) in buckets.iter_mut().enumerate() {
        let below = if i == 0 { 0 } else { cumulative[i - 1] };
        *b = (
            histogram::BUCKET_BOUNDS_NS[i] as f64 / 1e9,
            cumulative[i].saturating_sub(below),
        );
    }
    Hist {
        buckets,
        sum_s: s.histogram_sums_ns[k] as f64 / 1e9,
        count: s.histogram_counts[k].max(cumulative[histogram::BUCKETS - 1]),
    }
}

/// Metric label values: the wire's names with spaces as underscores.
fn label_value(name: &'static str) -> String {
    name.replace(' ', "_")
}

/// The labels of an instance's servod metrics.
fn base(i: &Instance) -> Labels<'_> {
    vec![("cell", i.cell.as_str()), ("service", i.status_service.as_str())]
}

/// An enum-like gauge's rows: one sample per value (`key`=`names[v]`), 1 for the current one.
fn one_hot<'a>(
    with_status: &[(&'a Instance, &Status)],
    key: &'static str,
    names: &'a [String],
    pick: fn(&Status) -> u8,
) -> Vec<Row<'a, f64>> {
    let mut rows = Vec::new();
    for (i, s) in with_status {
        for (value, name) in names.iter().enumerate() {
            let mut labels = base(i);
            labels.push((key, name.as_str()));
            rows.push(Row {
                labels,
                value: f64::from(u8::from(usize::from(pick(s)) == value)),
            });
        }
    }
    rows
}

impl Collector for Exporter {
    fn encode(&self, mut enc: DescriptorEncoder) -> fmt::Result {
        let views = watch::snapshot(&self.board);
        let now = Instant::now();
        let servod: Vec<(&Instance, &View)> = self.instances.iter().zip(&views).collect();
        let with_status: Vec<(&Instance, &Status)> = servod
            .iter()
            .filter_map(|(i, v)| v.status.last.as_ref().map(|s| (*i, s)))
            .collect();

        let rows: Vec<Row<f64>> = servod
            .iter()
            .map(|(i, v)| Row {
                labels: base(i),
                value: f64::from(u8::from(v.status.fresh(now, self.stale_after))),
            })
            .collect();
        gauges(
            &mut enc,
            "servod_status_fresh",
            "1 while servod publishes its Status (a new one within the exporter's stale_after), else 0.",
            &rows,
        )?;
        let rows: Vec<Row<f64>> = servod
            .iter()
            .filter_map(|(i, v)| {
                v.status.changed_at.map(|t| Row {
                    labels: base(i),
                    value: now.saturating_duration_since(t).as_secs_f64(),
                })
            })
            .collect();
        gauges(
            &mut enc,
            "servod_status_age_seconds",
            "Time since the last new Status arrived, s.",
            &rows,
        )?;

        // The enum-like gauges: one sample per value, 1 for the current one.
        let status_names: Vec<String> = status_code::NAMES.iter().map(|n| label_value(n)).collect();
        let nstar: Vec<String> = normal_star_source::NAMES.iter().map(|n| label_value(n)).collect();
        let comp: Vec<String> = compensation_source::NAMES.iter().map(|n| label_value(n)).collect();
        let one_hot = |key, names, pick| one_hot(&with_status, key, names, pick);
        gauges(
            &mut enc,
            "servod_status",
            "Status of servod's last command: 1 for the current status, 0 for the others.",
            &one_hot("status", &status_names, |s| s.last_status),
        )?;
        gauges(
            &mut enc,
            "servod_normal_star_source",
            "Where the n* constraining the fit comes from: 1 for the current source.",
            &one_hot("source", &nstar, |s| s.normal_star_source),
        )?;
        gauges(
            &mut enc,
            "servod_compensation_source",
            "How the last command's frame was brought to now: 1 for the current way.",
            &one_hot("source", &comp, |s| s.compensation_source),
        )?;
        let mut rows = Vec::new();
        for (i, s) in &with_status {
            for (bit, name) in RT_FLAGS {
                let mut labels = base(i);
                labels.push(("flag", name));
                rows.push(Row {
                    labels,
                    value: f64::from(u8::from(s.rt_flags & bit != 0)),
                });
            }
        }
        gauges(
            &mut enc,
            "servod_rt_flag",
            "servod's real-time set-up: 1 where in force.",
            &rows,
        )?;
        for (name, help, read) in SERVOD_GAUGES {
            let rows: Vec<Row<f64>> = with_status
                .iter()
                .map(|(i, s)| Row {
                    labels: base(i),
                    value: read(s),
                })
                .collect();
            gauges(&mut enc, name, help, &rows)?;
        }

        for (name, help, read) in SERVOD_COUNTERS {
            let rows: Vec<Row<u64>> = with_status
                .iter()
                .map(|(i, s)| Row {
                    labels: base(i),
                    value: read(s),
                })
                .collect();
            counters(&mut enc, name, help, &rows)?;
        }
        let mut by =
            |name: &str, help: &str, key: &'static str, names: &[&'static str], read: fn(&Status, usize) -> u64| {
                let mut rows = Vec::new();
                for (i, s) in &with_status {
                    for (k, n) in names.iter().enumerate() {
                        let mut labels = base(i);
                        labels.push((key, *n));
                        rows.push(Row {
                            labels,
                            value: read(s, k),
                        });
                    }
                }
                counters(&mut enc, name, help, &rows)
            };
        by(
            "servod_commands",
            "Commands sent, by their status.",
            "status",
            &status_code::NAMES,
            |s, k| s.status_counts[k],
        )?;
        by(
            "servod_frames_rejected",
            "Frames that gave no fresh command, by reason.",
            "reason",
            &reason::NAMES,
            |s, k| s.reason_counts[k],
        )?;
        by(
            "servod_robot_states_rejected",
            "Robot states servod refused, by reason.",
            "reason",
            &robot_reject::NAMES,
            |s, k| s.robot_rejects[k],
        )?;

        for (k, name, help) in HISTOGRAMS {
            let rows: Vec<Row<Hist>> = with_status
                .iter()
                .map(|(i, s)| Row {
                    labels: base(i),
                    value: hist_of(s, k),
                })
                .collect();
            family(&mut enc, name, help, MetricType::Histogram, &rows, |mut m, h| {
                m.encode_histogram::<NoLabelSet>(h.sum_s, h.count, &h.buckets, None)
            })?;
        }

        self.encode_drivers(&mut enc, &views, now)
    }
}

impl Exporter {
    fn encode_drivers(&self, enc: &mut DescriptorEncoder, views: &[View], now: Instant) -> fmt::Result {
        let drivers: Vec<(Labels, &View)> = self
            .instances
            .iter()
            .zip(views)
            .filter_map(|(i, v)| {
                i.driver_health
                    .as_deref()
                    .map(|h| (vec![("cell", i.cell.as_str()), ("service", h)], v))
            })
            .collect();
        let rows: Vec<Row<f64>> = drivers
            .iter()
            .map(|(l, v)| Row {
                labels: l.clone(),
                value: f64::from(u8::from(v.driver.fresh(now, self.stale_after))),
            })
            .collect();
        gauges(
            enc,
            "servod_driver_fresh",
            "1 while the robot driver publishes its health, else 0.",
            &rows,
        )?;
        let with: Vec<(&Labels, &DriverHealth)> = drivers
            .iter()
            .filter_map(|(l, v)| v.driver.last.as_ref().map(|d| (l, d)))
            .collect();
        let mut rows = Vec::new();
        for (l, d) in &with {
            for (value, name) in driver_state::NAMES.iter().enumerate() {
                let mut labels = (*l).clone();
                labels.push(("state", name));
                rows.push(Row {
                    labels,
                    value: f64::from(u8::from(usize::from(d.state) == value)),
                });
            }
        }
        gauges(
            enc,
            "servod_driver_state",
            "The robot driver's state: 1 for the current one.",
            &rows,
        )?;
        for (name, help, read) in DRIVER_COUNTERS {
            let rows: Vec<Row<u64>> = with
                .iter()
                .map(|(l, d)| Row {
                    labels: (*l).clone(),
                    value: read(d),
                })
                .collect();
            counters(enc, name, help, &rows)?;
        }
        Ok(())
    }
}

/// The whole exposition of `exporter`, in the Prometheus text format (0.0.4).
pub fn render(exporter: Arc<Exporter>) -> Result<String, fmt::Error> {
    let mut registry = prometheus_client::registry::Registry::default();
    registry.register_collector(Box::new(exporter));
    let mut out = String::new();
    prometheus_client::encoding::prometheus_text::encode(&mut out, &registry)?;
    Ok(out)
}

#[cfg(test)]
#[path = "metrics_tests.rs"]
mod tests;
