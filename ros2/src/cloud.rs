//! PointCloud2 to the agent's points: x, y, z read at their own offsets, whatever the
//! point layout, datatype (float32 or float64) and byte order; NaN and infinite returns skipped.

use crate::msgs::{CloudView, PointCloud2, PointField};

/// Why a cloud gave no points.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CloudError {
    /// The cloud has no field of this name.
    #[error("no field {0:?} (the cloud has {1})")]
    MissingField(&'static str, String),
    /// x, y or z is not float32 or float64, or has count 0.
    #[error("field {0:?} has datatype {1} count {2}; x, y and z must be float32 or float64")]
    UnsupportedField(&'static str, u8, u32),
    /// A field does not fit in a point, or the rows do not fit in the data.
    #[error("layout does not fit: {0}")]
    Layout(String),
    /// More points than the agent sends in one frame.
    #[error("{points} points, over the limit of {limit}")]
    TooManyPoints { points: usize, limit: usize },
}

/// Points of one cloud, in the cloud's frame, metres.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CloudPoints {
    pub points_m: Vec<[f32; 3]>,
    /// Returns skipped: a coordinate NaN or infinite (no return).
    pub skipped_invalid: usize,
}

#[derive(Clone, Copy)]
struct Coordinate {
    offset: usize,
    float64: bool,
}

fn coordinate(fields: &[PointField], name: &'static str) -> Result<Coordinate, CloudError> {
    let field = fields.iter().find(|f| f.name == name).ok_or_else(|| {
        let names: Vec<&str> = fields.iter().map(|f| f.name.as_str()).collect();
        CloudError::MissingField(name, format!("{names:?}"))
    })?;
    let float64 = match field.datatype {
        PointField::FLOAT32 => false,
        PointField::FLOAT64 => true,
        other => return Err(CloudError::UnsupportedField(name, other, field.count)),
    };
    if field.count == 0 {
        return Err(CloudError::UnsupportedField(name, field.datatype, 0));
    }
    Ok(Coordinate {
        offset: field.offset as usize,
        float64,
    })
}

fn read(point: &[u8], c: Coordinate, big_endian: bool) -> f64 {
    // The layout was checked: every coordinate lies inside the point.
    if c.float64 {
        let b: [u8; 8] = point[c.offset..c.offset + 8].try_into().unwrap_or([0; 8]);
        if big_endian {
            f64::from_be_bytes(b)
        } else {
            f64::from_le_bytes(b)
        }
    } else {
        let b: [u8; 4] = point[c.offset..c.offset + 4].try_into().unwrap_or([0; 4]);
        f64::from(if big_endian {
            f32::from_be_bytes(b)
        } else {
            f32::from_le_bytes(b)
        })
    }
}

/// The cloud's x, y, z, at most `max_points` of them (float32, as the agent sends them).
pub fn points(cloud: &PointCloud2, max_points: usize) -> Result<CloudPoints, CloudError> {
    points_of(&cloud.view(), max_points)
}

/// [`points`] of a view.
pub fn points_of(cloud: &CloudView<'_>, max_points: usize) -> Result<CloudPoints, CloudError> {
    let (points_m, skipped_invalid) = collect(cloud, max_points, |p| p.map(|v| v as f32))?;
    Ok(CloudPoints {
        points_m,
        skipped_invalid,
    })
}

/// The cloud's x, y, z at full precision, and how many invalid returns were skipped.
pub fn points_f64(
    cloud: &PointCloud2,
    max_points: usize,
) -> Result<(Vec<[f64; 3]>, usize), CloudError> {
    collect(&cloud.view(), max_points, |p| p)
}

