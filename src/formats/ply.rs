//! PLY point clouds (ascii, binary little- and big-endian): the vertex
//! element's `x`, `y`, `z`, of any scalar type; other properties are skipped.
//! The vertex element must come first (as every point-cloud writer puts it).
//! Vertices with a non-finite coordinate are skipped.

use crate::geometry::Point3;

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error("PLY: {0}")]
pub struct PlyError(pub String);

fn fail<T>(message: impl Into<String>) -> Result<T, PlyError> {
    Err(PlyError(message.into()))
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Format {
    Ascii,
    Binary { little_endian: bool },
}

#[derive(Clone, Copy, Debug)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(name: &str) -> Option<Self> {
        Some(match name {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    fn read(self, bytes: &[u8], little_endian: bool) -> f64 {
        macro_rules! num {
            ($t:ty) => {{
                let raw = bytes.try_into().expect("sized slice");
                if little_endian {
                    <$t>::from_le_bytes(raw) as f64
                } else {
                    <$t>::from_be_bytes(raw) as f64
                }
            }};
        }
        match self {
            Self::I8 => bytes[0] as i8 as f64,
            Self::U8 => bytes[0] as f64,
            Self::I16 => num!(i16),
            Self::U16 => num!(u16),
            Self::I32 => num!(i32),
            Self::U32 => num!(u32),
            Self::F32 => num!(f32),
            Self::F64 => num!(f64),
        }
    }
}

/// Reads the points of a PLY file.
pub fn read(data: &[u8]) -> Result<Vec<Point3>, PlyError> {
    let header_end = find_header_end(data)?;
    let header = std::str::from_utf8(&data[..header_end])
        .map_err(|_| PlyError("header is not text".into()))?;
    let mut lines = header.lines().map(str::trim);
    if lines.next() != Some("ply") {
        return fail("missing the `ply` magic line");
    }
    let mut format = None;
    let mut vertex_count = None;
    let mut properties: Vec<(String, Scalar)> = Vec::new();
    let mut in_vertex = false;
    for line in lines {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["format", "ascii", _] => format = Some(Format::Ascii),
            ["format", "binary_little_endian", _] => {
                format = Some(Format::Binary {
                    little_endian: true,
                })
            }
            ["format", "binary_big_endian", _] => {
                format = Some(Format::Binary {
                    little_endian: false,
                })
            }
            ["element", "vertex", count] if vertex_count.is_none() && properties.is_empty() => {
                let count: usize = count
                    .parse()
                    .map_err(|_| PlyError(format!("bad vertex count {count:?}")))?;
                vertex_count = Some(count);
                in_vertex = true;
            }
            ["element", name, _] if vertex_count.is_none() => {
                return fail(format!(
                    "element {name:?} comes before `vertex`; the vertex element must be first"
                ));
            }
            ["element", ..] => in_vertex = false,
            ["property", "list", ..] if in_vertex => {
                return fail("list properties on vertices are not supported");
            }
            ["property", kind, name] if in_vertex => {
                let scalar = Scalar::parse(kind)
                    .ok_or_else(|| PlyError(format!("unknown property type {kind:?}")))?;
                properties.push(((*name).to_owned(), scalar));
            }
            ["comment", ..] | ["obj_info", ..] | ["property", ..] | ["end_header"] | [] => {}
            _ => return fail(format!("unexpected header line {line:?}")),
        }
    }
    let format = format.ok_or_else(|| PlyError("missing the format line".into()))?;
    let count = vertex_count.ok_or_else(|| PlyError("no vertex element".into()))?;
    let column = |axis: &str| {
        properties
            .iter()
            .position(|(name, _)| name == axis)
            .ok_or_else(|| PlyError(format!("no `{axis}` property")))
    };
    let axes = [column("x")?, column("y")?, column("z")?];
    let body = &data[header_end..];
    let mut points = Vec::with_capacity(count);
    match format {
        Format::Ascii => {
            let text =
                std::str::from_utf8(body).map_err(|_| PlyError("ascii body is not text".into()))?;
            let mut rows = text.lines().filter(|l| !l.trim().is_empty());
            for i in 0..count {
                let row = rows
                    .next()
                    .ok_or_else(|| PlyError(format!("{count} vertices declared, {i} found")))?;
                let values: Vec<&str> = row.split_whitespace().collect();
                if values.len() < properties.len() {
                    return fail(format!(
                        "vertex {i} has {} values, expected {}",
                        values.len(),
                        properties.len()
                    ));
                }
                let value = |k: usize| -> Result<f32, PlyError> {
                    values[k]
                        .parse::<f32>()
                        .map_err(|_| PlyError(format!("vertex {i}: bad number {:?}", values[k])))
                };
                push_finite(
                    &mut points,
                    [value(axes[0])?, value(axes[1])?, value(axes[2])?],
                );
            }
        }
        Format::Binary { little_endian } => {
            let offsets: Vec<usize> = properties
                .iter()
                .scan(0, |offset, (_, s)| {
                    let at = *offset;
                    *offset += s.size();
                    Some(at)
                })
                .collect();
            let stride: usize = properties.iter().map(|(_, s)| s.size()).sum();
            if body.len() < count * stride {
                return fail(format!(
                    "{count} vertices of {stride} bytes need {} bytes, got {}",
                    count * stride,
                    body.len()
                ));
            }
            for record in body.chunks_exact(stride).take(count) {
                let value = |k: usize| {
                    let scalar = properties[k].1;
                    scalar.read(
                        &record[offsets[k]..offsets[k] + scalar.size()],
                        little_endian,
                    ) as f32
                };
                push_finite(
                    &mut points,
                    [value(axes[0]), value(axes[1]), value(axes[2])],
                );
            }
        }
    }
    Ok(points)
}

fn push_finite(points: &mut Vec<Point3>, xyz: [f32; 3]) {
    if xyz.iter().all(|c| c.is_finite()) {
        points.push(Point3::new(xyz[0], xyz[1], xyz[2]));
    }
}

fn find_header_end(data: &[u8]) -> Result<usize, PlyError> {
    const MARKER: &[u8] = b"end_header";
    let at = data
        .windows(MARKER.len())
        .take(64 * 1024)
        .position(|w| w == MARKER)
        .ok_or_else(|| PlyError("no end_header in the first 64 KiB".into()))?;
    let newline = data[at..]
        .iter()
        .position(|&b| b == b'\n')
        .ok_or_else(|| PlyError("truncated header".into()))?;
    Ok(at + newline + 1)
}

/// Writes points as binary little-endian PLY (float x, y, z).
pub fn write_binary(points: &[Point3]) -> Vec<u8> {
    let header = format!(
        "ply\nformat binary_little_endian 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nend_header\n",
        points.len()
    );
    let mut out = header.into_bytes();
    out.reserve(points.len() * 12);
    for p in points {
        for c in [p.x, p.y, p.z] {
            out.extend_from_slice(&c.to_le_bytes());
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn binary_round_trip() {
        let points = vec![Point3::new(0.1, -0.2, 0.5), Point3::new(1.0, 2.0, 3.0)];
        assert_eq!(read(&write_binary(&points)).unwrap(), points);
    }

    #[test]
    fn ascii_with_extra_properties_and_doubles() {
        let text = "ply\nformat ascii 1.0\ncomment made by hand\nelement vertex 2\nproperty double x\n\
                    property double y\nproperty double z\nproperty uchar red\nelement face 0\n\
                    property list uchar int vertex_indices\nend_header\n0 0 1 255\n0.5 nan 1 3\n";
        assert_eq!(
            read(text.as_bytes()).unwrap(),
            vec![Point3::new(0.0, 0.0, 1.0)]
        );
    }

    #[test]
    fn truncated_and_malformed_files_are_errors() {
        let mut data = write_binary(&[Point3::new(1.0, 2.0, 3.0); 3]);
        data.truncate(data.len() - 5);
        assert!(read(&data).unwrap_err().0.contains("need 36 bytes"));
        assert!(read(b"not a ply").is_err());
        let no_z = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n0 0\n";
        assert!(read(no_z.as_bytes()).unwrap_err().0.contains("no `z`"));
    }
}
