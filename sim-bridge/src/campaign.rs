//! Campaign files (TOML, `sim-bridge batch --campaign FILE`): which scenario files, how many
//! trials, and what each trial randomizes within which bounds. Documented in `campaigns/README.md`.

use serde::Deserialize;
use std::path::{Path, PathBuf};

/// A link fault a trial may draw.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultChoice {
    /// Nothing gets through.
    Outage,
    /// A fixed delay each way.
    Delay,
    /// A delay drawn per message.
    Jitter,
    /// Messages lost at random (and the rest delayed a little).
    Loss,
    /// A delay growing over the fault.
    Ramp,
    /// The planner process dies and restarts with a new session.
    Crash,
}

/// What each trial randomizes, and within which bounds (uniform draws). The defaults are
/// `sim-bridge batch`'s without a campaign.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Randomization {
    /// Every obstacle's centre (and waypoints) moves by up to this in x and y, metres.
    pub obstacle_shift_m: f64,
    /// Every obstacle's radius or box size scales by a factor in this range.
    pub obstacle_scale: [f64; 2],
    /// Boxes whose longer side is at least `wall_length_m` (walls) keep their place and size,
    /// so the corridor or gap a scenario is about stays as its file draws it.
    pub walls_fixed: bool,
    /// See `walls_fixed`, metres.
    pub wall_length_m: f64,
    /// Every robot's start and goal move by up to this in x and y, metres.
    pub start_goal_shift_m: f64,
    /// Lidar range noise (standard deviation) drawn in this range, metres.
    pub lidar_noise_m: [f64; 2],
    /// Odometry scale error drawn in +-this (0.01: 1%).
    pub odom_scale_error: f64,
    /// Odometry heading bias drawn in +-this, degrees per second.
    pub odom_yaw_drift_degps: f64,
    /// Probability that a trial adds one link fault of its own.
    pub fault_probability: f64,
    /// The faults it may draw (each as likely).
    pub fault_kinds: Vec<FaultChoice>,
    /// How long a fault lasts, seconds (it starts in the run's first half).
    pub fault_s: [f64; 2],
    /// Loss probability range.
    pub loss: [f64; 2],
    /// Delays (fixed, jitter, ramp) go up to this many latency budgets.
    pub max_delay_budgets: f64,
    /// The smallest fixed delay, ms.
    pub min_delay_ms: f64,
    /// Probability that a trial adds pedestrians crossing a robot's way.
    pub pedestrian_probability: f64,
    /// How many, at least and at most.
    pub pedestrians: [u32; 2],
    /// Their walking speed range, m/s.
    pub pedestrian_speed_mps: [f64; 2],
}

impl Default for Randomization {
    fn default() -> Self {
        Self {
            obstacle_shift_m: 0.15,
            obstacle_scale: [0.85, 1.15],
            walls_fixed: false,
            wall_length_m: 2.0,
            start_goal_shift_m: 0.1,
            lidar_noise_m: [0.005, 0.02],
            odom_scale_error: 0.01,
            odom_yaw_drift_degps: 0.2,
            fault_probability: 0.5,
            fault_kinds: vec![
                FaultChoice::Outage,
                FaultChoice::Delay,
                FaultChoice::Jitter,
                FaultChoice::Loss,
                FaultChoice::Ramp,
            ],
            fault_s: [0.5, 3.0],
            loss: [0.1, 0.8],
            max_delay_budgets: 2.4,
            min_delay_ms: 50.0,
            pedestrian_probability: 0.0,
            pedestrians: [1, 2],
            pedestrian_speed_mps: [0.3, 1.2],
        }
    }
}

