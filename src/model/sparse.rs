//! Sparse voxel convolution for the 3D U-Net: voxel hashing, kernel maps and a
//! fused gather–gemm–scatter candle op with a hand-written backward.
//!
//! A voxel key packs (batch, x, y, z) into one `u64`, so clouds in one batch
//! never see each other's voxels. Each U-Net level (tensor stride 2^l) keeps its
//! sorted voxel coordinates; the kernel maps between levels are built once per
//! forward and shared by every layer at that stride:
//! - submanifold k×k×k at a level (output sites = input sites),
//! - stride-2 kernel-2 down (each fine voxel feeds exactly one coarse voxel),
//! - transposed up = the down map with inputs and outputs swapped.
//!
//! [`SparseConv`] computes `out[o] = Σ_k Σ_{(i,o) ∈ map_k} x[i] · W_k` by, for
//! each offset k, gathering the input rows, one gemm with `W_k`, and adding
//! the rows into the output. Work is split over output-row ranges, so threads
//! write disjoint rows and the result does not depend on the thread count.
//! Backward: `dX = Σ_k scatter_in(gather_out(dY) · W_kᵀ)` (the same kernel on
//! the transposed map) and `dW_k = X_kᵀ · dY_k`, one gemm per offset.

use std::collections::HashMap;
use std::hash::BuildHasherDefault;
use std::sync::Arc;

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp2, Layout, Result, Shape, Tensor, WithDType};
use rayon::prelude::*;

use crate::geometry::voxel::VoxelHasher;

use super::kernels::{
    MatRef, Real, contiguous, matmul, same_dtype, split_ranges, to_vec, with_real,
};

/// Hash map from packed voxel key (batch included) to row.
pub type SiteMap = HashMap<u64, u32, BuildHasherDefault<VoxelHasher>>;

const COORD_BITS: u32 = 18;
const COORD_LIMIT: i32 = 1 << (COORD_BITS - 1);
/// Largest batch a voxel key can hold.
pub const MAX_BATCH: usize = 1 << (64 - 3 * COORD_BITS);

/// Packs (batch, x, y, z) into one key; coordinates must lie in ±2^17.
pub fn pack_key(b: u32, c: [i32; 3]) -> u64 {
    let mask = (1u64 << COORD_BITS) - 1;
    let enc = |v: i32| ((v + COORD_LIMIT) as u64) & mask;
    (u64::from(b) << (3 * COORD_BITS))
        | (enc(c[0]) << (2 * COORD_BITS))
        | (enc(c[1]) << COORD_BITS)
        | enc(c[2])
}

/// The inverse of [`pack_key`] for coordinates within ±2^17.
pub fn unpack_key(key: u64) -> (u32, [i32; 3]) {
    let mask = (1u64 << COORD_BITS) - 1;
    let dec = |shift: u32| ((key >> shift) & mask) as i32 - COORD_LIMIT;
    (
        (key >> (3 * COORD_BITS)) as u32,
        [dec(2 * COORD_BITS), dec(COORD_BITS), dec(0)],
    )
}

/// One level of the sparse grid: sorted voxel coordinates and their index.
#[derive(Debug, Clone)]
pub struct VoxelLevel {
    /// (batch, [x, y, z]) per voxel, sorted by packed key.
    pub coords: Vec<(u32, [i32; 3])>,
    /// Packed key to row.
    pub index: SiteMap,
}

impl VoxelLevel {
    fn from_sorted(coords: Vec<(u32, [i32; 3])>) -> Self {
        let mut index = SiteMap::with_capacity_and_hasher(coords.len(), Default::default());
        for (row, &(b, c)) in coords.iter().enumerate() {
            index.insert(pack_key(b, c), row as u32);
        }
        Self { coords, index }
    }

    /// Number of voxels.
    pub fn len(&self) -> usize {
        self.coords.len()
    }

    /// True when the level holds no voxel.
    pub fn is_empty(&self) -> bool {
        self.coords.is_empty()
    }
}

