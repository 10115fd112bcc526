//! Closing parallel jaws on exact geometry and the antipodal force-closure
//! test, shared by the label generator and the evaluator (graspnet-spec §5.1,
//! §5 step 6), all in the object frame.
//!
//! Jaws: each starts at `centre ± (width/2)·axis` and moves toward the centre
//! (dex-net's walk of length width/2); its contact is the first surface it
//! meets, found by an exact ray cast. A jaw that starts inside the object, or
//! meets nothing before the centre, gives no grasp.
//!
//! Force closure (Nguyen, sign-insensitive as dex-net's `use_abs_value`): with
//! `d̂` the unit line between the contacts, the grasp holds at friction μ iff
//! `arccos(|n̂_i·d̂|) <= atan μ` at both contacts; coincident contacts fail.

use crate::geometry::{Point3, Vector3};
use crate::synth::raycast::ExactShape;

/// A jaw contact: surface point and outward unit normal (object frame).
pub type Contact = (Point3, Vector3);

/// Friction coefficients of the label codes: code k (1..=10) means μ = k/10.
pub const LABEL_FRICTION_STEPS: u8 = 10;

/// The evaluator's μ list, in the order it is tried (spec §5 step 6).
pub const EVAL_FRICTIONS: [f32; 6] = [1.2, 1.0, 0.8, 0.6, 0.4, 0.2];

/// Contacts of jaws closed on `shape` along `axis` around `centre`, from an
/// opening of `width`; `None` if a jaw starts inside the shape or finds no
/// surface before the centre.
pub fn close_jaws(
    shape: &ExactShape,
    centre: &Point3,
    axis: &Vector3,
    width: f32,
) -> Option<[Contact; 2]> {
    let axis = axis.normalize();
    let half = width / 2.0;
    let jaw = |sign: f32| {
        let start = centre + axis * (sign * half);
        let (distance, normal) = shape.cast_ray(&start, &(axis * -sign), half, true)?;
        (distance > 0.0).then(|| (start - axis * (sign * distance), normal))
    };
    Some([jaw(-1.0)?, jaw(1.0)?])
}

/// The larger of the two contact angles (rad): each normal against the line
/// joining the contacts, sign-insensitive. `None` when the contacts coincide.
pub fn antipodal_angle(contacts: &[Contact; 2]) -> Option<f32> {
    let line = contacts[1].0 - contacts[0].0;
    let len = line.norm();
    if len < 1e-6 {
        return None;
    }
    let line = line / len;
    let angle = |n: &Vector3| n.normalize().dot(&line).abs().min(1.0).acos();
    Some(angle(&contacts[0].1).max(angle(&contacts[1].1)))
}

/// Whether the contacts are force closure at friction coefficient `mu`.
pub fn force_closure(contacts: &[Contact; 2], mu: f32) -> bool {
    antipodal_angle(contacts).is_some_and(|a| a <= mu.atan())
}

/// The label code of the smallest μ ∈ {0.1, …, 1.0} at which the contacts
/// are force closure: k for μ = k/10, 0 when none is.
pub fn min_friction_code(contacts: &[Contact; 2]) -> u8 {
    let Some(angle) = antipodal_angle(contacts) else {
        return 0;
    };
    (1..=LABEL_FRICTION_STEPS)
        .find(|&k| angle <= (f32::from(k) / 10.0).atan())
        .unwrap_or(0)
}

/// The evaluator's quality of a (collision-free) grasp: walking μ down the
/// list [1.2, 1.0, …, 0.2], the last μ at which force closure still holds
/// without a break; −1 when it fails at 1.2 or there are no contacts.
pub fn eval_quality(contacts: Option<&[Contact; 2]>) -> f32 {
    let Some(contacts) = contacts else {
        return -1.0;
    };
    let mut quality = -1.0;
    for mu in EVAL_FRICTIONS {
        if !force_closure(contacts, mu) {
            break;
        }
        quality = mu;
    }
    quality
}

#[cfg(test)]
mod tests {
    use parry3d::shape::SharedShape;

    use super::*;

    fn cube(half: f32) -> ExactShape {
        ExactShape::new(&SharedShape::cuboid(half, half, half))
    }

    #[test]
    fn box_across_parallel_faces_is_force_closure_at_lowest_mu() {
        let shape = cube(0.02);
        let contacts =
            close_jaws(&shape, &Point3::new(0.0, 0.005, -0.01), &Vector3::x(), 0.1).unwrap();
        assert!((contacts[0].0.x + 0.02).abs() < 1e-6 && (contacts[1].0.x - 0.02).abs() < 1e-6);
        assert_eq!(antipodal_angle(&contacts), Some(0.0));
        assert_eq!(min_friction_code(&contacts), 1);
        assert!(force_closure(&contacts, 0.1));
        assert_eq!(eval_quality(Some(&contacts)), 0.2);
    }

