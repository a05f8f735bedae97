//! Lidar points -> obstacles, as pure functions over point slices (no I/O): frame transform,
//! crop box and voxel grid, floor removal, x-y clustering, outlier filter and shape wrapping.
//!
//! Configuration (TOML section `[perception]`), defaults in brackets:
//! - `voxel_leaf` [0.05 m]: world-aligned grid, index = floor(p / leaf), centroid per voxel;
//! - `crop_min` [-2, -2.5, -0.2], `crop_max` [4, 2.5, 1.8]: base frame, inclusive, metres;
//! - `crop_first` [true]: crop before the voxel grid (cells touching the box are kept whole,
//!   then the centroids are cropped exactly, so the result equals voxel-then-crop); false
//!   runs the voxel grid over the whole frame first, which is what `counts.voxel` of the
//!   reference fixture counts;
//! - `floor_band` [0.15 m], `floor_thresh` [0.04 m], `floor_max_tilt_deg` [10],
//!   `ransac_hypotheses` [64], `ransac_seed` [7], `ransac_max_points` [256],
//!   `ransac_confidence` [0.999], `ransac_min_hypotheses` [8]: RANSAC over the points below
//!   the band with normals near +z (each hypothesis scored on at most `ransac_max_points`
//!   evenly spread candidates; adaptive stop at the confidence, 1 = try all), PCA refit on
//!   all inliers, then points at least `floor_thresh` above the plane are kept, so the plane
//!   follows a tilting robot;
//! - `cluster_tol` [0.15 m], `cluster_tol_per_m` [0.12], `min_cluster` [4]: connected
//!   components of x-y distance <= max(cluster_tol, cluster_tol_per_m x range), since
//!   neighbouring lidar returns spread with range (a 3 deg azimuth step: 0.052 m per metre, more on surfaces seen at a slant);
//! - `outlier_k` [3], `outlier_min_m` [0.1 m]: with d the x-y distances of a cluster's
//!   points to its coordinate-wise median point, points with d > max(median(d) + k MAD(d),
//!   outlier_min_m) are dropped (k = 0 disables), so one stray return cannot inflate a
//!   circle while a real obstacle's far edge (within the spread of d) is kept;
//! - `wrapping` [visibility]: `box`, `mec`, `hull` or `visibility` (see [`wrapping`]), with
//!   `hidden_depth_ratio` [1.0], `hidden_depth_max_m` [1.0], `wrap_margin_m` [0.06 m],
//!   `lidar_azimuth_step_deg` [3, the humanoid lidar's; the car's is 1],
//!   `silhouette_steps` [1.5];
//! - `max_points` [2000000]: points beyond this in one frame are ignored and counted;
//! - `blind_range_m` [2.0 m], `memory_s` [5 s]: obstacles unseen nearer than the blind range
//!   (or outside the crop box) are remembered by the tracker for `memory_s`; once their
//!   area is in view and empty they are dropped (see [`FieldOfView`]).

// `!(x > y)` is deliberate throughout: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod frame_io;
pub mod wrapping;

pub use frame_io::{read_csv_frame, read_frame, read_pcd_frame, FrameReadError};
pub use wrapping::{VisibilityParams, Wrapping};

use nalgebra::{Matrix3, Point3, Rotation3, SymmetricEigen, Vector3};
use protocol::{Pose2, Pose3};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::time::Instant;

/// Pipeline parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PerceptionConfig {
    /// Voxel edge, metres; index = floor(p / leaf) per axis, centroid per voxel.
    pub voxel_leaf: f64,
    /// Crop box lower corner in the base frame, metres (inclusive).
    pub crop_min: [f64; 3],
    /// Crop box upper corner in the base frame, metres (inclusive).
    pub crop_max: [f64; 3],
    /// Crop before the voxel grid (same result, cheaper).
    pub crop_first: bool,
    /// Floor candidates are points with z below this, metres.
    pub floor_band: f64,
    /// Inlier distance to the plane, metres; kept points lie at least this far above it.
    pub floor_thresh: f64,
    /// Largest accepted floor tilt from horizontal, degrees.
    pub floor_max_tilt_deg: f64,
    /// RANSAC hypotheses.
    pub ransac_hypotheses: u32,
    /// RANSAC seed (deterministic).
    pub ransac_seed: u64,
    /// Candidates each RANSAC hypothesis is scored on, at most (evenly spread).
    pub ransac_max_points: usize,
    /// Adaptive RANSAC: stop when another hypothesis would beat the best with probability
    /// below 1 - this (at least `ransac_min_hypotheses` tried); 1 tries them all.
    pub ransac_confidence: f64,
    /// Hypotheses always tried with adaptive RANSAC.
    pub ransac_min_hypotheses: u32,
    /// Points closer than this in x-y join one cluster, metres.
    pub cluster_tol: f64,
    /// The tolerance grows with range from the lidar: at least this times the range, metres
    /// per metre (0: fixed tolerance).
    pub cluster_tol_per_m: f64,
    /// Smaller clusters are dropped.
    pub min_cluster: usize,
    /// Outlier filter: median absolute deviations of the distance to the cluster's median
    /// point beyond the median distance at which a point is dropped (0: off).
    pub outlier_k: f64,
    /// The outlier filter never drops points nearer than this to the median point, metres.
    pub outlier_min_m: f64,
    /// The outline the planner uses.
    pub wrapping: Wrapping,
    /// Assumed depth of a face seen head-on, as a fraction of its visible width.
    pub hidden_depth_ratio: f64,
    /// Assumed hidden depth at most, metres.
    pub hidden_depth_max_m: f64,
    /// Added to the radius of `box`, `mec`, `hull` and `visibility` obstacles, metres.
    pub wrap_margin_m: f64,
    /// The lidar's azimuth step, degrees: an obstacle's edge can hide up to one step beyond
    /// its outermost return (the visibility wrapping widens by it; 0: off).
    pub lidar_azimuth_step_deg: f64,
    /// How many azimuth steps the visibility wrapping widens the silhouette by: one is
    /// the geometric bound for a surface facing the lidar; slanted surfaces (walls seen at
    /// a grazing angle, box faces) need more. 1.5 contains the truth in >= 99% of the
    /// ground-truth campaign's views.
    pub silhouette_steps: f64,
    /// Points beyond this many in one frame are ignored (and counted).
    pub max_points: usize,
    /// Nearer than this (x-y range from the lidar) the lidar may not see an obstacle: the
    /// blind zone, metres. h tan(theta) for a lidar at height h whose lowest beam is theta
    /// from the vertical covers obstacles of any height (humanoid: 1.2 tan 59 deg = 2.0 m).
    pub blind_range_m: f64,
    /// An obstacle unseen in the blind zone is remembered this long, seconds.
    pub memory_s: f64,
}

impl Default for PerceptionConfig {
    fn default() -> Self {
        Self {
            voxel_leaf: 0.05,
            crop_min: [-2.0, -2.5, -0.2],
            crop_max: [4.0, 2.5, 1.8],
            crop_first: true,
            floor_band: 0.15,
            floor_thresh: 0.04,
            floor_max_tilt_deg: 10.0,
            ransac_hypotheses: 64,
            ransac_seed: 7,
            ransac_max_points: 256,
            ransac_confidence: 0.999,
            ransac_min_hypotheses: 8,
            cluster_tol: 0.15,
            cluster_tol_per_m: 0.12,
            min_cluster: 4,
            outlier_k: 3.0,
            outlier_min_m: 0.1,
            wrapping: Wrapping::Visibility,
            hidden_depth_ratio: 1.0,
            hidden_depth_max_m: 1.0,
            wrap_margin_m: 0.06,
            lidar_azimuth_step_deg: 3.0,
            silhouette_steps: 1.5,
            max_points: 2_000_000,
            blind_range_m: 2.0,
            memory_s: 5.0,
        }
    }
}

/// Largest dense voxel index (cells over the crop box); bigger boxes use a hash map.
const MAX_DENSE_VOXEL_CELLS: usize = 1 << 22;
/// Largest dense clustering grid; bigger use a hash map.
const MAX_DENSE_CLUSTER_CELLS: usize = 1 << 20;

impl PerceptionConfig {
    /// Checks ranges; returns the offending field (as `perception.<name>`).
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        let pos = |v: f64| v.is_finite() && v > 0.0;
        let nonneg = |v: f64| v.is_finite() && v >= 0.0;
        let box_ok = (0..3).all(|i| {
            self.crop_min[i].is_finite()
                && self.crop_max[i].is_finite()
                && self.crop_min[i] < self.crop_max[i]
        });
        let checks: &[(&'static str, bool, &str)] = &[
            (
                "perception.voxel_leaf",
                nonneg(self.voxel_leaf),
                "a finite number >= 0 (0: no voxel grid)",
            ),
            (
                "perception.crop_min",
                box_ok,
                "finite and below crop_max on every axis",
            ),
            (
                "perception.floor_band",
                self.floor_band.is_finite(),
                "a finite number",
            ),
            (
                "perception.floor_thresh",
                pos(self.floor_thresh),
                "a finite number > 0",
            ),
            (
                "perception.floor_max_tilt_deg",
                pos(self.floor_max_tilt_deg) && self.floor_max_tilt_deg < 90.0,
                "in (0, 90)",
            ),
            (
                "perception.ransac_hypotheses",
                self.ransac_hypotheses >= 1,
                "at least 1",
            ),
            (
                "perception.ransac_max_points",
                self.ransac_max_points >= 3,
                "at least 3",
            ),
            (
                "perception.ransac_confidence",
                (0.0..=1.0).contains(&self.ransac_confidence),
                "in [0, 1]",
            ),
            (
                "perception.cluster_tol",
                pos(self.cluster_tol),
                "a finite number > 0",
            ),
            (
                "perception.min_cluster",
                self.min_cluster >= 1,
                "at least 1",
            ),
            (
                "perception.outlier_k",
                nonneg(self.outlier_k) && nonneg(self.outlier_min_m),
                "finite numbers >= 0 (outlier_k 0: off)",
            ),
            (
                "perception.hidden_depth_ratio",
                nonneg(self.hidden_depth_ratio)
                    && nonneg(self.hidden_depth_max_m)
                    && nonneg(self.wrap_margin_m),
                "finite numbers >= 0 (also hidden_depth_max_m, wrap_margin_m)",
            ),
            (
                "perception.blind_range_m",
                nonneg(self.blind_range_m)
                    && nonneg(self.memory_s)
                    && nonneg(self.lidar_azimuth_step_deg)
                    && nonneg(self.silhouette_steps),
                "finite numbers >= 0 (also memory_s, lidar_azimuth_step_deg, silhouette_steps)",
            ),
        ];
        for &(field, ok, what) in checks {
            if !ok {
                return Err((field, format!("out of range (must be {what})")));
            }
        }
        Ok(())
    }

    /// What the lidar sees with the robot at `odom_from_base` and the lidar at `sensor_xy`
    /// (base frame).
    pub fn view(&self, odom_from_base: &Pose2, sensor_xy: [f64; 2]) -> FieldOfView {
        FieldOfView {
            odom_from_base: *odom_from_base,
            sensor_xy,
            crop_min: [self.crop_min[0], self.crop_min[1]],
            crop_max: [self.crop_max[0], self.crop_max[1]],
            blind_range_m: self.blind_range_m,
        }
    }

    fn visibility(&self) -> VisibilityParams {
        VisibilityParams {
            hidden_depth_ratio: self.hidden_depth_ratio,
            hidden_depth_max_m: self.hidden_depth_max_m,
            margin_m: self.wrap_margin_m,
            angular_step_rad: (self.silhouette_steps * self.lidar_azimuth_step_deg).to_radians(),
        }
    }
}

/// Where the pipeline can see obstacles now: inside the crop box, beyond the blind range.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FieldOfView {
    /// Robot pose.
    pub odom_from_base: Pose2,
    /// Lidar position, base frame.
    pub sensor_xy: [f64; 2],
    /// Crop box x-y, base frame.
    pub crop_min: [f64; 2],
    /// Crop box x-y, base frame.
    pub crop_max: [f64; 2],
    /// Blind range from the lidar.
    pub blind_range_m: f64,
}

impl FieldOfView {
    /// Whether all of `circle` (odometry frame) is in view.
    pub fn sees(&self, circle: &Circle) -> bool {
        let [bx, by] = point_to_base([circle.cx, circle.cy], &self.odom_from_base);
        let r = circle.r;
        let in_box = bx - r >= self.crop_min[0]
            && bx + r <= self.crop_max[0]
            && by - r >= self.crop_min[1]
            && by + r <= self.crop_max[1];
        let range = (bx - self.sensor_xy[0]).hypot(by - self.sensor_xy[1]) - r;
        in_box && range >= self.blind_range_m
    }
}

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

/// Rotation Rz(yaw) Ry(pitch) Rx(roll) and translation of a 3-D pose.
fn pose3_parts(p: &Pose3) -> (Rotation3<f64>, Vector3<f64>) {
    let [roll, pitch, yaw] = p.rpy_rad;
    (
        Rotation3::from_euler_angles(roll, pitch, yaw),
        Vector3::from(p.translation_m),
    )
}

