//! Depth rendering of a scene by ray casting its exact geometry.
//!
//! Camera model: pinhole, OpenCV axes (x right, y down, z forward). Pixel
//! `(u, v)` (column, row, integer) looks along `((u − cx)/fx, (v − cy)/fy, 1)`,
//! so back-projection is the GraspNet one (spec §1.6):
//! `x = (u − cx)·z/fx`, `y = (v − cy)·z/fy`.
//!
//! Intrinsics: RealSense D435 as in graspnetAPI (1280×720, fx 927.17,
//! fy 927.37, cx 651.32, cy 349.62); the benchmark renders at half resolution,
//! 640×360, with every intrinsic halved (`cx' = (cx + 0.5)/2 − 0.5`).
//!
//! Rays go through a parry BVH whose leaves are the table and the objects; the
//! nearest hit gives depth, the object id (0 = table) and the surface normal
//! (used by the grazing-angle dropout of [`super::noise`]).

use crate::geometry::convert::{pose_to_parry, vector_from_parry, vector_to_parry};
use crate::geometry::{Isometry3, Point3, Vector3};
use crate::synth::scene::{Scene, TABLE_HALF_EXTENT, TABLE_ID, TABLE_THICKNESS};
use parry3d::bounding_volume::Aabb;
use parry3d::math::Pose3;
use parry3d::partitioning::{Bvh, BvhBuildStrategy};
use parry3d::query::Ray;
use parry3d::shape::SharedShape;
use rand::Rng;

pub use crate::geometry::camera::Intrinsics;

/// The benchmark's camera: the D435 at 1280×720 scaled by `1/downscale`
/// (2 gives 640×360: fx 463.585, fy 463.685, cx 325.41, cy 174.56).
pub fn benchmark_intrinsics(downscale: u32) -> Intrinsics {
    let d435 = Intrinsics::realsense_d435();
    d435.scaled_to(d435.width / downscale, d435.height / downscale)
}

/// How camera poses are drawn: on a spherical cap above the scene.
///
/// Stored in a dataset's manifest (datasets written before it was stored read
/// as the default cap), so a low-elevation set, where more of each object is
/// hidden, cannot be mixed up with a default one.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CameraCap {
    /// Elevation range above the table plane (radians).
    pub elevation: (f32, f32),
    /// Distance range from the look-at point (m).
    pub distance: (f32, f32),
    /// Look-at points are drawn within this radius (m) of the objects' centre.
    pub target_jitter: f32,
}

impl Default for CameraCap {
    fn default() -> Self {
        Self {
            elevation: (40f32.to_radians(), 85f32.to_radians()),
            distance: (0.4, 0.8),
            target_jitter: 0.03,
        }
    }
}

/// A camera pose looking from `eye` at `target` with OpenCV axes and no roll
/// (image x is horizontal in the table plane).
pub fn look_at(eye: &Point3, target: &Point3) -> Isometry3 {
    let z = (target - eye).normalize();
    let up = Vector3::z();
    let x = {
        let c = z.cross(&up);
        if c.norm() < 1e-6 {
            Vector3::x()
        } else {
            c.normalize()
        }
    };
    let y = z.cross(&x);
    let rotation =
        nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[x, y, z]));
    Isometry3::from_parts(
        eye.coords.into(),
        nalgebra::UnitQuaternion::from_rotation_matrix(&rotation),
    )
}

impl CameraCap {
    /// Draws a `table_from_camera` pose looking at (about) `centre`.
    pub fn sample(&self, centre: &Point3, rng: &mut impl Rng) -> Isometry3 {
        let elevation = rng.random_range(self.elevation.0..=self.elevation.1);
        let azimuth = rng.random_range(0.0..std::f32::consts::TAU);
        let distance = rng.random_range(self.distance.0..=self.distance.1);
        let jitter = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            0.0,
        ) * self.target_jitter;
        let target = centre + jitter;
        let eye = target
            + distance
                * Vector3::new(
                    elevation.cos() * azimuth.cos(),
                    elevation.cos() * azimuth.sin(),
                    elevation.sin(),
                );
        look_at(&eye, &target)
    }
}

/// The exact scene geometry behind a BVH, for ray casting.
pub struct Raycaster {
    bvh: Bvh,
    shapes: Vec<SharedShape>,
    poses: Vec<Pose3>,
    ids: Vec<u16>,
}

