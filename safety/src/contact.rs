//! The last word on the infeasible policy's command: while the footprint touches something
//! (or nearly), no motion toward it. That policy maximises a linearised margin, which for a
//! steered robot's look-ahead point can still drive the body deeper into what it touches.
//! (A verified filter solution keeps every barrier, so it needs no such check; and moving
//! away from something that comes at the robot may mean moving toward where it is now.)

use nalgebra::{Point2, Vector2};

/// A footprint this near an obstacle's surface counts as touching it, metres.
pub const CONTACT_M: f64 = 0.03;

/// An obstacle as the contact check sees it: its centre, and the centre distance at which
/// the footprint touches it (obstacle radius plus footprint radius), metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Touching {
    /// Centre, odometry frame.
    pub centre: Point2<f64>,
    /// Centre distance of contact, metres.
    pub contact_distance_m: f64,
}

fn touching<'a>(
    p: &'a Point2<f64>,
    obstacles: &'a [Touching],
) -> impl Iterator<Item = Vector2<f64>> + 'a {
    obstacles.iter().filter_map(move |o| {
        let away = p - o.centre;
        (away.norm() - o.contact_distance_m < CONTACT_M && away.norm() > 1e-9).then_some(away)
    })
}

/// A holonomic robot's odometry-frame velocity `u` at `p` with every part toward an obstacle
/// it touches taken out (zero if that leaves nothing consistent).
pub fn holonomic_without_closing(
    u: &Vector2<f64>,
    p: &Point2<f64>,
    obstacles: &[Touching],
) -> Vector2<f64> {
    let mut u = *u;
    for _ in 0..3 {
        let mut changed = false;
        for away in touching(p, obstacles) {
            let along = away.dot(&u);
            if along < 0.0 {
                u -= away * (along / away.norm_squared());
                changed = true;
            }
        }
        if !changed {
            return u;
        }
    }
    if touching(p, obstacles).any(|away| away.dot(&u) < -1e-12) {
        Vector2::zeros()
    } else {
        u
    }
}

/// Whether a steered robot at `p` heading `theta` driving at `v_mps` (negative: backwards)
/// moves its body toward an obstacle it touches.
pub fn steered_closes(v_mps: f64, theta: f64, p: &Point2<f64>, obstacles: &[Touching]) -> bool {
    let velocity = Vector2::new(theta.cos(), theta.sin()) * v_mps;
    touching(p, obstacles).any(|away| away.dot(&velocity) < 0.0)
}

/// The command `u` of a robot at `p` heading `theta` with nothing toward what it touches:
/// a holonomic robot's odometry-frame velocity loses its closing part
/// ([`holonomic_without_closing`]); a steered robot's (omega, v) keeps its turn and stops if
/// v would close ([`steered_closes`]).
pub fn without_closing(
    holonomic: bool,
    u: &Vector2<f64>,
    theta: f64,
    p: &Point2<f64>,
    obstacles: &[Touching],
) -> Vector2<f64> {
    if holonomic {
        holonomic_without_closing(u, p, obstacles)
    } else if steered_closes(u.y, theta, p, obstacles) {
        Vector2::new(u.x, 0.0)
    } else {
        *u
    }
}

/// A steered robot's speed `v_mps` (negative: backwards) as a filter may set it, given the
/// speed `nominal_v_mps` it was asked for: toward an obstacle within `reach_m` of the body's
/// contact it may slow, never speed up or turn round. Filtering on a look-ahead point, a
/// filter swings the point off what came near by driving the body, and can drive it into
/// that very thing (a walker reaching a car that stands).
pub fn steered_no_faster_toward(
    v_mps: f64,
    nominal_v_mps: f64,
    theta: f64,
    p: &Point2<f64>,
    obstacles: &[Touching],
    reach_m: f64,
) -> f64 {
    let heading = Vector2::new(theta.cos(), theta.sin());
    let toward = obstacles.iter().any(|o| {
        let away = p - o.centre;
        away.norm() - o.contact_distance_m < reach_m && away.dot(&(heading * v_mps)) < 0.0
    });
    if toward {
        no_faster_than(v_mps, nominal_v_mps)
    } else {
        v_mps
    }
}

/// A steered robot's speed `v_mps` slowed to no faster than `asked_v_mps`, in the same
/// direction: zero if they point opposite ways (or either is zero).
fn no_faster_than(v_mps: f64, asked_v_mps: f64) -> f64 {
    if v_mps * asked_v_mps > 0.0 {
        v_mps.signum() * v_mps.abs().min(asked_v_mps.abs())
    } else {
        0.0
    }
}