/// Lidar-frame points into the base frame. Non-finite points are kept (and counted by the
/// pipeline), so a hostile frame is visible in the counts.
pub fn lidar_to_base(
    points_lidar_m: &[[f32; 3]],
    base_from_lidar: &Pose3,
    out: &mut Vec<[f64; 3]>,
) {
    let (rot, t) = pose3_parts(base_from_lidar);
    out.clear();
    out.extend(points_lidar_m.iter().map(|p| {
        let q = rot * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64) + t;
        [q.x, q.y, q.z]
    }));
}

/// A base-frame circle placed in the odometry frame with `odom_from_base`.
pub fn circle_to_odom(c: &Circle, odom_from_base: &Pose2) -> Circle {
    let [x, y] = point_to_odom([c.cx, c.cy], odom_from_base);
    Circle {
        cx: x,
        cy: y,
        r: c.r,
    }
}

/// A base-frame x-y point in the odometry frame.
pub fn point_to_odom(p: [f64; 2], odom_from_base: &Pose2) -> [f64; 2] {
    let (s, co) = odom_from_base.yaw_rad.sin_cos();
    [
        odom_from_base.x_m + co * p[0] - s * p[1],
        odom_from_base.y_m + s * p[0] + co * p[1],
    ]
}

/// An odometry-frame x-y point in the base frame (the inverse of [`point_to_odom`]).
pub fn point_to_base(p: [f64; 2], odom_from_base: &Pose2) -> [f64; 2] {
    let (s, c) = odom_from_base.yaw_rad.sin_cos();
    let (dx, dy) = (p[0] - odom_from_base.x_m, p[1] - odom_from_base.y_m);
    [c * dx + s * dy, -s * dx + c * dy]
}

/// SplitMix64: a tiny deterministic generator for RANSAC sampling.
struct SplitMix64(u64);

