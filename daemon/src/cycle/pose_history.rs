//! A ring of stamped camera poses for the frame-age compensation (motion.rs): fixed size,
//! stamps strictly increasing, looked up by time with interpolation.

use nalgebra::Isometry3;

/// Entries of each history: 256 ms at 1 kHz, more than any frame may be old (the frame
/// timeout is at most this by default); robot states come at most once per cycle.
pub const HISTORY: usize = 256;

/// A ring of stamped camera poses, stamps strictly increasing.
#[derive(Debug, Clone)]
pub struct PoseHistory {
    stamps: [u64; HISTORY],
    poses: [Isometry3<f64>; HISTORY],
    /// Index of the oldest entry, and the number of entries.
    start: usize,
    len: usize,
}

impl Default for PoseHistory {
    fn default() -> Self {
        Self {
            stamps: [0; HISTORY],
            poses: [Isometry3::identity(); HISTORY],
            start: 0,
            len: 0,
        }
    }
}

impl PoseHistory {
    fn slot(&self, k: usize) -> usize {
        (self.start + k) % HISTORY
    }

    /// Forgets every entry.
    pub fn clear(&mut self) {
        self.len = 0;
    }

    /// Appends a pose; the oldest entry makes room when full. Callers keep stamps increasing.
    pub fn push(&mut self, stamp_ns: u64, pose: Isometry3<f64>) {
        let i = self.slot(self.len);
        self.stamps[i] = stamp_ns;
        self.poses[i] = pose;
        if self.len < HISTORY {
            self.len += 1;
        } else {
            self.start = (self.start + 1) % HISTORY;
        }
    }

    /// The newest entry.
    pub fn newest(&self) -> Option<(u64, Isometry3<f64>)> {
        (self.len > 0).then(|| {
            let i = self.slot(self.len - 1);
            (self.stamps[i], self.poses[i])
        })
    }

    /// The pose at `t_ns`, interpolated between the entries around it (translation
    /// linearly, rotation along the geodesic); `None` before the oldest entry or after the
    /// newest.
    pub fn at(&self, t_ns: u64) -> Option<Isometry3<f64>> {
        if self.len == 0 {
            return None;
        }
        let stamp = |k: usize| self.stamps[self.slot(k)];
        if t_ns < stamp(0) || t_ns > stamp(self.len - 1) {
            return None;
        }
        // The first entry at or after t (binary search over the ring's order).
        let (mut lo, mut hi) = (0, self.len - 1);
        while lo < hi {
            let mid = (lo + hi) / 2;
            if stamp(mid) < t_ns {
                lo = mid + 1;
            } else {
                hi = mid;
            }
        }
        let b = self.poses[self.slot(lo)];
        if lo == 0 || stamp(lo) == t_ns {
            return Some(b);
        }
        let a = self.poses[self.slot(lo - 1)];
        let (ta, tb) = (stamp(lo - 1), stamp(lo));
        let s = (t_ns - ta) as f64 / (tb - ta) as f64;
        Some(a.lerp_slerp(&b, s))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_history_keeps_its_newest_entries_and_interpolates_between_them() {
        let mut h = PoseHistory::default();
        for k in 0..(HISTORY as u64 + 10) {
            h.push(k * 10, Isometry3::translation(k as f64, 0.0, 0.0));
        }
        assert_eq!(h.at(9 * 10), None, "the oldest entries made room");
        let p = h.at(100 * 10 + 5).unwrap();
        assert!((p.translation.vector.x - 100.5).abs() < 1e-12);
        assert_eq!(h.newest().unwrap().0, (HISTORY as u64 + 9) * 10);
        assert_eq!(h.at((HISTORY as u64 + 9) * 10 + 1), None);
    }
}
