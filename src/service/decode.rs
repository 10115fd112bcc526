//! Wire request → validated domain request. Every limit and default of the
//! service lives here, so no transport re-implements them:
//!
//! - a cloud's `xyz` is packed little-endian f32 triplets (a multiple of 12
//!   bytes), every coordinate finite, between `min_points` and `max_points`
//!   points; `rgb` and `labels`, when present, have one entry per point;
//! - a depth image's `data` is exactly width × height × (2 for u16, 4 for
//!   f32) bytes, at most `max_points` pixels, u16 needs a positive
//!   `depth_scale`, the focal lengths are positive; it is back-projected here
//!   and rejected when its median depth says it is in millimetres;
//! - options are range-checked (see [`decode_options`]).

use std::time::Duration;

use crate::geometry::workspace::Crop;
use crate::geometry::{Isometry3, Matrix3, Point3, UnitQuaternion, Vector3};
use crate::planner::{
    ApproachCone, DEFAULT_MAX_GRASPS, DEFAULT_WIDTH_MARGIN, MAX_GRASPS_LIMIT, PlanInput,
    PlanOptions, WIDTH_MARGIN_RANGE,
};
use crate::service::ServiceError;
use crate::service::proto;

/// A median distance beyond this (m) means the data is not in metres.
pub const MAX_MEDIAN_DEPTH: f32 = 20.0;

/// Size limits (see the README's "Configuration").
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Limits {
    pub min_points: usize,
    /// Points in a cloud, or pixels in a depth image.
    pub max_points: usize,
    /// Largest gRPC message, HTTP body or zenoh payload (bytes).
    pub max_message_bytes: usize,
    /// Longest `timeout_ms` a request may ask for.
    pub max_timeout: Duration,
}

/// A decoded request, ready for the planner.
#[derive(Clone, Debug)]
pub struct Decoded {
    pub input: PlanInput,
    pub request_id: String,
    pub timeout: Option<Duration>,
}

type Result<T> = std::result::Result<T, ServiceError>;

fn invalid<T>(message: String) -> Result<T> {
    Err(ServiceError::InvalidArgument(message))
}

/// Validates and decodes one request.
pub fn decode_request(request: proto::PlanRequest, limits: &Limits) -> Result<Decoded> {
    let (cloud, labels) = match request.input {
        Some(proto::plan_request::Input::Cloud(cloud)) => decode_cloud(cloud, limits)?,
        Some(proto::plan_request::Input::Depth(depth)) => decode_depth(depth, limits)?,
        None => return invalid("the request has no input: set `cloud` or `depth`".to_owned()),
    };
    let wire_options = request.options.unwrap_or_default();
    let timeout = decode_timeout(wire_options.timeout_ms, limits)?;
    let options = decode_options(wire_options)?;
    if options.target_label.is_some() && labels.is_none() {
        return invalid(
            "target_label needs per-point `cloud.labels` or a `depth.instance_mask`".to_owned(),
        );
    }
    Ok(Decoded {
        input: PlanInput {
            cloud,
            labels,
            options,
        },
        request_id: request.request_id,
        timeout,
    })
}

fn decode_cloud(
    cloud: proto::PointCloud,
    limits: &Limits,
) -> Result<(Vec<Point3>, Option<Vec<u32>>)> {
    let bytes = cloud.xyz.len();
    if !bytes.is_multiple_of(12) {
        return invalid(format!(
            "cloud.xyz has {bytes} bytes, not a multiple of 12 (packed little-endian f32 x, y, z per point)"
        ));
    }
    let count = bytes / 12;
    check_count("the cloud", count, limits)?;
    let mut points = Vec::with_capacity(count);
    for (i, triplet) in cloud.xyz.chunks_exact(12).enumerate() {
        let coordinate =
            |k: usize| f32::from_le_bytes(triplet[4 * k..4 * k + 4].try_into().expect("4 bytes"));
        let p = Point3::new(coordinate(0), coordinate(1), coordinate(2));
        if !p.coords.iter().all(|c| c.is_finite()) {
            return invalid(format!(
                "cloud point {i} has a non-finite coordinate ({}, {}, {})",
                p.x, p.y, p.z
            ));
        }
        points.push(p);
    }
    if !cloud.rgb.is_empty() && cloud.rgb.len() != 3 * count {
        return invalid(format!(
            "cloud.rgb has {} bytes; {count} points need {}",
            cloud.rgb.len(),
            3 * count
        ));
    }
    let labels = per_point("cloud.labels", cloud.labels, count)?;
    check_metres("cloud", points.iter().map(|p| p.coords.norm()).collect())?;
    Ok((points, labels))
}

