//! Stand-ins for pieces that the labels work provides on main (per-object
//! label arrays, jaw closing); they exist so that scenes, targets and the
//! evaluator could be written and tested first, and go once the real ones land.

use crate::geometry::{Point3, Vector3};
use crate::grasp::views::{NUM_ANGLES, NUM_DEPTHS, NUM_VIEWS};

/// Grasps per label point: 300 views × 12 angles × 4 depths.
pub const GRASPS_PER_POINT: usize = NUM_VIEWS * NUM_ANGLES * NUM_DEPTHS;

/// Per-object grasp labels in the object frame (layout of the labels module:
/// entry `((p·300 + v)·12 + a)·4 + d`).
#[derive(Clone, Debug, Default)]
pub struct ObjectLabels {
    /// Label (grasp) points on the surface, object frame.
    pub points: Vec<Point3>,
    /// Minimal friction coefficient code: 0 = never force closure, k = μ k/10.
    pub mu: Vec<u8>,
    /// Jaw opening from the contacts (m).
    pub width: Vec<f32>,
    /// The gripper meets the object itself.
    pub self_collision: Vec<bool>,
}

impl ObjectLabels {
    /// Whether grasp `g` is a label positive: force closure at some μ and no
    /// self-collision.
    pub fn positive(&self, g: usize) -> bool {
        self.mu[g] > 0 && !self.self_collision[g]
    }
}

/// Contacts of parallel jaws closed on `model` (object frame, exact ray
/// casts): each jaw starts at `centre ± (width/2)·axis` and moves toward the
/// centre until it touches the surface. Returns (point, outward normal) per
/// jaw, or `None` when a jaw meets nothing before the centre.
pub fn close_jaws(
    model: &crate::synth::objects::ObjectModel,
    centre: &Point3,
    axis: &Vector3,
    width: f32,
) -> Option<[(Point3, Vector3); 2]> {
    let axis = axis.normalize();
    let half = width / 2.0;
    let jaw = |sign: f32| {
        let start = centre + axis * (sign * half);
        let hit = model.cast_local_ray(&start, &(axis * -sign), half, false)?;
        Some((hit.point, hit.normal))
    };
    Some([jaw(1.0)?, jaw(-1.0)?])
}

/// The larger of the two contact angles of the antipodal test (spec §5.1):
/// angle between each contact normal and the line joining the contacts,
/// sign-insensitive. `None` when the contacts coincide.
pub fn antipodal_angle(contacts: &[(Point3, Vector3); 2]) -> Option<f32> {
    let line = contacts[1].0 - contacts[0].0;
    let len = line.norm();
    if len < 1e-6 {
        return None;
    }
    let line = line / len;
    let angle = |n: &Vector3| n.normalize().dot(&line).abs().min(1.0).acos();
    Some(angle(&contacts[0].1).max(angle(&contacts[1].1)))
}

/// Friction code of an antipodal contact angle: the smallest k in 1..=10 with
/// angle ≤ atan(k/10), or 0.
pub fn mu_code(angle: f32) -> u8 {
    (1..=10u8)
        .find(|&k| angle <= (k as f32 / 10.0).atan())
        .unwrap_or(0)
}

/// A plain per-object labeller (stand-in for the labels module): up to
/// `max_points` surface points at 5 mm, and for each of the 300·12·4 grasps
/// the jaws closed from the full 0.1 m opening at the fingertip line, width
/// = contact distance + 1 cm (≤ 0.1), μ from the antipodal angle, and
/// self-collision of the evaluation gripper with the object.
pub fn compute_labels(
    model: &crate::synth::objects::ObjectModel,
    max_points: usize,
) -> ObjectLabels {
    use crate::grasp::views::{angle_bin, depth_bin, rotation_from_approach, template_views};
    use crate::synth::collide::{GripperPose, SceneCollider};
    use crate::synth::scene::Scene;
    use rayon::prelude::*;
    let all = model.surface_points(0.005);
    let stride = all.len().div_ceil(max_points.max(1)).max(1);
    let points: Vec<Point3> = all.into_iter().step_by(stride).collect();
    let scene = Scene::from_poses(vec![(
        0,
        model.shape.clone(),
        crate::geometry::Isometry3::identity(),
    )]);
    let collider = SceneCollider::new(&scene, |_| &[]);
    let views = template_views();
    let per_point: Vec<(Vec<u8>, Vec<f32>, Vec<bool>)> = points
        .par_iter()
        .map(|p| {
            let mut mu = Vec::with_capacity(GRASPS_PER_POINT);
            let mut width = Vec::with_capacity(GRASPS_PER_POINT);
            let mut self_collision = Vec::with_capacity(GRASPS_PER_POINT);
            for view in views.iter() {
                let approach = -view;
                for a in 0..NUM_ANGLES {
                    let rotation = rotation_from_approach(&approach, angle_bin(a));
                    let axis = rotation.column(1).into_owned();
                    for d in 0..NUM_DEPTHS {
                        let depth = depth_bin(d);
                        let centre = p + approach * depth;
                        let (code, w) =
                            match close_jaws(model, &centre, &axis, crate::grasp::MAX_WIDTH) {
                                Some(c) => {
                                    let w = (c[0].0 - c[1].0).norm() + 0.01;
                                    let code = if w <= crate::grasp::MAX_WIDTH {
                                        antipodal_angle(&c).map_or(0, mu_code)
                                    } else {
                                        0
                                    };
                                    (code, w.min(crate::grasp::MAX_WIDTH))
                                }
                                None => (0, crate::grasp::MAX_WIDTH),
                            };
                        let gripper = GripperPose {
                            rotation,
                            translation: p.coords,
                            width: w,
                            depth,
                        };
                        let hit = code > 0
                            && collider.collides_with_objects(
                                &gripper,
                                &gripper.part_boxes(),
                                None,
                            );
                        mu.push(code);
                        width.push(w);
                        self_collision.push(hit);
                    }
                }
            }
            (mu, width, self_collision)
        })
        .collect();
    let mut labels = ObjectLabels {
        points,
        ..Default::default()
    };
    for (mu, width, sc) in per_point {
        labels.mu.extend(mu);
        labels.width.extend(width);
        labels.self_collision.extend(sc);
    }
    labels
}
