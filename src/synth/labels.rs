//! Per-object grasp labels in the object frame (graspnet-spec §1.5, §3.1),
//! computed once per object on its exact geometry and cached on disk.
//!
//! For every surface point p (about 5 mm apart, capped) × 300 views × 12
//! angles × 4 depths: approach a = −view, rotation R = R(a, θ) (spec §1.3),
//! fingertip centre c = p + depth·a. The jaws close on the object along R's
//! closing axis from ±[`LabelConfig::jaw_start`] (see [`crate::synth::contact`]);
//! no contact pair, or a width above the maximum, is "no grasp" (μ code 0).
//! Otherwise width = contact distance + [`LabelConfig::width_margin`], the μ
//! code is the smallest μ ∈ {0.1..1.0} of the antipodal test (k = μ·10, 0 =
//! none) and self-collision is the evaluation gripper (spec §1.4 (b): two
//! fingers and the palm, as boxes at that width and depth) intersecting the
//! exact shape. Self-collision is evaluated only where a grasp exists (μ > 0);
//! elsewhere it is stored as false.
//!
//! Layout: entry `g = ((p·300 + v)·12 + a)·4 + d`.
//!
//! Cache file `<dir>/<object name>-<key>.safetensors` (version
//! [`LABEL_FORMAT_VERSION`]): `points` (N,3) f32, `normals` (N,3) f32, `mu`
//! (N,300,12,4) u8, `width` (N,300,12,4) f16 (m), `collision` (N,300,6) u8
//! bitset (bit `g % 8` of byte `g / 8` within each point's 1800 bytes), and
//! `meta` u8: UTF-8 JSON `{format, version, key, object, config}`. The key is
//! an FNV-1a hash of the object spec, the label config and the version, so a
//! change to either recomputes.

use std::path::{Path, PathBuf};

use half::f16;
use parry3d::query::intersection_test;
use parry3d::shape::Cuboid;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::geometry::convert::{pose_to_parry, vector_to_parry};
use crate::geometry::{Isometry3, Point3, Vector3};
use crate::grasp::gripper::EvalGripper;
use crate::grasp::views::{NUM_ANGLES, NUM_DEPTHS, NUM_VIEWS, depth_bin, view_angle_rotations};
use crate::synth::contact::{close_jaws, min_friction_code};
use crate::synth::objects::{ObjectModel, ObjectSpec};

/// Version of the label computation and file layout; bump on any change.
pub const LABEL_FORMAT_VERSION: u32 = 1;
/// Grasps per label point: 300 views × 12 angles × 4 depths.
pub const GRASPS_PER_POINT: usize = NUM_VIEWS * NUM_ANGLES * NUM_DEPTHS;

/// How labels are computed (part of the cache key).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LabelConfig {
    /// Surface point spacing (m): one point per voxel of this edge.
    pub point_spacing: f32,
    /// At most this many points per object (a seeded random subset beyond).
    pub max_points: usize,
    /// Each jaw starts this far from the fingertip centre (m): half the
    /// widest opening.
    pub jaw_start: f32,
    /// Added to the contact distance to form the label width (m): 5 mm of
    /// clearance per side, so the fingers stand just off the contacts.
    pub width_margin: f32,
    /// Widest valid label width (m).
    pub max_width: f32,
    /// Seed for point sampling and capping.
    pub seed: u64,
}

impl Default for LabelConfig {
    fn default() -> Self {
        Self {
            point_spacing: 0.005,
            max_points: 512,
            jaw_start: 0.05,
            width_margin: 0.01,
            max_width: crate::grasp::MAX_WIDTH,
            seed: 0,
        }
    }
}

/// Labels of one object (object frame).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ObjectLabels {
    /// Label (grasp) points on the surface.
    pub points: Vec<Point3>,
    /// Outward surface normal at each point.
    pub normals: Vec<Vector3>,
    /// μ code per grasp: 0 = no force closure (or no grasp), k = μ k/10.
    pub mu: Vec<u8>,
    /// Label width per grasp (m); 0 where there is no grasp.
    pub width: Vec<f32>,
    /// The evaluation gripper meets the object itself (only set where μ > 0).
    pub self_collision: Vec<bool>,
}

