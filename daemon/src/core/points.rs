//! Fixed-capacity sets of image points with a validity mask.

use nalgebra::{Vector2, Vector3};

/// Largest number of target points a frame can carry (DESIGN.md, `FeatureFrame`).
pub const MAX_POINTS: usize = 64;

/// Up to [`MAX_POINTS`] 2D points; point `i` is meaningful only when bit `i` of `valid` is set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointSet {
    /// Coordinates (pixels or normalized, depending on the holder).
    pub xy: [Vector2<f64>; MAX_POINTS],
    /// Number of configured points (the slots in use).
    pub len: usize,
    /// Bit `i` set ⇔ point `i` was seen.
    pub valid: u64,
}

impl Default for PointSet {
    fn default() -> Self {
        Self {
            xy: [Vector2::zeros(); MAX_POINTS],
            len: 0,
            valid: 0,
        }
    }
}

impl PointSet {
    /// A set of `pts.len()` points, all valid. Only for setup (desired points, tests).
    pub fn from_slice(pts: &[[f64; 2]]) -> Self {
        let mut s = Self::default();
        for (i, p) in pts.iter().take(MAX_POINTS).enumerate() {
            s.xy[i] = Vector2::new(p[0], p[1]);
            s.valid |= 1 << i;
        }
        s.len = pts.len().min(MAX_POINTS);
        s
    }

    /// Whether point `i` is present.
    #[inline]
    pub fn is_valid(&self, i: usize) -> bool {
        i < self.len && (self.valid >> i) & 1 == 1
    }

    /// Number of valid points.
    #[inline]
    pub fn count_valid(&self) -> usize {
        (self.valid & mask_of_len(self.len)).count_ones() as usize
    }

    /// Point `i` in homogeneous form `(x, y, 1)`.
    #[inline]
    pub fn homogeneous(&self, i: usize) -> Vector3<f64> {
        Vector3::new(self.xy[i].x, self.xy[i].y, 1.0)
    }

    /// Iterator over the indices of valid points.
    pub fn valid_indices(&self) -> impl Iterator<Item = usize> + '_ {
        (0..self.len).filter(move |&i| self.is_valid(i))
    }
}

/// A mask with the low `len` bits set.
#[inline]
pub fn mask_of_len(len: usize) -> u64 {
    if len >= 64 {
        u64::MAX
    } else {
        (1u64 << len) - 1
    }
}
