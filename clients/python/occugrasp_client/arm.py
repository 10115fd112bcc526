"""A thin arm client: turn a planned grasp into arm motions.

The sequence is the usual one for a parallel-jaw pick: open the gripper a little
wider than the grasp, move to the pre-grasp pose (0.1 m back along the approach),
move straight in until the tool centre point is at the fingertip centre, close,
and lift. Poses are 4x4 matrices in the robot base frame with the tool's z axis
along the approach and its y axis along the closing axis (the usual flange
convention of Universal Robots and Robotiq grippers).

`SimulatedArm` runs the sequence against a point cloud of the scene (used by the
tests); `URArm` sends the same sequence as one URScript program to a Universal
Robots controller's secondary interface (TCP port 30002).
"""

from __future__ import annotations

import math
import socket
from dataclasses import dataclass, field
from typing import Optional, Protocol

import numpy as np

from .types import Grasp

PRE_GRASP_DISTANCE = 0.1
LIFT_HEIGHT = 0.1
OPEN_MARGIN = 0.02


def grasp_to_tool(rotation: np.ndarray) -> np.ndarray:
    """Tool rotation (z = approach, y = closing axis) from a GraspNet rotation (x = approach, y = closing)."""
    r = np.asarray(rotation, dtype=np.float64)
    return np.column_stack([-r[:, 2], r[:, 1], r[:, 0]])


def tool_poses(grasp: Grasp) -> tuple[np.ndarray, np.ndarray]:
    """(pre-grasp, grasp) tool poses in the base frame; the TCP sits at the fingertip centre."""
    if grasp.base is None:
        raise ValueError("the grasp has no base-frame pose: plan with camera_to_base")
    r = grasp.base.rotation
    approach = r[:, 0]
    tcp = grasp.base.translation + grasp.depth * approach
    grasp_pose = np.eye(4)
    grasp_pose[:3, :3] = grasp_to_tool(r)
    grasp_pose[:3, 3] = tcp
    pre = grasp_pose.copy()
    pre[:3, 3] = tcp - PRE_GRASP_DISTANCE * approach
    return pre, grasp_pose


def rotation_vector(r: np.ndarray) -> np.ndarray:
    """Axis-angle vector (UR's rx, ry, rz) of a rotation matrix, stable near 0 and pi."""
    r = np.asarray(r, dtype=np.float64)
    cos = np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)
    angle = math.acos(cos)
    if angle < 1e-9:
        return np.zeros(3)
    if math.pi - angle < 1e-6:
        # axis from the symmetric part: R = 2 a a^T - I
        a = np.sqrt(np.maximum((np.diag(r) + 1.0) / 2.0, 0.0))
        i = int(np.argmax(a))
        for j in range(3):
            if j != i:
                a[j] = math.copysign(a[j], r[i, j] + r[j, i])
        return a / np.linalg.norm(a) * angle
    axis = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / (2.0 * math.sin(angle))
    return axis * angle


class Arm(Protocol):
    def open_gripper(self, width: float) -> None: ...
    def move_linear(self, pose: np.ndarray) -> None: ...
    def close_gripper(self) -> bool: ...


@dataclass
class PickResult:
    grasp: Grasp
    holding: bool
    poses: list[np.ndarray]


def pick(arm: Arm, grasps: list[Grasp], reachable=None) -> Optional[PickResult]:
    """Executes the first (best) grasp whose poses `reachable(pose)` accepts; None when none is."""
    for grasp in grasps:
        pre, at = tool_poses(grasp)
        lift = at.copy()
        lift[2, 3] += LIFT_HEIGHT
        poses = [pre, at, lift]
        if reachable is not None and not all(reachable(p) for p in poses):
            continue
        arm.open_gripper(min(grasp.width + OPEN_MARGIN, 0.1))
        arm.move_linear(pre)
        arm.move_linear(at)
        holding = arm.close_gripper()
        arm.move_linear(lift)
        return PickResult(grasp=grasp, holding=holding, poses=poses)
    return None


@dataclass
class SimulatedArm:
    """A kinematic arm in a point-cloud scene: it checks reach and what the jaws close on.

    `scene_points` are (N, 3) base-frame points of the scene. Closing the gripper
    reports `holding` when enough points lie between the jaws (inside the opening,
    within the finger height and length), the test a real gripper's width sensor
    would answer.
    """

    scene_points: np.ndarray
    reach: float = 0.85  # UR5e
    finger_length: float = 0.04
    finger_height: float = 0.02
    min_points: int = 5
    pose: np.ndarray = field(default_factory=lambda: np.eye(4))
    opening: float = 0.1
    log: list[tuple[str, object]] = field(default_factory=list)

    def reachable(self, pose: np.ndarray) -> bool:
        return float(np.linalg.norm(pose[:3, 3])) <= self.reach and pose[2, 3] > 0.0

    def open_gripper(self, width: float) -> None:
        self.opening = width
        self.log.append(("open", width))

    def move_linear(self, pose: np.ndarray) -> None:
        if not self.reachable(pose):
            raise ValueError(f"pose out of reach: {pose[:3, 3]}")
        self.pose = pose
        self.log.append(("move", pose.copy()))

    def close_gripper(self) -> bool:
        # Points in the tool frame: z along the approach, y the closing axis; the TCP is the fingertip centre.
        local = (self.scene_points - self.pose[:3, 3]) @ self.pose[:3, :3]
        between = (
            (np.abs(local[:, 1]) < self.opening / 2)
            & (np.abs(local[:, 0]) < self.finger_height / 2)
            & (local[:, 2] > -self.finger_length)
            & (local[:, 2] <= 0.0)
        )
        holding = int(between.sum()) >= self.min_points
        self.log.append(("close", holding))
        return holding


@dataclass
class URArm:
    """A Universal Robots arm driven by URScript over the secondary interface (port 30002).

    The pick is sent as one program so the controller runs the moves in order.
    Gripper commands are URScript snippets; the defaults call the Robotiq URCap's
    `rq_move_and_wait_mm` / `rq_close_and_wait`, so change them for another gripper.
    """

    host: str
    port: int = 30002
    acceleration: float = 0.5
    velocity: float = 0.1
    open_command: str = "rq_move_and_wait_mm({mm:.1f})"
    close_command: str = "rq_close_and_wait()"
    program: list[str] = field(default_factory=list)

    def open_gripper(self, width: float) -> None:
        self.program.append("  " + self.open_command.format(mm=width * 1000.0))

    def move_linear(self, pose: np.ndarray) -> None:
        x, y, z = pose[:3, 3]
        rx, ry, rz = rotation_vector(pose[:3, :3])
        self.program.append(
            f"  movel(p[{x:.5f}, {y:.5f}, {z:.5f}, {rx:.5f}, {ry:.5f}, {rz:.5f}], "
            f"a={self.acceleration}, v={self.velocity})"
        )

    def close_gripper(self) -> bool:
        # The secondary interface does not report back; read the gripper over RTDE to know the outcome.
        self.program.append("  " + self.close_command)
        return True

    def script(self) -> str:
        return "def occugrasp_pick():\n" + "\n".join(self.program) + "\nend\n"

    def send(self, timeout: float = 5.0) -> None:
        """Sends the collected moves as one program, then clears them."""
        with socket.create_connection((self.host, self.port), timeout=timeout) as s:
            s.sendall(self.script().encode("ascii"))
        self.program.clear()
