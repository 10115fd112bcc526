//! The approach-view template and the gripper rotation the model decodes
//! (spec §1.3, §2.4): the Fibonacci sphere of views (approach = −view) and the
//! rotation whose column 0 is the approach, rolled by the in-plane angle.
//!
//! Kept local to the model until `grasp::views` lands with the same formulas;
//! then the model calls that one.

use crate::geometry::{Matrix3, Vector3};

/// The `n` template views on the unit sphere (spec §2.4).
pub fn fibonacci_views(n: usize) -> Vec<Vector3> {
    let phi = (5f64.sqrt() - 1.0) / 2.0;
    (0..n)
        .map(|i| {
            let z = (2 * i + 1) as f64 / n as f64 - 1.0;
            let r = (1.0 - z * z).max(0.0).sqrt();
            let a = 2.0 * std::f64::consts::PI * i as f64 * phi;
            Vector3::new((r * a.cos()) as f32, (r * a.sin()) as f32, z as f32)
        })
        .collect()
}

/// Rotation with column 0 = `approach` (normalised), rolled by `angle` about it
/// (spec §1.3; a_x = a_y = 0 uses b0 = (0, 1, 0)).
pub fn rotation_from_approach(approach: &Vector3, angle: f32) -> Matrix3 {
    let a = approach.normalize();
    let b0 = {
        let b = Vector3::new(-a.y, a.x, 0.0);
        if b.norm() < 1e-6 {
            Vector3::new(0.0, 1.0, 0.0)
        } else {
            b.normalize()
        }
    };
    let c0 = a.cross(&b0);
    let (s, c) = angle.sin_cos();
    Matrix3::from_columns(&[a, b0 * c + c0 * s, -b0 * s + c0 * c])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn views_match_spec_check_values() {
        let v = fibonacci_views(300);
        assert!((v[0] - Vector3::new(0.08158, 0.0, -0.99667)).norm() < 1e-4);
        assert!((v[299] - Vector3::new(0.02136, -0.07874, 0.99667)).norm() < 1e-4);
    }

    #[test]
    fn rotation_has_approach_first_and_is_proper() {
        let r = rotation_from_approach(&Vector3::new(0.0, 0.0, 1.0), 0.0);
        assert!(
            (r - Matrix3::from_columns(&[Vector3::z(), Vector3::y(), -Vector3::x()])).norm() < 1e-6
        );
        let a = Vector3::new(0.3, -0.5, 0.8);
        let r = rotation_from_approach(&a, 0.7);
        assert!((r.column(0) - a.normalize()).norm() < 1e-6);
        assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-5);
        assert!((r.determinant() - 1.0).abs() < 1e-5);
    }
}
