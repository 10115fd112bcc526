//! Multi-group tri-plane context (paper §3.2) and its query (§3.3, f_G).
//!
//! Group rotations: slerp from the identity to q2 = (w, x, y, z) =
//! (0, 1/√3, 1/√3, 1/√3) at t_i = i/(K−1) (K = 1: identity), converted with
//! the standard scalar-first formula (DESIGN §5).
//!
//! Projection normalisation (the paper leaves it open): each cloud is centred
//! at its bounding-box centre c and divided by s = the largest distance of
//! one of its points from c, so every rotated point lies in the unit ball and
//! lands inside every plane of every group. Plane i of group k drops axis i
//! of n = R_k (p − c)/s and keeps the other two (u, v) in axis order; cell
//! (row, col) = (⌊(v+1)/2·H⌋, ⌊(u+1)/2·W⌋), clamped. Queries use the same
//! coordinates with bilinear sampling (cell centres at the same positions).
//!
//! Per plane: max-pooled point embeddings (C_P, empty cells 0) and the point
//! count D, normalised by a softmax over the plane of log(1 + D), scaled by
//! H·W: H·W·(1+D)/Σ(1+D), i.e. density relative to uniform. (A softmax of the
//! raw counts, read literally, is one-hot on the busiest cell.) Encoder E_i,
//! shared by the K groups, is a 6-layer 2D ResNet: 3×3 stem, two residual
//! blocks of two 3×3 convolutions, 1×1 to C_T.

use std::sync::Arc;

use candle_core::{DType, Device, Result, Tensor};
use rayon::prelude::*;

use super::bilinear::bilinear;
use super::kernels::Activation;
use super::linear::linear;
use super::params::{Builder, Conv2d, Mlp};
use super::scatter_max::{ScatterPairs, scatter_max};
use crate::geometry::{Matrix3, Point3, UnitQuaternion};

/// The K group rotations.
pub fn group_rotations(k: usize) -> Vec<Matrix3> {
    let s = 1.0 / 3f32.sqrt();
    let q1 = UnitQuaternion::identity();
    let q2 = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(0.0, s, s, s));
    (0..k)
        .map(|i| {
            let t = if k == 1 {
                0.0
            } else {
                i as f32 / (k - 1) as f32
            };
            q1.slerp(&q2, t).to_rotation_matrix().into_inner()
        })
        .collect()
}

/// A cloud's projection frame: centre and scale.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlaneFrame {
    pub centre: Point3,
    pub scale: f32,
}

impl PlaneFrame {
    /// Bounding-box centre and largest point distance from it.
    pub fn of_cloud(points: &[Point3]) -> Self {
        let mut lo = Point3::new(f32::INFINITY, f32::INFINITY, f32::INFINITY);
        let mut hi = Point3::new(f32::NEG_INFINITY, f32::NEG_INFINITY, f32::NEG_INFINITY);
        for p in points {
            lo = lo.inf(p);
            hi = hi.sup(p);
        }
        let centre = nalgebra::center(&lo, &hi);
        let scale = points
            .iter()
            .map(|p| (p - centre).norm())
            .fold(0.0f32, f32::max)
            .max(1e-6);
        Self { centre, scale }
    }

    /// Normalised coordinates of `p` in group rotation `rot`.
    pub fn normalise(&self, p: &Point3, rot: &Matrix3) -> [f32; 3] {
        let n = rot * ((p - self.centre) / self.scale);
        [n.x, n.y, n.z]
    }
}

/// (u, v) axes kept by plane i.
const PLANE_AXES: [(usize, usize); 3] = [(1, 2), (0, 2), (0, 1)];

fn cell(c: f32, n: usize) -> usize {
    // Clamped at 0 first, truncation is the floor (and needs no libm call).
    (((c + 1.0) * 0.5 * n as f32).max(0.0) as usize).min(n - 1)
}

