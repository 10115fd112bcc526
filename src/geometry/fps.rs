//! Farthest point sampling (FPS): pick `m` points that spread over a set by
//! repeatedly taking the candidate farthest (in squared Euclidean distance)
//! from everything chosen so far.
//!
//! GSNet samples its grasp points this way over the graspable mask (spec §2.3);
//! the shape encoder uses it to pick set-abstraction centres. The start point is
//! explicit so callers control determinism (the model derives it from the
//! request seed). Ties go to the lowest candidate position, so the result is a
//! pure function of the input.

use super::Point3;

/// Lanes of the distance update (two SSE or one AVX register of f32).
const LANES: usize = 8;

/// FPS over `candidates` (indices into `points`), starting at
/// `candidates[start]`. Returns up to `m` indices into `points`, in the order
/// they were chosen; fewer than `m` only when there are fewer candidates.
/// `start` is taken modulo the number of candidates.
pub fn farthest_point_sampling(
    points: &[Point3],
    candidates: &[u32],
    m: usize,
    start: usize,
) -> Vec<u32> {
    let n = candidates.len();
    if n == 0 || m == 0 {
        return Vec::new();
    }
    let take = m.min(n);
    // Candidates gathered once into coordinate columns, so each round is a
    // branch-free pass (distance, running minimum, per-lane maximum) that
    // the compiler vectorises, then a scan for the first slot at the maximum
    // (ties go to the lowest slot). Chosen slots hold -inf and stay there.
    let column = |axis: usize| -> Vec<f32> {
        candidates
            .iter()
            .map(|&c| points[c as usize][axis])
            .collect()
    };
    let (xs, ys, zs) = (column(0), column(1), column(2));
    let mut min_dist = vec![f32::INFINITY; n];
    let mut chosen = Vec::with_capacity(take);
    let mut current = start % n;
    for _ in 0..take {
        chosen.push(candidates[current]);
        let (cx, cy, cz) = (xs[current], ys[current], zs[current]);
        min_dist[current] = f32::NEG_INFINITY;
        let mut lane_max = [f32::NEG_INFINITY; LANES];
        let update = |x: f32, y: f32, z: f32, dist: &mut f32, lane: &mut f32| {
            let (dx, dy, dz) = (x - cx, y - cy, z - cz);
            let d = dx * dx + dy * dy + dz * dz;
            *dist = if d < *dist { d } else { *dist };
            *lane = if *dist > *lane { *dist } else { *lane };
        };
        let blocks = min_dist
            .chunks_exact_mut(LANES)
            .zip(xs.chunks_exact(LANES))
            .zip(ys.chunks_exact(LANES).zip(zs.chunks_exact(LANES)));
        for ((dists, bx), (by, bz)) in blocks {
            for l in 0..LANES {
                update(bx[l], by[l], bz[l], &mut dists[l], &mut lane_max[l]);
            }
        }
        let full = n - n % LANES;
        for i in full..n {
            update(xs[i], ys[i], zs[i], &mut min_dist[i], &mut lane_max[0]);
        }
        let best_dist = lane_max.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b));
        if best_dist == f32::NEG_INFINITY {
            break;
        }
        current = min_dist
            .iter()
            .position(|&d| d == best_dist)
            .expect("the maximum is one of the distances");
    }
    chosen
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The textbook O(n·m²) version: recompute every candidate's distance to
    /// the whole chosen set at each step.
    fn brute_force(points: &[Point3], candidates: &[u32], m: usize, start: usize) -> Vec<u32> {
        let mut chosen = vec![candidates[start]];
        while chosen.len() < m.min(candidates.len()) {
            let mut best = None;
            let mut best_d = -1.0f32;
            for &c in candidates {
                if chosen.contains(&c) {
                    continue;
                }
                let d = chosen
                    .iter()
                    .map(|&s| (points[c as usize] - points[s as usize]).norm_squared())
                    .fold(f32::INFINITY, f32::min);
                if d > best_d {
                    best_d = d;
                    best = Some(c);
                }
            }
            chosen.push(best.unwrap());
        }
        chosen
    }

    #[test]
    fn fps_matches_brute_force() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let points: Vec<Point3> = (0..300)
            .map(|_| Point3::new(rng.random(), rng.random(), rng.random()))
            .collect();
        // 200 candidates (whole lanes) and 203 (a remainder of 3).
        for candidates in [
            (0..300).filter(|i| i % 3 != 0).collect::<Vec<u32>>(),
            (0..203).collect(),
        ] {
            for (m, start) in [(1, 0), (17, 5), (64, 100), (200, 199)] {
                let fast = farthest_point_sampling(&points, &candidates, m, start);
                assert_eq!(
                    fast,
                    brute_force(&points, &candidates, m, start),
                    "n={} m={m} start={start}",
                    candidates.len()
                );
            }
        }
    }

    #[test]
    fn fps_handles_small_and_empty_sets() {
        let points = vec![Point3::origin(), Point3::new(1.0, 0.0, 0.0)];
        assert!(farthest_point_sampling(&points, &[], 5, 0).is_empty());
        assert_eq!(farthest_point_sampling(&points, &[0, 1], 5, 1), vec![1, 0]);
        // Duplicated points are still each chosen once.
        let dup = vec![Point3::origin(); 4];
        assert_eq!(farthest_point_sampling(&dup, &[0, 1, 2, 3], 4, 0).len(), 4);
    }
}
