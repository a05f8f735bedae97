//! `batch --report DIR`: a campaign drawn as SVG with plotters (histograms of minimum
//! clearance, time to goal and fallback time; failures by scenario and by cause) plus the
//! JSON aggregate, so a user can look instead of read.

use crate::batch::{BatchReport, TrialFigures};
use crate::report::{svg_figure, ReportError};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

const BINS: usize = 30;

/// Writes the figures and `aggregate.json` of `report` into `dir`; the files written.
pub fn write_campaign_report(
    report: &BatchReport,
    dir: &Path,
) -> Result<Vec<PathBuf>, ReportError> {
    let file_err = |path: &Path| {
        let path = path.display().to_string();
        move |e: std::io::Error| ReportError::File {
            path,
            reason: e.to_string(),
        }
    };
    std::fs::create_dir_all(dir).map_err(file_err(dir))?;
    let mut written = Vec::new();
    let figures = &report.trial_figures;
    let histograms: [(&str, &'static str, &str, Vec<f64>); 3] = [
        (
            "min_clearance.svg",
            "minimum clearance per trial",
            "min clearance (m), < 0: contact",
            figures.iter().filter_map(|t| t.min_clearance_m).collect(),
        ),
        (
            "time_to_goal.svg",
            "time to goal per trial (trials that got there)",
            "time to goal (s)",
            figures.iter().filter_map(|t| t.time_to_goal_s).collect(),
        ),
        (
            "fallback_time.svg",
            "time the onboard guard drove, per trial",
            "fallback time (s)",
            figures.iter().map(|t| t.fallback_time_s).collect(),
        ),
    ];
    for (name, title, x_desc, values) in histograms {
        let path = dir.join(name);
        svg_figure(&path, (800, 450), title, |area| {
            histogram(area, title, x_desc, &values)
        })?;
        written.push(path);
    }
    let path = dir.join("failures.svg");
    svg_figure(&path, (900, 700), "failures", |area| {
        failures(area, figures)
    })?;
    written.push(path);
    let path = dir.join("aggregate.json");
    let json = serde_json::to_string_pretty(report).map_err(|e| ReportError::File {
        path: path.display().to_string(),
        reason: e.to_string(),
    })?;
    std::fs::write(&path, json).map_err(file_err(&path))?;
    written.push(path);
    Ok(written)
}

/// Counts of `values` in `BINS` equal bins over their range: (bin start, width, count).
pub fn bins(values: &[f64]) -> Vec<(f64, f64, u32)> {
    let finite: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    let (lo, hi) = finite
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(*v), b.max(*v))
        });
    if finite.is_empty() {
        return Vec::new();
    }
    let width = ((hi - lo) / BINS as f64).max(1e-3);
    let mut counts = vec![0u32; BINS];
    for v in finite {
        counts[(((v - lo) / width) as usize).min(BINS - 1)] += 1;
    }
    counts
        .into_iter()
        .enumerate()
        .map(|(i, c)| (lo + i as f64 * width, width, c))
        .collect()
}

fn histogram(
    area: &DrawingArea<SVGBackend, Shift>,
    title: &str,
    x_desc: &str,
    values: &[f64],
) -> Result<(), String> {
    let e = |x: &dyn std::fmt::Display| x.to_string();
    let b = bins(values);
    let (x0, x1) = match (b.first(), b.last()) {
        (Some(f), Some(l)) => (f.0, l.0 + l.1),
        _ => (0.0, 1.0),
    };
    let top = b.iter().map(|x| x.2).max().unwrap_or(1).max(1);
    let mut chart = ChartBuilder::on(area)
        .caption(
            format!("{title} ({} trials)", values.len()),
            ("sans-serif", 16),
        )
        .margin(8)
        .x_label_area_size(35)
        .y_label_area_size(50)
        .build_cartesian_2d(x0..x1, 0u32..top + top / 10 + 1)
        .map_err(|x| e(&x))?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc("trials")
        .draw()
        .map_err(|x| e(&x))?;
    chart
        .draw_series(b.iter().map(|&(start, width, count)| {
            // Below zero clearance is contact: drawn red.
            let colour = if start + width <= 0.0 && x_desc.contains("clearance") {
                RED
            } else {
                BLUE
            };
            Rectangle::new(
                [(start, 0), (start + width * 0.95, count)],
                colour.mix(0.7).filled(),
            )
        }))
        .map_err(|x| e(&x))?;
    Ok(())
}

fn failures(area: &DrawingArea<SVGBackend, Shift>, figures: &[TrialFigures]) -> Result<(), String> {
    let (upper, lower) = area.split_vertically(area.dim_in_pixel().1 / 2);
    let mut by_scenario: BTreeMap<String, u32> = BTreeMap::new();
    let mut by_cause: BTreeMap<String, u32> = BTreeMap::new();
    for t in figures {
        if let Some(cause) = &t.cause {
            let short = Path::new(&t.scenario)
                .iter()
                .rev()
                .take(2)
                .collect::<Vec<_>>()
                .into_iter()
                .rev()
                .map(|s| s.to_string_lossy())
                .collect::<Vec<_>>()
                .join("/");
            *by_scenario.entry(short).or_default() += 1;
            *by_cause.entry(cause.clone()).or_default() += 1;
        }
    }
    bars(&upper, "failed trials by scenario", &by_scenario)?;
    bars(&lower, "failed trials by cause", &by_cause)
}

fn bars(
    area: &DrawingArea<SVGBackend, Shift>,
    title: &str,
    counts: &BTreeMap<String, u32>,
) -> Result<(), String> {
    let e = |x: &dyn std::fmt::Display| x.to_string();
    let labels: Vec<&String> = counts.keys().collect();
    let top = counts.values().copied().max().unwrap_or(1).max(1);
    let n = labels.len().max(1) as u32;
    let mut chart = ChartBuilder::on(area)
        .caption(
            format!("{title} ({} in all)", counts.values().sum::<u32>()),
            ("sans-serif", 16),
        )
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(220)
        .build_cartesian_2d(0u32..top + 1, 0u32..n)
        .map_err(|x| e(&x))?;
    chart
        .configure_mesh()
        .disable_y_mesh()
        .y_labels(n as usize)
        .y_label_formatter(&|i| {
            labels
                .get(*i as usize)
                .map_or(String::new(), |s| s.to_string())
        })
        .x_desc("trials")
        .draw()
        .map_err(|x| e(&x))?;
    chart
        .draw_series(counts.values().enumerate().map(|(i, &c)| {
            Rectangle::new([(0, i as u32), (c, i as u32 + 1)], RED.mix(0.6).filled())
        }))
        .map_err(|x| e(&x))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bins_count_every_finite_value_once() {
        let values = [0.0, 0.1, 0.2, 0.95, 1.0, f64::NAN];
        let b = bins(&values);
        assert_eq!(b.len(), BINS);
        assert_eq!(b.iter().map(|x| x.2).sum::<u32>(), 5);
        assert_eq!(b[0].2, 1);
        assert_eq!((b[BINS - 2].2, b[BINS - 1].2), (1, 1));
        assert!(bins(&[]).is_empty());
    }
}
