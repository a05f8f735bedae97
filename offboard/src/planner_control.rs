//! The planner's control law for one tick: the nominal toward the goal (through the map's
//! way, round what comes head-on, onto a car's goal) and the CBF filter over what was perceived.

use super::*;

impl RobotPlanner {
    /// Nominal and filter for the robot at `pose` among `obstacles`.
    pub(super) fn control(
        &mut self,
        pose: &Pose2,
        goal: Option<&Goal>,
        obstacles: &[PerceivedObstacle],
        dt_s: f64,
        t_s: f64,
    ) -> Control {
        let p = Point2::new(pose.x_m, pose.y_m);
        let theta = pose.yaw_rad;
        let robot = &self.config.robot;
        let ctl: &ControllerConfig = &self.config.controller;
        let inflate = robot.radius_m + ctl.safety_margin_m;
        let lead_s = ctl.mover_lead_s;
        let discs: Vec<(CircleBarrier, Vector2<f64>)> = obstacles
            .iter()
            .map(|o| {
                (
                    CircleBarrier {
                        centre_odom: Point2::new(o.circle.cx, o.circle.cy) + o.velocity * lead_s,
                        radius_m: o.circle.r + inflate,
                    },
                    o.velocity,
                )
            })
            .collect();
        let min_barrier = discs
            .iter()
            .map(|(b, _)| b.h(&p))
            .fold(f64::INFINITY, f64::min);
        let (goal_point, tolerance) = match goal {
            None => return Control::hold(FilterReport::NoGoal, min_barrier),
            // The goal's own tolerance; the configured one when the goal gives none.
            Some(g) => {
                let tolerance = if g.tolerance_m > 0.0 {
                    g.tolerance_m
                } else {
                    ctl.goal_tolerance_m
                };
                (Point2::from(g.goal_odom_m), tolerance)
            }
        };
        // Stop well inside the tolerance.
        let distance = (p - goal_point).norm();
        if distance <= tolerance * 0.5 {
            return Control::hold(FilterReport::GoalReached, min_barrier);
        }
        let held_up = holds_up(obstacles, &p, robot.radius_m);
        if held_up {
            self.progress.held_up(t_s);
        }
        if self.progress.stalled(
            [goal_point.x, goal_point.y],
            distance,
            self.path.remaining_m(&goal_point),
            t_s,
            ctl.no_progress_s,
            ctl.progress_m,
        ) {
            // A goal the robot's footprint cannot stand on: the map holds it as occupied.
            let occupied = self.map.clearance(&goal_point, t_s) < robot.radius_m;
            let report = if occupied {
                FilterReport::GoalOccupied
            } else {
                FilterReport::NoProgress
            };
            return Control::hold(report, min_barrier);
        }
        let mut constraints: Vec<InputConstraint> = Vec::with_capacity(discs.len() * 2 + 2);
        // Exactly head-on (robot, obstacle and goal in a row) the barrier gradient has no
        // sideways part and every CBF filter stalls; steer the nominal to a point beside the
        // obstacle's left edge until the symmetry is broken (the obstacle passes on the right).
        let origin = match robot.dynamics {
            Dynamics::SingleIntegrator => p,
            Dynamics::Unicycle | Dynamics::Bicycle => LookAhead {
                distance_m: robot.lookahead_m,
            }
            .point(&p, theta),
        };
        // Detours go round whole obstacles (tracked circles, peers): a map cell is a piece of
        // a surface, and a point beside it can lie inside its neighbours' keep-out.
        let whole: Vec<(CircleBarrier, Vector2<f64>)> = discs
            .iter()
            .zip(obstacles)
            .filter(|(_, o)| !o.is_map_cell())
            .map(|(d, _)| *d)
            .collect();
        // The way through the map, when there is one; straight at the goal otherwise.
        let t_guide = Instant::now();
        // Near the goal, the goal itself (the carrot is a cell centre).
        let guide = if ctl.path_guidance && self.config.map.enabled && distance > ctl.carrot_m {
            crate::guidance::carrot(
                &mut self.path,
                &self.map,
                obstacles,
                &discs,
                robot,
                ctl,
                &p,
                &goal_point,
                t_s,
            )
        } else {
            goal_point
        };
        self.guidance_us = t_guide.elapsed().as_secs_f64() * 1e6;
        // A detour point inside what the map holds (a fragment of a wall) is no way round.
        let map = &self.map;
        let free = |q: &Point2<f64>| map.clearance(q, t_s) >= inflate;
        let give_way_s = ctl.give_way_s.unwrap_or(match robot.dynamics {
            Dynamics::Bicycle => 12.0,
            _ => 0.0,
        });
        let heading = Vector2::new(theta.cos(), theta.sin());
        let aside = self
            .give_way
            .stand_aside(&p, &heading, &discs, give_way_s, GIVE_WAY_ROOM_M);
        let aside = aside.map(|a| {
            // A steered robot moves sideways only by driving on: it aims as far ahead as aside.
            if robot.dynamics == Dynamics::SingleIntegrator {
                a
            } else {
                a + heading * (a - p).norm()
            }
        });
        let nominal_goal = match aside {
            Some(point) => point,
            None => self
                .head_on
                .detour(&origin, &guide, &whole, ctl.head_on_band_m, free)
                .unwrap_or(guide),
        };
        let car_way = self.onto_goal.way(
            robot,
            ctl.carrot_m,
            &p,
            theta,
            (&goal_point, &discs),
            &nominal_goal,
            aside.is_some(),
        );
        let nominal_goal = car_way.map_or(nominal_goal, |(target, _)| target);
        let u_nom = match robot.dynamics {
            Dynamics::SingleIntegrator => {
                let speed = Vector2::from(robot.speed_limits().planar_mps());
                let u_nom = match ctl.nominal {
                    Nominal::Clf => ClfNominal {
                        gains: Vector2::from(ctl.clf_gains),
                        max_speed_mps: speed,
                    }
                    .command(&p, &nominal_goal),
                    Nominal::ClfTalk => ClfNominal::talk_humanoid(speed).command(&p, &nominal_goal),
                    Nominal::Pid => self.position_pid.command(&p, &nominal_goal, dt_s),
                };
                let u_nom = keep_right_of_peers(&u_nom, &p, obstacles, &self.config.fleet);
                let frontal = FrontalPriority {
                    gain: ctl.frontal_gain,
                };
                for ((disc, v_o), o) in discs.iter().zip(obstacles) {
                    // A map cell is a piece of a surface the way goes round: shifted, it
                    // would push the robot round the wrong side of a corner, into the wall.
                    let b = if o.is_map_cell() {
                        *disc
                    } else {
                        disc.head_on_tie_break(&p, &u_nom, ctl.head_on_band_m)
                    };
                    constraints.push(b.single_integrator_moving_constraint(&p, v_o, ctl.alpha));
                    if ctl.frontal_priority {
                        constraints.push(frontal.constraints(&b, &p, theta, ctl.alpha)[0]);
                    }
                }
                // Something faster than the robot, coming at it: leave its path sideways.
                self.sweeps.single_integrator_constraints(
                    &discs,
                    obstacles,
                    &p,
                    &u_nom,
                    SWEEP_ESCAPE_SHARE * speed.min(),
                    ctl.alpha,
                    free,
                    &mut constraints,
                );
                u_nom
            }
            Dynamics::Unicycle | Dynamics::Bicycle => {
                let la = LookAhead {
                    distance_m: robot.lookahead_m,
                };
                let q = la.point(&p, theta);
                let heading = Vector2::new(theta.cos(), theta.sin());
                let u_nom = match (ctl.nominal, car_way) {
                    // A car onto a free goal, or turning round to a point behind it.
                    (Nominal::Clf | Nominal::ClfTalk, Some((target, kind))) => {
                        crate::car_approach::onto_goal(
                            &p,
                            theta,
                            &target,
                            kind,
                            robot.max_steer_deg.to_radians().tan() / robot.wheelbase_m,
                            robot.speed_limits().planar_mps()[0],
                            ctl.clf_gains[0],
                        )
                    }
                    (Nominal::Clf | Nominal::ClfTalk, None) => {
                        let gains = if ctl.nominal == Nominal::Clf {
                            Vector2::from(ctl.clf_gains)
                        } else {
                            Vector2::new(0.05, 0.4)
                        };
                        let clf = ClfNominal {
                            gains,
                            max_speed_mps: Vector2::from(robot.speed_limits().planar_mps()),
                        };
                        // Steer q to the point l beyond the goal on the way in, so that the
                        // body, l behind q, ends on the goal (also once the body is within l
                        // of it: aimed at the goal itself, q stops there, l short).
                        let to_goal = nominal_goal - p;
                        let aim = if to_goal.norm() > 1e-6 {
                            nominal_goal + to_goal.normalize() * la.distance_m
                        } else {
                            nominal_goal
                        };
                        la.inputs_for(theta, &clf.command(&q, &aim))
                    }
                    (Nominal::Pid, _) => self.heading_pid.command(&p, theta, &nominal_goal, dt_s),
                };
                // Backing out of a stall overrides the nominal (the barriers still filter it).
                let backing = self.back_out.as_mut().and_then(|(b, _)| {
                    let (lower, upper) = robot.speed_limits().input_bounds();
                    b.command(t_s, &p, -lower[1], upper[0])
                });
                let u_nom = backing.unwrap_or(u_nom);
                // A unicycle facing away from its way turns where it stands: turning moves
                // no part of its round body, so only the body's barriers hold it (they alone
                // keep h >= 0: standing still always satisfies them); the look-ahead point's
                // would wedge it between two posts it swings toward.
                let turn = if robot.dynamics == Dynamics::Unicycle && backing.is_none() {
                    turn_in_place(
                        &mut self.turning_in_place,
                        robot.max_omega_radps,
                        &p,
                        theta,
                        &nominal_goal,
                    )
                } else {
                    None
                };
                let u_nom = turn.unwrap_or(u_nom);
                for (disc, v_o) in &discs {
                    if let Some(c) = turn
                        .and_then(|u| la.turning_constraint(&u, disc, &p, theta, v_o, ctl.alpha))
                    {
                        constraints.push(c);
                        continue;
                    }
                    match ctl.unicycle_barrier {
                        UnicycleBarrier::Lookahead => {
                            let b = disc.head_on_tie_break(&q, &heading, ctl.head_on_band_m);
                            constraints.extend(la.body_constraints(&b, &p, theta, v_o, ctl.alpha));
                        }
                        UnicycleBarrier::WidenedLookahead => {
                            let widened = CircleBarrier {
                                radius_m: disc.radius_m + la.distance_m,
                                ..*disc
                            };
                            let b = widened.head_on_tie_break(&q, &heading, ctl.head_on_band_m);
                            constraints.push(la.constraint(&b, &p, theta, v_o, ctl.alpha));
                        }
                        UnicycleBarrier::Plain => {
                            let mut c = disc.unicycle_constraint(&p, theta, ctl.alpha);
                            c.offset += safety::barrier::conservative_drift(&disc.grad(&p), v_o);
                            constraints.push(c);
                        }
                    }
                }
                u_nom
            }
        };
        let result = match &self.back_out {
            Some((b, backing_filter)) if b.backing() => backing_filter.filter(&u_nom, &constraints),
            _ => self.filter.filter(&u_nom, &constraints),
        };
        if let Some((b, _)) = self.back_out.as_mut() {
            let ahead = discs
                .iter()
                .min_by(|a, b| a.0.h(&p).total_cmp(&b.0.h(&p)))
                .map(|(d, _)| d.centre_odom);
            b.observe(
                t_s,
                (u_nom.y, result.u.y),
                &p,
                theta,
                ahead.as_ref(),
                &nominal_goal,
            );
        }
        let report = match result.outcome {
            FilterOutcome::Unconstrained => FilterReport::Unconstrained,
            FilterOutcome::Filtered { .. } => FilterReport::Filtered,
            FilterOutcome::InfeasibleMaxMargin { .. }
            | FilterOutcome::SolverFailedBraked { .. } => FilterReport::Infeasible,
        };
        let to_base = |u: &Vector2<f64>| match robot.dynamics {
            Dynamics::SingleIntegrator => {
                let v = safety::odom_velocity_to_base_within(
                    u,
                    theta,
                    robot.speed_limits().planar_mps(),
                );
                Twist2 {
                    vx_mps: v.x,
                    vy_mps: v.y,
                    omega_radps: 0.0,
                }
            }
            Dynamics::Unicycle | Dynamics::Bicycle => Twist2 {
                vx_mps: u.y,
                vy_mps: 0.0,
                omega_radps: u.x,
            },
        };
        // The infeasible policy's input moves nothing into what the footprint touches.
        // Something moving counts only once actually touched: moving away from what comes at
        // the robot can mean moving toward where it is now.
        let u = if result.fell_back() {
            let touching: Vec<Touching> = discs
                .iter()
                .map(|(d, v_o)| Touching {
                    centre: d.centre_odom,
                    contact_distance_m: d.radius_m
                        - ctl.safety_margin_m
                        - if v_o.norm() < 0.1 { 0.0 } else { CONTACT_M },
                })
                .collect();
            let holonomic = robot.dynamics == Dynamics::SingleIntegrator;
            without_closing(holonomic, &result.u, theta, &p, &touching)
        } else {
            result.u
        };
        let lost = lost_against_body(
            self.tracker.tracks(),
            &self.trusted_movers,
            self.tracker.config().min_updates,
            &p,
            robot.radius_m,
            t_s,
        );
        let u = match robot.dynamics {
            _ if lost => Vector2::zeros(),
            Dynamics::SingleIntegrator => u,
            _ => car_held_for_movers(&u, &discs, &p, theta, ctl.safety_margin_m),
        };
        Control {
            velocity: to_base(&u),
            nominal: to_base(&u_nom),
            report,
            infeasible: result.fell_back(),
            min_barrier,
        }
    }
}

