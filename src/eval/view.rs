//! Scoring one view's grasps exactly as graspnetAPI's `eval_scene` does
//! (spec §5), on the exact scene geometry:
//! 1. clip widths to [0, 0.1]; NMS (0.03 m, 30°);
//! 2. assign each grasp to the object owning the nearest 8 mm model point;
//! 3. at most 10 per object, then the pooled top 50 (with ties);
//! 4. collision of the evaluation gripper with every object and the table,
//!    and the empty test: either gives quality −1;
//! 5. otherwise close the jaws on the object's exact shape along the closing
//!    axis at the fingertip line and take the smallest μ ∈ {0.2, …, 1.2} whose
//!    friction cone holds both contact normals (−1 if none);
//! 6. precision@k (denominator k) for k = 1..50 and each μ.
//!
//! Each ranked grasp's [`Outcome`] says which of these tests it failed, so an
//! eval can tell grasps that hit the scene from grasps that slip.

use crate::eval::ap::{FAILED, FRICTION_STEPS, TOP_K, select_ranked, view_precision};
use crate::geometry::{Isometry3, Point3};
use crate::grasp::nms::{NmsConfig, grasp_nms};
use crate::grasp::{Grasp, MAX_WIDTH};
use crate::synth::collide::{GripperPose, SceneCollider};
use crate::synth::contact::{close_jaws, eval_quality};
use crate::synth::objects::ObjectModel;
use crate::synth::scene::Scene;

/// What happened to one ranked grasp, in the order the tests run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// The gripper reaches below the table plane.
    HitsTable,
    /// The gripper meets an object other than the grasped one.
    HitsClutter,
    /// The gripper meets only the grasped object (jaws too narrow or too deep).
    HitsTarget,
    /// Too few object points between the jaws.
    Empty,
    /// A jaw starts inside the object, or closes on nothing.
    NoContact,
    /// The contacts are not force closure at μ = 1.2.
    Slips,
    /// Force closure at some μ ≤ 1.2 (the grasp's quality).
    Holds,
}

/// Ranked grasps counted by [`Outcome`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct OutcomeCounts {
    pub hits_table: usize,
    pub hits_clutter: usize,
    pub hits_target: usize,
    pub empty: usize,
    pub no_contact: usize,
    pub slips: usize,
    pub holds: usize,
}

impl OutcomeCounts {
    pub fn add(&mut self, outcome: Outcome) {
        match outcome {
            Outcome::HitsTable => self.hits_table += 1,
            Outcome::HitsClutter => self.hits_clutter += 1,
            Outcome::HitsTarget => self.hits_target += 1,
            Outcome::Empty => self.empty += 1,
            Outcome::NoContact => self.no_contact += 1,
            Outcome::Slips => self.slips += 1,
            Outcome::Holds => self.holds += 1,
        }
    }

    pub fn merge(&mut self, other: &Self) {
        self.hits_table += other.hits_table;
        self.hits_clutter += other.hits_clutter;
        self.hits_target += other.hits_target;
        self.empty += other.empty;
        self.no_contact += other.no_contact;
        self.slips += other.slips;
        self.holds += other.holds;
    }

    /// Grasps that met the table or an object.
    pub fn hits(&self) -> usize {
        self.hits_table + self.hits_clutter + self.hits_target
    }

    pub fn total(&self) -> usize {
        self.hits() + self.empty + self.no_contact + self.slips + self.holds
    }

    /// `count`'s share of the counted grasps (0 when none were counted).
    pub fn share(&self, count: usize) -> f64 {
        count as f64 / self.total().max(1) as f64
    }

    /// Each outcome's share of the counted grasps.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "hits_table": self.share(self.hits_table),
            "hits_clutter": self.share(self.hits_clutter),
            "hits_target": self.share(self.hits_target),
            "empty": self.share(self.empty),
            "no_contact": self.share(self.no_contact),
            "slips": self.share(self.slips),
            "holds": self.share(self.holds),
        })
    }
}

