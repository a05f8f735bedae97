//! Swinging between ways, measured: ticks whose commanded direction of travel turned by more
//! than [`REVERSAL_DEG`] from the direction [`REVERSAL_WINDOW_S`] before, away from the goal.

use nalgebra::Vector2;
use std::collections::VecDeque;

/// A turn of the direction of travel this large counts, degrees.
pub const REVERSAL_DEG: f64 = 120.0;
/// It is measured against the direction this long before, seconds.
pub const REVERSAL_WINDOW_S: f64 = 0.5;
/// Slower than this the robot has no direction of travel (turning in place, standing), m/s.
pub const MOVING_MPS: f64 = 0.05;

/// Counts reversal ticks from the world-frame velocity of each control tick.
#[derive(Clone, Debug, Default)]
pub struct ReversalCounter {
    /// (time, unit direction of travel or None when slower than [`MOVING_MPS`]).
    history: VecDeque<(f64, Option<Vector2<f64>>)>,
    /// Ticks counted.
    pub reversals: u64,
}

impl ReversalCounter {
    /// Takes the tick at `t_s` with world-frame velocity `velocity` (m/s) and `to_goal`
    /// (goal minus position, world frame). A tick counts when the direction turned by more
    /// than [`REVERSAL_DEG`] from [`REVERSAL_WINDOW_S`] before and the new direction leads
    /// no nearer the goal than the old one did (a swing back, a retreat; not a turn toward
    /// a goal left behind).
    pub fn observe(&mut self, t_s: f64, velocity: Vector2<f64>, to_goal: Vector2<f64>) {
        let direction = (velocity.norm() > MOVING_MPS).then(|| velocity.normalize());
        // Keep the newest entry at least the window old, and everything after it.
        while self.history.len() >= 2 && self.history[1].0 <= t_s - REVERSAL_WINDOW_S + 1e-9 {
            self.history.pop_front();
        }
        let before = self
            .history
            .front()
            .filter(|(t, _)| *t <= t_s - REVERSAL_WINDOW_S + 1e-9)
            .and_then(|(_, d)| *d);
        if let (Some(old), Some(new)) = (before, direction) {
            let goal = if to_goal.norm() > 1e-9 {
                to_goal.normalize()
            } else {
                Vector2::zeros()
            };
            let turned = old.dot(&new) < REVERSAL_DEG.to_radians().cos();
            if turned && new.dot(&goal) <= old.dot(&goal) {
                self.reversals += 1;
            }
        }
        self.history.push_back((t_s, direction));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(directions: impl Fn(f64) -> Vector2<f64>, goal: Vector2<f64>) -> u64 {
        let mut c = ReversalCounter::default();
        for k in 0..500 {
            let t = k as f64 * 0.02;
            c.observe(t, directions(t), goal);
        }
        c.reversals
    }

    #[test]
    fn a_swing_between_north_and_south_counts_a_straight_run_does_not() {
        let goal = Vector2::new(5.0, 0.0);
        assert_eq!(run(|_| Vector2::new(0.5, 0.0), goal), 0);
        // North for a second, south for a second, over 10 s: every swing counts for about
        // the window's ticks (those whose direction half a second before was the other).
        let swing = |t: f64| {
            if (t as u64).is_multiple_of(2) {
                Vector2::new(0.0, 0.4)
            } else {
                Vector2::new(0.0, -0.4)
            }
        };
        let n = run(swing, goal);
        assert!((9 * 20..=9 * 26).contains(&n), "{n}");
    }

    #[test]
    fn turning_in_place_and_turning_back_to_a_goal_behind_do_not_count() {
        // Standing (turning in place): no direction of travel.
        assert_eq!(run(|_| Vector2::new(0.01, 0.0), Vector2::new(1.0, 0.0)), 0);
        // Away from the goal for 2 s, then straight at it: the turn leads nearer the goal.
        let back = |t: f64| {
            if t < 2.0 {
                Vector2::new(-0.5, 0.0)
            } else {
                Vector2::new(0.5, 0.0)
            }
        };
        assert_eq!(run(back, Vector2::new(3.0, 0.0)), 0);
        // The same with the goal the other way is a retreat: it counts.
        assert!(run(back, Vector2::new(-3.0, 0.0)) > 0);
    }
}
