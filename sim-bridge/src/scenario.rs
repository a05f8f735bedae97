//! Scenario files (TOML): the world, the robots, the run and what it must achieve.
//! The format is documented in `scenarios/README.md`; errors name the file, line and field.

pub use crate::expect::Expect;
use crate::fields::*;
use offboard::{ControllerConfig, PerceptionConfig};
use serde::Deserialize;
use std::path::Path;

/// Longest run the simulator takes, simulated seconds (an hour: 180,000 ticks at 50 Hz).
pub const MAX_DURATION_S: f64 = 3600.0;
/// Highest control rate, Hz.
pub const MAX_CONTROL_RATE_HZ: f64 = 1000.0;
/// Highest lidar rate, Hz.
pub const MAX_LIDAR_RATE_HZ: f64 = 100.0;

/// A whole scenario.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Name shown in summaries.
    pub name: String,
    /// One sentence on what it reproduces.
    #[serde(default)]
    pub description: String,
    /// Longest simulated time, seconds.
    #[serde(deserialize_with = "positive")]
    pub duration_s: f64,
    /// Control rate, Hz.
    #[serde(default = "default_control_rate", deserialize_with = "positive")]
    pub control_rate_hz: f64,
    /// Lidar rate, Hz (at most the control rate).
    #[serde(default = "default_lidar_rate", deserialize_with = "positive")]
    pub lidar_rate_hz: f64,
    /// Seed of every random draw (sensor noise).
    #[serde(default)]
    pub seed: u64,
    /// End the run once every robot has reached its goal.
    #[serde(default = "yes")]
    pub stop_when_all_reached: bool,
    /// The world.
    #[serde(default)]
    pub world: World,
    /// The robots.
    pub robots: Vec<RobotSpec>,
    /// Planner settings for every robot (robot limits come from the robot entries).
    #[serde(default)]
    pub planner: PlannerOverrides,
    /// Discovering planner processes (`[[planners]]`), listed in start order. Without any,
    /// one planner process runs a loop per robot of the file (or, when robots join or leave,
    /// one discovering planner serves them all).
    #[serde(default)]
    pub planners: Vec<PlannerSpec>,
    /// The link between each robot and its planner: budget, fallback, scripted faults.
    #[serde(default)]
    pub link: LinkSpec,
    /// What must hold.
    #[serde(default)]
    pub expect: Expect,
}

/// A discovering planner process (`[[planners]]`): it serves the robots whose id matches
/// `robots` as they appear, claiming each; one listed later stands by for robots an
/// earlier one serves and takes them over when it dies.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlannerSpec {
    /// Name in logs and failures.
    pub id: String,
    /// Robot ids served: one Zenoh key chunk (`*` for all, `r$*` for ids starting with r).
    #[serde(default = "all_robots")]
    pub robots: String,
    /// The process dies at this simulated time, seconds (its sessions close).
    #[serde(default, deserialize_with = "non_negative_opt")]
    pub crash_s: Option<f64>,
}

fn all_robots() -> String {
    "*".into()
}

/// The guard's nominal in FALLBACK.
pub use onboard::guard::GuardNominal;

/// `[link]`: the latency budget, the fallback, and scripted faults (`[[link.faults]]`).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkSpec {
    /// A command older than this (robot clock) hands the robot to its guard, ms.
    #[serde(default = "default_budget", deserialize_with = "positive")]
    pub budget_ms: f64,
    /// Fresh commands for this long before NOMINAL returns, ms.
    #[serde(default = "default_recovery", deserialize_with = "non_negative")]
    pub recovery_ms: f64,
    /// What the guard drives toward in FALLBACK: `stop`, `decay_last` or `goal`.
    #[serde(default = "default_fallback")]
    pub fallback: GuardNominal,
    /// The guard also vets NOMINAL commands against the newest local scan.
    #[serde(default = "yes")]
    pub vet_nominal: bool,
    /// Passive safety of the guard in charge: what appears in space seen free is taken to
    /// come at the robot this fast, m/s (0: everything static).
    #[serde(default = "default_mover_speed", deserialize_with = "non_negative")]
    pub guard_mover_speed_mps: f64,
    /// Scripted faults, each `{ kind, start_s, duration_s, direction, ... }`.
    #[serde(default)]
    pub faults: Vec<onboard::link::LinkFault>,
}