impl ObjectLabels {
    /// Flat index of (point, view, angle, depth).
    #[inline]
    pub fn index(point: usize, view: usize, angle: usize, depth: usize) -> usize {
        ((point * NUM_VIEWS + view) * NUM_ANGLES + angle) * NUM_DEPTHS + depth
    }

    /// Whether grasp `g` is a positive: force closure at some label μ and no
    /// self-collision.
    #[inline]
    pub fn positive(&self, g: usize) -> bool {
        self.mu[g] > 0 && !self.self_collision[g]
    }

    /// μ of grasp `g` (`None` when not force closure at μ ≤ 1).
    #[inline]
    pub fn friction(&self, g: usize) -> Option<f32> {
        (self.mu[g] > 0).then(|| f32::from(self.mu[g]) / 10.0)
    }

    /// Number of label points.
    pub fn num_points(&self) -> usize {
        self.points.len()
    }
}

/// Why labels could not be cached or loaded.
#[derive(Debug, thiserror::Error)]
pub enum LabelError {
    /// Filesystem failure.
    #[error("label cache io at {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The safetensors file could not be written or read.
    #[error("label cache file {path}: {message}")]
    File {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
}

/// Per-point label arrays (one point's 14 400 grasps).
pub(crate) struct PointLabels {
    pub(crate) mu: Vec<u8>,
    pub(crate) width: Vec<f32>,
    pub(crate) collision: Vec<bool>,
}

/// Computes the labels of `object` (parallel over points with rayon).
pub fn compute_labels(object: &ObjectModel, config: &LabelConfig) -> ObjectLabels {
    let (points, normals) = label_points(object, config);
    let per_point: Vec<PointLabels> = points
        .par_iter()
        .map(|p| label_point(object, config, p))
        .collect();
    let mut labels = ObjectLabels {
        points,
        normals,
        mu: Vec::with_capacity(per_point.len() * GRASPS_PER_POINT),
        width: Vec::with_capacity(per_point.len() * GRASPS_PER_POINT),
        self_collision: Vec::with_capacity(per_point.len() * GRASPS_PER_POINT),
    };
    for pl in per_point {
        labels.mu.extend_from_slice(&pl.mu);
        labels.width.extend_from_slice(&pl.width);
        labels.self_collision.extend_from_slice(&pl.collision);
    }
    labels
}

/// Surface points and normals for labelling: `point_spacing` samples, capped
/// at `max_points` by a seeded shuffle (so the kept set is uniform).
pub fn label_points(object: &ObjectModel, config: &LabelConfig) -> (Vec<Point3>, Vec<Vector3>) {
    let mut samples = object.surface_samples(config.point_spacing, config.seed);
    if samples.len() > config.max_points {
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed ^ 0xCA9);
        samples.shuffle(&mut rng);
        samples.truncate(config.max_points);
    }
    samples.into_iter().unzip()
}

/// All 14 400 grasps of one surface point.
pub(crate) fn label_point(object: &ObjectModel, config: &LabelConfig, p: &Point3) -> PointLabels {
    let rotations = view_angle_rotations();
    let gripper = EvalGripper::default();
    let exact = object.exact();
    let mut out = PointLabels {
        mu: vec![0; GRASPS_PER_POINT],
        width: vec![0.0; GRASPS_PER_POINT],
        collision: vec![false; GRASPS_PER_POINT],
    };
    for (va, r) in rotations.iter().enumerate() {
        let approach = r.column(0).into_owned();
        let axis = r.column(1).into_owned();
        for d in 0..NUM_DEPTHS {
            let depth = depth_bin(d);
            let g = va * NUM_DEPTHS + d;
            let centre = p + approach * depth;
            let Some(contacts) = close_jaws(exact, &centre, &axis, 2.0 * config.jaw_start) else {
                continue;
            };
            let width = (contacts[1].0 - contacts[0].0).norm() + config.width_margin;
            if width > config.max_width {
                continue;
            }
            out.width[g] = width;
            out.mu[g] = min_friction_code(&contacts);
            if out.mu[g] > 0 {
                let pose = Isometry3::from_parts(
                    p.coords.into(),
                    nalgebra::UnitQuaternion::from_matrix(r),
                );
                out.collision[g] = gripper_hits_shape(object, &gripper, &pose, width, depth);
            }
        }
    }
    out
}

