"""Python clients for the occugrasp grasp-planning service: gRPC, HTTP and zenoh, plus a thin arm client."""

from .arm import PickResult, SimulatedArm, URArm, pick, tool_poses
from .grpc_client import GrpcClient
from .http import HttpClient
from .types import Grasp, PlanError, PlanResult, Pose, build_request

__all__ = [
    "GrpcClient",
    "HttpClient",
    "Grasp",
    "PickResult",
    "PlanError",
    "PlanResult",
    "Pose",
    "SimulatedArm",
    "URArm",
    "build_request",
    "pick",
    "tool_poses",
]


def zenoh_client(*args, **kwargs):
    """Opens a `ZenohClient` (imported lazily: eclipse-zenoh is an optional dependency)."""
    from .zenoh_client import ZenohClient

    return ZenohClient(*args, **kwargs)
