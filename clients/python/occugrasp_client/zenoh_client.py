"""zenoh client: queries `occugrasp/plan` with a protobuf `PlanRequest` payload.

Connects to explicit endpoints only, with multicast and gossip scouting off, so
it never searches the network for peers.
"""

from __future__ import annotations

import json

import zenoh

from ._proto import planner_pb2 as pb
from .types import PlanError, PlanResult, build_request, result_from_proto


def session_config(connect: str) -> "zenoh.Config":
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("peer"))
    config.insert_json5("connect/endpoints", json.dumps([connect]))
    config.insert_json5("listen/endpoints", json.dumps([]))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    return config


class ZenohClient:
    def __init__(self, connect: str = "tcp/127.0.0.1:7447", prefix: str = "occugrasp", timeout: float = 30.0):
        self.session = zenoh.open(session_config(connect))
        self.prefix = prefix
        self.timeout = timeout

    def close(self) -> None:
        self.session.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def plan(self, points, request_id: str = "", **options) -> PlanResult:
        """Plans grasps for (N, 3) camera-frame points; option keywords as in `build_request`."""
        req = build_request(points, request_id=request_id, **options)
        replies = self.session.get(
            f"{self.prefix}/plan",
            payload=req.SerializeToString(),
            encoding=zenoh.Encoding.APPLICATION_PROTOBUF,
            timeout=self.timeout,
        )
        for reply in replies:
            if reply.ok is not None:
                resp = pb.PlanResponse()
                resp.ParseFromString(reply.ok.payload.to_bytes())
                return result_from_proto(resp)
            err = pb.ErrorReply()
            try:
                err.ParseFromString(reply.err.payload.to_bytes())
            except Exception:  # noqa: BLE001 - an unparsable error body is still an error
                raise PlanError("internal", reply.err.payload.to_string()) from None
            raise PlanError(err.code, err.message)
        raise PlanError("deadline_exceeded", f"no reply on {self.prefix}/plan within {self.timeout} s")
