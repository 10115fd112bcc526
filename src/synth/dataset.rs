//! The on-disk benchmark: generation (parallel, resumable) and loading.
//!
//! # Format `occugrasp-synth`, version 1
//! ```text
//! DIR/manifest.json                  what was generated (see [`Manifest`])
//! DIR/scene_0000/scene.json          objects and camera poses (see [`SceneMeta`]);
//!                                    written last: its presence marks the scene complete
//! DIR/scene_0000/labels.safetensors  scene-level labels
//! DIR/scene_0000/view_00.safetensors one file per view
//! ```
//! Every file is written to a `.tmp` name and renamed, so an interrupted run
//! leaves no half-written file under a final name; a rerun skips every scene
//! whose `scene.json` exists.
//!
//! `labels.safetensors` (per scene):
//! | name | dtype | shape | meaning |
//! |---|---|---|---|
//! | `collision/<id>` | u8 | [P, 1800] | scene collision mask of object `<id>`'s label grasps, bit-packed over the 300·12·4 = 14 400 grasps of each label point (bit `g % 8` of byte `g / 8`, g = (v·12 + a)·4 + d); set where a label-positive grasp hits another object or the table |
//! | `occupancy_voxels` | i32 | [K, 3] | 1 cm voxels (table frame, centre `(ijk + 0.5)·0.01`) whose centre is inside an object; table voxels (`k < 0`, `|x|,|y| ≤ 0.5`) are implicit |
//!
//! `view_VV.safetensors` (per view; camera frame, OpenCV axes):
//! | name | dtype | shape | meaning |
//! |---|---|---|---|
//! | `depth` | f32 | [H, W] | noisy depth z (m), 0 = no return |
//! | `seg` | u8 | [H, W] | object id of the exact ray hit (0 = table / nothing) |
//! | `cloud` | f32 | [N, 3] | back-projected valid pixels inside GSNet's workspace crop (object box + 2 cm, table frame) |
//! | `cloud_ids` | u8 | [N] | object id per cloud point (objectness = id > 0) |
//! | `point_graspness` | f32 | [N] | spec §3.4 target (thresh 0.8, min-max over the view) |
//! | `table_from_camera` | f32 | [4, 4] | camera pose in the table frame |
//!
//! Per-object grasp labels are not copied into the dataset: they live in the
//! label cache (computed once per library object) and are joined with the
//! collision masks on load ([`load_scene`]).

use crate::geometry::{Isometry3, Point3};
use crate::synth::collide::SceneCollider;
use crate::synth::labels::{GRASPS_PER_POINT, ObjectLabels};
use crate::synth::noise::NoiseModel;
use crate::synth::objects::{Library, ObjectModel};
use crate::synth::render::{
    CameraCap, Intrinsics, LabelledCloud, Raycaster, depth_to_cloud, render_clean, workspace_crop,
};
use crate::synth::scene::{Scene, SceneObject, SceneSpec, scene_rng};
use crate::synth::targets::{ObjectSceneLabels, SceneLabels, ViewTargets};
use anyhow::{Context, bail, ensure};
use candle_core::{DType, Device, Tensor};
use parry3d::shape::SharedShape;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Name of the format in every manifest.
pub const FORMAT: &str = "occugrasp-synth";
/// Version of the format described in the module docs.
pub const VERSION: u32 = 1;
/// Occupancy voxel edge (m).
pub const OCCUPANCY_VOXEL: f32 = 0.01;
/// Workspace crop margin (m), GSNet's `outlier`.
pub const CROP_MARGIN: f32 = 0.02;

/// Where scenes draw their objects from: a library split with its label cache.
pub trait ObjectSource: Sync {
    /// The candidate objects, by library index.
    fn models(&self) -> &[ObjectModel];
    /// 8 mm surface points of object `index` (object frame), GraspNet's model cloud.
    fn model_points(&self, index: usize) -> &[Point3];
    /// Grasp labels of object `index` (object frame), from the cache.
    fn labels(&self, index: usize) -> anyhow::Result<Arc<ObjectLabels>>;
    /// Number of candidate objects.
    fn count(&self) -> usize {
        self.models().len()
    }
    /// Readable name of object `index`.
    fn name(&self, index: usize) -> String {
        self.models()[index].name.clone()
    }
    /// Exact shape of object `index` (object frame).
    fn shape(&self, index: usize) -> SharedShape {
        self.models()[index].shape.clone()
    }
}

