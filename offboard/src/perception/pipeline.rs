//! The pipeline: runs the stages in order over one frame (crop and voxel grid, floor,
//! clustering, outlier filter, wrapping), each stage holding its own scratch, and times them.

// `!(x > y)` is deliberate: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use super::clustering::Clustering;
use super::floor::{remove_floor, FloorFit};
use super::kernels::extend_where;
use super::outlier::OutlierFilter;
use super::voxel::VoxelCrop;
use super::wrapping::Outlines;
use super::{ClusterSummary, PerceptionConfig, PerceptionOutput, StageCounts, StageTimesNs};
use std::time::Instant;

/// The perception pipeline: its stages, each with its scratch buffers, and the points passed
/// between them. After warm-up a frame allocates only its output (per cluster), never per
/// point.
pub struct Pipeline {
    config: PerceptionConfig,
    voxel: VoxelCrop,
    floor: FloorFit,
    clustering: Clustering,
    outliers: OutlierFilter,
    outlines: Outlines,
    /// The crop stage's output: voxel centroids inside the crop box.
    cropped: Vec<[f64; 3]>,
    /// The floor stage's output: the cropped points above the floor.
    nonfloor: Vec<[f64; 3]>,
    /// One cluster's x-y points, and those the outlier filter keeps.
    xy: Vec<[f64; 2]>,
    kept_xy: Vec<[f64; 2]>,
    /// The lidar's azimuth step as its frames tell it, degrees (see [`Pipeline::learn_sensor`]).
    measured_step_deg: Option<f64>,
}

impl Pipeline {
    /// A pipeline for `config` (which should have passed [`PerceptionConfig::validate`]; out
    /// of range values are clamped to something harmless rather than panicking).
    pub fn new(config: PerceptionConfig) -> Self {
        Self {
            voxel: VoxelCrop::new(&config),
            floor: FloorFit::default(),
            clustering: Clustering::new(&config),
            outliers: OutlierFilter::default(),
            outlines: Outlines::default(),
            cropped: Vec::new(),
            nonfloor: Vec::new(),
            xy: Vec::new(),
            kept_xy: Vec::new(),
            measured_step_deg: None,
            config,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &PerceptionConfig {
        &self.config
    }

    /// Reads what a frame (points in the lidar frame) tells about the lidar: its azimuth
    /// step, unless the configuration sets one. The first frame that tells is kept: a
    /// robot's lidar does not change, and a frame that happens to see little says less.
    pub fn learn_sensor(&mut self, points_lidar: &[[f32; 3]]) {
        if self.config.lidar_azimuth_step_deg.is_none() && self.measured_step_deg.is_none() {
            self.measured_step_deg = super::sensor::azimuth_step_rad(points_lidar)
                .map(f64::to_degrees)
                .filter(|d| *d > 0.0 && *d <= 45.0);
        }
    }

    /// The azimuth step the wrapping uses, degrees: the setting, else what the frames told,
    /// else [`super::config::ASSUMED_AZIMUTH_STEP_DEG`].
    pub fn azimuth_step_deg(&self) -> f64 {
        self.config
            .lidar_azimuth_step_deg
            .or(self.measured_step_deg)
            .unwrap_or(super::config::ASSUMED_AZIMUTH_STEP_DEG)
    }

    /// Runs the pipeline on base-frame points; `sensor_xy` is the lidar's x-y position in
    /// the base frame (for the visibility-aware wrapping).
    pub fn process(&mut self, points_base: &[[f64; 3]], sensor_xy: [f64; 2]) -> PerceptionOutput {
        let t0 = Instant::now();
        let limit = points_base.len().min(self.config.max_points);
        let (invalid, voxels) =
            self.voxel
                .run(&self.config, &points_base[..limit], &mut self.cropped);
        let t1 = Instant::now();
        let floor_plane = self.floor.fit(&self.config, &self.cropped);
        remove_floor(
            &self.config,
            &self.cropped,
            floor_plane.as_ref(),
            &mut self.nonfloor,
        );
        let t2 = Instant::now();
        let components = self.clustering.run(&self.config, &self.nonfloor, sensor_xy);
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

    /// Outlier filter, centroid and outlines for every component large enough.
    fn wrap_clusters(&mut self, components: usize, sensor_xy: [f64; 2]) -> Vec<ClusterSummary> {
        let visibility = self.config.visibility(Some(self.azimuth_step_deg()));
        let cfg = &self.config;
        let mut out = Vec::new();
        for comp in 0..components {
            let members = self.clustering.members(comp);
            if members.len() < cfg.min_cluster {
                continue;
            }
            // The x-y points, and the sum of all the members (the centroid when the outlier
            // filter keeps them all: the same sum, in the same order).
            self.xy.clear();
            let mut sum = [0.0; 3];
            let mut top = f64::NEG_INFINITY;
            self.xy.extend(members.iter().map(|&i| {
                let p = self.nonfloor[i as usize];
                sum = [sum[0] + p[0], sum[1] + p[1], sum[2] + p[2]];
                top = top.max(p[2]);
                [p[0], p[1]]
            }));
            let (kept_xy, centroid, top_m) = match self.outliers.limit(cfg, &self.xy) {
                Some(limit) => {
                    // The kept points, and their sum, in member order.
                    let dists = self.outliers.dists();
                    self.kept_xy.clear();
                    let kept = self.xy.iter().zip(dists.iter());
                    extend_where(&mut self.kept_xy, kept.map(|(p, &d)| (*p, !(d > limit))));
                    let mut centroid = [0.0; 3];
                    let mut top = f64::NEG_INFINITY;
                    for (&i, &d) in members.iter().zip(dists.iter()) {
                        if d > limit {
                            continue;
                        }
                        let p = self.nonfloor[i as usize];
                        for a in 0..3 {
                            centroid[a] += p[a];
                        }
                        top = top.max(p[2]);
                    }
                    (&self.kept_xy[..], centroid, top)
                }
                None => (&self.xy[..], sum, top),
            };
            let n = kept_xy.len();
            if n < cfg.min_cluster {
                continue;
            }
            let centroid = centroid.map(|c| c / n as f64);
            let outline = self
                .outlines
                .wrap(cfg, &visibility, kept_xy, centroid, sensor_xy);
            out.push(ClusterSummary {
                n,
                outliers: members.len() - n,
                centroid,
                top_m,
                box_circle: outline.box_circle,
                mec: outline.mec,
                obstacle: outline.obstacle,
                hull: outline.hull,
            });
        }
        out
    }
}

/// The whole pipeline once, with the sensor at the base origin (a convenience for one-off
/// frames; a [`Pipeline`] reuses its buffers across frames).
pub fn perceive(points_base: &[[f64; 3]], cfg: &PerceptionConfig) -> PerceptionOutput {
    Pipeline::new(cfg.clone()).process(points_base, [0.0, 0.0])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::test_frames::{cluttered, crop_first_and_voxel_first, floor_and_pole};
    use crate::perception::{perceive, Wrapping};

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
        assert!(!pipeline.voxel.voxel_runs);
        let first = pipeline.process(&pts, [0.0, 0.0]);
        assert!(pipeline.voxel.voxel_runs);
        let second = pipeline.process(&pts, [0.0, 0.0]);
        assert_eq!(first.counts, second.counts);
        assert_eq!(first.floor_plane, second.floor_plane);
        assert_eq!(first.clusters, second.clusters);
        assert!(first.counts.clusters >= 1);
    }
}
