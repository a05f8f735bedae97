//! Key expressions: every topic of a robot lives under `<prefix>/<robot_id>/<topic>`.
//! Robot ids are validated so that no id can widen a key into a wildcard.

use std::fmt;

/// A validated robot identifier: 1-64 characters of `[A-Za-z0-9_-]`.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct RobotId(String);

/// Why a string is not a robot id.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RobotIdError {
    /// Empty string.
    #[error("robot id is empty")]
    Empty,
    /// Longer than 64 characters.
    #[error("robot id is longer than 64 characters")]
    TooLong,
    /// A character outside `[A-Za-z0-9_-]` (slashes and wildcards would change the key).
    #[error("robot id {0:?} has a character outside [A-Za-z0-9_-]")]
    BadCharacter(String),
}

impl RobotId {
    /// Checks and wraps an id.
    pub fn new(id: &str) -> Result<Self, RobotIdError> {
        if id.is_empty() {
            return Err(RobotIdError::Empty);
        }
        if id.len() > 64 {
            return Err(RobotIdError::TooLong);
        }
        if !id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
        {
            return Err(RobotIdError::BadCharacter(id.to_owned()));
        }
        Ok(Self(id.to_owned()))
    }

    /// The id as text.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for RobotId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::str::FromStr for RobotId {
    type Err = RobotIdError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::new(s)
    }
}

/// The topics of one robot.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Topic {
    /// Lidar frames, agent -> planner.
    Lidar,
    /// Odometry, agent -> planner.
    Odom,
    /// Velocity commands, planner -> agent.
    Cmd,
    /// Robot status, agent -> anyone.
    Status,
    /// Goal, operator (or scenario runner) -> planner and agent.
    Goal,
    /// Perceived obstacles, planner -> viewers.
    Obstacles,
    /// Simulated hardware state, simulator -> agent (the robot I/O link of a simulated robot).
    HwState,
    /// Simulated hardware actuation, agent -> simulator.
    HwActuation,
    /// Liveliness token of the robot's agent.
    AliveAgent,
    /// Liveliness token of the robot's planner.
    AlivePlanner,
    /// Queryable answering the agent's counters and latency figures.
    AgentStats,
    /// Queryable answering the planner's timing figures.
    PlannerStats,
    /// Queryable answering the robot's description (agent).
    Description,
}

impl Topic {
    /// Every topic.
    pub const ALL: [Topic; 13] = [
        Topic::Lidar,
        Topic::Odom,
        Topic::Cmd,
        Topic::Status,
        Topic::Goal,
        Topic::Obstacles,
        Topic::HwState,
        Topic::HwActuation,
        Topic::AliveAgent,
        Topic::AlivePlanner,
        Topic::AgentStats,
        Topic::PlannerStats,
        Topic::Description,
    ];

    /// The topic's path below `<prefix>/<robot_id>/`.
    pub fn suffix(self) -> &'static str {
        match self {
            Topic::Lidar => "lidar",
            Topic::Odom => "odom",
            Topic::Cmd => "cmd",
            Topic::Status => "status",
            Topic::Goal => "goal",
            Topic::Obstacles => "obstacles",
            Topic::HwState => "hw/state",
            Topic::HwActuation => "hw/actuate",
            Topic::AliveAgent => "alive/agent",
            Topic::AlivePlanner => "alive/planner",
            Topic::AgentStats => "stats/agent",
            Topic::PlannerStats => "stats/planner",
            Topic::Description => "description",
        }
    }
}

/// Builds key expressions `<prefix>/<robot_id>/<topic>`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct KeyScheme {
    prefix: String,
}

impl Default for KeyScheme {
    fn default() -> Self {
        Self {
            prefix: "cbf".to_owned(),
        }
    }
}

impl KeyScheme {
    /// A scheme under `prefix` (one or more `/`-separated chunks without wildcards).
    pub fn new(prefix: &str) -> Result<Self, RobotIdError> {
        let trimmed = prefix.trim_matches('/');
        if trimmed.is_empty() {
            return Err(RobotIdError::Empty);
        }
        for chunk in trimmed.split('/') {
            RobotId::new(chunk)?;
        }
        Ok(Self {
            prefix: trimmed.to_owned(),
        })
    }

    /// The prefix without slashes at its ends.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The key of `topic` for `robot`.
    pub fn key(&self, robot: &RobotId, topic: Topic) -> String {
        format!("{}/{}/{}", self.prefix, robot, topic.suffix())
    }

    /// The robot and topic of a key of this scheme; `None` for any other key.
    pub fn parse(&self, key: &str) -> Option<(RobotId, Topic)> {
        let rest = key.strip_prefix(self.prefix.as_str())?.strip_prefix('/')?;
        let (robot, suffix) = rest.split_once('/')?;
        let topic = Topic::ALL.into_iter().find(|t| t.suffix() == suffix)?;
        Some((RobotId::new(robot).ok()?, topic))
    }

    /// Every key of the scheme (`<prefix>/**`).
    pub fn key_everything(&self) -> String {
        format!("{}/**", self.prefix)
    }

    /// The key of `topic` for every robot (`<prefix>/*/<topic>`).
    pub fn key_all_robots(&self, topic: Topic) -> String {
        format!("{}/*/{}", self.prefix, topic.suffix())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_follow_the_scheme() {
        let scheme = KeyScheme::new("/fleet/a/").unwrap();
        let id = RobotId::new("g1-01").unwrap();
        assert_eq!(scheme.key(&id, Topic::Cmd), "fleet/a/g1-01/cmd");
        assert_eq!(scheme.key(&id, Topic::HwState), "fleet/a/g1-01/hw/state");
        assert_eq!(scheme.key_all_robots(Topic::Lidar), "fleet/a/*/lidar");
        for topic in Topic::ALL {
            assert_eq!(
                scheme.parse(&scheme.key(&id, topic)),
                Some((id.clone(), topic))
            );
        }
        assert_eq!(scheme.parse("fleet/b/g1-01/cmd"), None);
        assert_eq!(scheme.parse("fleet/a/g1-01/nothing"), None);
        assert_eq!(scheme.parse("fleet/a/*/cmd"), None);
    }

    #[test]
    fn ids_cannot_smuggle_wildcards_or_slashes() {
        assert_eq!(RobotId::new(""), Err(RobotIdError::Empty));
        assert!(matches!(
            RobotId::new("a/b"),
            Err(RobotIdError::BadCharacter(_))
        ));
        assert!(matches!(
            RobotId::new("*"),
            Err(RobotIdError::BadCharacter(_))
        ));
        assert!(matches!(
            RobotId::new("$*"),
            Err(RobotIdError::BadCharacter(_))
        ));
        assert_eq!(RobotId::new(&"x".repeat(65)), Err(RobotIdError::TooLong));
        assert!(KeyScheme::new("a/**").is_err());
    }
}