/// One ray hit.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    /// Ray parameter of the hit (distance for a unit direction).
    pub toi: f32,
    /// Object id (0 = table).
    pub id: u16,
    /// Outward unit normal at the hit, in the frame of the ray.
    pub normal: Vector3,
}

impl Raycaster {
    /// Builds the BVH over the table and the objects of `scene`.
    pub fn new(scene: &Scene) -> Self {
        let mut shapes = vec![SharedShape::cuboid(
            TABLE_HALF_EXTENT,
            TABLE_HALF_EXTENT,
            TABLE_THICKNESS / 2.0,
        )];
        let mut poses = vec![Pose3::translation(0.0, 0.0, -TABLE_THICKNESS / 2.0)];
        let mut ids = vec![TABLE_ID];
        for object in &scene.objects {
            shapes.push(object.shape.clone());
            poses.push(pose_to_parry(&object.table_from_object));
            ids.push(object.id);
        }
        let leaves: Vec<Aabb> = shapes
            .iter()
            .zip(&poses)
            .map(|(s, p)| s.compute_aabb(p))
            .collect();
        Self {
            bvh: Bvh::from_leaves(BvhBuildStrategy::default(), &leaves),
            shapes,
            poses,
            ids,
        }
    }

    /// Nearest hit of the table-frame ray `origin + t·dir`, `t ∈ [0, max_toi]`.
    pub fn cast(&self, origin: &Point3, dir: &Vector3, max_toi: f32) -> Option<Hit> {
        let ray = Ray::new(vector_to_parry(&origin.coords), vector_to_parry(dir));
        let (leaf, _) = self.bvh.cast_ray(&ray, max_toi, |leaf, best| {
            let k = leaf as usize;
            self.shapes[k].cast_ray(&self.poses[k], &ray, best, true)
        })?;
        let k = leaf as usize;
        let hit = self.shapes[k].cast_ray_and_get_normal(&self.poses[k], &ray, max_toi, true)?;
        Some(Hit {
            toi: hit.time_of_impact,
            id: self.ids[k],
            normal: vector_from_parry(hit.normal),
        })
    }
}

/// A noiseless rendering: per-pixel depth, object id and incidence cosine.
#[derive(Clone, Debug)]
pub struct CleanDepth {
    /// The camera.
    pub intrinsics: Intrinsics,
    /// Depth z per pixel, row-major (m); 0 where the ray hit nothing.
    pub depth: Vec<f32>,
    /// Object id per pixel (0 = table or nothing; see `depth`).
    pub ids: Vec<u16>,
    /// |cos| of the angle between the ray and the surface normal.
    pub incidence: Vec<f32>,
}

/// Renders the exact depth of `scene` seen from `table_from_camera`.
pub fn render_clean(
    raycaster: &Raycaster,
    intrinsics: &Intrinsics,
    table_from_camera: &Isometry3,
) -> CleanDepth {
    let n = (intrinsics.width * intrinsics.height) as usize;
    let mut depth = vec![0.0; n];
    let mut ids = vec![TABLE_ID; n];
    let mut incidence = vec![0.0; n];
    let origin = Point3::from(table_from_camera.translation.vector);
    for v in 0..intrinsics.height {
        for u in 0..intrinsics.width {
            let dir_camera = Vector3::new(
                (u as f32 - intrinsics.cx) / intrinsics.fx,
                (v as f32 - intrinsics.cy) / intrinsics.fy,
                1.0,
            );
            let dir = table_from_camera.rotation * dir_camera;
            // t is the camera-frame depth because dir_camera.z = 1.
            if let Some(hit) = raycaster.cast(&origin, &dir, 10.0) {
                let k = (v * intrinsics.width + u) as usize;
                depth[k] = hit.toi;
                ids[k] = hit.id;
                incidence[k] = (hit.normal.dot(&dir) / dir.norm()).abs();
            }
        }
    }
    CleanDepth {
        intrinsics: *intrinsics,
        depth,
        ids,
        incidence,
    }
}

/// A camera-frame point cloud with per-point object ids.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LabelledCloud {
    /// Points in the camera frame (m, OpenCV axes).
    pub points: Vec<Point3>,
    /// Object id per point (0 = table).
    pub ids: Vec<u16>,
}

