"""gRPC client for `occugrasp.v1.GraspPlanner` (Plan, PlanStream, GetModelInfo)."""

from __future__ import annotations

from typing import Iterable, Iterator

import grpc

from ._proto import planner_pb2 as pb
from ._proto import planner_pb2_grpc as pb_grpc
from .types import PlanError, PlanResult, build_request, result_from_proto

# A 1280x720 cloud is 11 MB of packed xyz; match the server's raised limit.
MAX_MESSAGE_BYTES = 64 * 1024 * 1024


class GrpcClient:
    def __init__(self, target: str = "127.0.0.1:50051", token: str | None = None, timeout: float = 30.0):
        options = [
            ("grpc.max_send_message_length", MAX_MESSAGE_BYTES),
            ("grpc.max_receive_message_length", MAX_MESSAGE_BYTES),
        ]
        self.channel = grpc.insecure_channel(target, options=options)
        self.stub = pb_grpc.GraspPlannerStub(self.channel)
        self.metadata = [("authorization", f"Bearer {token}")] if token else None
        self.timeout = timeout

    def close(self) -> None:
        self.channel.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def plan(self, points, request_id: str = "", **options) -> PlanResult:
        """Plans grasps for (N, 3) camera-frame points; option keywords as in `build_request`."""
        req = build_request(points, request_id=request_id, **options)
        try:
            resp = self.stub.Plan(req, timeout=self.timeout, metadata=self.metadata)
        except grpc.RpcError as e:
            raise PlanError(e.code().name.lower(), e.details() or "", status=e.code().value[0]) from None
        return result_from_proto(resp)

    def plan_stream(self, requests: Iterable) -> Iterator[PlanResult]:
        """One answer per `PlanRequest` (from `build_request`), in order; a failed one raises when reached."""
        for resp in self.stub.PlanStream(iter(requests), metadata=self.metadata):
            yield result_from_proto(resp)

    def model_info(self):
        return self.stub.GetModelInfo(pb.GetModelInfoRequest(), timeout=self.timeout, metadata=self.metadata)
