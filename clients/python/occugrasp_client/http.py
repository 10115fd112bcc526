"""HTTP client: `POST /v1/grasps` with the JSON body of DESIGN §6 (points packed as base64 f32)."""

from __future__ import annotations

import base64

import numpy as np
import requests

from .types import PlanError, PlanResult, _points, options_json, result_from_json


class HttpClient:
    def __init__(self, base_url: str = "http://127.0.0.1:8080", token: str | None = None, timeout: float = 30.0):
        self.base_url = base_url.rstrip("/")
        self.session = requests.Session()
        if token:
            self.session.headers["Authorization"] = f"Bearer {token}"
        self.timeout = timeout

    def plan(self, points, labels=None, request_id: str | None = None, **options) -> PlanResult:
        """Plans grasps for (N, 3) camera-frame points; option keywords as in `build_request`."""
        body = {"cloud": {"xyz_b64": base64.b64encode(_points(points).tobytes()).decode("ascii")}}
        if labels is not None:
            body["cloud"]["labels"] = [int(v) for v in np.asarray(labels).ravel()]
        if request_id:
            body["request_id"] = request_id
        body.update(options_json(**options))
        return self._post(body)

    def plan_depth(self, depth: np.ndarray, fx: float, fy: float, cx: float, cy: float,
                   depth_scale: float = 0.001, **options) -> PlanResult:
        """Plans grasps for a depth image (u16 with `depth_scale` metres per unit, or f32 metres)."""
        depth = np.ascontiguousarray(depth)
        if depth.dtype == np.uint16:
            encoding, data = "u16", depth.astype("<u2").tobytes()
        elif depth.dtype == np.float32:
            encoding, data = "f32", depth.astype("<f4").tobytes()
        else:
            raise ValueError("depth must be uint16 or float32")
        body = {
            "depth": {
                "width": int(depth.shape[1]),
                "height": int(depth.shape[0]),
                "encoding": encoding,
                "data_b64": base64.b64encode(data).decode("ascii"),
                "depth_scale": depth_scale,
                "intrinsics": {"fx": fx, "fy": fy, "cx": cx, "cy": cy},
            }
        }
        body.update(options_json(**options))
        return self._post(body)

    def model_info(self) -> dict:
        r = self.session.get(f"{self.base_url}/v1/model", timeout=self.timeout)
        _raise_for_error(r)
        return r.json()

    def ready(self) -> bool:
        try:
            return self.session.get(f"{self.base_url}/readyz", timeout=self.timeout).status_code == 200
        except requests.ConnectionError:
            return False

    def _post(self, body: dict) -> PlanResult:
        r = self.session.post(f"{self.base_url}/v1/grasps", json=body, timeout=self.timeout)
        _raise_for_error(r)
        return result_from_json(r.json())


def _raise_for_error(r: requests.Response) -> None:
    if r.status_code == 200:
        return
    try:
        err = r.json()["error"]
        raise PlanError(err["code"], err["message"], status=r.status_code)
    except (ValueError, KeyError, TypeError):
        raise PlanError("http_error", r.text[:200], status=r.status_code) from None
