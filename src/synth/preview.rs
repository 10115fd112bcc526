//! A preview image of one view, for people: the noisy depth image (left), the
//! cropped cloud coloured by object id with label grasps drawn as gripper
//! outlines (right). A tiny line rasterizer and the `png` crate, nothing else.

use crate::geometry::{Point3, Vector3};
use crate::grasp::Grasp;
use crate::synth::dataset::ViewRecord;
use crate::synth::render::Intrinsics;
use std::path::Path;

/// An RGB image, row-major.
pub struct Image {
    /// Width (pixels).
    pub width: usize,
    /// Height (pixels).
    pub height: usize,
    /// RGB triplets.
    pub rgb: Vec<[u8; 3]>,
}

impl Image {
    fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            rgb: vec![[0, 0, 0]; width * height],
        }
    }

    fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            self.rgb[y as usize * self.width + x as usize] = c;
        }
    }

    fn line(&mut self, a: (f32, f32), b: (f32, f32), c: [u8; 3]) {
        let steps = (b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil().max(1.0) as usize;
        if steps > 4 * (self.width + self.height) {
            return;
        }
        for s in 0..=steps {
            let t = s as f32 / steps as f32;
            let (x, y) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
            // Two pixels thick, so outlines survive the PNG viewer's scaling.
            for (dx, dy) in [(0, 0), (1, 0), (0, 1)] {
                self.put(x.round() as i64 + dx, y.round() as i64 + dy, c);
            }
        }
    }

    /// Writes an 8-bit RGB PNG.
    pub fn write_png(&self, path: &Path) -> anyhow::Result<()> {
        crate::formats::png::write_rgb(path, self.width, self.height, &self.rgb)
    }
}

/// A distinct colour per object id (0 = table: grey).
fn id_colour(id: u16) -> [u8; 3] {
    const PALETTE: [[u8; 3]; 10] = [
        [230, 25, 75],
        [60, 180, 75],
        [255, 225, 25],
        [0, 130, 200],
        [245, 130, 48],
        [145, 30, 180],
        [70, 240, 240],
        [240, 50, 230],
        [210, 245, 60],
        [250, 190, 190],
    ];
    if id == 0 {
        [110, 110, 110]
    } else {
        PALETTE[(id as usize - 1) % PALETTE.len()]
    }
}

/// Depth to a blue (near) .. yellow (far) ramp; black where missing.
fn depth_colour(z: f32, near: f32, far: f32) -> [u8; 3] {
    if z <= 0.0 {
        return [0, 0, 0];
    }
    let t = ((z - near) / (far - near).max(1e-6)).clamp(0.0, 1.0);
    [
        (40.0 + 215.0 * t) as u8,
        (60.0 + 160.0 * t) as u8,
        (200.0 * (1.0 - t)) as u8,
    ]
}

fn project(intrinsics: &Intrinsics, p: &Point3) -> Option<(f32, f32)> {
    (p.z > 1e-3).then(|| {
        (
            intrinsics.fx * p.x / p.z + intrinsics.cx,
            intrinsics.fy * p.y / p.z + intrinsics.cy,
        )
    })
}

/// The outline of the evaluation gripper: two fingers, the palm and a stem,
/// as camera-frame segments.
pub fn gripper_segments(grasp: &Grasp) -> [(Point3, Point3); 4] {
    let (w, d) = (grasp.width / 2.0, grasp.depth);
    let at =
        |x: f32, y: f32| Point3::from(grasp.translation + grasp.rotation * Vector3::new(x, y, 0.0));
    [
        (at(-0.02, -w), at(d, -w)),
        (at(-0.02, w), at(d, w)),
        (at(-0.02, -w), at(-0.02, w)),
        (at(-0.02, 0.0), at(-0.06, 0.0)),
    ]
}

/// Draws the preview of `view` with `grasps` (camera frame).
pub fn preview(view: &ViewRecord, intrinsics: &Intrinsics, grasps: &[Grasp]) -> Image {
    let (w, h) = (intrinsics.width as usize, intrinsics.height as usize);
    let mut image = Image::new(2 * w, h);
    let valid = view.depth.iter().copied().filter(|&z| z > 0.0);
    let near = valid.clone().fold(f32::INFINITY, f32::min);
    let far = valid.fold(0.0f32, f32::max);
    for v in 0..h {
        for u in 0..w {
            image.rgb[v * 2 * w + u] = depth_colour(view.depth[v * w + u], near, far);
        }
    }
    for (p, &id) in view.cloud.points.iter().zip(&view.cloud.ids) {
        if let Some((u, v)) = project(intrinsics, p) {
            image.put(u.round() as i64 + w as i64, v.round() as i64, id_colour(id));
        }
    }
    for grasp in grasps {
        for (a, b) in gripper_segments(grasp) {
            if let (Some(a), Some(b)) = (project(intrinsics, &a), project(intrinsics, &b)) {
                image.line(
                    (a.0 + w as f32, a.1),
                    (b.0 + w as f32, b.1),
                    [255, 255, 255],
                );
            }
        }
    }
    image
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Matrix3;

    #[test]
    fn gripper_outline_has_the_finger_geometry() {
        let grasp = Grasp {
            score: 1.0,
            width: 0.06,
            height: 0.02,
            depth: 0.03,
            rotation: Matrix3::identity(),
            translation: Vector3::new(0.0, 0.0, 0.5),
            object_id: 1,
        };
        let s = gripper_segments(&grasp);
        assert!(((s[0].1 - s[0].0).norm() - 0.05).abs() < 1e-6);
        assert!(((s[2].1 - s[2].0).norm() - 0.06).abs() < 1e-6);
        assert!((s[1].1.x - 0.03).abs() < 1e-6 && (s[1].1.y - 0.03).abs() < 1e-6);
    }
}
