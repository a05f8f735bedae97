//! The point the nominal heads for on the way through the map: the carrot the path finder
//! puts on the way round what the map and the tracks hold, grown by the robot's footprint.

use crate::config::{ControllerConfig, Dynamics, RobotModel, UnicycleBarrier};
use crate::obstacle::{PerceivedObstacle, MAP_CELL_BIT, PEER_TRACK_BIT};
use localmap::{path::PathFinder, LocalMap};
use nalgebra::{Point2, Vector2};
use safety::CircleBarrier;

/// The carrot `ctl.carrot_m` along the way from `p` to `goal` (odometry frame) for `robot`
/// among `obstacles` (their barriers `discs`), or the goal itself when no way is known.
#[allow(clippy::too_many_arguments)]
pub(crate) fn carrot(
    path: &mut PathFinder,
    map: &LocalMap,
    obstacles: &[PerceivedObstacle],
    discs: &[(CircleBarrier, Vector2<f64>)],
    robot: &RobotModel,
    ctl: &ControllerConfig,
    p: &Point2<f64>,
    goal: &Point2<f64>,
    t_s: f64,
) -> Point2<f64> {
    // Tracked circles block the way as their barriers do (footprint and safety margin),
    // with half a guidance cell to spare (not peers'): the grid samples a gap at its cell
    // centres, and a way through a gap the barriers barely leave open is one they stall in
    // (a static track's circle, the envelope of its views, breathes by centimetres from
    // frame to frame). The map's cells by the footprint less half a guidance cell, so that
    // the coarse grid does not close a gap the barriers leave open.
    // (Tested on the map bit alone: a peer whose hashed id carries it is left out.
    // Counting every peer here unjams `fleet/swap8` without the keep-right rule,
    // which `tests/tests/fleet.rs` shows is needed; kept as it is for now.)
    let tracked = |spare_m: f64| -> Vec<(Point2<f64>, f64)> {
        obstacles
            .iter()
            .zip(discs)
            .filter(|(o, _)| o.track_id & MAP_CELL_BIT == 0)
            .map(|(o, (d, _))| {
                // Peers of the fleet open and close ways for real: blocked as they are.
                let spare = if o.track_id & PEER_TRACK_BIT == 0 {
                    spare_m
                } else {
                    0.0
                };
                (d.centre_odom, d.radius_m + spare)
            })
            .collect()
    };
    // With the widened look-ahead barrier a steered robot's look-ahead point is held
    // the look-ahead further out: a gap that closes to it is no way through (it
    // stalls there, unable to sidestep), and the way round is.
    let footprint = match (robot.dynamics, ctl.unicycle_barrier) {
        (Dynamics::Unicycle | Dynamics::Bicycle, UnicycleBarrier::WidenedLookahead) => {
            robot.radius_m + robot.lookahead_m
        }
        _ => robot.radius_m - 0.5 * localmap::path::PATH_CELL_M,
    };
    // Held steady against the grid's flicker; among peers of the fleet, whose moves open and
    // close ways for real, the way is taken as found (held steady, robots swapping sides
    // in `fleet/swap8` stalled one in five runs under load).
    let among_peers = obstacles.iter().any(|o| o.track_id & PEER_TRACK_BIT != 0);
    let mut search = |tracked: &[(Point2<f64>, f64)]| {
        if among_peers {
            path.carrot(map, tracked, p, goal, footprint, ctl.carrot_m, t_s)
        } else {
            path.steady_carrot(map, tracked, p, goal, footprint, ctl.carrot_m, t_s)
        }
    };
    // A robot pushed within the spare of a circle (the guard drove, a track grew) may
    // stand in a pocket the spare closes: the way out is searched without it.
    search(&tracked(TRACKED_SPARE_M))
        .or_else(|| search(&tracked(0.0)))
        .unwrap_or(*goal)
}

/// What a tracked circle blocks on the guidance grid beyond its barrier, metres.
const TRACKED_SPARE_M: f64 = 0.5 * localmap::path::PATH_CELL_M;
