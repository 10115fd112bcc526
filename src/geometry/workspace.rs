//! Preprocessing that inference and training share: drop invalid points, crop
//! the workspace, sample a fixed number of points.
//!
//! The crop follows GSNet's training crop (graspnet-spec §2.1): without a
//! workspace from the caller, find the table plane (seeded RANSAC), take the
//! box around the points above it in the table frame, enlarge it by 2 cm on
//! every side and keep every point inside, table points included.
//!
//! Training does not call [`preprocess`]: its clouds were cropped by the
//! synthesizer with the true table frame and object ids
//! (`synth::render::workspace_crop`), and it only samples them, with this
//! module's [`sample_indices_with`]. Both crops keep every object point; their
//! boxes are rotated against each other about the table normal (here the box
//! axes follow the camera's x axis), so they differ in some table points
//! (test `the_service_crop_keeps_every_object_point_training_saw`).
//!
//! Everything is deterministic for a given seed.

use rand::seq::index;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{Isometry3, Matrix3, Point3, UnitQuaternion, Vector3};

/// Margin added around the points above the table (m), as GSNet's `outlier`.
pub const TABLE_BOX_MARGIN: f32 = 0.02;
/// A point within this distance of the plane is a table point (m).
pub const TABLE_INLIER_DISTANCE: f32 = 0.01;
/// RANSAC hypotheses tried per plane fit.
pub const RANSAC_ITERATIONS: usize = 200;
/// RANSAC scores hypotheses on at most this many points (evenly strided).
const RANSAC_SCORE_POINTS: usize = 4096;
/// Fewer points above the table than this means there is nothing to crop to.
const MIN_POINTS_ABOVE_TABLE: usize = 10;

/// A box given by its corners in some frame, plus the transform taking camera
/// points into that frame. An axis-aligned box in the camera frame uses the
/// identity.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Crop {
    pub frame_from_camera: Isometry3,
    pub min: Point3,
    pub max: Point3,
}

impl Crop {
    /// An axis-aligned box in the camera frame.
    pub fn camera_aligned(min: Point3, max: Point3) -> Self {
        Self::in_frame(Isometry3::identity(), min, max)
    }

    /// A box in the frame `frame_from_camera` maps camera points into.
    pub fn in_frame(frame_from_camera: Isometry3, min: Point3, max: Point3) -> Self {
        Self {
            frame_from_camera,
            min,
            max,
        }
    }

    /// Whether a camera-frame point lies inside the box (bounds inclusive).
    pub fn contains(&self, camera_point: &Point3) -> bool {
        let p = self.frame_from_camera * camera_point;
        (0..3).all(|axis| p[axis] >= self.min[axis] && p[axis] <= self.max[axis])
    }
}

/// A plane `normal · p + offset = 0`, with the unit normal pointing to the
/// side the camera (the frame origin) is on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plane {
    pub normal: Vector3,
    pub offset: f32,
}

impl Plane {
    /// Signed distance; positive on the camera's side (above the table).
    pub fn signed_distance(&self, p: &Point3) -> f32 {
        self.normal.dot(&p.coords) + self.offset
    }

    /// The table frame: origin at the foot of the camera origin on the plane,
    /// z along the normal, x along the camera x axis projected on the plane.
    pub fn table_from_camera(&self) -> Isometry3 {
        let z = self.normal;
        let seed_x = if z.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let x = (seed_x - z * z.dot(&seed_x)).normalize();
        let y = z.cross(&x);
        let camera_from_table_rotation = Matrix3::from_columns(&[x, y, z]);
        let origin_in_camera = -z * self.offset;
        let rotation = UnitQuaternion::from_matrix(&camera_from_table_rotation).inverse();
        let translation = -(rotation * origin_in_camera);
        Isometry3::from_parts(translation.into(), rotation)
    }
}

/// How to crop before sampling.
#[derive(Clone, Copy, Debug)]
pub enum CropMode {
    /// Keep every valid point.
    None,
    /// The caller's box.
    Given(Crop),
    /// Find the table plane and keep the box around what stands on it.
    Table,
}

/// The sampled cloud handed to the model.
#[derive(Clone, Debug)]
pub struct Preprocessed {
    /// Exactly the requested number of points (duplicates pad small clouds).
    pub points: Vec<Point3>,
    /// For each sampled point, its index in the input cloud.
    pub source_index: Vec<usize>,
    /// Indices in the input cloud of the valid points inside the crop
    /// (before sampling).
    pub cropped_index: Vec<usize>,
    /// The crop that was applied, if any.
    pub crop: Option<Crop>,
    /// The table plane, when [`CropMode::Table`] found one.
    pub table: Option<Plane>,
}

