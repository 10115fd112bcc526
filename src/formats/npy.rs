//! A small NumPy `.npy` reader and writer (format versions 1.0–3.0).
//!
//! Supported: little-endian (or byte-order-free) `f4`, `f8`, `u1`, `u2`,
//! `i4`, `u4` arrays in C order. Anything else (big-endian data, Fortran
//! order, structured or object dtypes, a truncated file) is a typed error,
//! never a panic: these files arrive from users and from graspnetAPI dumps.

use std::io::Write;
use std::path::Path;

/// Why an `.npy` file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum NpyError {
    /// Reading or writing the file failed.
    #[error("npy io: {0}")]
    Io(#[from] std::io::Error),
    /// The bytes are not an `.npy` file this reader understands.
    #[error("npy format: {0}")]
    Format(String),
    /// The dtype is valid NumPy but not supported here.
    #[error("npy dtype {0:?} is not supported (need little-endian f4, f8, u1, u2, i4 or u4)")]
    UnsupportedDtype(String),
    /// The array is stored in Fortran (column-major) order.
    #[error("npy arrays in Fortran order are not supported; save with C order")]
    FortranOrder,
    /// The data does not match what the caller needs (e.g. a wrong shape).
    #[error("npy content: {0}")]
    Content(String),
}

/// Element data of an array, by dtype.
#[derive(Clone, Debug, PartialEq)]
pub enum NpyData {
    /// `<f4`
    F32(Vec<f32>),
    /// `<f8`
    F64(Vec<f64>),
    /// `|u1`
    U8(Vec<u8>),
    /// `<u2`
    U16(Vec<u16>),
    /// `<i4`
    I32(Vec<i32>),
    /// `<u4`
    U32(Vec<u32>),
}

impl NpyData {
    fn len(&self) -> usize {
        match self {
            Self::F32(v) => v.len(),
            Self::F64(v) => v.len(),
            Self::U8(v) => v.len(),
            Self::U16(v) => v.len(),
            Self::I32(v) => v.len(),
            Self::U32(v) => v.len(),
        }
    }

    fn descr(&self) -> &'static str {
        match self {
            Self::F32(_) => "<f4",
            Self::F64(_) => "<f8",
            Self::U8(_) => "|u1",
            Self::U16(_) => "<u2",
            Self::I32(_) => "<i4",
            Self::U32(_) => "<u4",
        }
    }

    /// The elements as f32 (f64 is rounded; integers are converted).
    pub fn to_f32(&self) -> Vec<f32> {
        match self {
            Self::F32(v) => v.clone(),
            Self::F64(v) => v.iter().map(|&x| x as f32).collect(),
            Self::U8(v) => v.iter().map(|&x| f32::from(x)).collect(),
            Self::U16(v) => v.iter().map(|&x| f32::from(x)).collect(),
            Self::I32(v) => v.iter().map(|&x| x as f32).collect(),
            Self::U32(v) => v.iter().map(|&x| x as f32).collect(),
        }
    }
}

/// An n-dimensional array in C order.
#[derive(Clone, Debug, PartialEq)]
pub struct NpyArray {
    /// Dimensions, outermost first (empty for a scalar).
    pub shape: Vec<usize>,
    /// `shape.iter().product()` elements.
    pub data: NpyData,
}

const MAGIC: &[u8] = b"\x93NUMPY";

/// Parses an `.npy` file held in memory.
pub fn parse_npy(bytes: &[u8]) -> Result<NpyArray, NpyError> {
    if bytes.len() < 10 || &bytes[..6] != MAGIC {
        return Err(NpyError::Format("missing \\x93NUMPY magic".into()));
    }
    let major = bytes[6];
    let (header_len, header_start) = match major {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 => {
            if bytes.len() < 12 {
                return Err(NpyError::Format("truncated header length".into()));
            }
            (
                u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
                12,
            )
        }
        v => return Err(NpyError::Format(format!("unknown format version {v}"))),
    };
    let data_start = header_start + header_len;
    let header = bytes
        .get(header_start..data_start)
        .ok_or_else(|| NpyError::Format("truncated header".into()))?;
    let header =
        std::str::from_utf8(header).map_err(|_| NpyError::Format("header is not text".into()))?;
    let descr = dict_value(header, "descr")?;
    let descr = descr.trim_matches(|c| c == '\'' || c == '"');
    match dict_value(header, "fortran_order")?.trim() {
        "False" => {}
        "True" => return Err(NpyError::FortranOrder),
        other => return Err(NpyError::Format(format!("fortran_order {other:?}"))),
    }
    let shape = parse_shape(dict_value(header, "shape")?)?;
    let count = shape
        .iter()
        .try_fold(1usize, |acc, &d| acc.checked_mul(d))
        .ok_or_else(|| NpyError::Format("shape overflows".into()))?;
    let body = &bytes[data_start..];
    let data = decode(descr, body, count)?;
    Ok(NpyArray { shape, data })
}