impl SplitMix64 {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

/// Where voxels are found by cell.
enum VoxelIndex {
    /// A dense array over the cells touching the crop box: cell -> voxel id + 1.
    Dense {
        kmin: [i64; 3],
        dims: [usize; 3],
        slot: Vec<u32>,
        touched: Vec<u32>,
    },
    /// Unbounded (voxel grid before the crop, or a crop box too large for a dense array).
    Sparse(HashMap<[i64; 3], u32>),
}

/// The x-y grid used to find cluster neighbours.
enum ClusterGrid {
    Dense {
        dims: [usize; 2],
        /// Per cell: index in `order` of its first point (cells + 1 entries).
        start: Vec<u32>,
        /// Points grouped by cell.
        order: Vec<u32>,
        cell_of: Vec<u32>,
        /// Per cell: how many occupied cells come before it (cells + 1 entries).
        occupied_before: Vec<u32>,
        /// Occupied cells in index order.
        occupied: Vec<u32>,
        /// Per occupied cell, in the order of `occupied`.
        cell_reach: Vec<OccupiedCell>,
    },
    Sparse(HashMap<(i64, i64), Vec<u32>>),
}

/// The perception pipeline with its scratch buffers: after warm-up, a frame allocates only
/// its output (per cluster), never per point.
pub struct Pipeline {
    config: PerceptionConfig,
    voxel_index: VoxelIndex,
    sums: Vec<[f64; 4]>,
    cropped: Vec<[f64; 3]>,
    near: Vec<[f64; 3]>,
    /// Per point of `near`, its voxel cell (see [`DenseCells::codes`]).
    cell_codes: Vec<u32>,
    /// Whether the voxel grid adds points in runs (see [`VoxelRun`]), from the last frame.
    voxel_runs: bool,
    candidates: Vec<[f64; 3]>,
    score_xyz: [Vec<f32>; 3],
    nonfloor: Vec<[f64; 3]>,
    grid: ClusterGrid,
    parent: Vec<u32>,
    label: Vec<u32>,
    comp_of_root: Vec<u32>,
    comp_start: Vec<u32>,
    members: Vec<u32>,
    xy: Vec<[f64; 2]>,
    kept_xy: Vec<[f64; 2]>,
    /// A cluster's hull candidates (see [`wrapping::hull_candidates`]).
    hull_xy: Vec<[f64; 2]>,
    /// Per point of a cluster (member order), its distance to the median point.
    dists: Vec<f64>,
    wrap_xy: Vec<[f64; 2]>,
    hidden_xy: Vec<[f64; 2]>,
    point_tol: Vec<f64>,
    offsets: Vec<(i64, i64)>,
    scratch_keys: Vec<u64>,
    /// Scratch for [`median_by_key`].
    rank_scratch: Vec<i64>,
    /// Voxels of more than one point, by id.
    shared_voxels: Vec<u32>,
    hull_scratch: wrapping::HullScratch,
}

impl Pipeline {
    /// A pipeline for `config` (which should have passed [`PerceptionConfig::validate`]; out
    /// of range values are clamped to something harmless rather than panicking).
    pub fn new(config: PerceptionConfig) -> Self {
        let leaf = config.voxel_leaf;
        let voxel_index = (|| {
            if !config.crop_first || !(leaf > 0.0) {
                return None;
            }
            let mut kmin = [0i64; 3];
            let mut dims = [0usize; 3];
            let mut cells = 1usize;
            for i in 0..3 {
                let lo = (config.crop_min[i] / leaf).floor();
                let hi = (config.crop_max[i] / leaf).floor();
                if !(lo.is_finite() && hi.is_finite() && hi >= lo && hi - lo < 1e7) {
                    return None;
                }
                kmin[i] = lo as i64;
                dims[i] = (hi - lo) as usize + 1;
                cells = cells.checked_mul(dims[i])?;
            }
            (cells <= MAX_DENSE_VOXEL_CELLS).then(|| VoxelIndex::Dense {
                kmin,
                dims,
                slot: vec![0; cells],
                touched: Vec::new(),
            })
        })()
        .unwrap_or_else(|| VoxelIndex::Sparse(HashMap::new()));
        let tol = config.cluster_tol;
        let grid = (|| {
            if !(tol > 0.0) {
                return None;
            }
            let edge = tol * CELL_PER_TOL;
            let nx = ((config.crop_max[0] - config.crop_min[0]) / edge).floor();
            let ny = ((config.crop_max[1] - config.crop_min[1]) / edge).floor();
            if !(nx.is_finite() && ny.is_finite() && nx >= 0.0 && ny >= 0.0) {
                return None;
            }
            let dims = [nx as usize + 1, ny as usize + 1];
            let cells = dims[0].checked_mul(dims[1])?;
            (cells <= MAX_DENSE_CLUSTER_CELLS).then(|| ClusterGrid::Dense {
                dims,
                start: vec![0; cells + 1],
                order: Vec::new(),
                cell_of: Vec::new(),
                occupied_before: vec![0; cells + 1],
                occupied: Vec::new(),
                cell_reach: Vec::new(),
            })
        })()
        .unwrap_or_else(|| ClusterGrid::Sparse(HashMap::new()));
        Self {
            config,
            voxel_index,
            sums: Vec::new(),
            cropped: Vec::new(),
            near: Vec::new(),
            cell_codes: Vec::new(),
            voxel_runs: false,
            candidates: Vec::new(),
            score_xyz: [Vec::new(), Vec::new(), Vec::new()],
            nonfloor: Vec::new(),
            grid,
            parent: Vec::new(),
            label: Vec::new(),
            comp_of_root: Vec::new(),
            comp_start: Vec::new(),
            members: Vec::new(),
            xy: Vec::new(),
            kept_xy: Vec::new(),
            hull_xy: Vec::new(),
            dists: Vec::new(),
            wrap_xy: Vec::new(),
            hidden_xy: Vec::new(),
            point_tol: Vec::new(),
            offsets: Vec::new(),
            scratch_keys: Vec::new(),
            rank_scratch: Vec::new(),
            shared_voxels: Vec::new(),
            hull_scratch: wrapping::HullScratch::default(),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &PerceptionConfig {
        &self.config
    }

    /// Runs the pipeline on base-frame points; `sensor_xy` is the lidar's x-y position in
    /// the base frame (for the visibility-aware wrapping).
    pub fn process(&mut self, points_base: &[[f64; 3]], sensor_xy: [f64; 2]) -> PerceptionOutput {
        let t0 = Instant::now();
        let limit = points_base.len().min(self.config.max_points);
        let (invalid, voxels) = self.voxel_and_crop(&points_base[..limit]);
        let t1 = Instant::now();
        let floor_plane = self.fit_floor();
        self.remove_floor(floor_plane.as_ref());
        let t2 = Instant::now();
        let components = self.cluster(sensor_xy);
        let t3 = Instant::now();
        let mut clusters = self.wrap_clusters(components, sensor_xy);
        clusters.sort_by(|a, b| {
            a.centroid[0]
                .total_cmp(&b.centroid[0])
                .then(a.centroid[1].total_cmp(&b.centroid[1]))
        });
        let t4 = Instant::now();
        let ns = |a: Instant, b: Instant| (b - a).as_nanos() as u64;
        PerceptionOutput {
            counts: StageCounts {
                input: points_base.len(),
                invalid: invalid + (points_base.len() - limit),
                voxel: voxels,
                crop: self.cropped.len(),
                nonfloor: self.nonfloor.len(),
                clusters: clusters.len(),
            },
            floor_plane,
            clusters,
            times_ns: StageTimesNs {
                voxel_crop: ns(t0, t1),
                floor: ns(t1, t2),
                cluster: ns(t2, t3),
                wrap: ns(t3, t4),
            },
        }
    }

    /// Fills `cropped`; returns (non-finite points, voxels formed).
    fn voxel_and_crop(&mut self, points: &[[f64; 3]]) -> (usize, usize) {
        let (min, max) = (self.config.crop_min, self.config.crop_max);
        let inside = |p: &[f64; 3]| in_box(p, &min, &max);
        let leaf = self.config.voxel_leaf;
        self.cropped.clear();
        let mut invalid = 0;
        if !(leaf > 0.0) {
            for p in points {
                if !p.iter().all(|c| c.is_finite()) {
                    invalid += 1;
                } else if inside(p) {
                    self.cropped.push(*p);
                }
            }
            return (invalid, self.cropped.len());
        }
        self.sums.clear();
        let sums = &mut self.sums;
        // Whether `shared_voxels` lists the voxels of more than one point.
        let mut multi_known = false;
        match &mut self.voxel_index {
            VoxelIndex::Dense {
                kmin,
                dims,
                slot,
                touched,
            } => {
                // A cheap branch-free coordinate test first (one leaf of slack: the exact test
                // is on the cell index below), so most points never reach the cell arithmetic.
                let lo = [0, 1, 2].map(|i| (kmin[i] - 1) as f64 * leaf);
                let hi = [0, 1, 2].map(|i| (kmin[i] + dims[i] as i64 + 1) as f64 * leaf);
                if box_prefilter(points, lo, hi, &mut self.near) {
                    invalid += points
                        .iter()
                        .filter(|p| !p.iter().all(|c| c.is_finite()))
                        .count();
                }
                let near = &self.near;
                let cells = DenseCells::new(leaf, *kmin, *dims);
                // Every point's cell first, four points at a time where the CPU allows: the
                // adding loops below then only look their codes up.
                let codes = &mut self.cell_codes;
                cells.codes(near, codes);
                let cell_of = |p: &[f64; 3], code: u32| match code {
                    DenseCells::OUTSIDE => None,
                    DenseCells::UNCLEAR => cells.index(p),
                    cell => Some(cell as usize),
                };
                // Two loops rather than a branch per point: each inlines its own adding.
                if self.voxel_runs {
                    let mut run = VoxelRun::new();
                    for (p, &code) in near.iter().zip(codes.iter()) {
                        if let Some(cell) = cell_of(p, code) {
                            run.add(p, cell, slot, sums, touched);
                        }
                    }
                    run.flush(sums);
                } else {
                    let shared = &mut self.shared_voxels;
                    shared.clear();
                    for (p, &code) in near.iter().zip(codes.iter()) {
                        if let Some(cell) = cell_of(p, code) {
                            add_to_voxel(p, cell, slot, sums, touched, shared);
                        }
                    }
                    multi_known = true;
                }
                // Runs pay off on dense scans (a car's lidar near the robot: several returns
                // per voxel), and cost a little on sparse ones (a humanoid's: about one);
                // the last frame decides.
                self.voxel_runs = near.len() as f64 > 1.5 * sums.len() as f64;
                for &c in touched.iter() {
                    slot[c as usize] = 0;
                }
                touched.clear();
            }
            VoxelIndex::Sparse(map) => {
                map.clear();
                let crop_first = self.config.crop_first;
                let (lo, hi): ([i64; 3], [i64; 3]) = (
                    min.map(|v| floor_i64(v / leaf)),
                    max.map(|v| floor_i64(v / leaf)),
                );
                for p in points {
                    if !p.iter().all(|c| c.is_finite()) {
                        invalid += 1;
                        continue;
                    }
                    let key = [
                        floor_i64(p[0] / leaf),
                        floor_i64(p[1] / leaf),
                        floor_i64(p[2] / leaf),
                    ];
                    if crop_first && (0..3).any(|i| key[i] < lo[i] || key[i] > hi[i]) {
                        continue;
                    }
                    let id = *map.entry(key).or_insert_with(|| {
                        sums.push([0.0; 4]);
                        sums.len() as u32 - 1
                    });
                    let acc = &mut sums[id as usize];
                    acc[0] += p[0];
                    acc[1] += p[1];
                    acc[2] += p[2];
                    acc[3] += 1.0;
                }
            }
        }
        if !multi_known {
            self.shared_voxels.clear();
            self.shared_voxels
                .extend((0..self.sums.len() as u32).filter(|&i| self.sums[i as usize][3] != 1.0));
        }
        // Most voxels hold one point, whose sums are its centroid: only the others divide
        // (a branch per voxel on the count mispredicted on about one in eight).
        for &i in &self.shared_voxels {
            let s = &mut self.sums[i as usize];
            *s = [s[0] / s[3], s[1] / s[3], s[2] / s[3], s[3]];
        }
        let centroids = self.sums.iter().map(|s| {
            let c = [s[0], s[1], s[2]];
            (c, inside(&c))
        });
        extend_where(&mut self.cropped, centroids);
        (invalid, self.sums.len())
    }

    /// RANSAC on the cropped points below `floor_band` with normals within
    /// `floor_max_tilt_deg` of +z, then a PCA refit on the best hypothesis' inliers.
    fn fit_floor(&mut self) -> Option<FloorPlane> {
        let cfg = &self.config;
        self.candidates.clear();
        let cropped = &self.cropped;
        let band = cfg.floor_band;
        extend_where(
            &mut self.candidates,
            cropped.iter().map(|p| (*p, p[2] < band)),
        );
        let cand = &self.candidates;
        if cand.len() < 3 {
            return None;
        }
        // Hypotheses are scored on an evenly spread subset, in f32 (vectorises).
        let stride = cand.len().div_ceil(cfg.ransac_max_points.max(3));
        let [vx, vy, vz] = &mut self.score_xyz;
        for (axis, v) in [vx, vy, vz].into_iter().enumerate() {
            v.clear();
            // `step_by` would keep even a stride of one from vectorising.
            if stride == 1 {
                v.extend(cand.iter().map(|p| p[axis] as f32));
            } else {
                v.extend(cand.iter().step_by(stride).map(|p| p[axis] as f32));
            }
        }
        let [sx, sy, sz] = &self.score_xyz;
        let cos_max = cfg.floor_max_tilt_deg.to_radians().cos();
        let mut rng = SplitMix64(cfg.ransac_seed);
        let mut best: Option<(u32, Vector3<f64>, f64)> = None;
        let mut needed = f64::INFINITY;
        for hypothesis in 0..cfg.ransac_hypotheses {
            if f64::from(hypothesis) >= needed {
                break;
            }
            let (i, j, k) = (
                rng.below(cand.len()),
                rng.below(cand.len()),
                rng.below(cand.len()),
            );
            if i == j || j == k || i == k {
                continue;
            }
            let (a, b, c) = (
                Vector3::from(cand[i]),
                Vector3::from(cand[j]),
                Vector3::from(cand[k]),
            );
            let cross = (b - a).cross(&(c - a));
            let norm = cross.norm();
            if !(norm > 1e-9) {
                continue;
            }
            let mut n = cross / norm;
            if n.z < 0.0 {
                n = -n;
            }
            if n.z < cos_max {
                continue;
            }
            let d = -n.dot(&a);
            let (nx, ny, nz, df, t) = (
                n.x as f32,
                n.y as f32,
                n.z as f32,
                d as f32,
                cfg.floor_thresh as f32,
            );
            let m = sx.len().min(sy.len()).min(sz.len());
            let (sx, sy, sz) = (&sx[..m], &sy[..m], &sz[..m]);
            let mut inliers = 0u32;
            for i in 0..m {
                inliers += u32::from((nx * sx[i] + ny * sy[i] + nz * sz[i] + df).abs() < t);
            }
            if best.is_none_or(|(count, _, _)| inliers > count) {
                best = Some((inliers, n, d));
                // Adaptive RANSAC: enough hypotheses to draw one all-inlier sample with
                // probability `ransac_confidence`, given the best inlier ratio so far.
                let w = f64::from(inliers) / m.max(1) as f64;
                let conf = cfg.ransac_confidence;
                if conf > 0.0 && conf < 1.0 && w > 0.0 {
                    needed = ((1.0 - conf).ln() / (1.0 - w.powi(3)).max(1e-12).ln())
                        .max(f64::from(cfg.ransac_min_hypotheses));
                }
            }
        }
        let (_, n, d) = best?;
        // PCA refit on the inliers in one branch-free pass: sums of e and e e^T about a point
        // near the plane (the first inlier candidate), which keeps the covariance free of
        // cancellation.
        let origin = cand
            .iter()
            .map(|p| Vector3::from(*p))
            .find(|v| (n.dot(v) + d).abs() < cfg.floor_thresh)?;
        // Four lanes of partial sums, point 4 k + j into lane j: four times the independent
        // additions (the compiler may not reorder a floating-point sum itself). The lanes are
        // added pairwise at the end, so every build gives the same bits.
        let thresh = cfg.floor_thresh;
        let (o, m) = ([origin.x, origin.y, origin.z], [n.x, n.y, n.z]);
        // Per lane: count, the sums of e, then of e e^T (xx, xy, xz, yy, yz, zz).
        let mut lanes = [[0.0f64; 4]; 10];
        let mut add = |lane: usize, p: &[f64; 3]| {
            let w = f64::from(u8::from(
                (m[0] * p[0] + m[1] * p[1] + m[2] * p[2] + d).abs() < thresh,
            ));
            let e = [w * (p[0] - o[0]), w * (p[1] - o[1]), w * (p[2] - o[2])];
            let terms = [
                w,
                e[0],
                e[1],
                e[2],
                e[0] * e[0],
                e[0] * e[1],
                e[0] * e[2],
                e[1] * e[1],
                e[1] * e[2],
                e[2] * e[2],
            ];
            for (acc, t) in lanes.iter_mut().zip(terms) {
                acc[lane] += t;
            }
        };
        let fours = cand.chunks_exact(4);
        let rest = fours.remainder();
        for four in fours {
            for (lane, p) in four.iter().enumerate() {
                add(lane, p);
            }
        }
        for (lane, p) in rest.iter().enumerate() {
            add(lane, p);
        }
        let total = lanes.map(|l| (l[0] + l[1]) + (l[2] + l[3]));
        let count = total[0];
        let sum = [total[1], total[2], total[3]];
        let sum2 = [total[4], total[5], total[6], total[7], total[8], total[9]];
        if count < 3.0 {
            return None;
        }
        let mean = Vector3::from(sum) / count;
        let centroid = origin + mean;
        let c = |k: usize, i: usize, j: usize| sum2[k] - sum[i] * sum[j] / count;
        let (xy, xz, yz) = (c(1, 0, 1), c(2, 0, 2), c(4, 1, 2));
        let cov = Matrix3::new(c(0, 0, 0), xy, xz, xy, c(3, 1, 1), yz, xz, yz, c(5, 2, 2));
        let mut normal = match smallest_eigenvector(&cov, &n) {
            Some(v) => v,
            None => {
                let eig = SymmetricEigen::new(cov);
                let (min_idx, _) = eig
                    .eigenvalues
                    .iter()
                    .enumerate()
                    .min_by(|a, b| a.1.total_cmp(b.1))?;
                eig.eigenvectors.column(min_idx).into_owned()
            }
        };
        if normal.z < 0.0 {
            normal = -normal;
        }
        if !(normal.z >= cos_max) {
            return None;
        }
        Some(FloorPlane {
            normal: [normal.x, normal.y, normal.z],
            d: -normal.dot(&centroid),
        })
    }

    /// Keeps the cropped points at least `floor_thresh` above `plane` (or above z = 0).
    fn remove_floor(&mut self, plane: Option<&FloorPlane>) {
        let (n, d) = plane.map_or(([0.0, 0.0, 1.0], 0.0), |p| (p.normal, p.d));
        let thresh = self.config.floor_thresh;
        self.nonfloor.clear();
        let cropped = &self.cropped;
        let above = |p: &[f64; 3]| n[0] * p[0] + n[1] * p[1] + n[2] * p[2] + d >= thresh;
        extend_where(&mut self.nonfloor, cropped.iter().map(|p| (*p, above(p))));
    }

    /// Connected components of "x-y distance <= tolerance" over `nonfloor`, where the
    /// tolerance of two points is max(cluster_tol, cluster_tol_per_m x the farther one's range
    /// from the sensor): lidar returns spread with range. Fills `members` (grouped) and
    /// `comp_start`; returns the number of components.
    ///
    /// Grid cells have edge cluster_tol / sqrt 2, so the points of one cell are all within
    /// tolerance of each other and are joined at once (the dense grid's union-find is over
    /// its occupied cells); two nearby cells need one linking pair, and none is searched when
    /// they are joined already.
    fn cluster(&mut self, sensor_xy: [f64; 2]) -> usize {
        let n = self.nonfloor.len();
        let tol = self.config.cluster_tol;
        let per_m = self.config.cluster_tol_per_m;
        self.parent.clear();
        self.point_tol.clear();
        self.point_tol.extend(self.nonfloor.iter().map(|p| {
            let (dx, dy) = (p[0] - sensor_xy[0], p[1] - sensor_xy[1]);
            // A NaN (from a NaN sensor position) loses, as with `f64::max`.
            larger(per_m * (dx * dx + dy * dy).sqrt(), tol)
        }));
        let pts = &self.nonfloor;
        let ptol = &self.point_tol;
        let parent = &mut self.parent;
        // Joins two groups (each already connected: nodes `na` and `nb` of `parent`, points
        // `a` and `b`) if any pair links them.
        let link = |parent: &mut [u32], na: u32, nb: u32, a: &[u32], b: &[u32]| {
            let (ra, rb) = (find(parent, na), find(parent, nb));
            if ra == rb {
                return;
            }
            for &i in a {
                let p = &pts[i as usize];
                let ti = ptol[i as usize];
                for &j in b {
                    let q = &pts[j as usize];
                    let (dx, dy) = (p[0] - q[0], p[1] - q[1]);
                    let t = larger(ti, ptol[j as usize]);
                    if dx * dx + dy * dy <= t * t {
                        parent[ra.max(rb) as usize] = ra.min(rb);
                        return;
                    }
                }
            }
        };
        let cell_edge = tol * CELL_PER_TOL;
        // Cells to search around a cell whose points have tolerance up to `t`.
        // Points of cells k apart (Chebyshev) are at least (k - 1) cell edges apart, so a
        // tolerance t can link cells up to floor(t / edge) + 1 apart.
        // By a product nudged up rather than a division per cell: a reach one too large
        // only tests more cells, one too small could miss a link.
        let per_edge_up = (1.0 + 1e-9) / cell_edge;
        let reach = |t: f64| (floor_i64(t * per_edge_up) + 1).clamp(2, 64);
        // Half the cells within r of a cell (the other half sees this one): one reach for
        // the whole frame, from its largest tolerance.
        let neighbours = |r: i64, out: &mut Vec<(i64, i64)>| {
            out.clear();
            if r <= 2 {
                out.extend_from_slice(&FORWARD_NEIGHBOURS);
                return;
            }
            for dx in 0..=r {
                for dy in -r..=r {
                    if dx > 0 || dy > 0 {
                        out.push((dx, dy));
                    }
                }
            }
        };
        let frame_reach = reach(ptol.iter().copied().fold(tol, larger));
        let mut offsets = std::mem::take(&mut self.offsets);
        match &mut self.grid {
            ClusterGrid::Dense {
                dims,
                start,
                order,
                cell_of,
                occupied_before,
                occupied,
                cell_reach,
            } => {
                let (x0, y0) = (self.config.crop_min[0], self.config.crop_min[1]);
                let [nx, ny] = *dims;
                cell_of.clear();
                // Any partition into cells no wider than the edge gives correct components, so
                // the cells are found by multiplying by the inverse edge (a few ulps off, well
                // within the 1e-9 margin of CELL_PER_TOL) and rounding q - 1/2 to nearest, in
                // floating point throughout (it vectorises): a q on a boundary k goes to cell
                // k - 1 or k, either of which holds it within one edge.
                let per_edge = 1.0 / cell_edge;
                let (x_last, y_last) = ((nx - 1) as f64, (ny - 1) as f64);
                let cell_1d = |q: f64, last: f64| {
                    let k = ((q - 0.5) + DenseCells::ROUND) - DenseCells::ROUND;
                    smaller(larger(k, 0.0), last)
                };
                cell_of.extend(pts.iter().map(|p| {
                    let cx = cell_1d((p[0] - x0) * per_edge, x_last);
                    let cy = cell_1d((p[1] - y0) * per_edge, y_last);
                    (cx * ny as f64 + cy) as u32
                }));
                start.iter_mut().for_each(|s| *s = 0);
                count_runs(cell_of, start);
                // Occupied cells in index order, and for every cell how many come before
                // it, so the occupied cells of a column's run of cells are one slice.
                // With the prefix sums of the counts in the same pass, the running total in
                // a register (summing in place chains every cell through a store and a load).
                // Every cell is written at the list's end, which advances only past an
                // occupied one: no branch, and no `push` bookkeeping, per cell.
                occupied.clear();
                let mut before = 0u32;
                let mut total = 0u32;
                let cells = start.len() - 1;
                occupied.resize(cells, 0);
                for (c, (count, before_c)) in start[1..]
                    .iter_mut()
                    .zip(&mut occupied_before[..cells])
                    .enumerate()
                {
                    *before_c = before;
                    occupied[before as usize] = c as u32;
                    before += u32::from(*count > 0);
                    total += *count;
                    *count = total;
                }
                occupied.truncate(before as usize);
                occupied_before[cells] = before;
                order.clear();
                order.resize(n, 0);
                // Counting sort: points grouped by cell, in index order within a cell.
                let fill = &mut self.comp_start;
                fill.clear();
                fill.extend_from_slice(&start[..start.len() - 1]);
                scatter_runs(cell_of, fill, order);
                let members = |cell: usize| &order[start[cell] as usize..start[cell + 1] as usize];
                cell_reach.clear();
                let per_row = 1.0 / ny as f64;
                // Union-find over the occupied cells (by rank), not the points: a cell's
                // points are joined already.
                parent.extend(0..occupied.len() as u32);
                for &c in occupied.iter() {
                    let m = members(c as usize);
                    let mut t = tol;
                    let mut bounds = [
                        f64::INFINITY,
                        f64::INFINITY,
                        f64::NEG_INFINITY,
                        f64::NEG_INFINITY,
                    ];
                    for &i in m {
                        let p = &pts[i as usize];
                        t = larger(t, ptol[i as usize]);
                        bounds = [
                            smaller(bounds[0], p[0]),
                            smaller(bounds[1], p[1]),
                            larger(bounds[2], p[0]),
                            larger(bounds[3], p[1]),
                        ];
                    }
                    // The column by multiplying: an integer division per cell was a fifth of
                    // this pass. (c + 1/2) / ny lies at least 1/(2 ny) from an integer, far
                    // beyond the product's rounding for grids below 2^20 cells.
                    let column = ((f64::from(c) + 0.5) * per_row) as i64;
                    cell_reach.push(OccupiedCell {
                        reach: reach(t),
                        tol: t,
                        bounds,
                        column,
                        row: i64::from(c) - column * ny as i64,
                    });
                }
                // Forward half of the cells within the frame's reach: the occupied cells after
                // this one up to `frame_reach` columns and rows on, one run of ranks (fewer
                // loop exits than a run per column); two cells k apart (Chebyshev) are tested
                // only if k is within the reach of one of them.
                let cells = nx * ny;
                let span = frame_reach as usize * (ny + 1);
                for (rank, &c) in occupied.iter().enumerate() {
                    let c = c as usize;
                    let here = members(c);
                    let this = cell_reach[rank];
                    let last = occupied_before[(c + span + 1).min(cells)] as usize;
                    for (other, there) in cell_reach.iter().enumerate().take(last).skip(rank + 1) {
                        let k = (there.column - this.column).max((there.row - this.row).abs());
                        if k > this.reach.max(there.reach) {
                            continue;
                        }
                        // No pair can link when the two bounding boxes lie farther apart
                        // than either cell's largest tolerance.
                        let (b_here, b_there) = (this.bounds, there.bounds);
                        let gap_x =
                            larger(larger(b_there[0] - b_here[2], b_here[0] - b_there[2]), 0.0);
                        let gap_y =
                            larger(larger(b_there[1] - b_here[3], b_here[1] - b_there[3]), 0.0);
                        let t = larger(this.tol, there.tol);
                        if gap_x * gap_x + gap_y * gap_y <= t * t {
                            let there = members(occupied[other] as usize);
                            link(parent, rank as u32, other as u32, here, there);
                        }
                    }
                }
                // Components in order of their first cell; members grouped by component,
                // cell after cell.
                let label = &mut self.label;
                let first_of_root = &mut self.comp_of_root;
                let components = label_components(parent, label, first_of_root);
                let comp_start = &mut self.comp_start;
                comp_start.clear();
                comp_start.resize(components as usize + 1, 0);
                for (&c, &l) in occupied.iter().zip(label.iter()) {
                    comp_start[l as usize + 1] += start[c as usize + 1] - start[c as usize];
                }
                running_totals(comp_start);
                // Reuse first_of_root as the fill cursor.
                first_of_root.clear();
                first_of_root.extend_from_slice(&comp_start[..components as usize]);
                self.members.clear();
                self.members.resize(n, 0);
                for (&c, &l) in occupied.iter().zip(label.iter()) {
                    let m = members(c as usize);
                    let at = first_of_root[l as usize] as usize;
                    self.members[at..at + m.len()].copy_from_slice(m);
                    first_of_root[l as usize] += m.len() as u32;
                }
                self.offsets = offsets;
                return components as usize;
            }
            ClusterGrid::Sparse(map) => {
                parent.extend(0..n as u32);
                map.values_mut().for_each(Vec::clear);
                let cell =
                    |p: &[f64; 3]| (floor_i64(p[0] / cell_edge), floor_i64(p[1] / cell_edge));
                for (i, p) in pts.iter().enumerate() {
                    map.entry(cell(p)).or_default().push(i as u32);
                }
                for list in map.values() {
                    for &j in list.iter().skip(1) {
                        parent[j as usize] = list[0];
                    }
                }
                neighbours(frame_reach, &mut offsets);
                for (&(cx, cy), here) in map.iter() {
                    if here.is_empty() {
                        continue;
                    }
                    for &(dx, dy) in &offsets {
                        if let Some(there) = map.get(&(cx + dx, cy + dy)) {
                            if !there.is_empty() {
                                link(parent, here[0], there[0], here, there);
                            }
                        }
                    }
                }
            }
        }
        self.offsets = offsets;
        // The hash-map grid's union-find is over points: label components in order of their
        // first point, then group members by label.
        let components =
            label_components(&mut self.parent, &mut self.label, &mut self.comp_of_root);
        self.comp_start.clear();
        self.comp_start.resize(components as usize + 1, 0);
        count_runs(&self.label, &mut self.comp_start);
        running_totals(&mut self.comp_start);
        self.members.clear();
        self.members.resize(n, 0);
        // Reuse comp_of_root as the fill cursor.
        self.comp_of_root.clear();
        self.comp_of_root
            .extend_from_slice(&self.comp_start[..components as usize]);
        scatter_runs(&self.label, &mut self.comp_of_root, &mut self.members);
        components as usize
    }

    /// Outlier filter, centroid and outlines for every component large enough.
    fn wrap_clusters(&mut self, components: usize, sensor_xy: [f64; 2]) -> Vec<ClusterSummary> {
        let cfg = &self.config;
        let mut out = Vec::new();
        for comp in 0..components {
            let members =
                &self.members[self.comp_start[comp] as usize..self.comp_start[comp + 1] as usize];
            if members.len() < cfg.min_cluster {
                continue;
            }
            // The x-y points, and the sum of all the members (the centroid when the outlier
            // filter keeps them all: the same sum, in the same order).
            self.xy.clear();
            let mut sum = [0.0; 3];
            self.xy.extend(members.iter().map(|&i| {
                let p = self.nonfloor[i as usize];
                sum = [sum[0] + p[0], sum[1] + p[1], sum[2] + p[2]];
                [p[0], p[1]]
            }));
            // Outlier filter: distance to the coordinate-wise median point.
            let mut dropped_any = false;
            let mut limit = f64::INFINITY;
            if cfg.outlier_k > 0.0 && members.len() >= 3 {
                let keys = &mut self.scratch_keys;
                let mut median = [0.0; 2];
                for (axis, m) in median.iter_mut().enumerate() {
                    keys.clear();
                    keys.extend(self.xy.iter().map(|p| order_key(p[axis])));
                    *m = median_by_key(keys, &mut self.rank_scratch);
                }
                // Each point's distance, kept for the tests below (no second sqrt).
                let dists = &mut self.dists;
                dists.clear();
                dists.extend(self.xy.iter().map(|p| dist2(p, &median)));
                let farthest = dists.iter().copied().fold(0.0, larger);
                keys.clear();
                keys.extend(dists.iter().map(|&d| order_key(d)));
                let med_d = median_by_key(keys, &mut self.rank_scratch);
                // The limit is at least the median distance and the floor: when no point
                // lies beyond those, the deviations cannot drop any.
                if farthest > larger(med_d, cfg.outlier_min_m) {
                    for k in keys.iter_mut() {
                        *k = order_key((from_order_key(*k) - med_d).abs());
                    }
                    let mad = median_by_key(keys, &mut self.rank_scratch);
                    limit = (med_d + cfg.outlier_k * mad).max(cfg.outlier_min_m);
                    dropped_any = farthest > limit;
                }
            }
            let (kept_xy, centroid) = if dropped_any {
                // The kept points, and their sum, in member order.
                self.kept_xy.clear();
                let kept = self.xy.iter().zip(self.dists.iter());
                extend_where(&mut self.kept_xy, kept.map(|(p, &d)| (*p, !(d > limit))));
                let mut centroid = [0.0; 3];
                for (&i, &d) in members.iter().zip(self.dists.iter()) {
                    if d > limit {
                        continue;
                    }
                    let p = self.nonfloor[i as usize];
                    for a in 0..3 {
                        centroid[a] += p[a];
                    }
                }
                (&self.kept_xy[..], centroid)
            } else {
                (&self.xy[..], sum)
            };
            let n = kept_xy.len();
            if n < cfg.min_cluster {
                continue;
            }
            let centroid = centroid.map(|c| c / n as f64);
            let box_c = wrapping::box_circle(kept_xy);
            // Every outline depends only on the convex hull's vertices (reflections and
            // translations of interior points stay interior), so the circles are fitted to
            // those: a few instead of all the cluster's points.
            // Sorted for the hull's chain: only the points the octagon of the extremes leaves
            // (the hull's vertices are among them; a fraction of a cluster's points).
            wrapping::hull_candidates(kept_xy, &mut self.hull_xy);
            let sorted = wrapping::sorted_by_x_then_y(&self.hull_xy, &mut self.hull_scratch);
            wrapping::hull_vertices_of_sorted(sorted, &mut self.wrap_xy);
            let support = self.wrap_xy.len();
            let fallback = Circle {
                cx: centroid[0],
                cy: centroid[1],
                r: 0.0,
            };
            let mec = wrapping::min_enclosing_circle(&self.wrap_xy).unwrap_or(fallback);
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
                    wrapping::hidden_side_estimate(
                        &self.wrap_xy[..support],
                        [centroid[0], centroid[1]],
                        sensor_xy,
                        &cfg.visibility(),
                        &mut self.hidden_xy,
                    );
                    if cfg.wrapping == Wrapping::Hull {
                        hull = wrapping::convex_hull_indices(&self.hidden_xy)
                            .map(|idx| idx.into_iter().map(|i| self.hidden_xy[i]).collect());
                    }
                    grow(wrapping::min_enclosing_circle(&self.hidden_xy).unwrap_or(fallback))
                }
            };
            out.push(ClusterSummary {
                n,
                outliers: members.len() - n,
                centroid,
                box_circle: box_c,
                mec,
                obstacle,
                hull,
            });
        }
        out
    }
}

/// An occupied clustering cell: how many cells away its points can link, their largest
/// tolerance, their x-y bounding box (min x, min y, max x, max y), and where the cell is.
#[derive(Clone, Copy, Debug)]
struct OccupiedCell {
    reach: i64,
    tol: f64,
    bounds: [f64; 4],
    column: i64,
    row: i64,
}

/// Clustering cell edge over tolerance: below 1/sqrt 2, so a cell's diagonal is within tol.
const CELL_PER_TOL: f64 = std::f64::consts::FRAC_1_SQRT_2 * (1.0 - 1e-9);

/// Half of the 24 cells within two of a cell (the other half sees this one).
const FORWARD_NEIGHBOURS: [(i64, i64); 12] = [
    (1, -2),
    (1, -1),
    (1, 0),
    (1, 1),
    (1, 2),
    (2, -2),
    (2, -1),
    (2, 0),
    (2, 1),
    (2, 2),
    (0, 1),
    (0, 2),
];

/// The larger of two values by a plain comparison: `f64::max`'s NaN handling costs
/// instructions and keeps loops from vectorising. A NaN `a` loses (clustering sees cropped,
/// finite points, and puts anything else first).
#[inline(always)]
pub(crate) fn larger(a: f64, b: f64) -> f64 {
    if a > b {
        a
    } else {
        b
    }
}

/// The smaller of two values (see [`larger`]); a NaN `a` loses.
#[inline(always)]
pub(crate) fn smaller(a: f64, b: f64) -> f64 {
    if a < b {
        a
    } else {
        b
    }
}

/// floor(x) as an integer, without the libm call `f64::floor` becomes on baseline x86-64
/// (no SSE4.1); identical results for |x| < 2^63.
#[inline]
fn floor_i64(x: f64) -> i64 {
    let t = x as i64;
    t - i64::from((t as f64) > x)
}

/// Whether `p` lies in the box [lo, hi] (inclusive), without short-circuit branches; false
/// for NaN.
#[inline(always)]
fn in_box(p: &[f64; 3], lo: &[f64; 3], hi: &[f64; 3]) -> bool {
    (p[0] >= lo[0])
        & (p[0] <= hi[0])
        & (p[1] >= lo[1])
        & (p[1] <= hi[1])
        & (p[2] >= lo[2])
        & (p[2] <= hi[2])
}

/// Appends to `near` the points inside the box [lo, hi]; returns whether any point has a
/// non-finite coordinate (those are never inside).
///
/// The box test runs branch-free over blocks of 16 points, and a block wholly outside is
/// skipped at once (scan order gives long runs outside). x - x is NaN for NaN and infinities
/// (0 otherwise), so eight running sums flag a frame holding any.
fn box_prefilter(
    points: &[[f64; 3]],
    lo: [f64; 3],
    hi: [f64; 3],
    near: &mut Vec<[f64; 3]>,
) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx") {
            // SAFETY: the CPU has AVX (checked just above).
            return unsafe { box_prefilter_avx(points, lo, hi, near) };
        }
    }
    box_prefilter_body(points, lo, hi, near)
}

