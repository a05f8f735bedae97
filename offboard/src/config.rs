//! Planner configuration (TOML). Sections and defaults (the humanoid preset):
//! `[robot]` dynamics "single_integrator", radius_m 0.25, max_speed_mps [0.5, 0.5],
//! max_omega_radps 1.0, lookahead_m 0.15, wheelbase_m 0.33, max_steer_deg 23;
//! `[controller]` nominal "clf", clf_gains [0.8, 0.8], pid_gains [1.0, 0.0, 0.0],
//! heading_gains [2.0, 0.0, 0.0], alpha 1.2, safety_margin_m 0.05, goal_tolerance_m 0.1,
//! unicycle_barrier "lookahead", weighted true, frontal_priority false, frontal_gain 1.2,
//! head_on_band_m 0.05, obstacle_velocity true, no_progress_s 15, progress_m 0.2,
//! path_guidance true, carrot_m 1.0, give_way_s unset (12 s for a car, else 0),
//! mover_lead_s 0;
//! `[perception]` see `perception`; `[map]` see [`localmap::MapConfig`].

use crate::perception::PerceptionConfig;
use protocol::{RobotDescription, SpeedLimits};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The robot's kinematics, `[robot] dynamics` (the system's one kinematics type).
pub type Dynamics = protocol::Kinematics;

/// What the planner must know about the robot.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotModel {
    /// Dynamics.
    pub dynamics: Dynamics,
    /// Footprint radius, metres.
    pub radius_m: f64,
    /// Speed limits: (vx, vy) for the single integrator, (v, unused) otherwise, m/s.
    pub max_speed_mps: [f64; 2],
    /// Yaw-rate limit, rad/s (unicycle, bicycle).
    pub max_omega_radps: f64,
    /// Look-ahead distance l, metres (unicycle, bicycle).
    pub lookahead_m: f64,
    /// Wheelbase, metres (bicycle).
    pub wheelbase_m: f64,
    /// Steering limit, degrees (bicycle).
    pub max_steer_deg: f64,
    /// Backward speed limit, m/s (unicycle, bicycle); absent: the kinematics' own (a
    /// unicycle backs up as fast as it drives, a car not at all).
    pub reverse_mps: Option<f64>,
}

impl RobotModel {
    /// The speed limits, typed by the dynamics.
    pub fn speed_limits(&self) -> SpeedLimits {
        let reverse = self
            .reverse_mps
            .unwrap_or_else(|| SpeedLimits::default_reverse_mps(self.dynamics, self.max_speed_mps));
        SpeedLimits::of(
            self.dynamics,
            self.max_speed_mps,
            self.max_omega_radps,
            reverse,
        )
    }
}

/// The planner's model of a robot it discovers: what its description says.
impl From<&RobotDescription> for RobotModel {
    fn from(d: &RobotDescription) -> Self {
        Self {
            dynamics: d.kinematics,
            radius_m: d.radius_m,
            max_speed_mps: d.max_speed_mps,
            max_omega_radps: d.max_omega_radps,
            lookahead_m: d.lookahead_m,
            wheelbase_m: d.wheelbase_m,
            max_steer_deg: d.max_steer_deg,
            reverse_mps: Some(d.reverse_mps),
        }
    }
}

impl Default for RobotModel {
    fn default() -> Self {
        Self {
            dynamics: Dynamics::SingleIntegrator,
            radius_m: 0.25,
            max_speed_mps: [0.5, 0.5],
            max_omega_radps: 1.0,
            lookahead_m: 0.15,
            wheelbase_m: 0.33,
            max_steer_deg: 23.0,
            reverse_mps: None,
        }
    }
}

/// Nominal controllers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Nominal {
    /// CLF: u = -K (p - goal) (on the look-ahead point for unicycle and bicycle).
    Clf,
    /// The talk's humanoid CLF gains, vx = 0.05 ex, vy = 0.4 ey.
    ClfTalk,
    /// Position PID (single integrator) or heading + distance PID (unicycle, bicycle).
    Pid,
}

