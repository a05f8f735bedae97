//! Contract: samples serialized by the Python `rosbags` package (the ROS 2 Jazzy message
//! definitions; `scripts/ros2-fixtures.py` wrote them) decode to what it was given, and the
//! commands this crate encodes are byte for byte what rosbags writes for the same message.

use ros2::msgs::{
    self, Header, Odometry, PointCloud2, PoseStamped, Time, Twist, TwistStamped, Vector3,
};
use serde_json::Value;
use std::path::PathBuf;

fn fixture(name: &str) -> Vec<u8> {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name);
    std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn expected() -> Value {
    serde_json::from_slice(&fixture("expected.json")).unwrap()
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap()
}

#[test]
fn clouds_of_any_layout_and_byte_order_give_their_points() {
    let exp = expected();
    for name in ["cloud_livox_le", "cloud_organized_be"] {
        let bytes = fixture(&format!("{name}.cdr"));
        let cloud: PointCloud2 = ros2::decode(&bytes, 1 << 20).unwrap();
        let borrowed = ros2::decode_cloud(&bytes, 1 << 20).unwrap();
        assert_eq!(
            ros2::points_of(&borrowed.view(), 1000).unwrap(),
            ros2::points(&cloud, 1000).unwrap()
        );
        assert_eq!(
            cloud.header.frame_id,
            exp[name]["frame_id"].as_str().unwrap()
        );
        let got = ros2::points(&cloud, 1000).unwrap();
        let want: Vec<[f32; 3]> = exp[name]["points"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| [0, 1, 2].map(|k| f(&p[k]) as f32))
            .collect();
        assert_eq!(got.points_m, want, "{name}");
        assert_eq!(
            got.skipped_invalid as u64,
            exp[name]["skipped"].as_u64().unwrap()
        );
    }
    let flat: PointCloud2 = ros2::decode(&fixture("cloud_no_z.cdr"), 1 << 20).unwrap();
    assert!(matches!(
        ros2::points(&flat, 10),
        Err(ros2::CloudError::MissingField("z", _))
    ));
}

#[test]
fn odometry_and_goals_decode() {
    let exp = expected();
    let o: Odometry = ros2::decode(&fixture("odometry.cdr"), 1 << 16).unwrap();
    let e = &exp["odometry"];
    assert_eq!(o.child_frame_id, e["child_frame_id"].as_str().unwrap());
    assert_eq!(o.pose.pose.position.x, f(&e["x"]));
    assert_eq!(o.pose.pose.position.y, f(&e["y"]));
    assert!((o.pose.pose.orientation.yaw_rad() - f(&e["yaw"])).abs() < 1e-12);
    assert_eq!(o.pose.covariance[35], 35.0);
    assert_eq!(o.twist.twist.linear.x, f(&e["vx"]));
    assert_eq!(o.twist.twist.linear.y, f(&e["vy"]));
    assert_eq!(o.twist.twist.angular.z, f(&e["wz"]));
    let g: PoseStamped = ros2::decode(&fixture("goal_pose.cdr"), 1 << 16).unwrap();
    assert_eq!(
        [g.pose.position.x, g.pose.position.y],
        [f(&exp["goal_pose"]["x"]), f(&exp["goal_pose"]["y"])]
    );
    assert_eq!(g.header.frame_id, "odom");
}

#[test]
fn commands_are_the_bytes_rosbags_writes() {
    let exp = expected();
    let t = Twist {
        linear: Vector3 {
            x: f(&exp["twist"]["vx"]),
            y: f(&exp["twist"]["vy"]),
            z: 0.0,
        },
        angular: Vector3 {
            x: 0.0,
            y: 0.0,
            z: f(&exp["twist"]["wz"]),
        },
    };
    assert_eq!(ros2::encode(&t), fixture("twist.cdr"));
    let stamped = TwistStamped {
        header: Header {
            stamp: Time {
                sec: 12,
                nanosec: 34,
            },
            frame_id: "base_link".into(),
        },
        twist: t,
    };
    assert_eq!(ros2::encode(&stamped), fixture("twist_stamped.cdr"));
}

#[test]
fn type_hashes_are_rosbags_rihs01() {
    let exp = expected();
    for ty in [
        msgs::POINT_CLOUD2,
        msgs::ODOMETRY,
        msgs::TWIST,
        msgs::TWIST_STAMPED,
        msgs::POSE_STAMPED,
    ] {
        assert_eq!(
            exp["hashes"][ty.name].as_str(),
            Some(ty.hash),
            "{}",
            ty.name
        );
    }
}