/// The turn in place toward `aim` (odometry frame) for a unicycle at `p` facing `theta`:
/// (omega, v = 0) from when the aim lies more than [`TURN_IN_PLACE_RAD`] off its heading
/// until it lies within [`TURNED_RAD`] (`turning` holds which); None while it drives.
fn turn_in_place(
    turning: &mut bool,
    omega_max: f64,
    p: &Point2<f64>,
    theta: f64,
    aim: &Point2<f64>,
) -> Option<Vector2<f64>> {
    let to_aim = aim - p;
    if to_aim.norm() < 1e-6 {
        *turning = false;
        return None;
    }
    let off = angle_between(theta, to_aim.y.atan2(to_aim.x));
    *turning = off.abs()
        > if *turning {
            TURNED_RAD
        } else {
            TURN_IN_PLACE_RAD
        };
    turning.then(|| Vector2::new((TURN_GAIN * off).clamp(-omega_max, omega_max), 0.0))
}

/// How far off its heading a unicycle's aim must lie before it turns in place, radians.
const TURN_IN_PLACE_RAD: f64 = std::f64::consts::FRAC_PI_2;
/// How near its heading the aim must come before it drives again, radians.
const TURNED_RAD: f64 = 0.3;
/// Turn rate per radian off, 1/s.
const TURN_GAIN: f64 = 2.0;

/// `to - from`, wrapped into (-pi, pi].
fn angle_between(from: f64, to: f64) -> f64 {
    let d = (to - from).rem_euclid(std::f64::consts::TAU);
    if d > std::f64::consts::PI {
        d - std::f64::consts::TAU
    } else {
        d
    }
}