/// What to generate.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct Manifest {
    /// Always [`FORMAT`].
    pub format: String,
    /// Always [`VERSION`].
    pub version: u32,
    /// `seen`, `similar` or `novel`.
    pub split: String,
    /// The object library (datasets written before it existed are `primitives`).
    #[serde(default)]
    pub library: Library,
    /// Number of scenes.
    pub scenes: usize,
    /// Views per scene.
    pub views: usize,
    /// Scene seed: scene i is drawn from (split, i, seed).
    pub seed: u64,
    /// Names of the candidate objects, by library index.
    pub objects: Vec<String>,
    /// Objects per scene (inclusive range).
    pub objects_per_scene: (usize, usize),
    /// The camera.
    pub intrinsics: Intrinsics,
    /// The depth noise model.
    pub noise: NoiseModel,
    /// Where the cameras are drawn (datasets written before it was stored
    /// used the default cap).
    #[serde(default)]
    pub camera: CameraCap,
}

/// One object of a stored scene.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct ObjectMeta {
    /// Scene object id (1-based).
    pub id: u16,
    /// Library index (into the manifest's `objects`).
    pub library_index: usize,
    /// Library name.
    pub name: String,
    /// Pose in the table frame: x, y, z, qw, qx, qy, qz.
    pub table_from_object: [f32; 7],
}

/// `scene.json`.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct SceneMeta {
    /// Scene index.
    pub index: usize,
    /// Objects in id order.
    pub objects: Vec<ObjectMeta>,
    /// Camera poses (table frame), one per view: x, y, z, qw, qx, qy, qz.
    pub cameras: Vec<[f32; 7]>,
}

/// One rendered view.
#[derive(Clone, Debug, PartialEq)]
pub struct ViewRecord {
    /// Camera pose in the table frame.
    pub table_from_camera: Isometry3,
    /// Image width and height (pixels).
    pub size: (u32, u32),
    /// Noisy depth, row-major (m, 0 = missing).
    pub depth: Vec<f32>,
    /// Exact object id per pixel.
    pub seg: Vec<u8>,
    /// Cropped camera-frame cloud with ids.
    pub cloud: LabelledCloud,
    /// Point graspness per cloud point.
    pub point_graspness: Vec<f32>,
}

/// A generated scene with its views.
pub struct SceneRecord {
    /// The scene.
    pub scene: Scene,
    /// Its labels (collision masks).
    pub labels: SceneLabels,
    /// Occupied object voxels.
    pub occupancy_voxels: Vec<[i32; 3]>,
    /// The views.
    pub views: Vec<ViewRecord>,
}

fn pose_to_array(p: &Isometry3) -> [f32; 7] {
    let t = p.translation.vector;
    let q = p.rotation.quaternion();
    [t.x, t.y, t.z, q.w, q.i, q.j, q.k]
}

fn pose_from_array(a: &[f32; 7]) -> Isometry3 {
    Isometry3::from_parts(
        nalgebra::Translation3::new(a[0], a[1], a[2]),
        nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            a[3], a[4], a[5], a[6],
        )),
    )
}

/// A stable number for a split name (part of the scene seed).
pub fn split_tag(split: &str) -> u64 {
    split.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
    })
}

/// Generates scene `index` of the dataset described by `manifest`.
pub fn generate_scene(
    source: &dyn ObjectSource,
    manifest: &Manifest,
    index: usize,
) -> anyhow::Result<SceneRecord> {
    let mut rng = scene_rng(split_tag(&manifest.split), index as u64, manifest.seed);
    let candidates: Vec<SharedShape> = (0..source.count()).map(|i| source.shape(i)).collect();
    let spec = SceneSpec {
        min_objects: manifest.objects_per_scene.0,
        max_objects: manifest.objects_per_scene.1,
    };
    let scene = Scene::generate(&candidates, spec, &mut rng)?;
    let collider = SceneCollider::new(&scene, |i| source.model_points(i));
    let object_labels = scene
        .objects
        .iter()
        .map(|o| source.labels(o.library_index))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let labels = SceneLabels::compute(&scene, object_labels, &collider);
    let occupancy_voxels = scene.object_voxels(OCCUPANCY_VOXEL);
    let raycaster = Raycaster::new(&scene);
    let centre = scene_centre(&scene);
    let cap = manifest.camera;
    let mut views = Vec::with_capacity(manifest.views);
    for _ in 0..manifest.views {
        let table_from_camera = cap.sample(&centre, &mut rng);
        views.push(render_view(
            &scene,
            &labels,
            &raycaster,
            manifest,
            &table_from_camera,
            &mut rng,
        ));
    }
    Ok(SceneRecord {
        scene,
        labels,
        occupancy_voxels,
        views,
    })
}