/// [`box_prefilter_body`] in AVX intrinsics: a block's coordinates are compared as they lie
/// in memory (x0 y0 z0 x1 | y1 z1 x2 y2 | z2 x3 y3 z3) against bounds laid out the same way,
/// so no lane shuffling, and the per-coordinate results become one bit mask in a register.
/// The same comparisons, so the same points; the non-finite flag ORs x - x (+0 when finite).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
unsafe fn box_prefilter_avx(
    points: &[[f64; 3]],
    lo: [f64; 3],
    hi: [f64; 3],
    near: &mut Vec<[f64; 3]>,
) -> bool {
    use std::arch::x86_64::*;
    near.clear();
    near.reserve(points.len());
    // Lane j of the vector starting at flat index 4 g holds coordinate (4 g + j) mod 3.
    let laid_out =
        |b: [f64; 3], s: usize| _mm256_setr_pd(b[s % 3], b[(s + 1) % 3], b[(s + 2) % 3], b[s % 3]);
    let lo_v = [laid_out(lo, 0), laid_out(lo, 1), laid_out(lo, 2)];
    let hi_v = [laid_out(hi, 0), laid_out(hi, 1), laid_out(hi, 2)];
    let mut bad = _mm256_setzero_pd();
    let blocks = points.chunks_exact(16);
    let tail = blocks.remainder();
    for block in blocks {
        // Bit 3 i + c: coordinate c of point i is within its bounds.
        let mut mask = 0u64;
        for (t, four_points) in block.as_flattened().chunks_exact(12).enumerate() {
            let mut bits = 0u64;
            for (s, four) in four_points.chunks_exact(4).enumerate() {
                let v = _mm256_loadu_pd(four.as_ptr());
                let ok = _mm256_and_pd(
                    _mm256_cmp_pd::<_CMP_GE_OQ>(v, lo_v[s]),
                    _mm256_cmp_pd::<_CMP_LE_OQ>(v, hi_v[s]),
                );
                bits |= (_mm256_movemask_pd(ok) as u64) << (4 * s);
                bad = _mm256_or_pd(bad, _mm256_sub_pd(v, v));
            }
            mask |= bits << (12 * t);
        }
        const EVERY_POINT: u64 = 0x2492_4924_9249;
        let mut inside = mask & (mask >> 1) & (mask >> 2) & EVERY_POINT;
        if inside == EVERY_POINT {
            near.extend_from_slice(block);
            continue;
        }
        while inside != 0 {
            near.push(block[inside.trailing_zeros() as usize / 3]);
            inside &= inside - 1;
        }
    }
    let flagged = _mm256_cmp_pd::<_CMP_NEQ_UQ>(bad, _mm256_setzero_pd());
    let mut any_bad = _mm256_movemask_pd(flagged) != 0;
    for p in tail {
        any_bad |= !p.iter().all(|c| c.is_finite());
        if in_box(p, &lo, &hi) {
            near.push(*p);
        }
    }
    any_bad
}

