//! Gripper-against-occupancy features of every (angle, depth) bin.
//!
//! Why: the grasp decoder scores 12 angles × 4 depths from one pooled shape
//! feature, so it must learn the gripper's geometry to tell which bins close
//! on the object and which put a finger through it. With
//! `Config::contact_features` the full variant also measures that directly:
//! for each bin it lays the gripper's closing slab (`|z| ≤ h/2` in the
//! gripper frame of [`crate::grasp::views::rotation_from_approach`] at the
//! bin's angle) over the query voxels of the grasp point's cylinder and
//! reads the occupied fraction of the voxels in each 1 cm band across the
//! closing axis, once for the voxels before the fingertips (`x < depth`) and
//! once beyond them. A small head maps each bin's bands to a correction of
//! its score and width. The fractions count only the voxels that are queries,
//! so a training sample's random subset of the region reads like the whole.
//!
//! With `Config::contact_profile` a second head also reads, per angle, the
//! slab's whole profile: the mean occupancy of each 1 cm (slice, band) cell
//! and whether the cell holds a query at all. The bands summed over slices
//! say where the object lies across the closing axis; the profile keeps its
//! outline along the approach too, so the head can see the surfaces the
//! fingers close on (how square they meet the closing axis decides the
//! friction a grasp needs) and the depth at which the object widens.

use rayon::prelude::*;

use crate::geometry::{Matrix3, Point3};
use crate::grasp::GRASP_HEIGHT;

use super::region::{Cylinder, QueryVoxels};
use super::sparse::pack_key;

/// Bands across the closing axis, 1 cm each, over `|y| < BANDS / 2` cm (the
/// widest grasp, 10 cm).
pub const BANDS: usize = 10;
const BAND: f32 = 0.01;
/// Slices along the approach, 1 cm each, from the cylinder's near end; the
/// bin of depth index `d` (depth `(d + 1)` cm) holds slices `0..=d + 1`
/// before its fingertips when the cylinder starts 1 cm behind the point.
const SLICE: f32 = 0.01;
/// Features per bin: the bands before the fingertips, then beyond them.
pub const FEATURES: usize = 2 * BANDS;

/// Slices along the approach over `cylinder`'s length.
fn slices(cylinder: &Cylinder) -> usize {
    ((cylinder.max - cylinder.min) / SLICE).round().max(1.0) as usize
}

/// Profile features per angle: every (slice, band) cell's mean occupancy,
/// then whether it holds a query (1 / 0), both slice-major.
pub fn profile_len(cylinder: &Cylinder) -> usize {
    2 * slices(cylinder) * BANDS
}

/// The features of every grasp point.
pub struct ContactFeatures {
    /// `(points × angles × depths, FEATURES)` row-major, bins angle-major as
    /// the grasp decoder's.
    pub bins: Vec<f32>,
    /// `(points × angles, profile_len)` row-major; empty unless asked for.
    pub profile: Vec<f32>,
}

/// Contact features of every grasp point, with the profiles when
/// `with_profile`. `probability[r]` is the occupancy of query row `r`;
/// `rotations[i]` (column 0 = approach) is point `i`'s.
#[allow(clippy::too_many_arguments)]
pub fn contact_features(
    queries: &QueryVoxels,
    probability: &[f32],
    points: &[Point3],
    rotations: &[Matrix3],
    cylinder: &Cylinder,
    num_angles: usize,
    num_depths: usize,
    with_profile: bool,
) -> ContactFeatures {
    let grid = Grid {
        queries,
        probability,
        cylinder,
        slices: slices(cylinder),
        trig: (0..num_angles)
            .map(|a| (a as f32 * std::f32::consts::PI / num_angles as f32).sin_cos())
            .collect(),
        num_depths,
    };
    let bins = num_angles * num_depths;
    let cells = num_angles * grid.slices * BANDS;
    let profile_row = num_angles * profile_len(cylinder);
    let profile_values = if with_profile {
        points.len() * profile_row
    } else {
        0
    };
    let mut out = ContactFeatures {
        bins: vec![0.0f32; points.len() * bins * FEATURES],
        profile: vec![0.0f32; profile_values],
    };
    // Each point's profile rows, or an empty slice when none is asked for.
    let mut profiles: Vec<&mut [f32]> = if with_profile {
        out.profile.chunks_mut(profile_row).collect()
    } else {
        points.iter().map(|_| Default::default()).collect()
    };
    // Points are independent (each fills its own rows), so they run in
    // parallel, each thread with its own scratch sums.
    let inputs = points.par_iter().zip(rotations.par_iter());
    let outputs = out
        .bins
        .par_chunks_mut(bins * FEATURES)
        .zip(profiles.par_iter_mut());
    outputs.zip(inputs).for_each_init(
        || (vec![0.0f32; cells], vec![0u32; cells]),
        |(sum, count), ((rows, profile), (point, rot))| {
            grid.accumulate(sum, count, point, rot);
            grid.write_bins(rows, sum, count);
            if with_profile {
                grid.write_profile(profile, sum, count);
            }
        },
    );
    out
}