/// Mean of the objects' bounding-sphere centres, on the table plane.
pub fn scene_centre(scene: &Scene) -> Point3 {
    let n = scene.objects.len().max(1) as f32;
    let sum = scene
        .objects
        .iter()
        .fold(Point3::origin().coords, |a, o| a + o.sphere_centre.coords);
    Point3::new(sum.x / n, sum.y / n, 0.0)
}

/// Renders, adds noise, crops and labels one view.
pub fn render_view(
    scene: &Scene,
    labels: &SceneLabels,
    raycaster: &Raycaster,
    manifest: &Manifest,
    table_from_camera: &Isometry3,
    rng: &mut impl rand::Rng,
) -> ViewRecord {
    let clean = render_clean(raycaster, &manifest.intrinsics, table_from_camera);
    let depth = manifest.noise.apply(&clean, rng);
    let cloud = depth_to_cloud(&manifest.intrinsics, &depth, &clean.ids);
    let cloud = workspace_crop(&cloud, table_from_camera, CROP_MARGIN);
    let targets = ViewTargets::new(scene, labels, table_from_camera);
    let point_graspness = targets.point_graspness(&cloud.points);
    ViewRecord {
        table_from_camera: *table_from_camera,
        size: (manifest.intrinsics.width, manifest.intrinsics.height),
        depth,
        seg: clean.ids.iter().map(|&i| i.min(255) as u8).collect(),
        cloud,
        point_graspness,
    }
}

fn scene_dir(dir: &Path, index: usize) -> PathBuf {
    dir.join(format!("scene_{index:04}"))
}

/// Path of view `view` of scene `index`.
pub fn view_path(dir: &Path, index: usize, view: usize) -> PathBuf {
    scene_dir(dir, index).join(format!("view_{view:02}.safetensors"))
}

/// Whether scene `index` was written completely.
pub fn scene_complete(dir: &Path, index: usize) -> bool {
    scene_dir(dir, index).join("scene.json").is_file()
}

fn tmp_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(".tmp");
    path.with_file_name(name)
}

fn save_tensors(path: &Path, tensors: &HashMap<String, Tensor>) -> anyhow::Result<()> {
    let tmp = tmp_path(path);
    candle_core::safetensors::save(tensors, &tmp)
        .with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))
}

fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let tmp = tmp_path(path);
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))
}

/// Writes (or checks) the manifest of `dir`: a second run with a different
/// configuration is refused rather than mixing two datasets.
pub fn prepare_dir(dir: &Path, manifest: &Manifest) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let path = dir.join("manifest.json");
    if path.is_file() {
        let existing = read_manifest(dir)?;
        ensure!(
            &existing == manifest,
            "{} holds a dataset with a different configuration; use another --out",
            dir.display()
        );
        return Ok(());
    }
    write_atomic(&path, serde_json::to_string_pretty(manifest)?.as_bytes())
}

/// Reads and checks `DIR/manifest.json`.
pub fn read_manifest(dir: &Path) -> anyhow::Result<Manifest> {
    let path = dir.join("manifest.json");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let manifest: Manifest =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    ensure!(
        manifest.format == FORMAT,
        "{}: not an {FORMAT} dataset",
        path.display()
    );
    ensure!(
        manifest.version == VERSION,
        "{}: format version {} (this build reads {VERSION})",
        path.display(),
        manifest.version
    );
    Ok(manifest)
}

