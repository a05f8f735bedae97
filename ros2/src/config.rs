//! The agent's `--ros2-config FILE.toml`: which topics, in which form, and where the lidar
//! sits on the base. Every key has a default; unknown keys are refused (a typo must not
//! silently leave a topic at its default on a robot).

use crate::wire::{AttachmentForm, Format};
use serde::Deserialize;
use std::path::Path;

/// The velocity message the base listens to on `cmd_topic`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, serde::Serialize)]
pub enum CmdType {
    Twist,
    TwistStamped,
}

/// The `[ros2]` table.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Ros2Config {
    pub format: Format,
    /// ROS domain id (0-232).
    pub domain: u32,
    pub points_topic: String,
    pub odom_topic: String,
    pub cmd_topic: String,
    pub cmd_type: CmdType,
    /// `geometry_msgs/msg/PoseStamped` goals (RViz's 2D Goal Pose), in the odometry frame.
    pub goal_topic: String,
    /// The lidar in the base frame: x y z (m), roll pitch yaw (rad).
    pub lidar_mount: [f64; 6],
    /// rmw_zenoh's attachment form: `current` (0.2.4 and later) or `keyed` (0.2.0-0.2.3).
    pub attachment: AttachmentForm,
    /// The bridge's namespace (`bridge` form), e.g. "/bot1"; "" for none.
    pub bridge_namespace: String,
    /// The agent's node in the ROS graph (`rmw_zenoh` form).
    pub node_name: String,
    pub namespace: String,
    /// The agent's control ticks per second: odometry is sampled and a command sent at
    /// this rate.
    pub control_rate_hz: f64,
    /// Commands per second on `cmd_topic` (at most the control rate); None: every tick.
    pub cmd_rate_hz: Option<f64>,
    /// `header.frame_id` of TwistStamped commands.
    pub cmd_frame_id: String,
    /// Goals from `goal_topic` count as reached within this distance, m.
    pub goal_tolerance_m: f64,
    /// Goal frames other than the odometry's whose coordinates are taken as odometry
    /// coordinates (the agent has no TF): right for a robot without localization, whose
    /// `map` is its `odom`. A goal in any other frame is refused; `[]` accepts only goals in
    /// the odometry frame.
    pub goal_frames_as_odom: Vec<String>,
    /// The robot stops (a zero command, no control ticks) when its newest odometry is older
    /// than this, s: a pose that no longer moves would let the guard drive blind.
    pub odom_timeout_s: f64,
    /// The same for clouds, once one has come, s.
    pub cloud_timeout_s: f64,
    /// Largest cloud sample accepted, bytes.
    pub max_cloud_bytes: usize,
    /// Most points kept from one cloud (a larger cloud is refused and counted).
    pub max_points: usize,
}

impl Default for Ros2Config {
    fn default() -> Self {
        Self {
            format: Format::RmwZenoh,
            domain: 0,
            points_topic: "/points".into(),
            odom_topic: "/odom".into(),
            cmd_topic: "/cmd_vel".into(),
            cmd_type: CmdType::Twist,
            goal_topic: "/goal_pose".into(),
            lidar_mount: [0.0, 0.0, 1.2, 0.0, 0.0, 0.0],
            attachment: AttachmentForm::Current,
            bridge_namespace: String::new(),
            node_name: "cbf_agent".into(),
            namespace: "/".into(),
            control_rate_hz: 50.0,
            cmd_rate_hz: None,
            cmd_frame_id: "base_link".into(),
            goal_tolerance_m: 0.2,
            goal_frames_as_odom: vec!["map".into()],
            odom_timeout_s: 0.5,
            cloud_timeout_s: 1.0,
            max_cloud_bytes: 16 << 20,
            max_points: 300_000,
        }
    }
}

/// Why a ROS 2 configuration was refused.
#[derive(Debug, thiserror::Error)]
pub enum Ros2ConfigError {
    #[error("reading {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: String, message: String },
    #[error("{path}: ros2.{field} = {value}: {why}")]
    Invalid {
        path: String,
        field: &'static str,
        value: String,
        why: &'static str,
    },
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    #[serde(default)]
    ros2: Ros2Config,
}