/// Why preprocessing produced no cloud.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum PreprocessError {
    #[error("{valid} of {total} points are finite and non-zero; at least {needed} are needed")]
    TooFewValid {
        total: usize,
        valid: usize,
        needed: usize,
    },
    #[error(
        "only {inside} of {valid} valid points lie inside the workspace; at least {needed} are needed"
    )]
    TooFewInWorkspace {
        valid: usize,
        inside: usize,
        needed: usize,
    },
}

/// A point a sensor writes for "no reading": non-finite, or exactly the origin.
pub fn is_valid_point(p: &Point3) -> bool {
    p.coords.iter().all(|c| c.is_finite()) && p.coords != Vector3::zeros()
}

/// Drops invalid points, crops, then samples `num_points` points.
///
/// `min_points` is how many valid points (and points inside the crop) must
/// remain; fewer is an error rather than a cloud of duplicates. With
/// [`CropMode::Table`] and no table found (or nothing standing on it), no crop
/// is applied and `table`/`crop` are `None`.
pub fn preprocess(
    cloud: &[Point3],
    mode: CropMode,
    num_points: usize,
    min_points: usize,
    seed: u64,
) -> Result<Preprocessed, PreprocessError> {
    let valid: Vec<usize> = (0..cloud.len())
        .filter(|&i| is_valid_point(&cloud[i]))
        .collect();
    let needed = min_points.max(1);
    if valid.len() < needed {
        return Err(PreprocessError::TooFewValid {
            total: cloud.len(),
            valid: valid.len(),
            needed,
        });
    }
    let (crop, table) = match mode {
        CropMode::None => (None, None),
        CropMode::Given(crop) => (Some(crop), None),
        CropMode::Table => {
            let valid_points: Vec<Point3> = valid.iter().map(|&i| cloud[i]).collect();
            match fit_table_plane(&valid_points, seed) {
                Some(plane) => (table_workspace(&valid_points, &plane), Some(plane)),
                None => (None, None),
            }
        }
    };
    let inside: Vec<usize> = match &crop {
        Some(crop) => valid
            .iter()
            .copied()
            .filter(|&i| crop.contains(&cloud[i]))
            .collect(),
        None => valid,
    };
    if inside.len() < needed {
        let valid_count = cloud.iter().filter(|p| is_valid_point(p)).count();
        return Err(PreprocessError::TooFewInWorkspace {
            valid: valid_count,
            inside: inside.len(),
            needed,
        });
    }
    let picks = sample_indices(inside.len(), num_points, seed);
    let source_index: Vec<usize> = picks.iter().map(|&k| inside[k]).collect();
    let points = source_index.iter().map(|&i| cloud[i]).collect();
    Ok(Preprocessed {
        points,
        source_index,
        cropped_index: inside,
        crop,
        table,
    })
}

/// Picks `wanted` indices in `0..available`: without replacement when there
/// are enough, else all of them plus duplicates drawn with replacement (as
/// GSNet pads small clouds). Deterministic for a seed.
pub fn sample_indices(available: usize, wanted: usize, seed: u64) -> Vec<usize> {
    sample_indices_with(available, wanted, &mut seeded(seed, 2))
}

/// The points at [`sample_indices`]`(points.len(), wanted, seed)`.
pub fn sample_points(points: &[Point3], wanted: usize, seed: u64) -> Vec<Point3> {
    sample_indices(points.len(), wanted, seed)
        .iter()
        .map(|&i| points[i])
        .collect()
}

/// [`sample_indices`] drawing from `rng` (training carries one RNG through
/// a whole run).
pub fn sample_indices_with(available: usize, wanted: usize, rng: &mut impl Rng) -> Vec<usize> {
    if available == 0 {
        return Vec::new();
    }
    if available >= wanted {
        return index::sample(rng, available, wanted).into_vec();
    }
    let mut picks: Vec<usize> = (0..available).collect();
    picks.extend((available..wanted).map(|_| rng.random_range(0..available)));
    picks
}

/// Fits the dominant plane with seeded RANSAC, then refines it by least
/// squares on its inliers. `None` for fewer than 3 points or a degenerate cloud.
pub fn fit_table_plane(points: &[Point3], seed: u64) -> Option<Plane> {
    if points.len() < 3 {
        return None;
    }
    let stride = points.len().div_ceil(RANSAC_SCORE_POINTS);
    let scoring = ScoringPoints::new(points.iter().step_by(stride));
    let mut rng = seeded(seed, 1);
    let mut best: Option<(usize, Plane)> = None;
    for _ in 0..RANSAC_ITERATIONS {
        let pick = index::sample(&mut rng, points.len(), 3);
        let Some(plane) = plane_through(
            &points[pick.index(0)],
            &points[pick.index(1)],
            &points[pick.index(2)],
        ) else {
            continue;
        };
        let inliers = scoring.inliers(&plane);
        if best.is_none_or(|(count, _)| inliers > count) {
            best = Some((inliers, plane));
        }
    }
    let (_, plane) = best?;
    Some(refine_plane(points, &plane).unwrap_or(plane))
}