/// Writes one generated scene; `scene.json` goes last.
pub fn write_scene(
    dir: &Path,
    index: usize,
    source: &dyn ObjectSource,
    record: &SceneRecord,
) -> anyhow::Result<()> {
    let sdir = scene_dir(dir, index);
    std::fs::create_dir_all(&sdir).with_context(|| format!("creating {}", sdir.display()))?;
    let cpu = Device::Cpu;
    let mut labels = HashMap::new();
    for (object, l) in record.scene.objects.iter().zip(&record.labels.objects) {
        let rows = l.num_points();
        labels.insert(
            format!("collision/{}", object.id),
            Tensor::from_vec(
                l.collision.clone(),
                (rows, l.collision.len() / rows.max(1)),
                &cpu,
            )?,
        );
    }
    let voxels: Vec<i32> = record.occupancy_voxels.iter().flatten().copied().collect();
    labels.insert(
        "occupancy_voxels".into(),
        Tensor::from_vec(voxels, (record.occupancy_voxels.len(), 3), &cpu)?,
    );
    save_tensors(&sdir.join("labels.safetensors"), &labels)?;
    for (v, view) in record.views.iter().enumerate() {
        save_tensors(&view_path(dir, index, v), &view_tensors(view)?)?;
    }
    let meta = SceneMeta {
        index,
        objects: record
            .scene
            .objects
            .iter()
            .map(|o| ObjectMeta {
                id: o.id,
                library_index: o.library_index,
                name: source.name(o.library_index),
                table_from_object: pose_to_array(&o.table_from_object),
            })
            .collect(),
        cameras: record
            .views
            .iter()
            .map(|v| pose_to_array(&v.table_from_camera))
            .collect(),
    };
    write_atomic(
        &sdir.join("scene.json"),
        serde_json::to_string_pretty(&meta)?.as_bytes(),
    )
}

fn view_tensors(view: &ViewRecord) -> anyhow::Result<HashMap<String, Tensor>> {
    let cpu = Device::Cpu;
    let n = view.cloud.points.len();
    let hw = (view.size.1 as usize, view.size.0 as usize);
    let mut t = HashMap::new();
    t.insert(
        "depth".into(),
        Tensor::from_vec(view.depth.clone(), hw, &cpu)?,
    );
    t.insert("seg".into(), Tensor::from_vec(view.seg.clone(), hw, &cpu)?);
    let xyz: Vec<f32> = view
        .cloud
        .points
        .iter()
        .flat_map(|p| [p.x, p.y, p.z])
        .collect();
    t.insert("cloud".into(), Tensor::from_vec(xyz, (n, 3), &cpu)?);
    let ids: Vec<u8> = view.cloud.ids.iter().map(|&i| i.min(255) as u8).collect();
    t.insert("cloud_ids".into(), Tensor::from_vec(ids, n, &cpu)?);
    t.insert(
        "point_graspness".into(),
        Tensor::from_vec(view.point_graspness.clone(), n, &cpu)?,
    );
    let m = view.table_from_camera.to_homogeneous();
    let rows: Vec<f32> = (0..4)
        .flat_map(|r| (0..4).map(move |c| m[(r, c)]))
        .collect();
    t.insert(
        "table_from_camera".into(),
        Tensor::from_vec(rows, (4, 4), &cpu)?,
    );
    Ok(t)
}

/// A stored scene joined with its object library and label cache.
pub struct LoadedScene {
    /// `scene.json`.
    pub meta: SceneMeta,
    /// The exact scene.
    pub scene: Scene,
    /// Labels with the stored collision masks.
    pub labels: SceneLabels,
}

fn load_tensors(path: &Path) -> anyhow::Result<HashMap<String, Tensor>> {
    candle_core::safetensors::load(path, &Device::Cpu)
        .with_context(|| format!("reading {}", path.display()))
}

fn take<'a>(
    t: &'a HashMap<String, Tensor>,
    name: &str,
    path: &Path,
    dtype: DType,
) -> anyhow::Result<&'a Tensor> {
    let tensor = t
        .get(name)
        .with_context(|| format!("{}: missing tensor `{name}`", path.display()))?;
    ensure!(
        tensor.dtype() == dtype,
        "{}: `{name}` is {:?}, expected {dtype:?}",
        path.display(),
        tensor.dtype()
    );
    Ok(tensor)
}

