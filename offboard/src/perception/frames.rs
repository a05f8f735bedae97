//! Frame transforms of the perception's inputs and outputs: lidar -> base (3-D mount),
//! base <-> odometry (the robot's 2-D pose).

use super::Circle;
use nalgebra::{Point3, Rotation3, Vector3};
use protocol::{Pose2, Pose3};

/// Rotation Rz(yaw) Ry(pitch) Rx(roll) and translation of a 3-D pose.
fn pose3_parts(p: &Pose3) -> (Rotation3<f64>, Vector3<f64>) {
    let [roll, pitch, yaw] = p.rpy_rad;
    (
        Rotation3::from_euler_angles(roll, pitch, yaw),
        Vector3::from(p.translation_m),
    )
}

/// Lidar-frame points into the base frame. Non-finite points are kept (and counted by the
/// pipeline), so a hostile frame is visible in the counts.
pub fn lidar_to_base(
    points_lidar_m: &[[f32; 3]],
    base_from_lidar: &Pose3,
    out: &mut Vec<[f64; 3]>,
) {
    let (rot, t) = pose3_parts(base_from_lidar);
    out.clear();
    out.extend(points_lidar_m.iter().map(|p| {
        let q = rot * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64) + t;
        [q.x, q.y, q.z]
    }));
}

/// A base-frame circle placed in the odometry frame with `odom_from_base`.
pub fn circle_to_odom(c: &Circle, odom_from_base: &Pose2) -> Circle {
    let [x, y] = point_to_odom([c.cx, c.cy], odom_from_base);
    Circle {
        cx: x,
        cy: y,
        r: c.r,
    }
}

/// A base-frame x-y point in the odometry frame.
///
/// Written out rather than through `Isometry2`, which adds the translation last: this order
/// is the one every recording was made with, and `sim-bridge replay` reproduces a recorded
/// run's commands bit for bit only with it.
pub fn point_to_odom(p: [f64; 2], odom_from_base: &Pose2) -> [f64; 2] {
    let (s, co) = odom_from_base.yaw_rad.sin_cos();
    [
        odom_from_base.x_m + co * p[0] - s * p[1],
        odom_from_base.y_m + s * p[0] + co * p[1],
    ]
}

/// An odometry-frame x-y point in the base frame (the inverse of [`point_to_odom`]).
pub fn point_to_base(p: [f64; 2], odom_from_base: &Pose2) -> [f64; 2] {
    let (s, c) = odom_from_base.yaw_rad.sin_cos();
    let (dx, dy) = (p[0] - odom_from_base.x_m, p[1] - odom_from_base.y_m);
    [c * dx + s * dy, -s * dx + c * dy]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn circles_move_into_the_odometry_frame() {
        let c = circle_to_odom(
            &Circle {
                cx: 1.0,
                cy: 0.0,
                r: 0.3,
            },
            &Pose2 {
                x_m: 2.0,
                y_m: 1.0,
                yaw_rad: std::f64::consts::FRAC_PI_2,
            },
        );
        assert!((c.cx - 2.0).abs() < 1e-12 && (c.cy - 2.0).abs() < 1e-12);
    }
}
