//! Lidar points -> obstacle circles, as pure functions over point slices: frame transform,
//! voxel grid, crop box, floor removal (RANSAC + PCA refit), x-y clustering, box circles.
//!
//! Configuration keys (TOML section `[perception]`), defaults in brackets:
//! `voxel_leaf` [0.05 m], `crop_min` [-2, -2.5, -0.2], `crop_max` [4, 2.5, 1.8] (base frame,
//! inclusive), `floor_band` [0.15 m], `floor_thresh` [0.04 m], `floor_max_tilt_deg` [10],
//! `ransac_hypotheses` [64], `ransac_seed` [7], `cluster_tol` [0.15 m], `min_cluster` [4].

use nalgebra::{Matrix3, Point3, Rotation3, SymmetricEigen, Vector3};
use protocol::{Pose2, Pose3};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// Pipeline parameters; the stage order is voxel, crop, floor, cluster.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PerceptionConfig {
    /// Voxel edge, metres; index = floor(p / leaf) per axis, centroid per voxel.
    pub voxel_leaf: f64,
    /// Crop box lower corner in the base frame, metres (inclusive).
    pub crop_min: [f64; 3],
    /// Crop box upper corner in the base frame, metres (inclusive).
    pub crop_max: [f64; 3],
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
    /// Points closer than this in x-y join one cluster, metres.
    pub cluster_tol: f64,
    /// Smaller clusters are dropped.
    pub min_cluster: usize,
}

impl Default for PerceptionConfig {
    fn default() -> Self {
        Self {
            voxel_leaf: 0.05,
            crop_min: [-2.0, -2.5, -0.2],
            crop_max: [4.0, 2.5, 1.8],
            floor_band: 0.15,
            floor_thresh: 0.04,
            floor_max_tilt_deg: 10.0,
            ransac_hypotheses: 64,
            ransac_seed: 7,
            cluster_tol: 0.15,
            min_cluster: 4,
        }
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
    /// Number of points.
    pub n: usize,
    /// Centroid.
    pub centroid: [f64; 3],
    /// Box-method circle: centre of the x-y bounding box, radius to a corner.
    pub box_circle: Circle,
    /// Minimum enclosing circle of the cluster's x-y points (exact).
    pub mec: Circle,
}

/// Points per stage.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct StageCounts {
    /// Input points.
    pub input: usize,
    /// After the voxel grid.
    pub voxel: usize,
    /// After the crop box.
    pub crop: usize,
    /// After floor removal.
    pub nonfloor: usize,
    /// Clusters kept.
    pub clusters: usize,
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
}

/// Rotation Rz(yaw) Ry(pitch) Rx(roll) and translation of a 3-D pose.
fn pose3_parts(p: &Pose3) -> (Rotation3<f64>, Vector3<f64>) {
    let [roll, pitch, yaw] = p.rpy_rad;
    (
        Rotation3::from_euler_angles(roll, pitch, yaw),
        Vector3::from(p.translation_m),
    )
}

/// Lidar-frame points into the base frame; non-finite points are dropped.
pub fn lidar_to_base(
    points_lidar_m: &[[f32; 3]],
    base_from_lidar: &Pose3,
    out: &mut Vec<[f64; 3]>,
) {
    let (rot, t) = pose3_parts(base_from_lidar);
    out.clear();
    out.extend(
        points_lidar_m
            .iter()
            .filter(|p| p.iter().all(|c| c.is_finite()))
            .map(|p| {
                let q = rot * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64) + t;
                [q.x, q.y, q.z]
            }),
    );
}

/// Voxel-grid down-sampling: world-aligned cells of edge `leaf`, one centroid per cell,
/// output ordered by cell index so the result does not depend on the input order.
pub fn voxel_grid(points: &[[f64; 3]], leaf: f64) -> Vec<[f64; 3]> {
    if leaf.is_nan() || leaf <= 0.0 {
        return points.to_vec();
    }
    let mut cells: HashMap<[i64; 3], ([f64; 3], u32)> = HashMap::with_capacity(points.len());
    for p in points {
        let key = [
            (p[0] / leaf).floor() as i64,
            (p[1] / leaf).floor() as i64,
            (p[2] / leaf).floor() as i64,
        ];
        let e = cells.entry(key).or_insert(([0.0; 3], 0));
        for (sum, v) in e.0.iter_mut().zip(p) {
            *sum += v;
        }
        e.1 += 1;
    }
    let mut sorted: Vec<_> = cells.into_iter().collect();
    sorted.sort_unstable_by_key(|(k, _)| *k);
    sorted
        .into_iter()
        .map(|(_, (s, n))| {
            let n = f64::from(n);
            [s[0] / n, s[1] / n, s[2] / n]
        })
        .collect()
}

