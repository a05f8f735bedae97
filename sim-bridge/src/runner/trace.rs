//! `--trace FILE.csv`: every robot's pose, applied velocity, mode and clearance per tick.
//! A write error stops the trace (logged once) and never the run.

use super::sim_robot::SimRobot;
use super::RunError;
use protocol::DriveMode;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

/// The CSV trace, if one was asked for.
pub(super) struct Trace {
    out: Option<BufWriter<File>>,
}

impl Trace {
    /// Creates the file at `path` and writes the header; no trace without a path.
    pub(super) fn create(path: Option<&Path>) -> Result<Self, RunError> {
        let Some(path) = path else {
            return Ok(Self { out: None });
        };
        let setup = |e: std::io::Error| RunError::Setup(format!("{}: {e}", path.display()));
        let mut file = BufWriter::new(File::create(path).map_err(setup)?);
        file.write_all(b"t_s,robot,x_m,y_m,yaw_rad,vx_mps,vy_mps,omega_radps,mode,clearance_m\n")
            .map_err(setup)?;
        Ok(Self { out: Some(file) })
    }

    /// One line per robot present at `t_s`, with the mode of the tick that led here.
    pub(super) fn write_tick(&mut self, t_s: f64, robots: &[SimRobot], modes: &[DriveMode]) {
        let Some(out) = self.out.as_mut() else {
            return;
        };
        for (r, mode) in robots.iter().zip(modes).filter(|(r, _)| r.link.is_some()) {
            let v = r.velocity_base;
            let line = format!(
                "{t_s:.3},{},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{mode:?},{:.4}\n",
                r.spec.id,
                r.position[0],
                r.position[1],
                r.yaw_rad,
                v.vx_mps,
                v.vy_mps,
                v.omega_radps,
                r.clearance_m
            );
            if let Err(e) = out.write_all(line.as_bytes()) {
                tracing::warn!(error = %e, "trace write failed; tracing stops");
                self.out = None;
                return;
            }
        }
    }
}