/// A 6-layer 2D ResNet plane encoder.
#[derive(Clone, Debug)]
pub struct PlaneEncoder {
    pub stem: Conv2d,
    pub blocks: Vec<(Conv2d, Conv2d)>,
    pub out: Conv2d,
}

impl PlaneEncoder {
    fn new(b: &Builder, cin: usize, width: usize, cout: usize) -> Result<Self> {
        let blocks = (0..2)
            .map(|i| {
                let bb = b.pp(format!("block{i}"));
                Ok((
                    Conv2d::new(&bb.pp("conv1"), width, width, 3)?,
                    Conv2d::new(&bb.pp("conv2"), width, width, 3)?,
                ))
            })
            .collect::<Result<_>>()?;
        Ok(Self {
            stem: Conv2d::new(&b.pp("stem"), cin, width, 3)?,
            blocks,
            out: Conv2d::new(&b.pp("out"), width, cout, 1)?,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut x = self.stem.forward(x, true)?;
        for (c1, c2) in &self.blocks {
            let h = c2.forward(&c1.forward(&x, true)?, false)?;
            x = (x + h)?.relu()?;
        }
        self.out.forward(&x, false)
    }
}

/// Encoders E_0..E_2 and the query fusions Ẽ1 (per group) and Ẽ2 (across groups).
#[derive(Clone, Debug)]
pub struct TriPlane {
    pub encoders: Vec<PlaneEncoder>,
    pub fuse_group: Mlp,
    pub fuse_global: Mlp,
    rotations: Vec<Matrix3>,
    resolution: usize,
}

/// The encoded planes of a batch: `(3·B·K, H, W, C_T)`, plane row
/// `(i·B + b)·K + k`, plus each cloud's projection frame.
pub struct EncodedPlanes {
    pub planes: Tensor,
    pub frames: Vec<PlaneFrame>,
}

impl TriPlane {
    pub fn new(b: &Builder, cfg: &super::Config) -> Result<Self> {
        let cp = cfg.backbone.out_channels;
        let encoders = (0..3)
            .map(|i| {
                PlaneEncoder::new(
                    &b.pp(format!("encoder{i}")),
                    cp + 1,
                    cfg.plane_channels,
                    cfg.triplane_channels,
                )
            })
            .collect::<Result<_>>()?;
        let g = cfg.group_channels;
        Ok(Self {
            encoders,
            fuse_group: Mlp::new(
                &b.pp("fuse_group"),
                3 * cfg.triplane_channels,
                &[g, g],
                true,
            )?,
            fuse_global: Mlp::new(
                &b.pp("fuse_global"),
                cfg.num_groups * g,
                &[cfg.global_channels, cfg.global_channels],
                true,
            )?,
            rotations: group_rotations(cfg.num_groups),
            resolution: cfg.plane_resolution,
        })
    }

    fn k(&self) -> usize {
        self.rotations.len()
    }

    /// Projects every point's embedding (`voxel_features` row
    /// `point_voxel[p]`) onto the 3K planes of its cloud and encodes them.
    pub fn encode(
        &self,
        clouds: &[&[Point3]],
        voxel_features: &Tensor,
        point_voxel: &[u32],
        dtype: DType,
    ) -> Result<EncodedPlanes> {
        let (b_n, k_n, h) = (clouds.len(), self.k(), self.resolution);
        let hw = h * h;
        let n_dst = 3 * b_n * k_n * hw;
        let frames: Vec<PlaneFrame> = clouds.iter().map(|c| PlaneFrame::of_cloud(c)).collect();
        // Destination cell of every (point, group, plane), in parallel; then a
        // counting sort by cell (stable: point order breaks max ties).
        let per_point = 3 * k_n;
        let mut dst = vec![0u32; point_voxel.len() * per_point];
        let mut start = 0;
        for (b, cloud) in clouds.iter().enumerate() {
            let seg = &mut dst[start * per_point..(start + cloud.len()) * per_point];
            seg.par_chunks_mut(per_point)
                .zip(cloud.par_iter())
                .for_each(|(out, p)| {
                    for (k, rot) in self.rotations.iter().enumerate() {
                        let n = frames[b].normalise(p, rot);
                        for (i, &(a, c)) in PLANE_AXES.iter().enumerate() {
                            let cell_index = cell(n[c], h) * h + cell(n[a], h);
                            out[k * 3 + i] = (((i * b_n + b) * k_n + k) * hw + cell_index) as u32;
                        }
                    }
                });
            start += cloud.len();
        }
        let mut counts = vec![0f32; n_dst];
        let mut first = vec![0usize; n_dst + 1];
        for &d in &dst {
            first[d as usize + 1] += 1;
        }
        for i in 0..n_dst {
            counts[i] = first[i + 1] as f32;
            first[i + 1] += first[i];
        }
        let mut sorted = vec![(0u32, 0u32); dst.len()];
        for (j, &d) in dst.iter().enumerate() {
            let slot = &mut first[d as usize];
            sorted[*slot] = (point_voxel[j / per_point], d);
            *slot += 1;
        }
        let pairs = Arc::new(ScatterPairs {
            pairs: sorted,
            n_dst,
        });
        let pooled = scatter_max(voxel_features, &pairs)?;
        let cp = voxel_features.dim(1)?;
        let pooled = pooled.reshape((3, b_n * k_n, h, h, cp))?;
        for plane in counts.chunks_mut(hw) {
            let total: f32 = plane.iter().map(|d| 1.0 + d).sum();
            for d in plane.iter_mut() {
                *d = hw as f32 * (1.0 + *d) / total;
            }
        }
        let density =
            Tensor::from_vec(counts, (3, b_n * k_n, h, h, 1), &Device::Cpu)?.to_dtype(dtype)?;
        let mut encoded = Vec::with_capacity(3);
        for (i, enc) in self.encoders.iter().enumerate() {
            let x = Tensor::cat(&[&pooled.get(i)?, &density.get(i)?], 3)?;
            encoded.push(enc.forward(&x)?);
        }
        Ok(EncodedPlanes {
            planes: Tensor::cat(&encoded, 0)?,
            frames,
        })
    }

    /// The global context f_G `(Q, C_G)` of query points given per cloud.
    pub fn query(
        &self,
        planes: &EncodedPlanes,
        queries: &[&[Point3]],
        dtype: DType,
    ) -> Result<Tensor> {
        let (b_n, k_n) = (queries.len(), self.k());
        let total: usize = queries.iter().map(|q| q.len()).sum();
        let per_query = 3 * k_n;
        let mut uv = vec![0f32; total * per_query * 2];
        let mut plane_of = vec![0u32; total * per_query];
        let mut start = 0;
        for (b, qs) in queries.iter().enumerate() {
            let uv_seg = &mut uv[start * per_query * 2..(start + qs.len()) * per_query * 2];
            let po_seg = &mut plane_of[start * per_query..(start + qs.len()) * per_query];
            uv_seg
                .par_chunks_mut(per_query * 2)
                .zip(po_seg.par_chunks_mut(per_query))
                .zip(qs.par_iter())
                .for_each(|((uv_out, po_out), p)| {
                    for (k, rot) in self.rotations.iter().enumerate() {
                        let n = planes.frames[b].normalise(p, rot);
                        for (i, &(a, c)) in PLANE_AXES.iter().enumerate() {
                            let s = k * 3 + i;
                            uv_out[2 * s] = n[a];
                            uv_out[2 * s + 1] = n[c];
                            po_out[s] = ((i * b_n + b) * k_n + k) as u32;
                        }
                    }
                });
            start += qs.len();
        }
        let uv = Tensor::from_vec(uv, (total, 3 * k_n, 2), &Device::Cpu)?.to_dtype(dtype)?;
        // Ẽ1's first layer is linear in the concatenated samples, and sampling
        // is linear in the planes, so W1·[f_0; f_1; f_2] = Σ_i BI(P_i·W1_i): project
        // each plane by its block of W1 (3·B·K·H·W rows instead of K·Q) and
        // let the op sum a group's three samples. Same function up to float
        // rounding.
        let first = &self.fuse_group.layers[0];
        let (n_planes, h, w, ct) = planes.planes.dims4()?;
        let per = n_planes / 3;
        // The bias rides on plane 0's projection (each sample's bilinear
        // weights sum to 1), and the op applies the ReLU.
        let c1 = first.weight.dim(1)?;
        let no_bias = first.bias.zeros_like()?;
        let mut projected = Vec::with_capacity(3);
        for i in 0..3 {
            let block = planes
                .planes
                .narrow(0, i * per, per)?
                .reshape((per * h * w, ct))?;
            let bias = if i == 0 { &first.bias } else { &no_bias };
            projected.push(linear(
                &block,
                &first.weight.narrow(0, i * ct, ct)?,
                bias,
                Activation::Identity,
            )?);
        }
        let projected = Tensor::cat(&projected, 0)?.reshape((n_planes, h, w, c1))?;
        let hidden = bilinear(&projected, &uv, &Arc::new(plane_of), 3, true)?;
        let per_group = self
            .fuse_group
            .forward_from(&hidden.reshape((total * k_n, c1))?, 1)?;
        let width = per_group.dim(1)?;
        self.fuse_global
            .forward(&per_group.reshape((total, k_n * width))?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Scalar-first quaternion to matrix, written out (the standard formula;
    /// the paper prints its transpose).
    fn matrix(w: f64, x: f64, y: f64, z: f64) -> [[f64; 3]; 3] {
        [
            [
                1.0 - 2.0 * (y * y + z * z),
                2.0 * (x * y - w * z),
                2.0 * (x * z + w * y),
            ],
            [
                2.0 * (x * y + w * z),
                1.0 - 2.0 * (x * x + z * z),
                2.0 * (y * z - w * x),
            ],
            [
                2.0 * (x * z - w * y),
                2.0 * (y * z + w * x),
                1.0 - 2.0 * (x * x + y * y),
            ],
        ]
    }

    #[test]
    fn group_rotations_are_proper_and_follow_slerp() {
        let rots = group_rotations(3);
        let phi = std::f64::consts::FRAC_PI_2; // arccos(q1·q2) with q1·q2 = 0
        let s = 1.0 / 3f64.sqrt();
        for (i, r) in rots.iter().enumerate() {
            assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-5);
            assert!((r.determinant() - 1.0).abs() < 1e-5);
            let t = i as f64 / 2.0;
            let (a, b) = (
                ((1.0 - t) * phi).sin() / phi.sin(),
                (t * phi).sin() / phi.sin(),
            );
            let m = matrix(a, b * s, b * s, b * s);
            for (row, mrow) in m.iter().enumerate() {
                for (col, &v) in mrow.iter().enumerate() {
                    assert!(
                        (f64::from(r[(row, col)]) - v).abs() < 1e-5,
                        "group {i} ({row},{col})"
                    );
                }
            }
        }
        // Endpoints: identity and the 180° turn about (1,1,1)/√3; the middle is 90°.
        assert!((rots[0] - Matrix3::identity()).norm() < 1e-6);
        let angle = |r: &Matrix3| {
            ((r.trace() - 1.0) / 2.0)
                .clamp(-1.0, 1.0)
                .acos()
                .to_degrees()
        };
        assert!((angle(&rots[1]) - 90.0).abs() < 1e-3);
        assert!((angle(&rots[2]) - 180.0).abs() < 1e-2);
        assert_eq!(group_rotations(1), vec![Matrix3::identity()]);
    }
}
