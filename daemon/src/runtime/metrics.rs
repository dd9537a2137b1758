//! Latency histograms recorded by the real-time thread and handed to the reporter without
//! locks or allocation: two preallocated [`Interval`]s circulate between the threads through
//! two atomic pointer slots.

use std::ptr;
use std::sync::atomic::{AtomicPtr, Ordering};

use hdrhistogram::Histogram;
use ipc_types::histogram;

use crate::cycle::pipeline::{Command, Counters};

/// Highest value a histogram holds, ns (10 s); larger values are clamped.
pub const HIGHEST_NS: u64 = 10_000_000_000;

/// A fresh histogram with fixed bounds: recording never allocates.
pub fn new_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, HIGHEST_NS, 3).expect("static bounds are valid")
}

/// What the loop knew at the end of an interval.
#[derive(Debug, Clone, Copy)]
pub struct Snapshot {
    /// Pipeline counters since start.
    pub counters: Counters,
    /// Robot states used and refused since start.
    pub motion: crate::cycle::motion::MotionCounters,
    /// Cycles since start.
    pub cycles: u64,
    /// Overruns since start.
    pub overruns: u64,
    /// Skipped slots since start.
    pub missed_slots: u64,
    /// The last command sent.
    pub last: Command,
    /// When the snapshot was taken, ns.
    pub now_ns: u64,
    /// Subscribers of the command service.
    pub command_subscribers: u64,
    /// Publishers on the frame service.
    pub frame_publishers: u64,
    /// Publishers on the command service.
    pub command_publishers: u64,
    /// Heartbeat of the loop (cycles), for the watchdog pings.
    pub heartbeat: u64,
    /// What the loop thread allocated so far.
    pub allocations: crate::alloc::RtAllocations,
}

/// One interval's histograms and the snapshot closing it.
pub struct Interval {
    /// Indexed by [`ipc_types::histogram`].
    pub hist: [Histogram<u64>; histogram::COUNT],
    /// Filled at hand-off.
    pub snapshot: Option<Snapshot>,
    /// Cycles recorded in this interval.
    pub cycles: u64,
    /// Overruns in this interval.
    pub overruns: u64,
    /// First and last wake-up of the interval, ns.
    pub span_ns: (u64, u64),
}

impl Interval {
    /// Preallocates the histograms.
    pub fn new() -> Self {
        Self {
            hist: std::array::from_fn(|_| new_histogram()),
            snapshot: None,
            cycles: 0,
            overruns: 0,
            span_ns: (0, 0),
        }
    }

    /// Records `ns` into histogram `which` (clamped to [1, HIGHEST_NS]; never allocates).
    #[inline]
    pub fn record(&mut self, which: usize, ns: u64) {
        self.hist[which].saturating_record(ns.clamp(1, HIGHEST_NS));
    }

    /// Empties the interval for reuse (keeps its memory).
    pub fn reset(&mut self) {
        for h in &mut self.hist {
            h.reset();
        }
        self.snapshot = None;
        self.cycles = 0;
        self.overruns = 0;
        self.span_ns = (0, 0);
    }
}

impl Default for Interval {
    fn default() -> Self {
        Self::new()
    }
}

/// The two slots the intervals travel through. Exactly two intervals exist: one owned by
/// the loop, the other in `full`, in `empty`, or held by the reporter.
pub struct Exchange {
    full: AtomicPtr<Interval>,
    empty: AtomicPtr<Interval>,
}

impl Exchange {
    /// An exchange with a spare interval in `empty`; returns it with the loop's own interval.
    pub fn new() -> (Self, Box<Interval>) {
        let spare = Box::into_raw(Box::new(Interval::new()));
        (
            Self {
                full: AtomicPtr::new(ptr::null_mut()),
                empty: AtomicPtr::new(spare),
            },
            Box::new(Interval::new()),
        )
    }

    /// Loop side: if the reporter has returned the spare, publishes `current` and continues
    /// with the spare. Returns whether the hand-off happened (if not, `current` keeps
    /// accumulating and is handed off next time).
    #[inline]
    pub fn hand_off(&self, current: &mut Box<Interval>) -> bool {
        if self.empty.load(Ordering::Acquire).is_null() {
            return false;
        }
        let spare = self.empty.swap(ptr::null_mut(), Ordering::AcqRel);
        // SAFETY: a non-null pointer in `empty` came from Box::into_raw and is owned by nobody else.
        let spare = unsafe { Box::from_raw(spare) };
        let done = std::mem::replace(current, spare);
        let previous = self.full.swap(Box::into_raw(done), Ordering::AcqRel);
        debug_assert!(previous.is_null(), "two intervals in flight");
        true
    }

