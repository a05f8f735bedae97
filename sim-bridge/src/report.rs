//! `run --report DIR`: the talk's result figures for one run, drawn from its recording with
//! plotters as SVG (map, barrier values, commands, modes, link latency) plus summary.json.

use crate::summary::Summary;
use plotters::coord::Shift;
use plotters::prelude::*;
use protocol::{DriveMode, ObstacleList, Twist2};
use record::{topics, CommandRecord, TrueObstacle};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The simulator's truth about one robot at one tick, recorded on `/<robot>/truth`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TruthRecord {
    /// Simulated time, s.
    pub t_s: f64,
    /// Position, world frame, m.
    pub x_m: f64,
    /// Position, world frame, m.
    pub y_m: f64,
    /// Heading, rad.
    pub yaw_rad: f64,
    /// Footprint radius, m.
    pub radius_m: f64,
    /// Goal, world frame, m.
    pub goal_m: [f64; 2],
    /// Applied velocity, base frame.
    pub velocity_base: Twist2,
    /// Who drove this tick.
    pub mode: DriveMode,
    /// Distance from the footprint to the nearest true obstacle, m (null without obstacles).
    pub clearance_m: Option<f64>,
    /// Age of the applied command's sensor stamp on the robot clock, ms (null: no command).
    pub command_age_ms: Option<f64>,
}

/// Why a report could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// Reading the recording or writing a file failed.
    #[error("{path}: {reason}")]
    File {
        /// The file.
        path: String,
        /// Why.
        reason: String,
    },
    /// The recording does not parse.
    #[error("{0}")]
    Read(#[from] record::ReadError),
    /// Drawing failed.
    #[error("drawing {figure}: {reason}")]
    Draw {
        /// Figure.
        figure: &'static str,
        /// Why.
        reason: String,
    },
}

/// One robot's series from the recording.
struct RobotSeries {
    truth: Vec<TruthRecord>,
    commands: Vec<(f64, CommandRecord)>,
    tracks: Vec<(f64, ObstacleList)>,
}

const NOMINAL_COLOUR: RGBColor = RGBColor(31, 119, 180);
const FALLBACK_COLOUR: RGBColor = RGBColor(255, 127, 14);
const OBSTACLE_COLOUR: RGBColor = RGBColor(120, 120, 120);
const PERCEIVED_COLOUR: RGBColor = RGBColor(214, 39, 40);

fn mode_colour(mode: DriveMode) -> RGBColor {
    if mode == DriveMode::Nominal {
        NOMINAL_COLOUR
    } else {
        FALLBACK_COLOUR
    }
}

fn robot_colour(i: usize) -> RGBColor {
    const PALETTE: [RGBColor; 6] = [
        RGBColor(31, 119, 180),
        RGBColor(44, 160, 44),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(23, 190, 207),
    ];
    PALETTE[i % PALETTE.len()]
}

fn circle_points(c: [f64; 2], r: f64) -> Vec<(f64, f64)> {
    (0..=48)
        .map(|k| {
            let a = std::f64::consts::TAU * f64::from(k) / 48.0;
            (c[0] + r * a.cos(), c[1] + r * a.sin())
        })
        .collect()
}

fn outline(o: &TrueObstacle) -> Vec<(f64, f64)> {
    match *o {
        TrueObstacle::Circle {
            centre_m, radius_m, ..
        } => circle_points(centre_m, radius_m),
        TrueObstacle::Box {
            centre_m,
            size_m,
            yaw_rad,
            ..
        } => {
            let centre_from_box = nalgebra::Isometry2::new(centre_m.into(), yaw_rad);
            [
                (-1.0, -1.0),
                (1.0, -1.0),
                (1.0, 1.0),
                (-1.0, 1.0),
                (-1.0, -1.0),
            ]
            .iter()
            .map(|(u, v)| {
                let corner = nalgebra::Point2::new(u * size_m[0] / 2.0, v * size_m[1] / 2.0);
                let q = centre_from_box * corner;
                (q.x, q.y)
            })
            .collect()
        }
    }
}

fn draw_err(figure: &'static str) -> impl Fn(String) -> ReportError {
    move |reason| ReportError::Draw { figure, reason }
}

