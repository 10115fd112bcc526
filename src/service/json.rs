//! The HTTP JSON body of DESIGN §6, mirroring the protobuf messages field for
//! field, with the options at the top level of the request object:
//!
//! ```json
//! {"cloud": {"points": [[x, y, z], ...]}, "max_grasps": 10, "seed": 1}
//! {"cloud": {"xyz_b64": "<packed little-endian f32 xyz, base64>"}}
//! {"depth": {"width": 640, "height": 480, "encoding": "u16", "data_b64": "...",
//!            "depth_scale": 0.001, "intrinsics": {"fx": 600, "fy": 600, "cx": 320, "cy": 240}}}
//! ```
//!
//! Answer: `{"grasps": [{"score", "width", "height", "depth", "rotation": [9],
//! "translation": [3], "base"?}], "occupancy", "timings_ms", "model_id",
//! "request_id", "collision_check", "removed", "warnings"}`, grasps best first.
//! Unknown fields are errors (a misspelt option must not be silently ignored).

use std::collections::BTreeMap;

use base64::Engine;
use base64::engine::general_purpose::STANDARD as BASE64;
use serde::{Deserialize, Serialize};

use crate::service::{ServiceError, proto};

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanRequest {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cloud: Option<Cloud>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth: Option<Depth>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub request_id: Option<String>,
    /// i64 so that negative and huge values reach validation and get its message.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_grasps: Option<i64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_score: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub collision_check: Option<bool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub return_occupancy: Option<bool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub workspace: Option<Workspace>,
    /// Row-major 4x4, 16 numbers.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_to_base: Option<Vec<f32>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub approach_cone: Option<ApproachCone>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_opening: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target_label: Option<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timeout_ms: Option<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub width_margin: Option<f32>,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Cloud {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub points: Option<Vec<[f32; 3]>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub xyz_b64: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rgb_b64: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub labels: Option<Vec<u32>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frame_id: Option<String>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DepthEncoding {
    U16,
    F32,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Depth {
    pub width: u32,
    pub height: u32,
    pub encoding: DepthEncoding,
    pub data_b64: String,
    #[serde(default)]
    pub depth_scale: f32,
    pub intrinsics: Intrinsics,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub instance_mask: Option<Vec<u32>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frame_id: Option<String>,
}

#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Workspace {
    pub min: Vec<f32>,
    pub max: Vec<f32>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ApproachCone {
    pub direction: Vec<f32>,
    pub max_angle: f32,
}

fn base64_field(name: &str, text: &str) -> Result<bytes::Bytes, ServiceError> {
    BASE64
        .decode(text)
        .map(Into::into)
        .map_err(|e| ServiceError::invalid(format!("{name} is not valid base64: {e}")))
}

impl PlanRequest {
    /// The protobuf request this body mirrors.
    pub fn into_proto(self) -> Result<proto::PlanRequest, ServiceError> {
        let input = match (self.cloud, self.depth) {
            (Some(_), Some(_)) => {
                return Err(ServiceError::invalid(
                    "send either `cloud` or `depth`, not both",
                ));
            }
            (Some(cloud), None) => Some(proto::plan_request::Input::Cloud(cloud.into_proto()?)),
            (None, Some(depth)) => Some(proto::plan_request::Input::Depth(depth.into_proto()?)),
            (None, None) => None,
        };
        let max_grasps = self
            .max_grasps
            .map(|n| n.clamp(i32::MIN.into(), i32::MAX.into()) as i32);
        let options = proto::PlanOptions {
            max_grasps,
            min_score: self.min_score,
            collision_check: self.collision_check,
            return_occupancy: self.return_occupancy,
            workspace: self.workspace.map(|w| proto::Workspace {
                min: w.min,
                max: w.max,
            }),
            camera_to_base: self.camera_to_base.unwrap_or_default(),
            seed: self.seed,
            approach_cone: self.approach_cone.map(|c| proto::ApproachCone {
                direction: c.direction,
                max_angle: c.max_angle,
            }),
            max_opening: self.max_opening,
            target_label: self.target_label,
            timeout_ms: self.timeout_ms,
            width_margin: self.width_margin,
        };
        Ok(proto::PlanRequest {
            input,
            options: Some(options),
            request_id: self.request_id.unwrap_or_default(),
        })
    }
}

impl Cloud {
    fn into_proto(self) -> Result<proto::PointCloud, ServiceError> {
        let xyz = match (self.points, self.xyz_b64) {
            (Some(_), Some(_)) => {
                return Err(ServiceError::invalid(
                    "cloud: send `points` or `xyz_b64`, not both",
                ));
            }
            (Some(points), None) => points
                .iter()
                .flatten()
                .flat_map(|c| c.to_le_bytes())
                .collect(),
            (None, Some(text)) => base64_field("cloud.xyz_b64", &text)?,
            (None, None) => return Err(ServiceError::invalid("cloud needs `points` or `xyz_b64`")),
        };
        let rgb = match self.rgb_b64 {
            Some(text) => base64_field("cloud.rgb_b64", &text)?,
            None => bytes::Bytes::new(),
        };
        Ok(proto::PointCloud {
            xyz,
            rgb,
            frame_id: self.frame_id.unwrap_or_default(),
            labels: self.labels.unwrap_or_default(),
        })
    }
}

impl Depth {
    fn into_proto(self) -> Result<proto::DepthImage, ServiceError> {
        let encoding = match self.encoding {
            DepthEncoding::U16 => proto::DepthEncoding::U16,
            DepthEncoding::F32 => proto::DepthEncoding::F32,
        };
        let k = self.intrinsics;
        Ok(proto::DepthImage {
            width: self.width,
            height: self.height,
            encoding: encoding.into(),
            data: base64_field("depth.data_b64", &self.data_b64)?,
            depth_scale: self.depth_scale,
            intrinsics: Some(proto::Intrinsics {
                fx: k.fx,
                fy: k.fy,
                cx: k.cx,
                cy: k.cy,
            }),
            instance_mask: self.instance_mask.unwrap_or_default(),
            frame_id: self.frame_id.unwrap_or_default(),
        })
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlanResponse {
    pub grasps: Vec<Grasp>,
    pub occupancy: Option<Occupancy>,
    pub timings_ms: BTreeMap<String, f64>,
    pub model_id: String,
    pub request_id: String,
    /// "not_requested" or "applied".
    pub collision_check: String,
    pub removed: BTreeMap<String, u32>,
    pub warnings: Vec<String>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Grasp {
    pub score: f32,
    pub width: f32,
    pub height: f32,
    pub depth: f32,
    pub rotation: Vec<f32>,
    pub translation: Vec<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub base: Option<BasePose>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BasePose {
    pub rotation: Vec<f32>,
    pub translation: Vec<f32>,
    pub pre_grasp_translation: Vec<f32>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Occupancy {
    pub voxel_size: f32,
    pub centres: Vec<[f32; 3]>,
    pub probabilities: Vec<f32>,
}

impl From<proto::PlanResponse> for PlanResponse {
    fn from(response: proto::PlanResponse) -> Self {
        let collision = proto::CollisionCheck::try_from(response.collision_check)
            .unwrap_or(proto::CollisionCheck::Unspecified);
        let removed = response.removed.unwrap_or_default();
        Self {
            grasps: response.grasps.into_iter().map(Grasp::from).collect(),
            occupancy: response.occupancy.map(|o| Occupancy {
                voxel_size: o.voxel_size,
                centres: o
                    .centres
                    .chunks_exact(3)
                    .map(|c| [c[0], c[1], c[2]])
                    .collect(),
                probabilities: o.probabilities,
            }),
            timings_ms: response.timings_ms.into_iter().collect(),
            model_id: response.model_id,
            request_id: response.request_id,
            collision_check: match collision {
                proto::CollisionCheck::NotRequested => "not_requested",
                proto::CollisionCheck::Applied => "applied",
                proto::CollisionCheck::Unspecified => "unspecified",
            }
            .to_owned(),
            removed: BTreeMap::from([
                ("candidates".to_owned(), removed.candidates),
                ("nms".to_owned(), removed.nms),
                ("approach_cone".to_owned(), removed.approach_cone),
                ("max_opening".to_owned(), removed.max_opening),
                ("min_score".to_owned(), removed.min_score),
                ("target".to_owned(), removed.target),
                ("collision".to_owned(), removed.collision),
                ("top_k".to_owned(), removed.top_k),
            ]),
            warnings: response.warnings,
        }
    }
}

impl From<proto::Grasp> for Grasp {
    fn from(g: proto::Grasp) -> Self {
        Self {
            score: g.score,
            width: g.width,
            height: g.height,
            depth: g.depth,
            rotation: g.rotation,
            translation: g.translation,
            base: g.base.map(|b| BasePose {
                rotation: b.rotation,
                translation: b.translation,
                pre_grasp_translation: b.pre_grasp_translation,
            }),
        }
    }
}

/// `{"error": {"code", "message"}}`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ErrorBody {
    pub error: ErrorDetail,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ErrorDetail {
    pub code: String,
    pub message: String,
}

impl From<&ServiceError> for ErrorBody {
    fn from(error: &ServiceError) -> Self {
        Self {
            error: ErrorDetail {
                code: error.class().code.to_owned(),
                message: error.to_string(),
            },
        }
    }
}

/// `GET /v1/model`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelCard {
    pub model_id: String,
    pub preset: String,
    pub variant: String,
    pub weights: String,
    pub untrained: bool,
    pub num_points: u32,
    pub min_points: u32,
    pub max_points: u32,
    pub max_message_bytes: u64,
    pub max_batch: u32,
    pub warnings: Vec<String>,
}

impl From<proto::ModelInfo> for ModelCard {
    fn from(info: proto::ModelInfo) -> Self {
        Self {
            model_id: info.model_id,
            preset: info.preset,
            variant: info.variant,
            weights: info.weights,
            untrained: info.untrained,
            num_points: info.num_points,
            min_points: info.min_points,
            max_points: info.max_points,
            max_message_bytes: info.max_message_bytes,
            max_batch: info.max_batch,
            warnings: info.warnings,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn points_and_base64_give_the_same_wire_cloud() {
        let points: PlanRequest =
            serde_json::from_str(r#"{"cloud": {"points": [[1, 2, 3]]}, "seed": 4}"#).unwrap();
        let packed: Vec<u8> = [1.0f32, 2.0, 3.0]
            .iter()
            .flat_map(|c| c.to_le_bytes())
            .collect();
        let text = format!(
            r#"{{"cloud": {{"xyz_b64": "{}"}}, "seed": 4}}"#,
            BASE64.encode(&packed)
        );
        let b64: PlanRequest = serde_json::from_str(&text).unwrap();
        assert_eq!(points.into_proto().unwrap(), b64.into_proto().unwrap());
    }

    #[test]
    fn misspelt_options_and_wrong_types_are_errors() {
        assert!(serde_json::from_str::<PlanRequest>(r#"{"max_grasp": 3}"#).is_err());
        assert!(serde_json::from_str::<PlanRequest>(r#"{"max_grasps": "many"}"#).is_err());
        let huge: PlanRequest = serde_json::from_str(r#"{"max_grasps": 99999999999}"#).unwrap();
        assert_eq!(
            huge.into_proto().unwrap().options.unwrap().max_grasps,
            Some(i32::MAX)
        );
    }
}
