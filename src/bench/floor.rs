//! The arithmetic floor: how fast this machine multiplies matrices of the
//! shapes the model runs, measured in the same process as the model.
//!
//! The model's FLOP estimate ([`crate::model::GraspNet::flops_per_cloud`])
//! divided by that rate is the time the model would take if every FLOP ran at
//! matrix-product speed; `model time / floor time` is the distance to it.
//!
//! The rate is FLOP-weighted over the model's own product shapes, derived from
//! its config the way the FLOP estimate counts them: per 3×3×3 sparse
//! convolution one gemm per kernel offset with ≈ V·9.3/27 gathered rows (the
//! fused op's inner product), the plane convolutions as their im2col products
//! (H·W rows per plane, 9·C_in deep), and the query-voxel and grasp-point MLPs.
//! The weighted rate is Σ flops / Σ (flops / rate), i.e. the time all those
//! products take at their measured speeds. A square 1024³ product is measured
//! too, as the machine's peak for reference.

use std::time::{Duration, Instant};

use candle_core::{Device, Tensor};
use serde::Serialize;

use crate::bench::stats::median;
use crate::model::flops::NEIGHBOURS_3 as NEIGHBOURS;
use crate::model::{Config, Variant};

/// One product `(m × k) · (k × n)` and the FLOPs of the model it stands for.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MatmulShape {
    pub what: String,
    pub m: usize,
    pub k: usize,
    pub n: usize,
    /// Model FLOPs (per cloud) computed at this shape.
    pub model_flops: f64,
}

/// A measured shape.
#[derive(Clone, Debug, Serialize)]
pub struct MeasuredShape {
    #[serde(flatten)]
    pub shape: MatmulShape,
    pub gflops: f64,
}

/// The floor measurement.
#[derive(Clone, Debug, Serialize)]
pub struct Floor {
    /// FLOP-weighted rate over the model's shapes (GFLOP/s).
    pub matmul_gflops: f64,
    /// Square 1024³ f32 product (GFLOP/s): the machine's near-peak rate.
    pub matmul_gflops_1024: f64,
    pub shapes: Vec<MeasuredShape>,
}

impl Floor {
    /// Milliseconds `flops` take at the weighted rate.
    pub fn floor_ms(&self, flops: f64) -> f64 {
        flops / (self.matmul_gflops * 1e9) * 1e3
    }
}

/// The model's product shapes for one cloud of `n_points` (after sampling),
/// with `queries_per_point` query voxels per grasp point.
pub fn model_shapes(cfg: &Config, n_points: usize, queries_per_point: f64) -> Vec<MatmulShape> {
    let mut shapes = Vec::new();
    let mut push = |what: String, m: f64, k: usize, n: usize, flops: f64| {
        let m = (m.round() as usize).max(1);
        shapes.push(MatmulShape {
            what,
            m,
            k,
            n,
            model_flops: flops,
        });
    };
    let b = &cfg.backbone;
    let v0 = 0.75 * n_points.min(cfg.num_points) as f64;
    let level = |l: usize| v0 / 4f64.powi(l as i32);
    let mut sparse = |what: String, v: f64, cin: usize, cout: usize| {
        let rows = v * NEIGHBOURS / 27.0;
        push(
            what,
            rows,
            cin,
            cout,
            2.0 * v * NEIGHBOURS * (cin * cout) as f64,
        );
    };
    sparse("sparse stem".into(), v0, b.in_channels, b.stem_channels);
    let mut c = b.stem_channels;
    let mut skips = vec![c];
    for (l, &w) in b.encoder.iter().enumerate() {
        sparse(format!("sparse enc{}", l + 1), level(l + 1), c, w);
        sparse(format!("sparse enc{} b", l + 1), level(l + 1), w, w);
        c = w;
        skips.push(c);
    }
    for (l, &w) in b.decoder.iter().enumerate() {
        let target = b.encoder.len() - 1 - l;
        sparse(
            format!("sparse dec{}", l + 1),
            level(target),
            w + skips[target],
            w,
        );
        sparse(format!("sparse dec{} b", l + 1), level(target), w, w);
    }
    let m = cfg.num_grasp_points as f64;
    let cp = b.out_channels;
    push(
        "view head".into(),
        m,
        cp,
        cfg.num_views,
        2.0 * m * (cp * cfg.num_views) as f64,
    );
    if cfg.variant == Variant::Full {
        let hw = (cfg.plane_resolution * cfg.plane_resolution) as f64;
        let planes = 3.0 * cfg.num_groups as f64;
        let pc = cfg.plane_channels;
        let conv = |cin: usize, cout: usize| 2.0 * planes * hw * (cin * cout * 9) as f64;
        push(
            "plane conv in".into(),
            planes * hw,
            9 * (cp + 1),
            pc,
            conv(cp + 1, pc),
        );
        push(
            "plane conv".into(),
            planes * hw,
            9 * pc,
            pc,
            4.0 * conv(pc, pc),
        );
        let q = queries_per_point * m;
        let g = cfg.group_channels;
        let ct = cfg.triplane_channels;
        let groups = cfg.num_groups as f64;
        push(
            "group mlp".into(),
            q * groups,
            3 * ct,
            g,
            2.0 * q * groups * (3 * ct * g) as f64,
        );
        let gc = cfg.global_channels;
        push(
            "global mlp".into(),
            q,
            cfg.num_groups * g,
            gc,
            2.0 * q * (cfg.num_groups * g * gc) as f64,
        );
        let oh = cfg.occupancy_hidden;
        push(
            "occupancy mlp".into(),
            q,
            cfg.query_channels(),
            oh,
            2.0 * q * (cfg.query_channels() * oh) as f64,
        );
    }
    let gf = cfg.grasp_feature_channels();
    push(
        "grasp head".into(),
        m,
        gf,
        cfg.head_hidden,
        2.0 * m * (gf * cfg.head_hidden) as f64,
    );
    shapes
}

