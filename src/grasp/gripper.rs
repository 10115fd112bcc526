//! The evaluation gripper (graspnet-spec §1.4 (b), §5 step 5): the collision
//! and empty tests graspnetAPI applies to a grasp before scoring it, with the
//! inequalities exactly as written there.
//!
//! In the gripper frame (x approach, y closing, z height; d = depth, w = width):
//! fingers `−0.02 < x < d`, `w/2 < |y| < w/2 + 0.01`, `|z| < 0.01`; palm
//! `−0.03 < x < −0.02`, `|y| < w/2 + 0.01`, `|z| < 0.01`. Any point in a finger
//! or the palm is a collision; fewer than 10 points in the inner box
//! (`−0.02 < x < d`, `|y| ≤ w/2`, `|z| < 0.01`) is an empty grasp. The same
//! boxes give the label self-collision test (`part_boxes`).

use super::Grasp;
use crate::geometry::neighbors::PointGrid;
use crate::geometry::{Matrix3, Point3, Vector3};

/// Where a gripper-frame point falls.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GripperRegion {
    /// Inside a finger or the palm.
    Body,
    /// Between the fingers (the empty test counts these).
    Inner,
    /// Neither.
    Outside,
}

/// Points found in the gripper regions for one grasp.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GripperHits {
    /// Points inside a finger or the palm.
    pub body: usize,
    /// Points between the fingers.
    pub inner: usize,
}

/// An axis-aligned box in the gripper frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GripperBox {
    /// Box centre (gripper frame).
    pub centre: Vector3,
    /// Half edge lengths along gripper x, y, z.
    pub half_extents: Vector3,
}

/// The evaluation gripper's dimensions (graspnetAPI `collision_detection`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EvalGripper {
    /// Finger extent along z (m); the eval fixes 0.02 and ignores the row's height.
    pub height: f32,
    /// Finger thickness along y, and palm thickness along x (m).
    pub finger_width: f32,
    /// Distance from the grasp point back to the palm face (m).
    pub depth_base: f32,
    /// A grasp with fewer points between the fingers is empty.
    pub min_inner_points: usize,
}

impl Default for EvalGripper {
    fn default() -> Self {
        Self {
            height: 0.02,
            finger_width: 0.01,
            depth_base: 0.02,
            min_inner_points: 10,
        }
    }
}

impl GripperHits {
    /// Whether the evaluation counts the grasp as failed before scoring it:
    /// any body point (collision) or too few inner points (empty).
    pub fn collided_or_empty(&self, min_inner_points: usize) -> bool {
        self.body > 0 || self.inner < min_inner_points
    }
}

impl EvalGripper {
    /// Classifies a point given in the gripper frame (strict inequalities as
    /// in spec §5 step 5).
    #[inline]
    pub fn region(&self, q: &Vector3, width: f32, depth: f32) -> GripperRegion {
        let half_w = width / 2.0;
        let outer = half_w + self.finger_width;
        if q.z.abs() >= self.height / 2.0 {
            return GripperRegion::Outside;
        }
        let (x, y) = (q.x, q.y);
        if -self.depth_base < x && x < depth {
            if (-outer < y && y < -half_w) || (half_w < y && y < outer) {
                return GripperRegion::Body;
            }
            if -half_w <= y && y <= half_w {
                return GripperRegion::Inner;
            }
        } else if -(self.depth_base + self.finger_width) < x
            && x < -self.depth_base
            && y.abs() < outer
        {
            return GripperRegion::Body;
        }
        GripperRegion::Outside
    }