/// Runs of equal mode as polylines.
fn mode_runs(truth: &[TruthRecord]) -> Vec<(DriveMode, Vec<(f64, f64)>)> {
    let mut runs: Vec<(DriveMode, Vec<(f64, f64)>)> = Vec::new();
    for t in truth {
        let p = (t.x_m, t.y_m);
        match runs.last_mut() {
            Some((m, pts)) if *m == t.mode => pts.push(p),
            Some((_, pts)) => {
                // Start the new run where the last one ended, so the line is unbroken.
                let join = pts.last().copied().unwrap_or(p);
                runs.push((t.mode, vec![join, p]));
            }
            None => runs.push((t.mode, vec![p])),
        }
    }
    runs
}

fn draw_map(
    area: &DrawingArea<SVGBackend, Shift>,
    world: &[(u64, Vec<TrueObstacle>)],
    robots: &BTreeMap<String, RobotSeries>,
    title: &str,
) -> Result<(), String> {
    let e = |x: &dyn std::fmt::Display| x.to_string();
    let mut xs: Vec<f64> = Vec::new();
    let mut ys: Vec<f64> = Vec::new();
    for (_, obstacles) in world.iter().take(1).chain(world.last()) {
        for o in obstacles {
            for (x, y) in outline(o) {
                xs.push(x);
                ys.push(y);
            }
        }
    }
    for s in robots.values() {
        for t in &s.truth {
            xs.extend([t.x_m, t.goal_m[0]]);
            ys.extend([t.y_m, t.goal_m[1]]);
        }
    }
    let lo = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = |v: &[f64]| v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let (mut x0, mut x1, mut y0, mut y1) = (lo(&xs), hi(&xs), lo(&ys), hi(&ys));
    if !(x0.is_finite() && x1.is_finite() && y0.is_finite() && y1.is_finite()) {
        (x0, x1, y0, y1) = (-1.0, 1.0, -1.0, 1.0);
    }
    // Equal scales on both axes: a square view around the content.
    let half = ((x1 - x0).max(y1 - y0) / 2.0 + 0.5).max(1.0);
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 20))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(cx - half..cx + half, cy - half..cy + half)
        .map_err(|x| e(&x))?;
    chart
        .configure_mesh()
        .x_desc("x, world (m)")
        .y_desc("y, world (m)")
        .draw()
        .map_err(|x| e(&x))?;
    // True obstacles where they start; a moving one's path and final place too.
    if let Some((_, first)) = world.first() {
        for (i, o) in first.iter().enumerate() {
            chart
                .draw_series(std::iter::once(Polygon::new(
                    outline(o),
                    OBSTACLE_COLOUR.mix(0.5).filled(),
                )))
                .map_err(|x| e(&x))?;
            let centre = |o: &TrueObstacle| match o {
                TrueObstacle::Circle { centre_m, .. } | TrueObstacle::Box { centre_m, .. } => {
                    *centre_m
                }
            };
            let path: Vec<(f64, f64)> = world
                .iter()
                .filter_map(|(_, os)| os.get(i).map(centre))
                .map(|c| (c[0], c[1]))
                .collect();
            let moved = path
                .iter()
                .any(|p| (p.0 - path[0].0).hypot(p.1 - path[0].1) > 1e-6);
            if moved {
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        path,
                        OBSTACLE_COLOUR.stroke_width(1),
                    )))
                    .map_err(|x| e(&x))?;
                if let Some(last) = world.last().and_then(|(_, os)| os.get(i)) {
                    chart
                        .draw_series(std::iter::once(PathElement::new(
                            outline(last),
                            OBSTACLE_COLOUR.stroke_width(1),
                        )))
                        .map_err(|x| e(&x))?;
                }
            }
        }
    }
    let mut legend_done = [false; 3];
    for s in robots.values() {
        // Perceived obstacles about once a second, and every track's path.
        for (_, list) in s.tracks.iter().step_by(20) {
            for o in &list.obstacles {
                let series = chart
                    .draw_series(std::iter::once(PathElement::new(
                        circle_points(o.centre_odom_m, o.radius_m),
                        PERCEIVED_COLOUR.mix(0.35).stroke_width(1),
                    )))
                    .map_err(|x| e(&x))?;
                if !legend_done[0] {
                    legend_done[0] = true;
                    series.label("perceived obstacle (1 Hz)").legend(|(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], PERCEIVED_COLOUR)
                    });
                }
            }
        }
        let mut paths: BTreeMap<u64, Vec<(f64, f64)>> = BTreeMap::new();
        for (_, list) in &s.tracks {
            for o in &list.obstacles {
                paths
                    .entry(o.track_id)
                    .or_default()
                    .push((o.centre_odom_m[0], o.centre_odom_m[1]));
            }
        }
        for path in paths.into_values().filter(|p| p.len() > 1) {
            chart
                .draw_series(std::iter::once(PathElement::new(
                    path,
                    PERCEIVED_COLOUR.mix(0.8).stroke_width(1),
                )))
                .map_err(|x| e(&x))?;
        }
        for (mode, pts) in mode_runs(&s.truth) {
            let slot = usize::from(mode != DriveMode::Nominal) + 1;
            let series = chart
                .draw_series(LineSeries::new(pts, mode_colour(mode).stroke_width(3)))
                .map_err(|x| e(&x))?;
            if !legend_done[slot] {
                legend_done[slot] = true;
                let colour = mode_colour(mode);
                series
                    .label(format!("trajectory, {mode:?}"))
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(3))
                    });
            }
        }
        if let (Some(first), Some(last)) = (s.truth.first(), s.truth.last()) {
            chart
                .draw_series(std::iter::once(PathElement::new(
                    circle_points([first.x_m, first.y_m], first.radius_m),
                    GREEN.stroke_width(2),
                )))
                .map_err(|x| e(&x))?;
            chart
                .draw_series(std::iter::once(PathElement::new(
                    circle_points([last.x_m, last.y_m], last.radius_m),
                    BLACK.stroke_width(1),
                )))
                .map_err(|x| e(&x))?;
            let g = first.goal_m;
            chart
                .draw_series(std::iter::once(Cross::new(
                    (g[0], g[1]),
                    8,
                    RED.stroke_width(3),
                )))
                .map_err(|x| e(&x))?;
        }
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(|x| e(&x))?;
    Ok(())
}