/// Inclusive crop box.
pub fn crop(points: &[[f64; 3]], min: &[f64; 3], max: &[f64; 3]) -> Vec<[f64; 3]> {
    points
        .iter()
        .filter(|p| (0..3).all(|i| p[i] >= min[i] && p[i] <= max[i]))
        .copied()
        .collect()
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

fn v3(p: &[f64; 3]) -> Vector3<f64> {
    Vector3::new(p[0], p[1], p[2])
}

/// RANSAC on the points below `floor_band` with normals within `floor_max_tilt_deg` of +z,
/// then a PCA refit on the best hypothesis' inliers.
pub fn fit_floor(points: &[[f64; 3]], cfg: &PerceptionConfig) -> Option<FloorPlane> {
    let candidates: Vec<Vector3<f64>> = points
        .iter()
        .filter(|p| p[2] < cfg.floor_band)
        .map(v3)
        .collect();
    if candidates.len() < 3 {
        return None;
    }
    let cos_max = cfg.floor_max_tilt_deg.to_radians().cos();
    let mut rng = SplitMix64(cfg.ransac_seed);
    let mut best: Option<(usize, Vector3<f64>, f64)> = None;
    for _ in 0..cfg.ransac_hypotheses {
        let (i, j, k) = (
            rng.below(candidates.len()),
            rng.below(candidates.len()),
            rng.below(candidates.len()),
        );
        if i == j || j == k || i == k {
            continue;
        }
        let (a, b, c) = (candidates[i], candidates[j], candidates[k]);
        let cross = (b - a).cross(&(c - a));
        let norm = cross.norm();
        if norm < 1e-9 {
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
        let inliers = candidates
            .iter()
            .filter(|p| (n.dot(p) + d).abs() < cfg.floor_thresh)
            .count();
        if best.is_none_or(|(count, _, _)| inliers > count) {
            best = Some((inliers, n, d));
        }
    }
    let (_, n, d) = best?;
    let inliers: Vec<&Vector3<f64>> = candidates
        .iter()
        .filter(|p| (n.dot(p) + d).abs() < cfg.floor_thresh)
        .collect();
    if inliers.len() < 3 {
        return None;
    }
    let centroid = inliers.iter().fold(Vector3::zeros(), |acc, p| acc + **p) / inliers.len() as f64;
    let cov = inliers.iter().fold(Matrix3::zeros(), |acc, p| {
        let e = **p - centroid;
        acc + e * e.transpose()
    });
    let eig = SymmetricEigen::new(cov);
    let (min_idx, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))?;
    let mut normal: Vector3<f64> = eig.eigenvectors.column(min_idx).into_owned();
    if normal.z < 0.0 {
        normal = -normal;
    }
    if normal.z < cos_max {
        return None;
    }
    Some(FloorPlane {
        normal: [normal.x, normal.y, normal.z],
        d: -normal.dot(&centroid),
    })
}

/// Keeps the points at least `thresh` above `plane` (or above z = 0 when there is none).
pub fn remove_floor(points: &[[f64; 3]], plane: Option<&FloorPlane>, thresh: f64) -> Vec<[f64; 3]> {
    let (n, d) = plane.map_or(([0.0, 0.0, 1.0], 0.0), |p| (p.normal, p.d));
    points
        .iter()
        .filter(|p| n[0] * p[0] + n[1] * p[1] + n[2] * p[2] + d >= thresh)
        .copied()
        .collect()
}

fn find(parent: &mut [usize], mut i: usize) -> usize {
    while parent[i] != i {
        parent[i] = parent[parent[i]];
        i = parent[i];
    }
    i
}

/// Connected components of "x-y distance <= tol", each returned as point indices; clusters
/// smaller than `min_size` are dropped. A hash grid of cell `tol` finds the neighbours.
pub fn cluster_xy(points: &[[f64; 3]], tol: f64, min_size: usize) -> Vec<Vec<usize>> {
    if points.is_empty() || tol.is_nan() || tol <= 0.0 {
        return Vec::new();
    }
    let cell = |p: &[f64; 3]| ((p[0] / tol).floor() as i64, (p[1] / tol).floor() as i64);
    let mut grid: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
    for (i, p) in points.iter().enumerate() {
        grid.entry(cell(p)).or_default().push(i);
    }
    let mut parent: Vec<usize> = (0..points.len()).collect();
    let tol2 = tol * tol;
    for (i, p) in points.iter().enumerate() {
        let (cx, cy) = cell(p);
        for dx in -1..=1 {
            for dy in -1..=1 {
                let Some(members) = grid.get(&(cx + dx, cy + dy)) else {
                    continue;
                };
                for &j in members {
                    if j <= i {
                        continue;
                    }
                    let q = &points[j];
                    let d2 = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2);
                    if d2 <= tol2 {
                        let (ri, rj) = (find(&mut parent, i), find(&mut parent, j));
                        if ri != rj {
                            parent[ri.max(rj)] = ri.min(rj);
                        }
                    }
                }
            }
        }
    }
    let mut groups: HashMap<usize, Vec<usize>> = HashMap::new();
    for i in 0..points.len() {
        let root = find(&mut parent, i);
        groups.entry(root).or_default().push(i);
    }
    let mut out: Vec<Vec<usize>> = groups
        .into_values()
        .filter(|g| g.len() >= min_size)
        .collect();
    out.sort_by_key(|g| g[0]);
    out
}

