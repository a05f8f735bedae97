//! The agent's and the planner's settings for one robot of a scenario, each derived from
//! the scenario's robot description by one conversion.

use super::*;

/// The planner configuration for one robot of a scenario.
pub fn planner_config_for(scenario: &Scenario, robot: &RobotSpec) -> PlannerConfig {
    PlannerConfig {
        robot: RobotModel {
            dynamics: robot.dynamics,
            radius_m: robot.radius_m,
            max_speed_mps: robot.max_speed_mps,
            max_omega_radps: robot.max_omega_radps,
            lookahead_m: robot.lookahead_m,
            wheelbase_m: robot.wheelbase_m,
            max_steer_deg: robot.max_steer_deg,
        },
        controller: scenario.planner.controller.clone(),
        perception: scenario.planner.perception.clone(),
        fleet: scenario.planner.fleet.clone(),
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
    let mut c = AgentConfig::new(robot.id.clone());
    c.keys = keys.clone();
    c.limits = match robot.dynamics {
        Dynamics::SingleIntegrator => VelocityLimits {
            vx_mps: robot.max_speed_mps[0],
            vy_mps: robot.max_speed_mps[1],
            omega_radps: 0.0,
        },
        Dynamics::Unicycle | Dynamics::Bicycle => VelocityLimits {
            vx_mps: robot.max_speed_mps[0],
            vy_mps: 0.0,
            omega_radps: robot.max_omega_radps,
        },
    };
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
    c.description = Some(protocol::RobotDescription {
        robot_id: robot.id.to_string(),
        kinematics: match robot.dynamics {
            Dynamics::SingleIntegrator => protocol::Kinematics::SingleIntegrator,
            Dynamics::Unicycle => protocol::Kinematics::Unicycle,
            Dynamics::Bicycle => protocol::Kinematics::Bicycle,
        },
        radius_m: robot.radius_m,
        max_speed_mps: robot.max_speed_mps,
        max_omega_radps: robot.max_omega_radps,
        wheelbase_m: robot.wheelbase_m,
        max_steer_deg: robot.max_steer_deg,
        lookahead_m: robot.lookahead_m,
        base_from_lidar: Some(match robot.lidar {
            LidarPreset::Humanoid => LidarModel::humanoid().base_from_lidar,
            LidarPreset::Car => LidarModel::car().base_from_lidar,
        }),
        latency_budget_ms: link.budget_ms,
    });
    c.guard = Some(GuardConfig {
        dynamics: match robot.dynamics {
            Dynamics::SingleIntegrator => GuardDynamics::SingleIntegrator,
            Dynamics::Unicycle => GuardDynamics::Unicycle,
            Dynamics::Bicycle => GuardDynamics::Bicycle {
                wheelbase_m: robot.wheelbase_m,
                max_steer_rad: robot.max_steer_deg.to_radians(),
            },
        },
        robot_radius_m: robot.radius_m,
        max_speed_mps: robot.max_speed_mps,
        max_omega_radps: robot.max_omega_radps,
        lookahead_m: robot.lookahead_m,
        alpha: scenario.planner.controller.alpha,
        nominal: link.fallback,
        // A car's lidar sits low: its floor is far below the band anyway, obstacles are low.
        z_min_m: if robot.lidar == LidarPreset::Car {
            0.05
        } else {
            0.15
        },
        ..GuardConfig::default()
    });
    c
}
