//! Obstacle tracks across frames, odometry frame: gated optimal (Hungarian) association of
//! cluster centroids, a constant-velocity Kalman filter per track, and blind-zone memory.
//!
//! Memory: a track that goes unseen while its area is out of the lidar's view (the blind
//! zone near a tall robot's feet, NOTES.md) is kept for `memory_s`; one whose area is in
//! view and empty is dropped after `max_unseen_s`.

use crate::perception::Circle;
use nalgebra::{Matrix2, Matrix2x4, Matrix4, Vector2, Vector4};
use pathfinding::prelude::{kuhn_munkres_min, Matrix};

/// Tracker settings. Defaults: 0.5 m gate, process noise 0.3 m/s^2, measurement noise
/// 0.1 m (a sparse lidar's cluster centroid jumps as columns of returns come and go), a visible track is dropped after 0.5 s unseen, a track in the blind zone after
/// 5 s, and velocity is reported after 3 updates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackerConfig {
    /// Largest association distance, metres.
    pub gate_m: f64,
    /// White-acceleration process noise, m/s^2.
    pub accel_noise: f64,
    /// Centroid measurement noise, metres.
    pub meas_noise_m: f64,
    /// Unseen for longer than this while its area is in view, a track is dropped, seconds.
    pub max_unseen_s: f64,
    /// Unseen for longer than this while out of view (blind zone), a track is dropped.
    pub memory_s: f64,
    /// Updates before a track's velocity is trusted.
    pub min_updates: u32,
    /// A static track's outline envelopes the circles seen over this window, seconds.
    pub window_s: f64,
    /// Tracks slower than this count as static, m/s. Seen from a moving robot, the visible
    /// part of a static obstacle changes and its centroid seems to move at up to about the
    /// robot's speed (0.5 m/s for the humanoid); 0.6 keeps such obstacles static, so their
    /// memory keeps the fuller earlier views (0.3 let 5 of 7 failing blind-zone trials of
    /// a 1000-trial campaign through).
    pub static_below_mps: f64,
    /// A track moving at least [`TrackerConfig::coast_min_mps`] that goes unseen keeps
    /// moving at its last velocity for this long before it is held where it got to, seconds:
    /// a person lost in the blind zone or against the robot's body is where it walks to, not
    /// where it was last seen.
    pub coast_s: f64,
    /// The slowest track that coasts, m/s: no slower than `static_below_mps`, since a static
    /// obstacle seen from a moving robot seems to move at up to the robot's speed, and its
    /// memory must stay where it is.
    pub coast_min_mps: f64,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            gate_m: 0.5,
            accel_noise: 0.3,
            meas_noise_m: 0.1,
            max_unseen_s: 0.5,
            memory_s: 5.0,
            min_updates: 3,
            window_s: 1.0,
            static_below_mps: 0.6,
            coast_s: 1.0,
            coast_min_mps: 0.6,
        }
    }
}

/// One detection for the tracker, odometry frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Detection {
    /// Point centroid (what the Kalman filter tracks).
    pub centroid: Vector2<f64>,
    /// The wrapping circle.
    pub circle: Circle,
}

/// One track, odometry frame.
#[derive(Clone, Debug)]
pub struct Track {
    /// Stable id.
    pub id: u64,
    /// State [x, y, vx, vy] of the centroid.
    pub state: Vector4<f64>,
    /// Covariance.
    pub covariance: Matrix4<f64>,
    /// Updates received.
    pub updates: u32,
    /// Last update, robot clock seconds.
    pub last_seen_s: f64,
    /// The outline to avoid: for a moving track the last wrapping circle seen; for a static
    /// one the envelope of the circles seen over the last `window_s` (views shrink as an
    /// obstacle slides into the blind zone, so the memory keeps the fuller earlier views).
    pub circle: Circle,
    /// Recent wrapping circles with their times.
    recent: std::collections::VecDeque<(f64, Circle)>,
    /// Not seen in the latest frame (kept from memory).
    pub remembered: bool,
    /// Unseen, and moved on at its last velocity (see [`TrackerConfig::coast_s`]).
    pub coasting: bool,
}