/// The result of scoring one view.
#[derive(Clone, Debug)]
pub struct ViewScore {
    /// Precision@k per μ, k = 1..50.
    pub precision: [[f32; FRICTION_STEPS.len()]; TOP_K],
    /// The ranked grasps (camera frame), best first, with their object ids.
    pub ranked: Vec<Grasp>,
    /// Quality of each ranked grasp (μ, or −1).
    pub qualities: Vec<f32>,
    /// Outcomes of the ranked grasps that precision counts (the first 50).
    pub outcomes: OutcomeCounts,
}

/// One view of a scene prepared for scoring.
pub struct ViewJudge<'a> {
    /// The scene.
    pub scene: &'a Scene,
    /// Its collision geometry and model points.
    pub collider: &'a SceneCollider,
    /// The library objects, by library index (exact jaw closing).
    pub models: &'a [ObjectModel],
    /// Camera pose in the table frame.
    pub table_from_camera: Isometry3,
}

impl ViewJudge<'_> {
    /// A camera-frame grasp as a table-frame gripper pose.
    pub fn gripper_pose(&self, grasp: &Grasp) -> GripperPose {
        let r = self
            .table_from_camera
            .rotation
            .to_rotation_matrix()
            .into_inner();
        GripperPose {
            rotation: r * grasp.rotation,
            translation: (self.table_from_camera * Point3::from(grasp.translation)).coords,
            width: grasp.width.clamp(0.0, MAX_WIDTH),
            depth: grasp.depth,
        }
    }

    /// The object a grasp is on: the owner of the model point nearest its
    /// centre (spec §5 step 2; 0 when the scene has none).
    pub fn object_of(&self, grasp: &Grasp) -> u16 {
        let centre = self.table_from_camera * Point3::from(grasp.translation);
        self.collider.nearest_object(&centre).unwrap_or(0)
    }

    /// The outcome and quality (μ, or −1) of one grasp against `object_id`
    /// (spec §5 steps 5–6).
    pub fn judge(&self, grasp: &Grasp, object_id: u16) -> (Outcome, f32) {
        let gripper = self.gripper_pose(grasp);
        let boxes = gripper.part_boxes();
        if SceneCollider::hits_table(&boxes) {
            return (Outcome::HitsTable, FAILED);
        }
        if self
            .collider
            .collides_with_objects(&gripper, &boxes, Some(object_id))
        {
            return (Outcome::HitsClutter, FAILED);
        }
        if self
            .collider
            .collides_with_object(&gripper, &boxes, object_id)
        {
            return (Outcome::HitsTarget, FAILED);
        }
        if self.collider.is_empty(&gripper) {
            return (Outcome::Empty, FAILED);
        }
        let object = self.scene.objects.iter().find(|o| o.id == object_id);
        let Some((object, model)) =
            object.and_then(|o| self.models.get(o.library_index).map(|m| (o, m)))
        else {
            return (Outcome::NoContact, FAILED);
        };
        let object_from_table = object.table_from_object.inverse();
        let tip = gripper.translation + gripper.rotation.column(0) * gripper.depth;
        let centre = object_from_table * Point3::from(tip);
        let axis = object_from_table.rotation * gripper.rotation.column(1).into_owned();
        let Some(contacts) = close_jaws(model.exact(), &centre, &axis, gripper.width) else {
            return (Outcome::NoContact, FAILED);
        };
        match eval_quality(Some(&contacts)) {
            q if q > 0.0 => (Outcome::Holds, q),
            q => (Outcome::Slips, q),
        }
    }

    /// Scores a view's grasps (camera frame, any order).
    pub fn score(&self, grasps: &[Grasp]) -> ViewScore {
        let clipped: Vec<Grasp> = grasps
            .iter()
            .filter(|g| g.score.is_finite())
            .map(|g| Grasp {
                width: g.width.clamp(0.0, MAX_WIDTH),
                ..*g
            })
            .collect();
        let kept: Vec<Grasp> = grasp_nms(&clipped, &NmsConfig::default())
            .into_iter()
            .map(|i| clipped[i])
            .collect();
        let objects: Vec<u16> = kept.iter().map(|g| self.object_of(g)).collect();
        let scores: Vec<f32> = kept.iter().map(|g| g.score).collect();
        let ranked_index = select_ranked(&scores, &objects);
        let ranked: Vec<Grasp> = ranked_index
            .iter()
            .map(|&i| Grasp {
                object_id: objects[i] as i32,
                ..kept[i]
            })
            .collect();
        let judged: Vec<(Outcome, f32)> = ranked
            .iter()
            .map(|g| self.judge(g, g.object_id as u16))
            .collect();
        let mut outcomes = OutcomeCounts::default();
        judged
            .iter()
            .take(TOP_K)
            .for_each(|&(outcome, _)| outcomes.add(outcome));
        let qualities: Vec<f32> = judged.iter().map(|&(_, q)| q).collect();
        ViewScore {
            precision: view_precision(&qualities),
            ranked,
            qualities,
            outcomes,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::ap::ApAccumulator;
    use crate::geometry::Vector3;
    use crate::grasp::views::rotation_from_approach;
    use crate::synth::collide::EMPTY_SAMPLE_SPACING;
    use crate::synth::collide::tests::box_model;

    fn judge_scene() -> (Scene, SceneCollider, Vec<ObjectModel>) {
        // Two 4 cm cubes on the table, 20 cm apart.
        let cube = box_model(0.04, 0.04, 0.04);
        let points = cube.surface_points(EMPTY_SAMPLE_SPACING);
        let scene = Scene::from_poses(vec![
            (
                0,
                cube.shape.clone(),
                Isometry3::translation(-0.1, 0.0, 0.02),
            ),
            (
                0,
                cube.shape.clone(),
                Isometry3::translation(0.1, 0.0, 0.02),
            ),
        ]);
        let collider = SceneCollider::new(&scene, |_| &points);
        (scene, collider, vec![cube])
    }

    /// Camera straight above the origin looking down: camera frame = table frame
    /// rotated 180° about x, at height 0.5.
    fn camera() -> Isometry3 {
        crate::synth::render::look_at(&Point3::new(0.0, -0.0001, 0.5), &Point3::origin())
    }

    /// A top-down grasp (table frame) on the cube at x, across its faces, as a
    /// camera-frame grasp; `tilt` rotates the closing axis off the face normal.
    fn top_grasp(x: f32, angle: f32, width: f32, score: f32) -> Grasp {
        let cam = camera();
        let r_table = rotation_from_approach(&Vector3::new(0.0, 0.0, -1.0), angle);
        let t_table = Point3::new(x, 0.0, 0.04);
        let camera_from_table = cam.inverse();
        Grasp {
            score,
            width,
            height: 0.02,
            depth: 0.02,
            rotation: camera_from_table.rotation.to_rotation_matrix().into_inner() * r_table,
            translation: (camera_from_table * t_table).coords,
            object_id: -1,
        }
    }

    #[test]
    fn parallel_faces_are_force_closure_at_the_lowest_mu() {
        let (scene, collider, models) = judge_scene();
        let judge = ViewJudge {
            scene: &scene,
            collider: &collider,
            models: &models,
            table_from_camera: camera(),
        };
        assert_eq!(judge.judge(&top_grasp(0.1, 0.0, 0.06, 1.0), 2).1, 0.2);
        // Closing axis 30° off the face normal: contacts on two adjacent faces?
        // No: a 30° tilt on a cube still hits the two opposite faces, each normal
        // 30° off the line between the contacts, so μ ≥ tan 30° = 0.577 → 0.6.
        assert_eq!(
            judge
                .judge(&top_grasp(0.1, 30f32.to_radians(), 0.08, 1.0), 2)
                .1,
            0.6
        );
        // Too narrow: the fingers cut into the cube.
        assert_eq!(judge.judge(&top_grasp(0.1, 0.0, 0.03, 1.0), 2).1, FAILED);
        // Over empty table: empty grasp.
        assert_eq!(judge.judge(&top_grasp(0.0, 0.0, 0.06, 1.0), 1).1, FAILED);
        // The outcomes say which test each failure failed.
        let outcome = |g: &Grasp, id| judge.judge(g, id).0;
        assert_eq!(outcome(&top_grasp(0.1, 0.0, 0.06, 1.0), 2), Outcome::Holds);
        assert_eq!(
            outcome(&top_grasp(0.1, 0.0, 0.03, 1.0), 2),
            Outcome::HitsTarget
        );
        assert_eq!(outcome(&top_grasp(0.0, 0.0, 0.06, 1.0), 1), Outcome::Empty);
        // Cube 2's too-narrow grasp, said to be on cube 1: cube 2 is clutter.
        assert_eq!(
            outcome(&top_grasp(0.1, 0.0, 0.03, 1.0), 1),
            Outcome::HitsClutter
        );
        // The same empty grasp lowered 3.5 cm: its fingertips go below the table.
        let low = Grasp {
            translation: (camera().inverse() * Point3::new(0.0, 0.0, 0.005)).coords,
            ..top_grasp(0.0, 0.0, 0.06, 1.0)
        };
        assert_eq!(outcome(&low, 1), Outcome::HitsTable);
        // Assigned to an object the scene does not have: nothing to close on.
        assert_eq!(
            outcome(&top_grasp(0.1, 0.0, 0.06, 1.0), 9),
            Outcome::NoContact
        );
    }

    #[test]
    fn a_hand_made_view_scores_as_computed_by_hand() {
        let (scene, collider, models) = judge_scene();
        let judge = ViewJudge {
            scene: &scene,
            collider: &collider,
            models: &models,
            table_from_camera: camera(),
        };
        // Cube 2: one good grasp (q 0.2) and a near-duplicate that NMS removes.
        // Cube 1: a tilted grasp (q 0.6) and a colliding one.
        let grasps = [
            top_grasp(0.1, 0.0, 0.06, 0.9),
            top_grasp(0.1, 0.05, 0.06, 0.8),
            top_grasp(-0.1, 30f32.to_radians(), 0.08, 0.7),
            top_grasp(-0.1, 90f32.to_radians(), 0.03, 0.6),
        ];
        let score = judge.score(&grasps);
        assert_eq!(score.ranked.len(), 3);
        assert_eq!(score.qualities, vec![0.2, 0.6, FAILED]);
        let expected = OutcomeCounts {
            holds: 2,
            hits_target: 1,
            ..Default::default()
        };
        assert_eq!(score.outcomes, expected);
        assert_eq!(score.outcomes.to_json()["hits_target"], 1.0 / 3.0);
        assert_eq!(
            score.ranked.iter().map(|g| g.object_id).collect::<Vec<_>>(),
            vec![2, 1, 1]
        );
        let mut acc = ApAccumulator::default();
        acc.add(&score.precision);
        // μ = 0.2: 1/k; μ ≥ 0.6: 1 at k = 1, then 2/k.
        let h: f64 = (1..=50).map(|k| 1.0 / k as f64).sum::<f64>() / 50.0;
        let two: f64 = (1.0 + (2..=50).map(|k| 2.0 / k as f64).sum::<f64>()) / 50.0;
        assert!((acc.ap_at(0.2) - 100.0 * h).abs() < 1e-3);
        assert!((acc.ap_at(0.4) - 100.0 * h).abs() < 1e-3);
        assert!((acc.ap_at(0.6) - 100.0 * two).abs() < 1e-3);
        assert!((acc.ap() - 100.0 * (2.0 * h + 4.0 * two) / 6.0).abs() < 1e-3);
    }
}
