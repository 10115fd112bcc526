//! Cost of the model-free collision check on a 20,000-point table scene:
//! wall and on-CPU time per 1024 grasps (on-CPU time from
//! /proc/thread-self/schedstat, so a loaded machine does not inflate it).
//!
//! `cargo run --release --example collision_cost`

use std::time::Instant;

use occugrasp::geometry::{Point3, Vector3};
use occugrasp::grasp::Grasp;
use occugrasp::grasp::collision::{CollisionConfig, CollisionDetector, TablePlane};
use occugrasp::grasp::views::{angle_bin, rotation_from_approach};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn cpu_ns() -> u64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|v| v.parse().ok()))
        .unwrap_or(0)
}

fn main() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut points: Vec<Point3> = (0..12_000)
        .map(|_| {
            Point3::new(
                rng.random_range(-0.3..0.3),
                rng.random_range(-0.3..0.3),
                0.0,
            )
        })
        .collect();
    while points.len() < 20_000 {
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
            points.push(Point3::from(c + p));
        }
    }
    points.truncate(20_000);
    let grasps: Vec<Grasp> = (0..1024)
        .map(|_| {
            let p = points[rng.random_range(0..points.len())];
            let approach = Vector3::new(
                rng.random_range(-0.5..0.5),
                rng.random_range(-0.5..0.5),
                -1.0,
            );
            Grasp {
                width: rng.random_range(0.02..0.1),
                depth: 0.01 * rng.random_range(1..=4) as f32,
                rotation: rotation_from_approach(&approach, angle_bin(rng.random_range(0..12))),
                translation: p.coords,
                ..Grasp::default()
            }
        })
        .collect();
    let table = TablePlane {
        normal: Vector3::z(),
        offset: 0.0,
        clearance: 0.0,
    };
    let runs = 50;
    let (wall, cpu) = (Instant::now(), cpu_ns());
    let mut rejected = 0;
    let mut n = 0;
    for _ in 0..runs {
        let det = CollisionDetector::new(&points, &[], CollisionConfig::default());
        n = det.num_points();
        rejected = det
            .check_all(&grasps, Some(&table))
            .iter()
            .filter(|r| r.is_some())
            .count();
    }
    let per_wall = wall.elapsed().as_secs_f64() * 1e3 / runs as f64;
    let per_cpu = (cpu_ns() - cpu) as f64 / 1e6 / runs as f64;
    println!("20000 points -> {n} downsampled; 1024 grasps, {rejected} rejected");
    println!("build + check: {per_wall:.2} ms wall, {per_cpu:.2} ms on-CPU per call");
    let det = CollisionDetector::new(&points, &[], CollisionConfig::default());
    let (wall, cpu) = (Instant::now(), cpu_ns());
    for _ in 0..runs {
        std::hint::black_box(det.check_all(&grasps, Some(&table)));
    }
    let per_wall = wall.elapsed().as_secs_f64() * 1e3 / runs as f64;
    let per_cpu = (cpu_ns() - cpu) as f64 / 1e6 / runs as f64;
    println!("check only:    {per_wall:.2} ms wall, {per_cpu:.2} ms on-CPU per call");
}
