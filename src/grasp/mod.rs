//! The grasp type in the GraspNet-1Billion / graspnetAPI convention, the gripper
//! model, the 300 approach views, grasp NMS and the collision check.
//!
//! Convention (graspnet-spec §1.2): rotation column 0 is the approach (palm to
//! fingertips), column 1 the closing axis (fingers at ±width/2), column 2 =
//! column 0 × column 1; the translation is the grasp point and the fingertips sit
//! at `translation + depth * approach`.

pub mod collision;
pub mod gripper;
pub mod nms;
pub mod views;

use std::path::Path;

use crate::formats::npy::{NpyArray, NpyData, NpyError, read_npy, write_npy};
use crate::geometry::{Matrix3, Point3, Vector3};

/// Finger thickness along the gripper z axis that every prediction writes (m).
pub const GRASP_HEIGHT: f32 = 0.02;
/// Widest opening of the GraspNet gripper (m).
pub const MAX_WIDTH: f32 = 0.1;

/// One 6-DoF parallel-jaw grasp in the frame of the cloud it was planned on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Grasp {
    /// Higher is better.
    pub score: f32,
    /// Jaw opening along the closing axis (m), in [0, 0.1].
    pub width: f32,
    /// Finger thickness along gripper z (m).
    pub height: f32,
    /// Distance from the grasp point to the fingertip plane along the approach (m).
    pub depth: f32,
    /// Columns: approach, closing axis, approach × closing.
    pub rotation: Matrix3,
    /// The grasp point.
    pub translation: Vector3,
    /// Object id (-1 when unknown, as predictions write).
    pub object_id: i32,
}

/// Floats per graspnetAPI grasp row: score, width, height, depth, R (9,
/// row-major), t (3), object_id (graspnet-spec §1.1).
pub const GRASP_ROW_LEN: usize = 17;

impl Default for Grasp {
    /// graspnetAPI's empty grasp: score 0, width 0.02, height 0.02, depth 0.02,
    /// R = I, t = 0, object id −1.
    fn default() -> Self {
        Self {
            score: 0.0,
            width: 0.02,
            height: GRASP_HEIGHT,
            depth: 0.02,
            rotation: Matrix3::identity(),
            translation: Vector3::zeros(),
            object_id: -1,
        }
    }
}

impl Grasp {
    /// The graspnetAPI 17-float row (R row-major at 4..13, t at 13..16).
    pub fn to_row(&self) -> [f32; GRASP_ROW_LEN] {
        let mut row = [0.0; GRASP_ROW_LEN];
        row[0] = self.score;
        row[1] = self.width;
        row[2] = self.height;
        row[3] = self.depth;
        for r in 0..3 {
            for c in 0..3 {
                row[4 + 3 * r + c] = self.rotation[(r, c)];
            }
        }
        row[13..16].copy_from_slice(self.translation.as_slice());
        row[16] = self.object_id as f32;
        row
    }

    /// A grasp from a graspnetAPI row (the object id is rounded to the nearest
    /// integer; the rotation is taken as written, not re-orthonormalised).
    pub fn from_row(row: &[f32; GRASP_ROW_LEN]) -> Self {
        Self {
            score: row[0],
            width: row[1],
            height: row[2],
            depth: row[3],
            rotation: Matrix3::from_fn(|r, c| row[4 + 3 * r + c]),
            translation: Vector3::new(row[13], row[14], row[15]),
            object_id: row[16].round() as i32,
        }
    }

    /// Approach direction (rotation column 0, palm to fingertips).
    #[inline]
    pub fn approach(&self) -> Vector3 {
        self.rotation.column(0).into_owned()
    }

    /// Closing axis (rotation column 1; fingers at ±width/2 along it).
    #[inline]
    pub fn closing_axis(&self) -> Vector3 {
        self.rotation.column(1).into_owned()
    }

    /// Centre of the fingertip line: `t + depth·approach` (spec §1.2).
    #[inline]
    pub fn fingertip_centre(&self) -> Point3 {
        Point3::from(self.translation + self.approach() * self.depth)
    }
}

/// Why a grasp file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum GraspFileError {
    /// The underlying `.npy` failed.
    #[error(transparent)]
    Npy(#[from] NpyError),
    /// The array is not (N, 17) of f32 or f64.
    #[error("grasp array must be (N, 17) f32 or f64, got shape {shape:?} of {dtype}")]
    Shape {
        /// Shape found.
        shape: Vec<usize>,
        /// dtype found.
        dtype: &'static str,
    },
}

/// Opens every grasp by `margin` (m), up to `max_width`; a grasp already at
/// or past `max_width` keeps its width.
pub fn widen(grasps: &mut [Grasp], margin: f32, max_width: f32) {
    for g in grasps {
        g.width = (g.width + margin).min(max_width.max(g.width));
    }
}

