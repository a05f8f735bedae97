//! Floor removal: RANSAC (adaptive stop) for a plane near +z among the low points, a PCA
//! refit on its inliers, then only the points above the plane go on, so the plane follows a
//! tilting robot.

// `!(x > y)` is deliberate throughout: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use super::kernels::extend_where;
use super::{FloorPlane, PerceptionConfig};
use nalgebra::{Matrix3, SymmetricEigen, Vector3};

/// The floor fit with its scratch: after warm-up it allocates nothing per point.
#[derive(Default)]
pub(super) struct FloorFit {
    /// The cropped points below the floor band.
    candidates: Vec<[f64; 3]>,
    /// An evenly spread subset of the candidates, one vector per axis, in f32.
    score_xyz: [Vec<f32>; 3],
}

impl FloorFit {
    /// RANSAC on the cropped points below `floor_band` with normals within
    /// `floor_max_tilt_deg` of +z, then a PCA refit on the best hypothesis' inliers.
    pub(super) fn fit(
        &mut self,
        cfg: &PerceptionConfig,
        cropped: &[[f64; 3]],
    ) -> Option<FloorPlane> {
        self.candidates.clear();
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
        let cos_max = cfg.floor_max_tilt_deg.to_radians().cos();
        let (n, d) = self.best_hypothesis(cfg, cos_max)?;
        refit(cfg, &self.candidates, n, d, cos_max)
    }
    /// RANSAC over the candidates: the plane through three of them, with a normal within the
    /// tilt limit (whose cosine is `cos_max`), that most of the scoring subset lie within
    /// `floor_thresh` of, as (unit normal, offset); stops adaptively at the configured
    /// confidence.
    fn best_hypothesis(&self, cfg: &PerceptionConfig, cos_max: f64) -> Option<(Vector3<f64>, f64)> {
        let cand = &self.candidates;
        let [sx, sy, sz] = &self.score_xyz;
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
        best.map(|(_, n, d)| (n, d))
    }
}

/// Keeps the cropped points at least `floor_thresh` above `plane` (or above z = 0).
pub(super) fn remove_floor(
    cfg: &PerceptionConfig,
    cropped: &[[f64; 3]],
    plane: Option<&FloorPlane>,
    nonfloor: &mut Vec<[f64; 3]>,
) {
    let (n, d) = plane.map_or(([0.0, 0.0, 1.0], 0.0), |p| (p.normal, p.d));
    let thresh = cfg.floor_thresh;
    nonfloor.clear();
    let above = |p: &[f64; 3]| n[0] * p[0] + n[1] * p[1] + n[2] * p[2] + d >= thresh;
    extend_where(nonfloor, cropped.iter().map(|p| (*p, above(p))));
}

/// The PCA refit of the plane (`n`, `d`) on its inliers among `cand`, as the floor if its
/// normal is within the tilt limit.
fn refit(
    cfg: &PerceptionConfig,
    cand: &[[f64; 3]],
    n: Vector3<f64>,
    d: f64,
    cos_max: f64,
) -> Option<FloorPlane> {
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

/// SplitMix64: a tiny deterministic generator for RANSAC sampling.
pub(super) struct SplitMix64(pub(super) u64);

impl SplitMix64 {
    pub(super) fn next(&mut self) -> u64 {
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

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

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
}