/// One line of a time plot.
struct Series {
    name: String,
    colour: RGBColor,
    dashed: bool,
    points: Vec<(f64, f64)>,
}

fn series(
    name: impl Into<String>,
    colour: RGBColor,
    dashed: bool,
    points: Vec<(f64, f64)>,
) -> Series {
    Series {
        name: name.into(),
        colour,
        dashed,
        points,
    }
}

/// One line per robot of a ground-truth quantity over time (absent values leave gaps).
fn truth_lines(
    robots: &BTreeMap<String, RobotSeries>,
    what: &str,
    value: impl Fn(&TruthRecord) -> Option<f64>,
) -> Vec<Series> {
    robots
        .iter()
        .enumerate()
        .map(|(i, (id, s))| {
            let pts = s
                .truth
                .iter()
                .filter_map(|t| value(t).map(|v| (t.t_s, v)))
                .collect();
            series(format!("{id}: {what}"), robot_colour(i), false, pts)
        })
        .collect()
}

/// An input of a command: name, axis label, and how to read it.
type InputAxis = (&'static str, &'static str, fn(&Twist2) -> f64);

/// Samples further apart than this are not joined by a line, s.
const GAP_S: f64 = 0.15;

/// A time plot of several named series on one panel.
fn time_panel(
    area: &DrawingArea<SVGBackend, Shift>,
    title: &str,
    y_desc: &str,
    lines: &[Series],
    horizontal: Option<(f64, &str)>,
) -> Result<(), String> {
    let e = |x: &dyn std::fmt::Display| x.to_string();
    let all = lines.iter().flat_map(|s| s.points.iter());
    let (mut t1, mut y0, mut y1) = (1e-3f64, f64::INFINITY, f64::NEG_INFINITY);
    for &(t, y) in all {
        t1 = t1.max(t);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if let Some((h, _)) = horizontal {
        y0 = y0.min(h);
        y1 = y1.max(h);
    }
    if !(y0.is_finite() && y1.is_finite()) {
        (y0, y1) = (0.0, 1.0);
    }
    let pad = ((y1 - y0) * 0.08).max(1e-3);
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 16))
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t1, y0 - pad..y1 + pad)
        .map_err(|x| e(&x))?;
    chart
        .configure_mesh()
        .x_desc("t (s)")
        .y_desc(y_desc)
        .draw()
        .map_err(|x| e(&x))?;
    if let Some((h, label)) = horizontal {
        chart
            .draw_series(LineSeries::new([(0.0, h), (t1, h)], BLACK.stroke_width(1)))
            .map_err(|x| e(&x))?
            .label(label.to_owned())
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
    }
    for line in lines {
        let (name, colour, pts) = (&line.name, line.colour, &line.points);
        let style = if line.dashed {
            colour.mix(0.6).stroke_width(1)
        } else {
            colour.stroke_width(2)
        };
        // A gap in the data (no command during an outage) is a gap in the line.
        let mut segments: Vec<Vec<(f64, f64)>> = Vec::new();
        for &p in pts {
            match segments.last_mut() {
                Some(seg) if seg.last().is_some_and(|q| p.0 - q.0 <= GAP_S) => seg.push(p),
                _ => segments.push(vec![p]),
            }
        }
        for (k, seg) in segments.into_iter().enumerate() {
            let series = chart
                .draw_series(LineSeries::new(seg, style))
                .map_err(|x| e(&x))?;
            if k == 0 {
                series
                    .label(name.clone())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour));
            }
        }
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(|x| e(&x))?;
    Ok(())
}

