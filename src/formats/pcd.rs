//! PCD point clouds (PCL's format, v0.7): `DATA ascii` and `DATA binary`,
//! fields `x`, `y`, `z` of type F (4 or 8 bytes), I or U; other fields are
//! skipped. `binary_compressed` is refused with a clear message. Points with
//! a non-finite coordinate (organised clouds write NaN for no reading) are
//! skipped.

use crate::geometry::Point3;

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error("PCD: {0}")]
pub struct PcdError(pub String);

fn fail<T>(message: impl Into<String>) -> Result<T, PcdError> {
    Err(PcdError(message.into()))
}

#[derive(Clone, Debug)]
struct Field {
    name: String,
    size: usize,
    kind: char,
    count: usize,
}

impl Field {
    fn read(&self, bytes: &[u8]) -> Result<f32, PcdError> {
        let b = bytes;
        Ok(match (self.kind, self.size) {
            ('F', 4) => f32::from_le_bytes(b.try_into().expect("4 bytes")),
            ('F', 8) => f64::from_le_bytes(b.try_into().expect("8 bytes")) as f32,
            ('I', 1) => b[0] as i8 as f32,
            ('U', 1) => b[0] as f32,
            ('I', 2) => i16::from_le_bytes(b.try_into().expect("2 bytes")) as f32,
            ('U', 2) => u16::from_le_bytes(b.try_into().expect("2 bytes")) as f32,
            ('I', 4) => i32::from_le_bytes(b.try_into().expect("4 bytes")) as f32,
            ('U', 4) => u32::from_le_bytes(b.try_into().expect("4 bytes")) as f32,
            (kind, size) => {
                return fail(format!(
                    "field {} has unsupported TYPE {kind} SIZE {size}",
                    self.name
                ));
            }
        })
    }
}