fn check_count(what: &str, count: usize, limits: &Limits) -> Result<()> {
    if count == 0 {
        return invalid(format!("{what} is empty"));
    }
    if count < limits.min_points {
        return invalid(format!(
            "{what} has {count} points; at least {} are needed",
            limits.min_points
        ));
    }
    if count > limits.max_points {
        return invalid(format!(
            "{what} has {count} points; at most {} are accepted",
            limits.max_points
        ));
    }
    Ok(())
}

fn per_point(what: &str, labels: Vec<u32>, count: usize) -> Result<Option<Vec<u32>>> {
    match labels.len() {
        0 => Ok(None),
        n if n == count => Ok(Some(labels)),
        n => invalid(format!(
            "{what} has {n} entries; expected one per point ({count})"
        )),
    }
}

/// Rejects data whose median distance from the camera says it is not in metres.
fn check_metres(what: &str, mut distances: Vec<f32>) -> Result<()> {
    if distances.is_empty() {
        return Ok(());
    }
    let middle = distances.len() / 2;
    let (_, median, _) = distances.select_nth_unstable_by(middle, f32::total_cmp);
    if *median > MAX_MEDIAN_DEPTH {
        return invalid(format!(
            "the {what}'s median depth is {median:.1} m, which looks like millimetres: send metres \
             (for u16 depth images set depth_scale, e.g. 0.001)"
        ));
    }
    Ok(())
}

fn decode_depth(
    depth: proto::DepthImage,
    limits: &Limits,
) -> Result<(Vec<Point3>, Option<Vec<u32>>)> {
    let (width, height) = (depth.width as usize, depth.height as usize);
    if width == 0 || height == 0 {
        return invalid(format!(
            "depth image is {width}x{height}; both sides must be positive"
        ));
    }
    let pixels = width * height;
    if pixels > limits.max_points {
        return invalid(format!(
            "depth image has {pixels} pixels; at most {} are accepted",
            limits.max_points
        ));
    }
    let encoding =
        proto::DepthEncoding::try_from(depth.encoding).unwrap_or(proto::DepthEncoding::Unspecified);
    let bytes_per_pixel = match encoding {
        proto::DepthEncoding::U16 => 2,
        proto::DepthEncoding::F32 => 4,
        proto::DepthEncoding::Unspecified => {
            return invalid(
                "depth.encoding must be DEPTH_ENCODING_U16 or DEPTH_ENCODING_F32".to_owned(),
            );
        }
    };
    if depth.data.len() != pixels * bytes_per_pixel {
        return invalid(format!(
            "depth.data has {} bytes; a {width}x{height} image with {bytes_per_pixel}-byte pixels needs {}",
            depth.data.len(),
            pixels * bytes_per_pixel
        ));
    }
    let scale = depth.depth_scale;
    if encoding == proto::DepthEncoding::U16 && !(scale.is_finite() && scale > 0.0) {
        return invalid(format!(
            "depth.depth_scale must be positive for u16 depth (metres per unit), got {scale}"
        ));
    }
    let Some(k) = depth.intrinsics else {
        return invalid("depth.intrinsics (fx, fy, cx, cy) are required".to_owned());
    };
    if !(k.fx.is_finite() && k.fx > 0.0 && k.fy.is_finite() && k.fy > 0.0) {
        return invalid(format!(
            "focal lengths must be positive, got fx = {} and fy = {}",
            k.fx, k.fy
        ));
    }
    if !(k.cx.is_finite() && k.cy.is_finite()) {
        return invalid(format!(
            "principal point must be finite, got cx = {} and cy = {}",
            k.cx, k.cy
        ));
    }
    let mask = per_point("depth.instance_mask", depth.instance_mask, pixels)?;
    let metres = |i: usize| -> f32 {
        match encoding {
            proto::DepthEncoding::U16 => {
                u16::from_le_bytes([depth.data[2 * i], depth.data[2 * i + 1]]) as f32 * scale
            }
            _ => f32::from_le_bytes(depth.data[4 * i..4 * i + 4].try_into().expect("4 bytes")),
        }
    };
    let mut points = Vec::new();
    let mut labels = mask.as_ref().map(|_| Vec::new());
    // TODO(labels): use geometry::camera's back-projection once it lands.
    for i in 0..pixels {
        let z = metres(i);
        if !(z.is_finite() && z > 0.0) {
            continue;
        }
        let (u, v) = ((i % width) as f32, (i / width) as f32);
        points.push(Point3::new((u - k.cx) * z / k.fx, (v - k.cy) * z / k.fy, z));
        if let (Some(labels), Some(mask)) = (labels.as_mut(), mask.as_ref()) {
            labels.push(mask[i]);
        }
    }
    if points.len() < limits.min_points {
        return invalid(format!(
            "the depth image has {} pixels with a valid depth; at least {} are needed",
            points.len(),
            limits.min_points
        ));
    }
    check_metres("depth image", points.iter().map(|p| p.z).collect())?;
    Ok((points, labels))
}