/// Whether the evaluation gripper at `grasp_pose` (gripper -> object frame)
/// with this width and depth intersects the object's exact shape.
pub fn gripper_hits_shape(
    object: &ObjectModel,
    gripper: &EvalGripper,
    grasp_pose: &Isometry3,
    width: f32,
    depth: f32,
) -> bool {
    let shape_pose = parry3d::math::Pose::IDENTITY;
    gripper.part_boxes(width, depth).iter().any(|b| {
        let box_pose = pose_to_parry(&(grasp_pose * nalgebra::Translation3::from(b.centre)));
        let cuboid = Cuboid::new(vector_to_parry(&b.half_extents));
        intersection_test(&box_pose, &cuboid, &shape_pose, object.shape.as_ref())
            .map_or(true, |i| i.intersecting)
    })
}

/// The cache key of (object spec, config, format version): 16 hex digits.
pub fn cache_key(spec: &ObjectSpec, config: &LabelConfig) -> String {
    let text = serde_json::json!({"v": LABEL_FORMAT_VERSION, "object": spec, "config": config})
        .to_string();
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in text.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// The cache file of `object` under `dir`.
pub fn cache_path(dir: &Path, object: &ObjectModel, config: &LabelConfig) -> PathBuf {
    dir.join(format!(
        "{}-{}.safetensors",
        object.name,
        cache_key(&object.spec, config)
    ))
}

/// Labels from the cache under `dir`, computing and storing them on a miss
/// (or when the file's version/key do not match).
pub fn load_or_compute(
    object: &ObjectModel,
    config: &LabelConfig,
    dir: &Path,
) -> Result<ObjectLabels, LabelError> {
    let path = cache_path(dir, object, config);
    if path.exists()
        && let Ok(labels) = load_labels(&path, &cache_key(&object.spec, config))
    {
        return Ok(labels);
    }
    let labels = compute_labels(object, config);
    std::fs::create_dir_all(dir).map_err(|source| LabelError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    save_labels(&path, object, config, &labels)?;
    Ok(labels)
}

fn file_error(path: &Path, e: impl std::fmt::Display) -> LabelError {
    LabelError::File {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// Writes labels to `path` (via a temporary file and a rename, so a reader
/// never sees a partial file).
pub fn save_labels(
    path: &Path,
    object: &ObjectModel,
    config: &LabelConfig,
    labels: &ObjectLabels,
) -> Result<(), LabelError> {
    use candle_core::{Device, Tensor};
    let n = labels.points.len();
    let meta = serde_json::json!({
        "format": "occugrasp-object-labels",
        "version": LABEL_FORMAT_VERSION,
        "key": cache_key(&object.spec, config),
        "object": object.spec,
        "name": object.name,
        "config": config,
    })
    .to_string();
    let meta_len = meta.len();
    let flat = |v: &[Point3]| v.iter().flat_map(|p| [p.x, p.y, p.z]).collect::<Vec<f32>>();
    let normals: Vec<f32> = labels
        .normals
        .iter()
        .flat_map(|p| [p.x, p.y, p.z])
        .collect();
    let mut bits = vec![0u8; n * GRASPS_PER_POINT / 8];
    for (g, &c) in labels.self_collision.iter().enumerate() {
        if c {
            bits[g / 8] |= 1 << (g % 8);
        }
    }
    let dev = Device::Cpu;
    let grid = (n, NUM_VIEWS, NUM_ANGLES, NUM_DEPTHS);
    let e = |e: candle_core::Error| file_error(path, e);
    let tensors = [
        (
            "points",
            Tensor::from_vec(flat(&labels.points), (n, 3), &dev).map_err(e)?,
        ),
        (
            "normals",
            Tensor::from_vec(normals, (n, 3), &dev).map_err(e)?,
        ),
        (
            "mu",
            Tensor::from_vec(labels.mu.clone(), grid, &dev).map_err(e)?,
        ),
        (
            "width",
            Tensor::from_vec(
                labels
                    .width
                    .iter()
                    .map(|&w| f16::from_f32(w))
                    .collect::<Vec<_>>(),
                grid,
                &dev,
            )
            .map_err(e)?,
        ),
        (
            "collision",
            Tensor::from_vec(bits, (n, NUM_VIEWS, NUM_ANGLES * NUM_DEPTHS / 8), &dev).map_err(e)?,
        ),
        (
            "meta",
            Tensor::from_vec(meta.into_bytes(), meta_len, &dev).map_err(e)?,
        ),
    ];
    let map: std::collections::HashMap<String, Tensor> = tensors
        .into_iter()
        .map(|(k, t)| (k.to_string(), t))
        .collect();
    let tmp = path.with_extension(format!("tmp{}", std::process::id()));
    candle_core::safetensors::save(&map, &tmp).map_err(e)?;
    std::fs::rename(&tmp, path).map_err(|source| LabelError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads labels from `path`, checking format, version and (if given) key.
pub fn load_labels(path: &Path, expected_key: &str) -> Result<ObjectLabels, LabelError> {
    use candle_core::{DType, Device};
    let tensors =
        candle_core::safetensors::load(path, &Device::Cpu).map_err(|e| file_error(path, e))?;
    let get = |name: &str| {
        tensors
            .get(name)
            .ok_or_else(|| file_error(path, format!("missing tensor {name:?}")))
    };
    let e = |e: candle_core::Error| file_error(path, e);
    let meta = get("meta")?.to_vec1::<u8>().map_err(e)?;
    let meta: serde_json::Value = serde_json::from_slice(&meta).map_err(|x| file_error(path, x))?;
    if meta["format"] != "occugrasp-object-labels" || meta["version"] != LABEL_FORMAT_VERSION {
        return Err(file_error(path, format!("unsupported label file {meta}")));
    }
    if meta["key"] != expected_key {
        return Err(file_error(
            path,
            format!("key {} != expected {expected_key}", meta["key"]),
        ));
    }
    let vec3 = |name: &str| -> Result<Vec<[f32; 3]>, LabelError> {
        Ok(get(name)?
            .to_vec2::<f32>()
            .map_err(e)?
            .into_iter()
            .map(|r| [r[0], r[1], r[2]])
            .collect())
    };
    let points: Vec<Point3> = vec3("points")?.into_iter().map(Point3::from).collect();
    let normals: Vec<Vector3> = vec3("normals")?.into_iter().map(Vector3::from).collect();
    let n = points.len();
    let flat_u8 = |name: &str| -> Result<Vec<u8>, LabelError> {
        get(name)?
            .flatten_all()
            .map_err(e)?
            .to_vec1::<u8>()
            .map_err(e)
    };
    let mu = flat_u8("mu")?;
    let bits = flat_u8("collision")?;
    let width: Vec<f32> = get("width")?
        .flatten_all()
        .and_then(|t| t.to_dtype(DType::F32))
        .and_then(|t| t.to_vec1::<f32>())
        .map_err(e)?;
    let total = n * GRASPS_PER_POINT;
    if mu.len() != total || width.len() != total || bits.len() * 8 != total || normals.len() != n {
        return Err(file_error(
            path,
            "tensor sizes disagree with the point count",
        ));
    }
    let self_collision = (0..total)
        .map(|g| bits[g / 8] & (1 << (g % 8)) != 0)
        .collect();
    Ok(ObjectLabels {
        points,
        normals,
        mu,
        width,
        self_collision,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grasp::views::{nearest_view, template_views};
    use crate::synth::objects::{Family, Split};

    fn test_box() -> ObjectModel {
        let spec = ObjectSpec {
            family: Family::Box,
            dims: vec![0.04, 0.06, 0.1],
            seed: 0,
        };
        ObjectModel::build(1, Split::Seen, spec).unwrap()
    }

    #[test]
    fn top_face_grasps_of_a_box_close_on_the_side_faces() {
        let obj = test_box();
        let config = LabelConfig::default();
        let labels = label_point(&obj, &config, &Point3::new(0.0, 0.0, 0.05));
        // View nearest +z: approach nearly straight down into the box.
        let v = nearest_view(&Vector3::z());
        let mut best_positive_axis = None;
        for a in 0..NUM_ANGLES {
            let g = (v * NUM_ANGLES + a) * NUM_DEPTHS + 1; // depth 0.02
            let r = view_angle_rotations()[v * NUM_ANGLES + a];
            let axis = r.column(1).into_owned();
            assert!(labels.width[g] > 0.0, "angle {a}: no grasp");
            if axis.x.abs() > 0.99 {
                // Across the 4 cm faces: nearly antipodal, μ 0.1, fingers clear.
                assert_eq!(labels.mu[g], 1, "angle {a}");
                assert!(
                    (labels.width[g] - 0.05).abs() < 0.002,
                    "{}",
                    labels.width[g]
                );
                assert!(!labels.collision[g]);
                best_positive_axis = Some(axis);
            }
        }
        assert!(best_positive_axis.is_some());
        // Approaching from below the top face (away from the box): the
        // fingertips are in free space, nothing to close on.
        let up = nearest_view(&-Vector3::z());
        for a in 0..NUM_ANGLES {
            for d in 0..NUM_DEPTHS {
                let g = (up * NUM_ANGLES + a) * NUM_DEPTHS + d;
                assert_eq!((labels.mu[g], labels.width[g]), (0, 0.0));
            }
        }
        assert!(template_views()[v].z > 0.99);
    }

    #[test]
    fn gripper_through_the_object_self_collides() {
        let obj = test_box();
        let gripper = EvalGripper::default();
        // Approach -z through the box centre, closing along x.
        let r = crate::grasp::views::rotation_from_approach(
            &-Vector3::z(),
            std::f32::consts::FRAC_PI_2,
        );
        assert!(r.column(1).x.abs() > 0.999);
        let rot = nalgebra::UnitQuaternion::from_matrix(&r);
        let at = |z: f32| Isometry3::from_parts(Vector3::new(0.0, 0.0, z).into(), rot);
        // Around the 4 cm faces at width 6 cm from the top face: clear.
        assert!(!gripper_hits_shape(&obj, &gripper, &at(0.05), 0.06, 0.02));
        // Narrower than the box: the fingers cut into it.
        assert!(gripper_hits_shape(&obj, &gripper, &at(0.05), 0.03, 0.02));
        // Pushed in so the palm sits inside the box.
        assert!(gripper_hits_shape(&obj, &gripper, &at(0.0), 0.06, 0.02));
        // Far away: clear.
        assert!(!gripper_hits_shape(&obj, &gripper, &at(0.3), 0.03, 0.02));
    }

    #[test]
    fn cache_round_trips_and_checks_its_key() {
        let obj = test_box();
        let config = LabelConfig {
            max_points: 3,
            ..LabelConfig::default()
        };
        let dir = std::env::temp_dir().join(format!("occugrasp-labels-{}", std::process::id()));
        let labels = load_or_compute(&obj, &config, &dir).unwrap();
        assert_eq!(labels.num_points(), 3);
        assert_eq!(labels.mu.len(), 3 * GRASPS_PER_POINT);
        assert!(labels.mu.contains(&1));
        assert!(labels.self_collision.contains(&true));
        let path = cache_path(&dir, &obj, &config);
        let loaded = load_labels(&path, &cache_key(&obj.spec, &config)).unwrap();
        assert_eq!(loaded.points, labels.points);
        assert_eq!(loaded.mu, labels.mu);
        assert_eq!(loaded.self_collision, labels.self_collision);
        assert!(
            loaded
                .width
                .iter()
                .zip(&labels.width)
                .all(|(a, b)| (a - b).abs() < 5e-5)
        );
        assert!(load_labels(&path, "0000000000000000").is_err());
        let other = LabelConfig {
            width_margin: 0.012,
            ..config.clone()
        };
        assert_ne!(cache_key(&obj.spec, &other), cache_key(&obj.spec, &config));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