impl Ros2Config {
    /// Reads and checks `path`.
    pub fn from_file(path: &Path) -> Result<Self, Ros2ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| Ros2ConfigError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml(&text, &path.display().to_string())
    }

    /// Parses and checks `text`; `path` names it in errors.
    pub fn from_toml(text: &str, path: &str) -> Result<Self, Ros2ConfigError> {
        let file: File = toml::from_str(text).map_err(|e| Ros2ConfigError::Parse {
            path: path.into(),
            message: e.to_string(),
        })?;
        file.ros2.checked(path)
    }

    fn checked(self, path: &str) -> Result<Self, Ros2ConfigError> {
        let invalid = |field, value: String, why| {
            Err(Ros2ConfigError::Invalid {
                path: path.into(),
                field,
                value,
                why,
            })
        };
        if self.domain > 232 {
            return invalid(
                "domain",
                self.domain.to_string(),
                "ROS domain ids are 0-232",
            );
        }
        for (field, topic) in [
            ("points_topic", &self.points_topic),
            ("odom_topic", &self.odom_topic),
            ("cmd_topic", &self.cmd_topic),
            ("goal_topic", &self.goal_topic),
        ] {
            let name = crate::wire::strip_slashes(topic);
            if name.is_empty() || name.contains(['*', '$', '#', '?', ' ']) || name.contains("//") {
                return invalid(field, format!("{topic:?}"), "not a ROS topic name");
            }
        }
        if self.lidar_mount.iter().any(|v| !v.is_finite()) {
            return invalid(
                "lidar_mount",
                format!("{:?}", self.lidar_mount),
                "must be finite",
            );
        }
        if !(self.control_rate_hz.is_finite() && (1.0..=1000.0).contains(&self.control_rate_hz)) {
            return invalid(
                "control_rate_hz",
                self.control_rate_hz.to_string(),
                "must be 1-1000",
            );
        }
        if let Some(r) = self.cmd_rate_hz {
            if !(r.is_finite() && r >= 1.0 && r <= self.control_rate_hz) {
                return invalid(
                    "cmd_rate_hz",
                    r.to_string(),
                    "must be between 1 and control_rate_hz",
                );
            }
        }
        if !(self.goal_tolerance_m.is_finite() && self.goal_tolerance_m > 0.0) {
            return invalid(
                "goal_tolerance_m",
                self.goal_tolerance_m.to_string(),
                "must be > 0",
            );
        }
        for (field, v) in [
            ("odom_timeout_s", self.odom_timeout_s),
            ("cloud_timeout_s", self.cloud_timeout_s),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= 60.0) {
                return invalid(field, v.to_string(), "must be > 0 and at most 60 s");
            }
        }
        if self.max_points == 0 || self.max_cloud_bytes < 64 {
            return invalid(
                "max_points",
                self.max_points.to_string(),
                "clouds must be allowed",
            );
        }
        if self.node_name.is_empty() || self.node_name.contains('/') {
            return invalid(
                "node_name",
                format!("{:?}", self.node_name),
                "a node name has no '/'",
            );
        }
        Ok(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_issue_example_parses() {
        let text = r#"
[ros2]
format = "rmw_zenoh"        # or "bridge"
domain = 0
points_topic = "/points"
odom_topic = "/odom"
cmd_topic = "/cmd_vel"
cmd_type = "Twist"          # or "TwistStamped"
goal_topic = "/goal_pose"
lidar_mount = [0.0, 0.0, 1.2, 0.0, 0.0, 0.0]
"#;
        let c = Ros2Config::from_toml(text, "r.toml").unwrap();
        assert_eq!(c, Ros2Config::default());
        let c = Ros2Config::from_toml(
            "[ros2]\nformat = \"bridge\"\ncmd_type = \"TwistStamped\"\nattachment = \"keyed\"\n",
            "r.toml",
        )
        .unwrap();
        assert_eq!(c.format, Format::Bridge);
        assert_eq!(c.cmd_type, CmdType::TwistStamped);
        assert_eq!(c.attachment, AttachmentForm::Keyed);
    }

    #[test]
    fn bad_values_are_refused_with_the_field_named() {
        for (text, field) in [
            ("[ros2]\ndomain = 300", "domain"),
            ("[ros2]\npoints_topic = \"/\"", "points_topic"),
            ("[ros2]\ncmd_topic = \"/a/*\"", "cmd_topic"),
            (
                "[ros2]\nlidar_mount = [0.0, 0.0, nan, 0.0, 0.0, 0.0]",
                "lidar_mount",
            ),
            ("[ros2]\ncontrol_rate_hz = 1e9", "control_rate_hz"),
            ("[ros2]\ncmd_rate_hz = 80.0", "cmd_rate_hz"),
            ("[ros2]\ngoal_tolerance_m = 0.0", "goal_tolerance_m"),
            ("[ros2]\nnode_name = \"a/b\"", "node_name"),
            ("[ros2]\nodom_timeout_s = 0.0", "odom_timeout_s"),
            ("[ros2]\ncloud_timeout_s = inf", "cloud_timeout_s"),
        ] {
            let e = Ros2Config::from_toml(text, "r.toml")
                .unwrap_err()
                .to_string();
            assert!(e.contains(&format!("ros2.{field}")), "{text}: {e}");
        }
        for text in [
            "[ros2]\npoint_topic = \"/p\"",
            "[ros2]\nformat = \"dds\"",
            "[ros]\n",
        ] {
            let e = Ros2Config::from_toml(text, "r.toml")
                .unwrap_err()
                .to_string();
            assert!(e.starts_with("r.toml:"), "{text}: {e}");
        }
    }
}

#[cfg(test)]
mod shipped {
    use super::*;

    /// The configurations in `config/ros2/` parse, and say what their names promise.
    #[test]
    fn the_shipped_files_parse() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/ros2");
        let rmw = Ros2Config::from_file(&dir.join("rmw_zenoh.toml")).unwrap();
        assert_eq!(rmw, Ros2Config::default());
        let bridge = Ros2Config::from_file(&dir.join("bridge.toml")).unwrap();
        assert_eq!(bridge.format, Format::Bridge);
    }
}
