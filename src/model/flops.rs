//! An analytic FLOP estimate of one forward (2 FLOPs per multiply-add), for
//! `occugrasp model info` and the benchmark's distance-to-floor figure. The
//! data-dependent counts use the assumptions stated on
//! [`super::GraspNet::flops_per_cloud`], except the query voxels per grasp
//! point, which depend on the weights (where they put the grasp points: the
//! more the local regions overlap, the fewer the voxels) and which the
//! benchmark measures.

use super::config::{Config, Variant};

/// Active (input, output) pairs per site of a 3×3×3 submanifold convolution.
pub const NEIGHBOURS_3: f64 = 9.3;
/// Same for 5×5×5 (area grows with the square of the kernel on surfaces).
const NEIGHBOURS_5: f64 = 9.3 * 25.0 / 9.0;
/// Query voxels per grasp point where none was measured: the paper's ≈ 14K
/// for 1024 grasp points. Trained weights here give ≈ 37, seeded ones ≈ 130.
pub const ASSUMED_QUERIES_PER_POINT: f64 = 14.0;

fn mlp(rows: f64, cin: usize, widths: &[usize]) -> f64 {
    let mut c = cin;
    let mut f = 0.0;
    for &w in widths {
        f += 2.0 * rows * (c * w) as f64;
        c = w;
    }
    f
}

/// Estimated forward FLOPs for one cloud of `n_points` with
/// `queries_per_point` query voxels per grasp point (unused without occupancy).
pub fn estimate(cfg: &Config, n_points: usize, queries_per_point: f64) -> f64 {
    let b = &cfg.backbone;
    let v0 = 0.75 * n_points as f64;
    let level = |l: i32| v0 / 4f64.powi(l);
    let sub = |v: f64, cin: usize, cout: usize| 2.0 * v * NEIGHBOURS_3 * (cin * cout) as f64;
    let block = |v: f64, cin: usize, cout: usize| {
        sub(v, cin, cout)
            + sub(v, cout, cout)
            + if cin != cout {
                2.0 * v * (cin * cout) as f64
            } else {
                0.0
            }
    };
    let stem_n = if b.stem_kernel >= 5 {
        NEIGHBOURS_5
    } else {
        NEIGHBOURS_3
    };
    let mut f = 2.0 * v0 * stem_n * (b.in_channels * b.stem_channels) as f64;
    let mut c = b.stem_channels;
    let mut skips = vec![c];
    for (l, &w) in b.encoder.iter().enumerate() {
        let fine = level(l as i32);
        f += 2.0 * fine * (c * c) as f64; // down: one pair per fine voxel
        f += block(level(l as i32 + 1), c, w);
        c = w;
        skips.push(c);
    }
    for (l, &w) in b.decoder.iter().enumerate() {
        let target = 3 - l as i32;
        f += 2.0 * level(target) * (c * w) as f64; // up: one pair per fine voxel
        f += block(level(target), w + skips[3 - l], w);
        c = w;
    }
    let cp = b.out_channels;
    f += 2.0 * v0 * (c * cp) as f64;
    let m = cfg.num_grasp_points as f64;
    f += 2.0 * v0 * (cp * 3) as f64; // graspable head
    f += mlp(m, cp, &[cp, cfg.num_views]);
    let grasp_out = 2 * cfg.num_angles * cfg.num_depths;
    if cfg.uses_crop() {
        f += mlp(m * cfg.crop_neighbours as f64, 3 + cp, &cfg.crop_mlp);
    }
    match cfg.variant {
        Variant::NoOccupancy => {
            f += mlp(
                m,
                cfg.grasp_feature_channels(),
                &[cfg.head_hidden, grasp_out],
            );
        }
        Variant::Full => {
            let hw = (cfg.plane_resolution * cfg.plane_resolution) as f64;
            let planes = 3.0 * cfg.num_groups as f64;
            let (pc, ct) = (cfg.plane_channels, cfg.triplane_channels);
            let conv =
                |cin: usize, cout: usize, k: usize| 2.0 * planes * hw * (cin * cout * k * k) as f64;
            f += conv(cp + 1, pc, 3) + 4.0 * conv(pc, pc, 3) + conv(pc, ct, 1);
            let q = queries_per_point * m;
            let g = cfg.group_channels;
            f += 2.0 * q * planes * ct as f64 * 4.0; // bilinear taps
            f += mlp(q * cfg.num_groups as f64, 3 * ct, &[g, g]);
            f += mlp(
                q,
                cfg.num_groups * g,
                &[cfg.global_channels, cfg.global_channels],
            );
            f += mlp(q, 9, &[cfg.position_channels, cfg.position_channels]);
            f += mlp(q, cfg.query_channels(), &[cfg.occupancy_hidden, 1]);
            // Shape encoder twice (before and after refinement).
            let mut sa = 0.0;
            let mut c_in = 0;
            for l in &cfg.set_abstraction {
                sa += mlp(m * (l.centres * l.neighbours) as f64, 3 + c_in, &l.mlp);
                c_in = *l.mlp.last().unwrap_or(&0);
            }
            f += 2.0 * sa;
            f += mlp(
                m,
                cfg.shape_feature_channels(),
                &[cfg.head_hidden, cfg.num_views],
            );
            f += mlp(
                m,
                cfg.grasp_feature_channels(),
                &[cfg.head_hidden, grasp_out],
            );
        }
    }
    f
}