fn decode_timeout(timeout_ms: Option<u32>, limits: &Limits) -> Result<Option<Duration>> {
    let Some(ms) = timeout_ms else {
        return Ok(None);
    };
    let timeout = Duration::from_millis(ms.into());
    if ms == 0 || timeout > limits.max_timeout {
        return invalid(format!(
            "timeout_ms must be in 1..={}, got {ms}",
            limits.max_timeout.as_millis()
        ));
    }
    Ok(Some(timeout))
}

/// Range-checks the options and fills in defaults: `max_grasps` in
/// 1..=1024 (default 50); `min_score` finite; a workspace of two finite
/// 3-vectors with min < max; `camera_to_base` 16 finite values forming a
/// rigid transform (orthonormal rotation, last row 0 0 0 1); an approach cone
/// with a non-zero direction and an angle in (0, π]; a positive finite
/// `max_opening`; `width_margin` in [`WIDTH_MARGIN_RANGE`] (default
/// [`DEFAULT_WIDTH_MARGIN`]).
pub fn decode_options(options: proto::PlanOptions) -> Result<PlanOptions> {
    let max_grasps = match options.max_grasps {
        None => DEFAULT_MAX_GRASPS,
        Some(n) if n >= 1 && n as usize <= MAX_GRASPS_LIMIT => n as usize,
        Some(n) => {
            return invalid(format!(
                "max_grasps must be in 1..={MAX_GRASPS_LIMIT}, got {n}"
            ));
        }
    };
    if let Some(score) = options.min_score
        && !score.is_finite()
    {
        return invalid(format!("min_score must be finite, got {score}"));
    }
    let base_from_camera = decode_transform(&options.camera_to_base)?;
    let workspace = match options.workspace {
        None => None,
        Some(box_) => {
            let (min, max) = (
                vector3("workspace.min", &box_.min)?,
                vector3("workspace.max", &box_.max)?,
            );
            if (0..3).any(|axis| min[axis] >= max[axis]) {
                return invalid(format!(
                    "workspace.min {:?} must be below workspace.max {:?}",
                    box_.min, box_.max
                ));
            }
            let frame_from_camera = base_from_camera.unwrap_or_else(Isometry3::identity);
            Some(Crop::in_frame(frame_from_camera, min.into(), max.into()))
        }
    };
    let approach_cone = match options.approach_cone {
        None => None,
        Some(cone) => {
            let direction = vector3("approach_cone.direction", &cone.direction)?;
            let Some(direction) = direction.try_normalize(1e-9) else {
                return invalid("approach_cone.direction must not be zero".to_owned());
            };
            if !(cone.max_angle > 0.0 && cone.max_angle <= std::f32::consts::PI) {
                return invalid(format!(
                    "approach_cone.max_angle must be in (0, pi] radians, got {}",
                    cone.max_angle
                ));
            }
            Some(ApproachCone {
                direction,
                max_angle: cone.max_angle,
            })
        }
    };
    if let Some(opening) = options.max_opening
        && !(opening.is_finite() && opening > 0.0)
    {
        return invalid(format!(
            "max_opening must be a positive width in metres, got {opening}"
        ));
    }
    let width_margin = match options.width_margin {
        None => DEFAULT_WIDTH_MARGIN,
        Some(m) if WIDTH_MARGIN_RANGE.contains(&m) => m,
        Some(m) => {
            return invalid(format!(
                "width_margin must be in {}..={} metres, got {m}",
                WIDTH_MARGIN_RANGE.start(),
                WIDTH_MARGIN_RANGE.end()
            ));
        }
    };
    Ok(PlanOptions {
        max_grasps,
        min_score: options.min_score,
        collision_check: options.collision_check.unwrap_or(true),
        return_occupancy: options.return_occupancy.unwrap_or(false),
        workspace,
        base_from_camera,
        approach_cone,
        max_opening: options.max_opening,
        width_margin,
        target_label: options.target_label,
        seed: options.seed.unwrap_or(0),
    })
}