/// The command `u` a vet of `asked` may give: no more motion than it was asked for. A
/// holonomic robot's odometry-frame velocity is scaled to no faster than `asked`; a steered
/// robot's (omega, v) to no faster than asked, in the same direction, on the same curve. A
/// vet that sees less than the planner (the guard, whose view has no tracks of what moves)
/// must not drive the robot where the planner did not: out of a keep-out it sees the robot
/// in, into someone the planner knows is there, or forward to make a turn the car cannot
/// make standing.
pub fn no_more_than_asked(holonomic: bool, u: &Vector2<f64>, asked: &Vector2<f64>) -> Vector2<f64> {
    if holonomic {
        let (speed, limit) = (u.norm(), asked.norm());
        if speed > limit {
            u * (limit / speed)
        } else {
            *u
        }
    } else {
        let v = no_faster_than(u.y, asked.y);
        let omega = if v != u.y && u.y != 0.0 {
            u.x * (v / u.y)
        } else {
            u.x
        };
        Vector2::new(omega, v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pole(x: f64, y: f64) -> Touching {
        Touching {
            centre: Point2::new(x, y),
            contact_distance_m: 0.5,
        }
    }

    #[test]
    fn motion_into_a_touched_obstacle_is_taken_out_and_the_rest_kept() {
        let p = Point2::origin();
        // Touching a pole ahead: forward goes, sideways stays.
        let u = holonomic_without_closing(&Vector2::new(0.4, 0.3), &p, &[pole(0.51, 0.0)]);
        assert!(u.x.abs() < 1e-12 && (u.y - 0.3).abs() < 1e-12, "{u:?}");
        // Away from it is untouched; a pole far off changes nothing.
        let back = Vector2::new(-0.4, 0.1);
        assert_eq!(
            holonomic_without_closing(&back, &p, &[pole(0.51, 0.0)]),
            back
        );
        let ahead = Vector2::new(0.4, 0.0);
        assert_eq!(
            holonomic_without_closing(&ahead, &p, &[pole(2.0, 0.0)]),
            ahead
        );
        // Wedged between two: nothing toward either survives.
        let u = holonomic_without_closing(
            &Vector2::new(0.4, 0.0),
            &p,
            &[pole(0.35, 0.35), pole(0.35, -0.35)],
        );
        assert!(u.x <= 1e-12, "{u:?}");
    }

    #[test]
    fn a_car_touching_ahead_may_not_drive_on_but_may_back() {
        let p = Point2::origin();
        let ahead = [pole(0.5, 0.1)];
        assert!(steered_closes(0.3, 0.0, &p, &ahead));
        assert!(!steered_closes(-0.3, 0.0, &p, &ahead));
        assert!(!steered_closes(0.3, std::f64::consts::PI, &p, &ahead));
        assert!(!steered_closes(0.3, 0.0, &p, &[pole(3.0, 0.0)]));
    }

    #[test]
    fn a_filter_may_slow_a_car_toward_what_is_near_but_not_drive_it_there() {
        let p = Point2::origin();
        // Contact 0.5 m, the pole 0.2 m beyond it, ahead and to the right.
        let near = [pole(0.5, -0.5)];
        // Asked to stand: it stands, though the filter would drive forward.
        assert_eq!(steered_no_faster_toward(0.4, 0.0, 0.0, &p, &near, 0.3), 0.0);
        // Asked to drive on: the filter may slow it, not speed it up or reverse direction.
        assert_eq!(steered_no_faster_toward(0.2, 0.5, 0.0, &p, &near, 0.3), 0.2);
        assert_eq!(steered_no_faster_toward(0.6, 0.5, 0.0, &p, &near, 0.3), 0.5);
        assert_eq!(
            steered_no_faster_toward(0.4, -0.5, 0.0, &p, &near, 0.3),
            0.0
        );
        // Away from it, or with it beyond reach, the filter has its way.
        assert_eq!(
            steered_no_faster_toward(-0.4, 0.0, 0.0, &p, &near, 0.3),
            -0.4
        );
        assert_eq!(steered_no_faster_toward(0.4, 0.0, 0.0, &p, &near, 0.1), 0.4);
    }

    #[test]
    fn a_vet_gives_no_more_motion_than_it_was_asked_for() {
        // A car asked to stand (turning where it stands, which it cannot) stands.
        let u = no_more_than_asked(false, &Vector2::new(0.34, 0.27), &Vector2::new(0.77, 0.0));
        assert_eq!(u.y, 0.0, "{u:?}");
        assert_eq!(u.x, 0.0, "{u:?}");
        // Asked to drive slower than the filter would: slowed on the same curve.
        let u = no_more_than_asked(false, &Vector2::new(0.6, 0.6), &Vector2::new(0.2, 0.3));
        assert!(
            (u.y - 0.3).abs() < 1e-12 && (u.x - 0.3).abs() < 1e-12,
            "{u:?}"
        );
        // The filter's slower answer, or a reversal of direction, is kept or stopped.
        let slower = Vector2::new(-0.1, 0.2);
        assert_eq!(
            no_more_than_asked(false, &slower, &Vector2::new(0.0, 0.5)),
            slower
        );
        let u = no_more_than_asked(false, &Vector2::new(0.1, -0.2), &Vector2::new(0.0, 0.5));
        assert_eq!(u, Vector2::zeros());
        // A holonomic robot may be turned, never sped up; asked to stand, it stands.
        let u = no_more_than_asked(true, &Vector2::new(0.0, 0.8), &Vector2::new(0.4, 0.0));
        assert!((u.norm() - 0.4).abs() < 1e-12 && u.x == 0.0, "{u:?}");
        assert_eq!(
            no_more_than_asked(true, &Vector2::new(0.3, 0.1), &Vector2::zeros()),
            Vector2::zeros()
        );
        let within = Vector2::new(0.1, 0.1);
        assert_eq!(
            no_more_than_asked(true, &within, &Vector2::new(0.5, 0.0)),
            within
        );
    }
}