/// Quantises integer voxel coordinates: unique sites of a level and, per input
/// entry, the row of its site.
pub fn unique_sites(entries: &[(u32, [i32; 3])]) -> Result<(VoxelLevel, Vec<u32>)> {
    for &(b, c) in entries {
        if b as usize >= MAX_BATCH || c.iter().any(|v| !(-COORD_LIMIT..COORD_LIMIT).contains(v)) {
            candle_core::bail!("voxel coordinate {c:?} (batch {b}) outside the sparse grid range");
        }
    }
    let mut keys: Vec<(u64, u32)> = entries
        .iter()
        .enumerate()
        .map(|(i, &(b, c))| (pack_key(b, c), i as u32))
        .collect();
    keys.sort_unstable();
    let mut coords = Vec::new();
    let mut site_of = vec![0u32; entries.len()];
    let mut last = None;
    for &(key, i) in &keys {
        if last != Some(key) {
            coords.push(entries[i as usize]);
            last = Some(key);
        }
        site_of[i as usize] = (coords.len() - 1) as u32;
    }
    Ok((VoxelLevel::from_sorted(coords), site_of))
}

/// Coarsens a level by 2 (floor division); returns the coarse level and the
/// kernel-2 stride-2 map from `fine` (inputs) to the coarse level (outputs).
pub fn downsample(fine: &VoxelLevel) -> Result<(VoxelLevel, Arc<KernelMap>)> {
    let coarse_entries: Vec<(u32, [i32; 3])> = fine
        .coords
        .iter()
        .map(|&(b, c)| (b, c.map(|v| v.div_euclid(2))))
        .collect();
    let (coarse, parent) = unique_sites(&coarse_entries)?;
    let mut pairs = vec![Vec::new(); 8];
    for (i, &(_, c)) in fine.coords.iter().enumerate() {
        let k = c
            .iter()
            .fold(0, |acc, v| acc * 2 + v.rem_euclid(2) as usize);
        pairs[k].push((i as u32, parent[i]));
    }
    let map = KernelMap::new(fine.len(), coarse.len(), pairs);
    Ok((coarse, Arc::new(map)))
}

/// The submanifold map of a cubic kernel of odd size `k` at one level.
pub fn submanifold(level: &VoxelLevel, k: usize) -> Arc<KernelMap> {
    let r = (k / 2) as i32;
    let offsets: Vec<[i32; 3]> = (-r..=r)
        .flat_map(|dx| (-r..=r).flat_map(move |dy| (-r..=r).map(move |dz| [dx, dy, dz])))
        .collect();
    let pairs: Vec<Vec<(u32, u32)>> = offsets
        .par_iter()
        .map(|off| {
            let mut list = Vec::new();
            for (o, &(b, c)) in level.coords.iter().enumerate() {
                let n = [c[0] + off[0], c[1] + off[1], c[2] + off[2]];
                if n.iter().any(|v| !(-COORD_LIMIT..COORD_LIMIT).contains(v)) {
                    continue;
                }
                if let Some(&i) = level.index.get(&pack_key(b, n)) {
                    list.push((i, o as u32));
                }
            }
            list
        })
        .collect();
    Arc::new(KernelMap::new(level.len(), level.len(), pairs))
}

/// Per kernel offset, the (input row, output row) pairs, sorted by output
/// row, plus the same pairs transposed (sorted by input row) for backward.
#[derive(Debug, Clone)]
pub struct KernelMap {
    pub n_in: usize,
    pub n_out: usize,
    /// `forward[k]` = pairs (input, output) sorted by output.
    pub forward: Vec<Vec<(u32, u32)>>,
    /// `backward[k]` = pairs (output, input) sorted by input.
    pub backward: Vec<Vec<(u32, u32)>>,
}

