//! Whether this frame's rays passed through a place: the evidence that something believed
//! there (a mover coasting on its last velocity) is not there.

use super::Circle;

/// Rays that must pass through a place before it counts as seen empty.
pub const MIN_RAYS_THROUGH: usize = 6;

/// Returns at most this high above the base frame's floor are floor, not something standing
/// there, metres.
const FLOOR_Z_M: f64 = 0.1;

/// Only rays this near the circle's centre line count: its rim may be a sliver of what is
/// there (a wrapping circle is larger than the body it wraps).
const CORE_SHARE: f64 = 0.7;

/// Whether the lidar at `sensor_base` (base frame, metres) saw through the upright cylinder
/// over `circle_base` (base frame) from the floor to `top_m`: at least [`MIN_RAYS_THROUGH`]
/// rays crossed its core below its top and ended beyond it (or on the floor inside it),
/// and no more than a quarter as many ended on something standing inside it.
///
/// A ray crossing the cylinder above `top_m` says nothing of what is lower, so something
/// low in the blind zone of a high lidar is never seen through.
pub fn seen_through(
    points_base: &[[f64; 3]],
    sensor_base: [f64; 3],
    circle_base: &Circle,
    top_m: f64,
) -> bool {
    let (cx, cy) = (
        circle_base.cx - sensor_base[0],
        circle_base.cy - sensor_base[1],
    );
    let r = circle_base.r;
    let d = cx.hypot(cy);
    if !(d.is_finite() && r.is_finite() && top_m.is_finite()) || d <= r || r <= 0.0 {
        return false;
    }
    let core = CORE_SHARE * r;
    let (mut through, mut inside) = (0usize, 0usize);
    for p in points_base {
        let Some(Ray {
            range,
            dz,
            along,
            off,
        }) = Ray::to(p, sensor_base, [cx, cy])
        else {
            continue;
        };
        if along <= 0.0 || off > core {
            continue;
        }
        let half_chord = (r * r - off * off).sqrt();
        let (enter, leave) = (along - half_chord, along + half_chord);
        if range < enter {
            // Stopped in front: what is behind is hidden.
            continue;
        }
        let height_at = |s: f64| sensor_base[2] + dz * (s / range);
        if range <= leave && p[2] > FLOOR_Z_M {
            inside += 1;
        } else if height_at(enter).max(height_at(leave.min(range))) <= top_m {
            through += 1;
        }
    }
    through >= MIN_RAYS_THROUGH && 4 * inside <= through
}

/// How far from `centre_base` (base frame) an upright object up to `top_m` tall can reach by
/// this frame's rays, at most `r_max`: the least distance from it of a ray that went past,
/// one that crossed its place between the floor and `top_m` and ended beyond the disc of
/// `r_max` about it. A lidar's silhouette can hide up to one azimuth step beyond its outermost
/// returns; a ray beside a small object says how much less it is there.
pub fn passing_rays_allow(
    points_base: &[[f64; 3]],
    sensor_base: [f64; 3],
    centre_base: [f64; 2],
    r_max: f64,
    top_m: f64,
) -> f64 {
    let (cx, cy) = (
        centre_base[0] - sensor_base[0],
        centre_base[1] - sensor_base[1],
    );
    if !(cx.hypot(cy) > r_max && r_max > 0.0 && top_m.is_finite()) {
        return r_max;
    }
    let mut allow = r_max;
    for p in points_base {
        let Some(Ray {
            range,
            dz,
            along,
            off,
        }) = Ray::to(p, sensor_base, [cx, cy])
        else {
            continue;
        };
        if along <= 0.0 || off.is_nan() || off >= allow {
            continue;
        }
        // Past the whole disc, at a height the object would have stopped it.
        let leave = along + (r_max * r_max - off * off).max(0.0).sqrt();
        let height = sensor_base[2] + dz * (along / range);
        if range > leave && height > FLOOR_Z_M && height <= top_m {
            allow = off;
        }
    }
    allow
}

/// A ray from the sensor to one return, against a place `to_place` from the sensor (x-y).
struct Ray {
    /// The return's horizontal range, metres.
    range: f64,
    /// Its height over the sensor's, metres.
    dz: f64,
    /// How far along the ray the place lies, and how far off it, metres.
    along: f64,
    off: f64,
}