impl Default for LinkSpec {
    fn default() -> Self {
        Self {
            budget_ms: default_budget(),
            recovery_ms: default_recovery(),
            fallback: default_fallback(),
            vet_nominal: true,
            guard_mover_speed_mps: default_mover_speed(),
            faults: Vec::new(),
        }
    }
}

fn default_mover_speed() -> f64 {
    1.5
}
fn default_budget() -> f64 {
    250.0
}
fn default_recovery() -> f64 {
    500.0
}
fn default_fallback() -> GuardNominal {
    GuardNominal::Goal
}

fn default_control_rate() -> f64 {
    50.0
}
fn default_lidar_rate() -> f64 {
    20.0
}
fn yes() -> bool {
    true
}

/// Planner sections a scenario may set.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlannerOverrides {
    /// Controller settings.
    #[serde(default)]
    pub controller: ControllerConfig,
    /// Perception settings.
    #[serde(default)]
    pub perception: PerceptionConfig,
    /// How each robot's planner treats the other robots.
    #[serde(default)]
    pub fleet: offboard::FleetConfig,
    /// The local map (the planner's and the onboard guard's).
    #[serde(default)]
    pub map: localmap::MapConfig,
    /// The `[planner]` table as the file wrote it: which settings it chose; the rest come
    /// from each robot's own description (its dynamics, its lidar).
    #[serde(skip)]
    pub written: Option<toml::Table>,
}

/// Static obstacles.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct World {
    /// Obstacles.
    #[serde(default)]
    pub obstacles: Vec<ObstacleSpec>,
    /// The robots' bodies show in each other's lidar scans (as they would: they are solid);
    /// false hides them, leaving only the planner's shared odometry to keep them apart.
    #[serde(default = "yes")]
    pub robots_visible: bool,
}

impl Default for World {
    fn default() -> Self {
        Self {
            obstacles: Vec::new(),
            robots_visible: true,
        }
    }
}

/// Obstacles of the world (the world's own types, named here as the format's).
pub use crate::world::{ObstacleSpec, ShapeKind};

/// Robot dynamics the simulator integrates.
pub use offboard::Dynamics as DynamicsKind;

/// Lidar presets.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LidarPreset {
    /// Head lidar 1.2 m up, 16 layers from -31 to -1 deg, 3 deg azimuth steps, 12 m range.
    Humanoid,
    /// Car lidar 0.2 m up, 3 layers at -2, 0, 2 deg, 1 deg steps, 8 m range.
    Car,
}

