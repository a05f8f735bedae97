//! The simulated 3-D lidar: elevation layers times azimuth steps cast into the world,
//! with floor returns, range limits, a field of view, seeded range noise and body sway.

use crate::world::World;
use nalgebra::{Rotation3, Vector3};
use protocol::Pose3;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// A lidar model.
#[derive(Clone, Debug, PartialEq)]
pub struct LidarModel {
    /// Mount pose on the robot base.
    pub base_from_lidar: Pose3,
    /// Beam elevations, radians (negative looks down).
    pub elevations_rad: Vec<f64>,
    /// Azimuth step, radians.
    pub azimuth_step_rad: f64,
    /// Horizontal field of view centred on the lidar's x axis, radians (2 pi = all round).
    pub fov_rad: f64,
    /// Returns nearer than this are not reported, metres.
    pub min_range_m: f64,
    /// Returns beyond this are not reported, metres.
    pub max_range_m: f64,
    /// Range noise standard deviation, metres.
    pub range_noise_m: f64,
    /// Body sway amplitude (roll and pitch), radians: a walking humanoid rocks 1-2 deg.
    pub sway_rad: f64,
}

impl LidarModel {
    /// The humanoid head lidar: 1.2 m up, 16 layers from -31 deg (floor seen beyond
    /// 1.2 tan 59 deg = 2.0 m) to -1 deg, 3 deg steps all round, 0.2-12 m, 1 cm noise,
    /// 1 deg sway: about 1500 points a frame.
    pub fn humanoid() -> Self {
        Self {
            base_from_lidar: Pose3 {
                translation_m: [0.0, 0.0, 1.2],
                rpy_rad: [0.0; 3],
            },
            elevations_rad: (0..16)
                .map(|i| (-31.0 + 2.0 * i as f64).to_radians())
                .collect(),
            azimuth_step_rad: 3f64.to_radians(),
            fov_rad: std::f64::consts::TAU,
            min_range_m: 0.2,
            max_range_m: 12.0,
            range_noise_m: 0.01,
            sway_rad: 1f64.to_radians(),
        }
    }

    /// The small car's lidar: 0.2 m up, 3 layers at -2, 0 and 2 deg, 1 deg steps all round,
    /// 0.1-8 m, 1 cm noise, no sway.
    pub fn car() -> Self {
        Self {
            base_from_lidar: Pose3 {
                translation_m: [0.0, 0.0, 0.2],
                rpy_rad: [0.0; 3],
            },
            elevations_rad: [-2.0f64, 0.0, 2.0].iter().map(|d| d.to_radians()).collect(),
            azimuth_step_rad: 1f64.to_radians(),
            fov_rad: std::f64::consts::TAU,
            min_range_m: 0.1,
            max_range_m: 8.0,
            range_noise_m: 0.01,
            sway_rad: 0.0,
        }
    }

