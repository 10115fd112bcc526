//! GSNet's training augmentation (graspnet-spec §2.10): mirror x → −x with
//! probability 0.5, then rotate about the camera x axis by an angle uniform in
//! [−30°, +30°]. One orthogonal matrix A (det ±1) maps camera points to
//! augmented points.
//!
//! The labels live in the original camera frame, so instead of transforming
//! every object pose and label (as GSNet does), the trainer maps what the
//! network produces back: seed and query positions by Aᵀ (A is orthogonal),
//! view indices by [`Augmentation::view_map`], and a label crop rotation R by
//! A·R·D with D = diag(1, 1, det A) so it stays a rotation. Under a mirror the
//! in-plane angle θ of a grasp R·Rx(θ) becomes −θ (≡ π − θ, the jaws are
//! symmetric under a half turn), hence [`Augmentation::angle_map`]. Width and
//! depth are unchanged, and per-point labels (objectness, graspness) are too.

use rand::Rng;

use crate::geometry::{Matrix3, Point3, Vector3};

/// Largest rotation about the camera x axis (rad), GSNet's ±30°.
pub const MAX_ROTATION: f32 = std::f32::consts::PI / 6.0;
/// Probability of the x mirror.
pub const MIRROR_PROBABILITY: f64 = 0.5;

/// One sampled augmentation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Augmentation {
    /// Maps original camera-frame points to augmented ones; orthogonal.
    pub matrix: Matrix3,
    pub mirrored: bool,
    /// Rotation about camera x (rad).
    pub angle: f32,
}

impl Augmentation {
    /// No augmentation.
    pub fn identity() -> Self {
        Self::new(false, 0.0)
    }

    /// Mirror (optional) then rotate about x by `angle`.
    pub fn new(mirrored: bool, angle: f32) -> Self {
        let (s, c) = angle.sin_cos();
        let rotation = Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c);
        let mirror =
            Matrix3::from_diagonal(&Vector3::new(if mirrored { -1.0 } else { 1.0 }, 1.0, 1.0));
        Self {
            matrix: rotation * mirror,
            mirrored,
            angle,
        }
    }

    /// Draws GSNet's augmentation from `rng`.
    pub fn sample(rng: &mut impl Rng) -> Self {
        let mirrored = rng.random_bool(MIRROR_PROBABILITY);
        let angle = rng.random_range(-MAX_ROTATION..=MAX_ROTATION);
        Self::new(mirrored, angle)
    }

    /// An original camera-frame point in the augmented frame.
    pub fn apply(&self, p: &Point3) -> Point3 {
        Point3::from(self.matrix * p.coords)
    }

    /// An augmented-frame point back in the original camera frame.
    pub fn to_original(&self, p: &Point3) -> Point3 {
        Point3::from(self.matrix.transpose() * p.coords)
    }

    /// A rotation given in the original frame (a label crop rotation) as the
    /// proper rotation of the same gripper in the augmented frame.
    pub fn rotation(&self, original: &Matrix3) -> Matrix3 {
        let d = Matrix3::from_diagonal(&Vector3::new(
            1.0,
            1.0,
            if self.mirrored { -1.0 } else { 1.0 },
        ));
        self.matrix * original * d
    }

    /// For each template view j of the augmented frame, the template view of
    /// the original frame nearest to Aᵀ·v_j (1-NN, as GSNet re-indexes
    /// views): label index to read for augmented view j.
    pub fn view_map(&self, views: &[Vector3]) -> Vec<usize> {
        let back = self.matrix.transpose();
        views
            .iter()
            .map(|v| {
                let target = back * v;
                views
                    .iter()
                    .enumerate()
                    .max_by(|a, b| a.1.dot(&target).total_cmp(&b.1.dot(&target)))
                    .map_or(0, |(k, _)| k)
            })
            .collect()
    }

    /// For each in-plane angle index of the augmented frame, the angle index
    /// of the original labels (θ_a = a·π/n): the identity, or a → (n − a) mod n
    /// under a mirror.
    pub fn angle_map(&self, num_angles: usize) -> Vec<usize> {
        (0..num_angles)
            .map(|a| {
                if self.mirrored {
                    (num_angles - a) % num_angles
                } else {
                    a
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grasp::views::{rotation_from_approach, template_views};
    use rand::SeedableRng;

    /// Rx(θ), the in-plane rotation about the approach.
    fn rotation_x(theta: f32) -> Matrix3 {
        let (s, c) = theta.sin_cos();
        Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
    }

    #[test]
    fn sampled_augmentations_are_orthogonal_and_within_range() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut mirrors = 0;
        for _ in 0..200 {
            let aug = Augmentation::sample(&mut rng);
            assert!((aug.matrix * aug.matrix.transpose() - Matrix3::identity()).norm() < 1e-5);
            assert!(
                (aug.matrix.determinant() - if aug.mirrored { -1.0 } else { 1.0 }).abs() < 1e-5
            );
            assert!(aug.angle.abs() <= MAX_ROTATION);
            mirrors += aug.mirrored as usize;
        }
        assert!((70..130).contains(&mirrors), "{mirrors} mirrors of 200");
    }

    #[test]
    fn points_round_trip_and_mirror_flips_x() {
        let aug = Augmentation::new(true, 0.0);
        let p = Point3::new(0.1, -0.2, 0.6);
        assert_eq!(aug.apply(&p), Point3::new(-0.1, -0.2, 0.6));
        let aug = Augmentation::new(true, 0.4);
        assert!((aug.to_original(&aug.apply(&p)) - p).norm() < 1e-6);
    }

    #[test]
    fn mapped_rotation_describes_the_same_gripper_with_the_mapped_angle() {
        // A grasp at angle index a of the original labels, transformed by A,
        // must equal (up to the jaws' half-turn symmetry, a sign on y and z)
        // the grasp at angle_map⁻¹ of the mapped crop rotation.
        let approach = Vector3::new(0.3, -0.2, 0.9);
        let crop = rotation_from_approach(&approach, 0.0);
        for mirrored in [false, true] {
            let aug = Augmentation::new(mirrored, 0.35);
            let map = aug.angle_map(12);
            let crop_aug = aug.rotation(&crop);
            assert!((crop_aug.determinant() - 1.0).abs() < 1e-5);
            for (a_aug, &a_orig) in map.iter().enumerate() {
                let theta = |a: usize| a as f32 * std::f32::consts::PI / 12.0;
                let original = crop * rotation_x(theta(a_orig));
                let physical = aug.matrix * original;
                let predicted = crop_aug * rotation_x(theta(a_aug));
                // Same approach, same closing line, same finger plane.
                assert!((physical.column(0) - predicted.column(0)).norm() < 1e-5);
                let closing = physical.column(1).dot(&predicted.column(1)).abs();
                assert!(
                    (closing - 1.0).abs() < 1e-5,
                    "mirrored {mirrored} angle {a_aug}: {closing}"
                );
            }
        }
    }

    #[test]
    fn view_map_is_the_identity_without_augmentation_and_tracks_the_rotation() {
        let views = template_views();
        let identity = Augmentation::identity().view_map(views);
        assert!(identity.iter().enumerate().all(|(j, &k)| j == k));
        let aug = Augmentation::new(true, -0.3);
        let map = aug.view_map(views);
        for (j, &k) in map.iter().enumerate() {
            // The chosen original view is within the template spacing (~12°).
            let angle = (aug.matrix * views[k])
                .dot(&views[j])
                .clamp(-1.0, 1.0)
                .acos();
            assert!(angle < 0.2, "view {j}: {angle} rad");
        }
    }
}
