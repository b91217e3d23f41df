"""Flight logs in MCAP, which Foxglove opens as it is.

Topics (JSON-encoded, each with a JSON schema):
- `/tnr_air/step`: one record per loop step (time, mode, estimated distance, confidence, node, shifts,
  commands, safety action, telemetry, and the simulator's ground truth where there is one);
- `/tnr_air/camera`: `foxglove.CompressedImage` JPEGs of the camera, every `image_every` steps;
- `/tnr_air/route`: the taught node positions, once at the start (for plots and the console replay).
A flight recorder's promise: the writer closes its chunk and hands it to the disk at least once a second (of
the flight's clock and of the wall clock; the first step at once) and asks the disk to keep it (fsync), on a
thread of its own, so a log cut off by a crash, a kill or a power loss keeps everything up to its last second
or so. `read_flight_log` reads a log record by record up to the last complete one and says where and why it ended
early (cut off without its footer, or damaged).
"""

from __future__ import annotations

import base64
import json
import math
import os
import queue
import threading
import time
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


_FLUSH, _CLOSE = object(), object()  # marks on the writer thread's queue


class FlightLogWriter:
    """The loop encodes each message (JSON) and queues it; the writer's own thread puts the messages into MCAP
    chunks and, at each flush mark, compresses the chunk, writes it and (sync) fsyncs it: the loop never waits
    for compression or the disk (an SD card's fsync can take 100 ms). flush_every_s: the longest stretch of the
    flight (its clock or the wall clock) a crash may lose; None: MCAP's 1 MB chunks, written in the loop itself,
    until close() (tnr-air before the flush, kept for bench/flightlog.py)."""

    def __init__(self, path: str | Path, image_every: int = 5, flush_every_s: Optional[float] = 1.0,
                 sync: bool = True):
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
        self.flush_every_s = flush_every_s
        self._sync = sync
        self._flushed_t = self._flushed_wall = -math.inf  # the first step is flushed at once
        self._error: Optional[BaseException] = None  # what stopped the writer thread (a full disk ...)
        self._queue: Optional[queue.SimpleQueue] = None
        self._thread = None
        if flush_every_s is not None:
            self._queue = queue.SimpleQueue()
            self._thread = threading.Thread(target=self._drain, name="flightlog-writer", daemon=True)
            self._thread.start()
        self._steps = 0
        self._closed = False

    def _drain(self) -> None:
        while True:
            item = self._queue.get()
            if item is _CLOSE:
                return
            try:
                if item is _FLUSH:
                    self._writer.flush()
                    if self._sync:
                        os.fsync(self._file.fileno())
                else:
                    channel, ns, data = item
                    self._writer.add_message(channel, log_time=ns, publish_time=ns, data=data)
            except BaseException as exc:  # raised in the loop at its next message
                self._error = exc
                return

    def _raise_error(self) -> None:
        if self._error is not None:
            raise OSError(f"{self.path}: the flight log could not be written: {self._error}") from self._error

    def _add(self, topic: str, t_s: float, msg: dict) -> None:
        ns = int(max(t_s, 0.0) * 1e9)
        data = json.dumps(_clean(msg), separators=(",", ":")).encode()
        if self._queue is None:
            self._writer.add_message(self._channels[topic], log_time=ns, publish_time=ns, data=data)
            return
        self._raise_error()
        self._queue.put((self._channels[topic], ns, data))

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
        if self._queue is not None:
            wall = time.monotonic()
            if t - self._flushed_t >= self.flush_every_s or wall - self._flushed_wall >= self.flush_every_s:
                self._queue.put(_FLUSH)
                self._flushed_t, self._flushed_wall = t, wall

    def close(self) -> None:
        """Everything queued written, the summary and footer after it, on the disk (with sync) and closed."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._thread is not None:
                self._queue.put(_CLOSE)
                self._thread.join()
                self._raise_error()
            self._writer.finish()
            self._file.flush()
            if self._sync:
                os.fsync(self._file.fileno())
        finally:
            self._file.close()

    def __enter__(self) -> "FlightLogWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class FlightLogError(ValueError):
    """A file that is not a readable tnr-air flight log."""


_MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEAD = 9  # opcode (1 byte) and length (8 bytes, little-endian)
CUT_OFF_WHY = "the log ended without its footer: the program was killed or lost power"


def read_flight_log(path: str | Path) -> dict:
    """{'steps': [records], 'route': {...} or None, 'images': [(t_s, jpeg bytes)], 'ended': None or why it ended
    early}.

    Read record by record, in the order written, up to the last complete and sound record: a log cut off at any
    byte gives everything before its last unfinished chunk, and `ended` says "cut off at t=... s (...)"; a log
    damaged inside gives everything before the damage, and `ended` says where. A file with no readable step
    before the cut or the damage is a FlightLogError."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: flight log not found")
    raw = memoryview(path.read_bytes())
    out: dict = {"steps": [], "route": None, "images": [], "ended": None}
    if bytes(raw[:len(_MAGIC)]) != _MAGIC[:len(raw)]:
        raise FlightLogError(f"{path}: not a tnr-air flight log (MCAP): it does not start as an MCAP file does")
    if len(raw) <= len(_MAGIC):
        raise FlightLogError(f"{path}: not a readable tnr-air flight log (MCAP): {len(raw)} bytes, cut off before "
                             f"its first step ({CUT_OFF_WHY})")
    footer = len(raw) >= 2 * len(_MAGIC) + _RECORD_HEAD and bytes(raw[-len(_MAGIC):]) == _MAGIC
    topics: dict[int, str] = {}
    pos, problem = len(_MAGIC), None
    while problem is None:
        if pos + _RECORD_HEAD > len(raw):
            problem = (pos, None) if pos == len(raw) or not footer else (pos, "a record head runs past the end")
            break
        opcode = raw[pos]
        length = int.from_bytes(raw[pos + 1:pos + _RECORD_HEAD], "little")
        end = pos + _RECORD_HEAD + length
        if end > len(raw):
            problem = (pos, None if not footer else f"a record of {length} bytes runs past the end of the file")
            break
        try:
            if _read_record(opcode, raw[pos + _RECORD_HEAD:end], topics, out):
                return out  # DataEnd or Footer: the whole flight is in the log
        except Exception as exc:  # damaged bytes: everything before them stands
            problem = (pos, str(exc) if isinstance(exc, ValueError) and str(exc) else
                       f"{type(exc).__name__}: {exc}".rstrip(": "))
        pos = end
    at, why = problem
    if not out["steps"]:
        what = f"damaged at byte {at} ({why})" if why else f"cut off at byte {at} of {len(raw)} ({CUT_OFF_WHY})"
        raise FlightLogError(f"{path}: not a readable tnr-air flight log (MCAP): {what}, before its first step")
    t = out["steps"][-1].get("t_s")
    t_text = f"t={t:.1f} s" if isinstance(t, (int, float)) else f"step {len(out['steps'])}"
    out["ended"] = (f"cut off at {t_text} ({CUT_OFF_WHY})" if why is None else
                    f"damaged at byte {at} of {len(raw)} ({why}): read up to {t_text}")
    return out


