//! Model-free collision check of predicted grasps (graspnet-spec §4, GSNet's
//! `ModelFreeCollisionDetector`), plus a table-plane clearance check.
//!
//! The scene points (observed, optionally with extra points such as an
//! object's surface samples) are voxel-downsampled to centroids and put in a
//! grid. For each grasp only the points near its gripper are mapped into the
//! gripper frame `q = Rᵀ(p − t)` and counted in the fingers (`P < x < d`,
//! `w/2 < |y| < w/2 + fw`), the bottom (`P − fw < x ≤ P`) and the approach
//! corridor behind it (`P − fw − D_app < x ≤ P − fw`), all within `|z| < h/2`
//! (h = the grasp's height), where the palm face P is GSNet's `d − L` or,
//! with `palm_depth`, GraspNet's fixed −0.02. The grasp collides when the
//! count divided by the region's volume in voxels exceeds the threshold; with
//! the defaults (v = 0.01, w = 0.08) that is two or more points.
//!
//! Solid cells (the predicted occupied voxels: the paper's "+CD") enter by
//! their centres in a grid of their own, tested against the regions grown by
//! a margin, so that a finger overlapping a cell is caught though it misses
//! the centre ([`CollisionDetector::with_volumes`]).

use std::ops::ControlFlow;

use super::Grasp;
use crate::geometry::neighbors::PointGrid;
use crate::geometry::voxel::voxel_downsample;
use crate::geometry::{Point3, Vector3};

/// Parameters of the model-free check (defaults: GSNet test.py / demo.py).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CollisionConfig {
    /// Voxel edge for downsampling the scene points (m). Default 0.01.
    pub voxel_size: f32,
    /// Finger thickness along the closing axis (m). Default 0.01.
    pub finger_width: f32,
    /// Finger length along the approach, back from the fingertips (m). Default 0.06.
    pub finger_length: f32,
    /// Length of the approach corridor behind the bottom (m); at least the
    /// finger width is used. Default 0.05.
    pub approach_distance: f32,
    /// Collision when points / region volume (in voxels) exceeds this. Default 0.01.
    pub collision_threshold: f32,
    /// Also reject empty grasps: points between the fingers / inner volume
    /// (in voxels) below this. `None` (default) skips the test.
    pub empty_threshold: Option<f32>,
    /// Where the palm face sits behind the grasp point (m). `None` (default)
    /// is GSNet's hand: fingers `finger_length` long back from the fingertips,
    /// so a shallow grasp's palm sits far back. `Some(0.02)` is the gripper
    /// GraspNet evaluates (spec §1.4 (b)): the palm at −0.02 whatever the
    /// depth, fingers from there to the fingertips; bottom and corridor follow
    /// the palm.
    pub palm_depth: Option<f32>,
}

impl Default for CollisionConfig {
    fn default() -> Self {
        Self {
            voxel_size: 0.01,
            finger_width: 0.01,
            finger_length: 0.06,
            approach_distance: 0.05,
            collision_threshold: 0.01,
            empty_threshold: None,
            palm_depth: None,
        }
    }
}

impl CollisionConfig {
    /// The palm face's x in the gripper frame for a grasp of `depth`.
    #[inline]
    pub fn palm_x(&self, depth: f32) -> f32 {
        match self.palm_depth {
            Some(palm_depth) => -palm_depth,
            None => depth - self.finger_length,
        }
    }
}

/// A table plane: the points p with `normal·p = offset`, `normal` pointing
/// from the table towards the objects (unit length).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TablePlane {
    /// Unit normal, table to objects.
    pub normal: Vector3,
    /// `normal·p` on the plane (m).
    pub offset: f32,
    /// Every finger and palm corner must stay at least this high above the
    /// plane (m); negative tolerates that much penetration (plane-fit noise).
    pub clearance: f32,
}

impl TablePlane {
    /// Height of `p` above the plane (m).
    #[inline]
    pub fn height(&self, p: &Point3) -> f32 {
        self.normal.dot(&p.coords) - self.offset
    }
}

/// The collision check over one scene's points.
#[derive(Clone, Debug)]
pub struct CollisionDetector {
    config: CollisionConfig,
    grid: PointGrid,
    /// Centres of solid cells (predicted occupied voxels) and how far the
    /// gripper regions grow to reach them (m).
    volumes: Option<(PointGrid, f32)>,
}