impl KernelMap {
    /// Builds a map from per-offset (input, output) pairs.
    pub fn new(n_in: usize, n_out: usize, mut pairs: Vec<Vec<(u32, u32)>>) -> Self {
        for list in &mut pairs {
            list.sort_unstable_by_key(|&(i, o)| (o, i));
        }
        let backward = pairs
            .iter()
            .map(|list| {
                let mut t: Vec<(u32, u32)> = list.iter().map(|&(i, o)| (o, i)).collect();
                t.sort_unstable_by_key(|&(o, i)| (i, o));
                t
            })
            .collect();
        Self {
            n_in,
            n_out,
            forward: pairs,
            backward,
        }
    }

    /// The transposed map (for transposed convolutions): inputs and outputs swap.
    pub fn transposed(&self) -> Self {
        Self {
            n_in: self.n_out,
            n_out: self.n_in,
            forward: self.backward.clone(),
            backward: self.forward.clone(),
        }
    }

    /// Number of kernel offsets.
    pub fn volume(&self) -> usize {
        self.forward.len()
    }

    /// Total (input, output) pairs over all offsets.
    pub fn pair_count(&self) -> usize {
        self.forward.iter().map(Vec::len).sum()
    }
}

/// Gather–gemm–scatter over per-offset pairs sorted by output row:
/// `out[o] += x[i] · W_k` (W_k is `cin × cout`, or `cout × cin` read
/// transposed when `transpose_w`).
fn gather_gemm_scatter<T: Real>(
    x: &[T],
    w: &[T],
    pairs: &[Vec<(u32, u32)>],
    n_out: usize,
    cin: usize,
    cout: usize,
    transpose_w: bool,
) -> Vec<T> {
    let zero = T::from_f64(0.0);
    let mut out = vec![zero; n_out * cout];
    let threads = rayon::current_num_threads();
    let ranges = split_ranges(n_out, threads * 2);
    let mut chunks: Vec<(std::ops::Range<usize>, &mut [T])> = Vec::with_capacity(ranges.len());
    let mut rest = out.as_mut_slice();
    for r in ranges {
        let (head, tail) = rest.split_at_mut(r.len() * cout);
        chunks.push((r, head));
        rest = tail;
    }
    chunks.into_par_iter().for_each(|(range, dst)| {
        let mut gathered: Vec<T> = Vec::new();
        let mut product: Vec<T> = Vec::new();
        for (k, list) in pairs.iter().enumerate() {
            let lo = list.partition_point(|&(_, o)| (o as usize) < range.start);
            let hi = list.partition_point(|&(_, o)| (o as usize) < range.end);
            let part = &list[lo..hi];
            if part.is_empty() {
                continue;
            }
            gathered.clear();
            for &(i, _) in part {
                gathered.extend_from_slice(&x[i as usize * cin..(i as usize + 1) * cin]);
            }
            product.resize(part.len() * cout, zero);
            let wk = &w[k * cin * cout..(k + 1) * cin * cout];
            let rhs = if transpose_w {
                MatRef::transposed(wk, cin)
            } else {
                MatRef::rows(wk, cout)
            };
            matmul(
                &mut product,
                false,
                MatRef::rows(&gathered, cin),
                rhs,
                part.len(),
                cout,
                cin,
            );
            for (row, &(_, o)) in part.iter().enumerate() {
                let d = &mut dst
                    [(o as usize - range.start) * cout..(o as usize - range.start + 1) * cout];
                for (a, &b) in d.iter_mut().zip(&product[row * cout..(row + 1) * cout]) {
                    *a += b;
                }
            }
        }
    });
    out
}

