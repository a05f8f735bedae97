//! The pipeline's parameters (TOML section `[perception]`), their defaults and checks.
//!
//! Defaults in brackets:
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
//! - `wrapping` [visibility]: `box`, `mec`, `hull` or `visibility` (see [`super::wrapping`]), with
//!   `hidden_depth_ratio` [1.0], `hidden_depth_max_m` [1.0], `wrap_margin_m` [0.06 m],
//!   `lidar_azimuth_step_deg` [unset: measured from the frames' bearings (see
//!   [`super::sensor`]); 3 deg, the humanoid lidar's, until a frame has told],
//!   `silhouette_steps` [1.5];
//! - `max_points` [2000000]: points beyond this in one frame are ignored and counted;
//! - `blind_range_m` [2.0 m], `memory_s` [5 s]: obstacles unseen nearer than the blind range
//!   (or outside the crop box) are remembered by the tracker for `memory_s`; once their
//!   area is in view and empty they are dropped (see [`FieldOfView`]).

use super::{point_to_base, Circle, VisibilityParams, Wrapping};
use protocol::Pose2;
use serde::{Deserialize, Serialize};

/// The azimuth step assumed before any frame has told the lidar's, degrees (the humanoid
/// lidar's, the coarsest shipped: a wider silhouette errs on the safe side).
pub const ASSUMED_AZIMUTH_STEP_DEG: f64 = 3.0;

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
    /// its outermost return (the visibility wrapping widens by it; 0: off). Unset: measured
    /// from the frames themselves ([`super::sensor::azimuth_step_rad`]).
    pub lidar_azimuth_step_deg: Option<f64>,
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
            lidar_azimuth_step_deg: None,
            silhouette_steps: 1.5,
            max_points: 2_000_000,
            blind_range_m: 2.0,
            memory_s: 5.0,
        }
    }
}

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
                    && self.lidar_azimuth_step_deg.is_none_or(nonneg)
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

    /// The visibility wrapping's parameters for a lidar whose azimuth step is
    /// `measured_step_deg` by its frames (the setting, when set, wins).
    pub fn visibility(&self, measured_step_deg: Option<f64>) -> VisibilityParams {
        let step_deg = self
            .lidar_azimuth_step_deg
            .or(measured_step_deg)
            .unwrap_or(ASSUMED_AZIMUTH_STEP_DEG);
        VisibilityParams {
            hidden_depth_ratio: self.hidden_depth_ratio,
            hidden_depth_max_m: self.hidden_depth_max_m,
            margin_m: self.wrap_margin_m,
            angular_step_rad: (self.silhouette_steps * step_deg).to_radians(),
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

    /// Whether `circle` (odometry frame), grown by `margin_m`, reaches past the crop box:
    /// then it may be the cut end of something larger (a wall running out of view), whose
    /// centroid slides with the cut as the robot moves, not a thing that moves.
    pub fn cuts(&self, circle: &Circle, margin_m: f64) -> bool {
        let [bx, by] = point_to_base([circle.cx, circle.cy], &self.odom_from_base);
        let r = circle.r + margin_m;
        bx - r < self.crop_min[0]
            || bx + r > self.crop_max[0]
            || by - r < self.crop_min[1]
            || by + r > self.crop_max[1]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::{perceive, test_frames::floor_and_pole};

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
}