/// Checks the layout, then converts each finite return; returns them and the skipped count.
fn collect<T>(
    cloud: &CloudView<'_>,
    max_points: usize,
    convert: impl Fn([f64; 3]) -> T,
) -> Result<(Vec<T>, usize), CloudError> {
    let xyz = [
        coordinate(cloud.fields, "x")?,
        coordinate(cloud.fields, "y")?,
        coordinate(cloud.fields, "z")?,
    ];
    let step = cloud.point_step as usize;
    for (c, name) in xyz.iter().zip(["x", "y", "z"]) {
        let end = c.offset + if c.float64 { 8 } else { 4 };
        if end > step {
            return Err(CloudError::Layout(format!(
                "field {name} ends at byte {end}, past point_step {step}"
            )));
        }
    }
    let (width, height) = (cloud.width as usize, cloud.height as usize);
    let row_step = cloud.row_step as usize;
    let total = width.saturating_mul(height);
    if total > max_points {
        return Err(CloudError::TooManyPoints {
            points: total,
            limit: max_points,
        });
    }
    if total == 0 {
        return Ok((Vec::new(), 0));
    }
    if step == 0
        || width.saturating_mul(step) > row_step
        || row_step.saturating_mul(height) > cloud.data.len()
    {
        return Err(CloudError::Layout(format!(
            "{height} rows of {width} points, point_step {step}, row_step {row_step}: {} bytes needed, {} given",
            row_step.saturating_mul(height),
            cloud.data.len()
        )));
    }
    let mut out = Vec::with_capacity(total);
    let mut skipped = 0;
    let big = cloud.is_bigendian;
    // Most drivers send little-endian float32 x, y, z: a loop without the per-coordinate
    // choices reads them about twice as fast.
    let plain_f32 = !big && xyz.iter().all(|c| !c.float64);
    let offsets = xyz.map(|c| c.offset);
    for row in 0..height {
        let row_bytes = &cloud.data[row * row_step..row * row_step + width * step];
        for point in row_bytes.chunks_exact(step) {
            let [x, y, z] = if plain_f32 {
                offsets.map(|o| f64::from(f32_le(point, o)))
            } else {
                xyz.map(|c| read(point, c, big))
            };
            if x.is_finite() && y.is_finite() && z.is_finite() {
                out.push(convert([x, y, z]));
            } else {
                skipped += 1;
            }
        }
    }
    Ok((out, skipped))
}

fn f32_le(point: &[u8], offset: usize) -> f32 {
    // The layout was checked: the coordinate lies inside the point.
    let b: [u8; 4] = point[offset..offset + 4].try_into().unwrap_or([0; 4]);
    f32::from_le_bytes(b)
}

