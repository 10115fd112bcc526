//! Benchmarks of the hot geometric kernels.
//!
//! `cargo bench --bench kernels` (criterion; release profile).
//! - `collision_check/1024_grasps_20k_points`: the model-free collision check
//!   (graspnet-spec §4, defaults) of 1024 grasps against a 20,000-point table
//!   scene, index build (voxel downsample + grid) included.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use occugrasp::geometry::{Point3, Vector3};
use occugrasp::grasp::Grasp;
use occugrasp::grasp::collision::{CollisionConfig, CollisionDetector, TablePlane};
use occugrasp::grasp::views::{angle_bin, rotation_from_approach};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// 20,000 points: a 0.6 x 0.6 m table patch plus the surfaces of a few boxes,
/// in a camera-like frame (table at z = 0, objects above it).
fn scene_points(rng: &mut ChaCha8Rng) -> Vec<Point3> {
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

fn grasps_near(points: &[Point3], rng: &mut ChaCha8Rng) -> Vec<Grasp> {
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
    let points = scene_points(&mut rng);
    let grasps = grasps_near(&points, &mut rng);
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

criterion_group!(benches, collision_check);
criterion_main!(benches);