// `x - x` is the point: it is NaN exactly when x is not finite.
#[allow(clippy::eq_op)]
#[inline(always)]
fn box_prefilter_body(
    points: &[[f64; 3]],
    lo: [f64; 3],
    hi: [f64; 3],
    near: &mut Vec<[f64; 3]>,
) -> bool {
    let in_box = |p: &[f64; 3]| in_box(p, &lo, &hi);
    near.clear();
    let mut poison = [0.0f64; 8];
    let blocks = points.chunks_exact(16);
    let tail = blocks.remainder();
    for block in blocks {
        let mut inside = [0u8; 16];
        for (o, p) in inside.iter_mut().zip(block) {
            *o = u8::from(in_box(p));
        }
        for c in block.as_flattened().chunks_exact(8) {
            for k in 0..8 {
                poison[k] += c[k] - c[k];
            }
        }
        if u128::from_le_bytes(inside) == 0 {
            continue;
        }
        extend_where(near, block.iter().zip(inside).map(|(p, o)| (*p, o != 0)));
    }
    for p in tail {
        poison[0] += (p[0] - p[0]) + (p[1] - p[1]) + (p[2] - p[2]);
        if in_box(p) {
            near.push(*p);
        }
    }
    poison.iter().any(|&v| v != 0.0)
}

/// Appends to `dst` the items paired with `true`, without a branch per item: each is written
/// past the end and the length advances only if it is kept (in scan order points go in and
/// out of a box or a band often, and a branch mispredicts there).
#[inline(always)]
pub(crate) fn extend_where<T: Copy>(
    dst: &mut Vec<T>,
    items: impl ExactSizeIterator<Item = (T, bool)>,
) {
    let n = items.len();
    dst.reserve(n);
    let start = dst.len();
    let spare = &mut dst.spare_capacity_mut()[..n];
    let mut kept = 0;
    for (i, (item, keep)) in items.enumerate() {
        // kept <= i < n: in bounds (the iterator's exact length is only trusted through
        // the bounds check).
        if let Some(slot) = spare.get_mut(kept) {
            slot.write(item);
        }
        kept += usize::from(keep & (i < n));
    }
    // SAFETY: slots start..start + kept were written above (a slot is written before the
    // count passes it) and lie within the capacity reserved.
    unsafe { dst.set_len(start + kept.min(n)) };
}

/// Adds each key's occurrences to `counts[key + 1]`. Consecutive points usually share a cell
/// or a cluster, so a run of equal keys is counted in a register: a `+=` in memory per point
/// chains every point through a store and a load.
fn count_runs(keys: &[u32], counts: &mut [u32]) {
    let Some((&first, rest)) = keys.split_first() else {
        return;
    };
    let (mut key, mut run) = (first, 1);
    for &k in rest {
        if k == key {
            run += 1;
        } else {
            counts[key as usize + 1] += run;
            (key, run) = (k, 1);
        }
    }
    counts[key as usize + 1] += run;
}

/// Each entry becomes the sum of the entries up to it, the total kept in a register (summing
/// in place chains every entry through a store and a load).
fn running_totals(v: &mut [u32]) {
    let mut total = 0;
    for x in v.iter_mut() {
        total += *x;
        *x = total;
    }
}

/// Counting sort's scatter: `out[cursor[keys[i]]++] = i` for every i, with the cursor of a
/// run of equal keys held in a register (see [`count_runs`]).
fn scatter_runs(keys: &[u32], cursor: &mut [u32], out: &mut [u32]) {
    let Some(&first) = keys.first() else {
        return;
    };
    let (mut key, mut at) = (first, cursor[first as usize]);
    for (i, &k) in keys.iter().enumerate() {
        if k != key {
            cursor[key as usize] = at;
            (key, at) = (k, cursor[k as usize]);
        }
        out[at as usize] = i as u32;
        at += 1;
    }
    cursor[key as usize] = at;
}

/// Cell indices of the dense voxel index over the crop box.
///
/// floor(p / leaf) without divisions: q = p x (1 / leaf) is within 4e-7 of p / leaf while
/// cell indices stay below 2^30, so the floors agree unless q lies that close to an integer,
/// and there the division decides. Adding 1.5 x 2^52 rounds q - 1/2 to an integer held in
/// the low mantissa bits.
struct DenseCells {
    leaf: f64,
    inv_leaf: f64,
    kmin: [i64; 3],
    dims: [u64; 3],
    small_cells: bool,
}

impl DenseCells {
    /// 1.5 x 2^52: (q - 1/2) + ROUND rounds q - 1/2 to an integer held in the low mantissa
    /// bits (for |q| < 2^51).
    const ROUND: f64 = 6_755_399_441_055_744.0;

    fn new(leaf: f64, kmin: [i64; 3], dims: [usize; 3]) -> Self {
        let dims = dims.map(|d| d as u64);
        Self {
            leaf,
            inv_leaf: 1.0 / leaf,
            kmin,
            dims,
            small_cells: kmin
                .iter()
                .zip(dims.iter())
                .all(|(&k, &d)| k.unsigned_abs() + d + 1 < 1 << 30),
        }
    }

    /// [`Self::codes`] for a point outside the grid.
    const OUTSIDE: u32 = u32::MAX;
    /// [`Self::codes`] for a point within 1e-6 of a cell boundary: [`Self::index`] decides.
    const UNCLEAR: u32 = u32::MAX - 1;

    /// Per point, its cell index, [`Self::OUTSIDE`] or [`Self::UNCLEAR`], into `out`: the
    /// arithmetic of [`Self::index`]'s fast path, four points at a time with AVX.
    fn codes(&self, points: &[[f64; 3]], out: &mut Vec<u32>) {
        out.clear();
        #[cfg(target_arch = "x86_64")]
        {
            // Cell indices below 2^31 convert exactly to i32 lanes (and leave the two codes
            // free).
            let cells_fit = self.dims.iter().product::<u64>() < 1 << 31;
            if self.small_cells && cells_fit && std::arch::is_x86_feature_detected!("avx") {
                // SAFETY: the CPU has AVX (checked just above).
                unsafe { self.codes_avx(points, out) };
                return;
            }
        }
        out.extend(points.iter().map(|p| self.code(p)));
    }

    fn code(&self, p: &[f64; 3]) -> u32 {
        self.index(p).map_or(Self::OUTSIDE, |c| c as u32)
    }

    /// [`Self::codes`] in AVX intrinsics: four points' coordinates transposed to one vector
    /// per axis, then the fast path's rounding, boundary and range tests in f64 lanes (the
    /// integers involved are exact there).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    unsafe fn codes_avx(&self, points: &[[f64; 3]], out: &mut Vec<u32>) {
        use std::arch::x86_64::*;
        out.reserve(points.len());
        let round = _mm256_set1_pd(Self::ROUND);
        let half = _mm256_set1_pd(0.5);
        let inv = _mm256_set1_pd(self.inv_leaf);
        let (near_lo, near_hi) = (_mm256_set1_pd(1e-6), _mm256_set1_pd(1.0 - 1e-6));
        let zero = _mm256_setzero_pd();
        let kmin = self.kmin.map(|k| _mm256_set1_pd(k as f64));
        let dims = self.dims.map(|d| _mm256_set1_pd(d as f64));
        // As i32 lanes: -1 is OUTSIDE, -2 UNCLEAR.
        let (outside, unclear) = (_mm256_set1_pd(-1.0), _mm256_set1_pd(-2.0));
        let blocks = points.chunks_exact(4);
        let tail = blocks.remainder();
        for four in blocks {
            let at = four.as_flattened().as_ptr();
            // x0 y0 z0 x1 | y1 z1 x2 y2 | z2 x3 y3 z3
            let (v0, v1, v2) = (
                _mm256_loadu_pd(at),
                _mm256_loadu_pd(at.add(4)),
                _mm256_loadu_pd(at.add(8)),
            );
            let lo = _mm256_permute2f128_pd::<0x30>(v0, v1); // x0 y0 | x2 y2
            let mid = _mm256_permute2f128_pd::<0x21>(v0, v2); // z0 x1 | z2 x3
            let hi = _mm256_permute2f128_pd::<0x30>(v1, v2); // y1 z1 | y3 z3
            let axes = [
                _mm256_blend_pd::<0b1010>(lo, mid),
                _mm256_shuffle_pd::<0b0101>(lo, hi),
                _mm256_blend_pd::<0b1010>(mid, hi),
            ];
            let mut clear = _mm256_castsi256_pd(_mm256_set1_epi64x(-1));
            let mut inside = clear;
            let mut rel = [zero; 3];
            for a in 0..3 {
                let q = _mm256_mul_pd(axes[a], inv);
                let k = _mm256_sub_pd(_mm256_add_pd(_mm256_sub_pd(q, half), round), round);
                let f = _mm256_sub_pd(q, k);
                clear = _mm256_and_pd(
                    clear,
                    _mm256_and_pd(
                        _mm256_cmp_pd::<_CMP_GT_OQ>(f, near_lo),
                        _mm256_cmp_pd::<_CMP_LT_OQ>(f, near_hi),
                    ),
                );
                rel[a] = _mm256_sub_pd(k, kmin[a]);
                inside = _mm256_and_pd(
                    inside,
                    _mm256_and_pd(
                        _mm256_cmp_pd::<_CMP_GE_OQ>(rel[a], zero),
                        _mm256_cmp_pd::<_CMP_LT_OQ>(rel[a], dims[a]),
                    ),
                );
            }
            let index = _mm256_add_pd(
                _mm256_mul_pd(
                    _mm256_add_pd(_mm256_mul_pd(rel[0], dims[1]), rel[1]),
                    dims[2],
                ),
                rel[2],
            );
            let code = _mm256_blendv_pd(unclear, _mm256_blendv_pd(outside, index, inside), clear);
            let lanes = _mm256_cvttpd_epi32(code);
            let spare = out.spare_capacity_mut();
            // SAFETY: four slots were reserved per four points.
            _mm_storeu_si128(spare.as_mut_ptr().cast(), lanes);
            out.set_len(out.len() + 4);
        }
        out.extend(tail.iter().map(|p| self.code(p)));
    }

    /// The index of `p`'s cell, if inside the grid.
    #[inline(always)]
    fn index(&self, p: &[f64; 3]) -> Option<usize> {
        const ROUND: f64 = DenseCells::ROUND;
        let inv = self.inv_leaf;
        let q = [p[0] * inv, p[1] * inv, p[2] * inv];
        let y = [
            (q[0] - 0.5) + ROUND,
            (q[1] - 0.5) + ROUND,
            (q[2] - 0.5) + ROUND,
        ];
        let f = [
            q[0] - (y[0] - ROUND),
            q[1] - (y[1] - ROUND),
            q[2] - (y[2] - ROUND),
        ];
        let clear = self.small_cells
            & (f[0] > 1e-6)
            & (f[0] < 1.0 - 1e-6)
            & (f[1] > 1e-6)
            & (f[1] < 1.0 - 1e-6)
            & (f[2] > 1e-6)
            & (f[2] < 1.0 - 1e-6);
        let k = if clear {
            let round_bits = ROUND.to_bits() as i64;
            y.map(|c| c.to_bits() as i64 - round_bits)
        } else {
            p.map(|c| floor_i64(c / self.leaf))
        };
        let [kx, ky, kz] = [0, 1, 2].map(|i| (k[i] - self.kmin[i]) as u64);
        let d = self.dims;
        // One unsigned comparison per axis also rejects negatives.
        if (kx >= d[0]) | (ky >= d[1]) | (kz >= d[2]) {
            return None;
        }
        Some(((kx * d[1] + ky) * d[2] + kz) as usize)
    }
}