/// The box around the points standing on `plane`, in the table frame, grown by
/// [`TABLE_BOX_MARGIN`]; its bottom sits the margin below the table surface so
/// the table points under the objects are kept. `None` when (almost) nothing
/// stands on the plane.
pub fn table_workspace(points: &[Point3], plane: &Plane) -> Option<Crop> {
    let table_from_camera = plane.table_from_camera();
    let mut min = Point3::new(f32::INFINITY, f32::INFINITY, f32::INFINITY);
    let mut max = Point3::new(f32::NEG_INFINITY, f32::NEG_INFINITY, f32::NEG_INFINITY);
    let mut above = 0usize;
    for p in points {
        if plane.signed_distance(p) <= TABLE_INLIER_DISTANCE {
            continue;
        }
        above += 1;
        let q = table_from_camera * p;
        for axis in 0..3 {
            min[axis] = min[axis].min(q[axis]);
            max[axis] = max[axis].max(q[axis]);
        }
    }
    if above < MIN_POINTS_ABOVE_TABLE {
        return None;
    }
    let margin = Vector3::repeat(TABLE_BOX_MARGIN);
    let mut min = min - margin;
    min.z = -TABLE_BOX_MARGIN;
    Some(Crop::in_frame(table_from_camera, min, max + margin))
}

fn seeded(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

fn plane_through(a: &Point3, b: &Point3, c: &Point3) -> Option<Plane> {
    let normal = (b - a).cross(&(c - a));
    let norm = normal.norm();
    if norm.is_nan() || norm <= 1e-9 {
        return None;
    }
    Some(oriented(normal / norm, a))
}

/// The plane with this unit normal through `p`, flipped to face the origin.
fn oriented(normal: Vector3, p: &Point3) -> Plane {
    let offset = -normal.dot(&p.coords);
    if offset < 0.0 {
        Plane {
            normal: -normal,
            offset: -offset,
        }
    } else {
        Plane { normal, offset }
    }
}

/// The RANSAC scoring points as coordinate columns, so scoring a hypothesis
/// is one branch-free pass the compiler vectorises (200 hypotheses × 4,096
/// points were most of the preprocessing).
struct ScoringPoints {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
}

impl ScoringPoints {
    fn new<'a>(points: impl Iterator<Item = &'a Point3>) -> Self {
        let (mut x, mut y, mut z) = (Vec::new(), Vec::new(), Vec::new());
        for p in points {
            x.push(p.x);
            y.push(p.y);
            z.push(p.z);
        }
        Self { x, y, z }
    }

    /// Points within [`TABLE_INLIER_DISTANCE`] of `plane` (the same sum as
    /// [`Plane::signed_distance`]).
    fn inliers(&self, plane: &Plane) -> usize {
        let (n, d) = (plane.normal, plane.offset);
        self.x
            .iter()
            .zip(&self.y)
            .zip(&self.z)
            .map(|((&x, &y), &z)| {
                usize::from((n.x * x + n.y * y + n.z * z + d).abs() <= TABLE_INLIER_DISTANCE)
            })
            .sum()
    }
}

