//! What a frame tells about the lidar that took it: its azimuth step, measured from the
//! bearings of the returns of its fullest layer, so no setting has to repeat the sensor.

/// Returns whose elevations agree within this fall in one layer, radians (0.1 deg).
const LAYER_RAD: f64 = 0.1 * std::f64::consts::PI / 180.0;
/// Fewer returns in the fullest layer than this say nothing about the step.
pub const MIN_LAYER_POINTS: usize = 24;

/// The lidar's azimuth step in radians: the median gap between neighbouring bearings of the
/// layer (returns at one elevation, lidar frame) holding the most returns. None when no
/// layer has [`MIN_LAYER_POINTS`] finite returns with distinct bearings. Gaps where no
/// return came back are steps missed, not steps: the median keeps them out as long as most
/// of the layer came back. A lidar without layers (non-repetitive patterns) gives the median
/// spacing of the returns of its most common elevation.
pub fn azimuth_step_rad(points_lidar: &[[f32; 3]]) -> Option<f64> {
    let mut by_layer: std::collections::HashMap<i64, Vec<f64>> = Default::default();
    for p in points_lidar {
        let [x, y, z] = p.map(f64::from);
        let planar = x.hypot(y);
        if !(planar.is_finite() && z.is_finite()) || planar < 1e-6 {
            continue;
        }
        let layer = (z.atan2(planar) / LAYER_RAD).round() as i64;
        by_layer.entry(layer).or_default().push(y.atan2(x));
    }
    // The fullest layer; ties to the lowest key, so the answer does not depend on the map's
    // order.
    let (_, mut bearings) = by_layer
        .into_iter()
        .max_by(|(ka, a), (kb, b)| a.len().cmp(&b.len()).then(kb.cmp(ka)))?;
    if bearings.len() < MIN_LAYER_POINTS {
        return None;
    }
    bearings.sort_by(f64::total_cmp);
    let mut gaps: Vec<f64> = bearings
        .windows(2)
        .map(|w| w[1] - w[0])
        .filter(|g| *g > 1e-6)
        .collect();
    if gaps.len() + 1 < MIN_LAYER_POINTS {
        return None;
    }
    gaps.sort_by(f64::total_cmp);
    Some(gaps[gaps.len() / 2])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A ring lidar: `layers` elevations (deg), returns every `step_deg` at `range_m`, but
    /// for the bearings `missing` says no return came back from.
    fn ring(layers: &[f64], step_deg: f64, missing: impl Fn(usize) -> bool) -> Vec<[f32; 3]> {
        let n = (360.0 / step_deg).round() as usize;
        let mut points = Vec::new();
        for e in layers {
            for k in (0..n).filter(|k| !missing(*k)) {
                let (a, e) = ((k as f64 * step_deg).to_radians(), e.to_radians());
                let r = 3.0 + 0.01 * (k % 7) as f64;
                points.push([
                    (r * e.cos() * a.cos()) as f32,
                    (r * e.cos() * a.sin()) as f32,
                    (r * e.sin()) as f32,
                ]);
            }
        }
        points
    }

    #[test]
    fn the_step_of_the_humanoid_and_the_car_lidar_is_read_from_the_bearings() {
        let humanoid: Vec<f64> = (0..16).map(|i| -31.0 + 2.0 * i as f64).collect();
        let step = azimuth_step_rad(&ring(&humanoid, 3.0, |_| false)).unwrap();
        assert!(
            (step.to_degrees() - 3.0).abs() < 0.01,
            "{}",
            step.to_degrees()
        );
        let car = ring(&[-2.0, 0.0, 2.0], 1.0, |_| false);
        let step = azimuth_step_rad(&car).unwrap();
        assert!(
            (step.to_degrees() - 1.0).abs() < 0.01,
            "{}",
            step.to_degrees()
        );
    }

    #[test]
    fn missing_returns_do_not_widen_the_step_while_most_came_back() {
        // A third of the bearings gave nothing back (open sky), in runs.
        let step = azimuth_step_rad(&ring(&[0.0], 1.0, |k| k % 30 < 10)).unwrap();
        assert!(
            (step.to_degrees() - 1.0).abs() < 0.01,
            "{}",
            step.to_degrees()
        );
    }

    #[test]
    fn too_few_returns_or_garbage_say_nothing() {
        assert_eq!(azimuth_step_rad(&[]), None);
        assert_eq!(azimuth_step_rad(&ring(&[0.0], 30.0, |_| false)), None);
        let garbage = vec![[f32::NAN, 1.0, 0.0]; 100];
        assert_eq!(azimuth_step_rad(&garbage), None);
        // Every return on one bearing: no gap to measure.
        assert_eq!(azimuth_step_rad(&vec![[1.0, 0.0, 0.0]; 100]), None);
    }
}
