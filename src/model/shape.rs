//! Grasp-region features.
//!
//! Full variant (paper §3.4): in each grasp cylinder, the predicted-occupied
//! query voxels (p ≥ threshold) in gripper-frame coordinates divided by r go
//! through four PointNet++ set-abstraction layers; the query features of a few
//! of those voxels are max-pooled beside them. Selection rule, deterministic:
//! the occupied voxels of the cylinder (thinned to every k-th in key order
//! when more than 4 × `shape_points`, which bounds the FPS cost), FPS-ordered
//! from the first, the first `shape_points` kept and the list repeated
//! cyclically when shorter. With no occupied voxel the cylinder's query voxels by descending
//! probability stand in; with no query voxel in the cylinder at all (possible
//! after refinement turns it) the query voxel nearest the grasp point does.
//! Set-abstraction centres are the first `centres` points of the previous
//! layer (a prefix of an FPS order is itself an FPS), neighbours the first
//! hits within the radius in that order, padded with the first hit. With
//! `group_all_at_origin` the last layer's one centre is the region origin
//! instead (PointNet++'s group-all layer), so its input carries the shape's
//! position in the gripper frame. The key
//! points are the first `key_points` of the selection (the paper samples them
//! at random; an FPS prefix is spread the same way and needs no RNG).
//!
//! `no_occupancy` (spec §2.5): GSNet's crop groups the grasp points among
//! themselves: the first `crop_neighbours` grasp points of the same cloud in
//! the cylinder (index order, padded with the first hit), each as (q / r) ⊕
//! its embedding, through a shared MLP and a max over the group.

use candle_core::{DType, Device, Result, Tensor};
use rayon::prelude::*;

use super::config::SetAbstraction;
use super::params::{Builder, Mlp};
use super::region::{Cylinder, QueryVoxels};
use super::scatter_max::group_max;
use crate::geometry::fps::farthest_point_sampling;
use crate::geometry::{Matrix3, Point3};

/// FPS runs over at most this many times `shape_points` occupied voxels.
const THIN_FACTOR: usize = 4;

/// Selected shape points of every grasp region: local coordinates
/// (`regions × shape_points`) and the global query rows of the key points
/// (`regions × key_points`).
#[derive(Clone, Debug, Default)]
pub struct ShapeSelection {
    pub local: Vec<Point3>,
    pub key_rows: Vec<u32>,
}

/// Selects the shape points of the regions of one cloud and appends them.
#[allow(clippy::too_many_arguments)]
pub fn select_shape_points(
    sel: &mut ShapeSelection,
    queries: &QueryVoxels,
    probability: &[f32],
    row_offset: u32,
    grasp_points: &[Point3],
    rotations: &[Matrix3],
    cyl: &Cylinder,
    threshold: f32,
    shape_points: usize,
    key_points: usize,
) {
    // Regions are independent: select them in parallel, append in order.
    let per_region: Vec<(Vec<Point3>, Vec<u32>)> = grasp_points
        .par_iter()
        .zip(rotations.par_iter())
        .map(|(g, rot)| {
            let mut inside = Vec::new();
            queries.in_cylinder(g, rot, cyl, &mut inside);
            let occupied: Vec<u32> = inside
                .iter()
                .copied()
                .filter(|&r| probability[r as usize] >= threshold)
                .collect();
            let mut chosen_rows = Vec::with_capacity(shape_points);
            if !occupied.is_empty() {
                // Bound FPS work: thin large sets to every k-th voxel in key
                // order (a uniform stride over a sorted grid stays spread).
                let stride = occupied.len().div_ceil(THIN_FACTOR * shape_points).max(1);
                let thinned: Vec<u32> = occupied.iter().copied().step_by(stride).collect();
                chosen_rows = farthest_point_sampling(&queries.centres, &thinned, shape_points, 0);
            } else if !inside.is_empty() {
                let mut by_prob = inside;
                by_prob.sort_by(|&a, &b| {
                    probability[b as usize]
                        .total_cmp(&probability[a as usize])
                        .then(a.cmp(&b))
                });
                by_prob.truncate(shape_points);
                chosen_rows = by_prob;
            } else if let Some(r) = queries.nearest(g) {
                chosen_rows.push(r);
            }
            let rt = rot.transpose();
            let mut local = Vec::with_capacity(shape_points);
            let mut keys = Vec::with_capacity(key_points);
            for j in 0..shape_points {
                let (p, row) = match chosen_rows.get(j % chosen_rows.len().max(1)) {
                    Some(&r) => (
                        Point3::from(rt * (queries.centres[r as usize] - g) / cyl.radius),
                        r + row_offset,
                    ),
                    // No query voxel in the whole cloud: a zero point with row 0
                    // (the caller guarantees at least one query voxel per cloud).
                    None => (Point3::origin(), row_offset),
                };
                local.push(p);
                if j < key_points {
                    keys.push(row);
                }
            }
            (local, keys)
        })
        .collect();
    for (local, keys) in per_region {
        sel.local.extend(local);
        sel.key_rows.extend(keys);
    }
}

