//! `offboard perceive`: the perception pipeline on one frame file (CSV or PCD) or on every
//! PointCloud2 of a ROS 2 recording, as text or as fixture-shaped JSON with timings.

use offboard::perception::{read_frame, Pipeline};
use offboard::PlannerConfig;
use std::path::{Path, PathBuf};

/// What `perceive` was asked for, whatever the input.
pub struct Options {
    pub config: Option<PathBuf>,
    pub repeat: usize,
    pub json: bool,
}

fn pipeline(options: &Options) -> anyhow::Result<Pipeline> {
    let perception = match &options.config {
        Some(path) => PlannerConfig::from_file(path)?.perception,
        None => PlannerConfig::default().perception,
    };
    Ok(Pipeline::new(perception))
}

/// One frame file, in the base frame with the lidar above its origin (the fixture's
/// convention).
pub fn frame_file(frame: &Path, options: &Options) -> anyhow::Result<()> {
    let points = read_frame(frame)?;
    let mut pipeline = pipeline(options)?;
    let (json, text) = analyse(&mut pipeline, &points, [0.0, 0.0], options.repeat);
    if options.json {
        println!("{}", serde_json::to_string_pretty(&json)?);
    } else {
        print!("{}: {text}", frame.display());
    }
    Ok(())
}

/// Every cloud on `topic` of a rosbag2 MCAP recording, moved into the base frame by
/// `mount` (x y z roll pitch yaw); a cloud that does not decode is reported and counted.
pub fn recording(
    mcap: &Path,
    topic: &str,
    mount: Option<&[f64]>,
    options: &Options,
) -> anyhow::Result<()> {
    let bytes =
        std::fs::read(mcap).map_err(|e| anyhow::anyhow!("reading {}: {e}", mcap.display()))?;
    let limit = ros2::Ros2Config::default().max_cloud_bytes;
    let clouds = ros2::read_topic::<ros2::msgs::PointCloud2>(
        &bytes,
        topic,
        &ros2::msgs::POINT_CLOUD2,
        limit,
    )
    .map_err(|e| anyhow::anyhow!("{}: {e}", mcap.display()))?;
    let mount = match mount {
        Some(m) if m.len() == 6 && m.iter().all(|v| v.is_finite()) => {
            [m[0], m[1], m[2], m[3], m[4], m[5]]
        }
        Some(m) => anyhow::bail!("--lidar-mount needs six finite numbers, got {m:?}"),
        None => [0.0; 6],
    };
    let base_from_lidar = nalgebra::Isometry3::from_parts(
        nalgebra::Translation3::new(mount[0], mount[1], mount[2]),
        nalgebra::UnitQuaternion::from_euler_angles(mount[3], mount[4], mount[5]),
    );
    let max_points = ros2::Ros2Config::default().max_points;
    let mut pipeline = pipeline(options)?;
    let (mut done, mut refused) = (0usize, 0usize);
    for (i, m) in clouds.iter().enumerate() {
        let points = m
            .message
            .as_ref()
            .map_err(|e| e.to_string())
            .and_then(|c| ros2::points_f64(c, max_points).map_err(|e| e.to_string()));
        let (points, skipped) = match points {
            Ok(p) => p,
            Err(e) => {
                refused += 1;
                if options.json {
                    let line =
                        serde_json::json!({"frame": i, "log_time_ns": m.log_time_ns, "error": e});
                    println!("{line}");
                } else {
                    println!("frame {i} ({} ns): refused: {e}", m.log_time_ns);
                }
                continue;
            }
        };
        let in_base: Vec<[f64; 3]> = points
            .iter()
            .map(|p| {
                let q = base_from_lidar * nalgebra::Point3::new(p[0], p[1], p[2]);
                [q.x, q.y, q.z]
            })
            .collect();
        let (mut json, text) = analyse(
            &mut pipeline,
            &in_base,
            [mount[0], mount[1]],
            options.repeat,
        );
        done += 1;
        if options.json {
            json["frame"] = i.into();
            json["log_time_ns"] = m.log_time_ns.into();
            json["skipped_invalid"] = skipped.into();
            println!("{}", serde_json::to_string(&json)?);
        } else {
            print!("frame {i} ({} ns): {text}", m.log_time_ns);
        }
    }
    eprintln!(
        "offboard perceive: {done} clouds of {topic} in {}, {refused} refused",
        mcap.display()
    );
    Ok(())
}

