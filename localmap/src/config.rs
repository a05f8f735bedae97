//! The map's settings (TOML section `[planner.map]` of a scenario, `[map]` of a planner
//! file; the onboard guard takes the same), their defaults and checks.

use serde::{Deserialize, Serialize};

/// Local map settings. Defaults in brackets.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MapConfig {
    /// Use the map for static obstacles [true]; false goes back to the tracker's circles
    /// with their `memory_s` timer (the behaviour before the map).
    pub enabled: bool,
    /// Cell edge, metres [0.05].
    pub resolution_m: f64,
    /// Side of the square window the map keeps, centred on the robot, metres [8]: what
    /// leaves it is forgotten (bounded memory: (extent / resolution)^2 cells).
    pub extent_m: f64,
    /// Returns at or above this height (base frame) are obstacles, below it floor, metres.
    /// Unset: a quarter of the lidar's height, at most 0.15 (the humanoid's 1.2 m lidar:
    /// 0.15; the car's 0.2 m lidar: 0.05).
    pub z_min_m: Option<f64>,
    /// Returns above this height are overhead and ignored, metres [1.8].
    pub z_max_m: f64,
    /// Returns beyond this range from the lidar neither mark nor clear, metres [6].
    pub max_range_m: f64,
    /// Angular sectors of the per-frame ray summary [180].
    pub ray_sectors: usize,
    /// A ray clears a cell only when it passes this far below the highest return the cell
    /// held, metres [0.01] (range noise), plus `clear_height_margin_per_m` per metre of
    /// range [0.02] (body sway: the humanoid rocks 1-2 deg).
    pub clear_height_margin_m: f64,
    /// See `clear_height_margin_m`, metres per metre.
    pub clear_height_margin_per_m: f64,
    /// A return within this range of where a cell's returns lie keeps the cell (the range
    /// noise), metres [0.03].
    pub range_tolerance_m: f64,
    /// Odometry drift: a kept cell grows by this per second since it was last hit, m/s [0.01].
    pub drift_mps: f64,
    /// Growth of a kept cell at most, metres [0.15].
    pub max_growth_m: f64,
    /// Barriers: the nearest occupied cell in each of this many sectors round the robot [72].
    pub constraint_sectors: usize,
    /// Barriers from cells within this distance of the robot, metres [3].
    pub constraint_range_m: f64,
    /// The planner keeps a cluster seen in this frame as the tracker's circle when the
    /// circle's radius is at most this, metres [0.5]: a smooth barrier steers round a post
    /// or a box; larger ones (walls) and everything unseen are the map's cells. 0: cells only.
    pub compact_radius_m: f64,
}

impl Default for MapConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            resolution_m: 0.05,
            extent_m: 8.0,
            z_min_m: None,
            z_max_m: 1.8,
            max_range_m: 6.0,
            ray_sectors: 180,
            clear_height_margin_m: 0.01,
            clear_height_margin_per_m: 0.02,
            range_tolerance_m: 0.03,
            drift_mps: 0.01,
            max_growth_m: 0.15,
            constraint_sectors: 72,
            constraint_range_m: 3.0,
            compact_radius_m: 0.5,
        }
    }
}

/// A setting out of range.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("map.{field} = {value}: {reason}")]
pub struct MapConfigError {
    /// The setting's name.
    pub field: &'static str,
    /// Its value.
    pub value: f64,
    /// What it must be.
    pub reason: &'static str,
}

/// Cells per side at most (4096^2 cells is 268 MB: beyond any robot's local map).
pub const MAX_CELLS_PER_SIDE: usize = 4096;

impl MapConfig {
    /// Checks every setting.
    pub fn validate(&self) -> Result<(), MapConfigError> {
        let positive = |field, value: f64| {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(MapConfigError {
                    field,
                    value,
                    reason: "must be a positive number",
                })
            }
        };
        let nonneg = |field, value: f64| {
            if value.is_finite() && value >= 0.0 {
                Ok(())
            } else {
                Err(MapConfigError {
                    field,
                    value,
                    reason: "must be a number >= 0",
                })
            }
        };
        positive("resolution_m", self.resolution_m)?;
        positive("extent_m", self.extent_m)?;
        if self.extent_m / self.resolution_m > MAX_CELLS_PER_SIDE as f64 {
            return Err(MapConfigError {
                field: "extent_m",
                value: self.extent_m,
                reason: "more than 4096 cells per side at this resolution",
            });
        }
        if let Some(z) = self.z_min_m {
            positive("z_min_m", z)?;
        }
        positive("z_max_m", self.z_max_m)?;
        if self.z_max_m <= self.z_min_m.unwrap_or(0.0) {
            return Err(MapConfigError {
                field: "z_max_m",
                value: self.z_max_m,
                reason: "must be above z_min_m",
            });
        }
        positive("max_range_m", self.max_range_m)?;
        nonneg("clear_height_margin_m", self.clear_height_margin_m)?;
        nonneg("clear_height_margin_per_m", self.clear_height_margin_per_m)?;
        nonneg("range_tolerance_m", self.range_tolerance_m)?;
        nonneg("drift_mps", self.drift_mps)?;
        nonneg("max_growth_m", self.max_growth_m)?;
        positive("constraint_range_m", self.constraint_range_m)?;
        nonneg("compact_radius_m", self.compact_radius_m)?;
        for (field, n) in [
            ("ray_sectors", self.ray_sectors),
            ("constraint_sectors", self.constraint_sectors),
        ] {
            if !(4..=3600).contains(&n) {
                return Err(MapConfigError {
                    field,
                    value: n as f64,
                    reason: "must be between 4 and 3600",
                });
            }
        }
        Ok(())
    }

    /// The obstacle band's lower edge for a lidar `lidar_height_m` above the base.
    pub fn z_min_for(&self, lidar_height_m: f64) -> f64 {
        self.z_min_m
            .unwrap_or_else(|| (0.25 * lidar_height_m).clamp(0.02, 0.15))
    }

    /// Cells per side of the window.
    pub fn cells_per_side(&self) -> usize {
        ((self.extent_m / self.resolution_m).ceil() as usize).clamp(2, MAX_CELLS_PER_SIDE)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_bad_values_name_their_field() {
        assert_eq!(MapConfig::default().validate(), Ok(()));
        let bad = MapConfig {
            resolution_m: f64::NAN,
            ..MapConfig::default()
        };
        assert_eq!(bad.validate().unwrap_err().field, "resolution_m");
        let huge = MapConfig {
            extent_m: 1000.0,
            ..MapConfig::default()
        };
        assert_eq!(huge.validate().unwrap_err().field, "extent_m");
        let band = MapConfig {
            z_min_m: Some(2.0),
            ..MapConfig::default()
        };
        assert_eq!(band.validate().unwrap_err().field, "z_max_m");
    }

    #[test]
    fn the_band_follows_the_lidar_height() {
        let c = MapConfig::default();
        assert_eq!(c.z_min_for(1.2), 0.15);
        assert!((c.z_min_for(0.2) - 0.05).abs() < 1e-12);
        assert_eq!(c.cells_per_side(), 160);
    }

    #[test]
    fn a_file_section_parses_with_defaults_and_refuses_unknown_keys() {
        let c: MapConfig = toml::from_str("resolution_m = 0.1\nz_min_m = 0.05").unwrap();
        assert_eq!(c.resolution_m, 0.1);
        assert_eq!(c.z_min_m, Some(0.05));
        assert_eq!(c.extent_m, 8.0);
        assert!(toml::from_str::<MapConfig>("resolution = 0.1").is_err());
    }
}
