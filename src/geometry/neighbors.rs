//! A uniform-grid spatial hash over a fixed point set: radius queries, box
//! queries and exact nearest-neighbour search.
//!
//! Why a grid and not a k-d tree: every query in this project has a natural
//! length scale (a 0.05 m gripper, a 0.01 m voxel, an object's few
//! centimetres), so a grid with a cell near that scale answers in a handful of
//! cell visits, builds in one sort, and stores nothing but a permutation.

use std::ops::ControlFlow;

use super::voxel::{VoxelKey, VoxelMap, voxel_key};
use super::{Point3, Vector3};

/// Points bucketed into cubic cells of edge `cell`.
#[derive(Clone, Debug)]
pub struct PointGrid {
    cell: f32,
    points: Vec<Point3>,
    /// Point indices, grouped by cell.
    order: Vec<u32>,
    /// The points in `order` order (contiguous per cell, for cache-friendly scans).
    sorted: Vec<Point3>,
    /// Cell -> range in `order`.
    cells: CellIndex,
    /// Bounds of the occupied cells (queries clamp to them).
    key_min: VoxelKey,
    key_max: VoxelKey,
}

/// Where each cell's points sit in `order`: a dense CSR array over the
/// occupied bounding box when that is small (the usual case: a table-top
/// scene), a hash map otherwise (sparse, far-flung clouds).
#[derive(Clone, Debug)]
enum CellIndex {
    Dense { dims: [i64; 3], starts: Vec<u32> },
    Hashed(VoxelMap<(u32, u32)>),
}

impl PointGrid {
    /// Buckets `points` into cells of edge `cell` (m). `cell` must be positive
    /// and finite; a non-positive or non-finite value is replaced by 1 cm.
    pub fn new(points: Vec<Point3>, cell: f32) -> Self {
        let cell = if cell.is_finite() && cell > 0.0 {
            cell
        } else {
            0.01
        };
        let keys: Vec<VoxelKey> = points.iter().map(|p| voxel_key(p, cell)).collect();
        let mut key_min = [i32::MAX; 3];
        let mut key_max = [i32::MIN; 3];
        for k in &keys {
            for a in 0..3 {
                key_min[a] = key_min[a].min(k[a]);
                key_max[a] = key_max[a].max(k[a]);
            }
        }
        let dims = [0, 1, 2].map(|a| (i64::from(key_max[a]) - i64::from(key_min[a]) + 1).max(0));
        let num_cells = dims[0].saturating_mul(dims[1]).saturating_mul(dims[2]);
        let dense_limit = 4 * points.len() as i64 + (1 << 16);
        let (order, cells) = if !points.is_empty() && num_cells <= dense_limit {
            // Counting sort by linear cell index.
            let linear = |k: &VoxelKey| {
                let r = [0, 1, 2].map(|a| i64::from(k[a]) - i64::from(key_min[a]));
                ((r[0] * dims[1] + r[1]) * dims[2] + r[2]) as usize
            };
            let mut starts = vec![0u32; num_cells as usize + 1];
            for k in &keys {
                starts[linear(k) + 1] += 1;
            }
            for c in 0..num_cells as usize {
                starts[c + 1] += starts[c];
            }
            let mut fill = starts.clone();
            let mut order = vec![0u32; points.len()];
            for (i, k) in keys.iter().enumerate() {
                let c = linear(k);
                order[fill[c] as usize] = i as u32;
                fill[c] += 1;
            }
            (order, CellIndex::Dense { dims, starts })
        } else {
            let mut keyed: Vec<(VoxelKey, u32)> = keys
                .iter()
                .enumerate()
                .map(|(i, k)| (*k, i as u32))
                .collect();
            keyed.sort_unstable();
            let mut ranges = VoxelMap::default();
            let mut start = 0usize;
            while start < keyed.len() {
                let key = keyed[start].0;
                let mut end = start + 1;
                while end < keyed.len() && keyed[end].0 == key {
                    end += 1;
                }
                ranges.insert(key, (start as u32, end as u32));
                start = end;
            }
            (
                keyed.into_iter().map(|(_, i)| i).collect(),
                CellIndex::Hashed(ranges),
            )
        };
        let sorted = order.iter().map(|&i| points[i as usize]).collect();
        Self {
            cell,
            points,
            order,
            sorted,
            cells,
            key_min,
            key_max,
        }
    }