/// What every grasp point's features share: the queries and their
/// occupancy, and the (angle, slice, band) grid the sums are kept on.
struct Grid<'a> {
    queries: &'a QueryVoxels,
    probability: &'a [f32],
    cylinder: &'a Cylinder,
    /// Slices along the approach over the cylinder's length.
    slices: usize,
    /// (sin, cos) of each angle.
    trig: Vec<(f32, f32)>,
    num_depths: usize,
}

impl Grid<'_> {
    /// Sums the occupancy and counts the query voxels of the cylinder at
    /// `point` per (angle, slice, band) cell, over `sum` and `count`.
    fn accumulate(&self, sum: &mut [f32], count: &mut [u32], point: &Point3, rot: &Matrix3) {
        sum.fill(0.0);
        count.fill(0);
        let (slices, half_height) = (self.slices, GRASP_HEIGHT / 2.0);
        // The gripper frame of angle θ is the approach frame (a, b, c) turned
        // by θ about a: y = u cos θ + w sin θ, z = −u sin θ + w cos θ.
        let frame = crate::grasp::views::rotation_from_approach(&rot.column(0).into_owned(), 0.0);
        let frame_t = frame.transpose();
        let queries = self.queries;
        self.cylinder
            .for_each_cell(point, rot, queries.voxel_size, |key| {
                let Some(&row) = queries.index.get(&pack_key(0, key)) else {
                    return;
                };
                let q = frame_t * (queries.centres[row as usize] - point);
                let slice = (((q.x - self.cylinder.min) / SLICE) as usize).min(slices - 1);
                let p = self.probability[row as usize];
                for (a, &(s, c)) in self.trig.iter().enumerate() {
                    if (-q.y * s + q.z * c).abs() > half_height {
                        continue;
                    }
                    let band = ((q.y * c + q.z * s) / BAND + BANDS as f32 / 2.0).floor();
                    if band < 0.0 || band >= BANDS as f32 {
                        continue;
                    }
                    let cell = (a * slices + slice) * BANDS + band as usize;
                    sum[cell] += p;
                    count[cell] += 1;
                }
            });
    }

    /// One point's rows (angle-major bins × FEATURES) from its sums: each
    /// band's occupied fraction before the bin's fingertips and beyond them.
    fn write_bins(&self, rows: &mut [f32], sum: &[f32], count: &[u32]) {
        let slices = self.slices;
        for a in 0..self.trig.len() {
            for d in 0..self.num_depths {
                // Fingertips at (d + 1) cm: slices whose near face lies before them.
                let depth = (d + 1) as f32 * 0.01;
                let inner = (((depth - self.cylinder.min) / SLICE).round() as usize).min(slices);
                let row = &mut rows[(a * self.num_depths + d) * FEATURES..][..FEATURES];
                for band in 0..BANDS {
                    let fraction = |range: std::ops::Range<usize>| {
                        let (s, n) = range.fold((0.0, 0u32), |(s, n), slice| {
                            let cell = (a * slices + slice) * BANDS + band;
                            (s + sum[cell], n + count[cell])
                        });
                        if n == 0 { 0.0 } else { s / n as f32 }
                    };
                    row[band] = fraction(0..inner);
                    row[BANDS + band] = fraction(inner..slices);
                }
            }
        }
    }

    /// One point's profile rows (angles × profile_len) from its sums.
    fn write_profile(&self, rows: &mut [f32], sum: &[f32], count: &[u32]) {
        let cells = self.slices * BANDS;
        for (a, row) in rows.chunks_exact_mut(2 * cells).enumerate() {
            let (sum, count) = (&sum[a * cells..][..cells], &count[a * cells..][..cells]);
            let (mean, present) = row.split_at_mut(cells);
            for (i, (&s, &n)) in sum.iter().zip(count).enumerate() {
                mean[i] = if n == 0 { 0.0 } else { s / n as f32 };
                present[i] = f32::from(n > 0);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Vector3;
    use crate::grasp::views::rotation_from_approach;

    const CYLINDER: Cylinder = Cylinder {
        radius: 0.05,
        min: -0.01,
        max: 0.04,
    };

    /// Every voxel of the cylinder, occupied where `occupied(centre)`.
    fn region(
        point: &Point3,
        rot: &Matrix3,
        occupied: impl Fn(&Point3) -> bool,
    ) -> (QueryVoxels, Vec<f32>) {
        let q = QueryVoxels::from_cylinders(&[*point], &[*rot], &CYLINDER, 0.01);
        let p = q.centres.iter().map(|c| f32::from(occupied(c))).collect();
        (q, p)
    }

    #[test]
    fn a_slab_across_the_closing_axis_fills_the_bands_it_covers_only_at_its_angle() {
        // Approach straight down; the point on top of a wall that is thin
        // along the angle-0 closing axis (world x ≈ b) and long across it.
        let point = Point3::new(0.003, 0.002, 0.001);
        let rot = rotation_from_approach(&Vector3::new(0.0, 0.0, -1.0), 0.0);
        let closing = rot.column(1).into_owned();
        let (q, p) = region(&point, &rot, |c| (c - point).dot(&closing).abs() < 0.015);
        let f = contact_features(&q, &p, &[point], &[rot], &CYLINDER, 12, 4, false).bins;
        assert_eq!(f.len(), 12 * 4 * FEATURES);
        let bin = |a: usize, d: usize| &f[(a * 4 + d) * FEATURES..][..FEATURES];
        // Angle 0, deepest: the middle bands are full, the outer ones empty.
        let deep = bin(0, 3);
        assert!(deep[4] > 0.9 && deep[5] > 0.9, "{deep:?}");
        assert!(deep[0] < 0.1 && deep[9] < 0.1, "{deep:?}");
        // Nothing beyond the deepest fingertips lies in the cylinder's reach.
        assert!(deep[BANDS..].iter().all(|&v| v == 0.0), "{deep:?}");
        // A quarter turn: the closing axis runs along the wall, every band full.
        let across = bin(6, 3);
        assert!(across[..BANDS].iter().all(|&v| v > 0.9), "{across:?}");
        // The shallowest bin also sees the wall beyond its fingertips.
        let shallow = bin(0, 0);
        assert!(shallow[BANDS + 4] > 0.9, "{shallow:?}");
    }

    #[test]
    fn the_fractions_ignore_voxels_that_are_not_queries() {
        let point = Point3::new(0.0, 0.0, 0.0);
        let rot = rotation_from_approach(&Vector3::new(0.3, -0.2, -1.0), 0.7);
        let (full, p) = region(&point, &rot, |c| c.z < 0.0);
        let every = contact_features(&full, &p, &[point], &[rot], &CYLINDER, 12, 4, false).bins;
        // Half the voxels, the same occupancy: the fractions stay near.
        let kept: Vec<Point3> = full.centres.iter().step_by(2).copied().collect();
        let half = QueryVoxels::from_centres(&kept, 0.01);
        let ph: Vec<f32> = half.centres.iter().map(|c| f32::from(c.z < 0.0)).collect();
        let some = contact_features(&half, &ph, &[point], &[rot], &CYLINDER, 12, 4, false).bins;
        let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
        assert!(mean(&every) > 0.1);
        assert!((mean(&every) - mean(&some)).abs() < 0.1 * mean(&every));
        // No occupancy at all reads as zeros.
        let empty = contact_features(
            &full,
            &vec![0.0; full.len()],
            &[point],
            &[rot],
            &CYLINDER,
            12,
            4,
            true,
        );
        assert!(empty.bins.iter().all(|&v| v == 0.0));
        // The profile's means read zero too, but it still marks the cells
        // that hold queries.
        let cells = profile_len(&CYLINDER) / 2;
        let (mean, present): (Vec<_>, Vec<_>) = empty
            .profile
            .chunks_exact(cells)
            .enumerate()
            .partition(|(i, _)| i % 2 == 0);
        assert!(mean.iter().all(|(_, m)| m.iter().all(|&v| v == 0.0)));
        assert!(
            present
                .iter()
                .flat_map(|(_, p)| p.iter())
                .any(|&v| v == 1.0)
        );
    }

    #[test]
    fn the_profile_keeps_the_outline_along_the_approach_that_the_bins_sum_away() {
        // A stem 1.6 cm thick along the angle-0 closing axis on a 6 cm wide
        // base from 2 cm below the point on.
        let point = Point3::new(0.003, 0.002, 0.001);
        let rot = rotation_from_approach(&Vector3::new(0.2, 0.1, -1.0), 0.3);
        let (approach, closing) = (rot.column(0).into_owned(), rot.column(1).into_owned());
        let (q, p) = region(&point, &rot, |c| {
            let (x, y) = ((c - point).dot(&approach), (c - point).dot(&closing).abs());
            y < 0.008 || (x > 0.02 && y < 0.03)
        });
        let f = contact_features(&q, &p, &[point], &[rot], &CYLINDER, 12, 4, true);
        // Unasked, the profile is left out and the bins stay the same.
        let bins_only = contact_features(&q, &p, &[point], &[rot], &CYLINDER, 12, 4, false);
        assert!(bins_only.profile.is_empty() && bins_only.bins == f.bins);
        let len = profile_len(&CYLINDER);
        assert_eq!(len, 2 * 5 * BANDS);
        assert_eq!(f.profile.len(), 12 * len);
        let cells = len / 2;
        let cell = |a: usize, slice: usize, band: usize| {
            let row = &f.profile[a * len..][..len];
            (row[slice * BANDS + band], row[cells + slice * BANDS + band])
        };
        // Angle 0: band 3 (1–2 cm off the axis) is empty beside the stem and
        // full in the base; a middle band is full at every slice.
        let (shallow, present) = cell(0, 1, 3);
        assert!(present == 1.0 && shallow < 0.1, "{shallow}");
        assert!(cell(0, 4, 3).0 > 0.9, "{:?}", cell(0, 4, 3));
        assert!((0..5).all(|slice| cell(0, slice, 5).0 > 0.9));
        // A quarter turn closes along the stem: band 3 is full at once.
        assert!(cell(6, 1, 3).0 > 0.9, "{:?}", cell(6, 1, 3));
    }
}
