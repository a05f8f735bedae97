//! Giving way to what moves: when something will pass over where the robot stands, the
//! nominal aims beside its path (on the robot's side) until it has gone by.

use nalgebra::{Point2, Vector2};
use safety::CircleBarrier;

/// Below this speed a disc is not a mover, m/s.
const MIN_SPEED_MPS: f64 = 0.1;

/// Where the robot at `p` should stand aside, if something in `discs` (keep-out discs, already
/// grown by the robot's footprint and margin, with their velocities) will, within
/// `horizon_s`, pass within its keep-out plus `room_m` of `p` with the robot standing
/// still. The point lies `room_m` beyond that keep-out, square to the mover's path through
/// the robot's position; the mover that arrives first decides. `heading` breaks the tie of
/// a mover coming exactly along the robot's line (the robot steps to its right). The side
/// is kept while the robot keeps giving way (a mover nearly head-on would flip it).
#[derive(Clone, Copy, Debug, Default)]
pub struct GiveWay {
    side: Option<Vector2<f64>>,
}

impl GiveWay {
    /// The point to stand aside at, if any (see the type's doc).
    pub fn stand_aside(
        &mut self,
        p: &Point2<f64>,
        heading: &Vector2<f64>,
        discs: &[(CircleBarrier, Vector2<f64>)],
        horizon_s: f64,
        room_m: f64,
    ) -> Option<Point2<f64>> {
        let kept = self.side;
        let first = (horizon_s > 0.0)
            .then(|| {
                discs
                    .iter()
                    .filter_map(|(disc, v)| {
                        let speed = v.norm();
                        if speed < MIN_SPEED_MPS {
                            return None;
                        }
                        // When it is nearest the robot (standing still), and how near.
                        let t = (p - disc.centre_odom).dot(v) / (speed * speed);
                        let foot = disc.centre_odom + v * t;
                        let reach = disc.radius_m + room_m;
                        (t > 0.0 && t <= horizon_s && (p - foot).norm() < reach).then_some((
                            t,
                            foot,
                            reach,
                            *v / speed,
                        ))
                    })
                    .min_by(|a, b| a.0.total_cmp(&b.0))
            })
            .flatten();
        let Some((_, foot, reach, along)) = first else {
            self.side = None;
            return None;
        };
        let off = p - foot;
        let square = Vector2::new(-along.y, along.x);
        let side = match kept {
            // The same side of this mover's path as before.
            Some(s) => {
                if square.dot(&s) >= 0.0 {
                    square
                } else {
                    -square
                }
            }
            None if off.norm() > 1e-6 => off / off.norm(),
            None => {
                let right = Vector2::new(heading.y, -heading.x);
                right / right.norm().max(1e-9)
            }
        };
        self.side = Some(side);
        Some(foot + side * reach)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn disc(x: f64, y: f64, r: f64) -> CircleBarrier {
        CircleBarrier {
            centre_odom: Point2::new(x, y),
            radius_m: r,
        }
    }

    #[test]
    fn an_oncoming_mover_off_the_line_is_stepped_away_from() {
        // Coming along y = 0.4 toward a robot at the origin: step to y < 0.4 - 0.6 - 0.2.
        let movers = [(disc(5.0, 0.4, 0.6), Vector2::new(-0.33, 0.0))];
        let at = GiveWay::default()
            .stand_aside(&Point2::origin(), &Vector2::x(), &movers, 20.0, 0.2)
            .unwrap();
        assert!((at.y - (0.4 - 0.8)).abs() < 1e-9, "{at}");
        assert!(at.x.abs() < 1e-9);
        // Too far off its path, or too late (beyond the horizon), or going away: no step.
        let wide = [(disc(5.0, 1.5, 0.6), Vector2::new(-0.33, 0.0))];
        assert!(GiveWay::default()
            .stand_aside(&Point2::origin(), &Vector2::x(), &wide, 20.0, 0.2)
            .is_none());
        assert!(GiveWay::default()
            .stand_aside(&Point2::origin(), &Vector2::x(), &movers, 5.0, 0.2)
            .is_none());
        let away = [(disc(5.0, 0.4, 0.6), Vector2::new(0.33, 0.0))];
        assert!(GiveWay::default()
            .stand_aside(&Point2::origin(), &Vector2::x(), &away, 20.0, 0.2)
            .is_none());
        let still = [(disc(5.0, 0.4, 0.6), Vector2::zeros())];
        assert!(GiveWay::default()
            .stand_aside(&Point2::origin(), &Vector2::x(), &still, 20.0, 0.2)
            .is_none());
    }

    #[test]
    fn exactly_head_on_the_robot_steps_right_and_the_first_arrival_decides() {
        let movers = [
            (disc(3.0, 0.0, 0.6), Vector2::new(-1.0, 0.0)),
            (disc(0.0, 4.0, 0.6), Vector2::new(0.0, -0.5)),
        ];
        let at = GiveWay::default()
            .stand_aside(&Point2::origin(), &Vector2::x(), &movers, 20.0, 0.2)
            .unwrap();
        assert!((at.y + 0.8).abs() < 1e-9 && at.x.abs() < 1e-9, "{at}");
    }

    #[test]
    fn the_side_is_kept_while_giving_way() {
        let mut way = GiveWay::default();
        // Its path a little to the robot's left: the robot steps right (y < 0).
        let left = [(disc(5.0, 0.05, 0.6), Vector2::new(-0.33, 0.0))];
        let at = way
            .stand_aside(&Point2::origin(), &Vector2::x(), &left, 20.0, 0.2)
            .unwrap();
        assert!(at.y < 0.0, "{at}");
        // Its path now a little to the right: the robot keeps stepping right.
        let right = [(disc(5.0, -0.05, 0.6), Vector2::new(-0.33, 0.0))];
        let at = way
            .stand_aside(&Point2::origin(), &Vector2::x(), &right, 20.0, 0.2)
            .unwrap();
        assert!(at.y < 0.0, "{at}");
        // Once nothing is to give way to, a fresh choice: left of a path to the right.
        assert!(way
            .stand_aside(&Point2::origin(), &Vector2::x(), &[], 20.0, 0.2)
            .is_none());
        let at = way
            .stand_aside(&Point2::origin(), &Vector2::x(), &right, 20.0, 0.2)
            .unwrap();
        assert!(at.y > 0.0, "{at}");
    }
}
