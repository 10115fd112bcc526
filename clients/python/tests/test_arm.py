"""The arm client on its own: frames, URScript over a real loopback socket, the simulated pick."""

import math
import socket
import threading

import numpy as np
import pytest

from occugrasp_client import Grasp, Pose, SimulatedArm, URArm, pick, tool_poses
from occugrasp_client.arm import grasp_to_tool, rotation_vector


def axis_angle_matrix(axis, angle):
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def top_down_grasp(x, y, z, width=0.04, depth=0.02):
    # approach straight down in a z-up base frame, closing along base y
    r = np.column_stack([[0, 0, -1.0], [0, 1.0, 0], [1.0, 0, 0]])
    base = Pose(r, np.array([x, y, z]))
    return Grasp(score=1.0, width=width, height=0.02, depth=depth, rotation=r.astype(np.float32),
                 translation=np.zeros(3, np.float32), base=base, pre_grasp_base=None)


@pytest.mark.parametrize("angle", [0.0, 1e-4, 0.5, 2.0, math.pi - 1e-7, math.pi])
def test_rotation_vector_round_trips(angle):
    rng = np.random.default_rng(7)
    for _ in range(20):
        axis = rng.normal(size=3)
        r = axis_angle_matrix(axis, angle)
        v = rotation_vector(r)
        back = axis_angle_matrix(v, np.linalg.norm(v)) if np.linalg.norm(v) > 0 else np.eye(3)
        np.testing.assert_allclose(back, r, atol=1e-5)


def test_tool_frame_is_a_rotation_with_z_along_the_approach():
    r = axis_angle_matrix([0.3, -0.2, 0.9], 1.1)
    t = grasp_to_tool(r)
    np.testing.assert_allclose(t.T @ t, np.eye(3), atol=1e-9)
    assert np.linalg.det(t) == pytest.approx(1.0)
    np.testing.assert_allclose(t[:, 2], r[:, 0])
    np.testing.assert_allclose(t[:, 1], r[:, 1])


def test_pre_grasp_is_back_along_the_approach_and_tcp_at_fingertips():
    g = top_down_grasp(0.4, 0.0, 0.05, depth=0.03)
    pre, at = tool_poses(g)
    np.testing.assert_allclose(at[:3, 3], [0.4, 0.0, 0.02])
    np.testing.assert_allclose(pre[:3, 3], [0.4, 0.0, 0.12])


def test_simulated_pick_holds_a_box_and_misses_empty_space():
    rng = np.random.default_rng(0)
    # a 3 cm wide, 6 cm tall box standing on the table at (0.4, 0, 0)
    box = rng.uniform([0.385, -0.015, 0.0], [0.415, 0.015, 0.06], size=(4000, 3))
    arm = SimulatedArm(scene_points=box)
    held = pick(arm, [top_down_grasp(0.4, 0.0, 0.06, width=0.05)], reachable=arm.reachable)
    assert held is not None and held.holding
    arm = SimulatedArm(scene_points=box)
    missed = pick(arm, [top_down_grasp(0.6, 0.2, 0.06, width=0.05)], reachable=arm.reachable)
    assert missed is not None and not missed.holding
    # out of reach: skipped, the next grasp is used
    arm = SimulatedArm(scene_points=box)
    res = pick(arm, [top_down_grasp(2.0, 0.0, 0.06), top_down_grasp(0.4, 0.0, 0.06, width=0.05)],
               reachable=arm.reachable)
    assert res.grasp.base.translation[0] == pytest.approx(0.4) and res.holding


def test_urarm_sends_one_program_over_tcp():
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    received = bytearray()

    def serve():
        conn, _ = server.accept()
        with conn:
            while chunk := conn.recv(65536):
                received.extend(chunk)

    thread = threading.Thread(target=serve)
    thread.start()
    arm = URArm(host="127.0.0.1", port=port)
    pick(arm, [top_down_grasp(0.4, 0.1, 0.05)])
    arm.send()
    thread.join(timeout=5)
    server.close()
    text = received.decode()
    assert text.startswith("def occugrasp_pick():") and text.rstrip().endswith("end")
    moves = [line for line in text.splitlines() if "movel" in line]
    assert len(moves) == 3
    assert "p[0.40000, 0.10000, 0.13000" in moves[0]  # pre-grasp 0.1 above the fingertips
    assert "rq_move_and_wait_mm(60.0)" in text and "rq_close_and_wait()" in text
    assert arm.program == []