/// Least-squares plane through the inliers of `plane`: the centroid and the
/// covariance eigenvector of the smallest eigenvalue.
fn refine_plane(points: &[Point3], plane: &Plane) -> Option<Plane> {
    let mut sum = Vector3::zeros();
    let mut count = 0usize;
    for p in points
        .iter()
        .filter(|p| plane.signed_distance(p).abs() <= TABLE_INLIER_DISTANCE)
    {
        sum += p.coords;
        count += 1;
    }
    if count < 3 {
        return None;
    }
    let centroid = sum / count as f32;
    let mut covariance = Matrix3::zeros();
    for p in points
        .iter()
        .filter(|p| plane.signed_distance(p).abs() <= TABLE_INLIER_DISTANCE)
    {
        let d = p.coords - centroid;
        covariance += d * d.transpose();
    }
    let eigen = covariance.symmetric_eigen();
    let smallest = eigen.eigenvalues.imin();
    let normal = eigen
        .eigenvectors
        .column(smallest)
        .into_owned()
        .try_normalize(1e-9)?;
    Some(oriented(normal, &Point3::from(centroid)))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A table 0.6 m below a downward-looking camera with one 6 cm cube on it.
    fn table_with_cube() -> Vec<Point3> {
        let mut points = Vec::new();
        for i in 0..60 {
            for j in 0..60 {
                let (x, y) = (-0.3 + i as f32 * 0.01, -0.3 + j as f32 * 0.01);
                points.push(Point3::new(x, y, 0.6));
            }
        }
        for i in 0..12 {
            for j in 0..12 {
                let (x, y) = (0.1 + i as f32 * 0.005, 0.05 + j as f32 * 0.005);
                points.push(Point3::new(x, y, 0.54));
            }
        }
        points
    }

    #[test]
    fn ransac_finds_the_table_facing_the_camera() {
        let plane = fit_table_plane(&table_with_cube(), 7).expect("a plane");
        assert!(
            (plane.normal - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-3,
            "{plane:?}"
        );
        assert!((plane.offset - 0.6).abs() < 1e-3, "{plane:?}");
        assert!(plane.signed_distance(&Point3::new(0.0, 0.0, 0.54)) > 0.05);
    }

    #[test]
    fn table_crop_keeps_the_cube_and_the_table_under_it_only() {
        let cloud = table_with_cube();
        let out = preprocess(&cloud, CropMode::Table, 500, 10, 3).unwrap();
        let crop = out.crop.expect("a crop");
        assert!(crop.contains(&Point3::new(0.13, 0.08, 0.54)), "cube top");
        assert!(
            crop.contains(&Point3::new(0.13, 0.08, 0.6)),
            "table under the cube"
        );
        assert!(
            crop.contains(&Point3::new(0.09, 0.04, 0.6)),
            "table within the margin"
        );
        assert!(!crop.contains(&Point3::new(-0.2, -0.2, 0.6)), "far table");
        assert!(
            !crop.contains(&Point3::new(0.13, 0.08, 0.63)),
            "below the table"
        );
        assert_eq!(out.points.len(), 500);
        assert!(
            out.cropped_index.len() > 144 && out.cropped_index.len() < 400,
            "{}",
            out.cropped_index.len()
        );
    }

    #[test]
    fn sampling_is_seeded_without_replacement_and_pads_small_clouds() {
        let a = sample_indices(1000, 100, 5);
        assert_eq!(a, sample_indices(1000, 100, 5));
        assert_ne!(a, sample_indices(1000, 100, 6));
        let mut sorted = a.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), 100);
        let padded = sample_indices(10, 25, 1);
        assert_eq!(padded.len(), 25);
        assert_eq!(&padded[..10], &(0..10).collect::<Vec<_>>()[..]);
        assert!(padded.iter().all(|&i| i < 10));
        assert!(sample_indices(0, 3, 1).is_empty());
    }

    #[test]
    fn invalid_points_are_dropped_and_too_few_is_an_error() {
        let mut cloud = vec![Point3::new(f32::NAN, 0.0, 1.0), Point3::origin()];
        cloud.extend((0..20).map(|i| Point3::new(i as f32 * 0.01, 0.0, 1.0)));
        let out = preprocess(&cloud, CropMode::None, 30, 5, 0).unwrap();
        assert!(out.source_index.iter().all(|&i| i >= 2));
        assert_eq!(out.cropped_index.len(), 20);
        let err = preprocess(&cloud, CropMode::None, 30, 50, 0).unwrap_err();
        assert_eq!(
            err,
            PreprocessError::TooFewValid {
                total: 22,
                valid: 20,
                needed: 50
            }
        );
        let far = Crop::camera_aligned(Point3::new(5.0, 5.0, 5.0), Point3::new(6.0, 6.0, 6.0));
        assert!(matches!(
            preprocess(&cloud, CropMode::Given(far), 30, 5, 0),
            Err(PreprocessError::TooFewInWorkspace { inside: 0, .. })
        ));
    }

    #[test]
    fn table_frame_puts_the_table_at_z_zero() {
        let plane = Plane {
            normal: Vector3::new(0.0, -0.6, -0.8),
            offset: 0.5,
        };
        let table_from_camera = plane.table_from_camera();
        let on_table =
            Point3::from(-plane.normal * plane.offset) + Vector3::new(0.0, 0.8, -0.6) * 0.3;
        assert!((table_from_camera * on_table).z.abs() < 1e-5);
        let above = on_table + plane.normal * 0.1;
        assert!(((table_from_camera * above).z - 0.1).abs() < 1e-5);
    }
}