/// Barrier for the unicycle and the bicycle.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum UnicycleBarrier {
    /// On the centre (exact for the body, brakes) and on the look-ahead point with the same
    /// radius (both inputs appear, the filter steers): a gap as wide as the body passes.
    Lookahead,
    /// On the look-ahead point only, its disc widened by the look-ahead distance: safe, but
    /// a gap must be 2 l wider than the body.
    WidenedLookahead,
    /// On the centre: omega does not appear, the filter can only brake (the sticking point).
    Plain,
}

/// Nominal controller and barrier settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerConfig {
    /// Nominal controller.
    pub nominal: Nominal,
    /// CLF gains per odometry axis, 1/s.
    pub clf_gains: [f64; 2],
    /// Position or distance PID gains [kp, ki, kd].
    pub pid_gains: [f64; 3],
    /// Heading PID gains [kp, ki, kd] (unicycle, bicycle).
    pub heading_gains: [f64; 3],
    /// CBF class-K gain alpha, 1/s.
    pub alpha: f64,
    /// Extra keep-out distance beyond obstacle radius plus robot radius, metres.
    pub safety_margin_m: f64,
    /// Goal tolerance when the goal message gives none, metres; the planner stops at half the
    /// tolerance.
    pub goal_tolerance_m: f64,
    /// Unicycle and bicycle barrier.
    pub unicycle_barrier: UnicycleBarrier,
    /// Weight the objective diag(l^2, 1) on (omega, v) so the filter turns, not only brakes.
    pub weighted: bool,
    /// Add the talk's frontal-priority barrier (single integrator), beside the circle one.
    pub frontal_priority: bool,
    /// Its gain.
    pub frontal_gain: f64,
    /// Head-on tie-break band, metres (0 turns it off).
    pub head_on_band_m: f64,
    /// Use tracked obstacle velocities (time-varying barrier).
    pub obstacle_velocity: bool,
    /// With no progress toward the goal for this long the robot is stuck: the planner holds
    /// it still (reporting `no_progress` or `goal_occupied`) until a new goal, seconds
    /// (0: never).
    pub no_progress_s: f64,
    /// Progress is getting this much nearer the goal than ever before, metres.
    pub progress_m: f64,
    /// Steer the nominal along the shortest way through the local map (round a corridor's
    /// bend, through a doorway off the straight line) instead of straight at the goal.
    pub path_guidance: bool,
    /// How far along that way the nominal aims, metres.
    pub carrot_m: f64,
    /// Give way to what moves: when something's path will cross where the robot stands
    /// within this many seconds, the nominal aims beside that path until it has gone by
    /// (see [`crate::yield_way`]); 0 turns it off. Unset: 12 s for a car (which cannot
    /// dodge at the last moment), 0 otherwise.
    pub give_way_s: Option<f64>,
    /// Something moving is avoided where it will be when the command acts, not where the
    /// frame saw it: its disc is moved on along its tracked velocity by this, seconds
    /// (the link's latency and a control period; 0: where it was seen, the default: a lead
    /// by default unsettled shipped scenes, such as a walker in `indoor/corridor`).
    pub mover_lead_s: f64,
}

