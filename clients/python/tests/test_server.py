"""The real Python clients against the real server on loopback: gRPC, HTTP and zenoh."""

import numpy as np
import pytest

from occugrasp_client import GrpcClient, HttpClient, PlanError, SimulatedArm, pick, zenoh_client

from conftest import CAMERA_TO_BASE, table_scene


def test_three_transports_return_identical_grasps(server):
    cloud = table_scene()
    http = HttpClient(server["http"]).plan(cloud, max_grasps=20, seed=3)
    with GrpcClient(server["grpc"]) as g:
        grpc = g.plan(cloud, max_grasps=20, seed=3)
    with zenoh_client(server["zenoh"]) as z:
        zen = z.plan(cloud, max_grasps=20, seed=3)
    assert len(http.grasps) > 0
    assert [g.key() for g in http.grasps] == [g.key() for g in grpc.grasps] == [g.key() for g in zen.grasps]
    scores = [g.score for g in http.grasps]
    assert scores == sorted(scores, reverse=True)
    for grasp in http.grasps:
        r = grasp.rotation.astype(np.float64)
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-4)
        assert 0.0 <= grasp.width <= 0.1


def test_width_margin_opens_the_grasps_on_every_transport(server):
    # Without the collision check the same grasps come back; only their widths change.
    cloud, opts = table_scene(), dict(max_grasps=20, seed=3, collision_check=False)
    raw = HttpClient(server["http"]).plan(cloud, width_margin=0.0, **opts)
    with GrpcClient(server["grpc"]) as g:
        grpc = g.plan(cloud, width_margin=0.02, **opts)
    with zenoh_client(server["zenoh"]) as z:
        zen = z.plan(cloud, width_margin=0.02, **opts)
    http = HttpClient(server["http"]).plan(cloud, width_margin=0.02, **opts)
    assert len(raw.grasps) > 0
    for wide in (grpc, zen, http):
        np.testing.assert_allclose([g.score for g in wide.grasps], [g.score for g in raw.grasps], rtol=1e-6)
        expected = [min(g.width + 0.02, max(0.1, g.width)) for g in raw.grasps]
        np.testing.assert_allclose([g.width for g in wide.grasps], expected, atol=1e-6)
    with pytest.raises(PlanError) as err:
        HttpClient(server["http"]).plan(cloud, width_margin=0.5)
    assert err.value.code == "invalid_argument" and "width_margin" in str(err.value)


def test_occupancy_is_returned_on_request(server):
    res = HttpClient(server["http"]).plan(table_scene(), max_grasps=5, return_occupancy=True)
    info = HttpClient(server["http"]).model_info()
    if "no_occupancy" in str(info):
        pytest.skip("the served model has no occupancy head")
    assert res.occupancy_centres is not None and len(res.occupancy_centres) > 0
    assert res.occupancy_centres.shape[0] == res.occupancy_probabilities.shape[0]
    assert np.all((res.occupancy_probabilities >= 0) & (res.occupancy_probabilities <= 1))


@pytest.mark.parametrize("transport", ["http", "grpc", "zenoh"])
def test_bad_input_is_a_typed_error_and_the_server_keeps_serving(server, transport):
    bad = table_scene()
    bad[10, 1] = np.nan
    if transport == "http":
        client = HttpClient(server["http"])
    elif transport == "grpc":
        client = GrpcClient(server["grpc"])
    else:
        client = zenoh_client(server["zenoh"])
    with pytest.raises(PlanError) as err:
        client.plan(bad)
    assert err.value.code in ("invalid_argument", "INVALID_ARGUMENT".lower())
    with pytest.raises(PlanError) as err:
        client.plan(table_scene()[:2])
    assert err.value.code == "invalid_argument"
    assert len(client.plan(table_scene(), max_grasps=3).grasps) > 0
    if transport != "http":
        client.close()


def test_base_frame_poses_drive_the_simulated_arm(server):
    cloud = table_scene()
    res = HttpClient(server["http"]).plan(cloud, max_grasps=10, camera_to_base=CAMERA_TO_BASE)
    assert res.grasps
    for g in res.grasps:
        # the server's base-frame pose is the camera-frame pose moved by camera_to_base
        np.testing.assert_allclose(g.base.rotation, CAMERA_TO_BASE[:3, :3] @ g.rotation, atol=1e-4)
        np.testing.assert_allclose(g.base.translation, CAMERA_TO_BASE[:3, :3] @ g.translation + CAMERA_TO_BASE[:3, 3],
                                   atol=1e-4)
        np.testing.assert_allclose(g.pre_grasp_base.translation, g.base.translation - 0.1 * g.base.rotation[:, 0],
                                   atol=1e-4)
    scene_base = cloud @ CAMERA_TO_BASE[:3, :3].T + CAMERA_TO_BASE[:3, 3]
    arm = SimulatedArm(scene_points=scene_base)
    done = pick(arm, res.grasps, reachable=arm.reachable)
    assert done is not None
    assert [kind for kind, _ in arm.log] == ["open", "move", "move", "close", "move"]


def test_depth_image_input_over_http(server):
    # a flat table 0.6 m away with a 4 cm box, rendered as a u16 depth image in millimetres
    w, h, f = 160, 120, 140.0
    depth = np.full((h, w), 600, dtype=np.uint16)
    depth[50:70, 70:90] = 540
    res = HttpClient(server["http"]).plan_depth(depth, fx=f, fy=f, cx=w / 2, cy=h / 2, depth_scale=0.001,
                                                max_grasps=5)
    assert isinstance(res.grasps, list)
    with pytest.raises(PlanError) as err:
        HttpClient(server["http"]).plan_depth(depth, fx=0.0, fy=f, cx=w / 2, cy=h / 2)
    assert err.value.code == "invalid_argument" and err.value.status == 400
