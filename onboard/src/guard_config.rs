//! The onboard guard's settings, derived from the robot's description.
//!
//! Defaults in brackets: `map` (see [`localmap::MapConfig`]: the nearest kept cell per
//! sector round the robot is a barrier; the obstacle band is a height band, not a floor fit:
//! the humanoid's 1-2 deg sway moves floor returns at 3 m by under 0.11 m), `margin_m`
//! [0.03], `alpha` [1.2], `nominal` [goal], `decay_s` [0.5].

use localmap::MapConfig;
use protocol::{Kinematics, RobotDescription, SpeedLimits};
use serde::{Deserialize, Serialize};

/// What the guard drives toward when it is in charge.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GuardNominal {
    /// Stand still.
    Stop,
    /// The last good command, decaying with time constant `decay_s`.
    DecayLast,
    /// The goal with an onboard CLF when a goal is known, else stop.
    Goal,
}

/// Guard settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GuardConfig {
    /// Kinematics.
    pub kinematics: Kinematics,
    /// Footprint radius, m.
    pub robot_radius_m: f64,
    /// Extra keep-out distance, m.
    pub margin_m: f64,
    /// Speed limits.
    pub speed: SpeedLimits,
    /// Look-ahead distance (unicycle, bicycle), m.
    pub lookahead_m: f64,
    /// Wheelbase (bicycle), m.
    pub wheelbase_m: f64,
    /// Steering limit (bicycle), degrees.
    pub max_steer_deg: f64,
    /// CBF gain.
    pub alpha: f64,
    /// The guard's local map (what it remembers, which cells become barriers).
    pub map: MapConfig,
    /// What appears in space seen free (a person walking in) is taken to come at the robot
    /// this fast, m/s (0: everything static).
    pub mover_speed_mps: f64,
    /// A cell is such an appearance for this long after it first held a return, with no
    /// neighbour held longer, seconds.
    pub appeared_window_s: f64,
    /// Nominal in charge.
    pub nominal: GuardNominal,
    /// Decay time constant of `DecayLast`, s.
    pub decay_s: f64,
    /// CLF gain of `Goal`, 1/s.
    pub clf_gain: f64,
}

impl Default for GuardConfig {
    fn default() -> Self {
        Self {
            kinematics: Kinematics::SingleIntegrator,
            robot_radius_m: 0.25,
            margin_m: 0.03,
            speed: SpeedLimits::Holonomic {
                vx_mps: 0.5,
                vy_mps: 0.5,
            },
            lookahead_m: 0.15,
            wheelbase_m: 0.33,
            max_steer_deg: 23.0,
            alpha: 1.2,
            map: MapConfig::default(),
            mover_speed_mps: 1.5,
            appeared_window_s: 0.5,
            nominal: GuardNominal::Goal,
            decay_s: 0.5,
            clf_gain: 0.8,
        }
    }
}

impl GuardConfig {
    /// The guard of the robot `d` describes, with the default sensing and nominal settings.
    pub fn for_robot(d: &RobotDescription) -> Self {
        Self {
            kinematics: d.kinematics,
            robot_radius_m: d.radius_m,
            speed: d.speed_limits(),
            lookahead_m: d.lookahead_m,
            wheelbase_m: d.wheelbase_m,
            max_steer_deg: d.max_steer_deg,
            ..Self::default()
        }
    }
}