/// The first check that failed, as (field, what it must be); checks are (field, holds,
/// what it must be).
fn first_out_of_range(checks: &[(&'static str, bool, &str)]) -> Result<(), (&'static str, String)> {
    match checks.iter().find(|c| !c.1) {
        Some((field, _, must)) => Err((field, format!("must be {must}"))),
        None => Ok(()),
    }
}

impl ControllerConfig {
    /// Checks ranges; returns the offending field (as `controller.<name>`) and what it
    /// must be. A NaN or infinite setting is refused: it would leave the robot standing
    /// (or worse) with no error.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        let pos = |v: f64| v.is_finite() && v > 0.0;
        let nonneg = |v: f64| v.is_finite() && v >= 0.0;
        let checks: [(&'static str, bool, &str); 13] = [
            (
                "controller.clf_gains",
                self.clf_gains.iter().all(|v| pos(*v)),
                "two finite numbers > 0",
            ),
            (
                "controller.pid_gains",
                self.pid_gains.iter().all(|v| nonneg(*v)),
                "three finite numbers >= 0",
            ),
            (
                "controller.heading_gains",
                self.heading_gains.iter().all(|v| nonneg(*v)),
                "three finite numbers >= 0",
            ),
            ("controller.alpha", pos(self.alpha), "a finite number > 0"),
            (
                "controller.safety_margin_m",
                nonneg(self.safety_margin_m),
                "a finite number >= 0",
            ),
            (
                "controller.goal_tolerance_m",
                pos(self.goal_tolerance_m),
                "a finite number > 0",
            ),
            (
                "controller.frontal_gain",
                pos(self.frontal_gain),
                "a finite number > 0",
            ),
            (
                "controller.head_on_band_m",
                nonneg(self.head_on_band_m),
                "a finite number >= 0 (0: off)",
            ),
            (
                "controller.no_progress_s",
                nonneg(self.no_progress_s),
                "a finite number >= 0 (0: never)",
            ),
            (
                "controller.progress_m",
                pos(self.progress_m),
                "a finite number > 0",
            ),
            (
                "controller.carrot_m",
                pos(self.carrot_m),
                "a finite number > 0",
            ),
            (
                "controller.mover_lead_s",
                nonneg(self.mover_lead_s) && self.mover_lead_s <= 1.0,
                "a finite number from 0 to 1",
            ),
            (
                "controller.give_way_s",
                self.give_way_s.is_none_or(|s| nonneg(s) && s <= 60.0),
                "a finite number from 0 to 60 (0: off)",
            ),
        ];
        first_out_of_range(&checks)
    }
}

impl ControllerConfig {
    /// The defaults for a robot of `dynamics`: a car (bicycle) turns away from what it
    /// nears only as fast as its steering allows, so its barriers let it close more slowly
    /// (alpha 0.5 1/s, the value every shipped car carried); the others take
    /// [`ControllerConfig::default`].
    pub fn for_dynamics(dynamics: Dynamics) -> Self {
        match dynamics {
            Dynamics::Bicycle => Self {
                alpha: 0.5,
                ..Self::default()
            },
            Dynamics::SingleIntegrator | Dynamics::Unicycle => Self::default(),
        }
    }
}

/// `defaults` with every setting `given` makes: those `written` names (the keys of the
/// file's section, when it came from one) and those where `given` differs from
/// `given_defaults`, the defaults it was made from (set in code). So a file that sets only
/// `alpha` gets the robot's own defaults for the rest, and one that sets a key to the
/// generic default keeps it.
pub fn overlay<T>(defaults: &T, given: &T, given_defaults: &T, written: Option<&toml::Table>) -> T
where
    T: Serialize + serde::de::DeserializeOwned + Clone,
{
    let table = |v: &T| toml::Table::try_from(v).ok();
    let (Some(mut merged), Some(set), Some(generic)) =
        (table(defaults), table(given), table(given_defaults))
    else {
        return given.clone();
    };
    for (key, value) in set {
        let named = written.is_some_and(|w| w.contains_key(&key));
        if named || generic.get(&key) != Some(&value) {
            merged.insert(key, value);
        }
    }
    merged.try_into().unwrap_or_else(|_| given.clone())
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            nominal: Nominal::Clf,
            clf_gains: [0.8, 0.8],
            pid_gains: [1.0, 0.0, 0.0],
            heading_gains: [2.0, 0.0, 0.0],
            alpha: 1.2,
            safety_margin_m: 0.05,
            goal_tolerance_m: 0.1,
            unicycle_barrier: UnicycleBarrier::Lookahead,
            weighted: true,
            frontal_priority: false,
            frontal_gain: 1.2,
            head_on_band_m: 0.05,
            obstacle_velocity: true,
            no_progress_s: 15.0,
            progress_m: 0.2,
            path_guidance: true,
            carrot_m: 1.0,
            give_way_s: None,
            mover_lead_s: 0.0,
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
    /// Other robots of the fleet.
    pub fleet: FleetConfig,
    /// The local map of static obstacles (see [`localmap::MapConfig`]).
    pub map: localmap::MapConfig,
    /// Signing keys (`--keys DIR`, not in the TOML): commands go out with the planner's
    /// tag; odometry and lidar are believed only with the robot's, goals with the operator's.
    #[serde(skip)]
    pub keyring: auth::Keyring,
    /// The sections as the file wrote them (None: made in code): which settings it chose,
    /// so that a robot met later gets its own defaults for the rest
    /// ([`PlannerConfig::for_robot`]).
    #[serde(skip)]
    pub written: Option<toml::Table>,
}

/// How a robot's planner sees the other robots its process serves.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FleetConfig {
    /// Treat the other robots as moving obstacles (their odometry pose and velocity).
    pub avoid_robots: bool,
    /// This robot's odometry frame in the shared world frame: `[x_m, y_m, yaw_rad]` (the
    /// simulator's odometry starts on the world frame: zeros).
    pub world_from_odom: [f64; 3],
    /// A robot not heard from for this long is forgotten, seconds (wall clock); a robot whose
    /// odometry stamps lie further than this from a frame's has a clock of its own, and is
    /// taken at its newest odometry.
    pub peer_timeout_s: f64,
    /// Traffic rule: with another robot ahead closer than `right_hand_range_m` (gap to its
    /// footprint), turn the nominal right by up to this angle, degrees (0: off).
    pub right_hand_deg: f64,
    /// Range of the traffic rule, metres.
    pub right_hand_range_m: f64,
    /// The lidar sees the other robots too: its points within a peer's footprint grown by
    /// this many metres are that peer's body and are removed before perception, so the
    /// peer's odometry (pose and velocity) stands for it. Anything outside stays an obstacle.
    pub peer_mask_m: f64,
}

impl FleetConfig {
    /// Checks ranges; returns the offending field (as `fleet.<name>`) and what it must be.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        let nonneg = |v: f64| v.is_finite() && v >= 0.0;
        let checks: [(&'static str, bool, &str); 5] = [
            (
                "fleet.world_from_odom",
                self.world_from_odom.iter().all(|v| v.is_finite()),
                "three finite numbers",
            ),
            (
                "fleet.peer_timeout_s",
                nonneg(self.peer_timeout_s) && self.peer_timeout_s > 0.0,
                "a finite number > 0",
            ),
            (
                "fleet.right_hand_deg",
                nonneg(self.right_hand_deg) && self.right_hand_deg <= 180.0,
                "in [0, 180]",
            ),
            (
                "fleet.right_hand_range_m",
                nonneg(self.right_hand_range_m),
                "a finite number >= 0",
            ),
            (
                "fleet.peer_mask_m",
                nonneg(self.peer_mask_m),
                "a finite number >= 0",
            ),
        ];
        first_out_of_range(&checks)
    }
}

impl Default for FleetConfig {
    fn default() -> Self {
        Self {
            avoid_robots: true,
            world_from_odom: [0.0; 3],
            peer_timeout_s: 1.0,
            right_hand_deg: 90.0,
            right_hand_range_m: 3.0,
            peer_mask_m: 0.1,
        }
    }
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
        let mut config: Self = toml::from_str(&text).map_err(|e| ConfigError::Parse {
            path: name.clone(),
            message: e.to_string(),
        })?;
        config.written = toml::from_str(&text).ok();
        let config = config.read_for(config.robot.clone());
        config
            .validate()
            .map_err(|(field, message)| ConfigError::Invalid {
                path: name,
                field,
                message,
            })?;
        Ok(config)
    }

    /// This configuration for `robot`: the settings it leaves unset (not written, and as
    /// the defaults of its own robot have them) take that robot's defaults
    /// ([`ControllerConfig::for_dynamics`]); the ones it sets are kept.
    pub fn for_robot(&self, robot: RobotModel) -> Self {
        self.resolved_for(robot, &ControllerConfig::for_dynamics(self.robot.dynamics))
    }

    /// A configuration read from TOML (its unset settings the generic defaults) for
    /// `robot`, as [`PlannerConfig::for_robot`].
    pub fn read_for(&self, robot: RobotModel) -> Self {
        self.resolved_for(robot, &ControllerConfig::default())
    }

    fn resolved_for(&self, robot: RobotModel, made_from: &ControllerConfig) -> Self {
        let section = |name: &str| {
            self.written
                .as_ref()
                .and_then(|w| w.get(name))
                .and_then(toml::Value::as_table)
        };
        Self {
            controller: overlay(
                &ControllerConfig::for_dynamics(robot.dynamics),
                &self.controller,
                made_from,
                section("controller"),
            ),
            robot,
            ..self.clone()
        }
    }

    /// Checks ranges; returns the offending field.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        let pos = |v: f64| v.is_finite() && v > 0.0;
        let checks: [(&'static str, bool); 7] = [
            ("robot.radius_m", pos(self.robot.radius_m)),
            (
                "robot.max_speed_mps",
                self.robot.max_speed_mps.iter().all(|v| pos(*v)),
            ),
            ("robot.max_omega_radps", pos(self.robot.max_omega_radps)),
            ("robot.lookahead_m", pos(self.robot.lookahead_m)),
            (
                "robot.reverse_mps",
                self.robot
                    .reverse_mps
                    .is_none_or(|v| v.is_finite() && v >= 0.0),
            ),
            ("robot.wheelbase_m", pos(self.robot.wheelbase_m)),
            (
                "robot.max_steer_deg",
                pos(self.robot.max_steer_deg) && self.robot.max_steer_deg < 89.0,
            ),
        ];
        for (field, ok) in checks {
            if !ok {
                return Err((
                    field,
                    "out of range (must be a positive finite number)".into(),
                ));
            }
        }
        self.controller.validate()?;
        self.fleet.validate()?;
        self.map.validate().map_err(|e| ("map", e.to_string()))?;
        self.perception.validate()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(text: &str) -> PlannerConfig {
        let dir = tempfile::tempdir().expect("a temporary folder");
        let path = dir.path().join("planner.toml");
        std::fs::write(&path, text).expect("written");
        PlannerConfig::from_file(&path).expect("a good file")
    }

    /// Contract: what a file leaves unset comes from its robot's own defaults; what it sets,
    /// even to the generic default, stays; a robot met later gets its own defaults.
    #[test]
    fn unset_settings_come_from_the_robot_and_set_ones_stay() {
        let car = read("[robot]\ndynamics = \"bicycle\"\n");
        assert_eq!(car.controller.alpha, 0.5);
        let humanoid = read("[controller]\ncarrot_m = 1.5\n");
        assert_eq!(humanoid.controller.alpha, 1.2);
        let chosen = read("[robot]\ndynamics = \"bicycle\"\n[controller]\nalpha = 1.2\n");
        assert_eq!(chosen.controller.alpha, 1.2);
        // A discovering planner's base meets a car, then a humanoid.
        let car_model = RobotModel {
            dynamics: Dynamics::Bicycle,
            ..RobotModel::default()
        };
        let met_car = humanoid.for_robot(car_model);
        assert_eq!(
            (met_car.controller.alpha, met_car.controller.carrot_m),
            (0.5, 1.5)
        );
        let met_humanoid = met_car.for_robot(RobotModel::default());
        assert_eq!(met_humanoid.controller.alpha, 1.2);
        assert_eq!(
            chosen.for_robot(car_model_of(&chosen)).controller.alpha,
            1.2
        );
        // Set in code (no file): a value other than the defaults is a choice.
        let coded = PlannerConfig {
            controller: ControllerConfig {
                alpha: 2.0,
                ..ControllerConfig::default()
            },
            ..PlannerConfig::default()
        };
        assert_eq!(coded.for_robot(car_model_of(&car)).controller.alpha, 2.0);
    }

    fn car_model_of(c: &PlannerConfig) -> RobotModel {
        RobotModel {
            dynamics: Dynamics::Bicycle,
            ..c.robot.clone()
        }
    }
}