/// Runs the pipeline `repeat` times on `points` (base frame); returns the fixture-shaped
/// JSON and the text report of the last run.
fn analyse(
    pipeline: &mut Pipeline,
    points: &[[f64; 3]],
    sensor_xy: [f64; 2],
    repeat: usize,
) -> (serde_json::Value, String) {
    use std::fmt::Write;
    let runs = repeat.max(1);
    let mut times_us = Vec::with_capacity(runs);
    let mut stage_ns: [Vec<u64>; 4] = Default::default();
    let mut out = pipeline.process(points, sensor_xy);
    for _ in 0..runs {
        let t0 = std::time::Instant::now();
        out = pipeline.process(std::hint::black_box(points), sensor_xy);
        times_us.push(t0.elapsed().as_secs_f64() * 1e6);
        let t = out.times_ns;
        for (v, x) in stage_ns
            .iter_mut()
            .zip([t.voxel_crop, t.floor, t.cluster, t.wrap])
        {
            v.push(x);
        }
    }
    times_us.sort_by(f64::total_cmp);
    let pick = |pct: f64| {
        times_us
            [((pct / 100.0 * times_us.len() as f64).ceil() as usize).clamp(1, times_us.len()) - 1]
    };
    let stage_p50_us: Vec<f64> = stage_ns
        .iter_mut()
        .map(|v| {
            v.sort_unstable();
            v[v.len() / 2] as f64 / 1e3
        })
        .collect();
    let circle = |c: &offboard::Circle| [c.cx, c.cy, c.r];
    let clusters: Vec<serde_json::Value> = out
        .clusters
        .iter()
        .map(|c| {
            serde_json::json!({
                "n": c.n,
                "outliers": c.outliers,
                "centroid": c.centroid,
                "box_circle": circle(&c.box_circle),
                "mec": circle(&c.mec),
                "obstacle": circle(&c.obstacle),
                "hull": c.hull,
            })
        })
        .collect();
    let json = serde_json::json!({
        "counts": out.counts,
        "floor_plane": out.floor_plane.map(|p| serde_json::json!({"normal": p.normal, "d": p.d})),
        "clusters": clusters,
        "time_us": {
            "p50": pick(50.0),
            "p99": pick(99.0),
            "runs": runs,
            "stages_p50": {
                "voxel_crop": stage_p50_us[0],
                "floor": stage_p50_us[1],
                "cluster": stage_p50_us[2],
                "wrap": stage_p50_us[3],
            },
        },
    });
    let c = out.counts;
    let mut text = format!(
        "{} points ({} invalid) -> voxel {} -> crop {} -> non-floor {} -> {} clusters\n",
        c.input, c.invalid, c.voxel, c.crop, c.nonfloor, c.clusters
    );
    let _ = match out.floor_plane {
        Some(p) => writeln!(
            text,
            "floor plane: normal [{:.5}, {:.5}, {:.5}], d {:.5}",
            p.normal[0], p.normal[1], p.normal[2], p.d
        ),
        None => writeln!(text, "floor plane: none found (z = 0 assumed)"),
    };
    for k in &out.clusters {
        let _ = writeln!(
            text,
            "  cluster n {:3}  centroid ({:.3}, {:.3}, {:.3})  box ({:.3}, {:.3}) r {:.3}  mec ({:.3}, {:.3}) r {:.3}  obstacle ({:.3}, {:.3}) r {:.3}",
            k.n, k.centroid[0], k.centroid[1], k.centroid[2], k.box_circle.cx, k.box_circle.cy, k.box_circle.r, k.mec.cx, k.mec.cy, k.mec.r, k.obstacle.cx, k.obstacle.cy, k.obstacle.r
        );
    }
    if repeat > 1 {
        let _ = writeln!(
            text,
            "time per frame over {repeat} runs: p50 {:.1} us, p99 {:.1} us (stages p50: voxel+crop {:.1}, floor {:.1}, cluster {:.1}, wrap {:.1} us)",
            pick(50.0),
            pick(99.0),
            stage_p50_us[0],
            stage_p50_us[1],
            stage_p50_us[2],
            stage_p50_us[3]
        );
    }
    (json, text)
}
