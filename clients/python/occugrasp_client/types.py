"""Grasps and plan results as numpy-friendly Python values, built from any transport.

A grasp follows the GraspNet-1Billion convention: rotation column 0 is the
approach (palm to fingertips), column 1 the closing axis, column 2 their cross
product; `translation` is the grasp point and the fingertips sit at
`translation + depth * approach`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

from ._proto import planner_pb2 as pb


class PlanError(Exception):
    """An error answer from the server, with the stable code shared by all transports."""

    def __init__(self, code: str, message: str, status: Optional[int] = None):
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message
        self.status = status


@dataclass
class Pose:
    """A rigid pose: 3x3 rotation and translation (metres)."""

    rotation: np.ndarray
    translation: np.ndarray

    def matrix(self) -> np.ndarray:
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.translation
        return m


@dataclass
class Grasp:
    score: float
    width: float
    height: float
    depth: float
    rotation: np.ndarray  # (3, 3), camera frame
    translation: np.ndarray  # (3,), camera frame
    base: Optional[Pose] = None  # grasp pose in the robot base frame, when camera_to_base was sent
    pre_grasp_base: Optional[Pose] = None  # 0.1 m back along the approach, base frame

    @property
    def approach(self) -> np.ndarray:
        return self.rotation[:, 0]

    @property
    def fingertip_center(self) -> np.ndarray:
        """Where GraspNet's maintainers advise aligning the robot's tool centre point."""
        return self.translation + self.depth * self.approach

    def key(self) -> tuple:
        """Exact identity of the grasp, for comparing answers across transports."""
        return (
            np.float32(self.score).item(),
            np.float32(self.width).item(),
            np.float32(self.depth).item(),
            tuple(np.float32(self.rotation).ravel().tolist()),
            tuple(np.float32(self.translation).tolist()),
        )


@dataclass
class PlanResult:
    grasps: list[Grasp]
    model_id: str
    request_id: str
    timings_ms: dict[str, float] = field(default_factory=dict)
    occupancy_centres: Optional[np.ndarray] = None  # (K, 3)
    occupancy_probabilities: Optional[np.ndarray] = None  # (K,)
    occupancy_voxel_size: Optional[float] = None
    warnings: list[str] = field(default_factory=list)


def _base_poses(rot, trans, pre) -> tuple[Optional[Pose], Optional[Pose]]:
    if not rot:
        return None, None
    r = np.asarray(rot, dtype=np.float64).reshape(3, 3)
    return Pose(r, np.asarray(trans, dtype=np.float64)), Pose(r, np.asarray(pre, dtype=np.float64))


def result_from_proto(resp: Any) -> PlanResult:
    """Converts a `PlanResponse` message (gRPC or zenoh)."""
    if resp.HasField("error") and resp.error.code:
        raise PlanError(resp.error.code, resp.error.message)
    grasps = []
    for g in resp.grasps:
        base, pre = _base_poses(list(g.base.rotation), list(g.base.translation), list(g.base.pre_grasp_translation))
        grasps.append(
            Grasp(
                score=g.score,
                width=g.width,
                height=g.height,
                depth=g.depth,
                rotation=np.asarray(g.rotation, dtype=np.float32).reshape(3, 3),
                translation=np.asarray(g.translation, dtype=np.float32),
                base=base,
                pre_grasp_base=pre,
            )
        )
    result = PlanResult(
        grasps=grasps,
        model_id=resp.model_id,
        request_id=resp.request_id,
        timings_ms=dict(resp.timings_ms),
        warnings=list(resp.warnings),
    )
    if resp.HasField("occupancy"):
        result.occupancy_voxel_size = resp.occupancy.voxel_size
        result.occupancy_centres = np.asarray(resp.occupancy.centres, dtype=np.float32).reshape(-1, 3)
        result.occupancy_probabilities = np.asarray(resp.occupancy.probabilities, dtype=np.float32)
    return result


def result_from_json(body: dict) -> PlanResult:
    """Converts the HTTP JSON answer (DESIGN §6 shape)."""
    grasps = []
    for g in body["grasps"]:
        b = g.get("base") or {}
        base, pre = _base_poses(b.get("rotation"), b.get("translation"), b.get("pre_grasp_translation"))
        grasps.append(
            Grasp(
                score=g["score"],
                width=g["width"],
                height=g["height"],
                depth=g["depth"],
                rotation=np.asarray(g["rotation"], dtype=np.float32).reshape(3, 3),
                translation=np.asarray(g["translation"], dtype=np.float32),
                base=base,
                pre_grasp_base=pre,
            )
        )
    result = PlanResult(
        grasps=grasps,
        model_id=body.get("model_id", ""),
        request_id=body.get("request_id", ""),
        timings_ms=body.get("timings_ms", {}),
        warnings=body.get("warnings", []),
    )
    occ = body.get("occupancy")
    if occ:
        result.occupancy_voxel_size = occ["voxel_size"]
        result.occupancy_centres = np.asarray(occ["centres"], dtype=np.float32).reshape(-1, 3)
        result.occupancy_probabilities = np.asarray(occ["probabilities"], dtype=np.float32)
    return result


def _points(points) -> np.ndarray:
    pts = np.ascontiguousarray(np.asarray(points, dtype="<f4"))
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
    return pts


def build_request(points, request_id: str = "", **options) -> Any:
    """Builds a `PlanRequest` message from (N, 3) camera-frame points and option keywords.

    Options: max_grasps, min_score, collision_check, return_occupancy, seed,
    max_opening, width_margin, target_label, timeout_ms, workspace=(min3, max3),
    camera_to_base=(4, 4) array, approach_cone=(direction3, max_angle), labels=(N,) ints.
    """
    pts = _points(points)
    req = pb.PlanRequest(request_id=request_id)
    req.cloud.xyz = pts.tobytes()
    labels = options.pop("labels", None)
    if labels is not None:
        req.cloud.labels.extend(int(v) for v in labels)
    _fill_options(req.options, options)
    return req


def _fill_options(opt: Any, options: dict) -> None:
    for name in ("max_grasps", "min_score", "collision_check", "return_occupancy", "seed", "max_opening",
                 "width_margin", "target_label", "timeout_ms"):
        if name in options and options[name] is not None:
            setattr(opt, name, options.pop(name))
    ws = options.pop("workspace", None)
    if ws is not None:
        opt.workspace.min.extend(float(v) for v in ws[0])
        opt.workspace.max.extend(float(v) for v in ws[1])
    c2b = options.pop("camera_to_base", None)
    if c2b is not None:
        opt.camera_to_base.extend(float(v) for v in np.asarray(c2b, dtype=np.float64).ravel())
    cone = options.pop("approach_cone", None)
    if cone is not None:
        opt.approach_cone.direction.extend(float(v) for v in cone[0])
        opt.approach_cone.max_angle = float(cone[1])
    if options:
        raise TypeError("unknown options: " + ", ".join(sorted(options)))


def options_json(**options) -> dict:
    """The same option keywords as `build_request`, as top-level HTTP JSON fields."""
    out: dict[str, Any] = {}
    for name, value in options.items():
        if value is None:
            continue
        if name == "workspace":
            out[name] = {"min": list(map(float, value[0])), "max": list(map(float, value[1]))}
        elif name == "camera_to_base":
            out[name] = [float(v) for v in np.asarray(value, dtype=np.float64).ravel()]
        elif name == "approach_cone":
            out[name] = {"direction": list(map(float, value[0])), "max_angle": float(value[1])}
        else:
            out[name] = value
    return out
