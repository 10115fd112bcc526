//! The discretisation of grasp orientation shared by labels, training targets
//! and the model head: the 300 Fibonacci template views (graspnet-spec §2.4),
//! the rotation from (approach, in-plane angle) (spec §1.3), and the 12 angle
//! × 4 depth bins (spec §1.3, §2.7).

use std::sync::OnceLock;

use crate::geometry::{Matrix3, Vector3};

/// Number of template views.
pub const NUM_VIEWS: usize = 300;
/// Number of in-plane angle bins (k·π/12, k = 0..11; a parallel gripper is
/// symmetric under 180°).
pub const NUM_ANGLES: usize = 12;
/// Number of depth bins (0.01, 0.02, 0.03, 0.04 m).
pub const NUM_DEPTHS: usize = 4;

/// In-plane angle of bin `k` (rad): `k·π/12`.
#[inline]
pub fn angle_bin(k: usize) -> f32 {
    k as f32 * std::f32::consts::PI / NUM_ANGLES as f32
}

/// Depth of bin `k` (m): `(k + 1)·0.01`.
#[inline]
pub fn depth_bin(k: usize) -> f32 {
    (k + 1) as f32 * 0.01
}

/// View `i` of the `n`-point Fibonacci sphere (unit length; full sphere):
/// `z = (2i+1)/n - 1`, `x = sqrt(1-z²) cos(2π i φ)`, `y = sqrt(1-z²) sin(2π i φ)`,
/// φ = (√5 - 1)/2. Computed in f64, so the f32 result is correctly rounded.
pub fn fibonacci_view(i: usize, n: usize) -> Vector3 {
    let phi = (5f64.sqrt() - 1.0) / 2.0;
    let z = (2 * i + 1) as f64 / n as f64 - 1.0;
    let r = (1.0 - z * z).max(0.0).sqrt();
    let a = 2.0 * std::f64::consts::PI * i as f64 * phi;
    Vector3::new((r * a.cos()) as f32, (r * a.sin()) as f32, z as f32)
}

/// The 300 template views (computed once).
pub fn template_views() -> &'static [Vector3; NUM_VIEWS] {
    static VIEWS: OnceLock<[Vector3; NUM_VIEWS]> = OnceLock::new();
    VIEWS.get_or_init(|| std::array::from_fn(|i| fibonacci_view(i, NUM_VIEWS)))
}

/// The index of the template view closest in direction to `v` (largest dot
/// product; ties to the lower index).
pub fn nearest_view(v: &Vector3) -> usize {
    let mut best = (0, f32::NEG_INFINITY);
    for (i, t) in template_views().iter().enumerate() {
        let d = t.dot(v);
        if d > best.1 {
            best = (i, d);
        }
    }
    best.0
}

/// Grasp rotation from an approach vector and an in-plane angle (spec §1.3):
/// columns `[â, cosθ·b0 + sinθ·c0, −sinθ·b0 + cosθ·c0]` with
/// `b0 = (−a_y, a_x, 0)/|·|` (or `(0, 1, 0)` when `a_x = a_y = 0`) and
/// `c0 = â × b0`. `approach` need not be unit length but must be non-zero.
pub fn rotation_from_approach(approach: &Vector3, angle: f32) -> Matrix3 {
    let a = approach.normalize();
    let b0 = if approach.x == 0.0 && approach.y == 0.0 {
        Vector3::new(0.0, 1.0, 0.0)
    } else {
        Vector3::new(-approach.y, approach.x, 0.0).normalize()
    };
    let c0 = a.cross(&b0);
    let (s, c) = angle.sin_cos();
    Matrix3::from_columns(&[a, b0 * c + c0 * s, -b0 * s + c0 * c])
}

/// Rotation of (view `view`, angle bin `angle`): approach = −view (spec §1.3).
pub fn view_angle_rotation(view: usize, angle: usize) -> Matrix3 {
    rotation_from_approach(&-template_views()[view], angle_bin(angle))
}

/// All 300 × 12 view/angle rotations, indexed `view * NUM_ANGLES + angle`
/// (computed once; labels evaluate them for every surface point).
pub fn view_angle_rotations() -> &'static [Matrix3] {
    static ROTATIONS: OnceLock<Vec<Matrix3>> = OnceLock::new();
    ROTATIONS.get_or_init(|| {
        (0..NUM_VIEWS * NUM_ANGLES)
            .map(|i| view_angle_rotation(i / NUM_ANGLES, i % NUM_ANGLES))
            .collect()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn views_match_spec_check_values() {
        let v = template_views();
        assert!(
            (v[0] - Vector3::new(0.08158, 0.0, -0.99667)).norm() < 1e-5,
            "{}",
            v[0]
        );
        assert!(
            (v[299] - Vector3::new(0.02136, -0.07874, 0.99667)).norm() < 1e-5,
            "{}",
            v[299]
        );
        assert!(v.iter().all(|x| (x.norm() - 1.0).abs() < 1e-6));
        assert_eq!(nearest_view(&Vector3::new(0.0, 0.0, -1.0)), 0);
        assert_eq!(nearest_view(&v[137]), 137);
    }

    #[test]
    fn rotations_are_proper_with_approach_in_column_zero() {
        let approaches = [
            Vector3::new(0.3, -0.5, 0.8),
            Vector3::new(0.0, 0.0, 1.0),
            Vector3::new(0.0, 0.0, -2.0),
            Vector3::new(-1.0, 0.0, 0.0),
        ];
        for a in approaches {
            for k in 0..NUM_ANGLES {
                let r = rotation_from_approach(&a, angle_bin(k));
                assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-5);
                assert!((r.determinant() - 1.0).abs() < 1e-5);
                assert!((r.column(0) - a.normalize()).norm() < 1e-6);
            }
        }
        for (v, a) in [(0, 0), (299, 11), (150, 5)] {
            let r = view_angle_rotation(v, a);
            assert!((r.column(0) + template_views()[v]).norm() < 1e-6);
            assert!((r.determinant() - 1.0).abs() < 1e-5);
        }
    }

    #[test]
    fn worked_example_and_bins() {
        // Spec §1.3: a = (0,0,1), θ = 0 gives columns (0,0,1), (0,1,0), (−1,0,0).
        let r = rotation_from_approach(&Vector3::new(0.0, 0.0, 1.0), 0.0);
        let expected = Matrix3::new(0.0, 0.0, -1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0);
        assert!((r - expected).norm() < 1e-7, "{r}");
        // A horizontal approach along +x: b0 = (0, 1, 0), c0 = (0, 0, 1), R = I.
        let r = rotation_from_approach(&Vector3::new(2.0, 0.0, 0.0), 0.0);
        assert!((r - Matrix3::identity()).norm() < 1e-7, "{r}");
        // Along +y: b0 = (−1, 0, 0), c0 = (0, 0, 1).
        let r = rotation_from_approach(&Vector3::new(0.0, 1.0, 0.0), 0.0);
        assert!(
            (r.column(1) - Vector3::new(-1.0, 0.0, 0.0)).norm() < 1e-7,
            "{r}"
        );
        // θ = π/2 turns the closing axis onto c0.
        let r = rotation_from_approach(&Vector3::new(0.0, 0.0, 1.0), std::f32::consts::FRAC_PI_2);
        assert!((r.column(1) - Vector3::new(-1.0, 0.0, 0.0)).norm() < 1e-6);
        assert!((angle_bin(11) - 165f32.to_radians()).abs() < 1e-6);
        assert_eq!([0, 1, 2, 3].map(depth_bin), [0.01, 0.02, 0.03, 0.04]);
    }
}