impl Track {
    /// The velocity estimate once trusted (and while seen or coasting), else zero.
    pub fn velocity(&self, min_updates: u32) -> Vector2<f64> {
        if self.updates >= min_updates && (!self.remembered || self.coasting) {
            Vector2::new(self.state[2], self.state[3])
        } else {
            Vector2::zeros()
        }
    }

    /// The velocity covariance (2x2, m^2/s^2).
    pub fn velocity_covariance(&self) -> Matrix2<f64> {
        self.covariance.fixed_view::<2, 2>(2, 2).into_owned()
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

/// Association costs are integers (micrometres) for the Hungarian solver.
const UM_PER_M: f64 = 1e6;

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

    /// The settings.
    pub fn config(&self) -> &TrackerConfig {
        &self.config
    }

    /// Drops the coasting tracks `seen_empty` accepts (their place seen empty in a new frame,
    /// before [`Tracker::update`] takes it): a mover lost from view is where it walks to only
    /// while nothing shows it is not there. Returns how many were dropped.
    pub fn drop_coasting(&mut self, seen_empty: impl Fn(&Track) -> bool) -> usize {
        let before = self.tracks.len();
        self.tracks.retain(|t| !(t.coasting && seen_empty(t)));
        before - self.tracks.len()
    }

    /// Predicts to `time_s`, associates `detections` (odometry frame) and updates; tracks
    /// not seen are kept or dropped by `in_view` (whether a circle's area is visible now).
    /// Returns, per detection, the index of its track in `tracks()` (`usize::MAX` for a
    /// detection with non-finite values, which is ignored).
    pub fn update(
        &mut self,
        time_s: f64,
        detections: &[Detection],
        in_view: impl Fn(&Circle) -> bool,
    ) -> Vec<usize> {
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
        let coast_s = self.config.coast_s;
        for t in &mut self.tracks {
            t.coasting = t.coasting && time_s - t.last_seen_s <= coast_s;
            if t.remembered && !t.coasting {
                // Remembered obstacles stay where they were last seen (or coasted to).
                t.covariance += qm;
            } else {
                if t.coasting {
                    t.circle.cx += t.state[2] * dt;
                    t.circle.cy += t.state[3] * dt;
                }
                t.state = f * t.state;
                t.covariance = f * t.covariance * f.transpose() + qm;
            }
        }
        let track_of = self.associate(detections);
        let h = Matrix2x4::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0);
        let r = Matrix2::identity() * self.config.meas_noise_m.powi(2);
        let mut seen = vec![false; self.tracks.len()];
        let mut track_of: Vec<usize> = track_of;
        for (di, det) in detections.iter().enumerate() {
            let c = det.centroid;
            let finite = c.iter().all(|v| v.is_finite())
                && [det.circle.cx, det.circle.cy, det.circle.r]
                    .iter()
                    .all(|v| v.is_finite());
            match track_of[di] {
                // A non-finite detection is ignored (it has no track).
                _ if !finite => track_of[di] = usize::MAX,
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
                        circle: det.circle,
                        recent: std::collections::VecDeque::from([(time_s, det.circle)]),
                        remembered: false,
                        coasting: false,
                    });
                    seen.push(true);
                    self.next_id += 1;
                    track_of[di] = self.tracks.len() - 1;
                }
                ti => {
                    let t = &mut self.tracks[ti];
                    // Judged on the prediction: a view change jolts the centroid (and the
                    // updated velocity) of a static obstacle.
                    let moving =
                        t.velocity(self.config.min_updates).norm() >= self.config.static_below_mps;
                    if t.remembered && !t.coasting {
                        // Back in view after a gap: restart the velocity estimate.
                        t.state = Vector4::new(c.x, c.y, 0.0, 0.0);
                        t.covariance = Matrix4::identity() * self.config.meas_noise_m.powi(2);
                        t.covariance[(2, 2)] = 1.0;
                        t.covariance[(3, 3)] = 1.0;
                        t.updates = 0;
                    }
                    let innovation = c - h * t.state;
                    let s = h * t.covariance * h.transpose() + r;
                    if let Some(s_inv) = s.try_inverse() {
                        let k = t.covariance * h.transpose() * s_inv;
                        t.state += k * innovation;
                        t.covariance = (Matrix4::identity() - k * h) * t.covariance;
                    }
                    t.updates += 1;
                    t.last_seen_s = time_s;
                    t.remembered = false;
                    t.coasting = false;
                    t.recent.push_back((time_s, det.circle));
                    while t
                        .recent
                        .front()
                        .is_some_and(|(at, _)| time_s - at > self.config.window_s)
                    {
                        t.recent.pop_front();
                    }
                    t.circle = if moving {
                        det.circle
                    } else {
                        envelope(t.recent.iter().map(|(_, c)| c))
                    };
                    seen[ti] = true;
                }
            }
        }
        // Unseen tracks: remembered while out of view, dropped once their area is seen empty.
        let cfg = self.config;
        let keep: Vec<bool> = self
            .tracks
            .iter_mut()
            .zip(&seen)
            .map(|(t, &s)| {
                if s {
                    return true;
                }
                if !t.remembered {
                    // Lost this frame: its state moved on already; its outline follows.
                    let v = Vector2::new(t.state[2], t.state[3]);
                    t.coasting = t.updates >= cfg.min_updates && v.norm() >= cfg.coast_min_mps;
                    if t.coasting {
                        // The whole of it: the last view may be a sliver (half hidden).
                        let r = t.recent.iter().map(|(_, c)| c.r).fold(t.circle.r, f64::max);
                        t.circle = Circle {
                            cx: t.circle.cx + v.x * dt,
                            cy: t.circle.cy + v.y * dt,
                            r,
                        };
                    }
                }
                t.remembered = true;
                let unseen = time_s - t.last_seen_s;
                if in_view(&t.circle) {
                    unseen <= cfg.max_unseen_s
                } else {
                    unseen <= cfg.memory_s
                }
            })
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
        track_of
            .iter()
            .map(|&t| remap.get(t).copied().unwrap_or(usize::MAX))
            .collect()
    }

    /// Optimal assignment of detections to predicted tracks within the gate (Hungarian
    /// algorithm over distance, each detection may instead start a track at the gate's cost).
    fn associate(&self, detections: &[Detection]) -> Vec<usize> {
        let (nd, nt) = (detections.len(), self.tracks.len());
        let mut track_of = vec![usize::MAX; nd];
        if nd == 0 || nt == 0 {
            return track_of;
        }
        let gate_um = (self.config.gate_m * UM_PER_M).round() as i64;
        let forbidden = gate_um.saturating_mul(4).saturating_add(1);
        let cols = nt + nd;
        let mut weights = Vec::with_capacity(nd * cols);
        for (di, d) in detections.iter().enumerate() {
            for t in &self.tracks {
                let dist = (Vector2::new(t.state[0], t.state[1]) - d.centroid).norm();
                weights.push(if dist.is_finite() && dist <= self.config.gate_m {
                    (dist * UM_PER_M).round() as i64
                } else {
                    forbidden
                });
            }
            // Each detection's own "new track" column.
            weights.extend((0..nd).map(|k| if k == di { gate_um } else { forbidden }));
        }
        let Ok(matrix) = Matrix::from_vec(nd, cols, weights) else {
            return track_of;
        };
        let (_, assignment) = kuhn_munkres_min(&matrix);
        for (di, &col) in assignment.iter().enumerate() {
            if col < nt && matrix[(di, col)] < forbidden {
                track_of[di] = col;
            }
        }
        track_of
    }
}