/// `dW_k = X_kᵀ · dY_k` for every offset.
fn weight_grad<T: Real>(x: &[T], grad: &[T], map: &KernelMap, cin: usize, cout: usize) -> Vec<T> {
    let zero = T::from_f64(0.0);
    let mut dw = vec![zero; map.volume() * cin * cout];
    dw.par_chunks_mut(cin * cout)
        .zip(map.forward.par_iter())
        .for_each(|(dwk, list)| {
            if list.is_empty() {
                return;
            }
            let mut xs = Vec::with_capacity(list.len() * cin);
            let mut gs = Vec::with_capacity(list.len() * cout);
            for &(i, o) in list {
                xs.extend_from_slice(&x[i as usize * cin..(i as usize + 1) * cin]);
                gs.extend_from_slice(&grad[o as usize * cout..(o as usize + 1) * cout]);
            }
            matmul(
                dwk,
                false,
                MatRef::transposed(&xs, cin),
                MatRef::rows(&gs, cout),
                cin,
                cout,
                list.len(),
            );
        });
    dw
}

/// The fused sparse convolution: `x (n_in × cin)`, `w (K × cin × cout)` →
/// `(n_out × cout)`, no bias (add it outside, or fold batch norm into it).
#[derive(Clone)]
pub struct SparseConv {
    pub map: Arc<KernelMap>,
}

impl CustomOp2 for SparseConv {
    fn name(&self) -> &'static str {
        "sparse-conv"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (n_in, cin) = l1.shape().dims2()?;
        let (k, cin_w, cout) = l2.shape().dims3()?;
        if n_in != self.map.n_in || cin != cin_w || k != self.map.volume() {
            candle_core::bail!(
                "sparse-conv: input {n_in}×{cin}, weight {k}×{cin_w}×{cout}, map {}→{} with {} offsets",
                self.map.n_in,
                self.map.n_out,
                self.map.volume()
            );
        }
        same_dtype(s1.dtype(), s2.dtype(), "sparse-conv")?;
        with_real!(s1.dtype(), T, {
            let x = contiguous::<T>(s1, l1)?;
            let w = contiguous::<T>(s2, l2)?;
            let out =
                gather_gemm_scatter(x, w, &self.map.forward, self.map.n_out, cin, cout, false);
            Ok((
                T::to_cpu_storage_owned(out),
                Shape::from((self.map.n_out, cout)),
            ))
        })
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (_, cin) = x.dims2()?;
        let (k, _, cout) = w.dims3()?;
        with_real!(x.dtype(), T, {
            let xv = to_vec::<T>(x)?;
            let wv = to_vec::<T>(w)?;
            let gv = to_vec::<T>(grad)?;
            let dx =
                gather_gemm_scatter(&gv, &wv, &self.map.backward, self.map.n_in, cout, cin, true);
            let dw = weight_grad(&xv, &gv, &self.map, cin, cout);
            let dx = Tensor::from_vec(dx, (self.map.n_in, cin), x.device())?;
            let dw = Tensor::from_vec(dw, (k, cin, cout), w.device())?;
            Ok((Some(dx), Some(dw)))
        })
    }
}

