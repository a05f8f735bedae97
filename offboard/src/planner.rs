//! One robot's planning step, pure and synchronous: frame -> obstacles in the odometry
//! frame -> CLF nominal -> CBF-QP -> a command in the base frame that echoes the frame.

use crate::config::PlannerConfig;
use crate::perception::{circle_to_odom, lidar_to_base, perceive, Circle};
use nalgebra::{Point2, Vector2};
use protocol::{
    CommandDiagnostics, FilterReport, Goal, LidarFrame, Pose2, Twist2, VelocityCommand,
};
use safety::{CircleBarrier, ClfNominal, FilterOutcome, FilterSettings, InputBox, SafetyFilter};
use std::time::Instant;

/// What one planning step produced.
#[derive(Clone, Debug)]
pub struct PlanOutput {
    /// The command to publish.
    pub command: VelocityCommand,
    /// Perceived obstacles, odometry frame (not inflated).
    pub obstacles_odom: Vec<Circle>,
    /// Whether the QP was infeasible.
    pub infeasible: bool,
}

/// The planner of one robot.
pub struct RobotPlanner {
    robot_id: String,
    config: PlannerConfig,
    filter: SafetyFilter,
    session: u64,
    seq: u64,
    points_base: Vec<[f64; 3]>,
}

impl RobotPlanner {
    /// A planner for `robot_id`; `session` identifies this planner instance to the robot.
    pub fn new(robot_id: &str, config: PlannerConfig, session: u64) -> Self {
        let limit = Vector2::from(config.robot.max_speed_mps);
        let filter =
            SafetyFilter::new(FilterSettings::default().with_input_box(InputBox::symmetric(limit)));
        Self {
            robot_id: robot_id.to_owned(),
            config,
            filter,
            session,
            seq: 0,
            points_base: Vec::new(),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &PlannerConfig {
        &self.config
    }

    /// Plans for `frame`, with the robot at `odom_from_base` at the frame's stamp.
    ///
    /// The filter works in the odometry frame; the result is rotated into the base frame
    /// and, if a base-frame axis exceeds its limit, scaled toward zero. Scaling keeps every
    /// barrier constraint with h >= 0 (a.u >= -alpha h <= 0 holds for s u, 0 <= s <= 1).
    pub fn plan(
        &mut self,
        frame: &LidarFrame,
        odom_from_base: &Pose2,
        goal: Option<&Goal>,
    ) -> PlanOutput {
        let t0 = Instant::now();
        lidar_to_base(
            &frame.points_lidar_m,
            &frame.base_from_lidar,
            &mut self.points_base,
        );
        let perception = perceive(&self.points_base, &self.config.perception);
        let obstacles_odom: Vec<Circle> = perception
            .clusters
            .iter()
            .map(|c| circle_to_odom(&c.box_circle, odom_from_base))
            .collect();
        let perception_us = t0.elapsed().as_secs_f64() * 1e6;

        let t1 = Instant::now();
        let p = Point2::new(odom_from_base.x_m, odom_from_base.y_m);
        let ctl = &self.config.controller;
        let inflate = self.config.robot.radius_m + ctl.safety_margin_m;
        let barriers: Vec<CircleBarrier> = obstacles_odom
            .iter()
            .map(|c| CircleBarrier {
                centre_odom: Point2::new(c.cx, c.cy),
                radius_m: c.r + inflate,
            })
            .collect();
        let min_barrier = barriers
            .iter()
            .map(|b| b.h(&p))
            .fold(f64::INFINITY, f64::min);
        let (u_odom, report, infeasible) = match goal {
            None => (Vector2::zeros(), FilterReport::NoGoal, false),
            Some(g) if (p - Point2::from(g.goal_odom_m)).norm() <= ctl.goal_tolerance_m * 0.5 => {
                (Vector2::zeros(), FilterReport::GoalReached, false)
            }
            Some(g) => {
                let clf = ClfNominal {
                    gains: Vector2::from(ctl.clf_gains),
                    max_speed_mps: Vector2::from(self.config.robot.max_speed_mps),
                };
                let u_nom = clf.command(&p, &Point2::from(g.goal_odom_m));
                let constraints: Vec<_> = barriers
                    .iter()
                    .map(|b| b.single_integrator_constraint(&p, ctl.alpha))
                    .collect();
                let result = self.filter.filter(&u_nom, &constraints);
                let report = match result.outcome {
                    FilterOutcome::Unconstrained => FilterReport::Unconstrained,
                    FilterOutcome::Filtered { .. } => FilterReport::Filtered,
                    FilterOutcome::InfeasibleBraked | FilterOutcome::SolverFailedBraked { .. } => {
                        FilterReport::InfeasibleBraked
                    }
                };
                (result.u, report, result.braked())
            }
        };
        let (s, c) = odom_from_base.yaw_rad.sin_cos();
        let mut vx = c * u_odom.x + s * u_odom.y;
        let mut vy = -s * u_odom.x + c * u_odom.y;
        let [lx, ly] = self.config.robot.max_speed_mps;
        let scale = (lx / vx.abs().max(1e-12))
            .min(ly / vy.abs().max(1e-12))
            .min(1.0);
        vx *= scale;
        vy *= scale;
        let qp_us = t1.elapsed().as_secs_f64() * 1e6;

        self.seq += 1;
        PlanOutput {
            command: VelocityCommand {
                robot_id: self.robot_id.clone(),
                planner_session: self.session,
                seq: self.seq,
                answers_stamp_robot_ns: frame.stamp_robot_ns,
                answers_lidar_seq: frame.seq,
                velocity_base: Twist2 {
                    vx_mps: vx,
                    vy_mps: vy,
                    omega_radps: 0.0,
                },
                diagnostics: CommandDiagnostics {
                    perception_us: perception_us as f32,
                    qp_us: qp_us as f32,
                    obstacles: barriers.len() as u32,
                    filter: report,
                    min_barrier,
                },
            },
            obstacles_odom,
            infeasible,
        }
    }
}