/// Back-projects every pixel with depth > 0.
pub fn depth_to_cloud(intrinsics: &Intrinsics, depth: &[f32], ids: &[u16]) -> LabelledCloud {
    let mut cloud = LabelledCloud::default();
    for v in 0..intrinsics.height {
        for u in 0..intrinsics.width {
            let k = (v * intrinsics.width + u) as usize;
            if depth[k] > 0.0 {
                cloud
                    .points
                    .push(intrinsics.backproject(u as f32, v as f32, depth[k]));
                cloud.ids.push(ids[k]);
            }
        }
    }
    cloud
}

/// GSNet's training crop (spec §2.1 step 2): keep the points strictly inside
/// the table-frame bounding box of the object points enlarged by `margin`.
pub fn workspace_crop(
    cloud: &LabelledCloud,
    table_from_camera: &Isometry3,
    margin: f32,
) -> LabelledCloud {
    let table_points: Vec<Point3> = cloud.points.iter().map(|p| table_from_camera * p).collect();
    let mut lo = Vector3::repeat(f32::INFINITY);
    let mut hi = Vector3::repeat(f32::NEG_INFINITY);
    for (p, &id) in table_points.iter().zip(&cloud.ids) {
        if id != TABLE_ID {
            lo = lo.inf(&p.coords);
            hi = hi.sup(&p.coords);
        }
    }
    let (lo, hi) = (lo.add_scalar(-margin), hi.add_scalar(margin));
    let mut out = LabelledCloud::default();
    for ((p, q), &id) in cloud.points.iter().zip(&table_points).zip(&cloud.ids) {
        let inside = (0..3).all(|i| q[i] > lo[i] && q[i] < hi[i]);
        if inside {
            out.points.push(*p);
            out.ids.push(id);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intrinsics_scale_like_the_sensor() {
        let half = benchmark_intrinsics(2);
        assert_eq!((half.width, half.height), (640, 360));
        assert!((half.fx - 463.585).abs() < 1e-3);
        assert!((half.cx - 325.41).abs() < 1e-3);
    }

    #[test]
    fn look_at_points_the_optical_axis_at_the_target() {
        let eye = Point3::new(0.3, -0.2, 0.5);
        let pose = look_at(&eye, &Point3::origin());
        let forward = pose.rotation * Vector3::z();
        assert!((forward - (-eye.coords).normalize()).norm() < 1e-5);
        // Image "down" points downwards in the table frame.
        assert!((pose.rotation * Vector3::y()).z < 0.0);
    }

    #[test]
    fn ray_cast_depth_of_a_box_is_analytic() {
        // A 6 cm cube with its top face at z = 0.06, camera 0.5 m above, looking down.
        let scene = Scene::from_poses(vec![(
            0,
            SharedShape::cuboid(0.03, 0.03, 0.03),
            Isometry3::translation(0.0, 0.0, 0.03),
        )]);
        let camera = look_at(&Point3::new(0.0, 0.0, 0.5), &Point3::new(0.0, 0.0, 0.0));
        let intrinsics = benchmark_intrinsics(2);
        let clean = render_clean(&Raycaster::new(&scene), &intrinsics, &camera);
        let at = |u: u32, v: u32| clean.depth[(v * intrinsics.width + u) as usize];
        let id_at = |u: u32, v: u32| clean.ids[(v * intrinsics.width + u) as usize];
        let (cu, cv) = (intrinsics.cx.round() as u32, intrinsics.cy.round() as u32);
        // Top face: depth 0.5 − 0.06 everywhere on it, normal along the ray.
        assert!((at(cu, cv) - 0.44).abs() < 1e-5, "{}", at(cu, cv));
        assert_eq!(id_at(cu, cv), 1);
        // A pixel whose ray passes 2 cm off the axis still hits the top face:
        // u offset = 0.02·fx/0.44 pixels.
        let du = (0.02 * intrinsics.fx / 0.44) as u32;
        assert!((at(cu + du, cv) - 0.44).abs() < 1e-5);
        // Beyond the cube's silhouette the table top at depth 0.5.
        let far = (0.05 * intrinsics.fx / 0.44) as u32;
        assert!((at(cu + far, cv) - 0.5).abs() < 1e-5);
        assert_eq!(id_at(cu + far, cv), TABLE_ID);
        // Back-projection of the centre pixel lands on the face.
        let p = camera * intrinsics.backproject(cu as f32, cv as f32, at(cu, cv));
        assert!((p.z - 0.06).abs() < 1e-4);
    }
}
