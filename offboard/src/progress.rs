//! Progress toward the goal, for stopping cleanly where there is no way (a dead end): the
//! nearest the robot has come, and since when.

/// Progress toward the goal: the nearest the robot has come, and since when.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Progress {
    started: bool,
    /// The goal it measures progress to (goals are re-sent with new sequence numbers: a
    /// new place is a new goal).
    goal: [f64; 2],
    best_m: f64,
    /// The least way left the path search has given (infinite before it gives one).
    best_way_m: f64,
    since_s: f64,
    stuck: bool,
}

impl Progress {
    /// Whether the robot is stuck: no new best distance `progress_m` nearer than the last
    /// for `window_s` (0: never), neither in a straight line nor along the way the path
    /// search found (`way_m`, when it gives one: a detour round a block goes no nearer in a
    /// straight line for a while). Once stuck it stays stuck until the goal moves or the
    /// robot is, all the same, `progress_m` nearer than ever.
    pub(crate) fn stalled(
        &mut self,
        goal: [f64; 2],
        distance_m: f64,
        way_m: Option<f64>,
        t_s: f64,
        window_s: f64,
        progress_m: f64,
    ) -> bool {
        if !self.started || goal != self.goal {
            *self = Self {
                started: true,
                goal,
                best_m: distance_m,
                best_way_m: f64::INFINITY,
                since_s: t_s,
                stuck: false,
            };
        }
        if window_s <= 0.0 {
            return false;
        }
        // Progress (the guard may have driven the robot on while the link was bad) clears
        // a stall; a robot held still makes none, so a dead end stays one.
        if distance_m < self.best_m - progress_m {
            self.best_m = distance_m;
            self.since_s = t_s;
            self.stuck = false;
        }
        match way_m {
            // The first way found sets the mark; progress is going below it.
            Some(w) if self.best_way_m.is_infinite() && w.is_finite() => self.best_way_m = w,
            Some(w) if w < self.best_way_m - progress_m => {
                self.best_way_m = w;
                self.since_s = t_s;
                self.stuck = false;
            }
            _ => {}
        }
        if t_s - self.since_s >= window_s {
            self.stuck = true;
        }
        self.stuck
    }

    /// Something moving beside the robot holds it up at `t_s` (it waits, dodges, is pushed
    /// back): the wait is not a dead end, so the stall clock starts again, and a robot held
    /// as stuck tries again.
    pub(crate) fn held_up(&mut self, t_s: f64) {
        if self.started {
            self.since_s = t_s;
            self.stuck = false;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_robot_held_up_by_movers_is_not_stuck_and_a_stuck_one_tries_again() {
        let mut p = Progress::default();
        let goal = [3.0, 0.0];
        assert!(!p.stalled(goal, 2.0, None, 0.0, 15.0, 0.2));
        // Held up every second for 20 s: never stuck.
        for t in 1..=20 {
            p.held_up(f64::from(t));
            assert!(
                !p.stalled(goal, 2.0, None, f64::from(t), 15.0, 0.2),
                "t = {t}"
            );
        }
        // Nothing moves by for 15 s: stuck, and it stays stuck.
        assert!(p.stalled(goal, 2.0, None, 35.0, 15.0, 0.2));
        assert!(p.stalled(goal, 2.0, None, 36.0, 15.0, 0.2));
        // Someone walks by: it tries again.
        p.held_up(37.0);
        assert!(!p.stalled(goal, 2.0, None, 37.0, 15.0, 0.2));
    }

    #[test]
    fn a_detour_that_shortens_the_way_is_progress_and_a_wait_on_it_is_not() {
        let mut p = Progress::default();
        let goal = [3.0, 3.5];
        // Round a block: the straight line stays 4.8 m for 20 s, the way shrinks 0.1 m/s.
        for t in 0..=20 {
            let way = 9.0 - 0.1 * f64::from(t);
            assert!(
                !p.stalled(goal, 4.8, Some(way), f64::from(t), 15.0, 0.2),
                "t = {t}"
            );
        }
        // Without the way, the same run is a stall.
        let mut q = Progress::default();
        assert!((0..=20).any(|t| q.stalled(goal, 4.8, None, f64::from(t), 15.0, 0.2)));
        // Standing on the way (the grid flickering by less than progress_m): stuck.
        let stuck = (21..=40).any(|t| {
            let flicker = if t % 2 == 0 { 0.1 } else { 0.0 };
            p.stalled(goal, 4.8, Some(7.0 + flicker), f64::from(t), 15.0, 0.2)
        });
        assert!(stuck);
    }
}