def _read_record(opcode: int, body: memoryview, topics: dict, out: dict) -> bool:
    """Take one top-level record into `out`; True at the end of the data. A chunk is taken whole or not at all."""
    from io import BytesIO

    from mcap.data_stream import ReadDataStream
    from mcap.opcode import Opcode
    from mcap.records import Channel, Chunk, Message
    from mcap.stream_reader import breakup_chunk

    if opcode in (Opcode.DATA_END, Opcode.FOOTER):
        return True
    stream = ReadDataStream(BytesIO(body))
    if opcode == Opcode.CHUNK:
        records = breakup_chunk(Chunk.read(stream), validate_crc=True)
    elif opcode == Opcode.CHANNEL:
        records = [Channel.read(stream)]
    elif opcode == Opcode.MESSAGE:
        records = [Message.read(stream, len(body))]
    elif opcode in {o.value for o in Opcode}:
        return False  # header, schemas, indexes: nothing a reader of the flight needs
    else:
        raise ValueError(f"unknown record opcode 0x{opcode:02x}")
    chunk_topics, steps, route, images = dict(topics), [], None, []
    for record in records:
        if isinstance(record, Channel):
            chunk_topics[record.id] = record.topic
        elif isinstance(record, Message):
            topic = chunk_topics.get(record.channel_id)
            if topic is None:
                raise ValueError(f"a message on channel {record.channel_id}, which no channel record announced")
            data = json.loads(record.data)
            if topic == STEP_TOPIC:
                if not isinstance(data, dict):
                    raise ValueError("a step that is not a JSON object")
                steps.append(data)
            elif topic == ROUTE_TOPIC:
                route = data
            elif topic == CAMERA_TOPIC:
                images.append((record.log_time / 1e9, base64.b64decode(data["data"], validate=True)))
    topics.update(chunk_topics)
    out["steps"] += steps
    out["images"] += images
    if route is not None:
        out["route"] = route
    return False
