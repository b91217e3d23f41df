"""Route maps: the SQLite route store, the capture policy that decides when teaching stores a node, and
node-to-node shifts. Teach writes with `RouteWriter`, repeat reads with `RouteMap`."""

from tnr_air.route.capture import CaptureDecision, CapturePolicy, CaptureSample
from tnr_air.route.errors import RouteError
from tnr_air.route.metadata import SCHEMA_VERSION, CameraIntrinsics, RouteMetadata
from tnr_air.route.shifts import ShiftFn, shift_to_next
from tnr_air.route.store import CommandLog, NodeShift, RouteMap, RouteNode, RouteWriter

__all__ = ["SCHEMA_VERSION", "CameraIntrinsics", "CaptureDecision", "CapturePolicy", "CaptureSample",
           "CommandLog", "NodeShift", "RouteError", "RouteMap", "RouteMetadata", "RouteNode", "RouteWriter",
           "ShiftFn", "shift_to_next"]
