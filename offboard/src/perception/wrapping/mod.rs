//! Shape wrapping: one cluster's x-y points -> an obstacle outline (box circle, exact
//! minimum enclosing circle, convex hull, or the visibility-aware default).
//!
//! The visibility-aware wrapping exists because a lidar sees only the near side of an
//! obstacle: a circle fitted to the visible points can be smaller than the obstacle and sit
//! too close to the sensor. It completes the hidden side before fitting (see
//! [`hidden_side_estimate`]) and adds a small margin.
//!
//! One file per method: [`box_method`], [`mec`] (exact minimum enclosing circle), [`hull`]
//! (convex hull, also the reduction every circle is fitted to) and [`visibility`].

// `!(x > y)` is deliberate throughout: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod box_method;
pub mod hull;
pub mod mec;
pub(crate) mod octagon;
pub mod visibility;

pub use box_method::box_circle;
pub use hull::{
    convex_hull, convex_hull_indices, hull_candidates, hull_vertices_into, hull_vertices_of_sorted,
    sorted_by_x_then_y, HullScratch,
};
pub use mec::min_enclosing_circle;
pub use visibility::hidden_side_estimate;

use super::{Circle, PerceptionConfig};
use serde::{Deserialize, Serialize};

/// Which outline the planner uses for a cluster.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Wrapping {
    /// The talk's box method: centre of the x-y bounding box, radius to a corner.
    Box,
    /// Minimum enclosing circle of the visible points (exact; see [`min_enclosing_circle`]).
    Mec,
    /// Convex hull (parry2d) of the visible points and the hidden-side estimate; the circle
    /// is its enclosing circle.
    Hull,
    /// Enclosing circle of the visible points and the hidden-side estimate, plus a margin.
    #[default]
    Visibility,
}

/// Parameters of the visibility-aware wrapping.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VisibilityParams {
    /// Assumed depth of an obstacle seen face-on, as a fraction of its visible width.
    pub hidden_depth_ratio: f64,
    /// The assumed depth never exceeds this, metres.
    pub hidden_depth_max_m: f64,
    /// Added to every radius (range noise, voxel centroids), metres.
    pub margin_m: f64,
    /// The lidar's azimuth step: an obstacle's edge may lie this far (in angle) beyond the
    /// outermost return, radians.
    pub angular_step_rad: f64,
}

/// One cluster's outlines.
#[derive(Clone, Debug, PartialEq)]
pub struct Outline {
    /// Box-method circle.
    pub box_circle: Circle,
    /// Minimum enclosing circle of the visible points.
    pub mec: Circle,
    /// The configured wrapping's circle, margin included.
    pub obstacle: Circle,
    /// With `wrapping = "hull"`: the convex polygon, counter-clockwise (no margin).
    pub hull: Option<Vec<[f64; 2]>>,
}

/// The wrapping stage with its scratch: after warm-up it allocates only the hull polygons it
/// returns.
#[derive(Debug, Default)]
pub struct Outlines {
    /// A cluster's hull candidates (see [`hull_candidates`]).
    hull_xy: Vec<[f64; 2]>,
    /// Its hull vertices.
    wrap_xy: Vec<[f64; 2]>,
    /// The hull vertices and the hidden-side estimate.
    hidden_xy: Vec<[f64; 2]>,
    hull_scratch: HullScratch,
}

impl Outlines {
    /// The outlines of one cluster's kept x-y points (base frame) with centroid `centroid`,
    /// seen from the lidar at `sensor_xy`, whose silhouettes widen by `visibility`.
    pub fn wrap(
        &mut self,
        cfg: &PerceptionConfig,
        visibility: &VisibilityParams,
        kept_xy: &[[f64; 2]],
        centroid: [f64; 3],
        sensor_xy: [f64; 2],
    ) -> Outline {
        let box_c = box_circle(kept_xy);
        // Every outline depends only on the convex hull's vertices (reflections and
        // translations of interior points stay interior), so the circles are fitted to
        // those: a few instead of all the cluster's points.
        // Sorted for the hull's chain: only the points the octagon of the extremes leaves
        // (the hull's vertices are among them; a fraction of a cluster's points).
        hull_candidates(kept_xy, &mut self.hull_xy);
        let sorted = sorted_by_x_then_y(&self.hull_xy, &mut self.hull_scratch);
        hull_vertices_of_sorted(sorted, &mut self.wrap_xy);
        let support = self.wrap_xy.len();
        let fallback = Circle {
            cx: centroid[0],
            cy: centroid[1],
            r: 0.0,
        };
        let mec = min_enclosing_circle(&self.wrap_xy).unwrap_or(fallback);
        let mut hull = None;
        let grow = |c: Circle| Circle {
            r: c.r + cfg.wrap_margin_m,
            ..c
        };
        let obstacle = match cfg.wrapping {
            Wrapping::Box => grow(box_c),
            Wrapping::Mec => grow(mec),
            Wrapping::Hull | Wrapping::Visibility => {
                self.hidden_xy.clear();
                self.hidden_xy.extend_from_slice(&self.wrap_xy[..support]);
                hidden_side_estimate(
                    &self.wrap_xy[..support],
                    [centroid[0], centroid[1]],
                    sensor_xy,
                    visibility,
                    &mut self.hidden_xy,
                );
                if cfg.wrapping == Wrapping::Hull {
                    hull = convex_hull_indices(&self.hidden_xy)
                        .map(|idx| idx.into_iter().map(|i| self.hidden_xy[i]).collect());
                }
                grow(min_enclosing_circle(&self.hidden_xy).unwrap_or(fallback))
            }
        };
        Outline {
            box_circle: box_c,
            mec,
            obstacle,
            hull,
        }
    }
}

/// Points evenly spaced from `a` to `b` (both included): the straight faces tests wrap.
#[cfg(test)]
pub(crate) fn segment(a: [f64; 2], b: [f64; 2], n: usize) -> Vec<[f64; 2]> {
    (0..=n)
        .map(|i| {
            let f = i as f64 / n as f64;
            [a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])]
        })
        .collect()
}
