//! Reading lidar frames from files: CSV (`x,y,z` per line) and PCL's PCD (ASCII, binary and
//! binary_compressed, via pcd-rs). Errors name the line (or, in binary data, the point).

use pcd_rs::{DynReader, Field};
use std::path::Path;

/// A frame file that could not be read.
#[derive(Debug, thiserror::Error)]
pub enum FrameReadError {
    /// The file could not be opened or read.
    #[error("{path}: {source}")]
    Io {
        /// File.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// The content is not a valid frame.
    #[error("{path}: {message}")]
    Format {
        /// File.
        path: String,
        /// What is wrong, naming the line or point.
        message: String,
    },
}

/// Reads a frame from `path`: PCD when it ends in `.pcd` or starts with a PCD header,
/// CSV otherwise.
pub fn read_frame(path: &Path) -> Result<Vec<[f64; 3]>, FrameReadError> {
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| FrameReadError::Io {
        path: name.clone(),
        source,
    })?;
    let is_pcd = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("pcd"))
        || bytes.starts_with(b"# .PCD")
        || bytes.starts_with(b"VERSION");
    let parsed = if is_pcd {
        read_pcd_frame(&bytes)
    } else {
        std::str::from_utf8(&bytes)
            .map_err(|e| format!("not UTF-8 text ({e}); a CSV frame is `x,y,z` per line"))
            .and_then(read_csv_frame)
    };
    parsed.map_err(|message| FrameReadError::Format {
        path: name,
        message,
    })
}

/// Reads a frame from CSV (`x,y,z` per line, metres; blank lines and `#` comments skipped,
/// an `x,y,z` header allowed). Errors name the line.
pub fn read_csv_frame(text: &str) -> Result<Vec<[f64; 3]>, String> {
    let mut points = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let fields: Vec<Result<f64, _>> =
            line.split(',').map(|f| f.trim().parse::<f64>()).collect();
        match fields.as_slice() {
            [Ok(x), Ok(y), Ok(z)] => points.push([*x, *y, *z]),
            // A header line (`x,y,z`) is allowed at the top.
            f if n == 0 && f.iter().any(Result::is_err) => continue,
            _ => {
                return Err(format!(
                    "line {}: expected `x,y,z` (three numbers), got {line:?}",
                    n + 1
                ))
            }
        }
    }
    Ok(points)
}

/// Reads a PCD frame's `x`, `y` and `z` fields (any numeric type), in any of PCL's data
/// encodings.
pub fn read_pcd_frame(bytes: &[u8]) -> Result<Vec<[f64; 3]>, String> {
    let header_lines = bytes
        .split(|b| *b == b'\n')
        .position(|l| l.starts_with(b"DATA"))
        .map_or(0, |i| i + 1);
    let reader = DynReader::from_bytes(bytes).map_err(|e| format!("PCD header: {e}"))?;
    let meta = reader.meta().clone();
    let column = |name: &str| {
        meta.field_defs
            .iter()
            .position(|f| f.name == name)
            .ok_or_else(|| format!("PCD header: no `{name}` field (FIELDS must name x, y and z)"))
    };
    let (ix, iy, iz) = (column("x")?, column("y")?, column("z")?);
    let ascii = matches!(meta.data, pcd_rs::DataKind::Ascii);
    let at = |k: usize| {
        if ascii {
            format!("line {}", header_lines + k + 1)
        } else {
            format!("point {} of the binary data", k + 1)
        }
    };
    let mut points = Vec::with_capacity(meta.num_points.min(10_000_000) as usize);
    for (k, record) in reader.enumerate() {
        let record = record.map_err(|e| format!("{}: {e}", at(k)))?;
        let value = |i: usize| {
            record
                .0
                .get(i)
                .and_then(scalar)
                .ok_or_else(|| format!("{}: field {i} is not one number", at(k)))
        };
        points.push([value(ix)?, value(iy)?, value(iz)?]);
    }
    Ok(points)
}

fn scalar(field: &Field) -> Option<f64> {
    fn one<T: Copy + Into<f64>>(v: &[T]) -> Option<f64> {
        match v {
            [x] => Some((*x).into()),
            _ => None,
        }
    }
    match field {
        Field::F32(v) => one(v),
        Field::F64(v) => one(v),
        Field::I8(v) => one(v),
        Field::I16(v) => one(v),
        Field::I32(v) => one(v),
        Field::U8(v) => one(v),
        Field::U16(v) => one(v),
        Field::U32(v) => one(v),
        Field::I64(v) => match v.as_slice() {
            [x] => Some(*x as f64),
            _ => None,
        },
        Field::U64(v) => match v.as_slice() {
            [x] => Some(*x as f64),
            _ => None,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ASCII: &str = "# .PCD v0.7 - Point Cloud Data file format
VERSION 0.7
FIELDS x y z intensity
SIZE 4 4 4 4
TYPE F F F F
COUNT 1 1 1 1
WIDTH 3
HEIGHT 1
VIEWPOINT 0 0 0 1 0 0 0
POINTS 3
DATA ascii
1.0 2.0 3.0 10
-1.5 0.25 0.5 11
4 5 6 12
";

    #[test]
    fn ascii_pcd() {
        let pts = read_pcd_frame(ASCII.as_bytes()).unwrap();
        assert_eq!(
            pts,
            vec![[1.0, 2.0, 3.0], [-1.5, 0.25, 0.5], [4.0, 5.0, 6.0]]
        );
    }

    #[test]
    fn binary_pcd() {
        let mut bytes = ASCII.replace("DATA ascii\n", "DATA binary\n");
        bytes.truncate(bytes.find("DATA binary\n").unwrap() + "DATA binary\n".len());
        let mut bytes = bytes.into_bytes();
        for p in [
            [1.0f32, 2.0, 3.0, 9.0],
            [-1.5, 0.25, 0.5, 9.0],
            [4.0, 5.0, 6.0, 9.0],
        ] {
            for v in p {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
        }
        let pts = read_pcd_frame(&bytes).unwrap();
        assert_eq!(pts[1], [-1.5, 0.25, 0.5]);
        assert_eq!(pts.len(), 3);
        // Truncated binary data names the point.
        let e = read_pcd_frame(&bytes[..bytes.len() - 6]).unwrap_err();
        assert!(e.contains("point 3"), "{e}");
    }

    #[test]
    fn bad_pcd_names_the_line_or_field() {
        let e = read_pcd_frame(ASCII.replace("-1.5 0.25", "-1.5 oops").as_bytes()).unwrap_err();
        assert!(e.contains("line 13"), "{e}");
        let e =
            read_pcd_frame(ASCII.replace("FIELDS x y z", "FIELDS a b c").as_bytes()).unwrap_err();
        assert!(e.contains("`x`"), "{e}");
        assert!(read_pcd_frame(b"VERSION 0.7\nnonsense\n").is_err());
    }

    #[test]
    fn csv_errors_name_the_line() {
        assert_eq!(
            read_csv_frame("x,y,z\n1,2,3\n").unwrap(),
            vec![[1.0, 2.0, 3.0]]
        );
        let e = read_csv_frame("1,2,3\n4,5\n").unwrap_err();
        assert!(e.starts_with("line 2:"), "{e}");
        assert!(read_csv_frame("1,2,3\n4,nan?,6\n")
            .unwrap_err()
            .starts_with("line 2:"));
        assert!(read_csv_frame("1,2,3,4\n").is_err());
    }
}