fn vector3(what: &str, values: &[f32]) -> Result<Vector3> {
    match values {
        [x, y, z] if values.iter().all(|v| v.is_finite()) => Ok(Vector3::new(*x, *y, *z)),
        _ => invalid(format!("{what} must be 3 finite numbers, got {values:?}")),
    }
}

fn decode_transform(values: &[f32]) -> Result<Option<Isometry3>> {
    if values.is_empty() {
        return Ok(None);
    }
    if values.len() != 16 || !values.iter().all(|v| v.is_finite()) {
        return invalid(format!(
            "camera_to_base must be 16 finite numbers (row-major 4x4), got {}",
            values.len()
        ));
    }
    let last_row = &values[12..16];
    if last_row
        .iter()
        .zip([0.0, 0.0, 0.0, 1.0])
        .any(|(a, b)| (a - b).abs() > 1e-4)
    {
        return invalid(format!(
            "camera_to_base's last row must be 0 0 0 1, got {last_row:?}"
        ));
    }
    let rotation = Matrix3::new(
        values[0], values[1], values[2], values[4], values[5], values[6], values[8], values[9],
        values[10],
    );
    let orthonormal = (rotation.transpose() * rotation - Matrix3::identity()).norm() < 1e-3;
    if !orthonormal || rotation.determinant() < 0.0 {
        return invalid(
            "camera_to_base's rotation block must be orthonormal with determinant +1".to_owned(),
        );
    }
    let translation = nalgebra::Translation3::new(values[3], values[7], values[11]);
    let rotation = UnitQuaternion::from_matrix(&rotation);
    Ok(Some(Isometry3::from_parts(translation, rotation)))
}

/// A point-cloud file format accepted by HTTP uploads and `occugrasp plan`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CloudFile {
    Ply,
    Pcd,
    /// An (N, 3) array of f32 or f64 (or any numeric type).
    Npy,
}

impl CloudFile {
    /// From an HTTP media type.
    pub fn from_media_type(media: &str) -> Option<Self> {
        match media {
            "application/x-ply" | "application/ply" => Some(Self::Ply),
            "application/x-pcd" | "application/pcd" => Some(Self::Pcd),
            "application/x-npy" | "application/npy" => Some(Self::Npy),
            _ => None,
        }
    }

