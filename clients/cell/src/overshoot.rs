//! How far a point goes past its goal in the image: what "no overshoot" means for a cell.

use nalgebra::Vector2;

/// A point is on its final approach once it is this close to its goal, px.
const APPROACH_PX: f64 = 5.0;

/// ... and every point of the cell is this close to its own, px. A point that comes near its
/// goal while others are still far from theirs passes by on a curved path, it does not land:
/// without a hand-eye error, a corner of the Franka cell passes 1 px from its goal while the
/// cell is still 100 px out, and then moves 14 px away before the cell converges.
const CELL_NEAR_PX: f64 = 4.0 * APPROACH_PX;

/// Each point's final approach to its goal in the image: once the point is within 5 px of
/// its goal with every point within 20 px of its own, the direction it came from is kept,
/// and the most it then goes past the goal along that direction is its overshoot.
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

    /// The points are `d` (px) from their goals now (one entry per point).
    pub fn observe(&mut self, d: &[Vector2<f64>]) {
        let cell_near = d.iter().all(|d| d.norm() < CELL_NEAR_PX);
        for (approach, d) in self.approach.iter_mut().zip(d) {
            if approach.is_none() && cell_near && d.norm() < APPROACH_PX {
                *approach = Some(d.normalize());
            }
            if let Some(u) = approach {
                self.worst_px = self.worst_px.max(-d.dot(u));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Point 0 moves along x through `xs`; point 1 sits `other` px from its goal.
    fn run(xs: &[f64], other: f64) -> f64 {
        let mut o = Overshoot::new(2);
        for &x in xs {
            o.observe(&[Vector2::new(x, 0.0), Vector2::new(0.0, other)]);
        }
        o.worst_px
    }

    #[test]
    fn the_overshoot_is_how_far_a_point_went_past_its_goal_along_its_final_approach() {
        // Approaching from +x, past the goal by 1.5 px, back.
        assert!((run(&[40.0, 10.0, 4.0, 1.0, -1.5, -0.5, 0.0], 0.0) - 1.5).abs() < 1e-12);
        // Straight in: none.
        assert_eq!(run(&[40.0, 10.0, 4.0, 1.0, 0.2, 0.0], 0.0), 0.0);
        // Past the goal by more than the approach disc: all of it counts.
        assert!((run(&[40.0, 4.0, -30.0, -10.0, 0.0], 0.0) - 30.0).abs() < 1e-12);
    }

    #[test]
    fn a_point_passing_its_goal_while_the_cell_is_far_is_not_landing() {
        let mut o = Overshoot::new(2);
        // Point 0 passes 1 px from its goal and recedes 14 px while point 1 is 100 px out,
        // then both land straight.
        for (x, other) in [
            (10.0, 100.0),
            (1.0, 100.0),
            (-14.0, 60.0),
            (-4.0, 15.0),
            (-1.0, 4.0),
            (0.0, 0.0),
        ] {
            o.observe(&[Vector2::new(x, 0.0), Vector2::new(0.0, other)]);
        }
        assert_eq!(o.worst_px, 0.0);
        // The same cell oscillating about the goal once near it: counted.
        let mut o = Overshoot::new(2);
        for (x, other) in [(10.0, 18.0), (3.0, 9.0), (-40.0, 100.0), (-5.0, 20.0), (0.0, 0.0)] {
            o.observe(&[Vector2::new(x, 0.0), Vector2::new(0.0, other)]);
        }
        assert!((o.worst_px - 40.0).abs() < 1e-12, "{}", o.worst_px);
    }
}
