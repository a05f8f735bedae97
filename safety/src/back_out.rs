//! Backing out, for a car with reverse: it cannot turn at rest, so one stopped by its
//! barriers facing an obstacle reverses a little with its nose turning away, then tries again.
//!
//! A state machine over the steered input (omega, v): the caller asks [`BackOut::command`]
//! for the nominal to use this tick (None: its own) and tells [`BackOut::observe`] what the
//! filter let through. The barriers still filter every backing command.

use nalgebra::{Point2, Vector2};

/// When a car counts as stalled, and how far it backs out.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BackOutSettings {
    /// Stalled: the nominal asks forward and the filter holds it (nearly) still this long, s.
    pub stall_s: f64,
    /// A nominal forward speed at least this asks to move, m/s.
    pub asked_mps: f64,
    /// A filtered speed below this (either way) holds the car, m/s.
    pub held_mps: f64,
    /// Backing lasts at most this long, s.
    pub back_s: f64,
    /// ... or until the car is this far from where it started backing, m.
    pub back_m: f64,
}

impl Default for BackOutSettings {
    fn default() -> Self {
        Self {
            stall_s: 1.0,
            asked_mps: 0.05,
            held_mps: 0.02,
            back_s: 2.0,
            back_m: 0.4,
        }
    }
}

#[derive(Clone, Copy, Debug)]
struct Backing {
    until_s: f64,
    from: Point2<f64>,
    /// +1 turns the nose left (counter-clockwise), -1 right.
    turn: f64,
}

/// The back-out state of one car.
#[derive(Clone, Debug, Default)]
pub struct BackOut {
    settings: BackOutSettings,
    held_since_s: Option<f64>,
    backing: Option<Backing>,
    /// Back-outs started, since made.
    count: u64,
}

impl BackOut {
    /// A car's back-out state with these settings.
    pub fn new(settings: BackOutSettings) -> Self {
        Self {
            settings,
            ..Self::default()
        }
    }

    /// Back-outs started so far.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// Whether the car is backing out now.
    pub fn backing(&self) -> bool {
        self.backing.is_some()
    }

    /// The nominal (omega, v) while backing out at `t_s` from `p` (None: not backing): back
    /// at `reverse_mps`, the nose turning at `omega_radps` to the chosen side.
    pub fn command(
        &mut self,
        t_s: f64,
        p: &Point2<f64>,
        reverse_mps: f64,
        omega_radps: f64,
    ) -> Option<Vector2<f64>> {
        let b = self.backing?;
        if t_s >= b.until_s || (p - b.from).norm() >= self.settings.back_m || reverse_mps <= 0.0 {
            self.backing = None;
            self.held_since_s = None;
            return None;
        }
        Some(Vector2::new(b.turn * omega_radps, -reverse_mps))
    }

    /// What this tick's nominal asked and the filter let through (forward speeds, m/s), for the car at `p` heading `theta`; `ahead` is the obstacle that
    /// holds it (its centre) and `toward` where it wants to go (the goal, or the way's
    /// carrot). Starts a back-out once the car has been held long enough.
    pub fn observe(
        &mut self,
        t_s: f64,
        (asked_v_mps, filtered_v_mps): (f64, f64),
        p: &Point2<f64>,
        theta: f64,
        ahead: Option<&Point2<f64>>,
        toward: &Point2<f64>,
    ) {
        if self.backing.is_some() {
            return;
        }
        let s = &self.settings;
        if !(asked_v_mps > s.asked_mps && filtered_v_mps.abs() < s.held_mps) {
            self.held_since_s = None;
            return;
        }
        let since = *self.held_since_s.get_or_insert(t_s);
        if t_s - since < s.stall_s {
            return;
        }
        let heading = Vector2::new(theta.cos(), theta.sin());
        let side = |q: &Point2<f64>| {
            let d = q - p;
            heading.x * d.y - heading.y * d.x
        };
        // Nose toward where the car wants to go; with that straight ahead, away from what
        // holds it; with both straight ahead, left.
        let want = side(toward);
        let turn = if want.abs() > 1e-3 {
            want.signum()
        } else {
            match ahead.map(side) {
                Some(a) if a.abs() > 1e-3 => -a.signum(),
                _ => 1.0,
            }
        };
        self.backing = Some(Backing {
            until_s: t_s + s.back_s,
            from: *p,
            turn,
        });
        self.count += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_car_held_for_the_stall_time_backs_out_then_stops_backing() {
        let mut b = BackOut::default();
        let p = Point2::origin();
        let goal_left = Point2::new(3.0, 1.0);
        let pole = Point2::new(0.6, 0.0);
        for k in 0..50 {
            let t = 0.02 * f64::from(k);
            assert!(b.command(t, &p, 0.3, 0.5).is_none(), "{t}");
            b.observe(t, (0.4, 0.0), &p, 0.0, Some(&pole), &goal_left);
        }
        b.observe(1.0, (0.4, 0.0), &p, 0.0, Some(&pole), &goal_left);
        // Backing, the nose turning left toward the goal.
        let u = b.command(1.02, &p, 0.3, 0.5).unwrap();
        assert_eq!(u, Vector2::new(0.5, -0.3));
        assert_eq!(b.count(), 1);
        // Far enough back: done.
        assert!(b.command(1.5, &Point2::new(-0.45, 0.0), 0.3, 0.5).is_none());
        assert!(!b.backing());
    }

    #[test]
    fn a_car_that_moves_or_is_not_asked_to_never_backs_out() {
        let mut b = BackOut::default();
        let p = Point2::origin();
        let goal = Point2::new(3.0, 0.0);
        for k in 0..200 {
            let t = 0.02 * f64::from(k);
            // Moving slowly but moving; then asked nothing.
            let (asked, got) = if k < 100 { (0.4, 0.05) } else { (0.0, 0.0) };
            b.observe(t, (asked, got), &p, 0.0, None, &goal);
            assert!(b.command(t, &p, 0.3, 0.5).is_none());
        }
        assert_eq!(b.count(), 0);
        // Without reverse there is nothing to back with.
        for k in 0..100 {
            b.observe(4.0 + 0.02 * f64::from(k), (0.4, 0.0), &p, 0.0, None, &goal);
        }
        assert!(b.command(6.1, &p, 0.0, 0.5).is_none());
    }

    #[test]
    fn straight_at_the_goal_it_turns_away_from_what_holds_it() {
        let mut b = BackOut::default();
        let p = Point2::origin();
        let goal = Point2::new(3.0, 0.0);
        // The pole slightly to the left: the nose turns right.
        let pole = Point2::new(0.6, 0.1);
        b.observe(0.0, (0.4, 0.0), &p, 0.0, Some(&pole), &goal);
        b.observe(1.0, (0.4, 0.0), &p, 0.0, Some(&pole), &goal);
        assert_eq!(b.command(1.0, &p, 0.3, 0.5).unwrap().x, -0.5);
    }
}
