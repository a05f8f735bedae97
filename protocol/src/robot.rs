//! What a robot's description means: its speed limits typed by kinematics, from which the
//! agent's validator, the onboard guard and the planner take their input bounds.

use crate::messages::{Kinematics, RobotDescription};

/// A robot's speed limits as its kinematics reads them.
///
/// Descriptions and files hold them as `max_speed_mps: [a, b]` and `max_omega_radps`: for a
/// holonomic robot (a, b) are the |vx| and |vy| limits; for a unicycle or a car, a is the
/// |v| limit and b is unused.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SpeedLimits {
    /// Single integrator: base-frame |vx| and |vy| limits, m/s.
    Holonomic {
        /// |vx| limit, m/s.
        vx_mps: f64,
        /// |vy| limit, m/s.
        vy_mps: f64,
    },
    /// Unicycle or car: forward and backward speed limits, m/s, and |omega| limit, rad/s.
    Steered {
        /// Forward speed limit, m/s.
        v_mps: f64,
        /// |omega| limit, rad/s.
        omega_radps: f64,
        /// Backward speed limit, m/s (0: no reverse, the car's default).
        reverse_mps: f64,
    },
}

impl SpeedLimits {
    /// The backward speed a robot of `kinematics` has unless its description says otherwise:
    /// a unicycle backs up as fast as it drives, a car does not back up at all.
    pub fn default_reverse_mps(kinematics: Kinematics, max_speed_mps: [f64; 2]) -> f64 {
        match kinematics {
            Kinematics::Bicycle => 0.0,
            Kinematics::SingleIntegrator | Kinematics::Unicycle => max_speed_mps[0],
        }
    }

    /// The limits that `max_speed_mps`, `max_omega_radps` and `reverse_mps` (the backward
    /// limit of a steered robot) give a robot of `kinematics`.
    pub fn of(
        kinematics: Kinematics,
        max_speed_mps: [f64; 2],
        max_omega_radps: f64,
        reverse_mps: f64,
    ) -> Self {
        match kinematics {
            Kinematics::SingleIntegrator => Self::Holonomic {
                vx_mps: max_speed_mps[0],
                vy_mps: max_speed_mps[1],
            },
            Kinematics::Unicycle | Kinematics::Bicycle => Self::Steered {
                v_mps: max_speed_mps[0],
                omega_radps: max_omega_radps,
                reverse_mps: reverse_mps.clamp(0.0, max_speed_mps[0]),
            },
        }
    }

    /// Lower and upper bounds of the controller's input: (vx, vy) odometry-frame velocity for
    /// a holonomic robot, (omega, v) otherwise.
    pub fn input_bounds(&self) -> ([f64; 2], [f64; 2]) {
        match *self {
            Self::Holonomic { vx_mps, vy_mps } => ([-vx_mps, -vy_mps], [vx_mps, vy_mps]),
            Self::Steered {
                v_mps,
                omega_radps,
                reverse_mps,
            } => ([-omega_radps, -reverse_mps], [omega_radps, v_mps]),
        }
    }

    /// Whether the robot can drive backwards (away from what comes at it).
    pub fn can_reverse(&self) -> bool {
        match *self {
            Self::Holonomic { .. } => true,
            Self::Steered { reverse_mps, .. } => reverse_mps > 0.0,
        }
    }

    /// The largest speed per axis a nominal may ask of the point it steers (the body of a
    /// holonomic robot: (vx, vy); the look-ahead point of a steered one: (v, v)), m/s.
    pub fn planar_mps(&self) -> [f64; 2] {
        match *self {
            Self::Holonomic { vx_mps, vy_mps } => [vx_mps, vy_mps],
            Self::Steered { v_mps, .. } => [v_mps, v_mps],
        }
    }
}

impl RobotDescription {
    /// The robot's speed limits.
    pub fn speed_limits(&self) -> SpeedLimits {
        SpeedLimits::of(
            self.kinematics,
            self.max_speed_mps,
            self.max_omega_radps,
            self.reverse_mps,
        )
    }
}

impl std::str::FromStr for Kinematics {
    type Err = String;

    /// `single_integrator`, `unicycle` or `bicycle` (`-` for `_` also accepted).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.replace('-', "_").as_str() {
            "single_integrator" => Ok(Self::SingleIntegrator),
            "unicycle" => Ok(Self::Unicycle),
            "bicycle" => Ok(Self::Bicycle),
            _ => Err(format!(
                "unknown kinematics {s:?} (single-integrator, unicycle or bicycle)"
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_follow_the_kinematics() {
        let holonomic = SpeedLimits::of(Kinematics::SingleIntegrator, [0.5, 0.3], 1.0, 0.5);
        assert_eq!(holonomic.input_bounds(), ([-0.5, -0.3], [0.5, 0.3]));
        assert_eq!(holonomic.planar_mps(), [0.5, 0.3]);
        let unicycle = SpeedLimits::of(Kinematics::Unicycle, [0.6, 0.1], 1.5, 0.6);
        assert_eq!(unicycle.input_bounds(), ([-1.5, -0.6], [1.5, 0.6]));
        // The second speed is unused for a steered robot.
        assert_eq!(unicycle.planar_mps(), [0.6, 0.6]);
        let car = SpeedLimits::of(Kinematics::Bicycle, [0.6, 0.1], 1.5, 0.0);
        assert_eq!(car.input_bounds(), ([-1.5, 0.0], [1.5, 0.6]));
        assert!(!car.can_reverse());
        // A car with reverse backs up at most as fast as it drives.
        let reversing = SpeedLimits::of(Kinematics::Bicycle, [0.6, 0.1], 1.5, 0.3);
        assert_eq!(reversing.input_bounds(), ([-1.5, -0.3], [1.5, 0.6]));
        assert!(reversing.can_reverse());
        let fast = SpeedLimits::of(Kinematics::Bicycle, [0.6, 0.1], 1.5, 2.0);
        assert_eq!(fast.input_bounds().0[1], -0.6);
        assert_eq!(
            SpeedLimits::default_reverse_mps(Kinematics::Bicycle, [0.6, 0.6]),
            0.0
        );
        assert_eq!(
            SpeedLimits::default_reverse_mps(Kinematics::Unicycle, [0.6, 0.6]),
            0.6
        );
    }

    #[test]
    fn kinematics_parse_in_both_spellings_and_refuse_others() {
        for (s, k) in [
            ("single_integrator", Kinematics::SingleIntegrator),
            ("single-integrator", Kinematics::SingleIntegrator),
            ("unicycle", Kinematics::Unicycle),
            ("bicycle", Kinematics::Bicycle),
        ] {
            assert_eq!(s.parse::<Kinematics>(), Ok(k));
        }
        let err = "car".parse::<Kinematics>().unwrap_err();
        assert!(err.contains("\"car\""), "{err}");
    }
}
