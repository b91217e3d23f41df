"""Camera sources for backends whose vehicle has no video link of its own (MAVLink).

- `OpenCvCamera`: a device index ("0"), a video file, or an RTSP/GStreamer URL, read by a daemon thread that
  keeps only the newest frame (RGB).
- `RenderedCamera`: renders the view from a pose the caller supplies (the pose the autopilot reports) with
  a `frame_source(pose) -> RGB` callable, e.g. the simulator's renderer.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Callable, Optional, Protocol

import numpy as np

from tnr_air.values import Frame
from tnr_air.vehicles.base import VehicleError

log = logging.getLogger(__name__)


class CameraSource(Protocol):
    def start(self) -> None: ...
    def latest(self) -> Optional[Frame]: ...
    def close(self) -> None: ...


class OpenCvCamera:
    def __init__(self, source: str, open_timeout_s: float = 5.0):
        self.source = source
        self.open_timeout_s = open_timeout_s
        self._cap = None
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self._lock = threading.Lock()
        self._frame: Optional[Frame] = None
        self.fps: Optional[float] = None

    def start(self) -> None:
        import cv2

        src: int | str = int(self.source) if self.source.isdigit() else self.source
        api = cv2.CAP_GSTREAMER if isinstance(src, str) and "!" in src else cv2.CAP_ANY
        cap = cv2.VideoCapture(src, api)
        if not cap.isOpened():
            raise VehicleError(f"camera {self.source!r}: OpenCV cannot open it (device index, file, RTSP or "
                               f"GStreamer pipeline with '!')")
        self._cap = cap
        fps = cap.get(cv2.CAP_PROP_FPS)
        self.fps = float(fps) if fps and fps > 0 else None
        self._thread = threading.Thread(target=self._loop, name="camera-opencv", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        import cv2

        seq = 0
        failures = 0
        while not self._stop.is_set() and failures < 50:  # 50 failed reads in a row: the source is gone
            ok, bgr = self._cap.read()
            if not ok:
                failures += 1
                time.sleep(0.02)
                continue
            failures = 0
            seq += 1
            with self._lock:
                self._frame = Frame(image=cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), stamp=time.monotonic(), seq=seq)
        if failures:
            log.error("camera %r: no frames any more", self.source)

    def latest(self) -> Optional[Frame]:
        with self._lock:
            return self._frame

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._cap is not None:
            self._cap.release()


class RenderedCamera:
    """Renders the view from `pose_fn()` (None while no pose is known) in a daemon thread, at most `max_fps`,
    so that a slow renderer never blocks the caller."""

    def __init__(self, frame_source: Callable[[object], np.ndarray], pose_fn: Callable[[], object],
                 max_fps: float = 15.0):
        self.frame_source = frame_source
        self.pose_fn = pose_fn
        self.fps = max_fps
        self._frame: Optional[Frame] = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._loop, name="camera-rendered", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        seq = 0
        period = 1.0 / self.fps
        while not self._stop.wait(period):
            pose = self.pose_fn()
            if pose is None:
                continue
            try:
                image = self.frame_source(pose)
            except Exception:  # a renderer bug must show, and must not kill the camera silently
                log.exception("camera: rendering failed")
                continue
            seq += 1
            with self._lock:
                self._frame = Frame(image=image, stamp=time.monotonic(), seq=seq)

    def latest(self) -> Optional[Frame]:
        with self._lock:
            return self._frame

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)


def start_camera(spec: str, frame_source=None, pose_fn=None):
    """The camera a MAVLink-family backend's `camera` setting names, started; None for "" (no camera).
    "sim" renders the simulator's world from `pose_fn()` (the pose the autopilot reports); anything else is
    an OpenCV source (device index, file, RTSP or GStreamer URL)."""
    if not spec:
        return None
    if spec == "sim" and frame_source is None:
        from tnr_air.vehicles.sim import sim_frame_source  # the simulator's world: only the sim backend knows it

        frame_source = sim_frame_source()
    cam = RenderedCamera(frame_source, pose_fn) if spec == "sim" else OpenCvCamera(spec)
    cam.start()
    return cam
