//! Grasp cylinders and the local occupancy region (paper §3.1).
//!
//! The cylinder of a grasp point g with rotation R (column 0 = approach) holds
//! the points p whose gripper-frame coordinates q = Rᵀ(p − g) satisfy
//! q_y² + q_z² ≤ r² and d_min ≤ q_x ≤ d_max (the paper's closed set; its local
//! notation puts the approach on z, the API on x). The local region of a cloud
//! is the union of its grasp points' cylinders, voxelised at v: the query
//! voxels are the cells (floor(p / v) grid) whose centres fall in some
//! cylinder, in sorted key order. Keys go through `sparse::pack_key`, so cell
//! coordinates must lie within ±2^17 cells (±1.3 km at 1 cm; the backbone
//! rejects clouds beyond ±500 m).

use crate::geometry::{Matrix3, Point3, Vector3};

use rayon::prelude::*;

use super::sparse::{SiteMap, pack_key, unpack_key};
use crate::geometry::voxel::{voxel_centre, voxel_key};

/// The cylinder's radius and axial range (m).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Cylinder {
    pub radius: f32,
    pub min: f32,
    pub max: f32,
}

impl Cylinder {
    /// Whether gripper-frame coordinates `q` lie inside.
    pub fn contains_local(&self, q: &Vector3) -> bool {
        q.y * q.y + q.z * q.z <= self.radius * self.radius && q.x >= self.min && q.x <= self.max
    }

    /// Calls `f(key)` for every grid cell of edge `v` whose centre lies in
    /// the cylinder placed at `centre` with rotation `rot`.
    pub fn for_each_cell(
        &self,
        centre: &Point3,
        rot: &Matrix3,
        v: f32,
        mut f: impl FnMut([i32; 3]),
    ) {
        let axis = rot.column(0).into_owned();
        let mid = centre + axis * (0.5 * (self.min + self.max));
        let half_len = 0.5 * (self.max - self.min);
        let ext = Vector3::from_fn(|e, _| {
            axis[e].abs() * half_len + self.radius * (1.0 - axis[e] * axis[e]).max(0.0).sqrt()
        });
        let lo = (mid - ext).map(|c| (c / v).floor() as i32);
        let hi = (mid + ext).map(|c| (c / v).floor() as i32);
        let rt = rot.transpose();
        for i in lo.x..=hi.x {
            for j in lo.y..=hi.y {
                for k in lo.z..=hi.z {
                    let c = Point3::new(
                        (i as f32 + 0.5) * v,
                        (j as f32 + 0.5) * v,
                        (k as f32 + 0.5) * v,
                    );
                    if self.contains_local(&(rt * (c - centre))) {
                        f([i, j, k]);
                    }
                }
            }
        }
    }
}

/// The query voxels of one cloud.
#[derive(Clone, Debug, Default)]
pub struct QueryVoxels {
    pub voxel_size: f32,
    /// Integer cell keys, sorted.
    pub keys: Vec<[i32; 3]>,
    /// Cell centres, same order.
    pub centres: Vec<Point3>,
    /// Packed key (`sparse::pack_key`, batch 0) to row.
    pub index: SiteMap,
}

impl QueryVoxels {
    /// The union of the cylinders at the grasp points, voxelised at `v`.
    pub fn from_cylinders(
        points: &[Point3],
        rotations: &[Matrix3],
        cyl: &Cylinder,
        v: f32,
    ) -> Self {
        // Sorted as packed u64 (same order as the [i32; 3] keys, and several
        // times cheaper to compare than a lexicographic triple).
        let mut packed: Vec<u64> = points
            .par_iter()
            .zip(rotations.par_iter())
            .flat_map_iter(|(p, r)| {
                let mut cells = Vec::new();
                cyl.for_each_cell(p, r, v, |k| cells.push(pack_key(0, k)));
                cells
            })
            .collect();
        packed.par_sort_unstable();
        packed.dedup();
        Self::from_keys(packed.iter().map(|&k| unpack_key(k).1).collect(), v)
    }

    /// Query voxels at the cells containing the given centres (training: a
    /// sampled subset of the region chosen by the caller).
    pub fn from_centres(centres: &[Point3], v: f32) -> Self {
        let mut keys: Vec<[i32; 3]> = centres.iter().map(|c| voxel_key(c, v)).collect();
        keys.sort_unstable();
        keys.dedup();
        Self::from_keys(keys, v)
    }

    fn from_keys(keys: Vec<[i32; 3]>, v: f32) -> Self {
        let centres = keys.iter().map(|&k| voxel_centre(k, v)).collect();
        let mut index = SiteMap::with_capacity_and_hasher(keys.len(), Default::default());
        for (row, &k) in keys.iter().enumerate() {
            index.insert(pack_key(0, k), row as u32);
        }
        Self {
            voxel_size: v,
            keys,
            centres,
            index,
        }
    }

    /// Number of query voxels.
    pub fn len(&self) -> usize {
        self.keys.len()
    }

    /// True when there is no query voxel.
    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }

    /// Rows of the query voxels whose centres lie in the cylinder at
    /// (`centre`, `rot`), in key-enumeration order.
    pub fn in_cylinder(&self, centre: &Point3, rot: &Matrix3, cyl: &Cylinder, out: &mut Vec<u32>) {
        out.clear();
        cyl.for_each_cell(centre, rot, self.voxel_size, |k| {
            if let Some(&row) = self.index.get(&pack_key(0, k)) {
                out.push(row);
            }
        });
    }

    /// Row of the query voxel nearest to `p` (None when empty).
    pub fn nearest(&self, p: &Point3) -> Option<u32> {
        self.centres
            .iter()
            .enumerate()
            .min_by(|a, b| {
                (a.1 - p)
                    .norm_squared()
                    .total_cmp(&(b.1 - p).norm_squared())
            })
            .map(|(i, _)| i as u32)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grasp::views::rotation_from_approach;

    #[test]
    fn cylinder_cells_are_exactly_the_centres_inside() {
        let cyl = Cylinder {
            radius: 0.05,
            min: -0.01,
            max: 0.04,
        };
        let g = Point3::new(0.013, -0.021, 0.4);
        let r = rotation_from_approach(&Vector3::new(0.2, 0.3, 1.0), 0.4);
        let v = 0.01;
        let mut got = Vec::new();
        cyl.for_each_cell(&g, &r, v, |k| got.push(k));
        // Brute force over a generous box.
        let mut expect = Vec::new();
        for i in -20..20 {
            for j in -20..20 {
                for k in 20..60 {
                    let c = Point3::new(
                        (i as f32 + 0.5) * v,
                        (j as f32 + 0.5) * v,
                        (k as f32 + 0.5) * v,
                    );
                    if cyl.contains_local(&(r.transpose() * (c - g))) {
                        expect.push([i, j, k]);
                    }
                }
            }
        }
        got.sort_unstable();
        assert_eq!(got, expect);
        // π r² (d_max − d_min) / v³ ≈ 393 cells.
        assert!((350..440).contains(&got.len()), "{}", got.len());
    }
}