    #[test]
    fn grasp_through_sphere_centre_is_force_closure_at_lowest_mu() {
        let shape = ExactShape::new(&SharedShape::ball(0.03));
        let axis = Vector3::new(0.3, -0.5, 0.8).normalize();
        let contacts = close_jaws(&shape, &Point3::origin(), &axis, 0.1).unwrap();
        assert!((contacts[1].0 - contacts[0].0).norm() - 0.06 < 1e-5);
        assert!(antipodal_angle(&contacts).unwrap() < 1e-3);
        assert_eq!(min_friction_code(&contacts), 1);
        // Off-centre chords tilt the normals: 1 cm off a 3 cm sphere is asin(1/3) = 19.5°.
        let off = close_jaws(&shape, &Point3::new(0.0, 0.01, 0.0), &Vector3::x(), 0.1).unwrap();
        let angle = antipodal_angle(&off).unwrap();
        assert!((angle - (1.0f32 / 3.0).asin()).abs() < 1e-4, "{angle}");
        assert_eq!(min_friction_code(&off), 4); // tan 19.47° = 0.354 -> μ 0.4
    }

    #[test]
    fn grasp_across_a_box_edge_follows_the_analytic_contact_angle() {
        // Jaws closing along a direction tilted by θ in the xy plane, through
        // the cube's centre: both contacts lie on the x faces, whose normals
        // make angle θ with the closing line, so FC needs μ >= tan θ.
        let shape = cube(0.02);
        for theta_deg in [10.0f32, 25.0, 40.0] {
            let theta = theta_deg.to_radians();
            let axis = Vector3::new(theta.cos(), theta.sin(), 0.0);
            let contacts = close_jaws(&shape, &Point3::origin(), &axis, 0.1).unwrap();
            let angle = antipodal_angle(&contacts).unwrap();
            assert!((angle - theta).abs() < 1e-4, "{theta_deg}: {angle}");
            let needed = theta.tan();
            assert!(!force_closure(&contacts, needed * 0.98));
            assert!(force_closure(&contacts, needed * 1.02));
            let code = min_friction_code(&contacts);
            assert_eq!(code, (needed * 10.0).ceil() as u8, "{theta_deg}");
        }
        // Beyond 45° the jaws meet the y faces instead: the angle is 90° − θ.
        let theta = 60f32.to_radians();
        let contacts = close_jaws(
            &shape,
            &Point3::origin(),
            &Vector3::new(theta.cos(), theta.sin(), 0.0),
            0.1,
        )
        .unwrap();
        assert!((antipodal_angle(&contacts).unwrap() - 30f32.to_radians()).abs() < 1e-4);
        // Across the edge between the +x and −y faces: a chord at 30° from x
        // through (0.019, 0, 0) enters the −y face (60° to its normal) and
        // leaves the +x face (30°): FC needs μ >= tan 60° = 1.73, beyond
        // every label and eval μ.
        let edge = |deg: f32| {
            let t = deg.to_radians();
            close_jaws(
                &shape,
                &Point3::new(0.019, 0.0, 0.0),
                &Vector3::new(t.cos(), t.sin(), 0.0),
                0.1,
            )
            .unwrap()
        };
        let contacts = edge(30.0);
        assert!((antipodal_angle(&contacts).unwrap() - 60f32.to_radians()).abs() < 1e-4);
        let needed = 60f32.to_radians().tan();
        assert!(
            !force_closure(&contacts, needed * 0.98) && force_closure(&contacts, needed * 1.02)
        );
        assert_eq!(min_friction_code(&contacts), 0);
        assert_eq!(eval_quality(Some(&contacts)), -1.0);
        // At 50° the angles are 40° and 50°: FC from μ = tan 50° = 1.19 up,
        // so the evaluator scores 1.2 and no label μ (≤ 1.0) suffices.
        let contacts = edge(50.0);
        assert!((antipodal_angle(&contacts).unwrap() - 50f32.to_radians()).abs() < 1e-4);
        assert_eq!(min_friction_code(&contacts), 0);
        assert_eq!(eval_quality(Some(&contacts)), 1.2);
    }

    #[test]
    fn missing_or_inside_jaws_give_no_grasp() {
        let shape = cube(0.02);
        // Line beside the cube.
        assert!(close_jaws(&shape, &Point3::new(0.0, 0.05, 0.0), &Vector3::x(), 0.1).is_none());
        // Opening narrower than the cube: jaws start inside.
        assert!(close_jaws(&shape, &Point3::origin(), &Vector3::x(), 0.03).is_none());
        // Object entirely on one side of the centre: the far jaw meets nothing.
        assert!(close_jaws(&shape, &Point3::new(-0.03, 0.0, 0.0), &Vector3::x(), 0.1).is_none());
        assert_eq!(eval_quality(None), -1.0);
    }
}