/// Grasps from an (N, 17) array of f32 or f64 rows (graspnetAPI dumps f64, GSNet f32).
pub fn grasps_from_npy(array: &NpyArray) -> Result<Vec<Grasp>, GraspFileError> {
    let values = match &array.data {
        NpyData::F32(v) => v.clone(),
        NpyData::F64(v) => v.iter().map(|&x| x as f32).collect(),
        other => {
            return Err(GraspFileError::Shape {
                shape: array.shape.clone(),
                dtype: match other {
                    NpyData::U8(_) => "u8",
                    NpyData::U16(_) => "u16",
                    NpyData::I32(_) => "i32",
                    _ => "u32",
                },
            });
        }
    };
    let ok_shape = array.shape.len() == 2 && array.shape[1] == GRASP_ROW_LEN
        || array.shape.len() == 1 && array.shape[0] == 0;
    if !ok_shape {
        return Err(GraspFileError::Shape {
            shape: array.shape.clone(),
            dtype: if matches!(array.data, NpyData::F32(_)) {
                "f32"
            } else {
                "f64"
            },
        });
    }
    Ok(values
        .chunks_exact(GRASP_ROW_LEN)
        .map(|row| Grasp::from_row(row.try_into().expect("17-float chunk")))
        .collect())
}

/// An (N, 17) f32 array of grasp rows.
pub fn grasps_to_npy(grasps: &[Grasp]) -> NpyArray {
    NpyArray {
        shape: vec![grasps.len(), GRASP_ROW_LEN],
        data: NpyData::F32(grasps.iter().flat_map(|g| g.to_row()).collect()),
    }
}

/// Reads an `.npy` file of (N, 17) grasp rows (f32 or f64).
pub fn read_grasps_npy(path: &Path) -> Result<Vec<Grasp>, GraspFileError> {
    grasps_from_npy(&read_npy(path)?)
}

/// Writes grasps as an (N, 17) f32 `.npy` file.
pub fn write_grasps_npy(path: &Path, grasps: &[Grasp]) -> Result<(), GraspFileError> {
    Ok(write_npy(path, &grasps_to_npy(grasps))?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grasp::views::rotation_from_approach;

    fn sample_grasp() -> Grasp {
        Grasp {
            score: 0.75,
            width: 0.063,
            height: GRASP_HEIGHT,
            depth: 0.03,
            rotation: rotation_from_approach(&Vector3::new(0.2, -0.4, 0.9), 0.7),
            translation: Vector3::new(0.01, -0.12, 0.55),
            object_id: 7,
        }
    }

    #[test]
    fn row_round_trips_and_is_row_major() {
        let g = sample_grasp();
        let row = g.to_row();
        assert_eq!(row[5], g.rotation[(0, 1)]);
        assert_eq!(row[7], g.rotation[(1, 0)]);
        assert_eq!(row[15], 0.55);
        assert_eq!(row[16], 7.0);
        assert_eq!(Grasp::from_row(&row), g);
        let fingertip = g.fingertip_centre();
        assert!((fingertip.coords - (g.translation + g.approach() * 0.03)).norm() < 1e-7);
    }

    #[test]
    fn widening_adds_the_margin_up_to_the_maximum_width() {
        let with_width = |width| Grasp {
            width,
            ..sample_grasp()
        };
        let mut grasps = vec![with_width(0.03), with_width(0.075), with_width(0.09)];
        widen(&mut grasps, 0.01, 0.08);
        assert!((grasps[0].width - 0.04).abs() < 1e-7);
        assert_eq!(grasps[1].width, 0.08);
        // Already past the maximum: unchanged, never narrowed.
        assert_eq!(grasps[2].width, 0.09);
        widen(&mut grasps, 0.0, MAX_WIDTH);
        assert!((grasps[0].width - 0.04).abs() < 1e-7);
    }

    #[test]
    fn rows_round_trip_through_npy_files_f32_and_f64() {
        let dir = std::env::temp_dir().join(format!("occugrasp-grasp-npy-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let grasps = vec![sample_grasp(), Grasp::default()];
        let path = dir.join("g.npy");
        write_grasps_npy(&path, &grasps).unwrap();
        assert_eq!(read_grasps_npy(&path).unwrap(), grasps);
        // f64 rows, as graspnetAPI saves them.
        let f64_rows = NpyArray {
            shape: vec![2, GRASP_ROW_LEN],
            data: NpyData::F64(
                grasps
                    .iter()
                    .flat_map(|g| g.to_row())
                    .map(f64::from)
                    .collect(),
            ),
        };
        write_npy(&path, &f64_rows).unwrap();
        assert_eq!(read_grasps_npy(&path).unwrap(), grasps);
        let wrong = NpyArray {
            shape: vec![2, 16],
            data: NpyData::F32(vec![0.0; 32]),
        };
        write_npy(&path, &wrong).unwrap();
        assert!(matches!(
            read_grasps_npy(&path),
            Err(GraspFileError::Shape { .. })
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