/// Seconds one `a · b` takes (median of repeats, at least `budget` in all).
fn time_matmul(m: usize, k: usize, n: usize, budget: Duration) -> candle_core::Result<f64> {
    let a = Tensor::randn(0f32, 1.0, (m, k), &Device::Cpu)?;
    let b = Tensor::randn(0f32, 1.0, (k, n), &Device::Cpu)?;
    a.matmul(&b)?; // warm-up: thread pool, page faults
    let mut times = Vec::new();
    let started = Instant::now();
    while times.len() < 3 || (started.elapsed() < budget && times.len() < 1000) {
        let t = Instant::now();
        std::hint::black_box(a.matmul(&b)?);
        times.push(t.elapsed().as_secs_f64());
    }
    Ok(median(&times))
}

/// Measures the model's shapes (merged when equal) and the 1024³ product;
/// each gets about `budget` of repeated products.
pub fn measure(shapes: &[MatmulShape], budget: Duration) -> candle_core::Result<Floor> {
    let mut measured: Vec<MeasuredShape> = Vec::new();
    for shape in shapes.iter().filter(|s| s.model_flops > 0.0) {
        let same =
            |s: &&MeasuredShape| (s.shape.m, s.shape.k, s.shape.n) == (shape.m, shape.k, shape.n);
        let gflops = match measured.iter().find(same) {
            Some(s) => s.gflops,
            None => {
                let seconds = time_matmul(shape.m, shape.k, shape.n, budget)?;
                2.0 * (shape.m * shape.k * shape.n) as f64 / seconds / 1e9
            }
        };
        measured.push(MeasuredShape {
            shape: shape.clone(),
            gflops,
        });
    }
    let total: f64 = measured.iter().map(|s| s.shape.model_flops).sum();
    let seconds: f64 = measured
        .iter()
        .map(|s| s.shape.model_flops / (s.gflops * 1e9))
        .sum();
    let square = time_matmul(1024, 1024, 1024, budget)?;
    Ok(Floor {
        matmul_gflops: if seconds > 0.0 {
            total / seconds / 1e9
        } else {
            0.0
        },
        matmul_gflops_1024: 2.0 * 1024f64.powi(3) / square / 1e9,
        shapes: measured,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shapes_cover_most_of_the_estimate() {
        for variant in [Variant::Full, Variant::NoOccupancy] {
            let cfg = Config::cpu().with_variant(variant);
            let shapes = model_shapes(&cfg, 20_000, 37.0);
            let covered: f64 = shapes.iter().map(|s| s.model_flops).sum();
            let estimate = crate::model::flops::estimate(&cfg, 20_000, 37.0);
            // The shapes are the estimate's big products; the rest is small
            // (down/up convs, 1x1 heads, set abstraction).
            assert!(
                covered <= estimate * 1.001,
                "{variant}: {covered} > {estimate}"
            );
            assert!(
                covered >= 0.6 * estimate,
                "{variant}: {covered} covers too little of {estimate}"
            );
            assert!(shapes.iter().all(|s| s.m >= 1 && s.k >= 1 && s.n >= 1));
        }
    }

    #[test]
    fn weighted_rate_lies_between_the_shape_rates() {
        let shapes = vec![
            MatmulShape {
                what: "a".into(),
                m: 64,
                k: 16,
                n: 16,
                model_flops: 1e6,
            },
            MatmulShape {
                what: "b".into(),
                m: 128,
                k: 32,
                n: 32,
                model_flops: 3e6,
            },
        ];
        let floor = measure(&shapes, Duration::from_millis(5)).unwrap();
        let rates: Vec<f64> = floor.shapes.iter().map(|s| s.gflops).collect();
        let (lo, hi) = (
            rates.iter().cloned().fold(f64::MAX, f64::min),
            rates.iter().cloned().fold(0.0, f64::max),
        );
        assert!(floor.matmul_gflops >= lo * 0.999 && floor.matmul_gflops <= hi * 1.001);
        assert!(floor.matmul_gflops_1024 > 0.0);
        assert!((floor.floor_ms(floor.matmul_gflops * 1e9) - 1e3).abs() < 1e-6);
    }
}