/// Reads an `.npy` file.
pub fn read_npy(path: &Path) -> Result<NpyArray, NpyError> {
    parse_npy(&std::fs::read(path)?)
}

/// Encodes an array as `.npy` bytes (format 1.0, or 2.0 for huge headers).
pub fn encode_npy(array: &NpyArray) -> Result<Vec<u8>, NpyError> {
    let count: usize = array.shape.iter().product();
    if count != array.data.len() {
        return Err(NpyError::Content(format!(
            "shape {:?} needs {count} elements, data has {}",
            array.shape,
            array.data.len()
        )));
    }
    let shape = match array.shape.len() {
        1 => format!("({},)", array.shape[0]),
        _ => format!(
            "({})",
            array
                .shape
                .iter()
                .map(usize::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut header = format!(
        "{{'descr': '{}', 'fortran_order': False, 'shape': {shape}, }}",
        array.data.descr()
    );
    // Pad with spaces so the data starts on a 64-byte boundary; end with '\n'.
    let fixed = if header.len() + 11 > u16::MAX as usize {
        12
    } else {
        10
    };
    let total = (fixed + header.len() + 1).div_ceil(64) * 64;
    header.push_str(&" ".repeat(total - fixed - header.len() - 1));
    header.push('\n');
    let mut out = Vec::with_capacity(total + count * 8);
    out.extend_from_slice(MAGIC);
    if fixed == 10 {
        out.extend_from_slice(&[1, 0]);
        out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    } else {
        out.extend_from_slice(&[2, 0]);
        out.extend_from_slice(&(header.len() as u32).to_le_bytes());
    }
    out.extend_from_slice(header.as_bytes());
    match &array.data {
        NpyData::F32(v) => v
            .iter()
            .for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
        NpyData::F64(v) => v
            .iter()
            .for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
        NpyData::U8(v) => out.extend_from_slice(v),
        NpyData::U16(v) => v
            .iter()
            .for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
        NpyData::I32(v) => v
            .iter()
            .for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
        NpyData::U32(v) => v
            .iter()
            .for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
    }
    Ok(out)
}

/// Writes an array to an `.npy` file.
pub fn write_npy(path: &Path, array: &NpyArray) -> Result<(), NpyError> {
    let bytes = encode_npy(array)?;
    let mut file = std::fs::File::create(path)?;
    file.write_all(&bytes)?;
    Ok(())
}

/// The raw text of `key`'s value in the header's Python dict literal.
fn dict_value<'a>(header: &'a str, key: &str) -> Result<&'a str, NpyError> {
    let missing = || NpyError::Format(format!("header has no {key:?}: {header}"));
    let at = header
        .find(&format!("'{key}'"))
        .or_else(|| header.find(&format!("\"{key}\"")))
        .ok_or_else(missing)?;
    let rest = &header[at + key.len() + 2..];
    let rest = rest
        .trim_start()
        .strip_prefix(':')
        .ok_or_else(missing)?
        .trim_start();
    let end = if rest.starts_with('(') {
        rest.find(')').map(|i| i + 1)
    } else {
        rest.find([',', '}'])
    }
    .ok_or_else(missing)?;
    Ok(&rest[..end])
}

fn parse_shape(text: &str) -> Result<Vec<usize>, NpyError> {
    let inner = text
        .trim()
        .strip_prefix('(')
        .and_then(|t| t.strip_suffix(')'))
        .ok_or_else(|| NpyError::Format(format!("shape {text:?}")))?;
    inner
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<usize>()
                .map_err(|_| NpyError::Format(format!("shape {text:?}")))
        })
        .collect()
}