/// Adds `p` to the voxel at `cell` of the dense index.
#[inline(always)]
fn add_to_voxel(
    p: &[f64; 3],
    cell: usize,
    slot: &mut [u32],
    sums: &mut Vec<[f64; 4]>,
    touched: &mut Vec<u32>,
    shared: &mut Vec<u32>,
) {
    let s = &mut slot[cell];
    if *s == 0 {
        // A new voxel starts with the point itself (no read back of a freshly stored zero).
        sums.push([p[0], p[1], p[2], 1.0]);
        *s = sums.len() as u32;
        touched.push(cell as u32);
        return;
    }
    let acc = &mut sums[*s as usize - 1];
    if acc[3] == 1.0 {
        shared.push(*s - 1);
    }
    acc[0] += p[0];
    acc[1] += p[1];
    acc[2] += p[2];
    acc[3] += 1.0;
}

/// The voxel the last points went to, its sums held in registers: consecutive returns of a
/// scan often share a voxel, and adding each to the sums in memory chains them through a
/// store and a load. The sums are the same, added in the same order.
struct VoxelRun {
    /// `usize::MAX` before the first point.
    cell: usize,
    id: usize,
    acc: [f64; 4],
}

impl VoxelRun {
    fn new() -> Self {
        Self {
            cell: usize::MAX,
            id: 0,
            acc: [0.0; 4],
        }
    }

    #[inline(always)]
    fn add(
        &mut self,
        p: &[f64; 3],
        cell: usize,
        slot: &mut [u32],
        sums: &mut Vec<[f64; 4]>,
        touched: &mut Vec<u32>,
    ) {
        if cell != self.cell {
            self.flush(sums);
            let s = &mut slot[cell];
            if *s == 0 {
                sums.push([0.0; 4]);
                *s = sums.len() as u32;
                touched.push(cell as u32);
                self.acc = [0.0; 4];
            } else {
                self.acc = sums[*s as usize - 1];
            }
            (self.id, self.cell) = (*s as usize - 1, cell);
        }
        self.acc = [
            self.acc[0] + p[0],
            self.acc[1] + p[1],
            self.acc[2] + p[2],
            self.acc[3] + 1.0,
        ];
    }

    fn flush(&self, sums: &mut [[f64; 4]]) {
        if self.cell != usize::MAX {
            sums[self.id] = self.acc;
        }
    }
}

/// The unit eigenvector of the smallest eigenvalue of the symmetric positive semi-definite
/// `cov`, by power iteration on its adjugate from `guess`; None when that has not settled
/// (the two smallest eigenvalues close) or settled on another eigenvector, for the general
/// solver.
///
/// adj(C) has C's eigenvectors with eigenvalues l2 l3, l1 l3, l1 l2 (l1 the smallest), so each
/// step shrinks the other directions by l1 / l2: about 1e-3 on a floor (noise depth over
/// extent, squared). A fraction of a full symmetric eigendecomposition's time, as exact.
fn smallest_eigenvector(cov: &Matrix3<f64>, guess: &Vector3<f64>) -> Option<Vector3<f64>> {
    let c = |i: usize, j: usize| cov[(i, j)];
    let (xx, xy, xz, yy, yz, zz) = (c(0, 0), c(0, 1), c(0, 2), c(1, 1), c(1, 2), c(2, 2));
    let (axx, ayy, azz) = (yy * zz - yz * yz, xx * zz - xz * xz, xx * yy - xy * xy);
    let (axy, axz, ayz) = (xz * yz - xy * zz, xy * yz - xz * yy, xy * xz - xx * yz);
    let adj = Matrix3::new(axx, axy, axz, axy, ayy, ayz, axz, ayz, azz);
    // Squaring squares the ratio: adj^8 leaves (l1 / l2)^8 of the other directions, 1e-24
    // on a floor. Each square is scaled by its trace (the matrices are positive
    // semi-definite) so no entry overflows.
    let mut power = adj;
    for _ in 0..3 {
        let trace = power.trace();
        if !(trace > 0.0 && trace.is_finite()) {
            return None;
        }
        power *= 1.0 / trace;
        power *= power;
    }
    let v = (power * guess).try_normalize(0.0)?;
    // One more step must not move it (the two smallest eigenvalues close: it would). What it
    // moves bounds the error: 1e-14 on a floor, up to 1e-11 on badly conditioned sets; 1e-9
    // rad is a nanometre at a metre.
    let w = (adj * v).try_normalize(0.0)?;
    if !((w - v).norm() <= 1e-9) {
        return None;
    }
    // The other two eigenvalues are the roots of x^2 - p x + q; a guess orthogonal to the
    // smallest's eigenvector would have led to another one, so check.
    let lambda = w.dot(&(cov * w));
    let p = (xx + yy + zz) - lambda;
    let q = (axx + ayy + azz) - lambda * p;
    let smaller_root = 0.5 * (p - (p * p - 4.0 * q).max(0.0).sqrt());
    let slack = 1e-12 * (xx + yy + zz).abs();
    (smaller_root >= lambda - slack).then_some(w)
}

/// x-y distance (plain sqrt: `hypot` is a slow libm call and these values never overflow).
#[inline]
fn dist2(p: &[f64; 2], q: &[f64; 2]) -> f64 {
    let (dx, dy) = (p[0] - q[0], p[1] - q[1]);
    (dx * dx + dy * dy).sqrt()
}

/// Labels every node of the union-find `parent` with its component, components numbered in
/// order of their first node; returns how many. `first_of_root` is scratch (ends holding
/// each root's label).
fn label_components(parent: &mut [u32], label: &mut Vec<u32>, first_of_root: &mut Vec<u32>) -> u32 {
    let nodes = parent.len();
    label.clear();
    first_of_root.clear();
    first_of_root.resize(nodes, u32::MAX);
    let mut components = 0u32;
    for node in 0..nodes {
        let r = find(parent, node as u32) as usize;
        if first_of_root[r] == u32::MAX {
            first_of_root[r] = components;
            components += 1;
        }
        label.push(first_of_root[r]);
    }
    components
}

fn find(parent: &mut [u32], mut i: u32) -> u32 {
    while parent[i as usize] != i {
        let g = parent[parent[i as usize] as usize];
        parent[i as usize] = g;
        i = g;
    }
    i
}

/// A u64 whose unsigned order is `f64::total_cmp`'s: integer comparisons select faster.
#[inline]
fn order_key(x: f64) -> u64 {
    let b = x.to_bits();
    if b >> 63 == 1 {
        !b
    } else {
        b | 1 << 63
    }
}

/// The inverse of [`order_key`].
#[inline]
fn from_order_key(k: u64) -> f64 {
    f64::from_bits(if k >> 63 == 1 { k & !(1 << 63) } else { !k })
}

/// The median (upper median for even counts, the element of rank n / 2 in `f64::total_cmp`'s
/// order) of the values `keys` hold as [`order_key`]s, 0 for none; reorders `keys`.
///
/// Up to [`RANK_SELECT_MAX`] keys, with AVX2, the element with exactly n / 2 keys below it
/// is looked for first, counting four keys per comparison: a cluster's few dozen values
/// take a fraction of a selection's time, whose partitions branch on the data. Ties across
/// the middle leave no such element, and the selection decides.
fn median_by_key(keys: &mut [u64], scratch: &mut Vec<i64>) -> f64 {
    if keys.is_empty() {
        return 0.0;
    }
    let mid = keys.len() / 2;
    #[cfg(target_arch = "x86_64")]
    {
        if keys.len() <= RANK_SELECT_MAX && std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked just above).
            if let Some(k) = unsafe { key_of_rank_avx2(keys, mid, scratch) } {
                return from_order_key(k);
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = scratch;
    from_order_key(*keys.select_nth_unstable(mid).1)
}

/// The most keys [`median_by_key`] counts ranks over (the counting grows as n^2).
const RANK_SELECT_MAX: usize = 96;

/// The key with exactly `rank` keys below it, if one has (none when equal keys straddle
/// `rank`). `scratch` takes the keys as signed integers (the order kept: the sign bit
/// flipped), padded to a multiple of four with the largest, which is below none.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn key_of_rank_avx2(keys: &[u64], rank: usize, scratch: &mut Vec<i64>) -> Option<u64> {
    use std::arch::x86_64::*;
    scratch.clear();
    scratch.extend(keys.iter().map(|&k| (k ^ 1 << 63) as i64));
    scratch.resize(keys.len().next_multiple_of(4), i64::MAX);
    for (i, &key) in scratch[..keys.len()].iter().enumerate() {
        let this = _mm256_set1_epi64x(key);
        let mut below = _mm256_setzero_si256();
        for four in scratch.chunks_exact(4) {
            let v = _mm256_loadu_si256(four.as_ptr().cast());
            // All ones (-1) where v < this: subtracting counts it.
            below = _mm256_sub_epi64(below, _mm256_cmpgt_epi64(this, v));
        }
        let mut lanes = [0i64; 4];
        _mm256_storeu_si256(lanes.as_mut_ptr().cast(), below);
        if (lanes[0] + lanes[1]) + (lanes[2] + lanes[3]) == rank as i64 {
            return Some(keys[i]);
        }
    }
    None
}