/// Reads the points of a PCD file.
pub fn read(data: &[u8]) -> Result<Vec<Point3>, PcdError> {
    let mut fields: Vec<Field> = Vec::new();
    let (mut sizes, mut kinds, mut counts) = (Vec::new(), Vec::new(), Vec::new());
    let mut points_declared: Option<usize> = None;
    let mut offset = 0usize;
    let mut data_kind = None;
    while offset < data.len() {
        let end = data[offset..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(data.len(), |p| offset + p + 1);
        let line = std::str::from_utf8(&data[offset..end])
            .map_err(|_| PcdError("header is not text".into()))?;
        offset = end;
        let words: Vec<&str> = line.split_whitespace().collect();
        let Some((key, values)) = words.split_first() else {
            continue;
        };
        let numbers = |what: &str| -> Result<Vec<usize>, PcdError> {
            values
                .iter()
                .map(|v| {
                    v.parse()
                        .map_err(|_| PcdError(format!("bad {what} value {v:?}")))
                })
                .collect()
        };
        match *key {
            k if k.starts_with('#') => {}
            "VERSION" | "WIDTH" | "HEIGHT" | "VIEWPOINT" => {}
            "FIELDS" => {
                fields = values
                    .iter()
                    .map(|n| Field {
                        name: (*n).to_owned(),
                        size: 4,
                        kind: 'F',
                        count: 1,
                    })
                    .collect()
            }
            "SIZE" => sizes = numbers("SIZE")?,
            "TYPE" => {
                kinds = values
                    .iter()
                    .map(|v| v.chars().next().unwrap_or('?'))
                    .collect()
            }
            "COUNT" => counts = numbers("COUNT")?,
            "POINTS" => points_declared = numbers("POINTS")?.first().copied(),
            "DATA" => {
                data_kind = values.first().map(|v| (*v).to_owned());
                break;
            }
            other => return fail(format!("unknown header key {other:?}")),
        }
    }
    if fields.is_empty() {
        return fail("no FIELDS line");
    }
    for (i, field) in fields.iter_mut().enumerate() {
        field.size = sizes.get(i).copied().unwrap_or(4);
        field.kind = kinds.get(i).copied().unwrap_or('F');
        field.count = counts.get(i).copied().unwrap_or(1);
    }
    let count = points_declared.ok_or_else(|| PcdError("no POINTS line".into()))?;
    let index = |axis: &str| {
        fields
            .iter()
            .position(|f| f.name == axis)
            .ok_or_else(|| PcdError(format!("no `{axis}` field")))
    };
    let axes = [index("x")?, index("y")?, index("z")?];
    let body = &data[offset..];
    let mut points = Vec::with_capacity(count);
    match data_kind.as_deref() {
        Some("ascii") => {
            let text =
                std::str::from_utf8(body).map_err(|_| PcdError("ascii body is not text".into()))?;
            let firsts: Vec<usize> = fields
                .iter()
                .scan(0, |at, f| {
                    let first = *at;
                    *at += f.count;
                    Some(first)
                })
                .collect();
            for (i, row) in text
                .lines()
                .filter(|l| !l.trim().is_empty())
                .take(count)
                .enumerate()
            {
                let values: Vec<&str> = row.split_whitespace().collect();
                let value = |k: usize| -> Result<f32, PcdError> {
                    let text = values
                        .get(firsts[k])
                        .ok_or_else(|| PcdError(format!("point {i} is short")))?;
                    text.parse::<f32>()
                        .map_err(|_| PcdError(format!("point {i}: bad number {text:?}")))
                };
                push_finite(
                    &mut points,
                    [value(axes[0])?, value(axes[1])?, value(axes[2])?],
                );
            }
        }
        Some("binary") => {
            let offsets: Vec<usize> = fields
                .iter()
                .scan(0, |at, f| {
                    let first = *at;
                    *at += f.size * f.count;
                    Some(first)
                })
                .collect();
            let stride: usize = fields.iter().map(|f| f.size * f.count).sum();
            if stride == 0 || body.len() < count * stride {
                return fail(format!(
                    "{count} points of {stride} bytes need {} bytes, got {}",
                    count * stride,
                    body.len()
                ));
            }
            for record in body.chunks_exact(stride).take(count) {
                let value =
                    |k: usize| fields[k].read(&record[offsets[k]..offsets[k] + fields[k].size]);
                push_finite(
                    &mut points,
                    [value(axes[0])?, value(axes[1])?, value(axes[2])?],
                );
            }
        }
        Some("binary_compressed") => {
            return fail("DATA binary_compressed is not supported; save as binary or ascii");
        }
        other => return fail(format!("unknown DATA kind {other:?}")),
    }
    Ok(points)
}

fn push_finite(points: &mut Vec<Point3>, xyz: [f32; 3]) {
    if xyz.iter().all(|c| c.is_finite()) {
        points.push(Point3::new(xyz[0], xyz[1], xyz[2]));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEADER: &str = "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F U\nCOUNT 1 1 1 1\n\
                          WIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\n";

    #[test]
    fn ascii_and_binary_agree_and_skip_nan() {
        let ascii = format!("{HEADER}DATA ascii\n0.1 0.2 0.5 0\nnan nan nan 0\n");
        let mut binary = format!("{HEADER}DATA binary\n").into_bytes();
        for values in [[0.1f32, 0.2, 0.5], [f32::NAN; 3]] {
            values
                .iter()
                .for_each(|v| binary.extend_from_slice(&v.to_le_bytes()));
            binary.extend_from_slice(&0u32.to_le_bytes());
        }
        let expected = vec![Point3::new(0.1, 0.2, 0.5)];
        assert_eq!(read(ascii.as_bytes()).unwrap(), expected);
        assert_eq!(read(&binary).unwrap(), expected);
    }

    #[test]
    fn compressed_and_truncated_files_are_errors() {
        let compressed = format!("{HEADER}DATA binary_compressed\n");
        assert!(
            read(compressed.as_bytes())
                .unwrap_err()
                .0
                .contains("not supported")
        );
        let short = format!("{HEADER}DATA binary\n\x01\x02");
        assert!(
            read(short.as_bytes())
                .unwrap_err()
                .0
                .contains("need 32 bytes")
        );
    }
}