/// The box-method circle of points (x-y): bounding-box centre, radius to a corner.
pub fn box_circle(points: &[[f64; 3]], members: &[usize]) -> Circle {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for &i in members {
        for k in 0..2 {
            lo[k] = lo[k].min(points[i][k]);
            hi[k] = hi[k].max(points[i][k]);
        }
    }
    let (cx, cy) = ((lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0);
    Circle {
        cx,
        cy,
        r: ((hi[0] - cx).powi(2) + (hi[1] - cy).powi(2)).sqrt(),
    }
}

/// The whole pipeline on base-frame points.
pub fn perceive(points_base: &[[f64; 3]], cfg: &PerceptionConfig) -> PerceptionOutput {
    let finite: Vec<[f64; 3]>;
    let input: &[[f64; 3]] = if points_base.iter().all(|p| p.iter().all(|c| c.is_finite())) {
        points_base
    } else {
        finite = points_base
            .iter()
            .filter(|p| p.iter().all(|c| c.is_finite()))
            .copied()
            .collect();
        &finite
    };
    let voxels = voxel_grid(input, cfg.voxel_leaf);
    let cropped = crop(&voxels, &cfg.crop_min, &cfg.crop_max);
    let floor_plane = fit_floor(&cropped, cfg);
    let nonfloor = remove_floor(&cropped, floor_plane.as_ref(), cfg.floor_thresh);
    let groups = cluster_xy(&nonfloor, cfg.cluster_tol, cfg.min_cluster);
    let mut clusters: Vec<ClusterSummary> = groups
        .iter()
        .map(|members| {
            let mut c = [0.0; 3];
            for &i in members {
                for k in 0..3 {
                    c[k] += nonfloor[i][k];
                }
            }
            let n = members.len();
            ClusterSummary {
                n,
                centroid: [c[0] / n as f64, c[1] / n as f64, c[2] / n as f64],
                box_circle: box_circle(&nonfloor, members),
                mec: {
                    let xy: Vec<[f64; 2]> = members
                        .iter()
                        .map(|&i| [nonfloor[i][0], nonfloor[i][1]])
                        .collect();
                    min_enclosing_circle(&xy).unwrap_or(Circle {
                        cx: c[0] / n as f64,
                        cy: c[1] / n as f64,
                        r: 0.0,
                    })
                },
            }
        })
        .collect();
    clusters.sort_by(|a, b| {
        a.centroid[0]
            .total_cmp(&b.centroid[0])
            .then(a.centroid[1].total_cmp(&b.centroid[1]))
    });
    PerceptionOutput {
        counts: StageCounts {
            input: points_base.len(),
            voxel: voxels.len(),
            crop: cropped.len(),
            nonfloor: nonfloor.len(),
            clusters: clusters.len(),
        },
        floor_plane,
        clusters,
    }
}

/// A base-frame circle placed in the odometry frame with `odom_from_base`.
pub fn circle_to_odom(c: &Circle, odom_from_base: &Pose2) -> Circle {
    let (s, co) = odom_from_base.yaw_rad.sin_cos();
    Circle {
        cx: odom_from_base.x_m + co * c.cx - s * c.cy,
        cy: odom_from_base.y_m + s * c.cx + co * c.cy,
        r: c.r,
    }
}

/// The minimum enclosing circle of x-y points (exact: Welzl's incremental construction).
/// O(n) expected; the input order is fixed, so the result is deterministic.
pub fn min_enclosing_circle(points: &[[f64; 2]]) -> Option<Circle> {
    let contains =
        |c: &Circle, p: &[f64; 2]| (p[0] - c.cx).hypot(p[1] - c.cy) <= c.r * (1.0 + 1e-12) + 1e-12;
    let two = |a: &[f64; 2], b: &[f64; 2]| Circle {
        cx: (a[0] + b[0]) / 2.0,
        cy: (a[1] + b[1]) / 2.0,
        r: (a[0] - b[0]).hypot(a[1] - b[1]) / 2.0,
    };
    let three = |a: &[f64; 2], b: &[f64; 2], c: &[f64; 2]| {
        let (bx, by, cx, cy) = (b[0] - a[0], b[1] - a[1], c[0] - a[0], c[1] - a[1]);
        let d = 2.0 * (bx * cy - by * cx);
        if d.abs() < 1e-18 {
            // Collinear: the circle on the farthest pair.
            let pairs = [two(a, b), two(a, c), two(b, c)];
            return pairs.into_iter().fold(
                Circle {
                    cx: 0.0,
                    cy: 0.0,
                    r: -1.0,
                },
                |m, p| if p.r > m.r { p } else { m },
            );
        }
        let (b2, c2) = (bx * bx + by * by, cx * cx + cy * cy);
        let ux = (cy * b2 - by * c2) / d;
        let uy = (bx * c2 - cx * b2) / d;
        Circle {
            cx: a[0] + ux,
            cy: a[1] + uy,
            r: ux.hypot(uy),
        }
    };
    let first = points.first()?;
    let mut c = Circle {
        cx: first[0],
        cy: first[1],
        r: 0.0,
    };
    for i in 1..points.len() {
        if contains(&c, &points[i]) {
            continue;
        }
        c = Circle {
            cx: points[i][0],
            cy: points[i][1],
            r: 0.0,
        };
        for j in 0..i {
            if contains(&c, &points[j]) {
                continue;
            }
            c = two(&points[i], &points[j]);
            for k in 0..j {
                if !contains(&c, &points[k]) {
                    c = three(&points[i], &points[j], &points[k]);
                }
            }
        }
    }
    Some(c)
}

/// Reads a frame from CSV (`x,y,z` per line, metres; blank lines and `#` comments skipped).
/// Errors name the line.
pub fn read_csv_frame(text: &str) -> Result<Vec<[f64; 3]>, String> {
    let mut points = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let parsed: Result<Vec<f64>, _> = fields.iter().map(|f| f.parse::<f64>()).collect();
        match parsed {
            Ok(v) if v.len() == 3 => points.push([v[0], v[1], v[2]]),
            // A header line (x,y,z) is allowed at the top.
            Err(_) if points.is_empty() && n == 0 => continue,
            _ => {
                return Err(format!(
                    "line {}: expected `x,y,z` (three numbers), got {line:?}",
                    n + 1
                ))
            }
        }
    }
    Ok(points)
}

