//! Criterion benchmarks of the hot kernels (`cargo bench --bench kernels`),
//! on small seeded inputs sized like one 20,000-point request of the `cpu`
//! preset: sparse convolution (forward, forward + backward), scatter-max,
//! bilinear sampling, the 2D plane convolution (the fused op and candle's),
//! the occupancy decoder's fused dense and gathered add, set abstraction, FPS, NMS,
//! voxel hashing, the collision check, and input decoding. Measurement times
//! are short so the whole run stays bounded on a shared 2-core machine; read
//! each figure with the machine's load in mind (`uptime`).
//!
//! `collision_check/1024_grasps_20k_points`: the model-free collision check
//! (graspnet-spec §4, defaults) of 1024 grasps against a 20,000-point table
//! scene, index build (voxel downsample + grid) included; `_prebuilt` without.
//!
//! Filter as usual: `cargo bench --bench kernels -- sparse`.

use std::hint::black_box;
use std::sync::Arc;
use std::time::Duration;

use candle_core::{DType, Device, Tensor, Var};
use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use occugrasp::formats::npy::{NpyArray, NpyData, encode_npy, parse_npy};
use occugrasp::geometry::fps::farthest_point_sampling;
use occugrasp::geometry::voxel::voxel_downsample;
use occugrasp::geometry::{Matrix3, Point3, Vector3};
use occugrasp::grasp::Grasp;
use occugrasp::grasp::collision::{CollisionConfig, CollisionDetector, TablePlane};
use occugrasp::grasp::nms::{NmsConfig, grasp_nms};
use occugrasp::grasp::views::{angle_bin, rotation_from_approach};
use occugrasp::model::bilinear::bilinear;
use occugrasp::model::gather_add::gather_add;
use occugrasp::model::kernels::Activation;
use occugrasp::model::linear::linear;
use occugrasp::model::params::Builder;
use occugrasp::model::plane_conv::plane_conv;
use occugrasp::model::scatter_max::{ScatterPairs, scatter_max};
use occugrasp::model::shape::ShapeEncoder;
use occugrasp::model::sparse::{VoxelLevel, sparse_conv, submanifold, unique_sites};
use occugrasp::model::{Config, synthetic};

const POINTS: usize = 20_000;
const VOXEL: f32 = 0.005;

fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

fn cloud() -> Vec<Point3> {
    synthetic::table_scene(POINTS, 0)
}

fn voxel_entries(points: &[Point3]) -> Vec<(u32, [i32; 3])> {
    points
        .iter()
        .map(|p| (0, [p.x, p.y, p.z].map(|v| (v / VOXEL).floor() as i32)))
        .collect()
}

fn level() -> VoxelLevel {
    unique_sites(&voxel_entries(&cloud())).expect("in range").0
}

fn random_tensor(shape: &[usize], seed: u64) -> Tensor {
    let n: usize = shape.iter().product();
    let mut r = rng(seed);
    let data: Vec<f32> = (0..n).map(|_| r.random_range(-1.0..1.0)).collect();
    Tensor::from_vec(data, shape, &Device::Cpu).expect("shape")
}

fn sparse_conv_benches(c: &mut Criterion) {
    let level = level();
    let map = submanifold(&level, 3);
    let mut group = c.benchmark_group("sparse_conv_3x3x3");
    group.throughput(criterion::Throughput::Elements(level.len() as u64));
    for channels in [16usize, 32] {
        let x = Var::from_tensor(&random_tensor(&[level.len(), channels], 1)).unwrap();
        let w = Var::from_tensor(&random_tensor(&[27, channels, channels], 2)).unwrap();
        group.bench_function(BenchmarkId::new("forward", channels), |b| {
            b.iter(|| black_box(sparse_conv(x.as_tensor(), w.as_tensor(), &map).unwrap()))
        });
        group.bench_function(BenchmarkId::new("forward_backward", channels), |b| {
            b.iter(|| {
                let y = sparse_conv(x.as_tensor(), w.as_tensor(), &map).unwrap();
                black_box(y.sum_all().unwrap().backward().unwrap())
            })
        });
    }
    group.finish();
    c.bench_function("kernel_map_submanifold_3x3x3", |b| {
        b.iter(|| black_box(submanifold(&level, 3)))
    });
}