fn decode(descr: &str, body: &[u8], count: usize) -> Result<NpyData, NpyError> {
    let (kind, size) = match descr {
        "<f4" => ('f', 4),
        "<f8" => ('f', 8),
        "|u1" | "<u1" | "u1" | "|b1" => ('u', 1),
        "<u2" => ('u', 2),
        "<i4" => ('i', 4),
        "<u4" => ('u', 4),
        other => return Err(NpyError::UnsupportedDtype(other.to_string())),
    };
    let needed = count
        .checked_mul(size)
        .ok_or_else(|| NpyError::Format("array too large".into()))?;
    if body.len() < needed {
        return Err(NpyError::Format(format!(
            "data has {} bytes, shape needs {needed}",
            body.len()
        )));
    }
    let body = &body[..needed];
    let chunks4 = || body.chunks_exact(4).map(|c| [c[0], c[1], c[2], c[3]]);
    Ok(match (kind, size) {
        ('f', 4) => NpyData::F32(chunks4().map(f32::from_le_bytes).collect()),
        ('f', 8) => NpyData::F64(
            body.chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().expect("8-byte chunk")))
                .collect(),
        ),
        ('u', 1) => NpyData::U8(body.to_vec()),
        ('u', 2) => NpyData::U16(
            body.chunks_exact(2)
                .map(|c| u16::from_le_bytes([c[0], c[1]]))
                .collect(),
        ),
        ('i', 4) => NpyData::I32(chunks4().map(i32::from_le_bytes).collect()),
        _ => NpyData::U32(chunks4().map(u32::from_le_bytes).collect()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_every_dtype() {
        let arrays = [
            NpyArray {
                shape: vec![2, 3],
                data: NpyData::F32(vec![1.0, -2.5, 3.0, 0.0, 1e-7, 9.0]),
            },
            NpyArray {
                shape: vec![3],
                data: NpyData::F64(vec![1.0, f64::MAX, -0.5]),
            },
            NpyArray {
                shape: vec![2, 2],
                data: NpyData::U8(vec![0, 1, 254, 255]),
            },
            NpyArray {
                shape: vec![1, 2],
                data: NpyData::U16(vec![65535, 7]),
            },
            NpyArray {
                shape: vec![2],
                data: NpyData::I32(vec![-1, i32::MAX]),
            },
            NpyArray {
                shape: vec![],
                data: NpyData::U32(vec![42]),
            },
            NpyArray {
                shape: vec![0, 17],
                data: NpyData::F32(vec![]),
            },
        ];
        for a in arrays {
            let bytes = encode_npy(&a).unwrap();
            assert_eq!(bytes.len() % 64, (a.data.len() * bytes_per(&a.data)) % 64);
            assert_eq!(parse_npy(&bytes).unwrap(), a);
        }
    }

    fn bytes_per(d: &NpyData) -> usize {
        match d {
            NpyData::U8(_) => 1,
            NpyData::U16(_) => 2,
            NpyData::F64(_) => 8,
            _ => 4,
        }
    }

    #[test]
    fn reads_numpy_written_header() {
        // Exactly what numpy 1.x writes for np.zeros((1, 2), '<f8').
        let mut bytes =
            b"\x93NUMPY\x01\x00v\x00{'descr': '<f8', 'fortran_order': False, 'shape': (1, 2), }"
                .to_vec();
        bytes.resize(10 + 0x76 - 1, b' ');
        bytes.push(b'\n');
        bytes.extend_from_slice(&1.5f64.to_le_bytes());
        bytes.extend_from_slice(&(-2.0f64).to_le_bytes());
        let a = parse_npy(&bytes).unwrap();
        assert_eq!(a.shape, vec![1, 2]);
        assert_eq!(a.data, NpyData::F64(vec![1.5, -2.0]));
    }

    #[test]
    fn rejects_bad_files_with_typed_errors() {
        let good = encode_npy(&NpyArray {
            shape: vec![2],
            data: NpyData::F32(vec![1.0, 2.0]),
        })
        .unwrap();
        assert!(matches!(
            parse_npy(&good[..good.len() - 1]),
            Err(NpyError::Format(_))
        ));
        assert!(matches!(parse_npy(b"not numpy"), Err(NpyError::Format(_))));
        let replaced = |from: &[u8], to: &[u8]| {
            let mut b = good.clone();
            let at = b.windows(from.len()).position(|w| w == from).unwrap();
            b[at..at + from.len()].copy_from_slice(to);
            b
        };
        assert!(matches!(
            parse_npy(&replaced(b"<f4", b">f4")),
            Err(NpyError::UnsupportedDtype(_))
        ));
        assert!(matches!(
            parse_npy(&replaced(b"False", b"True ")),
            Err(NpyError::FortranOrder)
        ));
        let bad = NpyArray {
            shape: vec![3],
            data: NpyData::U8(vec![1]),
        };
        assert!(matches!(encode_npy(&bad), Err(NpyError::Content(_))));
    }
}
