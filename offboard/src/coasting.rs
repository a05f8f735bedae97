//! Movers that coast out of view are checked against each new frame: one coasting where the
//! frame's rays pass through (below the top it was seen with) is not there.

use crate::perception::{point_to_base, seen_through, Circle, ClusterSummary};
use crate::tracking::Tracker;
use protocol::Pose2;
use std::collections::{HashMap, HashSet};

/// A track's circle this near the footprint is against the body, metres.
const AGAINST_BODY_M: f64 = 0.1;

/// The highest point each track was seen with, and the check that uses it.
#[derive(Clone, Debug, Default)]
pub struct CoastCheck {
    /// Track id -> highest point seen on it (base frame z, metres).
    tops: HashMap<u64, f64>,
}

impl CoastCheck {
    /// Before the tracker takes the frame: drops the coasting tracks whose place the frame
    /// (`points_base`, from the lidar at `sensor_base`, the robot at `odom_from_base`) sees
    /// empty. A piece of wall whose centroid slid as the view changed coasts on at the robot
    /// until then; someone who stopped or turned is a new track where they are. A track
    /// never seen with a top is kept, and so is one against the footprint of radius
    /// `footprint_m` (nearer than the lidar's minimum range, someone there returns nothing
    /// and shadows nothing). Returns how many were dropped.
    pub fn drop_seen_empty(
        &self,
        tracker: &mut Tracker,
        points_base: &[[f64; 3]],
        sensor_base: [f64; 3],
        odom_from_base: &Pose2,
        footprint_m: f64,
    ) -> usize {
        tracker.drop_coasting(|t| {
            let Some(&top) = self.tops.get(&t.id) else {
                return false;
            };
            let [cx, cy] = point_to_base([t.circle.cx, t.circle.cy], odom_from_base);
            if cx.hypot(cy) < t.circle.r + footprint_m + AGAINST_BODY_M {
                return false;
            }
            let place = Circle {
                cx,
                cy,
                r: t.circle.r,
            };
            seen_through(points_base, sensor_base, &place, top)
        })
    }

    /// After the tracker took the frame: the tops of the clusters each track was given
    /// (`track_idx`, as [`Tracker::update`] returns it); forgets the tracks that are gone.
    pub fn note(&mut self, tracker: &Tracker, clusters: &[ClusterSummary], track_idx: &[usize]) {
        let tracks = tracker.tracks();
        let live: HashSet<u64> = tracks.iter().map(|t| t.id).collect();
        self.tops.retain(|id, _| live.contains(id));
        for (c, &ti) in clusters.iter().zip(track_idx) {
            if let Some(t) = tracks.get(ti) {
                let top = self.tops.entry(t.id).or_insert(f64::NEG_INFINITY);
                *top = top.max(c.top_m);
            }
        }
    }
}
