//! Fixed-capacity sets of image points with a validity mask.

use nalgebra::{Vector2, Vector3};

/// Largest number of target points a frame can carry (DESIGN.md, `FeatureFrame`).
pub const MAX_POINTS: usize = 64;

/// Largest pixel coordinate magnitude accepted.
pub const MAX_COORDINATE_PX: f64 = 1e6;

/// Why a set of current points cannot be used: the one check of a frame's points, which
/// the live pipeline runs on every frame and [`crate::core::Controller::step`] runs again
/// for callers of the library that bring their own points.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PointsError {
    /// A point marked valid has a NaN or infinite coordinate.
    #[error("non-finite coordinate in a valid point")]
    NonFinite,
    /// A coordinate is absurdly far outside any image (|x| > 1e6 px).
    #[error("coordinate out of range")]
    OutOfRange,
    /// Fewer than 4 valid points.
    #[error("fewer than 4 valid points")]
    TooFewPoints,
    /// The reference point is not among the valid points.
    #[error("reference point not seen")]
    ReferencePointMissing,
}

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
        i < self.len && selects(self.valid, i)
    }

    /// Number of valid points.
    #[inline]
    pub fn count_valid(&self) -> usize {
        (self.valid & mask_of_len(self.len)).count_ones() as usize
    }

    /// Whether the valid points can be used with `reference` as the reference point: every
    /// valid coordinate finite and within [`MAX_COORDINATE_PX`], at least 4 valid points,
    /// the reference point among them.
    pub fn check(&self, reference: usize) -> Result<(), PointsError> {
        for i in self.valid_indices() {
            let p = self.xy[i];
            if !(p.x.is_finite() && p.y.is_finite()) {
                return Err(PointsError::NonFinite);
            }
            if !(p.x.abs() <= MAX_COORDINATE_PX && p.y.abs() <= MAX_COORDINATE_PX) {
                return Err(PointsError::OutOfRange);
            }
        }
        if self.count_valid() < 4 {
            return Err(PointsError::TooFewPoints);
        }
        if !self.is_valid(reference) {
            return Err(PointsError::ReferencePointMissing);
        }
        Ok(())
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

/// Whether `mask` selects point `i` (bit i set; false for i ≥ 64).
#[inline]
pub fn selects(mask: u64, i: usize) -> bool {
    i < 64 && (mask >> i) & 1 == 1
}

/// Iterator over the set bits of a mask, lowest first: the indices of the points it selects.
#[derive(Debug, Clone, Copy)]
pub struct Bits(pub u64);

impl Iterator for Bits {
    type Item = usize;
    #[inline]
    fn next(&mut self) -> Option<usize> {
        if self.0 == 0 {
            return None;
        }
        let i = self.0.trailing_zeros() as usize;
        self.0 &= self.0 - 1;
        Some(i)
    }
}

/// Centroid and scale of the points of `set` selected by `mask` (RMS distance to the
/// centroid made √2, the root-mean-square variant of Hartley's normalization, which needs
/// one square root instead of one per point), or `None` when the points coincide. `mask`
/// must select points below `set.len`.
pub fn hartley(set: &PointSet, mask: u64) -> Option<(Vector2<f64>, f64)> {
    let n = mask.count_ones() as f64;
    let c = Bits(mask).fold(Vector2::zeros(), |a, i| a + set.xy[i]) / n;
    let ms = Bits(mask).map(|i| (set.xy[i] - c).norm_squared()).sum::<f64>() / n;
    (ms > 1e-24 && ms.is_finite()).then(|| (c, (2.0 / ms).sqrt()))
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

#[cfg(test)]
mod tests {
    use super::*;

    fn five() -> PointSet {
        PointSet::from_slice(&[
            [10.0, 10.0],
            [200.0, 15.0],
            [190.0, 180.0],
            [20.0, 170.0],
            [100.0, 90.0],
        ])
    }

    #[test]
    fn the_point_check_names_each_fault_and_ignores_points_not_seen() {
        assert_eq!(five().check(4), Ok(()));
        let mut p = five();
        p.xy[1].y = f64::NAN;
        assert_eq!(p.check(0), Err(PointsError::NonFinite));
        // The same NaN in a point marked unseen is not looked at.
        p.valid &= !(1 << 1);
        assert_eq!(p.check(0), Ok(()));
        let mut p = five();
        p.xy[2].x = -2e6;
        assert_eq!(p.check(0), Err(PointsError::OutOfRange));
        let mut p = five();
        p.valid = 0b00111;
        assert_eq!(p.check(0), Err(PointsError::TooFewPoints));
        let mut p = five();
        p.valid = 0b01111;
        assert_eq!(p.check(4), Err(PointsError::ReferencePointMissing));
        // A reference index beyond the set is never valid.
        assert_eq!(five().check(7), Err(PointsError::ReferencePointMissing));
    }
}
