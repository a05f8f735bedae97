//! Checks of single fields of the scenario format, for serde's `deserialize_with`: each names
//! what a value must be when it is not.

use serde::{Deserialize, Deserializer};

pub(crate) fn non_negative_opt<'de, D: Deserializer<'de>>(d: D) -> Result<Option<f64>, D::Error> {
    non_negative(d).map(Some)
}

pub(crate) fn non_negative<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    let v = f64::deserialize(d)?;
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        Err(serde::de::Error::custom(format!(
            "must be a number >= 0, got {v}"
        )))
    }
}

pub(crate) fn positive<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    let v = f64::deserialize(d)?;
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(serde::de::Error::custom(format!(
            "must be a number > 0, got {v}"
        )))
    }
}

pub(crate) fn finite<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    let v = f64::deserialize(d)?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(serde::de::Error::custom(format!(
            "must be a finite number, got {v}"
        )))
    }
}

pub(crate) fn positive_opt<'de, D: Deserializer<'de>>(d: D) -> Result<Option<f64>, D::Error> {
    positive(d).map(Some)
}

pub(crate) fn finite_pair<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 2], D::Error> {
    let v = <[f64; 2]>::deserialize(d)?;
    if v.iter().all(|x| x.is_finite()) {
        Ok(v)
    } else {
        Err(serde::de::Error::custom(format!(
            "must be two finite numbers, got {v:?}"
        )))
    }
}

pub(crate) fn positive_pair<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 2], D::Error> {
    let v = <[f64; 2]>::deserialize(d)?;
    if v.iter().all(|x| x.is_finite() && *x > 0.0) {
        Ok(v)
    } else {
        Err(serde::de::Error::custom(format!(
            "must be two numbers > 0, got {v:?}"
        )))
    }
}

pub(crate) fn positive_pair_opt<'de, D: Deserializer<'de>>(
    d: D,
) -> Result<Option<[f64; 2]>, D::Error> {
    positive_pair(d).map(Some)
}

pub(crate) fn waypoints<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<[f64; 3]>, D::Error> {
    let v = Vec::<[f64; 3]>::deserialize(d)?;
    if !v.iter().flatten().all(|x| x.is_finite()) {
        return Err(serde::de::Error::custom(
            "waypoints must be finite [t_s, x, y] triples",
        ));
    }
    if v.windows(2).any(|w| w[1][0] <= w[0][0]) {
        return Err(serde::de::Error::custom("waypoint times must increase"));
    }
    Ok(v)
}

pub(crate) fn robot_id<'de, D: Deserializer<'de>>(d: D) -> Result<protocol::RobotId, D::Error> {
    let s = String::deserialize(d)?;
    protocol::RobotId::new(&s).map_err(serde::de::Error::custom)
}