/// One robot.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSpec {
    /// Robot id ([A-Za-z0-9_-]).
    #[serde(deserialize_with = "robot_id")]
    pub id: protocol::RobotId,
    /// Dynamics.
    pub dynamics: DynamicsKind,
    /// Start position, world frame, metres.
    #[serde(deserialize_with = "finite_pair")]
    pub start: [f64; 2],
    /// Start heading, degrees.
    #[serde(default, deserialize_with = "finite")]
    pub start_yaw_deg: f64,
    /// Goal position, world frame, metres.
    #[serde(deserialize_with = "finite_pair")]
    pub goal: [f64; 2],
    /// Goal reached within this distance, metres.
    #[serde(default = "default_goal_tolerance", deserialize_with = "positive")]
    pub goal_tolerance_m: f64,
    /// Footprint radius, metres.
    #[serde(default = "default_radius", deserialize_with = "positive")]
    pub radius_m: f64,
    /// Per-axis speed limit (base vx, vy), m/s.
    #[serde(default = "default_speed", deserialize_with = "positive_pair")]
    pub max_speed_mps: [f64; 2],
    /// Lidar preset.
    #[serde(default = "default_lidar")]
    pub lidar: LidarPreset,
    /// Yaw-rate limit, rad/s (unicycle, bicycle).
    #[serde(default = "default_omega", deserialize_with = "positive")]
    pub max_omega_radps: f64,
    /// Wheelbase, metres (bicycle).
    #[serde(default = "default_wheelbase", deserialize_with = "positive")]
    pub wheelbase_m: f64,
    /// Steering limit, degrees (bicycle).
    #[serde(default = "default_steer", deserialize_with = "positive")]
    pub max_steer_deg: f64,
    /// The planner's look-ahead distance, metres (unicycle, bicycle).
    #[serde(default = "default_lookahead", deserialize_with = "positive")]
    pub lookahead_m: f64,
    /// Backward speed limit, m/s (unicycle, bicycle; at most the forward one). Absent: a
    /// unicycle backs up as fast as it drives, a car (bicycle) does not back up.
    #[serde(default, deserialize_with = "non_negative_opt")]
    pub reverse_mps: Option<f64>,
    /// Lidar range noise (standard deviation), metres; the preset's 0.01 m if absent.
    #[serde(default, deserialize_with = "positive_opt")]
    pub lidar_range_noise_m: Option<f64>,
    /// Odometry drift: the fraction by which odometry over-reports distance and turning
    /// (0.01: 1% too much). The odometry frame starts on the world frame.
    #[serde(default, deserialize_with = "finite")]
    pub odom_scale_error: f64,
    /// Odometry drift: heading bias, degrees per second (a gyro's bias: also at rest).
    #[serde(default, deserialize_with = "finite")]
    pub odom_yaw_drift_degps: f64,
    /// The robot joins (its agent starts, its body appears at `start`) at this simulated
    /// time, seconds; `time_to_goal_s` and `reach_goal_within_s` count from here.
    #[serde(default, deserialize_with = "non_negative")]
    pub join_s: f64,
    /// The robot leaves (its agent stops, its body is taken out of the world) at this
    /// simulated time, seconds; a robot that leaves short of its goal is not held to it.
    #[serde(default, deserialize_with = "positive_opt")]
    pub leave_s: Option<f64>,
    /// Height of the robot's body as other robots' lidars see it, metres (the lidar
    /// preset's: 1.5 for a humanoid, 0.3 for a car).
    #[serde(default, deserialize_with = "positive_opt")]
    pub body_height_m: Option<f64>,
}

impl RobotSpec {
    /// Whether the robot is not there for the whole run.
    pub fn joins_or_leaves(&self) -> bool {
        self.join_s > 0.0 || self.leave_s.is_some()
    }

    /// Body height, metres.
    pub fn body_height(&self) -> f64 {
        self.body_height_m.unwrap_or(match self.lidar {
            LidarPreset::Humanoid => 1.5,
            LidarPreset::Car => 0.3,
        })
    }
}

fn default_omega() -> f64 {
    1.0
}
fn default_wheelbase() -> f64 {
    0.33
}
fn default_steer() -> f64 {
    23.0
}
fn default_lookahead() -> f64 {
    0.15
}

fn default_goal_tolerance() -> f64 {
    0.1
}
fn default_radius() -> f64 {
    0.25
}
fn default_speed() -> [f64; 2] {
    [0.5, 0.5]
}
fn default_lidar() -> LidarPreset {
    LidarPreset::Humanoid
}

/// A scenario file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// Unreadable.
    #[error("{path}: {source}")]
    Read {
        /// File.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// Malformed: names the file, line, column and field.
    #[error("{path}:{line}:{column}: field `{field}`: {message}")]
    Malformed {
        /// File.
        path: String,
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// Field (key) at that place, or the table when the key is missing.
        field: String,
        /// What is wrong.
        message: String,
    },
}

/// Line and column (1-based) of a byte offset.
fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let column = before
        .rfind('\n')
        .map_or(before.len(), |nl| before.len() - nl - 1)
        + 1;
    (line, column)
}

/// The key written on a line (`key = value`), or the table header (`[[robots]]`).
fn key_on_line(line: &str) -> String {
    let t = line.trim();
    if t.starts_with('[') {
        return t.trim_matches(|c| c == '[' || c == ']').to_owned();
    }
    t.split('=')
        .next()
        .unwrap_or("")
        .trim()
        .trim_matches('"')
        .to_owned()
}