/// Loads scene `index` of `dir`, rebuilding shapes and labels from `source`.
pub fn load_scene(
    dir: &Path,
    index: usize,
    source: &dyn ObjectSource,
) -> anyhow::Result<LoadedScene> {
    let sdir = scene_dir(dir, index);
    let meta_path = sdir.join("scene.json");
    let text = std::fs::read_to_string(&meta_path)
        .with_context(|| format!("reading {}", meta_path.display()))?;
    let meta: SceneMeta =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", meta_path.display()))?;
    let mut objects = Vec::new();
    for o in &meta.objects {
        ensure!(
            o.library_index < source.count(),
            "{}: library index {} out of range",
            meta_path.display(),
            o.library_index
        );
        objects.push(SceneObject::new(
            o.id,
            o.library_index,
            source.shape(o.library_index),
            pose_from_array(&o.table_from_object),
        ));
    }
    let scene = Scene { objects };
    let path = sdir.join("labels.safetensors");
    let tensors = load_tensors(&path)?;
    let mut labels = Vec::new();
    for o in &scene.objects {
        let object_labels = source.labels(o.library_index)?;
        let collision = take(&tensors, &format!("collision/{}", o.id), &path, DType::U8)?
            .flatten_all()?
            .to_vec1::<u8>()?;
        let expected = object_labels.points.len() * GRASPS_PER_POINT / 8;
        if collision.len() != expected {
            bail!(
                "{}: collision/{} has {} bytes, labels need {expected} (stale label cache?)",
                path.display(),
                o.id,
                collision.len()
            );
        }
        labels.push(ObjectSceneLabels {
            labels: object_labels,
            collision,
        });
    }
    Ok(LoadedScene {
        meta,
        scene,
        labels: SceneLabels::new(labels),
    })
}

/// Loads view `view` of scene `index`.
pub fn load_view(dir: &Path, index: usize, view: usize) -> anyhow::Result<ViewRecord> {
    let path = view_path(dir, index, view);
    let t = load_tensors(&path)?;
    let depth = take(&t, "depth", &path, DType::F32)?;
    let (h, w) = depth
        .dims2()
        .with_context(|| format!("{}: depth is not [H, W]", path.display()))?;
    let depth = depth.flatten_all()?.to_vec1::<f32>()?;
    let seg = take(&t, "seg", &path, DType::U8)?
        .flatten_all()?
        .to_vec1::<u8>()?;
    let xyz = take(&t, "cloud", &path, DType::F32)?
        .flatten_all()?
        .to_vec1::<f32>()?;
    let ids = take(&t, "cloud_ids", &path, DType::U8)?.to_vec1::<u8>()?;
    let point_graspness = take(&t, "point_graspness", &path, DType::F32)?.to_vec1::<f32>()?;
    let m = take(&t, "table_from_camera", &path, DType::F32)?
        .flatten_all()?
        .to_vec1::<f32>()?;
    ensure!(
        xyz.len() == 3 * ids.len() && ids.len() == point_graspness.len(),
        "{}: cloud tensors disagree in length",
        path.display()
    );
    ensure!(
        m.len() == 16,
        "{}: table_from_camera is not 4x4",
        path.display()
    );
    let hm = nalgebra::Matrix4::from_row_slice(&m);
    let rotation = nalgebra::Rotation3::from_matrix(&hm.fixed_view::<3, 3>(0, 0).into_owned());
    let table_from_camera = Isometry3::from_parts(
        nalgebra::Translation3::new(hm[(0, 3)], hm[(1, 3)], hm[(2, 3)]),
        nalgebra::UnitQuaternion::from_rotation_matrix(&rotation),
    );
    Ok(ViewRecord {
        table_from_camera,
        size: (w as u32, h as u32),
        depth,
        seg,
        cloud: LabelledCloud {
            points: xyz
                .chunks_exact(3)
                .map(|c| Point3::new(c[0], c[1], c[2]))
                .collect(),
            ids: ids.into_iter().map(u16::from).collect(),
        },
        point_graspness,
    })
}