fn scatter_max_bench(c: &mut Criterion) {
    // Every voxel onto 9 planes (3 groups × 3) of 32×32 cells, 32 channels.
    let level = level();
    let cells = 32usize;
    let pairs: Vec<(u32, u32)> = level
        .coords
        .iter()
        .enumerate()
        .flat_map(|(i, &(_, v))| {
            (0..9u32).map(move |plane| {
                let (a, b) = match plane % 3 {
                    0 => (v[0], v[1]),
                    1 => (v[1], v[2]),
                    _ => (v[0], v[2]),
                };
                let cell = |x: i32| (x.rem_euclid(cells as i32)) as u32;
                (
                    i as u32,
                    plane * (cells * cells) as u32 + cell(a) * cells as u32 + cell(b),
                )
            })
        })
        .collect();
    let pairs = Arc::new(ScatterPairs::new(pairs, 9 * cells * cells));
    let src = random_tensor(&[level.len(), 32], 3);
    c.bench_function("scatter_max_9_planes_32x32", |b| {
        b.iter(|| black_box(scatter_max(&src, &pairs).unwrap()))
    });
}

fn bilinear_bench(c: &mut Criterion) {
    // 384 grasp points × 14 query voxels, each sampled on 9 planes of 32×32×16.
    let (queries, samples) = (384 * 14, 9);
    let planes = random_tensor(&[samples, 32, 32, 16], 4);
    let uv = random_tensor(&[queries, samples, 2], 5);
    let plane_of: Arc<Vec<u32>> = Arc::new(
        (0..queries * samples)
            .map(|i| (i % samples) as u32)
            .collect(),
    );
    c.bench_function("bilinear_5376x9_on_32x32x16", |b| {
        b.iter(|| black_box(bilinear(&planes, &uv, &plane_of, 1, false).unwrap()))
    });
}

fn plane_conv_bench(c: &mut Criterion) {
    // The cpu preset's plane encoder layers: one encoder's 3 planes of 32×32,
    // 3×3 kernels; the fused channels-last op next to candle's NCHW conv2d.
    let mut group = c.benchmark_group("plane_conv2d_3x3_3x32x32");
    for (cin, cout) in [(33usize, 16usize), (16, 16)] {
        let x = Var::from_tensor(&random_tensor(&[3, 32, 32, cin], 6)).unwrap();
        let x_nchw = Var::from_tensor(&random_tensor(&[3, cin, 32, 32], 6)).unwrap();
        let w = Var::from_tensor(&random_tensor(&[cout, cin, 3, 3], 7)).unwrap();
        let bias = Var::from_tensor(&random_tensor(&[cout], 8)).unwrap();
        let name = format!("{cin}to{cout}");
        group.bench_function(BenchmarkId::new("fused_forward", &name), |b| {
            b.iter(|| {
                black_box(plane_conv(x.as_tensor(), w.as_tensor(), bias.as_tensor(), true).unwrap())
            })
        });
        group.bench_function(BenchmarkId::new("fused_forward_backward", &name), |b| {
            b.iter(|| {
                let y = plane_conv(x.as_tensor(), w.as_tensor(), bias.as_tensor(), true).unwrap();
                black_box(y.sum_all().unwrap().backward().unwrap())
            })
        });
        group.bench_function(BenchmarkId::new("candle_forward", &name), |b| {
            b.iter(|| {
                black_box(
                    x_nchw
                        .as_tensor()
                        .conv2d(w.as_tensor(), 1, 1, 1, 1)
                        .unwrap(),
                )
            })
        });
        group.bench_function(BenchmarkId::new("candle_forward_backward", &name), |b| {
            b.iter(|| {
                let y = x_nchw
                    .as_tensor()
                    .conv2d(w.as_tensor(), 1, 1, 1, 1)
                    .unwrap();
                black_box(y.sum_all().unwrap().backward().unwrap())
            })
        });
    }
    group.finish();
}