/// A circle containing all of `circles` (the enclosing circle of 16 points on each, grown by
/// the sampling's worst shortfall, r (1 - cos(pi / 16)) < 2% of r).
fn envelope<'a>(circles: impl Iterator<Item = &'a Circle>) -> Circle {
    let mut points = Vec::new();
    let mut r_max: f64 = 0.0;
    for c in circles {
        r_max = r_max.max(c.r);
        for k in 0..16 {
            let a = k as f64 * std::f64::consts::PI / 8.0;
            points.push([c.cx + c.r * a.cos(), c.cy + c.r * a.sin()]);
        }
    }
    match crate::perception::wrapping::min_enclosing_circle(&points) {
        Some(c) => Circle {
            r: c.r + 0.02 * r_max,
            ..c
        },
        None => Circle {
            cx: 0.0,
            cy: 0.0,
            r: 0.0,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(x: f64, y: f64) -> Detection {
        Detection {
            centroid: Vector2::new(x, y),
            circle: Circle {
                cx: x,
                cy: y,
                r: 0.2,
            },
        }
    }

    #[test]
    fn estimates_a_constant_velocity() {
        let mut tracker = Tracker::new(TrackerConfig::default());
        for k in 0..40 {
            let t = k as f64 * 0.05;
            let idx = tracker.update(t, &[det(1.0 + 0.4 * t, 2.0), det(-1.0, 0.0)], |_| true);
            assert_eq!(idx.len(), 2);
        }
        let moving = &tracker.tracks()[0];
        assert!(
            (moving.velocity(3) - Vector2::new(0.4, 0.0)).norm() < 0.05,
            "{:?}",
            moving.state
        );
        assert!(moving.velocity_covariance()[(0, 0)] < 0.05);
        assert!(tracker.tracks()[1].velocity(3).norm() < 0.05);
        assert_eq!(tracker.tracks().len(), 2);
        // Unseen tracks in view go.
        tracker.update(3.0, &[], |_| true);
        assert!(tracker.tracks().is_empty());
    }

    #[test]
    fn optimal_assignment_beats_greedy() {
        // Greedy would give detection A (0.3 from both) the nearer track and leave B
        // outside the gate; the optimal assignment keeps both tracks.
        let mut tracker = Tracker::new(TrackerConfig::default());
        tracker.update(0.0, &[det(0.0, 0.0), det(0.6, 0.0)], |_| true);
        let ids: Vec<u64> = tracker.tracks().iter().map(|t| t.id).collect();
        let idx = tracker.update(0.05, &[det(0.32, 0.0), det(0.95, 0.0)], |_| true);
        assert_eq!(tracker.tracks().len(), 2, "{:?}", tracker.tracks());
        assert_eq!(tracker.tracks()[idx[0]].id, ids[0]);
        assert_eq!(tracker.tracks()[idx[1]].id, ids[1]);
    }

    #[test]
    fn blind_zone_memory_keeps_then_drops() {
        let mut tracker = Tracker::new(TrackerConfig::default());
        for k in 0..5 {
            tracker.update(k as f64 * 0.05, &[det(1.0, 0.0)], |_| true);
        }
        // Out of view for 3 s: remembered, not moving.
        for k in 5..65 {
            tracker.update(k as f64 * 0.05, &[], |_| false);
        }
        assert_eq!(tracker.tracks().len(), 1);
        assert!(tracker.tracks()[0].remembered);
        assert_eq!(tracker.tracks()[0].velocity(3), Vector2::zeros());
        // Back in view and empty: dropped.
        tracker.update(3.3, &[], |_| true);
        assert!(tracker.tracks().is_empty());
        // Out of view for longer than the memory: dropped too.
        let mut tracker = Tracker::new(TrackerConfig::default());
        tracker.update(0.0, &[det(1.0, 0.0)], |_| true);
        tracker.update(4.9, &[], |_| false);
        assert_eq!(tracker.tracks().len(), 1);
        tracker.update(5.1, &[], |_| false);
        assert!(tracker.tracks().is_empty());
    }

    /// Contract: a mover lost from view moves on at its last velocity for `coast_s`, its
    /// outline the whole of it, then is held where it got to; a slow track is held at once.
    #[test]
    fn a_lost_mover_coasts_then_holds() {
        let config = TrackerConfig::default();
        let mut tracker = Tracker::new(config);
        for k in 0..40 {
            let t = k as f64 * 0.05;
            let mut d = det(1.0 + 0.9 * t, 0.0);
            // The last view is a sliver: half hidden against the robot's body.
            if k == 39 {
                d.circle.r = 0.05;
            }
            tracker.update(t, &[d], |_| false);
        }
        let seen_x = tracker.tracks()[0].circle.cx;
        tracker.update(2.0, &[], |_| false);
        tracker.update(2.5, &[], |_| false);
        let t = &tracker.tracks()[0];
        assert!(t.remembered && t.coasting);
        assert!((t.velocity(3).x - 0.9).abs() < 0.1, "{:?}", t.velocity(3));
        assert!(
            (t.circle.cx - (seen_x + 0.9 * 0.55)).abs() < 0.1,
            "{}",
            t.circle.cx
        );
        assert!(t.circle.r >= 0.2, "the whole walker: {}", t.circle.r);
        // Past the coasting time: held, not moving.
        tracker.update(3.0, &[], |_| false);
        let held_x = tracker.tracks()[0].circle.cx;
        tracker.update(3.5, &[], |_| false);
        let t = &tracker.tracks()[0];
        assert!(!t.coasting && t.velocity(3) == Vector2::zeros());
        assert_eq!(t.circle.cx, held_x);
        // Slower than coast_min_mps: held where last seen.
        let mut tracker = Tracker::new(config);
        for k in 0..40 {
            let t = k as f64 * 0.05;
            tracker.update(t, &[det(1.0 + 0.3 * t, 0.0)], |_| false);
        }
        let seen_x = tracker.tracks()[0].circle.cx;
        tracker.update(2.0, &[], |_| false);
        tracker.update(2.5, &[], |_| false);
        assert!(!tracker.tracks()[0].coasting);
        assert_eq!(tracker.tracks()[0].circle.cx, seen_x);
    }

    #[test]
    fn only_coasting_tracks_are_dropped_when_seen_empty() {
        let mut tracker = Tracker::new(TrackerConfig::default());
        for k in 0..20 {
            let t = k as f64 * 0.05;
            tracker.update(t, &[det(1.0 + 0.9 * t, 0.0), det(3.0, 2.0)], |_| false);
        }
        // Nothing is dropped while both are seen, whatever the place looks like.
        assert_eq!(tracker.drop_coasting(|_| true), 0);
        tracker.update(1.0, &[det(3.0, 2.0)], |_| false);
        assert_eq!(tracker.tracks().iter().filter(|t| t.coasting).count(), 1);
        // Coasting but its place not seen empty: kept.
        assert_eq!(tracker.drop_coasting(|_| false), 0);
        assert_eq!(tracker.drop_coasting(|_| true), 1);
        let left = tracker.tracks();
        assert_eq!(left.len(), 1);
        assert_eq!((left[0].circle.cx, left[0].circle.cy), (3.0, 2.0));
    }

    #[test]
    fn a_static_track_keeps_its_fuller_earlier_views() {
        let mut tracker = Tracker::new(TrackerConfig::default());
        let big = Detection {
            centroid: Vector2::new(2.0, 0.5),
            circle: Circle {
                cx: 2.0,
                cy: 0.5,
                r: 0.6,
            },
        };
        for k in 0..10 {
            tracker.update(k as f64 * 0.05, &[big], |_| true);
        }
        // As it slides out of view, only a small part is seen.
        let small = Detection {
            centroid: Vector2::new(2.2, 0.6),
            circle: Circle {
                cx: 2.2,
                cy: 0.6,
                r: 0.2,
            },
        };
        tracker.update(0.5, &[small], |_| true);
        let c = tracker.tracks()[0].circle;
        assert!(
            c.r >= 0.6 && (c.cx - 2.0).hypot(c.cy - 0.5) + 0.6 <= c.r + 1e-9,
            "{c:?}"
        );
        // A moving track follows its latest view.
        let mut tracker = Tracker::new(TrackerConfig::default());
        for k in 0..30 {
            let x = k as f64 * 0.05;
            let d = Detection {
                centroid: Vector2::new(x, 0.0),
                circle: Circle {
                    cx: x,
                    cy: 0.0,
                    r: 0.25,
                },
            };
            tracker.update(k as f64 * 0.05, &[d], |_| true);
        }
        assert!((tracker.tracks()[0].circle.r - 0.25).abs() < 1e-12);
    }

    #[test]
    fn hostile_detections_do_not_panic() {
        let mut tracker = Tracker::new(TrackerConfig::default());
        tracker.update(0.0, &[det(0.0, 0.0)], |_| true);
        let idx = tracker.update(0.05, &[det(f64::NAN, 0.0), det(1e300, -1e300)], |_| true);
        assert_eq!(idx, vec![usize::MAX, 1]);
        assert!(tracker
            .tracks()
            .iter()
            .all(|t| t.state.iter().all(|v| v.is_finite())));
    }
}