/// Generates every missing scene of `dir` in parallel (rayon), calling
/// `progress` after each finished scene. Returns the number generated.
pub fn generate_all(
    dir: &Path,
    source: &dyn ObjectSource,
    manifest: &Manifest,
    progress: impl Fn() + Sync,
) -> anyhow::Result<usize> {
    use rayon::prelude::*;
    prepare_dir(dir, manifest)?;
    let todo: Vec<usize> = (0..manifest.scenes)
        .filter(|&i| !scene_complete(dir, i))
        .collect();
    todo.par_iter().try_for_each(|&i| -> anyhow::Result<()> {
        let record = generate_scene(source, manifest, i).with_context(|| format!("scene {i}"))?;
        write_scene(dir, i, source, &record)?;
        progress();
        Ok(())
    })?;
    Ok(todo.len())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::geometry::Vector3;
    use crate::synth::collide::EMPTY_SAMPLE_SPACING;
    use crate::synth::objects::{Family, ObjectSpec, Split};

    /// A library box and sphere with synthetic labels (a few points, patterned μ).
    pub(crate) struct ToySource {
        models: Vec<ObjectModel>,
        points: Vec<Vec<Point3>>,
    }

    impl ToySource {
        pub(crate) fn new() -> Self {
            let spec = |family, dims: Vec<f32>| ObjectSpec {
                family,
                dims,
                seed: 0,
            };
            let models = vec![
                ObjectModel::build(0, Split::Seen, spec(Family::Box, vec![0.04, 0.04, 0.04]))
                    .unwrap(),
                ObjectModel::build(1, Split::Seen, spec(Family::Sphere, vec![0.02])).unwrap(),
            ];
            let points = models
                .iter()
                .map(|m| m.surface_points(EMPTY_SAMPLE_SPACING))
                .collect();
            Self { models, points }
        }
    }

    impl ObjectSource for ToySource {
        fn models(&self) -> &[ObjectModel] {
            &self.models
        }
        fn model_points(&self, index: usize) -> &[Point3] {
            &self.points[index]
        }
        fn labels(&self, index: usize) -> anyhow::Result<Arc<ObjectLabels>> {
            let points = vec![
                Point3::new(0.0, 0.0, 0.02),
                Point3::new(0.02, 0.0, 0.0),
                Point3::new(0.0, -0.02, 0.0),
            ];
            let n = points.len() * GRASPS_PER_POINT;
            Ok(Arc::new(ObjectLabels {
                points,
                mu: (0..n).map(|g| ((g * 7 + index) % 11) as u8).collect(),
                normals: vec![crate::geometry::Vector3::z(); 3],
                width: vec![0.06; n],
                self_collision: (0..n).map(|g| g % 13 == 0).collect(),
            }))
        }
    }

    pub(crate) fn toy_manifest() -> Manifest {
        Manifest {
            format: FORMAT.into(),
            version: VERSION,
            split: "seen".into(),
            library: Library::Primitives,
            scenes: 2,
            views: 1,
            seed: 5,
            objects: ToySource::new()
                .models
                .iter()
                .map(|m| m.name.clone())
                .collect(),
            objects_per_scene: (2, 3),
            intrinsics: crate::synth::render::benchmark_intrinsics(8),
            noise: NoiseModel::default(),
            camera: CameraCap::default(),
        }
    }

    fn temp_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("occugrasp-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    #[test]
    fn manifests_without_a_library_or_camera_read_as_the_defaults() {
        let manifest = Manifest {
            library: Library::Irregular,
            camera: CameraCap {
                elevation: (0.3, 0.6),
                ..CameraCap::default()
            },
            ..toy_manifest()
        };
        let mut json = serde_json::to_value(&manifest).unwrap();
        assert_eq!(json["library"], "irregular");
        let back: Manifest = serde_json::from_value(json.clone()).unwrap();
        assert_eq!(back, manifest);
        json.as_object_mut().unwrap().remove("library");
        json.as_object_mut().unwrap().remove("camera");
        let old: Manifest = serde_json::from_value(json).unwrap();
        assert_eq!(old.library, Library::Primitives);
        assert_eq!(old.camera, CameraCap::default());
    }

    /// The manifest's cap is the one the views are drawn from: every camera's
    /// optical axis dips below the horizon by an angle inside its range.
    #[test]
    fn views_are_drawn_from_the_manifests_camera_cap() {
        let source = ToySource::new();
        for (low, high) in [(15f32, 25f32), (70.0, 85.0)] {
            let manifest = Manifest {
                views: 6,
                camera: CameraCap {
                    elevation: (low.to_radians(), high.to_radians()),
                    ..CameraCap::default()
                },
                ..toy_manifest()
            };
            let record = generate_scene(&source, &manifest, 0).unwrap();
            for view in &record.views {
                let axis = view.table_from_camera.rotation * Vector3::z();
                // The look-at target is jittered in the table plane only, so
                // the axis's dip is the drawn elevation.
                let dip = (-axis.z).asin().to_degrees();
                assert!(
                    dip >= low - 0.01 && dip <= high + 0.01,
                    "{dip} outside {low}..{high}"
                );
            }
        }
    }

    #[test]
    fn a_scene_round_trips_through_the_files() {
        let source = ToySource::new();
        let dir = temp_dir("roundtrip");
        let manifest = toy_manifest();
        prepare_dir(&dir, &manifest).unwrap();
        let record = generate_scene(&source, &manifest, 0).unwrap();
        write_scene(&dir, 0, &source, &record).unwrap();
        assert!(scene_complete(&dir, 0));
        assert_eq!(read_manifest(&dir).unwrap(), manifest);
        let loaded = load_scene(&dir, 0, &source).unwrap();
        assert_eq!(loaded.scene.objects.len(), record.scene.objects.len());
        for (a, b) in loaded.scene.objects.iter().zip(&record.scene.objects) {
            assert!(
                (a.table_from_object.translation.vector - b.table_from_object.translation.vector)
                    .norm()
                    < 1e-6
            );
            assert!(
                a.table_from_object
                    .rotation
                    .angle_to(&b.table_from_object.rotation)
                    < 1e-4
            );
        }
        for (a, b) in loaded.labels.objects.iter().zip(&record.labels.objects) {
            assert_eq!(a.collision, b.collision);
        }
        let view = load_view(&dir, 0, 0).unwrap();
        assert_eq!(view.depth, record.views[0].depth);
        assert_eq!(view.seg, record.views[0].seg);
        assert_eq!(view.cloud, record.views[0].cloud);
        assert_eq!(view.point_graspness, record.views[0].point_graspness);
        assert!(
            (view.table_from_camera.translation.vector
                - record.views[0].table_from_camera.translation.vector)
                .norm()
                < 1e-6
        );
        assert!(!view.cloud.points.is_empty());
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// The stored cloud is the synthesizer's crop (true table frame, object
    /// ids); the service crops the raw cloud with its fitted table plane and
    /// box axes from the camera's x axis. Both keep every object point. They
    /// differ in table points, since the two boxes are rotated against each
    /// other about the table normal: on these toy scenes (two small objects)
    /// about four fifths of the stored table points lie in the service's box.
    #[test]
    fn the_service_crop_keeps_every_object_point_training_saw() {
        use crate::geometry::workspace::{CropMode, preprocess};
        use crate::synth::scene::TABLE_ID;
        let source = ToySource::new();
        let manifest = Manifest {
            views: 3,
            intrinsics: crate::synth::render::benchmark_intrinsics(4),
            ..toy_manifest()
        };
        let (mut table_points, mut table_kept) = (0usize, 0usize);
        for index in 0..2 {
            let record = generate_scene(&source, &manifest, index).unwrap();
            for view in &record.views {
                let ids: Vec<u16> = view.seg.iter().map(|&i| i as u16).collect();
                let raw = depth_to_cloud(&manifest.intrinsics, &view.depth, &ids);
                let stored = workspace_crop(&raw, &view.table_from_camera, CROP_MARGIN);
                assert_eq!(stored, view.cloud);
                let served = preprocess(&raw.points, CropMode::Table, 1000, 10, 0).unwrap();
                let crop = served.crop.expect("the table plane is found");
                for (p, &id) in stored.points.iter().zip(&stored.ids) {
                    if id == TABLE_ID {
                        table_points += 1;
                        table_kept += crop.contains(p) as usize;
                    } else {
                        assert!(crop.contains(p), "object {id} point {p} cropped away");
                    }
                }
            }
        }
        let table_fraction = table_kept as f64 / table_points as f64;
        println!("stored table points in the service crop: {table_fraction:.3}");
        assert!(table_fraction > 0.5, "{table_fraction}");
    }

    #[test]
    fn resume_skips_finished_scenes_and_refuses_other_configs() {
        let source = ToySource::new();
        let dir = temp_dir("resume");
        let manifest = toy_manifest();
        assert_eq!(generate_all(&dir, &source, &manifest, || {}).unwrap(), 2);
        let stamp = std::fs::metadata(view_path(&dir, 1, 0))
            .unwrap()
            .modified()
            .unwrap();
        // Lose scene 0's marker: only scene 0 is redone.
        std::fs::remove_file(scene_dir(&dir, 0).join("scene.json")).unwrap();
        assert_eq!(generate_all(&dir, &source, &manifest, || {}).unwrap(), 1);
        assert_eq!(
            std::fs::metadata(view_path(&dir, 1, 0))
                .unwrap()
                .modified()
                .unwrap(),
            stamp
        );
        assert!(scene_complete(&dir, 0));
        let other = Manifest {
            seed: 6,
            ..manifest
        };
        assert!(generate_all(&dir, &source, &other, || {}).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
