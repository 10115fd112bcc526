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

use std::collections::HashMap;
use std::hash::BuildHasherDefault;

use super::sparse::{SiteMap, pack_key, unpack_key};
use crate::geometry::voxel::VoxelHasher;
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

    /// The observed occupancy of the query voxels: 1 where a voxel holds a
    /// point of `cloud`, else 0 (what a model without an occupancy head can
    /// know of the region).
    pub fn observed(&self, cloud: &[Point3]) -> Vec<f32> {
        let mut occupied = vec![0.0; self.len()];
        for p in cloud {
            let key = voxel_key(p, self.voxel_size);
            if let Some(&row) = self.index.get(&pack_key(0, key)) {
                occupied[row as usize] = 1.0;
            }
        }
        occupied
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

/// Index of the nearest of `points` to every query (ties: the lowest
/// index), exact for any query. Built for queries that lie within `reach` of
/// some point (query voxels are inside some grasp point's cylinder): points
/// are bucketed in cells of edge > `reach`, so the nearest one lies in the
/// 27 cells around the query's cell whenever the best candidate there is
/// closer than one cell edge; otherwise (never for such queries) the query
/// falls back to a full scan. Consecutive queries in one cell (query voxels
/// come sorted) share one gathered candidate list.
pub fn nearest_points(points: &[Point3], queries: &[Point3], reach: f32) -> Vec<u32> {
    if points.is_empty() {
        return vec![0; queries.len()];
    }
    let cell = reach.max(1e-4) * 1.001;
    let key_of = |p: &Point3| {
        let k =
            [p.x, p.y, p.z].map(|v| ((v / cell).floor() as i64).clamp(-(1 << 16), 1 << 16) as i32);
        (k, pack_key(0, k))
    };
    let mut bucketed: Vec<(u64, u32)> = points
        .iter()
        .enumerate()
        .map(|(i, p)| (key_of(p).1, i as u32))
        .collect();
    bucketed.sort_unstable();
    // Cell key -> its run in `bucketed`.
    let mut cells: HashMap<u64, (u32, u32), BuildHasherDefault<VoxelHasher>> = HashMap::default();
    let mut start = 0;
    while start < bucketed.len() {
        let key = bucketed[start].0;
        let end = start + bucketed[start..].partition_point(|&(k, _)| k == key);
        cells.insert(key, (start as u32, end as u32));
        start = end;
    }
    let cell_range = |key: u64| -> Option<&[(u64, u32)]> {
        let &(s, e) = cells.get(&key)?;
        Some(&bucketed[s as usize..e as usize])
    };
    let best_of = |q: &Point3, cand: &mut dyn Iterator<Item = u32>| -> (u32, f32) {
        let mut best = (u32::MAX, f32::INFINITY);
        for i in cand {
            let d2 = (points[i as usize] - q).norm_squared();
            if d2 < best.1 || (d2 == best.1 && i < best.0) {
                best = (i, d2);
            }
        }
        best
    };
    let mut out = vec![0u32; queries.len()];
    out.par_chunks_mut(512)
        .zip(queries.par_chunks(512))
        .for_each(|(dst, qs)| {
            let mut last_key = None;
            let mut candidates: Vec<u32> = Vec::new();
            for (o, q) in dst.iter_mut().zip(qs) {
                let (k, key) = key_of(q);
                if last_key != Some(key) {
                    last_key = Some(key);
                    candidates.clear();
                    for dx in -1..=1 {
                        for dy in -1..=1 {
                            for dz in -1..=1 {
                                let n = pack_key(0, [k[0] + dx, k[1] + dy, k[2] + dz]);
                                if let Some(run) = cell_range(n) {
                                    candidates.extend(run.iter().map(|&(_, i)| i));
                                }
                            }
                        }
                    }
                }
                let (mut i, d2) = best_of(q, &mut candidates.iter().copied());
                if d2 >= cell * cell {
                    i = best_of(q, &mut (0..points.len() as u32)).0;
                }
                *o = i;
            }
        });
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grasp::views::rotation_from_approach;

    #[test]
    fn observed_marks_the_query_voxels_that_hold_a_cloud_point() {
        let centres = [
            Point3::new(0.005, 0.005, 0.005),
            Point3::new(0.015, 0.005, 0.005),
            Point3::new(-0.005, 0.025, 0.005),
        ];
        let q = QueryVoxels::from_centres(&centres, 0.01);
        // Two points in the first voxel, one in the third, one in no query.
        let cloud = [
            Point3::new(0.001, 0.009, 0.002),
            Point3::new(0.009, 0.001, 0.008),
            Point3::new(-0.009, 0.021, 0.001),
            Point3::new(0.5, 0.5, 0.5),
        ];
        let observed = q.observed(&cloud);
        let by_centre = |c: &Point3| observed[q.index[&pack_key(0, voxel_key(c, 0.01))] as usize];
        assert_eq!(observed.len(), 3);
        assert_eq!(
            centres.iter().map(by_centre).collect::<Vec<_>>(),
            [1.0, 0.0, 1.0]
        );
        assert!(q.observed(&[]).iter().all(|&v| v == 0.0));
    }

    #[test]
    fn nearest_points_match_brute_force() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(61);
        let mut pt = || {
            Point3::new(
                rng.random_range(-0.3..0.3),
                rng.random_range(-0.3..0.3),
                rng.random_range(0.4..0.6),
            )
        };
        let mut points: Vec<Point3> = (0..200).map(|_| pt()).collect();
        // A duplicate point: ties go to the lower index.
        points.push(points[17]);
        let mut queries: Vec<Point3> = (0..3000).map(|_| pt()).collect();
        queries.push(points[17]);
        // Far queries exercise the full-scan fallback.
        queries.push(Point3::new(3.0, -2.0, 1.0));
        queries.sort_by(|a, b| a.x.total_cmp(&b.x));
        let got = nearest_points(&points, &queries, 0.064);
        for (q, &g) in queries.iter().zip(&got) {
            let (mut bi, mut bd) = (0, f32::INFINITY);
            for (i, p) in points.iter().enumerate() {
                let d = (p - q).norm_squared();
                if d < bd {
                    (bi, bd) = (i, d);
                }
            }
            assert_eq!(g as usize, bi, "query {q:?}");
        }
        assert!(nearest_points(&[], &queries, 0.1).iter().all(|&i| i == 0));
    }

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
