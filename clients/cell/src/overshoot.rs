//! How far a point goes past its goal in the image: what "no overshoot" means for a cell.

use nalgebra::Vector2;

/// Each point's final approach to its goal in the image: once a point comes within 5 px,
/// the direction it came from is kept, and the most it then goes past the goal along that
/// direction is its overshoot.
#[derive(Debug, Clone)]
pub struct Overshoot {
    approach: Vec<Option<Vector2<f64>>>,
    /// The largest overshoot of any point so far, px.
    pub worst_px: f64,
}

impl Overshoot {
    /// For `points` points.
    pub fn new(points: usize) -> Self {
        Self {
            approach: vec![None; points],
            worst_px: 0.0,
        }
    }

    /// Point `i` is `d` (px) from its goal now.
    pub fn observe(&mut self, i: usize, d: Vector2<f64>) {
        if self.approach[i].is_none() && d.norm() < 5.0 {
            self.approach[i] = Some(d.normalize());
        }
        if let Some(u) = self.approach[i] {
            self.worst_px = self.worst_px.max(-d.dot(&u));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_overshoot_is_how_far_a_point_went_past_its_goal_along_its_final_approach() {
        let run = |xs: &[f64]| {
            let mut o = Overshoot::new(1);
            for &x in xs {
                o.observe(0, Vector2::new(x, 0.0));
            }
            o.worst_px
        };
        // Approaching from +x, past the goal by 1.5 px, back.
        assert!((run(&[40.0, 10.0, 4.0, 1.0, -1.5, -0.5, 0.0]) - 1.5).abs() < 1e-12);
        // Straight in: none.
        assert_eq!(run(&[40.0, 10.0, 4.0, 1.0, 0.2, 0.0]), 0.0);
    }
}
