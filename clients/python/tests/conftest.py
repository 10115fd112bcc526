"""Starts the real `occugrasp serve` binary on loopback ports for the client tests."""

import os
import pathlib
import socket
import subprocess
import time

import numpy as np
import pytest

from occugrasp_client import HttpClient

REPO = pathlib.Path(__file__).resolve().parents[3]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="session")
def server():
    binary = pathlib.Path(os.environ.get("OCCUGRASP_BIN", REPO / "target" / "release" / "occugrasp"))
    if not binary.exists():
        pytest.fail(f"{binary} is missing: run `cargo build --release` first")
    grpc_port, http_port, zenoh_port = free_port(), free_port(), free_port()
    weights = REPO / "models" / "occugrasp-cpu.safetensors"
    model_args = ["--weights", str(weights)] if weights.exists() else ["--init-seed", "7"]
    proc = subprocess.Popen(
        [str(binary), "serve", "--grpc-addr", f"127.0.0.1:{grpc_port}", "--http-addr", f"127.0.0.1:{http_port}",
         "--zenoh-listen", f"tcp/127.0.0.1:{zenoh_port}", *model_args],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    http = HttpClient(f"http://127.0.0.1:{http_port}")
    deadline = time.monotonic() + 180
    while not http.ready():
        if proc.poll() is not None:
            pytest.fail("server exited: " + proc.stderr.read().decode(errors="replace")[-2000:])
        if time.monotonic() > deadline:
            proc.kill()
            pytest.fail("server not ready within 180 s")
        time.sleep(0.2)
    yield {"grpc": f"127.0.0.1:{grpc_port}", "http": f"http://127.0.0.1:{http_port}",
           "zenoh": f"tcp/127.0.0.1:{zenoh_port}"}
    proc.terminate()
    try:
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()


def table_scene(seed: int = 0, n_table: int = 12000) -> np.ndarray:
    """A camera-frame cloud (OpenCV axes) of a table 0.6 m in front of the camera with three boxes on it."""
    rng = np.random.default_rng(seed)
    table = np.column_stack([rng.uniform(-0.25, 0.25, n_table), rng.uniform(-0.2, 0.2, n_table),
                             np.full(n_table, 0.6) + rng.normal(0, 0.001, n_table)])
    parts = [table]
    for cx, cy, size, height in [(-0.08, 0.0, 0.04, 0.06), (0.06, 0.05, 0.05, 0.04), (0.05, -0.08, 0.03, 0.08)]:
        n = 2500
        # box faces seen from above (top) and from the sides, camera looks along +z toward the table
        top = np.column_stack([rng.uniform(cx - size / 2, cx + size / 2, n), rng.uniform(cy - size / 2, cy + size / 2, n),
                               np.full(n, 0.6 - height)])
        side = np.column_stack([np.full(n // 2, cx - size / 2), rng.uniform(cy - size / 2, cy + size / 2, n // 2),
                                rng.uniform(0.6 - height, 0.6, n // 2)])
        parts += [top, side]
    return np.concatenate(parts).astype(np.float32)


# Camera 0.6 m above the table looking straight down: camera z -> base -z, camera y -> base -y.
CAMERA_TO_BASE = np.array([[1.0, 0, 0, 0.5], [0, -1.0, 0, 0.0], [0, 0, -1.0, 0.6], [0, 0, 0, 1.0]])
