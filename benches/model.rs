//! Model benchmark (own timing loop; `cargo bench --bench model`).
//!
//! Measures, on a synthetic 20,000-point table scene: one inference forward of
//! the `cpu` preset (median and per-stage medians over repeated runs, FLOPs
//! from the estimate, achieved GFLOP/s), the same for `no_occupancy`, one
//! training step (stage 1 + stage 2 in training mode + backward of a sum
//! loss), and, as the machine's floor, candle's 1024³ f32 matmul rate in the
//! same process.
//!
//! Environment: `BENCH_RUNS` (default 15), `BENCH_PRESET` (default `cpu`),
//! `BENCH_POINTS` (default 20000), `BENCH_WEIGHTS` (a weight file to time
//! instead of seeded presets: trained weights concentrate the grasp points,
//! which shrinks the query region; seeded weights spread them, the worst case).

use std::collections::BTreeMap;
use std::time::Instant;

use candle_core::{D, DType, Device, Tensor};
use occugrasp::geometry::Point3;
use occugrasp::grasp::views::{fibonacci_view, rotation_from_approach};
use occugrasp::model::flops::ASSUMED_QUERIES_PER_POINT;
use occugrasp::model::{Config, GraspNet, Mode, Variant, synthetic};

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn bench_inference(net: &GraspNet, cloud: &[Point3], runs: usize) -> anyhow::Result<()> {
    // Two warm-up forwards; they are seeded, so the second's query voxels are
    // every run's.
    net.infer(&[cloud], 0)?;
    let warm_up = net.infer(&[cloud], 0)?;
    let queries = warm_up[0].occupancy.as_ref().map_or(0, |o| o.centres.len());
    let queries_per_point = warm_up[0]
        .queries_per_grasp_point()
        .unwrap_or(ASSUMED_QUERIES_PER_POINT);
    let mut totals = Vec::with_capacity(runs);
    let mut stages: BTreeMap<usize, (&'static str, Vec<f64>)> = BTreeMap::new();
    for _ in 0..runs {
        let t = Instant::now();
        let out = net.infer(&[cloud], 0)?;
        totals.push(t.elapsed().as_secs_f64() * 1e3);
        for (i, (name, ms)) in out[0].stage_ms.iter().enumerate() {
            stages.entry(i).or_insert((name, Vec::new())).1.push(*ms);
        }
    }
    let flops = net.flops_per_cloud(cloud.len(), queries_per_point);
    let med = median(&mut totals);
    let c = net.config();
    println!(
        "inference {}/{}: median {med:.1} ms (min {:.1}, max {:.1}) over {runs} runs; {} grasp points, {queries} query voxels; \
         est. {:.2} GFLOP -> {:.1} GFLOP/s",
        c.preset,
        c.variant,
        totals[0],
        totals[totals.len() - 1],
        c.num_grasp_points,
        flops / 1e9,
        flops / 1e9 / (med / 1e3)
    );
    for (_, (name, mut v)) in stages {
        println!("    {name:<24} {:>7.2} ms", median(&mut v));
    }
    Ok(())
}

fn bench_training_step(net: &GraspNet, cloud: &[Point3], runs: usize) -> anyhow::Result<()> {
    let n = net.config().num_views;
    let views: Vec<_> = (0..n).map(|i| fibonacci_view(i, n)).collect();
    let mut times = Vec::with_capacity(runs);
    for i in 0..runs + 1 {
        let t = Instant::now();
        let s1 = net.forward_stage1(&[cloud], 0, Mode::Train)?;
        let best = s1.view_scores.argmax(D::Minus1)?.to_vec1::<u32>()?;
        let rotations: Vec<_> = best
            .iter()
            .map(|&v| rotation_from_approach(&-views[v as usize], 0.0))
            .collect();
        let queries = match net.config().variant {
            Variant::Full => vec![net.local_region(&s1.grasp_points[0], &rotations)],
            Variant::NoOccupancy => Vec::new(),
        };
        let s2 = net.forward_stage2(&[cloud], &s1, &rotations, &queries, Some(&rotations), None)?;
        let mut loss = (s1.objectness.sum_all()? + s1.graspness.sum_all()?)?;
        loss = (loss
            + s1.view_scores.sum_all()?
            + s2.grasp_scores.sum_all()?
            + s2.grasp_widths.sum_all()?)?;
        if let (Some(o), Some(r)) = (&s2.occupancy_logits, &s2.refined_view_scores) {
            loss = (loss + o.sum_all()? + r.sum_all()?)?;
        }
        let _grads = loss.backward()?;
        if i > 0 {
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    println!(
        "training step {}/{} (forward stages 1+2 in training mode + backward, no optimizer): median {:.0} ms over {runs}",
        net.config().preset,
        net.config().variant,
        median(&mut times)
    );
    Ok(())
}

fn matmul_floor() -> anyhow::Result<()> {
    let a = Tensor::randn(0f32, 1.0, (1024, 1024), &Device::Cpu)?;
    let b = Tensor::randn(0f32, 1.0, (1024, 1024), &Device::Cpu)?;
    a.matmul(&b)?;
    let mut v = Vec::new();
    for _ in 0..5 {
        let t = Instant::now();
        a.matmul(&b)?.to_dtype(DType::F32)?;
        v.push(t.elapsed().as_secs_f64());
    }
    let s = median(&mut v);
    println!(
        "floor: candle f32 matmul 1024^3: {:.1} ms = {:.0} GFLOP/s",
        s * 1e3,
        2.0 * 1024f64.powi(3) / s / 1e9
    );
    Ok(())
}

fn main() -> anyhow::Result<()> {
    occugrasp::allocator::keep_freed_memory();
    let runs = env_or("BENCH_RUNS", 15usize);
    let preset: String = env_or("BENCH_PRESET", "cpu".to_string());
    let points = env_or("BENCH_POINTS", 20_000usize);
    println!("threads: rayon {}", rayon::current_num_threads());
    matmul_floor()?;
    let cloud = synthetic::table_scene(points, 0);
    let nets: Vec<GraspNet> = match std::env::var("BENCH_WEIGHTS") {
        Ok(path) => vec![GraspNet::load(path)?],
        Err(_) => [Variant::Full, Variant::NoOccupancy]
            .into_iter()
            .map(|v| GraspNet::new(Config::preset(&preset)?.with_variant(v), 0))
            .collect::<anyhow::Result<_>>()?,
    };
    for net in &nets {
        let (preset, variant) = (&net.config().preset, net.config().variant);
        println!("{preset}/{variant}: {} parameters", net.parameter_count());
        bench_inference(net, &cloud, runs)?;
        bench_training_step(net, &cloud, 3.min(runs))?;
    }
    Ok(())
}
