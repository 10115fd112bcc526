//! Pinhole camera intrinsics and depth image -> camera-frame cloud.
//!
//! OpenCV axes (x right, y down, z forward); pixel (u, v) = (column, row) with
//! integer coordinates at pixel centres, as GraspNet back-projects
//! (graspnet-spec §1.6): `z = depth, x = (u - cx) z / fx, y = (v - cy) z / fy`.

use super::{Point3, Vector3};

/// Why a depth image could not be turned into a cloud.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CameraError {
    /// Non-positive or non-finite focal length, or an empty image size.
    #[error("invalid intrinsics: {0}")]
    InvalidIntrinsics(String),
    /// The depth buffer does not hold width x height pixels.
    #[error("depth image has {got} pixels, intrinsics say {width}x{height} = {expected}")]
    SizeMismatch {
        /// Image width from the intrinsics.
        width: u32,
        /// Image height from the intrinsics.
        height: u32,
        /// width * height.
        expected: usize,
        /// Pixels supplied.
        got: usize,
    },
}

/// Pinhole intrinsics of one image size.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Intrinsics {
    /// Image width (pixels).
    pub width: u32,
    /// Image height (pixels).
    pub height: u32,
    /// Focal length along u (pixels).
    pub fx: f32,
    /// Focal length along v (pixels).
    pub fy: f32,
    /// Principal point u (pixels).
    pub cx: f32,
    /// Principal point v (pixels).
    pub cy: f32,
}

impl Intrinsics {
    /// The RealSense D435 of GraspNet-1Billion at 1280x720 (graspnetAPI's
    /// default RealSense intrinsics, spec §1.6): fx 927.17, fy 927.37,
    /// cx 651.32, cy 349.62 (about 69° x 42° field of view).
    pub const fn realsense_d435() -> Self {
        Self {
            width: 1280,
            height: 720,
            fx: 927.17,
            fy: 927.37,
            cx: 651.32,
            cy: 349.62,
        }
    }

    /// The same camera at another resolution (same field of view). The scale
    /// keeps pixel centres consistent: `c' = (c + 0.5) s - 0.5`, `f' = f s`.
    pub fn scaled_to(&self, width: u32, height: u32) -> Self {
        let sx = width as f32 / self.width as f32;
        let sy = height as f32 / self.height as f32;
        Self {
            width,
            height,
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: (self.cx + 0.5) * sx - 0.5,
            cy: (self.cy + 0.5) * sy - 0.5,
        }
    }

    /// Checks that the intrinsics describe a usable camera.
    pub fn validate(&self) -> Result<(), CameraError> {
        let finite = [self.fx, self.fy, self.cx, self.cy]
            .iter()
            .all(|v| v.is_finite());
        if !finite || self.fx <= 0.0 || self.fy <= 0.0 {
            return Err(CameraError::InvalidIntrinsics(format!(
                "fx {} fy {} cx {} cy {}",
                self.fx, self.fy, self.cx, self.cy
            )));
        }
        if self.width == 0 || self.height == 0 {
            return Err(CameraError::InvalidIntrinsics(format!(
                "image size {}x{}",
                self.width, self.height
            )));
        }
        Ok(())
    }

    /// The camera-frame point seen at pixel (u, v) with depth z (m).
    #[inline]
    pub fn backproject(&self, u: f32, v: f32, z: f32) -> Point3 {
        Point3::new((u - self.cx) * z / self.fx, (v - self.cy) * z / self.fy, z)
    }

    /// Direction of the viewing ray through pixel (u, v), scaled so z = 1.
    #[inline]
    pub fn ray_direction(&self, u: f32, v: f32) -> Vector3 {
        Vector3::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0)
    }

    /// The pixel (u, v) a camera-frame point projects to; `None` behind the camera.
    #[inline]
    pub fn project(&self, p: &Point3) -> Option<(f32, f32)> {
        (p.z > 0.0).then(|| (self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy))
    }
}

/// A cloud back-projected from a depth image, with the pixel each point came from.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DepthCloud {
    /// Camera-frame points, in row-major pixel order.
    pub points: Vec<Point3>,
    /// Row-major pixel index (v * width + u) of each point.
    pub pixels: Vec<u32>,
}

/// Back-projects a row-major depth image in metres; pixels with depth <= 0 or
/// non-finite depth are missing and produce no point.
pub fn depth_to_cloud(intrinsics: &Intrinsics, depth_m: &[f32]) -> Result<DepthCloud, CameraError> {
    intrinsics.validate()?;
    let (w, h) = (intrinsics.width, intrinsics.height);
    let expected = w as usize * h as usize;
    if depth_m.len() != expected {
        return Err(CameraError::SizeMismatch {
            width: w,
            height: h,
            expected,
            got: depth_m.len(),
        });
    }
    let mut cloud = DepthCloud::default();
    for (i, &z) in depth_m.iter().enumerate() {
        if z.is_finite() && z > 0.0 {
            let (u, v) = ((i % w as usize) as f32, (i / w as usize) as f32);
            cloud.points.push(intrinsics.backproject(u, v, z));
            cloud.pixels.push(i as u32);
        }
    }
    Ok(cloud)
}

/// Converts raw u16 depth (e.g. millimetres) to metres: `z = raw / factor`
/// (GraspNet's `factor_depth`, 1000 for millimetres); 0 stays missing.
pub fn depth_u16_to_metres(raw: &[u16], factor: f32) -> Vec<f32> {
    raw.iter().map(|&d| f32::from(d) / factor).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backprojection_inverts_projection() {
        let k = Intrinsics::realsense_d435();
        let p = Point3::new(0.1, -0.05, 0.6);
        let (u, v) = k.project(&p).unwrap();
        assert!((k.backproject(u, v, 0.6) - p).norm() < 1e-6);
        let half = k.scaled_to(640, 360);
        let (u2, v2) = half.project(&p).unwrap();
        // The same ray lands on the corresponding pixel of the smaller image.
        assert!(
            ((u2 + 0.5) * 2.0 - 0.5 - u).abs() < 1e-3 && ((v2 + 0.5) * 2.0 - 0.5 - v).abs() < 1e-3
        );
    }

    #[test]
    fn depth_image_to_cloud_skips_missing_and_checks_size() {
        let k = Intrinsics {
            width: 3,
            height: 2,
            fx: 100.0,
            fy: 100.0,
            cx: 1.0,
            cy: 0.5,
        };
        let depth = [0.5, 0.0, f32::NAN, 1.0, 1.0, -1.0];
        let cloud = depth_to_cloud(&k, &depth).unwrap();
        assert_eq!(cloud.pixels, vec![0, 3, 4]);
        assert!((cloud.points[0] - Point3::new(-0.005, -0.0025, 0.5)).norm() < 1e-7);
        assert!((cloud.points[2] - Point3::new(0.0, 0.005, 1.0)).norm() < 1e-7);
        assert!(matches!(
            depth_to_cloud(&k, &depth[..5]),
            Err(CameraError::SizeMismatch { got: 5, .. })
        ));
        let bad = Intrinsics { fx: 0.0, ..k };
        assert!(matches!(
            depth_to_cloud(&bad, &depth),
            Err(CameraError::InvalidIntrinsics(_))
        ));
    }
}
