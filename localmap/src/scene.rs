//! A small synthetic 3-D lidar over boxes on a floor, for the map's tests and benchmarks
//! (the simulator's own lidar lives in sim-bridge, which depends on this crate's users).

use nalgebra::Isometry2;

/// An axis-aligned box standing on the floor, odometry frame: [x0, x1] x [y0, y1], height.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoxObstacle {
    /// x range, metres.
    pub x: [f64; 2],
    /// y range, metres.
    pub y: [f64; 2],
    /// Height, metres.
    pub height_m: f64,
}

impl BoxObstacle {
    /// Whether (x, y) lies inside the footprint grown by `margin_m`.
    pub fn contains(&self, x: f64, y: f64, margin_m: f64) -> bool {
        x >= self.x[0] - margin_m
            && x <= self.x[1] + margin_m
            && y >= self.y[0] - margin_m
            && y <= self.y[1] + margin_m
    }
}

/// A spinning lidar: elevation layers times azimuth steps, `height_m` above the base origin.
#[derive(Clone, Debug, PartialEq)]
pub struct SceneLidar {
    /// Beam elevations, radians (negative looks down).
    pub elevations_rad: Vec<f64>,
    /// Azimuth step, radians.
    pub azimuth_step_rad: f64,
    /// Mount height, metres.
    pub height_m: f64,
    /// Longest range, metres.
    pub max_range_m: f64,
}

impl SceneLidar {
    /// The humanoid's head lidar: 1.2 m up, 16 layers from -31 to -1 deg, 3 deg steps.
    pub fn humanoid() -> Self {
        Self {
            elevations_rad: (0..16)
                .map(|i| (-31.0 + 2.0 * f64::from(i)).to_radians())
                .collect(),
            azimuth_step_rad: 3f64.to_radians(),
            height_m: 1.2,
            max_range_m: 12.0,
        }
    }

    /// The car's lidar: 0.2 m up, layers at -2, 0 and 2 deg, 1 deg steps.
    pub fn car() -> Self {
        Self {
            elevations_rad: [-2.0f64, 0.0, 2.0].map(f64::to_radians).to_vec(),
            azimuth_step_rad: 1f64.to_radians(),
            height_m: 0.2,
            max_range_m: 8.0,
        }
    }

    /// One frame from `odom_from_base`: points in the base frame (the floor, box sides and
    /// tops), appended to `out`.
    pub fn scan(
        &self,
        boxes: &[BoxObstacle],
        odom_from_base: &Isometry2<f64>,
        out: &mut Vec<[f64; 3]>,
    ) {
        let steps = (std::f64::consts::TAU / self.azimuth_step_rad).round() as usize;
        let yaw = odom_from_base.rotation.angle();
        let o = odom_from_base.translation.vector;
        for a in 0..steps {
            let az = a as f64 * self.azimuth_step_rad;
            let (sa, ca) = (az + yaw).sin_cos();
            for &el in &self.elevations_rad {
                let (se, ce) = el.sin_cos();
                let dir = [ca * ce, sa * ce, se];
                let mut t = if dir[2] < 0.0 {
                    self.height_m / -dir[2]
                } else {
                    f64::INFINITY
                };
                for b in boxes {
                    if let Some(tb) = ray_box([o.x, o.y, self.height_m], dir, b) {
                        t = t.min(tb);
                    }
                }
                if t > self.max_range_m {
                    continue;
                }
                let (wx, wy, z) = (
                    o.x + t * dir[0],
                    o.y + t * dir[1],
                    self.height_m + t * dir[2],
                );
                let p = odom_from_base.inverse_transform_point(&nalgebra::Point2::new(wx, wy));
                out.push([p.x, p.y, z.max(0.0)]);
            }
        }
    }
}

/// Slab test: the entry distance of a ray into a box (floor to its height).
fn ray_box(origin: [f64; 3], dir: [f64; 3], b: &BoxObstacle) -> Option<f64> {
    let lo = [b.x[0], b.y[0], 0.0];
    let hi = [b.x[1], b.y[1], b.height_m];
    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
    for k in 0..3 {
        if dir[k].abs() < 1e-12 {
            if origin[k] < lo[k] || origin[k] > hi[k] {
                return None;
            }
            continue;
        }
        let (a, c) = ((lo[k] - origin[k]) / dir[k], (hi[k] - origin[k]) / dir[k]);
        let (a, c) = if a < c { (a, c) } else { (c, a) };
        t0 = t0.max(a);
        t1 = t1.min(c);
        if t0 > t1 {
            return None;
        }
    }
    Some(t0)
}