/// The whole pipeline once, with the sensor at the base origin (a convenience for one-off
/// frames; a [`Pipeline`] reuses its buffers across frames).
pub fn perceive(points_base: &[[f64; 3]], cfg: &PerceptionConfig) -> PerceptionOutput {
    Pipeline::new(cfg.clone()).process(points_base, [0.0, 0.0])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The general solver's eigenvector of the smallest eigenvalue.
    fn eigen_smallest(cov: &Matrix3<f64>) -> (f64, f64, Vector3<f64>) {
        let eig = SymmetricEigen::new(*cov);
        let mut order = [0, 1, 2];
        order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
        let v = eig.eigenvectors.column(order[0]).into_owned();
        (eig.eigenvalues[order[0]], eig.eigenvalues[order[1]], v)
    }

    /// C = R diag(l) R^T for the rotation of angle `a` about `axis`.
    fn covariance(l: [f64; 3], axis: [f64; 3], a: f64) -> Matrix3<f64> {
        let r = Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(Vector3::from(axis)), a);
        r.matrix() * Matrix3::from_diagonal(&Vector3::from(l)) * r.matrix().transpose()
    }

    proptest::proptest! {
        #[test]
        fn median_by_key_is_the_element_of_rank_half(
            values in proptest::collection::vec(
                proptest::prop_oneof![
                    proptest::sample::select(vec![0.0, -0.0, 1.5, -2.0, 1e-300, f64::INFINITY]),
                    -10.0f64..10.0,
                ],
                0..130,
            ),
        ) {
            let mut keys: Vec<u64> = values.iter().map(|&v| order_key(v)).collect();
            let mut sorted = values.clone();
            sorted.sort_by(f64::total_cmp);
            let expected = sorted.get(sorted.len() / 2).copied().unwrap_or(0.0);
            let got = median_by_key(&mut keys, &mut Vec::new());
            proptest::prop_assert_eq!(got.to_bits(), expected.to_bits(), "{:?}", values);
        }

        /// Power iteration on the adjugate finds what the symmetric eigensolver finds, or
        /// declines (and the solver is used).
        #[test]
        fn smallest_eigenvector_matches_the_eigensolver(
            l in (1e-7f64..1e-2, 1e-3f64..1.0, 1e-3f64..1.0),
            axis in (-1.0f64..1.0, -1.0f64..1.0, 0.1f64..1.0),
            angle in -0.3f64..0.3,
            guess in (-0.3f64..0.3, -0.3f64..0.3),
        ) {
            let cov = covariance([l.0, l.1, l.2], [axis.0, axis.1, axis.2], angle);
            let (l1, l2, expected) = eigen_smallest(&cov);
            let got = smallest_eigenvector(&cov, &Vector3::new(guess.0, guess.1, 1.0));
            if l1 < 0.01 * l2 {
                let v = got.expect("well separated: it settles");
                proptest::prop_assert!(v.cross(&expected).norm() < 1e-9, "{v} vs {expected}");
            } else if let Some(v) = got {
                // Close eigenvalues: any answer must still be the smallest's direction, to
                // what the data allows.
                let lambda = v.dot(&(cov * v));
                proptest::prop_assert!(lambda <= l1 + 1e-9 * (l1 + l2), "{lambda} vs {l1}");
            }
        }
    }

    #[test]
    fn order_keys_sort_as_total_cmp_and_round_trip() {
        let values = [
            f64::NEG_INFINITY,
            -3.5,
            -1e-300,
            -f64::MIN_POSITIVE / 2.0,
            -0.0,
            0.0,
            f64::MIN_POSITIVE / 2.0,
            1e-300,
            0.25,
            7.0,
            f64::INFINITY,
        ];
        for a in values {
            assert_eq!(from_order_key(order_key(a)).to_bits(), a.to_bits());
            for b in values {
                assert_eq!(order_key(a).cmp(&order_key(b)), a.total_cmp(&b), "{a} {b}");
            }
        }
        let mut keys: Vec<u64> = [0.3, -2.0, 5.0, -0.1, 0.3].map(order_key).to_vec();
        assert_eq!(median_by_key(&mut keys, &mut Vec::new()), 0.3);
        assert_eq!(median_by_key(&mut [], &mut Vec::new()), 0.0);
    }

    #[test]
    fn smallest_eigenvector_refuses_or_is_right_on_hard_cases() {
        // Exactly planar points (a noise-free floor): one step.
        let flat = covariance([0.0, 0.3, 0.5], [0.2, -0.1, 1.0], 0.1);
        let v = smallest_eigenvector(&flat, &Vector3::z()).unwrap();
        assert!(v.cross(&eigen_smallest(&flat).2).norm() < 1e-12);
        // A guess orthogonal to the answer converges to another eigenvector: refused.
        let diag = Matrix3::from_diagonal(&Vector3::new(1e-4, 0.01, 0.5));
        assert!(smallest_eigenvector(&diag, &Vector3::new(0.0, 1.0, 1.0)).is_none());
        // The two smallest eigenvalues nearly equal: no fast contraction, refused.
        let close = Matrix3::from_diagonal(&Vector3::new(0.1, 0.1 + 1e-9, 0.5));
        assert!(smallest_eigenvector(&close, &Vector3::new(0.3, 0.3, 1.0)).is_none());
        // Degenerate and non-finite input.
        assert!(smallest_eigenvector(&Matrix3::zeros(), &Vector3::z()).is_none());
        let mut nan = diag;
        nan[(0, 0)] = f64::NAN;
        assert!(smallest_eigenvector(&nan, &Vector3::z()).is_none());
    }

    fn floor_and_pole() -> Vec<[f64; 3]> {
        let mut pts = Vec::new();
        for i in 0..40 {
            for j in 0..40 {
                pts.push([i as f64 * 0.1, -2.0 + j as f64 * 0.1, 0.0]);
            }
        }
        for k in 0..20 {
            let a = k as f64 * 0.3;
            for z in 1..10 {
                pts.push([2.0 + 0.2 * a.cos(), 0.5 + 0.2 * a.sin(), z as f64 * 0.1]);
            }
        }
        pts
    }

    /// A frame of floor (tilted by `tilt_deg` about x and y) and a few objects, seeded.
    fn cluttered(seed: u64, tilt_deg: f64) -> Vec<[f64; 3]> {
        let mut rng = SplitMix64(seed);
        let mut u = move || (rng.next() >> 11) as f64 / (1u64 << 53) as f64;
        let (sa, ca) = tilt_deg.to_radians().sin_cos();
        let mut pts = Vec::new();
        for _ in 0..3000 {
            let (x, y) = (-2.0 + 6.0 * u(), -2.5 + 5.0 * u());
            // Floor z = tan(tilt) * (x + y) / sqrt 2, with 5 mm noise.
            let z = sa / ca * (x + y) / 2f64.sqrt() + 0.005 * (u() - 0.5);
            pts.push([x, y, z]);
        }
        // Beyond the crop box (on the floor and above it): cropped away.
        for _ in 0..500 {
            let (x, y) = (4.0 + 6.0 * u(), -6.0 + 12.0 * u());
            pts.push([x, y, 2.0 * u()]);
        }
        for (cx, cy, r) in [(1.0, 1.0, 0.1), (2.5, -1.0, 0.3), (-1.0, 0.0, 0.2)] {
            for _ in 0..150 {
                let a = std::f64::consts::TAU * u();
                pts.push([cx + r * a.cos(), cy + r * a.sin(), 0.1 + 1.2 * u()]);
            }
        }
        pts
    }

    #[test]
    fn finds_the_pole_and_the_floor() {
        let out = perceive(&floor_and_pole(), &PerceptionConfig::default());
        assert_eq!(out.counts.clusters, 1, "{out:?}");
        let c = out.clusters[0].box_circle;
        assert!(
            (c.cx - 2.0).abs() < 0.05 && (c.cy - 0.5).abs() < 0.05,
            "{c:?}"
        );
        assert!(c.r > 0.2 && c.r < 0.35, "{c:?}");
        let plane = out.floor_plane.unwrap();
        assert!(plane.normal[2] > 0.999 && plane.d.abs() < 1e-6);
    }

    /// The pipeline on `pts` with `cfg` cropping first (the dense voxel index and its
    /// prefilter), and voxelising the whole frame first (the reference path).
    fn crop_first_and_voxel_first(
        pts: &[[f64; 3]],
        cfg: &PerceptionConfig,
    ) -> (PerceptionOutput, PerceptionOutput) {
        let crop_first = PerceptionConfig {
            crop_first: true,
            ..cfg.clone()
        };
        let voxel_first = PerceptionConfig {
            crop_first: false,
            ..cfg.clone()
        };
        (perceive(pts, &crop_first), perceive(pts, &voxel_first))
    }

    #[test]
    fn crop_first_gives_the_same_result_as_voxel_first() {
        for seed in 0..20 {
            let pts = cluttered(seed, 1.5);
            let (fast, reference) = crop_first_and_voxel_first(&pts, &PerceptionConfig::default());
            assert_eq!(fast.counts.crop, reference.counts.crop);
            assert!(fast.counts.voxel < reference.counts.voxel, "seed {seed}");
            assert_eq!(fast.floor_plane, reference.floor_plane);
            assert_eq!(fast.clusters, reference.clusters, "seed {seed}");
            assert_eq!(fast.counts.clusters, 3, "seed {seed}");
        }
    }

    #[test]
    fn cell_codes_match_the_scalar_index() {
        // Four points at a time (AVX) against one at a time, on boundaries, near them,
        // outside the grid on every side, and a tail that is not a multiple of four.
        let leaf = 0.05;
        let cells = DenseCells::new(leaf, [-4, -10, -4], [41, 21, 41]);
        let mut rng = SplitMix64(11);
        let mut pts = Vec::new();
        for k in -60..80 {
            for off in [0.0, 1e-15, -1e-15, 1e-9, -1e-7, 0.013, 0.049] {
                let x = k as f64 * leaf + off;
                pts.push([x, 0.5 * x - 0.3, 1.9 - x]);
            }
        }
        for _ in 0..2001 {
            let u = |r: &mut SplitMix64| (r.next() >> 11) as f64 / (1u64 << 53) as f64;
            pts.push([
                4.0 * u(&mut rng) - 1.5,
                3.0 * u(&mut rng) - 1.5,
                3.0 * u(&mut rng) - 0.7,
            ]);
        }
        let mut codes = Vec::new();
        cells.codes(&pts, &mut codes);
        assert_eq!(codes.len(), pts.len());
        let (mut unclear, mut outside) = (0, 0);
        for (p, &code) in pts.iter().zip(&codes) {
            match code {
                DenseCells::UNCLEAR => unclear += 1,
                DenseCells::OUTSIDE => {
                    outside += 1;
                    assert_eq!(cells.index(p), None, "{p:?}");
                }
                c => assert_eq!(Some(c as usize), cells.index(p), "{p:?}"),
            }
        }
        assert!(
            unclear > 100 && outside > 500,
            "{unclear} unclear, {outside} outside"
        );
    }

    #[test]
    fn voxel_cells_on_the_boundaries_match_the_division() {
        // Coordinates on and a hair either side of cell boundaries (k x leaf), where the
        // multiply-and-round cell index must defer to floor(p / leaf).
        let leaf = 0.05;
        let mut pts = Vec::new();
        for (i, off) in [0.0, 1e-15, -1e-15, 1e-9, -1e-9, 1e-7, 0.02]
            .iter()
            .enumerate()
        {
            for k in -30..70 {
                let x = k as f64 * leaf + off;
                pts.push([x, (k % 9) as f64 * leaf - off, 0.3 + i as f64 * leaf + off]);
                pts.push([-x, x * 0.5, 1.0 - off]);
            }
        }
        for p in pts.clone() {
            pts.push([f64::from_bits(p[0].to_bits() + 1), p[1], p[2]]);
        }
        let cfg = PerceptionConfig {
            min_cluster: 1,
            ..PerceptionConfig::default()
        };
        let (fast, reference) = crop_first_and_voxel_first(&pts, &cfg);
        assert_eq!(fast.counts.crop, reference.counts.crop);
        assert_eq!(fast.clusters, reference.clusters);
    }

    #[test]
    fn voxels_on_the_grids_edges_keep_all_their_points() {
        // A point at the crop's bound shares its voxel with one just inside the dense grid's
        // far edge; if the prefilter dropped the second, the centroid would move into the box.
        let cfg = PerceptionConfig {
            min_cluster: 1,
            floor_band: -10.0,
            outlier_k: 0.0,
            ..PerceptionConfig::default()
        };
        let leaf = cfg.voxel_leaf;
        let mut pts = Vec::new();
        for axis in 0..3 {
            let (lo, hi) = (cfg.crop_min[axis], cfg.crop_max[axis]);
            let (k_lo, k_hi) = ((lo / leaf).floor(), (hi / leaf).floor());
            for (bound, edge) in [(lo, k_lo * leaf), (hi, (k_hi + 1.0) * leaf)] {
                let mut near_edge = edge;
                for _ in 0..4 {
                    // Just inside the grid: floor(p / leaf) still names an edge cell.
                    near_edge = if bound == lo {
                        near_edge.next_up()
                    } else {
                        near_edge.next_down()
                    };
                    let mut p = [1.0, 0.3, 0.9];
                    p[axis] = bound;
                    pts.push(p);
                    p[axis] = near_edge;
                    pts.push(p);
                }
            }
        }
        let (fast, reference) = crop_first_and_voxel_first(&pts, &cfg);
        assert_eq!(fast.counts.crop, reference.counts.crop);
        assert_eq!(fast.clusters, reference.clusters);
    }

    #[test]
    fn the_prefilter_builds_agree() {
        // Whichever build the CPU runs, the portable one gives the same points and flag.
        let mut pts = cluttered(4, 1.0);
        pts.insert(37, [f64::NAN, 0.0, 0.0]);
        let (lo, hi): ([f64; 3], [f64; 3]) = ([-2.0, -2.5, -0.2], [4.0, 2.5, 1.8]);
        // On the bounds (inside: inclusive) and one ulp beyond, on every axis.
        for axis in 0..3 {
            for (v, beyond) in [
                (lo[axis], lo[axis].next_down()),
                (hi[axis], hi[axis].next_up()),
            ] {
                let mut p = [0.5, 0.5, 0.5];
                p[axis] = v;
                pts.insert(40 + axis, p);
                p[axis] = beyond;
                pts.push(p);
            }
        }
        let (mut a, mut b) = (Vec::new(), Vec::new());
        assert!(box_prefilter(&pts, lo, hi, &mut a));
        assert!(box_prefilter_body(&pts, lo, hi, &mut b));
        assert_eq!(a, b);
        assert!(!box_prefilter_body(&pts[38..], lo, hi, &mut b));
        let inside = |p: &&[f64; 3]| (0..3).all(|i| p[i] >= lo[i] && p[i] <= hi[i]);
        assert_eq!(b.len(), pts[38..].iter().filter(inside).count());
    }

    #[test]
    fn voxel_runs_give_the_same_sums() {
        // A dense scan: the first frame adds point by point, the next in runs.
        let mut pts = Vec::new();
        for k in 0..4000 {
            let a = k as f64 * 0.0015;
            pts.push([3.0 * a.cos(), 3.0 * a.sin(), 0.002 * (k % 7) as f64]);
            pts.push([
                1.5 + 0.2 * a.cos(),
                0.5 + 0.2 * a.sin(),
                0.3 + (k % 11) as f64 * 0.1,
            ]);
        }
        let mut pipeline = Pipeline::new(PerceptionConfig::default());
        assert!(!pipeline.voxel_runs);
        let first = pipeline.process(&pts, [0.0, 0.0]);
        assert!(pipeline.voxel_runs);
        let second = pipeline.process(&pts, [0.0, 0.0]);
        assert_eq!(first.counts, second.counts);
        assert_eq!(first.floor_plane, second.floor_plane);
        assert_eq!(first.clusters, second.clusters);
        assert!(first.counts.clusters >= 1);
    }

    #[test]
    fn non_finite_points_are_counted_wherever_they_are() {
        let mut pts = vec![[f64::NAN, 0.0, 0.0], [0.0, f64::INFINITY, 0.5]];
        pts.extend(floor_and_pole());
        let at = pts.len() / 2;
        pts.insert(at, [1.0, 0.0, f64::NEG_INFINITY]);
        let out = perceive(&pts, &PerceptionConfig::default());
        assert_eq!(out.counts.invalid, 3);
        assert_eq!(
            out.clusters,
            perceive(&floor_and_pole(), &PerceptionConfig::default()).clusters
        );
    }

    #[test]
    fn a_tilted_floor_gives_no_obstacle() {
        for tilt in [-2.0, -1.0, 1.0, 2.0] {
            let out = perceive(&cluttered(3, tilt), &PerceptionConfig::default());
            assert_eq!(out.counts.clusters, 3, "tilt {tilt}: {:?}", out.clusters);
        }
        // A fixed height threshold would fail here: the far floor rises 0.18 m at 2 deg.
        let out = perceive(&cluttered(3, 2.0), &PerceptionConfig::default());
        let n: [f64; 3] = out.floor_plane.unwrap().normal;
        assert!((n[2].acos().to_degrees() - 2.0).abs() < 0.2, "{n:?}");
    }

    #[test]
    fn one_stray_return_does_not_inflate_a_pole() {
        let mut pts = floor_and_pole();
        // A thin pole of radius 0.05 at (1, -1) and one stray return 0.14 m off its edge.
        for k in 0..12 {
            let a = k as f64 * 0.5;
            pts.push([1.0 + 0.05 * a.cos(), -1.0 + 0.05 * a.sin(), 0.5]);
        }
        pts.push([1.19, -1.0, 0.5]);
        let out = perceive(&pts, &PerceptionConfig::default());
        let pole = out
            .clusters
            .iter()
            .find(|c| (c.centroid[0] - 1.0).abs() < 0.1)
            .unwrap();
        assert_eq!(pole.outliers, 1, "{pole:?}");
        assert!(pole.mec.r < 0.06, "{pole:?}");
        let unfiltered = perceive(
            &pts,
            &PerceptionConfig {
                outlier_k: 0.0,
                ..PerceptionConfig::default()
            },
        );
        let raw = unfiltered
            .clusters
            .iter()
            .find(|c| (c.centroid[0] - 1.0).abs() < 0.1)
            .unwrap();
        assert!(raw.mec.r > 2.0 * pole.mec.r, "{raw:?}");
    }

    #[test]
    fn bad_input_gives_clear_counts() {
        let cfg = PerceptionConfig::default();
        let empty = perceive(&[], &cfg);
        assert_eq!((empty.counts.input, empty.counts.clusters), (0, 0));
        assert!(empty.floor_plane.is_none());
        let mut pts = floor_and_pole();
        let good = perceive(&pts, &cfg);
        pts.extend([
            [f64::NAN, 0.0, 1.0],
            [f64::INFINITY, 1.0, 1.0],
            [0.0, f64::NEG_INFINITY, 0.0],
        ]);
        let out = perceive(&pts, &cfg);
        assert_eq!(out.counts.invalid, 3);
        assert_eq!(out.clusters, good.clusters);
        // All duplicates: one voxel, no floor, no cluster below min_cluster.
        let dup = perceive(&[[1.0, 0.0, 0.5]; 1000], &cfg);
        assert_eq!((dup.counts.voxel, dup.counts.clusters), (1, 0));
        // Duplicates of a good frame change nothing but the input count.
        let mut doubled = floor_and_pole();
        doubled.extend(floor_and_pole());
        assert_eq!(perceive(&doubled, &cfg).clusters.len(), good.clusters.len());
        // Far beyond the crop box and huge coordinates: ignored.
        let far = perceive(&[[1e300, -1e300, 1e300], [5e18, 0.0, 0.0]], &cfg);
        assert_eq!(far.counts.crop, 0);
        // Beyond max_points: ignored and counted.
        let capped = Pipeline::new(PerceptionConfig {
            max_points: 100,
            ..cfg.clone()
        })
        .process(&floor_and_pole(), [0.0, 0.0]);
        assert_eq!(capped.counts.invalid, floor_and_pole().len() - 100);
    }

    #[test]
    fn a_million_points_are_processed() {
        let mut pts = Vec::with_capacity(1_000_000);
        while pts.len() < 1_000_000 {
            pts.extend(cluttered(pts.len() as u64, 1.0));
        }
        pts.truncate(1_000_000);
        let out = perceive(&pts, &PerceptionConfig::default());
        assert_eq!(out.counts.input, 1_000_000);
        // The same objects, many frames over: still three clusters.
        assert_eq!(out.counts.clusters, 3, "{:?}", out.clusters);
    }

    #[test]
    fn every_wrapping_is_available() {
        let pts = cluttered(5, 0.0);
        for wrapping in [
            Wrapping::Box,
            Wrapping::Mec,
            Wrapping::Hull,
            Wrapping::Visibility,
        ] {
            let out = perceive(
                &pts,
                &PerceptionConfig {
                    wrapping,
                    ..PerceptionConfig::default()
                },
            );
            assert_eq!(out.clusters.len(), 3);
            for c in &out.clusters {
                assert!(c.obstacle.r >= c.mec.r, "{wrapping:?}: {c:?}");
                assert_eq!(c.hull.is_some(), wrapping == Wrapping::Hull);
            }
        }
    }

    #[test]
    fn validation_names_the_field() {
        let bad = PerceptionConfig {
            crop_min: [0.0, 1.0, 0.0],
            crop_max: [1.0, 0.0, 1.0],
            ..PerceptionConfig::default()
        };
        assert_eq!(bad.validate().unwrap_err().0, "perception.crop_min");
        assert!(PerceptionConfig::default().validate().is_ok());
        // A huge crop box with a tiny leaf still works (sparse index), without panicking.
        let huge = PerceptionConfig {
            crop_min: [-1e4, -1e4, -1.0],
            crop_max: [1e4, 1e4, 2.0],
            voxel_leaf: 0.01,
            cluster_tol: 0.01,
            ..PerceptionConfig::default()
        };
        assert!(perceive(&floor_and_pole(), &huge).counts.clusters >= 1);
    }

    fn clusters_of(points: &[[f64; 3]], cfg: &PerceptionConfig) -> Vec<usize> {
        let cfg = PerceptionConfig {
            voxel_leaf: 0.0,
            min_cluster: 1,
            outlier_k: 0.0,
            ..cfg.clone()
        };
        let mut sizes: Vec<usize> = perceive(points, &cfg)
            .clusters
            .iter()
            .map(|c| c.n)
            .collect();
        sizes.sort_unstable();
        sizes
    }

    #[test]
    fn clustering_joins_within_tolerance_only() {
        let fixed = PerceptionConfig {
            cluster_tol_per_m: 0.0,
            ..PerceptionConfig::default()
        };
        // A chain 0.1 m apart is one cluster; 0.7 m further is another.
        let mut pts: Vec<[f64; 3]> = (0..5).map(|i| [0.5 + 0.1 * i as f64, 0.0, 0.5]).collect();
        pts.push([1.6, 0.0, 0.5]);
        assert_eq!(clusters_of(&pts, &fixed), vec![1, 5]);
        // Exactly the tolerance apart still joins (binary fractions keep it exact).
        let exact = [[1.0, 0.0, 0.5], [1.125, 0.0, 0.5]];
        let tol = PerceptionConfig {
            cluster_tol: 0.125,
            ..fixed.clone()
        };
        assert_eq!(clusters_of(&exact, &tol), vec![2]);
        // Diagonal neighbours two cells away are found too.
        let diag = [[1.0, 0.0, 0.5], [1.1, 0.11, 0.5]];
        assert_eq!(clusters_of(&diag, &fixed), vec![2]);
    }

    #[test]
    fn a_nan_sensor_position_falls_back_to_the_fixed_tolerance() {
        let pts: Vec<[f64; 3]> = (0..40)
            .map(|i| [1.0 + 0.07 * f64::from(i % 8), 0.2 * f64::from(i / 8), 0.5])
            .collect();
        let sizes = |cfg: &PerceptionConfig, sensor: [f64; 2]| {
            let mut s: Vec<usize> = Pipeline::new(cfg.clone())
                .process(&pts, sensor)
                .clusters
                .iter()
                .map(|c| c.n)
                .collect();
            s.sort_unstable();
            s
        };
        let cfg = PerceptionConfig {
            voxel_leaf: 0.0,
            min_cluster: 1,
            outlier_k: 0.0,
            ..PerceptionConfig::default()
        };
        let fixed = PerceptionConfig {
            cluster_tol_per_m: 0.0,
            ..cfg.clone()
        };
        let nan = sizes(&cfg, [f64::NAN, f64::NAN]);
        assert_eq!(nan, sizes(&fixed, [0.0, 0.0]));
        assert_eq!(nan.iter().sum::<usize>(), 40);
    }

    #[test]
    fn the_tolerance_grows_with_range() {
        let cfg = PerceptionConfig::default();
        // 0.3 m apart: separate at 1 m (tolerance 0.15), joined at 3.5 m (0.42).
        let near = [[1.0, 0.0, 0.5], [1.0, 0.3, 0.5]];
        let far = [[3.5, 0.0, 0.5], [3.5, 0.3, 0.5]];
        assert_eq!(clusters_of(&near, &cfg), vec![1, 1]);
        assert_eq!(clusters_of(&far, &cfg), vec![2]);
        // Whatever the grid, a brute-force check agrees on random scatters.
        let mut rng = SplitMix64(11);
        let mut u = move || (rng.next() >> 11) as f64 / (1u64 << 53) as f64;
        for _ in 0..20 {
            let pts: Vec<[f64; 3]> = (0..150)
                .map(|_| [-1.9 + 5.8 * u(), -2.4 + 4.8 * u(), 0.5])
                .collect();
            let t = |p: &[f64; 3]| {
                cfg.cluster_tol
                    .max(cfg.cluster_tol_per_m * p[0].hypot(p[1]))
            };
            let mut parent: Vec<usize> = (0..pts.len()).collect();
            fn root(p: &mut [usize], mut i: usize) -> usize {
                while p[i] != i {
                    i = p[i];
                }
                i
            }
            for i in 0..pts.len() {
                for j in i + 1..pts.len() {
                    let d = (pts[i][0] - pts[j][0]).hypot(pts[i][1] - pts[j][1]);
                    if d <= t(&pts[i]).max(t(&pts[j])) {
                        let (a, b) = (root(&mut parent, i), root(&mut parent, j));
                        parent[a.max(b)] = a.min(b);
                    }
                }
            }
            let mut sizes = std::collections::HashMap::new();
            for i in 0..pts.len() {
                *sizes.entry(root(&mut parent, i)).or_insert(0usize) += 1;
            }
            let mut brute: Vec<usize> = sizes.into_values().collect();
            brute.sort_unstable();
            assert_eq!(clusters_of(&pts, &cfg), brute);
            // A crop box too big for the dense grid clusters through the hash map.
            let sparse = PerceptionConfig {
                crop_min: [-1e4, -1e4, -0.2],
                crop_max: [1e4, 1e4, 1.8],
                ..cfg.clone()
            };
            assert!(matches!(
                Pipeline::new(sparse.clone()).grid,
                ClusterGrid::Sparse(_)
            ));
            assert_eq!(clusters_of(&pts, &sparse), brute);
        }
    }

    #[test]
    fn circles_move_into_the_odometry_frame() {
        let c = circle_to_odom(
            &Circle {
                cx: 1.0,
                cy: 0.0,
                r: 0.3,
            },
            &Pose2 {
                x_m: 2.0,
                y_m: 1.0,
                yaw_rad: std::f64::consts::FRAC_PI_2,
            },
        );
        assert!((c.cx - 2.0).abs() < 1e-12 && (c.cy - 2.0).abs() < 1e-12);
    }
}