/// The gripper regions of one grasp in its frame (see the module doc): the
/// fingers, and the back block that joins the bottom and the corridor.
struct Regions {
    palm: f32,
    depth: f32,
    half_w: f32,
    outer: f32,
    half_h: f32,
    x_lo: f32,
}

/// Where a gripper-frame point falls.
#[derive(PartialEq)]
enum Region {
    Body,
    Inner,
    Outside,
}

impl Regions {
    fn new(grasp: &Grasp, c: &CollisionConfig) -> Self {
        let fw = c.finger_width;
        let palm = c.palm_x(grasp.depth);
        Self {
            palm,
            depth: grasp.depth,
            half_w: grasp.width / 2.0,
            outer: grasp.width / 2.0 + fw,
            half_h: grasp.height / 2.0,
            x_lo: palm - fw - c.approach_distance.max(fw),
        }
    }

    /// The region of `q` with every body region grown by `grow` on all sides
    /// (0: the regions as GSNet writes them).
    #[inline]
    fn classify(&self, q: &Vector3, grow: f32) -> Region {
        if !(-self.half_h - grow < q.z && q.z < self.half_h + grow) {
            return Region::Outside;
        }
        let (outer, half_w) = (self.outer + grow, self.half_w - grow);
        let in_fingers_x = self.palm - grow < q.x && q.x < self.depth + grow;
        let in_span = -outer < q.y && q.y < outer;
        let finger = in_fingers_x && in_span && (q.y < -half_w || half_w < q.y);
        let back = in_span && self.x_lo - grow < q.x && q.x <= self.palm + grow;
        if finger || back {
            Region::Body
        } else if in_fingers_x && in_span {
            Region::Inner
        } else {
            Region::Outside
        }
    }

    /// The world AABB of the regions grown by `grow`.
    fn bounds(&self, grasp: &Grasp, grow: f32) -> (Point3, Point3) {
        let local_centre = Vector3::new((self.x_lo + self.depth) / 2.0, 0.0, 0.0);
        let local_half =
            Vector3::new((self.depth - self.x_lo) / 2.0, self.outer, self.half_h).add_scalar(grow);
        let centre = grasp.translation + grasp.rotation * local_centre;
        let half = grasp.rotation.abs() * local_half;
        (Point3::from(centre - half), Point3::from(centre + half))
    }
}

/// Why a grasp was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Rejection {
    /// Too many scene points in the fingers, bottom or approach corridor.
    Points,
    /// Too few points between the fingers (only with `empty_threshold`).
    Empty,
    /// A finger or palm corner is below the table plane's clearance.
    Table,
}

impl CollisionDetector {
    /// Indexes `observed` plus `extra` (e.g. the centres of predicted
    /// occupied voxels), voxel-downsampled together.
    pub fn new(observed: &[Point3], extra: &[Point3], config: CollisionConfig) -> Self {
        let downsampled = if extra.is_empty() {
            voxel_downsample(observed, config.voxel_size)
        } else {
            let all: Vec<Point3> = observed.iter().chain(extra).copied().collect();
            voxel_downsample(&all, config.voxel_size)
        };
        Self {
            config,
            grid: PointGrid::new(downsampled, 0.02),
            volumes: None,
        }
    }

    /// Adds solid cells by their centres (e.g. predicted occupied voxels, not
    /// downsampled): one collides when a gripper region grown by `grow` (m)
    /// on every side reaches its centre. Half a cubic cell's edge takes in
    /// nearly all the cells a region overlaps, 0 only those it holds the centre of.
    pub fn with_volumes(self, centres: Vec<Point3>, grow: f32) -> Self {
        Self {
            volumes: Some((PointGrid::new(centres, 0.02), grow.max(0.0))),
            ..self
        }
    }

    /// The configuration.
    pub fn config(&self) -> &CollisionConfig {
        &self.config
    }

    /// Number of downsampled points checked against.
    pub fn num_points(&self) -> usize {
        self.grid.len()
    }