#[cfg(test)]
mod tests {
    use super::*;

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
    fn enclosing_circle_by_hand() {
        let c = min_enclosing_circle(&[[0.0, 0.0], [2.0, 0.0], [1.0, 0.1]]).unwrap();
        assert!((c.cx - 1.0).abs() < 1e-12 && c.cy.abs() < 1e-12 && (c.r - 1.0).abs() < 1e-12);
        // An equilateral triangle: the circumcircle.
        let h = 3f64.sqrt() / 2.0;
        let c = min_enclosing_circle(&[[0.0, 0.0], [1.0, 0.0], [0.5, h]]).unwrap();
        assert!((c.r - 1.0 / 3f64.sqrt()).abs() < 1e-12);
        assert!(min_enclosing_circle(&[]).is_none());
    }

    #[test]
    fn csv_errors_name_the_line() {
        assert_eq!(
            read_csv_frame("x,y,z\n1,2,3\n").unwrap(),
            vec![[1.0, 2.0, 3.0]]
        );
        let e = read_csv_frame("1,2,3\n4,5\n").unwrap_err();
        assert!(e.starts_with("line 2:"), "{e}");
        assert!(read_csv_frame("1,2,3\n4,nan?,6\n")
            .unwrap_err()
            .starts_with("line 2:"));
    }

    #[test]
    fn voxel_grid_averages_per_cell() {
        let out = voxel_grid(
            &[[0.01, 0.01, 0.01], [0.03, 0.03, 0.03], [0.2, 0.0, 0.0]],
            0.05,
        );
        assert_eq!(out.len(), 2);
        assert!((out[0][0] - 0.02).abs() < 1e-12);
    }

    #[test]
    fn clustering_joins_within_tolerance_only() {
        let pts = [
            [0.0, 0.0, 1.0],
            [0.1, 0.0, 1.0],
            [0.2, 0.0, 1.0],
            [0.3, 0.0, 1.0],
            [1.0, 0.0, 1.0],
        ];
        let groups = cluster_xy(&pts, 0.15, 1);
        assert_eq!(groups.len(), 2);
        assert_eq!(groups[0], vec![0, 1, 2, 3]);
        assert_eq!(cluster_xy(&pts, 0.15, 2).len(), 1);
    }

    #[test]
    fn empty_and_nan_frames_give_nothing() {
        assert_eq!(
            perceive(&[], &PerceptionConfig::default()).counts.clusters,
            0
        );
        let out = perceive(&[[f64::NAN, 0.0, 1.0]; 10], &PerceptionConfig::default());
        assert_eq!(out.counts.voxel, 0);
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