/// Four set-abstraction layers over each region's shape points.
#[derive(Clone, Debug)]
pub struct ShapeEncoder {
    pub layers: Vec<Mlp>,
    spec: Vec<SetAbstraction>,
    group_all_at_origin: bool,
}

impl ShapeEncoder {
    pub fn new(b: &Builder, spec: &[SetAbstraction], group_all_at_origin: bool) -> Result<Self> {
        let mut layers = Vec::with_capacity(spec.len());
        let mut c = 0;
        for (i, l) in spec.iter().enumerate() {
            layers.push(Mlp::new(
                &b.pp(format!("sa{}", i + 1)),
                3 + c,
                &l.mlp,
                true,
            )?);
            c = *l.mlp.last().unwrap_or(&0);
        }
        Ok(Self {
            layers,
            spec: spec.to_vec(),
            group_all_at_origin,
        })
    }

    /// `local` holds `regions × n0` points; returns `(regions, C_S)`.
    pub fn forward(&self, local: &[Point3], n0: usize, dtype: DType) -> Result<Tensor> {
        let regions = local.len() / n0.max(1);
        let mut points: Vec<Point3> = local.to_vec();
        let mut n = n0;
        let mut features: Option<Tensor> = None;
        let last = self.layers.len().saturating_sub(1);
        for (layer, (mlp, l)) in self.layers.iter().zip(&self.spec).enumerate() {
            let at_origin = self.group_all_at_origin && layer == last;
            let m = l.centres.min(n);
            let k = l.neighbours;
            let r2 = l.radius * l.radius;
            let mut idx = Vec::with_capacity(regions * m * k);
            let mut rel = Vec::with_capacity(regions * m * k * 3);
            let mut centres = Vec::with_capacity(regions * m);
            let mut hits = Vec::with_capacity(k);
            let origin = [Point3::origin()];
            for s in 0..regions {
                let pts = &points[s * n..(s + 1) * n];
                let layer_centres = if at_origin { &origin[..] } else { &pts[..m] };
                for c in layer_centres {
                    hits.clear();
                    if at_origin {
                        // Group-all: every point, whatever its distance.
                        hits.extend(0..k.min(n));
                    } else {
                        for (i, p) in pts.iter().enumerate() {
                            if (p - c).norm_squared() <= r2 {
                                hits.push(i);
                                if hits.len() == k {
                                    break;
                                }
                            }
                        }
                    }
                    for j in 0..k {
                        let i = hits.get(j).copied().unwrap_or(hits[0]);
                        idx.push((s * n + i) as u32);
                        let d = (pts[i] - c) / l.radius;
                        rel.extend_from_slice(&[d.x, d.y, d.z]);
                    }
                    centres.push(*c);
                }
            }
            let rel = Tensor::from_vec(rel, (regions * m * k, 3), &Device::Cpu)?.to_dtype(dtype)?;
            let input = match &features {
                Some(f) => {
                    let idx = Tensor::from_vec(idx, regions * m * k, &Device::Cpu)?;
                    Tensor::cat(&[&rel, &f.index_select(&idx, 0)?], 1)?
                }
                None => rel,
            };
            features = Some(group_max(&mlp.forward(&input)?, k)?);
            points = centres;
            n = m;
        }
        let f = features.expect("four layers");
        let c = f.dim(1)?;
        // The last layer has one centre per region.
        f.reshape((regions, n * c))
    }
}

