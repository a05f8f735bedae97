//! Obstacle tracks across frames: gated nearest-neighbour association of cluster centroids
//! and a constant-velocity Kalman filter per track, giving velocities for moving obstacles.

use nalgebra::{Matrix2, Matrix2x4, Matrix4, Vector2, Vector4};

/// Tracker settings. Defaults: 0.5 m gate, process noise 0.5 m/s^2, measurement noise
/// 0.05 m, a track is dropped after 0.5 s unseen and reports velocity after 3 updates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackerConfig {
    /// Largest association distance, metres.
    pub gate_m: f64,
    /// White-acceleration process noise, m/s^2.
    pub accel_noise: f64,
    /// Centroid measurement noise, metres.
    pub meas_noise_m: f64,
    /// Unseen for longer than this, a track is dropped, seconds.
    pub max_unseen_s: f64,
    /// Updates before a track's velocity is trusted.
    pub min_updates: u32,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            gate_m: 0.5,
            accel_noise: 0.5,
            meas_noise_m: 0.05,
            max_unseen_s: 0.5,
            min_updates: 3,
        }
    }
}

/// One track, odometry frame.
#[derive(Clone, Debug)]
pub struct Track {
    /// Stable id.
    pub id: u64,
    /// State [x, y, vx, vy].
    pub state: Vector4<f64>,
    /// Covariance.
    pub covariance: Matrix4<f64>,
    /// Updates received.
    pub updates: u32,
    /// Last update, robot clock seconds.
    pub last_seen_s: f64,
}

impl Track {
    /// The velocity estimate once trusted, else zero.
    pub fn velocity(&self, min_updates: u32) -> Vector2<f64> {
        if self.updates >= min_updates {
            Vector2::new(self.state[2], self.state[3])
        } else {
            Vector2::zeros()
        }
    }
}

/// All tracks of one robot's planner.
#[derive(Clone, Debug, Default)]
pub struct Tracker {
    config: TrackerConfig,
    tracks: Vec<Track>,
    next_id: u64,
    last_time_s: Option<f64>,
}

impl Tracker {
    /// An empty tracker.
    pub fn new(config: TrackerConfig) -> Self {
        Self {
            config,
            ..Self::default()
        }
    }

    /// The current tracks.
    pub fn tracks(&self) -> &[Track] {
        &self.tracks
    }

    /// Predicts to `time_s`, associates `centroids` (odometry frame) and updates. Returns,
    /// per centroid, the index of its track in `tracks()`.
    pub fn update(&mut self, time_s: f64, centroids: &[Vector2<f64>]) -> Vec<usize> {
        let dt = self.last_time_s.map_or(0.0, |t| (time_s - t).max(0.0));
        self.last_time_s = Some(time_s);
        let f = Matrix4::new(
            1.0, 0.0, dt, 0.0, 0.0, 1.0, 0.0, dt, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
        );
        let q = self.config.accel_noise.powi(2);
        let (dt2, dt3, dt4) = (dt * dt, dt * dt * dt / 2.0, dt.powi(4) / 4.0);
        let qm = Matrix4::new(
            dt4, 0.0, dt3, 0.0, 0.0, dt4, 0.0, dt3, dt3, 0.0, dt2, 0.0, 0.0, dt3, 0.0, dt2,
        ) * q;
        for t in &mut self.tracks {
            t.state = f * t.state;
            t.covariance = f * t.covariance * f.transpose() + qm;
        }
        // Greedy association by distance within the gate.
        let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
        for (ci, c) in centroids.iter().enumerate() {
            for (ti, t) in self.tracks.iter().enumerate() {
                let d = (Vector2::new(t.state[0], t.state[1]) - c).norm();
                if d <= self.config.gate_m {
                    pairs.push((d, ci, ti));
                }
            }
        }
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut track_of = vec![usize::MAX; centroids.len()];
        let mut taken = vec![false; self.tracks.len()];
        for (_, ci, ti) in pairs {
            if track_of[ci] == usize::MAX && !taken[ti] {
                track_of[ci] = ti;
                taken[ti] = true;
            }
        }
        let h = Matrix2x4::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0);
        let r = Matrix2::identity() * self.config.meas_noise_m.powi(2);
        for (ci, c) in centroids.iter().enumerate() {
            match track_of[ci] {
                usize::MAX => {
                    let mut covariance = Matrix4::identity() * self.config.meas_noise_m.powi(2);
                    covariance[(2, 2)] = 1.0;
                    covariance[(3, 3)] = 1.0;
                    self.tracks.push(Track {
                        id: self.next_id,
                        state: Vector4::new(c.x, c.y, 0.0, 0.0),
                        covariance,
                        updates: 1,
                        last_seen_s: time_s,
                    });
                    self.next_id += 1;
                    track_of[ci] = self.tracks.len() - 1;
                }
                ti => {
                    let t = &mut self.tracks[ti];
                    let innovation = c - h * t.state;
                    let s = h * t.covariance * h.transpose() + r;
                    if let Some(s_inv) = s.try_inverse() {
                        let k = t.covariance * h.transpose() * s_inv;
                        t.state += k * innovation;
                        t.covariance = (Matrix4::identity() - k * h) * t.covariance;
                    }
                    t.updates += 1;
                    t.last_seen_s = time_s;
                }
            }
        }
        // Drop stale tracks, keeping the indices handed out valid.
        let keep: Vec<bool> = self
            .tracks
            .iter()
            .map(|t| time_s - t.last_seen_s <= self.config.max_unseen_s)
            .collect();
        let mut remap = vec![usize::MAX; self.tracks.len()];
        let mut next = 0;
        for (i, k) in keep.iter().enumerate() {
            if *k {
                remap[i] = next;
                next += 1;
            }
        }
        let mut i = 0;
        self.tracks.retain(|_| {
            i += 1;
            keep[i - 1]
        });
        track_of.iter().map(|&t| remap[t]).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn estimates_a_constant_velocity() {
        let mut tracker = Tracker::new(TrackerConfig::default());
        for k in 0..40 {
            let t = k as f64 * 0.05;
            let idx = tracker.update(
                t,
                &[Vector2::new(1.0 + 0.4 * t, 2.0), Vector2::new(-1.0, 0.0)],
            );
            assert_eq!(idx.len(), 2);
        }
        let moving = &tracker.tracks()[0];
        assert!(
            (moving.velocity(3) - Vector2::new(0.4, 0.0)).norm() < 0.05,
            "{:?}",
            moving.state
        );
        assert!(tracker.tracks()[1].velocity(3).norm() < 0.05);
        assert_eq!(tracker.tracks().len(), 2);
        // Unseen tracks go.
        tracker.update(3.0, &[]);
        assert!(tracker.tracks().is_empty());
    }
}
