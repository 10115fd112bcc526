//! Voxel hashing: integer keys `floor(xyz / v)` (floor, never truncation, so
//! voxels straddling 0 stay distinct; graspnet-spec §2.1) and voxel
//! downsampling to per-voxel centroids (the MFCD preprocessing of spec §4).

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

use super::Point3;

/// Integer voxel coordinates.
pub type VoxelKey = [i32; 3];

/// The voxel holding `p` for edge length `voxel` (m): `floor(p / voxel)`.
#[inline]
pub fn voxel_key(p: &Point3, voxel: f32) -> VoxelKey {
    [
        (p.x / voxel).floor() as i32,
        (p.y / voxel).floor() as i32,
        (p.z / voxel).floor() as i32,
    ]
}

/// The centre of voxel `key` for edge length `voxel`.
#[inline]
pub fn voxel_centre(key: VoxelKey, voxel: f32) -> Point3 {
    Point3::new(
        (key[0] as f32 + 0.5) * voxel,
        (key[1] as f32 + 0.5) * voxel,
        (key[2] as f32 + 0.5) * voxel,
    )
}

/// A cheap, deterministic hasher for voxel keys (std's SipHash is several
/// times slower here, and the keys are not attacker controlled). Each word
/// goes through a full 64×64→128-bit multiply with the halves folded, so
/// every key bit reaches the low hash bits hashbrown picks buckets from (a
/// plain wrapping multiply left them depending on the low key bits alone:
/// every voxel of one z-layer of a packed key probed one bucket chain).
/// `[i32; 3]` keys arrive as 12 bytes and are hashed 8 bytes at a time.
#[derive(Default, Clone, Copy)]
pub struct VoxelHasher(u64);

impl Hasher for VoxelHasher {
    #[inline]
    fn finish(&self) -> u64 {
        self.0
    }
    #[inline]
    fn write(&mut self, bytes: &[u8]) {
        let mut words = bytes.chunks_exact(8);
        for word in &mut words {
            self.write_u64(u64::from_le_bytes(word.try_into().expect("8 bytes")));
        }
        let rest = words.remainder();
        if !rest.is_empty() {
            let mut last = [0u8; 8];
            last[..rest.len()].copy_from_slice(rest);
            self.write_u64(u64::from_le_bytes(last));
        }
    }
    #[inline]
    fn write_i32(&mut self, i: i32) {
        self.write_u64(i as u32 as u64);
    }
    #[inline]
    fn write_u64(&mut self, i: u64) {
        let p = u128::from(self.0.rotate_left(5) ^ i) * 0x9E37_79B9_7F4A_7C15_u128;
        self.0 = (p as u64) ^ ((p >> 64) as u64);
    }
    #[inline]
    fn write_usize(&mut self, i: usize) {
        self.write_u64(i as u64);
    }
}

/// A hash map keyed by voxel coordinates.
pub type VoxelMap<V> = HashMap<VoxelKey, V, BuildHasherDefault<VoxelHasher>>;

/// Downsamples `points` to one centroid per occupied voxel of edge `voxel`.
/// The output order is the order in which voxels are first seen, so the result
/// is deterministic for a given input.
pub fn voxel_downsample(points: &[Point3], voxel: f32) -> Vec<Point3> {
    let mut slot_of: VoxelMap<usize> = VoxelMap::default();
    let mut sums: Vec<(nalgebra::Vector3<f64>, u32)> = Vec::new();
    for p in points {
        let slot = *slot_of.entry(voxel_key(p, voxel)).or_insert_with(|| {
            sums.push((nalgebra::Vector3::zeros(), 0));
            sums.len() - 1
        });
        sums[slot].0 += p.coords.cast::<f64>();
        sums[slot].1 += 1;
    }
    sums.into_iter()
        .map(|(sum, n)| Point3::from((sum / f64::from(n)).cast::<f32>()))
        .collect()
}

/// The distinct voxels occupied by `points`, in first-seen order.
pub fn occupied_voxels(points: &[Point3], voxel: f32) -> Vec<VoxelKey> {
    let mut seen: VoxelMap<()> = VoxelMap::default();
    points
        .iter()
        .map(|p| voxel_key(p, voxel))
        .filter(|k| seen.insert(*k, ()).is_none())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_floor_across_zero() {
        assert_eq!(
            voxel_key(&Point3::new(-0.001, 0.001, 0.0), 0.01),
            [-1, 0, 0]
        );
        assert_eq!(
            voxel_key(&Point3::new(0.0199, -0.0101, 0.05), 0.01),
            [1, -2, 5]
        );
    }

    #[test]
    fn downsample_gives_centroids_per_voxel() {
        let pts = [
            Point3::new(0.001, 0.001, 0.001),
            Point3::new(0.003, 0.005, 0.001),
            Point3::new(-0.002, 0.0, 0.0),
        ];
        let out = voxel_downsample(&pts, 0.01);
        assert_eq!(out.len(), 2);
        assert!((out[0] - Point3::new(0.002, 0.003, 0.001)).norm() < 1e-6);
        assert!((out[1] - pts[2]).norm() < 1e-7);
        assert_eq!(occupied_voxels(&pts, 0.01), vec![[0, 0, 0], [-1, 0, 0]]);
    }
}