    /// Counts the points of `points` (same frame as the grasp) in the body and
    /// inner regions of `grasp` (its width and depth; height is fixed).
    pub fn hits<'a>(
        &self,
        grasp: &Grasp,
        points: impl IntoIterator<Item = &'a Point3>,
    ) -> GripperHits {
        let mut hits = GripperHits::default();
        let rt = grasp.rotation.transpose();
        for p in points {
            self.count(&rt, grasp, p, &mut hits);
        }
        hits
    }

    /// Like [`Self::hits`], visiting only the grid points near the gripper.
    pub fn hits_in_grid(&self, grasp: &Grasp, grid: &PointGrid) -> GripperHits {
        let mut hits = GripperHits::default();
        let rt = grasp.rotation.transpose();
        // World AABB of the gripper's box (palm back face to fingertips).
        let (centre, _) = self.bounding_sphere(grasp.width, grasp.depth);
        let x_lo = -(self.depth_base + self.finger_width);
        let half = Vector3::new(
            (grasp.depth.max(x_lo) - x_lo) / 2.0,
            grasp.width / 2.0 + self.finger_width,
            self.height / 2.0,
        );
        let centre = grasp.translation + grasp.rotation * centre;
        let half = grasp.rotation.abs() * half;
        let (lo, hi) = (Point3::from(centre - half), Point3::from(centre + half));
        grid.for_each_in_box(&lo, &hi, |_, p| self.count(&rt, grasp, p, &mut hits));
        hits
    }

    #[inline]
    fn count(&self, rt: &Matrix3, grasp: &Grasp, p: &Point3, hits: &mut GripperHits) {
        let q = rt * (p.coords - grasp.translation);
        match self.region(&q, grasp.width, grasp.depth) {
            GripperRegion::Body => hits.body += 1,
            GripperRegion::Inner => hits.inner += 1,
            GripperRegion::Outside => {}
        }
    }

    /// The gripper's bounding sphere in the gripper frame (centre, radius),
    /// covering palm, fingers and the inner box.
    pub fn bounding_sphere(&self, width: f32, depth: f32) -> (Vector3, f32) {
        let x_lo = -(self.depth_base + self.finger_width);
        let x_hi = depth.max(x_lo);
        let half = Vector3::new(
            (x_hi - x_lo) / 2.0,
            width / 2.0 + self.finger_width,
            self.height / 2.0,
        );
        (
            Vector3::new((x_lo + x_hi) / 2.0, 0.0, 0.0),
            half.norm() * 1.0001,
        )
    }

    /// Left finger, right finger and palm as gripper-frame boxes (the closures
    /// of the open regions above), for exact shape-vs-box collision tests.
    pub fn part_boxes(&self, width: f32, depth: f32) -> [GripperBox; 3] {
        let half_w = width / 2.0;
        let fw = self.finger_width;
        let hz = self.height / 2.0;
        let finger_len = depth + self.depth_base;
        let finger = |sign: f32| GripperBox {
            centre: Vector3::new(depth - finger_len / 2.0, sign * (half_w + fw / 2.0), 0.0),
            half_extents: Vector3::new(finger_len / 2.0, fw / 2.0, hz),
        };
        [
            finger(-1.0),
            finger(1.0),
            GripperBox {
                centre: Vector3::new(-self.depth_base - fw / 2.0, 0.0, 0.0),
                half_extents: Vector3::new(fw / 2.0, half_w + fw, hz),
            },
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grasp::views::rotation_from_approach;

    /// Surface samples of an axis-aligned box (2 mm spacing).
    fn box_surface(half: Vector3, centre: Vector3) -> Vec<Point3> {
        let step = 0.002;
        let mut pts = Vec::new();
        let n = |h: f32| (2.0 * h / step).round() as i32;
        for i in 0..=n(half.x) {
            for j in 0..=n(half.y) {
                for k in 0..=n(half.z) {
                    let p = Vector3::new(
                        -half.x + i as f32 * step,
                        -half.y + j as f32 * step,
                        -half.z + k as f32 * step,
                    );
                    let on_face = i == 0
                        || j == 0
                        || k == 0
                        || i == n(half.x)
                        || j == n(half.y)
                        || k == n(half.z);
                    if on_face {
                        pts.push(Point3::from(p + centre));
                    }
                }
            }
        }
        pts
    }

    #[test]
    fn grasp_around_a_box_is_clean_and_through_it_collides() {
        // A 4 cm cube at the origin; approach straight down -z from above.
        let pts = box_surface(Vector3::repeat(0.02), Vector3::zeros());
        let grid = PointGrid::new(pts.clone(), 0.01);
        let gripper = EvalGripper::default();
        let approach = Vector3::new(0.0, 0.0, -1.0);
        let good = Grasp {
            width: 0.06,
            depth: 0.02,
            rotation: rotation_from_approach(&approach, 0.0),
            translation: Vector3::new(0.0, 0.0, 0.02),
            ..Grasp::default()
        };
        let hits = gripper.hits(&good, &pts);
        assert_eq!(hits.body, 0, "{hits:?}");
        assert!(hits.inner >= 10);
        assert!(!hits.collided_or_empty(gripper.min_inner_points));
        assert_eq!(gripper.hits_in_grid(&good, &grid), hits);

        // The grid query sees exactly the points a full scan sees.
        for i in 0..60 {
            let t = i as f32 * 0.37;
            let g = Grasp {
                width: 0.02 + 0.0013 * i as f32,
                depth: 0.01 * (1 + i % 4) as f32,
                rotation: rotation_from_approach(
                    &Vector3::new(t.sin(), t.cos(), -1.5 + (t * 0.7).sin()),
                    t,
                ),
                translation: Vector3::new(0.03 * (t * 1.3).sin(), 0.03 * (t * 0.9).cos(), 0.025),
                ..Grasp::default()
            };
            assert_eq!(
                gripper.hits_in_grid(&g, &grid),
                gripper.hits(&g, &pts),
                "grasp {i}"
            );
        }

        // Too narrow: the fingers cut through the cube.
        let narrow = Grasp {
            width: 0.03,
            ..good
        };
        assert!(gripper.hits(&narrow, &pts).body > 0);
        // Pushed through the object: the palm sits inside the top face region.
        let deep = Grasp {
            translation: Vector3::new(0.0, 0.0, -0.005),
            depth: 0.04,
            width: 0.03,
            ..good
        };
        assert!(gripper.hits_in_grid(&deep, &grid).collided_or_empty(10));
        // Beside the cube, nothing between the fingers: empty.
        let beside = Grasp {
            translation: Vector3::new(0.2, 0.0, 0.02),
            ..good
        };
        let hits = gripper.hits_in_grid(&beside, &grid);
        assert_eq!(hits, GripperHits::default());
        assert!(hits.collided_or_empty(10));
    }

    #[test]
    fn regions_are_strict_and_boxes_match_them() {
        let g = EvalGripper::default();
        let (w, d) = (0.05, 0.03);
        assert_eq!(
            g.region(&Vector3::new(0.0, 0.03, 0.0), w, d),
            GripperRegion::Body
        );
        assert_eq!(
            g.region(&Vector3::new(0.0, 0.025, 0.0), w, d),
            GripperRegion::Inner
        );
        assert_eq!(
            g.region(&Vector3::new(0.0, 0.035, 0.0), w, d),
            GripperRegion::Outside
        );
        assert_eq!(
            g.region(&Vector3::new(0.03, 0.03, 0.0), w, d),
            GripperRegion::Outside
        );
        assert_eq!(
            g.region(&Vector3::new(-0.025, 0.0, 0.0), w, d),
            GripperRegion::Body
        );
        assert_eq!(
            g.region(&Vector3::new(-0.025, 0.0, 0.01), w, d),
            GripperRegion::Outside
        );
        for b in g.part_boxes(w, d) {
            assert_eq!(g.region(&b.centre, w, d), GripperRegion::Body, "{b:?}");
            let corner = b.centre + b.half_extents * 1.01;
            assert_ne!(g.region(&corner, w, d), GripperRegion::Body);
        }
    }
}