    /// Whether `grasp` is rejected by the point test (and the empty test, if on).
    pub fn check(&self, grasp: &Grasp) -> Option<Rejection> {
        let c = &self.config;
        let (w, d, h) = (grasp.width, grasp.depth, grasp.height);
        let fw = c.finger_width;
        let regions = Regions::new(grasp, c);
        let palm = regions.palm;
        let v3 = c.voxel_size.powi(3);
        let volume_finger = h * (d - palm) * fw / v3;
        let volume_back = h * (w + 2.0 * fw) * (palm - regions.x_lo) / v3;
        let volume = 2.0 * volume_finger + volume_back;
        let collides = |body: usize| body as f32 / (volume + 1e-6) > c.collision_threshold;
        let rt = grasp.rotation.transpose();
        let (mut body, mut inner) = (0usize, 0usize);
        let (lo, hi) = regions.bounds(grasp, 0.0);
        let scan = self.grid.try_for_each_in_box(&lo, &hi, |_, p| {
            match regions.classify(&(rt * (p.coords - grasp.translation)), 0.0) {
                Region::Body => {
                    body += 1;
                    // The verdict cannot change once the threshold is passed.
                    if collides(body) {
                        return ControlFlow::Break(());
                    }
                }
                Region::Inner => inner += 1,
                Region::Outside => {}
            }
            ControlFlow::Continue(())
        });
        if scan.is_break() || collides(body) {
            return Some(Rejection::Points);
        }
        if let Some((volumes, grow)) = &self.volumes {
            let (lo, hi) = regions.bounds(grasp, *grow);
            let scan = volumes.try_for_each_in_box(&lo, &hi, |_, p| {
                let q = rt * (p.coords - grasp.translation);
                if regions.classify(&q, *grow) == Region::Body {
                    body += 1;
                    if collides(body) {
                        return ControlFlow::Break(());
                    }
                }
                ControlFlow::Continue(())
            });
            if scan.is_break() {
                return Some(Rejection::Points);
            }
        }
        if let Some(empty) = c.empty_threshold
            && (inner as f32 / (h * (d - palm) * w / v3)) < empty
        {
            return Some(Rejection::Empty);
        }
        None
    }

    /// [`Self::check`] followed by the table test when a plane is given.
    pub fn check_with_table(&self, grasp: &Grasp, table: Option<&TablePlane>) -> Option<Rejection> {
        self.check(grasp).or_else(|| {
            table
                .filter(|t| below_table(grasp, t, &self.config))
                .map(|_| Rejection::Table)
        })
    }

    /// Rejections for many grasps (index-aligned); `None` = kept.
    pub fn check_all(
        &self,
        grasps: &[Grasp],
        table: Option<&TablePlane>,
    ) -> Vec<Option<Rejection>> {
        grasps
            .iter()
            .map(|g| self.check_with_table(g, table))
            .collect()
    }
}

