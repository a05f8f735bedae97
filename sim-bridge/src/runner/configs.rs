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
        base_from_lidar: Some(match robot.lidar {
            LidarPreset::Humanoid => LidarModel::humanoid().base_from_lidar,
            LidarPreset::Car => LidarModel::car().base_from_lidar,
        }),
        latency_budget_ms: scenario.link.budget_ms,
    }
}

/// The planner configuration for one robot of a scenario.
pub fn planner_config_for(scenario: &Scenario, robot: &RobotSpec) -> PlannerConfig {
    PlannerConfig {
        robot: RobotModel::from(&description_for(scenario, robot)),
        controller: scenario.planner.controller.clone(),
        perception: scenario.planner.perception.clone(),
        fleet: scenario.planner.fleet.clone(),
        map: scenario.planner.map,
        keyring: auth::Keyring::unsigned(),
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
        alpha: scenario.planner.controller.alpha,
        nominal: link.fallback,
        map: scenario.planner.map,
        mover_speed_mps: link.guard_mover_speed_mps,
        ..GuardConfig::for_robot(&description)
    });
    c.description = Some(description);
    c
}