    /// The range in `order` / `sorted` of the cells `(x, y, z0..=z1)` (one
    /// contiguous run in the dense index; the hashed index only answers
    /// single cells, `z0 == z1`).
    #[inline]
    fn run(&self, x: i32, y: i32, z0: i32, z1: i32) -> (usize, usize) {
        match &self.cells {
            CellIndex::Dense { dims, starts } => {
                let (rx, ry) = (
                    i64::from(x - self.key_min[0]),
                    i64::from(y - self.key_min[1]),
                );
                let (rz0, rz1) = (
                    i64::from(z0 - self.key_min[2]),
                    i64::from(z1 - self.key_min[2]),
                );
                if rx < 0
                    || rx >= dims[0]
                    || ry < 0
                    || ry >= dims[1]
                    || rz0 > rz1
                    || rz1 < 0
                    || rz0 >= dims[2]
                {
                    return (0, 0);
                }
                let base = (rx * dims[1] + ry) * dims[2];
                let (c0, c1) = (base + rz0.max(0), base + rz1.min(dims[2] - 1));
                (
                    starts[c0 as usize] as usize,
                    starts[c1 as usize + 1] as usize,
                )
            }
            CellIndex::Hashed(map) => {
                debug_assert_eq!(z0, z1);
                map.get(&[x, y, z0])
                    .map_or((0, 0), |&(s, e)| (s as usize, e as usize))
            }
        }
    }

    /// The point indices of cell `key` (empty outside the occupied box).
    #[inline]
    fn cell_members(&self, key: VoxelKey) -> &[u32] {
        let (s, e) = self.run(key[0], key[1], key[2], key[2]);
        &self.order[s..e]
    }

    /// The indexed points, in their original order.
    pub fn points(&self) -> &[Point3] {
        &self.points
    }

    /// Number of indexed points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether no point is indexed.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Cell edge (m).
    pub fn cell(&self) -> f32 {
        self.cell
    }

    /// Calls `visit(index, point)` for every point inside the axis-aligned box
    /// `[lo, hi]` (inclusive bounds; callers apply their own strict tests).
    pub fn for_each_in_box(&self, lo: &Point3, hi: &Point3, mut visit: impl FnMut(u32, &Point3)) {
        let _ = self.try_for_each_in_box(lo, hi, |i, p| {
            visit(i, p);
            ControlFlow::Continue(())
        });
    }

    /// Like [`Self::for_each_in_box`], stopping as soon as `visit` breaks.
    pub fn try_for_each_in_box(
        &self,
        lo: &Point3,
        hi: &Point3,
        mut visit: impl FnMut(u32, &Point3) -> ControlFlow<()>,
    ) -> ControlFlow<()> {
        if self.points.is_empty() {
            return ControlFlow::Continue(());
        }
        let (klo, khi) = (voxel_key(lo, self.cell), voxel_key(hi, self.cell));
        let klo = [0, 1, 2].map(|a| klo[a].max(self.key_min[a]));
        let khi = [0, 1, 2].map(|a| khi[a].min(self.key_max[a]));
        let dense = matches!(self.cells, CellIndex::Dense { .. });
        let mut scan = |(s, e): (usize, usize)| {
            for k in s..e {
                let p = &self.sorted[k];
                if lo.x <= p.x
                    && p.x <= hi.x
                    && lo.y <= p.y
                    && p.y <= hi.y
                    && lo.z <= p.z
                    && p.z <= hi.z
                {
                    visit(self.order[k], p)?;
                }
            }
            ControlFlow::Continue(())
        };
        for x in klo[0]..=khi[0] {
            for y in klo[1]..=khi[1] {
                if dense {
                    scan(self.run(x, y, klo[2], khi[2]))?;
                } else {
                    for z in klo[2]..=khi[2] {
                        scan(self.run(x, y, z, z))?;
                    }
                }
            }
        }
        ControlFlow::Continue(())
    }

    /// Calls `visit(index, squared_distance)` for every point with
    /// `|p - centre| <= radius`.
    pub fn for_each_within(&self, centre: &Point3, radius: f32, mut visit: impl FnMut(u32, f32)) {
        let r = Vector3::repeat(radius);
        let r2 = radius * radius;
        self.for_each_in_box(&(centre - r), &(centre + r), |i, p| {
            let d2 = (p - centre).norm_squared();
            if d2 <= r2 {
                visit(i, d2);
            }
        });
    }