impl Ray {
    /// None for a return without a finite horizontal direction.
    fn to(p: &[f64; 3], sensor: [f64; 3], [cx, cy]: [f64; 2]) -> Option<Self> {
        let (dx, dy, dz) = (p[0] - sensor[0], p[1] - sensor[1], p[2] - sensor[2]);
        let range = dx.hypot(dy);
        if !(range.is_finite() && dz.is_finite()) || range < 1e-6 {
            return None;
        }
        Some(Self {
            range,
            dz,
            along: (dx * cx + dy * cy) / range,
            off: (dx * cy - dy * cx).abs() / range,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fan of rays from a lidar 1.2 m up to a wall at x = 3 m (1 m tall returns spread
    /// from 0.1 to 1.0 m), every half degree over +-20 degrees.
    fn wall_at_3m() -> Vec<[f64; 3]> {
        let mut points = Vec::new();
        for i in -40..=40 {
            let a = (i as f64 * 0.5).to_radians();
            for z in [0.1, 0.4, 0.7, 1.0] {
                points.push([3.0, 3.0 * a.tan(), z]);
            }
        }
        points
    }

    const SENSOR: [f64; 3] = [0.0, 0.0, 1.2];

    #[test]
    fn rays_ending_on_a_wall_behind_a_place_see_it_empty() {
        let place = Circle {
            cx: 1.5,
            cy: 0.0,
            r: 0.25,
        };
        assert!(seen_through(&wall_at_3m(), SENSOR, &place, 1.7));
    }

    #[test]
    fn a_person_standing_there_is_not_seen_through() {
        let mut points = wall_at_3m();
        // The person's front, 0.2 m across at x = 1.3 m, shadows the wall behind it.
        points.retain(|p| (p[1] / p[0]).abs() > 0.1 / 1.3);
        for i in -10..=10 {
            for z in [0.3, 0.8, 1.3] {
                points.push([1.3, i as f64 * 0.01, z]);
            }
        }
        let place = Circle {
            cx: 1.5,
            cy: 0.0,
            r: 0.25,
        };
        assert!(!seen_through(&points, SENSOR, &place, 1.7));
    }

    #[test]
    fn a_low_thing_under_the_rays_is_not_seen_through() {
        // Rays to the wall pass 1.5 m out at 0.65 m and higher: a 0.3 m box there is not
        // in their way.
        let place = Circle {
            cx: 1.5,
            cy: 0.0,
            r: 0.25,
        };
        assert!(!seen_through(&wall_at_3m(), SENSOR, &place, 0.3));
    }

    #[test]
    fn a_place_beside_the_rays_or_beyond_the_returns_is_not_judged() {
        let beside = Circle {
            cx: 1.5,
            cy: 2.0,
            r: 0.25,
        };
        assert!(!seen_through(&wall_at_3m(), SENSOR, &beside, 1.7));
        let beyond = Circle {
            cx: 4.0,
            cy: 0.0,
            r: 0.25,
        };
        assert!(!seen_through(&wall_at_3m(), SENSOR, &beyond, 1.7));
        let around_the_sensor = Circle {
            cx: 0.1,
            cy: 0.0,
            r: 0.25,
        };
        assert!(!seen_through(
            &wall_at_3m(),
            SENSOR,
            &around_the_sensor,
            1.7
        ));
    }

    /// Contract: rays that pass beside a thin pole and end on the wall behind it bound its
    /// outline to the nearest of them; a ray over its top or one stopped in front says
    /// nothing, and with no ray past the bound is what was asked.
    #[test]
    fn the_rays_past_a_thin_pole_bound_its_outline() {
        let sensor = [0.0, 0.0, 1.2];
        // A 0.06 m pole 1 m tall at (2, 0); rays every 3 degrees at 0.5 m height at 2 m,
        // to a wall at x = 4 (or the pole's face where they hit it).
        let mut points = Vec::new();
        for i in -5..=5 {
            let a = (f64::from(i) * 3.0 + 0.5).to_radians();
            let (dx, dy) = (a.cos(), a.sin());
            let off = (2.0 * dy).abs();
            let range = if off < 0.03 { 1.97 } else { 4.0 / dx };
            let z = 1.2 - 0.7 * range / 2.0;
            points.push([range * dx, range * dy, z]);
        }
        let allow = passing_rays_allow(&points, sensor, [2.0, 0.0], 0.2, 1.0);
        // The ray at 0.5 degrees hits it; the nearest passing one is at -2.5 degrees.
        assert!(
            (allow - 2.0 * 2.5f64.to_radians().sin()).abs() < 0.002,
            "{allow}"
        );
        // Below the rays' height there (0.5 m): they pass over it and bound nothing.
        assert_eq!(
            passing_rays_allow(&points, sensor, [2.0, 0.0], 0.2, 0.4),
            0.2
        );
        // Nothing passes: the bound stands.
        assert_eq!(passing_rays_allow(&[], sensor, [2.0, 0.0], 0.2, 1.0), 0.2);
    }
}
