//! Lidar points -> obstacles, as pure functions over point slices (no I/O). One stage per
//! module, run in order by [`Pipeline`]: [`voxel`] (crop box and voxel grid), [`floor`],
//! [`clustering`], [`outlier`] (per-cluster outlier filter) and [`wrapping`] (a circle per
//! cluster); [`frames`] moves points and circles between the lidar, base and odometry frames.
//! The x86 kernels sit in `x86` (`PERCEPTION_PORTABLE=1` forces the portable paths).
//! Parameters and their defaults: [`PerceptionConfig`].

mod cells;
pub mod clustering;
pub mod config;
pub mod floor;
pub mod frame_io;
pub mod frames;
mod kernels;
pub mod outlier;
pub mod pipeline;
pub mod seen_through;
pub mod sensor;
#[cfg(test)]
mod test_frames;
pub mod voxel;
pub mod wrapping;
#[cfg(target_arch = "x86_64")]
mod x86;

pub use config::{FieldOfView, PerceptionConfig};
pub use frame_io::{read_csv_frame, read_frame, read_pcd_frame, FrameReadError};
pub use frames::{circle_to_odom, lidar_to_base, point_to_base, point_to_odom};
pub use pipeline::{perceive, Pipeline};
pub use seen_through::{passing_rays_allow, seen_through};
pub use wrapping::{VisibilityParams, Wrapping};

use serde::{Deserialize, Serialize};

/// A circle in the x-y plane, metres.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Circle {
    /// Centre x.
    pub cx: f64,
    /// Centre y.
    pub cy: f64,
    /// Radius.
    pub r: f64,
}

impl Circle {
    /// Whether `p` lies inside, with `tol_m` slack.
    pub fn contains(&self, p: [f64; 2], tol_m: f64) -> bool {
        (p[0] - self.cx).hypot(p[1] - self.cy) <= self.r + tol_m
    }
}

/// The floor plane n . p + d = 0, n unit with n_z > 0.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct FloorPlane {
    /// Unit normal.
    pub normal: [f64; 3],
    /// Offset.
    pub d: f64,
}

/// One cluster, base frame.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ClusterSummary {
    /// Number of points kept (after the outlier filter).
    pub n: usize,
    /// Points the outlier filter dropped.
    pub outliers: usize,
    /// Centroid of the kept points.
    pub centroid: [f64; 3],
    /// Height of the highest kept point (base frame z, the floor near 0), metres.
    pub top_m: f64,
    /// Box-method circle: centre of the x-y bounding box, radius to a corner.
    pub box_circle: Circle,
    /// Minimum enclosing circle of the cluster's x-y points (exact).
    pub mec: Circle,
    /// The outline the configured wrapping gives, as a circle (margin included).
    pub obstacle: Circle,
    /// With `wrapping = "hull"`: the convex polygon, counter-clockwise (no margin).
    pub hull: Option<Vec<[f64; 2]>>,
}

/// Points per stage.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct StageCounts {
    /// Input points.
    pub input: usize,
    /// Points dropped before any stage: NaN or infinite coordinates, or beyond `max_points`.
    pub invalid: usize,
    /// Voxels formed (with `crop_first`, only those touching the crop box).
    pub voxel: usize,
    /// After the crop box.
    pub crop: usize,
    /// After floor removal.
    pub nonfloor: usize,
    /// Clusters kept.
    pub clusters: usize,
}

/// Time spent per stage on the last frame, nanoseconds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct StageTimesNs {
    /// Crop and voxel grid.
    pub voxel_crop: u64,
    /// Floor fit and removal.
    pub floor: u64,
    /// Clustering.
    pub cluster: u64,
    /// Outlier filter and wrapping.
    pub wrap: u64,
}

/// What the pipeline found in one frame, base frame.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PerceptionOutput {
    /// Stage counts.
    pub counts: StageCounts,
    /// Fitted floor, if enough floor candidates were seen.
    pub floor_plane: Option<FloorPlane>,
    /// Clusters sorted by centroid x, then y.
    pub clusters: Vec<ClusterSummary>,
    /// Stage times.
    pub times_ns: StageTimesNs,
}