impl Randomization {
    /// Checks ranges; returns the offending field and what it must be.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        let nonneg = |v: f64| v.is_finite() && v >= 0.0;
        let range = |r: [f64; 2]| nonneg(r[0]) && nonneg(r[1]) && r[0] <= r[1];
        let prob = |p: f64| (0.0..=1.0).contains(&p);
        let checks: [(&'static str, bool, &str); 16] = [
            (
                "obstacle_shift_m",
                nonneg(self.obstacle_shift_m),
                "a finite number >= 0",
            ),
            (
                "obstacle_scale",
                range(self.obstacle_scale) && self.obstacle_scale[0] > 0.0,
                "[low, high] with 0 < low <= high",
            ),
            (
                "wall_length_m",
                nonneg(self.wall_length_m),
                "a finite number >= 0",
            ),
            (
                "start_goal_shift_m",
                nonneg(self.start_goal_shift_m),
                "a finite number >= 0",
            ),
            (
                "lidar_noise_m",
                range(self.lidar_noise_m) && self.lidar_noise_m[0] > 0.0,
                "[low, high] with 0 < low <= high",
            ),
            (
                "odom_scale_error",
                nonneg(self.odom_scale_error) && self.odom_scale_error < 0.5,
                "in [0, 0.5)",
            ),
            (
                "odom_yaw_drift_degps",
                nonneg(self.odom_yaw_drift_degps),
                "a finite number >= 0",
            ),
            (
                "fault_probability",
                prob(self.fault_probability),
                "in [0, 1]",
            ),
            (
                "fault_kinds",
                !self.fault_kinds.is_empty() || self.fault_probability == 0.0,
                "not empty while fault_probability > 0",
            ),
            (
                "fault_s",
                range(self.fault_s) && self.fault_s[0] > 0.0,
                "[low, high] with 0 < low <= high",
            ),
            (
                "loss",
                range(self.loss) && self.loss[1] <= 1.0,
                "[low, high] within [0, 1]",
            ),
            (
                "max_delay_budgets",
                nonneg(self.max_delay_budgets) && self.max_delay_budgets <= 100.0,
                "in [0, 100]",
            ),
            (
                "min_delay_ms",
                nonneg(self.min_delay_ms),
                "a finite number >= 0",
            ),
            (
                "pedestrian_probability",
                prob(self.pedestrian_probability),
                "in [0, 1]",
            ),
            (
                "pedestrians",
                self.pedestrians[0] <= self.pedestrians[1] && self.pedestrians[1] <= 20,
                "[low, high] with low <= high <= 20",
            ),
            (
                "pedestrian_speed_mps",
                range(self.pedestrian_speed_mps)
                    && self.pedestrian_speed_mps[0] > 0.0
                    && self.pedestrian_speed_mps[1] <= 5.0,
                "[low, high] with 0 < low <= high <= 5",
            ),
        ];
        match checks.into_iter().find(|c| !c.1) {
            Some((field, _, must)) => Err((field, format!("must be {must}"))),
            None => Ok(()),
        }
    }
}

/// A campaign file.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Campaign {
    /// Name shown in reports.
    pub name: String,
    /// What it covers.
    #[serde(default)]
    pub description: String,
    /// Scenario files, relative to the campaign file; a `*` in the file name matches any
    /// run of characters (`../scenarios/car/*.toml`). Trial k uses file k mod n, in the
    /// order listed (each pattern's matches sorted by name). Empty with `[generate]`.
    #[serde(default)]
    pub scenarios: Vec<String>,
    /// Worlds drawn per trial from its seed, instead of scenario files.
    #[serde(default)]
    pub generate: Option<crate::generate::Generate>,
    /// Trials (`--trials` overrides).
    #[serde(default = "default_trials")]
    pub trials: u64,
    /// Seed of trial 0 (`--seed` overrides).
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// What each trial randomizes.
    #[serde(default)]
    pub randomize: Randomization,
}

fn default_trials() -> u64 {
    100
}
fn default_seed() -> u64 {
    1
}

/// Why a campaign file cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum CampaignError {
    /// Unreadable.
    #[error("{path}: {source}")]
    Read {
        /// File.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// Not a campaign.
    #[error("{path}: {message}")]
    Malformed {
        /// File.
        path: String,
        /// What is wrong (toml's message names the line and field).
        message: String,
    },
}