/// A cloud of `points` as float32 x, y, z (and a float32 intensity after them), little
/// endian, one row: what most lidar drivers publish. For tests, benches and the simulator.
pub fn xyzi_cloud(points: &[[f32; 3]], frame_id: &str) -> PointCloud2 {
    let field = |name: &str, offset| PointField {
        name: name.into(),
        offset,
        datatype: PointField::FLOAT32,
        count: 1,
    };
    let mut data = Vec::with_capacity(points.len() * 16);
    for p in points {
        for v in [p[0], p[1], p[2], 100.0] {
            data.extend_from_slice(&v.to_le_bytes());
        }
    }
    PointCloud2 {
        header: crate::msgs::Header {
            stamp: Default::default(),
            frame_id: frame_id.into(),
        },
        height: 1,
        width: points.len() as u32,
        fields: vec![
            field("x", 0),
            field("y", 4),
            field("z", 8),
            field("intensity", 12),
        ],
        is_bigendian: false,
        point_step: 16,
        row_step: 16 * points.len() as u32,
        data: serde_bytes::ByteBuf::from(data),
        is_dense: true,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A cloud laid out as asked: fields in `order` (each x, y, z float64 or not), `pad`
    /// bytes after each point, `height` rows, `big` endian.
    fn laid_out(
        pts: &[[f32; 3]],
        order: [usize; 3],
        float64: [bool; 3],
        pad: usize,
        height: usize,
        big: bool,
    ) -> PointCloud2 {
        let names = ["x", "y", "z"];
        let mut offsets = [0usize; 3];
        let mut at = 2; // a leading u16 ring field
        for &k in &order {
            offsets[k] = at;
            at += if float64[k] { 8 } else { 4 };
        }
        let step = at + pad;
        let width = pts.len() / height;
        let mut data = vec![0u8; step * width * height];
        for (i, p) in pts.iter().take(width * height).enumerate() {
            let base = i * step;
            for k in 0..3 {
                let o = base + offsets[k];
                if float64[k] {
                    let v = f64::from(p[k]);
                    let b = if big {
                        v.to_be_bytes()
                    } else {
                        v.to_le_bytes()
                    };
                    data[o..o + 8].copy_from_slice(&b);
                } else {
                    let b = if big {
                        p[k].to_be_bytes()
                    } else {
                        p[k].to_le_bytes()
                    };
                    data[o..o + 4].copy_from_slice(&b);
                }
            }
        }
        let mut fields: Vec<PointField> = (0..3)
            .map(|k| PointField {
                name: names[k].into(),
                offset: offsets[k] as u32,
                datatype: if float64[k] { 8 } else { 7 },
                count: 1,
            })
            .collect();
        fields.push(PointField {
            name: "ring".into(),
            offset: 0,
            datatype: PointField::UINT16,
            count: 1,
        });
        PointCloud2 {
            height: height as u32,
            width: width as u32,
            fields,
            is_bigendian: big,
            point_step: step as u32,
            row_step: (step * width) as u32,
            data: serde_bytes::ByteBuf::from(data),
            ..PointCloud2::default()
        }
    }

    proptest! {
        #[test]
        fn any_layout_gives_the_points_back(
            pts in proptest::collection::vec(prop::array::uniform3(-50.0f32..50.0), 1..60),
            order in Just([0usize, 1, 2]).prop_shuffle(),
            float64 in prop::array::uniform3(any::<bool>()),
            pad in 0usize..9,
            organized in any::<bool>(),
            big in any::<bool>(),
        ) {
            let order = [order[0], order[1], order[2]];
            let height = if organized && pts.len() % 2 == 0 { 2 } else { 1 };
            let cloud = laid_out(&pts, order, float64, pad, height, big);
            let got = points(&cloud, 1000).unwrap();
            prop_assert_eq!(got.skipped_invalid, 0);
            prop_assert_eq!(got.points_m, pts);
        }
    }

    #[test]
    fn a_borrowed_cloud_is_the_decoded_one_in_either_byte_order() {
        let pts: Vec<[f32; 3]> = (0..37).map(|i| [i as f32, -(i as f32), 0.5]).collect();
        let mut cloud = xyzi_cloud(&pts, "lidar");
        cloud.header.frame_id = "lidar_x".into(); // an odd length: padding before `data`
        for bytes in [
            crate::msgs::encode(&cloud),
            cdr::serialize::<_, _, cdr::CdrBe>(&cloud, cdr::Infinite).unwrap(),
        ] {
            let b = crate::msgs::decode_cloud(&bytes, 1 << 20).unwrap();
            assert_eq!(b.view().data, &cloud.data[..]);
            assert_eq!((b.width, b.point_step, &b.fields), (37, 16, &cloud.fields));
            assert_eq!(
                points_of(&b.view(), 100).unwrap(),
                points(&cloud, 100).unwrap()
            );
            // Truncated anywhere: an error, never a panic.
            for cut in [3, 10, 30, 60, bytes.len() - 5] {
                assert!(
                    crate::msgs::decode_cloud(&bytes[..cut], 1 << 20).is_err(),
                    "cut {cut}"
                );
            }
        }
    }

    #[test]
    fn nan_returns_are_skipped_and_counted() {
        let pts = [
            [1.0, 2.0, 3.0],
            [f32::NAN, 0.0, 0.0],
            [4.0, f32::INFINITY, 0.0],
            [5.0, 6.0, 7.0],
        ];
        let got = points(&laid_out(&pts, [0, 1, 2], [false; 3], 0, 1, false), 100).unwrap();
        assert_eq!(got.points_m, vec![[1.0, 2.0, 3.0], [5.0, 6.0, 7.0]]);
        assert_eq!(got.skipped_invalid, 2);
    }

    #[test]
    fn a_missing_or_odd_field_is_named() {
        let mut cloud = xyzi_cloud(&[[1.0, 2.0, 3.0]], "lidar");
        cloud.fields.retain(|f| f.name != "z");
        let e = points(&cloud, 10).unwrap_err();
        assert!(matches!(e, CloudError::MissingField("z", _)), "{e}");
        assert!(e.to_string().contains("intensity"), "{e}");
        let mut cloud = xyzi_cloud(&[[1.0, 2.0, 3.0]], "lidar");
        cloud.fields[1].datatype = PointField::UINT16;
        assert!(matches!(
            points(&cloud, 10),
            Err(CloudError::UnsupportedField("y", 4, 1))
        ));
    }

    #[test]
    fn short_data_and_oversized_clouds_are_refused() {
        let mut cloud = xyzi_cloud(&[[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], "lidar");
        cloud.data.truncate(20);
        assert!(matches!(points(&cloud, 10), Err(CloudError::Layout(_))));
        let mut cloud = xyzi_cloud(&[[1.0, 2.0, 3.0]], "lidar");
        cloud.point_step = 10;
        assert!(matches!(points(&cloud, 10), Err(CloudError::Layout(_))));
        let cloud = xyzi_cloud(&[[1.0, 2.0, 3.0]; 11], "lidar");
        assert_eq!(
            points(&cloud, 10),
            Err(CloudError::TooManyPoints {
                points: 11,
                limit: 10
            })
        );
        // Hostile sizes: width * height overflowing, huge steps.
        let mut cloud = xyzi_cloud(&[[1.0, 2.0, 3.0]], "lidar");
        cloud.width = u32::MAX;
        cloud.height = u32::MAX;
        assert!(points(&cloud, usize::MAX).is_err());
        let mut cloud = xyzi_cloud(&[[1.0, 2.0, 3.0]], "lidar");
        cloud.row_step = u32::MAX;
        assert!(matches!(points(&cloud, 10), Err(CloudError::Layout(_))));
        let mut cloud = xyzi_cloud(&[], "lidar");
        (cloud.height, cloud.row_step) = (5, 1000);
        assert_eq!(points(&cloud, 10), Ok(CloudPoints::default()));
    }
}