    /// From a file name's extension.
    pub fn from_path(path: &std::path::Path) -> Option<Self> {
        match path.extension()?.to_str()?.to_ascii_lowercase().as_str() {
            "ply" => Some(Self::Ply),
            "pcd" => Some(Self::Pcd),
            "npy" => Some(Self::Npy),
            _ => None,
        }
    }

    pub fn media_type(self) -> &'static str {
        match self {
            Self::Ply => "application/x-ply",
            Self::Pcd => "application/x-pcd",
            Self::Npy => "application/x-npy",
        }
    }

    /// The file's points (non-finite ones skipped, as sensors write them for
    /// "no reading").
    pub fn read(self, bytes: &[u8]) -> Result<Vec<Point3>> {
        let bad = ServiceError::InvalidArgument;
        match self {
            Self::Ply => crate::formats::ply::read(bytes).map_err(|e| bad(e.to_string())),
            Self::Pcd => crate::formats::pcd::read(bytes).map_err(|e| bad(e.to_string())),
            Self::Npy => {
                let array =
                    crate::formats::npy::parse_npy(bytes).map_err(|e| bad(format!("NPY: {e}")))?;
                if array.shape.len() != 2 || array.shape[1] != 3 {
                    return invalid(format!(
                        "NPY: the array has shape {:?}; expected (N, 3)",
                        array.shape
                    ));
                }
                let values = array.data.to_f32();
                Ok(values
                    .chunks_exact(3)
                    .filter(|c| c.iter().all(|v| v.is_finite()))
                    .map(|c| Point3::new(c[0], c[1], c[2]))
                    .collect())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIMITS: Limits = Limits {
        min_points: 4,
        max_points: 100,
        max_message_bytes: 1 << 20,
        max_timeout: Duration::from_secs(60),
    };

    fn cloud_request(points: &[[f32; 3]]) -> proto::PlanRequest {
        let xyz = points
            .iter()
            .flatten()
            .flat_map(|c| c.to_le_bytes())
            .collect();
        proto::PlanRequest {
            input: Some(proto::plan_request::Input::Cloud(proto::PointCloud {
                xyz,
                ..Default::default()
            })),
            ..Default::default()
        }
    }

    fn error(request: proto::PlanRequest) -> String {
        match decode_request(request, &LIMITS) {
            Err(ServiceError::InvalidArgument(message)) => message,
            other => panic!("expected invalid argument, got {other:?}"),
        }
    }

    fn depth_request(width: u32, height: u32, data: Vec<u8>, fx: f32) -> proto::PlanRequest {
        let depth = proto::DepthImage {
            width,
            height,
            encoding: proto::DepthEncoding::U16.into(),
            data: data.into(),
            depth_scale: 0.001,
            intrinsics: Some(proto::Intrinsics {
                fx,
                fy: fx,
                cx: 1.5,
                cy: 1.5,
            }),
            ..Default::default()
        };
        proto::PlanRequest {
            input: Some(proto::plan_request::Input::Depth(depth)),
            ..Default::default()
        }
    }

    #[test]
    fn clouds_are_decoded_with_defaults() {
        let decoded = decode_request(cloud_request(&[[0.0, 0.0, 0.5]; 5]), &LIMITS).unwrap();
        assert_eq!(decoded.input.cloud.len(), 5);
        assert_eq!(decoded.input.options, PlanOptions::default());
    }

    #[test]
    fn bad_clouds_are_refused_with_a_reason() {
        assert!(error(cloud_request(&[])).contains("empty"));
        assert!(error(cloud_request(&[[0.0, 0.0, 1.0]; 2])).contains("has 2 points; at least 4"));
        assert!(error(cloud_request(&[[0.0, 0.0, 1.0]; 101])).contains("at most 100"));
        let mut nan = [[0.0, 0.0, 1.0]; 5];
        nan[3][1] = f32::NAN;
        assert!(error(cloud_request(&nan)).contains("point 3 has a non-finite"));
        nan[3][1] = f32::INFINITY;
        assert!(error(cloud_request(&nan)).contains("non-finite"));
        let mut ragged = cloud_request(&[[0.0, 0.0, 1.0]; 5]);
        if let Some(proto::plan_request::Input::Cloud(cloud)) = &mut ragged.input {
            cloud.xyz = cloud.xyz.slice(..59);
        }
        assert!(error(ragged).contains("not a multiple of 12"));
        assert!(error(cloud_request(&[[0.0, 0.0, 600.0]; 5])).contains("millimetres"));
        assert!(error(proto::PlanRequest::default()).contains("no input"));
    }

    #[test]
    fn depth_images_are_back_projected_and_checked() {
        let pixels: Vec<u8> = (0..16).flat_map(|_| 500u16.to_le_bytes()).collect();
        let decoded = decode_request(depth_request(4, 4, pixels.clone(), 100.0), &LIMITS).unwrap();
        assert_eq!(decoded.input.cloud.len(), 16);
        assert!((decoded.input.cloud[0] - Point3::new(-0.0075, -0.0075, 0.5)).norm() < 1e-6);
        assert!(error(depth_request(4, 4, pixels[..30].to_vec(), 100.0)).contains("needs 32"));
        assert!(
            error(depth_request(4, 4, pixels.clone(), 0.0))
                .contains("focal lengths must be positive")
        );
        assert!(
            error(depth_request(4, 4, pixels, -5.0)).contains("focal lengths must be positive")
        );
        let millimetres: Vec<u8> = (0..16).flat_map(|_| 500u16.to_le_bytes()).collect();
        let mut request = depth_request(4, 4, millimetres, 100.0);
        if let Some(proto::plan_request::Input::Depth(depth)) = &mut request.input {
            depth.depth_scale = 1.0;
        }
        assert!(error(request).contains("millimetres"));
    }

    #[test]
    fn options_are_range_checked() {
        let with = |options: proto::PlanOptions| {
            let mut request = cloud_request(&[[0.0, 0.0, 0.5]; 5]);
            request.options = Some(options);
            request
        };
        for n in [0, -3, 1025, i32::MAX] {
            let message = error(with(proto::PlanOptions {
                max_grasps: Some(n),
                ..Default::default()
            }));
            assert!(
                message.contains("max_grasps must be in 1..=1024"),
                "{message}"
            );
        }
        let skewed = vec![
            2.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
        ];
        let message = error(with(proto::PlanOptions {
            camera_to_base: skewed,
            ..Default::default()
        }));
        assert!(message.contains("orthonormal"), "{message}");
        let inverted = proto::Workspace {
            min: vec![0.0, 0.0, 1.0],
            max: vec![1.0, 1.0, 0.5],
        };
        assert!(
            error(with(proto::PlanOptions {
                workspace: Some(inverted),
                ..Default::default()
            }))
            .contains("below")
        );
        let target = proto::PlanOptions {
            target_label: Some(2),
            ..Default::default()
        };
        assert!(error(with(target)).contains("needs per-point"));
        let zero_timeout = proto::PlanOptions {
            timeout_ms: Some(0),
            ..Default::default()
        };
        assert!(error(with(zero_timeout)).contains("timeout_ms"));
        for margin in [-0.001, 0.11, f32::NAN, f32::INFINITY] {
            let message = error(with(proto::PlanOptions {
                width_margin: Some(margin),
                ..Default::default()
            }));
            assert!(
                message.contains("width_margin must be in 0..=0.1"),
                "{message}"
            );
        }
        let decoded = |margin| {
            let options = proto::PlanOptions {
                width_margin: margin,
                ..Default::default()
            };
            decode_options(options).unwrap().width_margin
        };
        assert_eq!(decoded(None), DEFAULT_WIDTH_MARGIN);
        assert_eq!(decoded(Some(0.0)), 0.0);
        assert_eq!(decoded(Some(0.1)), 0.1);
    }
}