impl Campaign {
    /// Reads and checks a campaign file.
    pub fn from_file(path: &Path) -> Result<Self, CampaignError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| CampaignError::Read {
            path: name.clone(),
            source,
        })?;
        let bad = |message: String| CampaignError::Malformed {
            path: name.clone(),
            message,
        };
        let campaign: Campaign = toml::from_str(&text).map_err(|e| bad(e.to_string()))?;
        if campaign.scenarios.is_empty() && campaign.generate.is_none() {
            return Err(bad(
                "field `scenarios`: list at least one scenario file (or add `[generate]`)".into(),
            ));
        }
        if let Some(g) = &campaign.generate {
            g.validate()
                .map_err(|(field, m)| bad(format!("field `generate.{field}`: {m}")))?;
        }
        if campaign.trials == 0 {
            return Err(bad("field `trials`: must be at least 1".into()));
        }
        campaign
            .randomize
            .validate()
            .map_err(|(field, m)| bad(format!("field `randomize.{field}`: {m}")))?;
        Ok(campaign)
    }

    /// The scenario files, patterns expanded relative to `campaign_path`'s folder.
    pub fn scenario_files(&self, campaign_path: &Path) -> Result<Vec<PathBuf>, CampaignError> {
        let base = campaign_path.parent().unwrap_or(Path::new("."));
        let mut files = Vec::new();
        for pattern in &self.scenarios {
            let matched =
                expand(&base.join(pattern)).map_err(|message| CampaignError::Malformed {
                    path: campaign_path.display().to_string(),
                    message: format!("field `scenarios`: {pattern}: {message}"),
                })?;
            files.extend(matched);
        }
        Ok(files)
    }
}

/// `path` itself, or the files its name's `*` pattern matches in its folder, sorted.
fn expand(path: &Path) -> Result<Vec<PathBuf>, String> {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
    if !name.contains('*') {
        return if path.is_file() {
            Ok(vec![path.to_owned()])
        } else {
            Err("no such file".into())
        };
    }
    let dir = path.parent().unwrap_or(Path::new("."));
    let entries = std::fs::read_dir(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let mut out: Vec<PathBuf> = entries
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| {
            p.is_file()
                && p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| matches(name, n))
        })
        .collect();
    out.sort();
    if out.is_empty() {
        return Err("matches no file".into());
    }
    Ok(out)
}

/// Whether `name` matches `pattern`, where `*` stands for any run of characters.
fn matches(pattern: &str, name: &str) -> bool {
    let parts: Vec<&str> = pattern.split('*').collect();
    let (first, last) = (parts[0], parts[parts.len() - 1]);
    if !name.starts_with(first) || name.len() < first.len() + last.len() || !name.ends_with(last) {
        return false;
    }
    let mut rest = &name[first.len()..name.len() - last.len()];
    for part in &parts[1..parts.len() - 1] {
        match rest.find(part) {
            Some(i) => rest = &rest[i + part.len()..],
            None => return false,
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn star_patterns_match_runs_of_characters() {
        assert!(matches("*.toml", "a.toml"));
        assert!(matches("car_*_x.toml", "car_1_x.toml"));
        assert!(!matches("*.toml", "a.toml.bak"));
        assert!(!matches("a*a", "a"));
        assert!(matches("a*a", "aa"));
    }

    #[test]
    fn the_shipped_default_campaign_reads_and_lists_every_family() {
        let path = Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../campaigns/default.toml"
        ));
        let c = Campaign::from_file(path).unwrap();
        let files = c.scenario_files(path).unwrap();
        for family in ["humanoid", "car", "link", "indoor"] {
            assert!(
                files
                    .iter()
                    .any(|f| f.to_string_lossy().contains(&format!("/{family}/"))),
                "{family}"
            );
        }
        assert!(c.randomize.pedestrian_probability > 0.0);
        assert!(c.randomize.fault_kinds.contains(&FaultChoice::Crash));
    }

    #[test]
    fn bad_bounds_are_refused_with_their_field() {
        let r = Randomization {
            loss: [0.0, 1.5],
            ..Randomization::default()
        };
        assert_eq!(r.validate().unwrap_err().0, "loss");
        let r = Randomization {
            pedestrian_speed_mps: [0.5, f64::NAN],
            ..Randomization::default()
        };
        assert_eq!(r.validate().unwrap_err().0, "pedestrian_speed_mps");
        assert!(Randomization::default().validate().is_ok());
    }
}