    /// Indices of the points within `radius` of `centre`, appended to `out`
    /// (cleared first), in grid order.
    pub fn within_radius(&self, centre: &Point3, radius: f32, out: &mut Vec<u32>) {
        out.clear();
        self.for_each_within(centre, radius, |i, _| out.push(i));
    }

    /// The nearest indexed point to `query` and its distance, searching
    /// shells of cells outward; `None` only when the grid is empty. Ties go
    /// to the lower index.
    pub fn nearest(&self, query: &Point3) -> Option<(u32, f32)> {
        self.nearest_within(query, f32::INFINITY)
    }

    /// Like [`Self::nearest`] but ignores points farther than `max_distance`.
    pub fn nearest_within(&self, query: &Point3, max_distance: f32) -> Option<(u32, f32)> {
        if self.points.is_empty() {
            return None;
        }
        let q = voxel_key(query, self.cell);
        // Shells beyond this ring cannot hold any occupied cell.
        let max_ring = (0..3)
            .map(|a| {
                (q[a] - self.key_min[a])
                    .abs()
                    .max((self.key_max[a] - q[a]).abs())
            })
            .max()
            .unwrap_or(0);
        let mut best: Option<(u32, f32)> = None;
        let max_d2 = max_distance * max_distance;
        for ring in 0..=max_ring {
            // Every point in ring `ring` is at least (ring - 1) * cell away.
            let ring_floor = (ring - 1).max(0) as f32 * self.cell;
            let bound = best.map_or(max_d2, |(_, d2)| d2.min(max_d2));
            if ring_floor * ring_floor > bound {
                break;
            }
            self.visit_ring(q, ring, |i| {
                let d2 = (self.points[i as usize] - query).norm_squared();
                let better = match best {
                    None => d2 <= max_d2,
                    Some((bi, bd2)) => d2 < bd2 || (d2 == bd2 && i < bi),
                };
                if better {
                    best = Some((i, d2));
                }
            });
        }
        best.map(|(i, d2)| (i, d2.sqrt()))
    }

    /// Visits the points of every cell whose Chebyshev distance to `q` is `ring`.
    fn visit_ring(&self, q: VoxelKey, ring: i32, mut visit: impl FnMut(u32)) {
        for dx in -ring..=ring {
            for dy in -ring..=ring {
                let on_face = dx.abs() == ring || dy.abs() == ring;
                for dz in -ring..=ring {
                    if !on_face && dz.abs() != ring {
                        continue;
                    }
                    for &i in self.cell_members([q[0] + dx, q[1] + dy, q[2] + dz]) {
                        visit(i);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;

    fn random_points(n: usize, seed: u64) -> Vec<Point3> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                Point3::new(
                    rng.random_range(-0.2..0.2),
                    rng.random_range(-0.2..0.2),
                    rng.random_range(0.3..0.6),
                )
            })
            .collect()
    }

    #[test]
    fn nearest_matches_brute_force() {
        let pts = random_points(2000, 1);
        let grid = PointGrid::new(pts.clone(), 0.01);
        for q in random_points(200, 2)
            .iter()
            .chain([Point3::new(1.0, 1.0, -1.0)].iter())
        {
            let brute = pts
                .iter()
                .enumerate()
                .map(|(i, p)| (i as u32, (p - q).norm()))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap();
            let (i, d) = grid.nearest(q).unwrap();
            assert_eq!(i, brute.0, "query {q}");
            assert!((d - brute.1).abs() < 1e-6);
        }
        assert!(
            grid.nearest_within(&Point3::new(1.0, 1.0, -1.0), 0.1)
                .is_none()
        );
    }

    #[test]
    fn radius_query_matches_brute_force() {
        let pts = random_points(3000, 3);
        let grid = PointGrid::new(pts.clone(), 0.02);
        let mut out = Vec::new();
        for q in random_points(50, 4) {
            grid.within_radius(&q, 0.05, &mut out);
            out.sort_unstable();
            let brute: Vec<u32> = (0..pts.len() as u32)
                .filter(|&i| (pts[i as usize] - q).norm_squared() <= 0.05 * 0.05)
                .collect();
            assert_eq!(out, brute);
        }
        assert!(
            PointGrid::new(Vec::new(), 0.01)
                .nearest(&Point3::origin())
                .is_none()
        );
    }
}
