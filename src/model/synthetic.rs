//! A synthetic cloud for benchmarks, smoke runs and tests: a table plane seen
//! from above plus a few boxes and spheres on it, in the camera frame (z
//! forward, table 0.6 m away), sampled on the surfaces a camera above would
//! see. Deterministic in the seed; not a substitute for `synth` scenes.

use rand::{Rng, SeedableRng};

use crate::geometry::Point3;

const TABLE_Z: f32 = 0.6;

/// `n` points: ~45% table (0.5 m square, objects' footprints removed), the
/// rest on 3 boxes and 2 spheres.
pub fn table_scene(n: usize, seed: u64) -> Vec<Point3> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    // Boxes: (centre x, y, half extents x, y, height); spheres: (x, y, radius).
    let boxes = [
        (-0.12f32, -0.08f32, 0.03f32, 0.05f32, 0.08f32),
        (0.1, -0.1, 0.04, 0.02, 0.05),
        (0.05, 0.12, 0.025, 0.025, 0.12),
    ];
    let spheres = [(-0.1f32, 0.1f32, 0.04f32), (0.15, 0.05, 0.03)];
    let on_object = |x: f32, y: f32| {
        boxes
            .iter()
            .any(|b| (x - b.0).abs() < b.2 && (y - b.1).abs() < b.3)
            || spheres
                .iter()
                .any(|s| (x - s.0).powi(2) + (y - s.1).powi(2) < s.2 * s.2)
    };
    let mut out = Vec::with_capacity(n);
    let n_table = n * 45 / 100;
    while out.len() < n_table {
        let (x, y) = (rng.random_range(-0.25..0.25), rng.random_range(-0.25..0.25));
        if !on_object(x, y) {
            out.push(Point3::new(x, y, TABLE_Z));
        }
    }
    let n_shapes = boxes.len() + spheres.len();
    let mut shape = 0;
    while out.len() < n {
        if shape < boxes.len() {
            let (cx, cy, hx, hy, h) = boxes[shape];
            // Top face or one of the two sides facing the camera axis.
            let p = match rng.random_range(0..3) {
                0 => Point3::new(
                    cx + rng.random_range(-hx..hx),
                    cy + rng.random_range(-hy..hy),
                    TABLE_Z - h,
                ),
                1 => Point3::new(
                    cx - hx * cx.signum(),
                    cy + rng.random_range(-hy..hy),
                    TABLE_Z - rng.random_range(0.0..h),
                ),
                _ => Point3::new(
                    cx + rng.random_range(-hx..hx),
                    cy - hy * cy.signum(),
                    TABLE_Z - rng.random_range(0.0..h),
                ),
            };
            out.push(p);
        } else {
            let (cx, cy, r) = spheres[shape - boxes.len()];
            // Upper hemisphere (towards the camera, z < centre).
            let (u, v): (f32, f32) = (
                rng.random_range(0.0..1.0),
                rng.random_range(0.0..std::f32::consts::TAU),
            );
            let cz = TABLE_Z - r;
            let z = -u;
            let s = (1.0 - z * z).sqrt();
            out.push(Point3::new(
                cx + r * s * v.cos(),
                cy + r * s * v.sin(),
                cz + r * z,
            ));
        }
        shape = (shape + 1) % n_shapes;
    }
    out
}
