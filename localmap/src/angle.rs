//! Bearings without `atan2`'s cost: a polynomial arctangent (error under 2e-5 rad) and
//! the sector index of a direction, used for every return of every frame.

use std::f32::consts::{FRAC_PI_2, PI, TAU};

/// atan2(y, x) in (-pi, pi], within 2e-5 rad (f32).
#[inline]
pub fn fast_atan2(y: f32, x: f32) -> f32 {
    // Selects, not branches: the loop over a frame's returns vectorises.
    let (ax, ay) = (x.abs(), y.abs());
    let steep = ax < ay;
    let (lo, hi) = if steep { (ax, ay) } else { (ay, ax) };
    // At the origin lo = hi = 0 and the ratio is 0 / tiny = 0.
    let a = lo / if hi > 0.0 { hi } else { f32::MIN_POSITIVE };
    let s = a * a;
    let mut r =
        a * (0.999_866 + s * (-0.330_299_5 + s * (0.180_141 + s * (-0.085_133 + s * 0.020_835_1))));
    r = if steep { FRAC_PI_2 - r } else { r };
    r = if x < 0.0 { PI - r } else { r };
    if y < 0.0 {
        -r
    } else {
        r
    }
}

/// The sector (of `sectors` equal ones, sector 0 starting at -pi) holding direction (x, y).
#[inline]
pub fn sector_of(y: f32, x: f32, sectors: usize) -> usize {
    let a = fast_atan2(y, x) + PI;
    ((a * (sectors as f32 / TAU)) as usize).min(sectors - 1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn fast_atan2_is_within_2e5_rad_of_atan2(y in -100.0f32..100.0, x in -100.0f32..100.0) {
            prop_assume!(x != 0.0 || y != 0.0);
            let err = (fast_atan2(y, x) - y.atan2(x)).abs();
            // Both ends of the cut at pi are the same direction.
            let err = err.min((err - TAU).abs());
            prop_assert!(err < 2e-5, "{y} {x}: {err}");
        }

        #[test]
        fn sectors_are_in_range_and_follow_the_angle(y in -10.0f32..10.0, x in -10.0f32..10.0) {
            let s = sector_of(y, x, 72);
            prop_assert!(s < 72);
            let centre = -PI + (s as f32 + 0.5) * TAU / 72.0;
            let d = (y.atan2(x) - centre).abs();
            prop_assert!(d.min(TAU - d) <= TAU / 144.0 + 1e-4);
        }
    }

    #[test]
    fn axes() {
        assert_eq!(fast_atan2(0.0, 1.0), 0.0);
        assert!((fast_atan2(1.0, 0.0) - FRAC_PI_2).abs() < 1e-6);
        assert!((fast_atan2(0.0, -1.0) - PI).abs() < 1e-6);
        assert_eq!(fast_atan2(0.0, 0.0), 0.0);
    }
}