fn query_row_benches(c: &mut Criterion) {
    // The occupancy decoder's first layer on the cpu preset's ~34k query
    // voxels: fused dense (f_G ⊕ f_PE, 48 → 32) and the gathered grasp-point
    // add + ReLU (256-row table).
    let rows = 33_936usize;
    let x = random_tensor(&[rows, 48], 10);
    let w = random_tensor(&[48, 32], 11);
    let bias = random_tensor(&[32], 12);
    c.bench_function("linear_33936x48_to_32", |b| {
        b.iter(|| black_box(linear(&x, &w, &bias, Activation::Identity).unwrap()))
    });
    let pre = random_tensor(&[rows, 32], 13);
    let table = random_tensor(&[256, 32], 14);
    let idx: Arc<Vec<u32>> = Arc::new((0..rows as u32).map(|i| (i * 7) % 256).collect());
    c.bench_function("gather_add_relu_33936x32", |b| {
        b.iter(|| black_box(gather_add(&pre, &table, &idx, true).unwrap()))
    });
}

fn set_abstraction_bench(c: &mut Criterion) {
    let cfg = Config::cpu();
    let encoder = ShapeEncoder::new(
        &Builder::new(0, DType::F32),
        &cfg.set_abstraction,
        cfg.group_all_at_origin,
    )
    .unwrap();
    let (regions, n0) = (cfg.num_grasp_points, cfg.shape_points);
    let mut r = rng(8);
    let local: Vec<Point3> = (0..regions * n0)
        .map(|_| {
            Point3::new(
                r.random_range(-1.0..1.0),
                r.random_range(-1.0..1.0),
                r.random_range(-1.0..1.0),
            )
        })
        .collect();
    c.bench_function("set_abstraction_cpu_384_regions", |b| {
        b.iter(|| black_box(encoder.forward(&local, n0, DType::F32).unwrap()))
    });
}

fn fps_bench(c: &mut Criterion) {
    let points = cloud();
    let candidates: Vec<u32> = (0..points.len() as u32).collect();
    c.bench_function("fps_384_of_20000", |b| {
        b.iter(|| black_box(farthest_point_sampling(&points, &candidates, 384, 0)))
    });
}

fn nms_bench(c: &mut Criterion) {
    let mut r = rng(9);
    let mut grasps: Vec<Grasp> = (0..384)
        .map(|_| {
            let axis = Vector3::new(
                r.random_range(-1.0..1.0),
                r.random_range(-1.0..1.0),
                r.random_range(-1.0..1.0),
            );
            let rotation: Matrix3 =
                *nalgebra::Rotation3::new(axis * r.random_range(0.0..3.0f32)).matrix();
            Grasp {
                score: r.random_range(0.0..1.0),
                rotation,
                translation: Vector3::new(
                    r.random_range(-0.25..0.25),
                    r.random_range(-0.25..0.25),
                    r.random_range(0.5..0.6),
                ),
                ..Grasp::default()
            }
        })
        .collect();
    grasps.sort_by(|a, b| b.score.total_cmp(&a.score));
    c.bench_function("nms_384_grasps", |b| {
        b.iter(|| black_box(grasp_nms(&grasps, &NmsConfig::default())))
    });
}

fn voxel_hashing_bench(c: &mut Criterion) {
    let points = cloud();
    let entries = voxel_entries(&points);
    c.bench_function("voxel_downsample_20000_5mm", |b| {
        b.iter(|| black_box(voxel_downsample(&points, VOXEL)))
    });
    c.bench_function("sparse_unique_sites_20000", |b| {
        b.iter(|| black_box(unique_sites(&entries).unwrap()))
    });
}

