//! The agent's and the planner's settings for one robot of a scenario: the robot's one
//! description comes from the scenario, and every setting is derived from it by one
//! conversion.

use super::*;

/// The description of one robot of a scenario, as its agent answers it.
pub fn description_for(scenario: &Scenario, robot: &RobotSpec) -> protocol::RobotDescription {
    protocol::RobotDescription {
        robot_id: robot.id.to_string(),
        kinematics: robot.dynamics,
        radius_m: robot.radius_m,
        max_speed_mps: robot.max_speed_mps,
        max_omega_radps: robot.max_omega_radps,
        wheelbase_m: robot.wheelbase_m,
        max_steer_deg: robot.max_steer_deg,
        lookahead_m: robot.lookahead_m,
        reverse_mps: robot.reverse_mps.unwrap_or_else(|| {
            protocol::SpeedLimits::default_reverse_mps(robot.dynamics, robot.max_speed_mps)
        }),
        base_from_lidar: Some(lidar_model(robot.lidar).base_from_lidar),
        latency_budget_ms: scenario.link.budget_ms,
    }
}

/// The planner configuration for one robot of a scenario: what the file's `[planner.*]`
/// sections set, and for the rest the robot's own defaults (gains for its dynamics,
/// perception for its lidar).
pub fn planner_config_for(scenario: &Scenario, robot: &RobotSpec) -> PlannerConfig {
    let written = scenario.planner.written.as_ref();
    let section = |name: &str| {
        written
            .and_then(|w| w.get(name))
            .and_then(toml::Value::as_table)
    };
    let perception = offboard::overlay(
        &lidar_model(robot.lidar).perception_defaults(),
        &scenario.planner.perception,
        &offboard::PerceptionConfig::default(),
        section("perception"),
    );
    PlannerConfig {
        robot: RobotModel::default(),
        controller: scenario.planner.controller.clone(),
        perception,
        fleet: scenario.planner.fleet.clone(),
        map: scenario.planner.map,
        keyring: auth::Keyring::unsigned(),
        written: written.cloned(),
    }
    .read_for(RobotModel::from(&description_for(scenario, robot)))
}

/// The simulated lidar of a preset.
pub fn lidar_model(preset: LidarPreset) -> LidarModel {
    match preset {
        LidarPreset::Humanoid => LidarModel::humanoid(),
        LidarPreset::Car => LidarModel::car(),
    }
}

/// The agent configuration for one robot of a scenario: limits, budget, guard, faults.
pub fn agent_config_for(
    keys: &KeyScheme,
    scenario: &Scenario,
    robot: &RobotSpec,
    faults: &[LinkFault],
    seed: u64,
) -> AgentConfig {
    let description = description_for(scenario, robot);
    let mut c = AgentConfig::new(robot.id.clone());
    c.keys = keys.clone();
    c.limits = VelocityLimits::for_robot(&description);
    let link = &scenario.link;
    c.latency_budget_ns = (link.budget_ms * 1e6).round() as u64;
    c.recovery_ns = (link.recovery_ms * 1e6).round() as u64;
    c.vet_nominal = link.vet_nominal;
    c.link_faults = faults
        .iter()
        .filter(|f| f.kind != FaultKind::PlannerCrash)
        .copied()
        .collect();
    c.fault_seed = seed;
    c.guard = Some(GuardConfig {
        alpha: planner_config_for(scenario, robot).controller.alpha,
        nominal: link.fallback,
        map: scenario.planner.map,
        mover_speed_mps: link.guard_mover_speed_mps,
        ..GuardConfig::for_robot(&description)
    });
    c.description = Some(description);
    c
}