/// Applies [`SparseConv`] with `map` to `x` and weight `w`.
pub fn sparse_conv(x: &Tensor, w: &Tensor, map: &Arc<KernelMap>) -> Result<Tensor> {
    x.contiguous()?
        .apply_op2(&w.contiguous()?, SparseConv { map: map.clone() })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::testing::{assert_gradient_of, random_tensor};
    use candle_core::{DType, Device, Var};
    use rand::{Rng, SeedableRng};

    /// A random sparse set of sites in a small dense grid, two batch entries.
    fn random_sites(rng: &mut impl Rng, size: i32, keep: f64) -> Vec<(u32, [i32; 3])> {
        let mut out = Vec::new();
        for b in 0..2 {
            for x in -size..size {
                for y in -size..size {
                    for z in -size..size {
                        if rng.random_bool(keep) {
                            out.push((b, [x, y, z]));
                        }
                    }
                }
            }
        }
        out
    }

    /// The dense reference: scatter the sites into a dense zero-filled grid
    /// (origin at -8), run an ordinary zero-padded 3D correlation over the
    /// whole grid, and read it back at the sites.
    fn dense_submanifold(
        level: &VoxelLevel,
        x: &[f64],
        w: &[f64],
        k: i32,
        cin: usize,
        cout: usize,
    ) -> Vec<f64> {
        const D: i32 = 16;
        let cell = |b: u32, c: [i32; 3]| -> usize {
            (((b as i32 * D + c[0] + 8) * D + c[1] + 8) * D + c[2] + 8) as usize
        };
        let mut grid = vec![0.0; 2 * (D * D * D) as usize * cin];
        for (i, &(b, c)) in level.coords.iter().enumerate() {
            grid[cell(b, c) * cin..(cell(b, c) + 1) * cin]
                .copy_from_slice(&x[i * cin..(i + 1) * cin]);
        }
        let r = k / 2;
        let mut dense = vec![0.0; 2 * (D * D * D) as usize * cout];
        for b in 0..2u32 {
            for cx in -8..8 {
                for cy in -8..8 {
                    for cz in -8..8 {
                        let o = cell(b, [cx, cy, cz]);
                        let mut off = 0;
                        for dx in -r..=r {
                            for dy in -r..=r {
                                for dz in -r..=r {
                                    let n = [cx + dx, cy + dy, cz + dz];
                                    if n.iter().all(|v| (-8..8).contains(v)) {
                                        let i = cell(b, n);
                                        for co in 0..cout {
                                            for ci in 0..cin {
                                                dense[o * cout + co] += grid[i * cin + ci]
                                                    * w[(off * cin + ci) * cout + co];
                                            }
                                        }
                                    }
                                    off += 1;
                                }
                            }
                        }
                    }
                }
            }
        }
        level
            .coords
            .iter()
            .flat_map(|&(b, c)| dense[cell(b, c) * cout..(cell(b, c) + 1) * cout].to_vec())
            .collect()
    }

    fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    }

    #[test]
    fn submanifold_conv_matches_dense_values_and_gradients() -> Result<()> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let sites = random_sites(&mut rng, 3, 0.35);
        let (level, _) = unique_sites(&sites)?;
        let (cin, cout) = (3, 4);
        let map = submanifold(&level, 3);
        let dev = Device::Cpu;
        let xv: Vec<f64> = (0..level.len() * cin)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let wv: Vec<f64> = (0..27 * cin * cout)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let x = Var::from_tensor(&Tensor::from_vec(xv.clone(), (level.len(), cin), &dev)?)?;
        let w = Var::from_tensor(&Tensor::from_vec(wv.clone(), (27, cin, cout), &dev)?)?;
        let y = sparse_conv(x.as_tensor(), w.as_tensor(), &map)?;
        let dense = dense_submanifold(&level, &xv, &wv, 3, cin, cout);
        assert!(max_abs_diff(&to_vec::<f64>(&y)?, &dense) < 1e-10);

        // loss = Σ y ⊙ g with fixed g: dL/dx and dL/dw against the dense
        // formula's analytic gradients (the dense conv is linear in both).
        let gv: Vec<f64> = (0..level.len() * cout)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let g = Tensor::from_vec(gv.clone(), (level.len(), cout), &dev)?;
        let grads = (y * g)?.sum_all()?.backward()?;
        let dx = to_vec::<f64>(grads.get(x.as_tensor()).unwrap())?;
        let dw = to_vec::<f64>(grads.get(w.as_tensor()).unwrap())?;
        let loss = |xv: &[f64], wv: &[f64]| -> f64 {
            dense_submanifold(&level, xv, wv, 3, cin, cout)
                .iter()
                .zip(&gv)
                .map(|(a, b)| a * b)
                .sum()
        };
        assert_gradient_of("dx", |v| loss(v, &wv), &xv, &dx, 7, 1e-6);
        assert_gradient_of("dw", |v| loss(&xv, v), &wv, &dw, 5, 1e-6);
        Ok(())
    }

    #[test]
    fn strided_down_and_transposed_up_match_dense() -> Result<()> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let sites = random_sites(&mut rng, 3, 0.3);
        let (fine, _) = unique_sites(&sites)?;
        let (coarse, down) = downsample(&fine)?;
        let (cin, cout) = (2, 3);
        let dev = Device::Cpu;
        let xv: Vec<f64> = (0..fine.len() * cin)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let wv: Vec<f64> = (0..8 * cin * cout)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let x = Tensor::from_vec(xv.clone(), (fine.len(), cin), &dev)?;
        let w = Tensor::from_vec(wv.clone(), (8, cin, cout), &dev)?;
        // Dense stride-2 kernel-2 convolution, read at the coarse sites.
        let mut expect = vec![0.0; coarse.len() * cout];
        for (i, &(b, c)) in fine.coords.iter().enumerate() {
            let p = c.map(|v| v.div_euclid(2));
            let o = coarse.index[&pack_key(b, p)] as usize;
            let k = ((c[0] - 2 * p[0]) * 4 + (c[1] - 2 * p[1]) * 2 + (c[2] - 2 * p[2])) as usize;
            for co in 0..cout {
                for ci in 0..cin {
                    expect[o * cout + co] += xv[i * cin + ci] * wv[(k * cin + ci) * cout + co];
                }
            }
        }
        let y = sparse_conv(&x, &w, &down)?;
        assert!(max_abs_diff(&to_vec::<f64>(&y)?, &expect) < 1e-12);
        // Transposed: each fine site receives its parent's features times W_k.
        let up = Arc::new(down.transposed());
        let zv: Vec<f64> = (0..coarse.len() * cout)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let z = Tensor::from_vec(zv.clone(), (coarse.len(), cout), &dev)?;
        let wt = Tensor::from_vec(wv.clone(), (8, cout, cin), &dev)?;
        let yu = to_vec::<f64>(&sparse_conv(&z, &wt, &up)?)?;
        for (i, &(b, c)) in fine.coords.iter().enumerate() {
            let p = c.map(|v| v.div_euclid(2));
            let o = coarse.index[&pack_key(b, p)] as usize;
            let k = ((c[0] - 2 * p[0]) * 4 + (c[1] - 2 * p[1]) * 2 + (c[2] - 2 * p[2])) as usize;
            for ci in 0..cin {
                let e: f64 = (0..cout)
                    .map(|co| zv[o * cout + co] * wv[(k * cout + co) * cin + ci])
                    .sum();
                assert!((yu[i * cin + ci] - e).abs() < 1e-12);
            }
        }
        Ok(())
    }

    #[test]
    fn packed_keys_round_trip_and_keep_coordinate_order() {
        let coords = [
            [-3, 7, 0],
            [-3, 7, 1],
            [-3, 8, -5],
            [2, -131_072, 131_071],
            [2, 0, 0],
        ];
        for (b, c) in [(0u32, coords[0]), (5, coords[3]), (1, [0, 0, 0])] {
            assert_eq!(unpack_key(pack_key(b, c)), (b, c));
        }
        let packed: Vec<u64> = coords.iter().map(|&c| pack_key(0, c)).collect();
        assert!(packed.windows(2).all(|w| w[0] < w[1]), "{packed:?}");
    }

    #[test]
    fn f32_matches_f64() -> Result<()> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let (level, _) = unique_sites(&random_sites(&mut rng, 4, 0.2))?;
        let map = submanifold(&level, 3);
        let x = random_tensor(&mut rng, &[level.len(), 16])?;
        let w = random_tensor(&mut rng, &[27, 16, 24])?;
        let y64 = sparse_conv(&x, &w, &map)?;
        let y32 = sparse_conv(&x.to_dtype(DType::F32)?, &w.to_dtype(DType::F32)?, &map)?;
        let diff = (y64 - y32.to_dtype(DType::F64)?)?
            .abs()?
            .max_all()?
            .to_scalar::<f64>()?;
        assert!(diff < 1e-4, "{diff}");
        Ok(())
    }
}