fn malformed(
    path: &str,
    text: &str,
    offset: usize,
    field: Option<String>,
    message: String,
) -> ScenarioError {
    let (line, column) = line_col(text, offset);
    let field = field.unwrap_or_else(|| key_on_line(text.lines().nth(line - 1).unwrap_or("")));
    ScenarioError::Malformed {
        path: path.to_owned(),
        line,
        column,
        field,
        message,
    }
}

impl Scenario {
    /// Reads and checks a scenario file.
    pub fn from_file(path: &Path) -> Result<Self, ScenarioError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
            path: name.clone(),
            source,
        })?;
        Self::from_toml(&name, &text)
    }

    /// Parses and checks scenario text; `path` is used in errors.
    pub fn from_toml(path: &str, text: &str) -> Result<Self, ScenarioError> {
        let mut scenario: Scenario = toml::from_str(text).map_err(|e| {
            let offset = e.span().map_or(0, |s| s.start);
            let message = e.message().trim().to_owned();
            // "missing field `x`" and "unknown field `x`" name the field themselves.
            let named = message
                .split('`')
                .nth(1)
                .filter(|_| message.contains("field `"))
                .map(str::to_owned);
            malformed(path, text, offset, named, message)
        })?;
        scenario.check(path, text)?;
        scenario.planner.written = toml::from_str::<toml::Table>(text)
            .ok()
            .and_then(|t| t.get("planner").and_then(toml::Value::as_table).cloned());
        // Without faults of its own a scenario is the planner's to drive.
        if scenario.expect.min_planner_share.is_none() && scenario.link.faults.is_empty() {
            scenario.expect.min_planner_share = Some(crate::expect::DEFAULT_PLANNER_SHARE);
        }
        Ok(scenario)
    }

    /// The first robot whose footprint starts overlapping an obstacle or another robot
    /// starting at the same time: its index and what it overlaps.
    pub fn start_overlap(&self) -> Option<(usize, String)> {
        let robots: Vec<(&str, [f64; 2], f64, f64)> = self
            .robots
            .iter()
            .map(|r| (r.id.as_str(), r.start, r.radius_m, r.join_s))
            .collect();
        crate::world::start_overlap(&self.world.obstacles, &robots)
    }

    /// Cross-field checks, located at the first line that mentions the offending table.
    fn check(&self, path: &str, text: &str) -> Result<(), ScenarioError> {
        let at =
            |needle: &str, nth: usize| text.match_indices(needle).nth(nth).map_or(0, |(i, _)| i);
        if self.robots.is_empty() {
            return Err(malformed(
                path,
                text,
                0,
                Some("robots".into()),
                "at least one [[robots]] entry is needed".into(),
            ));
        }
        let bounds = [
            ("duration_s", self.duration_s, MAX_DURATION_S, "s"),
            (
                "control_rate_hz",
                self.control_rate_hz,
                MAX_CONTROL_RATE_HZ,
                "Hz",
            ),
            ("lidar_rate_hz", self.lidar_rate_hz, MAX_LIDAR_RATE_HZ, "Hz"),
        ];
        for (field, value, max, unit) in bounds {
            if value > max {
                return Err(malformed(
                    path,
                    text,
                    at(field, 0),
                    Some(field.into()),
                    format!(
                        "{value} {unit} is more than the simulator runs ({max} {unit} at most)"
                    ),
                ));
            }
        }
        if 1.0 / self.control_rate_hz > self.duration_s {
            return Err(malformed(
                path,
                text,
                at("duration_s", 0),
                Some("duration_s".into()),
                format!(
                    "the run ({} s) is shorter than one control period ({} s)",
                    self.duration_s,
                    1.0 / self.control_rate_hz
                ),
            ));
        }
        let planner_checks = [
            self.planner.controller.validate(),
            self.planner.perception.validate(),
            self.planner.fleet.validate(),
        ];
        if let Some((field, message)) = planner_checks.into_iter().find_map(Result::err) {
            let section = field.split('.').next().unwrap_or(field);
            return Err(malformed(
                path,
                text,
                at(&format!("[planner.{section}]"), 0),
                Some(format!("planner.{field}")),
                message,
            ));
        }
        if self.lidar_rate_hz > self.control_rate_hz {
            return Err(malformed(
                path,
                text,
                at("lidar_rate_hz", 0),
                Some("lidar_rate_hz".into()),
                "must not exceed control_rate_hz".into(),
            ));
        }
        if let Err(e) = self.planner.map.validate() {
            return Err(malformed(
                path,
                text,
                at("[planner.map]", 0),
                Some(format!("planner.map.{}", e.field)),
                e.to_string(),
            ));
        }
        for (i, o) in self.world.obstacles.iter().enumerate() {
            let (field, ok) = match o.shape {
                ShapeKind::Circle => ("radius", o.radius.is_some()),
                ShapeKind::Box => ("size", o.size.is_some()),
            };
            if !ok {
                return Err(malformed(
                    path,
                    text,
                    at("[[world.obstacles]]", i),
                    Some(format!("world.obstacles[{i}].{field}")),
                    format!("a {:?} obstacle needs `{field}`", o.shape).to_lowercase(),
                ));
            }
        }
        for (i, f) in self.link.faults.iter().enumerate() {
            if let Err(message) = f.validate() {
                return Err(malformed(
                    path,
                    text,
                    at("[[link.faults]]", i),
                    Some(format!("link.faults[{i}]")),
                    message,
                ));
            }
        }
        for (i, r) in self.robots.iter().enumerate() {
            if self.robots[..i].iter().any(|other| other.id == r.id) {
                return Err(malformed(
                    path,
                    text,
                    at("[[robots]]", i),
                    Some(format!("robots[{i}].id")),
                    format!("duplicate robot id {}", r.id),
                ));
            }
            if r.join_s >= self.duration_s {
                return Err(malformed(
                    path,
                    text,
                    at("[[robots]]", i),
                    Some(format!("robots[{i}].join_s")),
                    format!(
                        "the robot would join at {} s, after the run ends ({} s)",
                        r.join_s, self.duration_s
                    ),
                ));
            }
            if r.leave_s.is_some_and(|l| l <= r.join_s) {
                return Err(malformed(
                    path,
                    text,
                    at("[[robots]]", i),
                    Some(format!("robots[{i}].leave_s")),
                    "must be later than join_s".into(),
                ));
            }
        }
        if let Some((i, message)) = self.start_overlap() {
            return Err(malformed(
                path,
                text,
                at("[[robots]]", i),
                Some(format!("robots[{i}].start")),
                message,
            ));
        }
        for (i, p) in self.planners.iter().enumerate() {
            let chunk_ok = !p.robots.is_empty()
                && !p.robots.contains(['/', '?', '#'])
                && zenoh::key_expr::KeyExpr::try_from(format!("x/{}", p.robots)).is_ok();
            let problem = if self.planners[..i].iter().any(|o| o.id == p.id) {
                Some(("id", format!("duplicate planner id {}", p.id)))
            } else if protocol::RobotId::new(&p.id).is_err() {
                Some(("id", "use letters, digits, '_' and '-'".to_owned()))
            } else if !chunk_ok {
                Some((
                    "robots",
                    format!(
                        "`{}` is not one Zenoh key chunk (`*`, `r$*`, `g1`)",
                        p.robots
                    ),
                ))
            } else {
                None
            };
            if let Some((field, message)) = problem {
                return Err(malformed(
                    path,
                    text,
                    at("[[planners]]", i),
                    Some(format!("planners[{i}].{field}")),
                    message,
                ));
            }
        }
        let crash_fault = self
            .link
            .faults
            .iter()
            .position(|f| f.kind == onboard::link::FaultKind::PlannerCrash);
        if let (Some(i), false) = (crash_fault, self.planners.is_empty()) {
            return Err(malformed(
                path,
                text,
                at("[[link.faults]]", i),
                Some(format!("link.faults[{i}]")),
                "with [[planners]], a planner dies by its `crash_s`".into(),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
name = "t"
duration_s = 10.0

[[world.obstacles]]
shape = "circle"
centre = [1.0, 0.0]
radius = 0.3

[[robots]]
id = "g1"
dynamics = "single_integrator"
start = [0.0, 0.0]
goal = [2.0, 0.0]

[expect]
reach_goal_within_s = 8.0
"#;

    #[test]
    fn parses_a_good_file_with_defaults() {
        let s = Scenario::from_toml("good.toml", GOOD).unwrap();
        assert_eq!(s.robots[0].radius_m, 0.25);
        assert_eq!(s.control_rate_hz, 50.0);
        assert_eq!(s.expect.reach_goal_within_s, Some(8.0));
    }

    fn error_of(text: &str) -> String {
        Scenario::from_toml("bad.toml", text)
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn errors_name_file_line_and_field() {
        let e = error_of(&GOOD.replace("radius = 0.3", "radius = -0.3"));
        assert!(e.starts_with("bad.toml:8:"), "{e}");
        assert!(e.contains("field `radius`") && e.contains("> 0"), "{e}");

        let e = error_of(&GOOD.replace("radius = 0.3", "radiuss = 0.3"));
        assert!(
            e.starts_with("bad.toml:8:") && e.contains("`radiuss`"),
            "{e}"
        );

        let e = error_of(&GOOD.replace("goal = [2.0, 0.0]", "goal = [2.0]"));
        assert!(
            e.starts_with("bad.toml:14:") && e.contains("field `goal`"),
            "{e}"
        );

        let e = error_of(&GOOD.replace("\"single_integrator\"", "\"hovercraft\""));
        assert!(e.contains(":12:") && e.contains("field `dynamics`"), "{e}");

        let e = error_of(&GOOD.replace("goal = [2.0, 0.0]\n", ""));
        assert!(e.contains("field `goal`") && e.contains("missing"), "{e}");

        let e = error_of(&GOOD.replace("id = \"g1\"", "id = \"g/1\""));
        assert!(e.contains(":11:") && e.contains("field `id`"), "{e}");

        let e = error_of("name = \"x\"\nduration_s = 3\n[[robots]\n");
        assert!(e.starts_with("bad.toml:3:"), "{e}");
    }

    #[test]
    fn cross_field_errors_are_located() {
        let e = error_of(&GOOD.replace("radius = 0.3", ""));
        assert!(
            e.contains("world.obstacles[0].radius") && e.starts_with("bad.toml:5:"),
            "{e}"
        );
    }

    #[test]
    fn fleet_membership_fields_are_checked() {
        let joins = GOOD.replace(
            "goal = [2.0, 0.0]",
            "goal = [2.0, 0.0]\njoin_s = 3.0\nleave_s = 6.0",
        );
        let s = Scenario::from_toml("j.toml", &joins).unwrap();
        assert!(s.robots[0].joins_or_leaves());
        assert_eq!(s.robots[0].leave_s, Some(6.0));

        let e = error_of(&GOOD.replace("goal = [2.0, 0.0]", "goal = [2.0, 0.0]\njoin_s = 12.0"));
        assert!(
            e.contains("robots[0].join_s") && e.contains("after the run ends"),
            "{e}"
        );
        let e = error_of(&joins.replace("leave_s = 6.0", "leave_s = 2.0"));
        assert!(e.contains("robots[0].leave_s"), "{e}");

        let planners = format!("{GOOD}\n[[planners]]\nid = \"a\"\n\n[[planners]]\nid = \"a\"\n");
        let e = error_of(&planners);
        assert!(
            e.contains("planners[1].id") && e.contains("duplicate"),
            "{e}"
        );
        let e = error_of(&format!(
            "{GOOD}\n[[planners]]\nid = \"a\"\nrobots = \"r/x\"\n"
        ));
        assert!(e.contains("planners[0].robots"), "{e}");
        let e = error_of(&format!(
            "{GOOD}\n[[planners]]\nid = \"a\"\n\n[[link.faults]]\nkind = \"planner_crash\"\nstart_s = 1.0\nduration_s = 1.0\n"
        ));
        assert!(e.contains("link.faults[0]") && e.contains("crash_s"), "{e}");
    }
}