    /// The planner's perception defaults for this lidar: the floor band a quarter of the
    /// mount height (at most the generic 0.15 m: a lidar close above the floor meets low
    /// things, a curb, on its lowest beams, and they must not pass for floor), and the
    /// blind range: where the lowest beam meets the floor when every beam looks down (an
    /// obstacle of any height nearer than that can pass under the view), three times the
    /// minimum range when beams look level or up (anything as tall as the mount is seen
    /// from there on). The azimuth step is left for the planner to read from the frames.
    /// The presets give the values their shipped scenarios set by hand.
    pub fn perception_defaults(&self) -> offboard::PerceptionConfig {
        let height_m = self.base_from_lidar.translation_m[2];
        let lowest = self
            .elevations_rad
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min);
        let highest = self
            .elevations_rad
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max);
        let generic = offboard::PerceptionConfig::default();
        let blind_range_m = if highest < 0.0 {
            // Rounded up to the decimetre (the humanoid's 1.2 tan 59 deg = 1.997 m: 2.0).
            (10.0 * height_m / (-lowest).tan()).ceil() / 10.0
        } else {
            3.0 * self.min_range_m
        };
        offboard::PerceptionConfig {
            floor_band: (0.25 * height_m).min(generic.floor_band),
            blind_range_m,
            ..generic
        }
    }

    /// One frame for a robot at (x, y, yaw) in the world at time `t_s`; points in the
    /// lidar frame.
    pub fn scan(
        &self,
        world: &World,
        pose: [f64; 3],
        t_s: f64,
        rng: &mut ChaCha8Rng,
    ) -> Vec<[f32; 3]> {
        let [x, y, yaw] = pose;
        // Sway: slow roll and pitch oscillations of the body at walking frequencies.
        let roll = self.sway_rad * (2.0 * std::f64::consts::PI * 0.9 * t_s).sin();
        let pitch = self.sway_rad * (2.0 * std::f64::consts::PI * 0.6 * t_s + 1.0).sin();
        let world_from_base = Rotation3::from_euler_angles(roll, pitch, yaw);
        let [r, p, yw] = self.base_from_lidar.rpy_rad;
        let base_from_lidar = Rotation3::from_euler_angles(r, p, yw);
        let world_from_lidar = world_from_base * base_from_lidar;
        let origin = Vector3::new(x, y, 0.0)
            + world_from_base * Vector3::from(self.base_from_lidar.translation_m);
        let noise = Normal::new(0.0, self.range_noise_m.max(0.0)).ok();
        let steps = (self.fov_rad / self.azimuth_step_rad).round().max(1.0) as usize;
        let start = if self.fov_rad >= std::f64::consts::TAU - 1e-9 {
            0.0
        } else {
            -self.fov_rad / 2.0
        };
        let mut points = Vec::with_capacity(steps * self.elevations_rad.len());
        for &el in &self.elevations_rad {
            let (se, ce) = el.sin_cos();
            for i in 0..steps {
                let az = start + i as f64 * self.azimuth_step_rad;
                let (sa, ca) = az.sin_cos();
                let dir_lidar = Vector3::new(ce * ca, ce * sa, se);
                let d = world_from_lidar * dir_lidar;
                let Some(t) = world.cast(
                    [origin.x, origin.y, origin.z],
                    [d.x, d.y, d.z],
                    self.max_range_m,
                ) else {
                    continue;
                };
                let measured = t + noise.map_or(0.0, |n| n.sample(rng));
                if measured < self.min_range_m || measured > self.max_range_m {
                    continue;
                }
                let q = dir_lidar * measured;
                points.push([q.x as f32, q.y as f32, q.z as f32]);
            }
        }
        // Keep the generator's stream position independent of how many rays hit.
        let _: u32 = rng.random();
        points
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::{ObstacleSpec, ShapeKind};
    use rand::SeedableRng;

    #[test]
    fn each_preset_gives_the_perception_its_shipped_scenarios_set_by_hand() {
        let car = LidarModel::car().perception_defaults();
        assert!((car.floor_band - 0.05).abs() < 1e-12, "{}", car.floor_band);
        assert!(
            (car.blind_range_m - 0.3).abs() < 1e-12,
            "{}",
            car.blind_range_m
        );
        let humanoid = LidarModel::humanoid().perception_defaults();
        let generic = offboard::PerceptionConfig::default();
        assert_eq!(humanoid, generic);
        // The azimuth step is the frames' to tell, and they tell it.
        for (model, step_deg) in [(LidarModel::car(), 1.0), (LidarModel::humanoid(), 3.0)] {
            assert_eq!(model.perception_defaults().lidar_azimuth_step_deg, None);
            let frame = model.scan(
                &World::from_specs(&[]),
                [0.0, 0.0, 0.0],
                0.0,
                &mut ChaCha8Rng::seed_from_u64(3),
            );
            let told = offboard::perception::sensor::azimuth_step_rad(&frame).unwrap();
            assert!(
                (told.to_degrees() - step_deg).abs() < 0.01,
                "{}",
                told.to_degrees()
            );
        }
    }

    #[test]
    fn humanoid_frame_has_about_1500_points_and_a_blind_zone() {
        let world = World::from_specs(&[ObstacleSpec {
            name: "pole".into(),
            shape: ShapeKind::Circle,
            centre: [1.5, 0.0],
            radius: Some(0.3),
            size: None,
            yaw_deg: 0.0,
            height: 1.0,
            waypoints: vec![],
        }]);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let lidar = LidarModel::humanoid();
        let pts = lidar.scan(&world, [0.0, 0.0, 0.0], 0.0, &mut rng);
        assert!((1300..1800).contains(&pts.len()), "{}", pts.len());
        // No floor return nearer than ~1.9 m horizontally (blind zone of the lowest beam).
        let nearest_floor = pts
            .iter()
            .filter(|p| (p[2] + 1.2).abs() < 0.1)
            .map(|p| (p[0] * p[0] + p[1] * p[1]).sqrt())
            .fold(f32::INFINITY, f32::min);
        assert!(nearest_floor > 1.85, "{nearest_floor}");
        // The pole is seen.
        assert!(pts.iter().any(|p| p[2] > -1.0 && (p[0] - 1.2).abs() < 0.05));
    }
}
