//! Latency figures for servo-bench: cyclictest's histogram output parsed into an HDR
//! histogram, servod's HDR interval logs merged per tag, and a percentile plot.

use std::collections::BTreeMap;

use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};
use hdrhistogram::serialization::Deserializer;
use hdrhistogram::Histogram;

/// A histogram for latencies in ns (1 ns .. 100 s, 3 significant digits).
pub fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 100_000_000_000, 3).expect("static bounds")
}

/// What cyclictest measured (`cyclictest ... -q -h N` output).
#[derive(Debug)]
pub struct Cyclictest {
    /// Latencies in ns (µs buckets × 1000; overflows recorded at the reported maximum).
    pub hist: Histogram<u64>,
    /// Samples beyond the histogram range.
    pub overflows: u64,
    /// The maximum latency cyclictest reported, µs.
    pub max_us: u64,
}

/// Parses cyclictest's `-h` histogram output (one thread).
pub fn parse_cyclictest(text: &str) -> anyhow::Result<Cyclictest> {
    let mut hist = histogram();
    let (mut overflows, mut max_us) = (0u64, 0u64);
    for line in text.lines() {
        let line = line.trim();
        if let Some(rest) = line.strip_prefix("# Histogram Overflows:") {
            overflows = rest.split_whitespace().next().unwrap_or("0").parse().unwrap_or(0);
        } else if let Some(rest) = line.strip_prefix("# Max Latencies:") {
            max_us = rest.split_whitespace().next().unwrap_or("0").parse().unwrap_or(0);
        } else if line.starts_with(|c: char| c.is_ascii_digit()) {
            let mut it = line.split_whitespace();
            if let (Some(bucket), Some(count)) = (it.next(), it.next()) {
                let (b, c): (u64, u64) = (bucket.parse()?, count.parse()?);
                if c > 0 {
                    hist.record_n((b * 1000).max(1), c)?;
                }
            }
        }
    }
    if overflows > 0 {
        hist.record_n(max_us * 1000, overflows)?;
    }
    anyhow::ensure!(!hist.is_empty(), "no histogram in cyclictest's output");
    Ok(Cyclictest {
        hist,
        overflows,
        max_us,
    })
}

/// Merges the histograms of an HDR interval log by tag.
pub fn read_interval_log(bytes: &[u8]) -> anyhow::Result<BTreeMap<String, Histogram<u64>>> {
    let mut out: BTreeMap<String, Histogram<u64>> = BTreeMap::new();
    let mut de = Deserializer::new();
    for entry in IntervalLogIterator::new(bytes) {
        let LogEntry::Interval(ilh) = entry.map_err(|e| anyhow::anyhow!("interval log: {e:?}"))? else {
            continue;
        };
        let tag = ilh.tag().map_or("", |t| t.as_str()).to_string();
        let raw = base64_decode(ilh.encoded_histogram())?;
        let h: Histogram<u64> = de
            .deserialize(&mut raw.as_slice())
            .map_err(|e| anyhow::anyhow!("histogram: {e:?}"))?;
        out.entry(tag)
            .or_insert_with(histogram)
            .add(&h)
            .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    }
    Ok(out)
}

fn base64_decode(s: &str) -> anyhow::Result<Vec<u8>> {
    use base64::Engine;
    Ok(base64::engine::general_purpose::STANDARD.decode(s)?)
}

/// Percentiles reported in tables.
pub const TABLE_PERCENTILES: [f64; 6] = [50.0, 90.0, 99.0, 99.9, 99.99, 100.0];

/// The value at percentile `p` (100 = max), µs.
pub fn at_us(h: &Histogram<u64>, p: f64) -> f64 {
    if h.is_empty() {
        return f64::NAN;
    }
    (if p >= 100.0 { h.max() } else { h.value_at_percentile(p) }) as f64 / 1e3
}

/// An HdrHistogram-style percentile plot (x: percentile on a log scale of 1/(1−p),
/// y: latency in µs on a log scale), one line per series, with a legend.
pub fn percentile_plot(title: &str, series: &[(&str, &Histogram<u64>)]) -> String {
    use plotters::prelude::*;
    const DECADES: f64 = 6.0; // up to 99.9999 %
    let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
    for (_, hg) in series {
        if !hg.is_empty() {
            lo = lo.min(hg.min().max(1) as f64 / 1e3);
            hi = hi.max(hg.max() as f64 / 1e3);
        }
    }
    let lo = 10f64.powf(lo.clamp(1e-3, 1e6).log10().floor());
    let hi = 10f64.powf(hi.max(lo * 10.0).log10().ceil());
    let mut out = String::new();
    {
        let root = SVGBackend::with_string(&mut out, (900, 480)).into_drawing_area();
        let _ = root.fill(&WHITE);
        if let Ok(mut chart) = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 16))
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..DECADES, (lo..hi).log_scale())
        {
            let labels = ["0%", "90%", "99%", "99.9%", "99.99%", "99.999%", "99.9999%"];
            let _ = chart
                .configure_mesh()
                .x_labels(7)
                .x_label_formatter(&|k| labels.get(k.round() as usize).copied().unwrap_or("").to_string())
                .x_desc("percentile")
                .y_desc("latency (µs)")
                .light_line_style(RGBColor(235, 235, 235))
                .draw();
            for (i, (name, hg)) in series.iter().enumerate() {
                if hg.is_empty() {
                    continue;
                }
                let pts: Vec<(f64, f64)> = (0..=120)
                    .map(|k| {
                        let x = k as f64 * DECADES / 120.0;
                        (x, at_us(hg, 100.0 * (1.0 - 10f64.powf(-x))).max(lo))
                    })
                    .collect();
                servod_sim::svg::labelled_line(&mut chart, pts, i, name);
            }
            servod_sim::svg::legend(&mut chart, SeriesLabelPosition::UpperLeft);
        }
        let _ = root.present();
    }
    servod_sim::svg::out_or_empty(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cyclictest_histogram_output_is_parsed() {
        let text = "# /dev/cpu_dma_latency set to 0us\n000000 000000\n000001 000010\n000002 000080\n000003 000010\n# Total: 000000100\n# Min Latencies: 00001\n# Avg Latencies: 00002\n# Max Latencies: 00950\n# Histogram Overflows: 00001\n";
        let c = parse_cyclictest(text).unwrap();
        assert_eq!(c.overflows, 1);
        assert_eq!(c.max_us, 950);
        assert_eq!(c.hist.len(), 101);
        assert!((at_us(&c.hist, 50.0) - 2.0).abs() < 0.01);
        assert!((at_us(&c.hist, 100.0) - 950.0).abs() < 1.0);
    }

    #[test]
    fn an_interval_log_round_trips() {
        use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};
        use hdrhistogram::serialization::V2DeflateSerializer;
        let mut h = histogram();
        for v in [1000u64, 2000, 3000] {
            h.record(v).unwrap();
        }
        let mut buf = Vec::new();
        let mut ser = V2DeflateSerializer::new();
        {
            let mut w = IntervalLogWriterBuilder::new()
                .begin_log_with(&mut buf, &mut ser)
                .unwrap();
            w.write_histogram(
                &h,
                std::time::Duration::ZERO,
                std::time::Duration::from_secs(1),
                Tag::new("wakeup"),
            )
            .unwrap();
            w.write_histogram(
                &h,
                std::time::Duration::from_secs(1),
                std::time::Duration::from_secs(1),
                Tag::new("wakeup"),
            )
            .unwrap();
        }
        let m = read_interval_log(&buf).unwrap();
        assert_eq!(m["wakeup"].len(), 6);
        assert_eq!(m["wakeup"].max(), h.max());
    }
}
