"""Flight logs in MCAP, which Foxglove opens as it is.

Topics (JSON-encoded, each with a JSON schema):
- `/tnr_air/step`: one record per loop step (time, mode, estimated distance, confidence, node, shifts,
  commands, safety action, telemetry, and the simulator's ground truth where there is one);
- `/tnr_air/camera`: `foxglove.CompressedImage` JPEGs of the camera, every `image_every` steps;
- `/tnr_air/route`: the taught node positions, once at the start (for plots and the console replay).
Every message is flushed in MCAP chunks; a log cut short by a crash keeps what was written before the last
chunk (`read_flight_log` reads what it can).
"""

from __future__ import annotations

import base64
import json
import math
from pathlib import Path
from typing import Any, Optional

import numpy as np

STEP_TOPIC = "/tnr_air/step"
CAMERA_TOPIC = "/tnr_air/camera"
ROUTE_TOPIC = "/tnr_air/route"

_STEP_SCHEMA = {"type": "object", "title": "tnr_air.Step", "properties": {
    "t_s": {"type": "number"}, "mode": {"type": "string"}, "distance_m": {"type": "number"},
    "confidence": {"type": "number"}, "node": {"type": "integer"}, "dx_px": {"type": ["number", "null"]},
    "dy_px": {"type": ["number", "null"]}, "action": {"type": "string"}}}
_IMAGE_SCHEMA = {"type": "object", "title": "foxglove.CompressedImage", "properties": {
    "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
    "frame_id": {"type": "string"}, "format": {"type": "string"},
    "data": {"type": "string", "contentEncoding": "base64"}}}
_ROUTE_SCHEMA = {"type": "object", "title": "tnr_air.Route", "properties": {
    "distances_m": {"type": "array"}, "xy_m": {"type": "array"}}}


def _clean(value: Any) -> Any:
    """JSON-safe: numpy scalars to Python, non-finite floats to None."""
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


class FlightLogWriter:
    def __init__(self, path: str | Path, image_every: int = 5):
        from mcap.writer import Writer

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file)
        self._writer.start(profile="", library="tnr-air")
        self._channels = {}
        for topic, title, schema in ((STEP_TOPIC, "tnr_air.Step", _STEP_SCHEMA),
                                     (CAMERA_TOPIC, "foxglove.CompressedImage", _IMAGE_SCHEMA),
                                     (ROUTE_TOPIC, "tnr_air.Route", _ROUTE_SCHEMA)):
            sid = self._writer.register_schema(title, "jsonschema", json.dumps(schema).encode())
            self._channels[topic] = self._writer.register_channel(topic, "json", sid)
        self.image_every = max(1, image_every)
        self._steps = 0
        self._closed = False

    def _add(self, topic: str, t_s: float, msg: dict) -> None:
        ns = int(max(t_s, 0.0) * 1e9)
        self._writer.add_message(self._channels[topic], log_time=ns, publish_time=ns,
                                 data=json.dumps(_clean(msg), separators=(",", ":")).encode())

    def route(self, distances_m, xy_m) -> None:
        self._add(ROUTE_TOPIC, 0.0, {"distances_m": list(map(float, distances_m)),
                                     "xy_m": [list(map(float, p)) for p in xy_m]})

    def step(self, record: dict, jpeg: Optional[bytes] = None) -> None:
        t = float(record.get("t_s", 0.0))
        self._add(STEP_TOPIC, t, record)
        if jpeg is not None:  # the caller passes one every `image_every` frames
            sec = int(t)
            self._add(CAMERA_TOPIC, t, {"timestamp": {"sec": sec, "nsec": int((t - sec) * 1e9)},
                                        "frame_id": "camera", "format": "jpeg",
                                        "data": base64.b64encode(jpeg).decode()})
        self._steps += 1

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._writer.finish()
            self._file.close()

    def __enter__(self) -> "FlightLogWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_flight_log(path: str | Path) -> dict:
    """{'steps': [records], 'route': {...} or None, 'images': [(t_s, jpeg bytes)]}."""
    from mcap.reader import make_reader

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: flight log not found")
    out: dict = {"steps": [], "route": None, "images": []}
    with open(path, "rb") as f:
        try:
            reader = make_reader(f)
            for _schema, channel, message in reader.iter_messages():
                data = json.loads(message.data)
                if channel.topic == STEP_TOPIC:
                    out["steps"].append(data)
                elif channel.topic == ROUTE_TOPIC:
                    out["route"] = data
                elif channel.topic == CAMERA_TOPIC:
                    out["images"].append((message.log_time / 1e9, base64.b64decode(data["data"])))
        except Exception as exc:  # a log cut short: keep what was read
            if not out["steps"]:
                raise ValueError(f"{path}: not a readable tnr-air flight log (MCAP): {exc}") from exc
    return out