/// 20,000 points: a 0.6 x 0.6 m table patch plus the surfaces of a few boxes,
/// in a camera-like frame (table at z = 0, objects above it).
fn collision_scene_points(rng: &mut ChaCha8Rng) -> Vec<Point3> {
    let mut pts = Vec::with_capacity(20_000);
    for _ in 0..12_000 {
        pts.push(Point3::new(
            rng.random_range(-0.3..0.3),
            rng.random_range(-0.3..0.3),
            0.0,
        ));
    }
    while pts.len() < 20_000 {
        let c = Vector3::new(
            rng.random_range(-0.2..0.2),
            rng.random_range(-0.2..0.2),
            0.0,
        );
        for _ in 0..800 {
            let (u, v) = (rng.random_range(-0.03..0.03), rng.random_range(0.0..0.08));
            let p = match rng.random_range(0..3) {
                0 => Vector3::new(u, -0.03, v),
                1 => Vector3::new(-0.03, u, v),
                _ => Vector3::new(u, rng.random_range(-0.03..0.03), 0.08),
            };
            pts.push(Point3::from(c + p));
        }
    }
    pts.truncate(20_000);
    pts
}

fn collision_grasps_near(points: &[Point3], rng: &mut ChaCha8Rng) -> Vec<Grasp> {
    (0..1024)
        .map(|_| {
            let p = points[rng.random_range(0..points.len())];
            let approach = Vector3::new(
                rng.random_range(-0.5..0.5),
                rng.random_range(-0.5..0.5),
                -1.0,
            );
            Grasp {
                score: rng.random(),
                width: rng.random_range(0.02..0.1),
                depth: 0.01 * rng.random_range(1..=4) as f32,
                rotation: rotation_from_approach(&approach, angle_bin(rng.random_range(0..12))),
                translation: p.coords,
                ..Grasp::default()
            }
        })
        .collect()
}

fn collision_check(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let points = collision_scene_points(&mut rng);
    let grasps = collision_grasps_near(&points, &mut rng);
    let table = TablePlane {
        normal: Vector3::z(),
        offset: 0.0,
        clearance: 0.0,
    };
    c.bench_function("collision_check/1024_grasps_20k_points", |b| {
        b.iter(|| {
            let detector =
                CollisionDetector::new(black_box(&points), &[], CollisionConfig::default());
            black_box(detector.check_all(black_box(&grasps), Some(&table)))
        })
    });
    let detector = CollisionDetector::new(&points, &[], CollisionConfig::default());
    c.bench_function("collision_check/1024_grasps_20k_points_prebuilt", |b| {
        b.iter(|| black_box(detector.check_all(black_box(&grasps), Some(&table))))
    });
}

fn decode_benches(c: &mut Criterion) {
    let points = cloud();
    let xyz: Vec<f32> = points.iter().flat_map(|p| [p.x, p.y, p.z]).collect();
    let npy = encode_npy(&NpyArray {
        shape: vec![points.len(), 3],
        data: NpyData::F32(xyz),
    })
    .unwrap();
    let mut group = c.benchmark_group("decode_20000_points");
    group.throughput(criterion::Throughput::Bytes(npy.len() as u64));
    group.bench_function("npy", |b| b.iter(|| black_box(parse_npy(&npy).unwrap())));
    group.finish();
}

fn config() -> Criterion {
    Criterion::default()
        .sample_size(10)
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_secs(1))
        .configure_from_args()
}

criterion_group! {
    name = kernels;
    config = config();
    targets = sparse_conv_benches, scatter_max_bench, bilinear_bench, plane_conv_bench,
        query_row_benches,
        set_abstraction_bench, fps_bench, nms_bench, voxel_hashing_bench, collision_check,
        decode_benches
}
criterion_main!(kernels);
