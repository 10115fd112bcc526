"""The occugrasp.v1 protobuf modules, generated from the repository's proto/ on first use.

Generating at import time (into a cache folder beside this file) keeps the one
schema in proto/ the only source: there is no second, hand-edited copy to drift.
Set OCCUGRASP_PROTO to point at another proto/ folder.
"""

from __future__ import annotations

import importlib
import os
import pathlib
import sys

_HERE = pathlib.Path(__file__).resolve().parent
_OUT = _HERE / "_generated"


def _proto_root() -> pathlib.Path:
    env = os.environ.get("OCCUGRASP_PROTO")
    if env:
        return pathlib.Path(env)
    return _HERE.parent.parent.parent / "proto"


def _generate() -> None:
    from grpc_tools import protoc

    root = _proto_root()
    files = sorted(str(p.relative_to(root)) for p in (root / "occugrasp" / "v1").glob("*.proto"))
    if not files:
        raise RuntimeError(f"no occugrasp/v1/*.proto under {root}; set OCCUGRASP_PROTO")
    _OUT.mkdir(exist_ok=True)
    import grpc_tools

    include = pathlib.Path(grpc_tools.__file__).parent / "_proto"
    args = ["protoc", f"-I{root}", f"-I{include}", f"--python_out={_OUT}", f"--grpc_python_out={_OUT}", *files]
    if protoc.main(args) != 0:
        raise RuntimeError("protoc failed on " + ", ".join(files))


def _stale() -> bool:
    generated = _OUT / "occugrasp" / "v1" / "planner_pb2.py"
    if not generated.exists():
        return True
    protos = list((_proto_root() / "occugrasp" / "v1").glob("*.proto"))
    return any(p.stat().st_mtime > generated.stat().st_mtime for p in protos)


def _load():
    if _stale():
        _generate()
    if str(_OUT) not in sys.path:
        sys.path.insert(0, str(_OUT))
    pb2 = importlib.import_module("occugrasp.v1.planner_pb2")
    grpc_pb2 = importlib.import_module("occugrasp.v1.planner_pb2_grpc")
    return pb2, grpc_pb2


planner_pb2, planner_pb2_grpc = _load()