pub(crate) fn svg_figure(
    path: &Path,
    size: (u32, u32),
    figure: &'static str,
    draw: impl FnOnce(&DrawingArea<SVGBackend, Shift>) -> Result<(), String>,
) -> Result<(), ReportError> {
    let root = SVGBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE)
        .map_err(|x| draw_err(figure)(x.to_string()))?;
    draw(&root).map_err(draw_err(figure))?;
    root.present()
        .map_err(|x| draw_err(figure)(x.to_string()))?;
    Ok(())
}

/// Writes the figures and summary.json of the recorded run into `dir`; the files written.
pub fn write_report(
    recording: &Path,
    dir: &Path,
    summary: &Summary,
    latency_budget_ms: Option<f64>,
) -> Result<Vec<PathBuf>, ReportError> {
    let file_err = |path: &Path, reason: String| ReportError::File {
        path: path.display().to_string(),
        reason,
    };
    let bytes = std::fs::read(recording).map_err(|e| file_err(recording, e.to_string()))?;
    let mut wanted = vec![topics::WORLD_OBSTACLES.to_owned()];
    for r in &summary.robots {
        wanted.extend([
            topics::truth(&r.id),
            topics::cmd(&r.id),
            topics::tracks(&r.id),
        ]);
    }
    let recorded = record::TopicMessages::read(&bytes, &wanted)?;
    let world = recorded.world()?;
    let mut robots: BTreeMap<String, RobotSeries> = BTreeMap::new();
    for r in &summary.robots {
        let truth = recorded
            .json::<TruthRecord>(&topics::truth(&r.id))?
            .into_iter()
            .map(|(_, t)| t)
            .collect();
        let secs = |ns: u64| ns as f64 * 1e-9;
        let commands = recorded
            .json::<CommandRecord>(&topics::cmd(&r.id))?
            .into_iter()
            .map(|(t, c)| (secs(t), c))
            .collect();
        let tracks = recorded
            .json::<ObstacleList>(&topics::tracks(&r.id))?
            .into_iter()
            .map(|(t, l)| (secs(t), l))
            .collect();
        robots.insert(
            r.id.clone(),
            RobotSeries {
                truth,
                commands,
                tracks,
            },
        );
    }
    let mut written = Vec::new();
    let path = dir.join("map.svg");
    let title = format!(
        "{}: {}",
        summary.scenario,
        if summary.passed { "passed" } else { "FAILED" }
    );
    svg_figure(&path, (800, 800), "map", |a| {
        draw_map(a, &world, &robots, &title)
    })?;
    written.push(path);

    let path = dir.join("barrier.svg");
    svg_figure(&path, (900, 600), "barrier", |a| {
        let panels = a.split_evenly((2, 1));
        let h: Vec<_> = robots
            .iter()
            .enumerate()
            .map(|(i, (id, s))| {
                let pts = s
                    .commands
                    .iter()
                    .filter_map(|(t, c)| c.min_barrier.map(|h| (*t, h)))
                    .collect();
                series(
                    format!("{id}: planner's min h"),
                    robot_colour(i),
                    false,
                    pts,
                )
            })
            .collect();
        time_panel(
            &panels[0],
            "smallest barrier value h over perceived obstacles (h >= 0 is safe)",
            "h (m^2)",
            &h,
            Some((0.0, "h = 0")),
        )?;
        let c = truth_lines(&robots, "true clearance", |t| t.clearance_m);
        time_panel(
            &panels[1],
            "true clearance to the nearest obstacle",
            "clearance (m)",
            &c,
            Some((0.0, "contact")),
        )
    })?;
    written.push(path);

    let path = dir.join("commands.svg");
    let shown: Vec<(&String, &RobotSeries)> = robots.iter().take(4).collect();
    svg_figure(
        &path,
        (900, 300 * 2 * shown.len().max(1) as u32),
        "commands",
        |a| {
            let panels = a.split_evenly((2 * shown.len().max(1), 1));
            for (k, (id, s)) in shown.iter().enumerate() {
                let holonomic = s
                    .commands
                    .iter()
                    .any(|(_, c)| c.velocity_base.vy_mps != 0.0 || c.nominal_base.vy_mps != 0.0);
                let inputs: [InputAxis; 2] = if holonomic {
                    [
                        ("vx", "vx (m/s)", |v| v.vx_mps),
                        ("vy", "vy (m/s)", |v| v.vy_mps),
                    ]
                } else {
                    [
                        ("v", "v (m/s)", |v| v.vx_mps),
                        ("omega", "omega (rad/s)", |v| v.omega_radps),
                    ]
                };
                for (j, (name, unit, get)) in inputs.iter().enumerate() {
                    let nominal = s
                        .commands
                        .iter()
                        .map(|(t, c)| (*t, get(&c.nominal_base)))
                        .collect();
                    let filtered = s
                        .commands
                        .iter()
                        .map(|(t, c)| (*t, get(&c.velocity_base)))
                        .collect();
                    let applied = s
                        .truth
                        .iter()
                        .map(|t| (t.t_s, get(&t.velocity_base)))
                        .collect();
                    time_panel(
                        &panels[2 * k + j],
                        &format!("{id}: {name}, nominal vs CBF-filtered"),
                        unit,
                        &[
                            series("nominal", BLACK, true, nominal),
                            series("filtered (planner)", NOMINAL_COLOUR, false, filtered),
                            series("applied (robot)", FALLBACK_COLOUR, true, applied),
                        ],
                        None,
                    )?;
                }
            }
            Ok(())
        },
    )?;
    written.push(path);

    let path = dir.join("modes.svg");
    let rows = robots.len().max(1);
    svg_figure(&path, (900, 80 + 40 * rows as u32), "modes", |a| {
        let e = |x: &dyn std::fmt::Display| x.to_string();
        let t1 = robots
            .values()
            .filter_map(|s| s.truth.last().map(|t| t.t_s))
            .fold(1e-3, f64::max);
        let names: Vec<&String> = robots.keys().collect();
        let mut chart = ChartBuilder::on(a)
            .caption(
                "who drives: planner (NOMINAL, blue) or onboard guard (FALLBACK, orange)",
                ("sans-serif", 16),
            )
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(80)
            .build_cartesian_2d(0.0..t1, 0.0..rows as f64)
            .map_err(|x| e(&x))?;
        chart
            .configure_mesh()
            .x_desc("t (s)")
            .y_labels(rows)
            .y_label_formatter(&|y| {
                names
                    .get(*y as usize)
                    .map_or(String::new(), |n| (*n).clone())
            })
            .disable_y_mesh()
            .draw()
            .map_err(|x| e(&x))?;
        for (row, s) in robots.values().enumerate() {
            let y = row as f64;
            let bars = s.truth.windows(2).map(|w| {
                Rectangle::new(
                    [(w[0].t_s, y + 0.15), (w[1].t_s, y + 0.85)],
                    mode_colour(w[0].mode).filled(),
                )
            });
            chart.draw_series(bars).map_err(|x| e(&x))?;
        }
        Ok(())
    })?;
    written.push(path);

    let path = dir.join("latency.svg");
    svg_figure(&path, (900, 400), "latency", |a| {
        let lines = truth_lines(&robots, "command age", |t| t.command_age_ms);
        time_panel(
            a,
            "link latency: age of the applied command's sensor stamp",
            "ms",
            &lines,
            latency_budget_ms.map(|b| (b, "latency budget")),
        )
    })?;
    written.push(path);

    let path = dir.join("summary.json");
    let text = serde_json::to_string_pretty(summary).map_err(|e| file_err(&path, e.to_string()))?;
    std::fs::write(&path, text).map_err(|e| file_err(&path, e.to_string()))?;
    written.push(path);
    Ok(written)
}
