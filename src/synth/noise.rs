//! A RealSense-like depth noise model, applied to a clean rendering.
//!
//! Stereo depth error grows with the square of the depth (disparity error is
//! roughly constant), and active stereo loses returns at depth edges (one
//! camera of the pair is occluded), on grazing surfaces (the projected pattern
//! smears) and in a few random patches (specular spots, texture loss). The
//! model, all seeded:
//! - Gaussian noise on z with σ(z) = `sigma_per_m2 · z²` (default 0.004 m⁻¹:
//!   1.0 mm at 0.5 m, 2.6 mm at 0.8 m);
//! - edge dropout: a pixel whose 4-neighbour differs in clean depth by more
//!   than `edge_jump` (1 cm) is dropped with probability `edge_drop` (0.5);
//! - grazing dropout: incidence angle θ (ray vs normal) above 70° is dropped
//!   with probability rising linearly to 1 at 85°;
//! - 0–3 missing discs of radius 3–12 pixels (at 640×360; scaled with width).
//!
//! Dropped pixels get depth 0, as a RealSense reports them.

use crate::synth::render::CleanDepth;
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

/// Constants of the noise model (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NoiseModel {
    /// σ of the depth noise per squared metre of depth (m⁻¹).
    pub sigma_per_m2: f32,
    /// Depth difference to a neighbour that marks an edge (m).
    pub edge_jump: f32,
    /// Probability of dropping an edge pixel.
    pub edge_drop: f32,
    /// Incidence angle where grazing dropout starts (radians).
    pub grazing_start: f32,
    /// Incidence angle where every return is lost (radians).
    pub grazing_full: f32,
    /// Most missing patches per image.
    pub max_patches: u32,
    /// Patch radius range in pixels at 640 pixels of width.
    pub patch_radius: (f32, f32),
}

impl Default for NoiseModel {
    fn default() -> Self {
        Self {
            sigma_per_m2: 0.004,
            edge_jump: 0.01,
            edge_drop: 0.5,
            grazing_start: 70f32.to_radians(),
            grazing_full: 85f32.to_radians(),
            max_patches: 3,
            patch_radius: (3.0, 12.0),
        }
    }
}

impl NoiseModel {
    /// No noise at all (for exact tests).
    pub fn none() -> Self {
        Self {
            sigma_per_m2: 0.0,
            edge_jump: 1e9,
            edge_drop: 0.0,
            grazing_start: std::f32::consts::FRAC_PI_2,
            grazing_full: std::f32::consts::FRAC_PI_2 + 1.0,
            max_patches: 0,
            patch_radius: (0.0, 0.0),
        }
    }

    /// The noisy depth image of `clean` (row-major, metres, 0 = missing).
    pub fn apply(&self, clean: &CleanDepth, rng: &mut impl Rng) -> Vec<f32> {
        let (w, h) = (
            clean.intrinsics.width as usize,
            clean.intrinsics.height as usize,
        );
        let mut out = clean.depth.clone();
        let (cos_start, cos_full) = (self.grazing_start.cos(), self.grazing_full.cos());
        for v in 0..h {
            for u in 0..w {
                let k = v * w + u;
                let z = clean.depth[k];
                if z <= 0.0 {
                    continue;
                }
                let jump = [
                    (u > 0, k.wrapping_sub(1)),
                    (u + 1 < w, k + 1),
                    (v > 0, k.wrapping_sub(w)),
                    (v + 1 < h, k + w),
                ]
                .iter()
                .filter(|(ok, _)| *ok)
                .map(|&(_, n)| (clean.depth[n] - z).abs())
                .fold(0.0f32, f32::max);
                let noise: f32 = StandardNormal.sample(rng);
                let edge = jump > self.edge_jump && rng.random::<f32>() < self.edge_drop;
                let c = clean.incidence[k];
                let p_graze = ((cos_start - c) / (cos_start - cos_full)).clamp(0.0, 1.0);
                let graze = p_graze > 0.0 && rng.random::<f32>() < p_graze;
                out[k] = if edge || graze {
                    0.0
                } else {
                    (z + noise * self.sigma_per_m2 * z * z).max(0.0)
                };
            }
        }
        let patches = if self.max_patches == 0 {
            0
        } else {
            rng.random_range(0..=self.max_patches)
        };
        let scale = w as f32 / 640.0;
        for _ in 0..patches {
            let r = rng.random_range(self.patch_radius.0..=self.patch_radius.1) * scale;
            let (pu, pv) = (
                rng.random_range(0.0..w as f32),
                rng.random_range(0.0..h as f32),
            );
            let (u0, u1) = ((pu - r).max(0.0) as usize, ((pu + r) as usize).min(w - 1));
            let (v0, v1) = ((pv - r).max(0.0) as usize, ((pv + r) as usize).min(h - 1));
            for v in v0..=v1 {
                for u in u0..=u1 {
                    let (du, dv) = (u as f32 - pu, v as f32 - pv);
                    if du * du + dv * dv <= r * r {
                        out[v * w + u] = 0.0;
                    }
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::render::Intrinsics;
    use rand::SeedableRng;

    fn flat(width: u32, height: u32, z: f32, incidence: f32) -> CleanDepth {
        let n = (width * height) as usize;
        CleanDepth {
            intrinsics: Intrinsics {
                width,
                height,
                fx: 100.0,
                fy: 100.0,
                cx: 10.0,
                cy: 10.0,
            },
            depth: vec![z; n],
            ids: vec![0; n],
            incidence: vec![incidence; n],
        }
    }

    #[test]
    fn noise_grows_with_depth_squared() {
        let model = NoiseModel {
            max_patches: 0,
            ..NoiseModel::default()
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for z in [0.4f32, 0.8] {
            let clean = flat(100, 100, z, 1.0);
            let noisy = model.apply(&clean, &mut rng);
            let var = noisy.iter().map(|d| (d - z) * (d - z)).sum::<f32>() / noisy.len() as f32;
            let expected = model.sigma_per_m2 * z * z;
            assert!(
                (var.sqrt() / expected - 1.0).abs() < 0.05,
                "z {z}: σ {} vs {expected}",
                var.sqrt()
            );
        }
    }

    #[test]
    fn grazing_and_edges_drop_returns() {
        let model = NoiseModel {
            max_patches: 0,
            ..NoiseModel::default()
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let grazing = flat(20, 20, 0.5, 86f32.to_radians().cos());
        assert!(model.apply(&grazing, &mut rng).iter().all(|&d| d == 0.0));
        let mut step = flat(20, 20, 0.5, 1.0);
        for v in 0..20 {
            for u in 10..20 {
                step.depth[v * 20 + u] = 0.6;
            }
        }
        let noisy = model.apply(&step, &mut rng);
        let edge_dropped = (0..20)
            .filter(|v| noisy[v * 20 + 9] == 0.0 || noisy[v * 20 + 10] == 0.0)
            .count();
        let inner_dropped = noisy
            .iter()
            .enumerate()
            .filter(|&(k, &d)| d == 0.0 && !(9..=10).contains(&(k % 20)))
            .count();
        assert!(edge_dropped >= 10, "{edge_dropped}");
        assert_eq!(inner_dropped, 0);
    }
}