/// Whether any corner of the fingers or the bottom (palm) of the check's
/// gripper model sits lower than `table.clearance` above the plane.
pub fn below_table(grasp: &Grasp, table: &TablePlane, config: &CollisionConfig) -> bool {
    let (d, fw) = (grasp.depth, config.finger_width);
    let outer = grasp.width / 2.0 + fw;
    let half_h = grasp.height / 2.0;
    // Fingers span x in [palm, d]; the bottom adds [palm - fw, palm]; both
    // span y in [-outer, outer] at their outer faces, so the hull's corners are:
    let xs = [d, config.palm_x(d) - fw];
    for x in xs {
        for y in [-outer, outer] {
            for z in [-half_h, half_h] {
                let p = Point3::from(grasp.translation + grasp.rotation * Vector3::new(x, y, z));
                if table.height(&p) < table.clearance {
                    return true;
                }
            }
        }
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grasp::views::rotation_from_approach;

    /// Surface points of an axis-aligned box at 5 mm spacing.
    fn box_points(centre: Vector3, half: Vector3) -> Vec<Point3> {
        let step = 0.005;
        let n = |h: f32| (2.0 * h / step).round() as i32;
        let mut pts = Vec::new();
        for i in 0..=n(half.x) {
            for j in 0..=n(half.y) {
                for k in 0..=n(half.z) {
                    let on_face = i == 0
                        || j == 0
                        || k == 0
                        || i == n(half.x)
                        || j == n(half.y)
                        || k == n(half.z);
                    if on_face {
                        let p = Vector3::new(i as f32, j as f32, k as f32) * step - half + centre;
                        pts.push(Point3::from(p));
                    }
                }
            }
        }
        pts
    }

    /// A top-down grasp (approach −z) at `t`, closing along x.
    fn top_down(t: Vector3, width: f32, depth: f32) -> Grasp {
        let r = rotation_from_approach(&-Vector3::z(), std::f32::consts::FRAC_PI_2);
        assert!(r.column(1).x.abs() > 0.999);
        Grasp {
            width,
            depth,
            rotation: r,
            translation: t,
            ..Grasp::default()
        }
    }

    // A 4 x 4 x 6 cm box standing on z = 0, top at z = 0.06.
    fn scene() -> Vec<Point3> {
        box_points(Vector3::new(0.0, 0.0, 0.03), Vector3::new(0.02, 0.02, 0.03))
    }

    #[test]
    fn finger_through_the_box_is_rejected_and_free_grasp_kept() {
        let det = CollisionDetector::new(&scene(), &[], CollisionConfig::default());
        // Around the box: 8 cm opening, fingertips 2 cm below the top face.
        let around = top_down(Vector3::new(0.0, 0.0, 0.06), 0.08, 0.02);
        assert_eq!(det.check(&around), None);
        // Shifted 3.5 cm along x: one finger runs down through the box.
        let through = top_down(Vector3::new(0.035, 0.0, 0.06), 0.08, 0.02);
        assert_eq!(det.check(&through), Some(Rejection::Points));
        // Too narrow: both fingers inside the box's walls.
        let narrow = top_down(Vector3::new(0.0, 0.0, 0.06), 0.03, 0.02);
        assert_eq!(det.check(&narrow), Some(Rejection::Points));
        // Empty test: a grasp in free space holds nothing.
        let config = CollisionConfig {
            empty_threshold: Some(0.01),
            ..CollisionConfig::default()
        };
        let det = CollisionDetector::new(&scene(), &[], config);
        assert_eq!(det.check(&around), None);
        assert_eq!(
            det.check(&top_down(Vector3::new(0.3, 0.0, 0.06), 0.08, 0.02)),
            Some(Rejection::Empty)
        );
    }

    #[test]
    fn palm_under_the_table_is_rejected() {
        let det = CollisionDetector::new(&scene(), &[], CollisionConfig::default());
        let table = TablePlane {
            normal: Vector3::z(),
            offset: 0.0,
            clearance: 0.0,
        };
        let around = top_down(Vector3::new(0.0, 0.0, 0.06), 0.08, 0.02);
        assert_eq!(det.check_with_table(&around, Some(&table)), None);
        // Approaching from below the table (+z): the palm is under it.
        let r = rotation_from_approach(&Vector3::z(), 0.0);
        let from_below = Grasp {
            rotation: r,
            translation: Vector3::new(0.2, 0.0, 0.01),
            ..around
        };
        assert_eq!(det.check(&from_below), None);
        assert_eq!(
            det.check_with_table(&from_below, Some(&table)),
            Some(Rejection::Table)
        );
        // Fingertips 5 mm into the table at full depth: rejected; a clearance
        // tolerance of -6 mm accepts it.
        let low = top_down(Vector3::new(0.2, 0.0, 0.035), 0.08, 0.04);
        assert!(below_table(&low, &table, det.config()));
        let tolerant = TablePlane {
            clearance: -0.006,
            ..table
        };
        assert!(!below_table(&low, &tolerant, det.config()));
    }

    #[test]
    fn occupancy_points_count_only_when_included() {
        // Predicted occupied voxel centres filling the gap where the right
        // finger goes (the camera never saw them).
        let hidden: Vec<Point3> = (0..4)
            .flat_map(|i| {
                (0..2).map(move |k| {
                    Point3::new(
                        0.2 + 0.045,
                        -0.005 + 0.01 * k as f32,
                        0.045 + 0.01 * i as f32,
                    )
                })
            })
            .collect();
        let grasp = top_down(Vector3::new(0.2, 0.0, 0.08), 0.08, 0.03);
        let observed_only = CollisionDetector::new(&scene(), &[], CollisionConfig::default());
        assert_eq!(observed_only.check(&grasp), None);
        let with_occupancy = CollisionDetector::new(&scene(), &hidden, CollisionConfig::default());
        assert_eq!(with_occupancy.check(&grasp), Some(Rejection::Points));
        assert_eq!(
            with_occupancy.num_points(),
            observed_only.num_points() + hidden.len()
        );
    }

    #[test]
    fn a_finer_grid_needs_a_matching_threshold_to_see_a_small_intrusion() {
        // Four points in one finger, all inside one 1 cm voxel (one centroid:
        // tolerated) but in four 5 mm voxels.
        let grasp = top_down(Vector3::new(0.0, 0.0, 0.1), 0.08, 0.02);
        let sliver: Vec<Point3> = (0..4)
            .map(|k| {
                let (i, j) = ((k % 2) as f32, (k / 2) as f32);
                Point3::new(0.0425 + 0.005 * i, 0.0, 0.0925 + 0.005 * j)
            })
            .collect();
        let check = |voxel_size: f32, collision_threshold: f32| {
            let config = CollisionConfig {
                voxel_size,
                collision_threshold,
                ..CollisionConfig::default()
            };
            CollisionDetector::new(&sliver, &[], config).check(&grasp)
        };
        assert_eq!(check(0.01, 0.01), None);
        // 5 mm voxels: four points of 1,152 voxels pass GSNet's 0.01 ...
        assert_eq!(check(0.005, 0.01), None);
        // ... and not a threshold of two points.
        assert_eq!(check(0.005, 0.0015), Some(Rejection::Points));
    }

    #[test]
    fn one_point_is_below_the_threshold_two_are_not() {
        // Spec §4 worked example: w = 0.08 gives V = 144 voxels, so one
        // downsampled point (1/144 < 0.01) is tolerated and two are not.
        let grasp = top_down(Vector3::new(0.0, 0.0, 0.1), 0.08, 0.02);
        let in_finger = |dz: f32| Point3::new(0.045, 0.0, 0.09 + dz);
        let one = CollisionDetector::new(&[in_finger(0.0)], &[], CollisionConfig::default());
        assert_eq!(one.check(&grasp), None);
        let two = CollisionDetector::new(
            &[in_finger(0.0), in_finger(0.02)],
            &[],
            CollisionConfig::default(),
        );
        assert_eq!(two.check(&grasp), Some(Rejection::Points));
    }

    #[test]
    fn the_evaluated_hands_palm_sits_2_cm_behind_the_grasp_point_at_any_depth() {
        // A 1 cm deep top-down grasp over a lone point 2.5 cm above the grasp
        // point, between the fingers: GSNet's 6 cm fingers put their palm
        // 5 cm back and close around it; the evaluated gripper's palm
        // (x in (-0.03, -0.02]) meets it.
        let shallow = top_down(Vector3::new(0.0, 0.0, 0.1), 0.05, 0.01);
        let point = [Point3::new(0.0, 0.0, 0.125)];
        let any_point = CollisionConfig {
            collision_threshold: 0.0,
            ..CollisionConfig::default()
        };
        let evaluated = CollisionConfig {
            palm_depth: Some(0.02),
            ..any_point
        };
        let gsnet = CollisionDetector::new(&point, &[], any_point);
        assert_eq!(gsnet.check(&shallow), None);
        let graspnet = CollisionDetector::new(&point, &[], evaluated);
        assert_eq!(graspnet.check(&shallow), Some(Rejection::Points));
        // At 4 cm depth both hands put the palm at -0.02: the same verdicts.
        let deep = top_down(Vector3::new(0.0, 0.0, 0.08), 0.05, 0.04);
        let below = [Point3::new(0.0, 0.0, 0.085)];
        for config in [any_point, evaluated] {
            let det = CollisionDetector::new(&below, &[], config);
            assert_eq!(det.check(&deep), None, "between the jaws");
            let det = CollisionDetector::new(&[Point3::new(0.0, 0.0, 0.105)], &[], config);
            assert_eq!(det.check(&deep), Some(Rejection::Points), "in the palm");
        }
    }
}