/// For `no_occupancy`: the grouping of grasp points among themselves. Returns
/// global grasp-point rows (`S × k`) and (q / r) per member.
pub fn crop_grasp_points(
    grasp_points: &[&[Point3]],
    rotations: &[Matrix3],
    cyl: &Cylinder,
    k: usize,
) -> (Vec<u32>, Vec<f32>) {
    let total: usize = grasp_points.iter().map(|g| g.len()).sum();
    let mut idx = Vec::with_capacity(total * k);
    let mut rel = Vec::with_capacity(total * k * 3);
    let mut offset = 0;
    let mut hits = Vec::with_capacity(k);
    let mut row = 0;
    for pts in grasp_points {
        for g in pts.iter() {
            let rt = rotations[row].transpose();
            row += 1;
            hits.clear();
            for (j, p) in pts.iter().enumerate() {
                let q = rt * (p - g);
                if q.y * q.y + q.z * q.z < cyl.radius * cyl.radius && q.x > cyl.min && q.x < cyl.max
                {
                    hits.push((j, q / cyl.radius));
                    if hits.len() == k {
                        break;
                    }
                }
            }
            // g itself (q = 0) is a member whenever d_min < 0 < d_max; keep it
            // as the group of last resort otherwise.
            if hits.is_empty() {
                hits.push((row - 1 - offset, crate::geometry::Vector3::zeros()));
            }
            for s in 0..k {
                let (j, q) = hits.get(s).copied().unwrap_or(hits[0]);
                idx.push((offset + j) as u32);
                rel.extend_from_slice(&[q.x, q.y, q.z]);
            }
        }
        offset += pts.len();
    }
    (idx, rel)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::config::Config;
    use crate::model::params::Builder;

    /// How far the encoder's output for one region moves when the region is
    /// shifted relative to the grasp point (largest element difference).
    fn shift_response(group_all_at_origin: bool) -> Result<f32> {
        let config = Config::tiny();
        let encoder = ShapeEncoder::new(
            &Builder::new(4, DType::F32),
            &config.set_abstraction,
            group_all_at_origin,
        )?;
        let n = config.shape_points;
        let region: Vec<Point3> = (0..n)
            .map(|i| {
                let t = i as f32 / n as f32;
                Point3::new(0.3 * t, (7.0 * t).sin() * 0.4, (5.0 * t).cos() * 0.3)
            })
            .collect();
        let offset = crate::geometry::Vector3::new(0.2, -0.3, 0.1);
        let shifted: Vec<Point3> = region.iter().map(|p| p + offset).collect();
        let out = |pts: &[Point3]| -> Result<Vec<f32>> {
            encoder
                .forward(pts, n, DType::F32)?
                .flatten_all()?
                .to_vec1()
        };
        let (a, b) = (out(&region)?, out(&shifted)?);
        Ok(a.iter()
            .zip(&b)
            .map(|(x, y)| (x - y).abs())
            .fold(0f32, f32::max))
    }

    #[test]
    fn group_all_at_origin_sees_where_the_shape_lies_in_the_gripper_frame() -> Result<()> {
        // Centred on its own points, the encoder cannot tell a shape from the
        // same shape moved relative to the grasp point.
        let blind = shift_response(false)?;
        assert!(blind < 1e-5, "differs by {blind}");
        // Grouped about the origin, it can.
        let seeing = shift_response(true)?;
        assert!(seeing > 1e-3, "differs by only {seeing}");
        Ok(())
    }
}