    /// Reporter side: takes a published interval, if any.
    pub fn take(&self) -> Option<Box<Interval>> {
        let p = self.full.swap(ptr::null_mut(), Ordering::AcqRel);
        // SAFETY: as in `hand_off`.
        (!p.is_null()).then(|| unsafe { Box::from_raw(p) })
    }

    /// Reporter side: returns an interval (reset here, off the real-time path).
    pub fn give_back(&self, mut interval: Box<Interval>) {
        interval.reset();
        let previous = self.empty.swap(Box::into_raw(interval), Ordering::AcqRel);
        debug_assert!(previous.is_null());
    }
}

impl Drop for Exchange {
    fn drop(&mut self) {
        for slot in [&self.full, &self.empty] {
            let p = slot.swap(ptr::null_mut(), Ordering::AcqRel);
            if !p.is_null() {
                // SAFETY: as in `hand_off`; nobody else can reach the slot during drop.
                drop(unsafe { Box::from_raw(p) });
            }
        }
    }
}

/// The percentiles of [`histogram::PERCENTILES`] of `h`, ns (zeros when empty).
pub fn percentiles(h: &Histogram<u64>) -> [u64; 6] {
    if h.is_empty() {
        return [0; 6];
    }
    let mut out = [0; 6];
    for (o, p) in out.iter_mut().zip(histogram::PERCENTILES) {
        *o = if p >= 100.0 { h.max() } else { h.value_at_percentile(p) };
    }
    out
}

/// The samples of `h` at or below each of [`histogram::BUCKET_BOUNDS_NS`] (cumulative),
/// and the sum of all samples, ns. One pass over the recorded values; each counts as the
/// middle of its HDR bucket, so the split and the sum are exact to HDR's 3 digits.
pub fn buckets(h: &Histogram<u64>) -> ([u64; histogram::BUCKETS], u64) {
    let bounds = histogram::BUCKET_BOUNDS_NS;
    let mut counts = [0u64; histogram::BUCKETS];
    let mut sum = 0u64;
    for v in h.iter_recorded() {
        let value = h.median_equivalent(v.value_iterated_to());
        let n = v.count_at_value();
        sum = sum.saturating_add(value.saturating_mul(n));
        if let Some(first) = bounds.iter().position(|&b| value <= b) {
            counts[first] += n;
        }
    }
    for k in 1..histogram::BUCKETS {
        counts[k] += counts[k - 1];
    }
    (counts, sum)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intervals_circulate_between_the_two_sides() {
        let (ex, mut mine) = Exchange::new();
        mine.record(0, 1000);
        assert!(ex.hand_off(&mut mine));
        assert_eq!(mine.hist[0].len(), 0, "the loop continues with the clean spare");
        // The reporter has not given the spare back: the next hand-off waits.
        mine.record(0, 7);
        assert!(!ex.hand_off(&mut mine));
        let got = ex.take().unwrap();
        assert_eq!(got.hist[0].len(), 1);
        assert!(ex.take().is_none());
        ex.give_back(got);
        assert!(ex.hand_off(&mut mine));
        assert_eq!(ex.take().unwrap().hist[0].len(), 1);
    }

    #[test]
    fn percentiles_of_a_known_distribution() {
        let mut h = new_histogram();
        for v in 1..=1000u64 {
            h.record(v * 1000).unwrap();
        }
        let p = percentiles(&h);
        assert!((p[0] as f64 - 500_000.0).abs() < 1000.0, "{p:?}");
        assert!((p[5] as f64 - 1_000_000.0).abs() < 1000.0);
    }

    #[test]
    fn buckets_count_what_lies_below_each_bound() {
        let mut h = new_histogram();
        // A spread of values from 1 µs to 300 ms, none within 0.2 % of a bound.
        let values: Vec<u64> = (0..4000u64).map(|i| 1_000 + i * i * 19).collect();
        let values: Vec<u64> = values
            .into_iter()
            .filter(|&v| histogram::BUCKET_BOUNDS_NS.iter().all(|&b| v.abs_diff(b) * 500 > b))
            .collect();
        for &v in &values {
            h.record(v).unwrap();
        }
        let (counts, sum) = buckets(&h);
        for (k, &b) in histogram::BUCKET_BOUNDS_NS.iter().enumerate() {
            let truth = values.iter().filter(|&&v| v <= b).count() as u64;
            assert_eq!(counts[k], truth, "bucket ≤ {b} ns");
        }
        let truth: u64 = values.iter().sum();
        assert!((sum as f64 / truth as f64 - 1.0).abs() < 1e-3, "{sum} vs {truth}");
    }
}
