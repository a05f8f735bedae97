//! Planner configuration (TOML). Sections and defaults (the humanoid preset):
//! `[robot]` radius_m 0.25, max_speed_mps [0.5, 0.5]; `[controller]` clf_gains [0.8, 0.8],
//! alpha 1.2, safety_margin_m 0.05, goal_tolerance_m 0.1; `[perception]` see `perception`.

use crate::perception::PerceptionConfig;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// What the planner must know about the robot.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotModel {
    /// Footprint radius, metres.
    pub radius_m: f64,
    /// Per-axis speed limit (base frame vx, vy), m/s.
    pub max_speed_mps: [f64; 2],
}

impl Default for RobotModel {
    fn default() -> Self {
        Self {
            radius_m: 0.25,
            max_speed_mps: [0.5, 0.5],
        }
    }
}

/// Nominal controller and barrier settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerConfig {
    /// CLF gains per odometry axis, 1/s.
    pub clf_gains: [f64; 2],
    /// CBF class-K gain alpha, 1/s.
    pub alpha: f64,
    /// Extra keep-out distance beyond obstacle radius plus robot radius, metres.
    pub safety_margin_m: f64,
    /// Within this distance of the goal the planner commands zero, metres.
    pub goal_tolerance_m: f64,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            clf_gains: [0.8, 0.8],
            alpha: 1.2,
            safety_margin_m: 0.05,
            goal_tolerance_m: 0.1,
        }
    }
}

/// The planner's whole configuration.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlannerConfig {
    /// Robot model.
    pub robot: RobotModel,
    /// Controller.
    pub controller: ControllerConfig,
    /// Perception.
    pub perception: PerceptionConfig,
}

/// A configuration file that could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// Unreadable.
    #[error("{path}: {source}")]
    Read {
        /// File.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// Not valid TOML or not this schema; the message names line, column and field.
    #[error("{path}: {message}")]
    Parse {
        /// File.
        path: String,
        /// toml's message.
        message: String,
    },
    /// A value out of range.
    #[error("{path}: field {field}: {message}")]
    Invalid {
        /// File.
        path: String,
        /// Field.
        field: &'static str,
        /// What is wrong.
        message: String,
    },
}

impl PlannerConfig {
    /// Reads and checks a TOML file.
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: name.clone(),
            source,
        })?;
        let config: Self = toml::from_str(&text).map_err(|e| ConfigError::Parse {
            path: name.clone(),
            message: e.to_string(),
        })?;
        config
            .validate()
            .map_err(|(field, message)| ConfigError::Invalid {
                path: name,
                field,
                message,
            })?;
        Ok(config)
    }

    /// Checks ranges; returns the offending field.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        let pos = |v: f64| v.is_finite() && v > 0.0;
        if !pos(self.robot.radius_m) {
            return Err(("robot.radius_m", "must be > 0".into()));
        }
        if !self.robot.max_speed_mps.iter().all(|v| pos(*v)) {
            return Err(("robot.max_speed_mps", "must be > 0".into()));
        }
        if !self.controller.clf_gains.iter().all(|v| pos(*v)) {
            return Err(("controller.clf_gains", "must be > 0".into()));
        }
        if !pos(self.controller.alpha) {
            return Err(("controller.alpha", "must be > 0".into()));
        }
        if !(self.controller.safety_margin_m.is_finite() && self.controller.safety_margin_m >= 0.0)
        {
            return Err(("controller.safety_margin_m", "must be >= 0".into()));
        }
        if !pos(self.perception.voxel_leaf) {
            return Err(("perception.voxel_leaf", "must be > 0".into()));
        }
        if !pos(self.perception.cluster_tol) {
            return Err(("perception.cluster_tol", "must be > 0".into()));
        }
        Ok(())
    }
}
