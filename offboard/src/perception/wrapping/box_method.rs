//! The box method of the reference experiments: the centre of the cluster's x-y bounding
//! box, radius to a corner. It over-estimates obstacles seen whole and under-estimates
//! obstacles seen from one side.

use crate::perception::Circle;

/// The box-method circle of x-y points: bounding-box centre, radius to a corner.
pub fn box_circle(points: &[[f64; 2]]) -> Circle {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    // Plain comparisons (NaN never wins, as with `f64::min`): they vectorise.
    for p in points {
        for k in 0..2 {
            lo[k] = if p[k] < lo[k] { p[k] } else { lo[k] };
            hi[k] = if p[k] > hi[k] { p[k] } else { hi[k] };
        }
    }
    let (cx, cy) = ((lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0);
    Circle {
        cx,
        cy,
        r: ((hi[0] - cx).powi(2) + (hi[1] - cy).powi(2)).sqrt(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_box_circle_reaches_the_corners() {
        let c = box_circle(&[[0.0, 0.0], [2.0, 1.0], [1.0, 0.5], [0.5, 1.0]]);
        assert_eq!((c.cx, c.cy), (1.0, 0.5));
        assert!((c.r - 1.25f64.sqrt()).abs() < 1e-15, "{c:?}");
    }
}
