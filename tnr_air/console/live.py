"""The loop's side of the console: a live flight's state, handed over without slowing the loop.

`publish(info)` (the repeat loop's on_step) and the teach callbacks only store references in a latest-value
slot (the server looks at it); everything costly (JSON, JPEG, reading taught images) happens on the server's
thread, and only as often as a browser asks for it.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Optional

import numpy as np

from tnr_air.console.access import Binding, make_binding, parse_bind
from tnr_air.console.requests import PilotRequests
from tnr_air.console.server import IMAGE_CAMERA, IMAGE_CAPTURED, IMAGE_TAUGHT, ConsoleServer
from tnr_air.console.slot import LatestSlot

MAX_PARTICLES_SHOWN = 400  # a cloud's shape needs no more; keeps each update small
TEACH_FRAME_MIN_S = 1 / 30  # teach: fetch a camera frame for the page at most this often (wall time)


def _num(value) -> Optional[float]:
    if value is None:
        return None
    try:
        f = float(value)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


class _Published:
    """One published moment: the loop's objects, untouched until the server turns them into JSON."""

    __slots__ = ("phase", "wall_s", "info", "particles", "teach", "frame", "frame_seq", "ended")

    def __init__(self, phase, wall_s, info=None, particles=None, teach=None, frame=None, frame_seq=0, ended=None):
        self.phase, self.wall_s, self.info, self.particles = phase, wall_s, info, particles
        self.teach, self.frame, self.frame_seq, self.ended = teach, frame, frame_seq, ended


class LiveConsole:
    """The pilot console for a live teach or repeat.

    >>> console = LiveConsole("8765"); print(console.start())
    >>> repeat(vehicle, cfg, route, on_step=console.publish, requests=console.requests)
    """

    def __init__(self, bind: str | int = "8765", token: Optional[str] = None):
        self.binding: Binding = make_binding(*parse_bind(bind), token)
        self.requests = PilotRequests()
        self._slot: LatestSlot[_Published] = LatestSlot()
        self._server = ConsoleServer(self.binding, self, self.requests)
        self._route_info: Optional[dict] = None
        self._route_path: Optional[Path] = None
        self._phase = "idle"
        self._frame = None  # the newest camera image and its sequence number
        self._frame_seq = 0
        self._captured = None  # teach: the last node's image
        self._captured_seq = 0
        self._frame_wanted = False
        self._last_teach_frame_wall = 0.0
        self._ended: Optional[str] = None

    # -- lifetime ----------------------------------------------------------------------------------------------
    def start(self) -> str:
        """Start serving; returns the URL (with the token when there is one)."""
        return self._server.start()

    @property
    def url(self) -> str:
        return self._server.url

    def address(self, path: str = "/", scheme: str = "http", with_token: bool = True) -> str:
        return self._server.address(path, scheme, with_token)

    def close(self, linger_s: float = 2.0) -> None:
        """Stop serving, after giving connected pages up to `linger_s` to receive the last state."""
        self._server.close(linger_s)

    def __enter__(self) -> "LiveConsole":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- what the flight tells the console (the flight's thread) ------------------------------------------------
    def show_route(self, route, phase: str = "repeat") -> None:
        """The route being repeated (a RouteMap; node positions are read now, images later by the server)."""
        poses = route.poses()
        self._route_info = {"distances_m": [float(d) for d in route.distances], "xy_m": poses[:, :2].tolist(),
                            "nodes": len(poses), "name": Path(route.path).name}
        self._route_path = Path(route.path)
        self.set_phase(phase)

    def set_phase(self, phase: str) -> None:
        """'teach', 'repeat' or 'idle'; the page starts over with the new phase's layout."""
        self._phase = phase
        self._ended = None
        self._slot.publish(_Published(phase, time.time()))

    def ended(self, reason: str) -> None:
        """The flight is over (shown on the page; the buttons then do nothing)."""
        self._ended = reason
        _, last = self._slot.latest()
        self._slot.publish(_Published(self._phase, time.time(), last.info if last else None,
                                      last.particles if last else None, last.teach if last else None,
                                      ended=reason))

    def publish(self, info) -> None:
        """The repeat loop's on_step(StepInfo): store and return (microseconds; no system call)."""
        if info.frame is not None:
            self._frame = info.frame
            self._frame_seq += 1
        particles = info.particles
        if particles is not None:
            particles = np.array(particles[::max(1, len(particles) // MAX_PARTICLES_SHOWN)], np.float32)
        self._slot.publish(_Published("repeat", time.time(), info, particles))

    def teach_callbacks(self, vehicle):
        """(on_status, on_node) for teach(); camera frames for the page come from vehicle.latest_frame(), only
        while a page is waiting for one."""

        def on_status(status) -> None:
            now = time.time()
            if self._frame_wanted and now - self._last_teach_frame_wall >= TEACH_FRAME_MIN_S:
                self._last_teach_frame_wall = now
                frame = vehicle.latest_frame()
                if frame is not None and frame.image is not self._frame:
                    self._frame = frame.image
                    self._frame_seq += 1
            teach = {"nodes": status.nodes, "distance_m": status.distance_m, "seconds": status.seconds,
                     "loop_hz": status.loop_hz, "battery_pct": status.battery_pct,
                     "last_spacing_m": status.last_spacing_m,
                     "altitude_m": getattr(status, "altitude_m", None),
                     "link_ok": getattr(status, "link_ok", None), "command": getattr(status, "command", None)}
            self._slot.publish(_Published("teach", now, teach=teach))

        def on_node(index: int, frame) -> None:
            self._captured = frame.image
            self._captured_seq += 1

        return on_status, on_node

    # -- what the server asks (the server's thread) -------------------------------------------------------------
    def version(self) -> int:
        return self._slot.version

    def set_frame_wanted(self, wanted: bool) -> None:
        self._frame_wanted = wanted

    def route_path(self) -> Optional[Path]:
        return self._route_path

    def hello(self) -> dict:
        return {"phase": self._phase, "live": True, "route": self._route_info,
                "token_required": self.binding.token is not None}

    def snapshot(self) -> tuple[int, Optional[dict], dict]:
        version, pub = self._slot.latest()
        images = {}
        if self._frame is not None:
            images[IMAGE_CAMERA] = (self._frame_seq, self._frame)
        if pub is None:
            return version, None, images
        state = {"phase": pub.phase, "wall_s": pub.wall_s, "ended": pub.ended or self._ended,
                 "frame_seq": self._frame_seq}
        if pub.info is not None:
            state.update(step_state(pub.info))
            state["particles_m"] = [round(float(p), 2) for p in pub.particles] if pub.particles is not None else []
            if self._route_path is not None and pub.info.node >= 0:
                images[IMAGE_TAUGHT] = (int(pub.info.node), None)  # None: the server reads it from the route
        if pub.teach is not None:
            state["teach"] = teach_state(pub.teach)
            state.update({"battery_pct": _num(pub.teach["battery_pct"]), "altitude_m": _num(pub.teach["altitude_m"]),
                          "link_ok": pub.teach["link_ok"], "command": command_state(pub.teach["command"]),
                          "distance_m": _num(pub.teach["distance_m"]), "mode": "teaching"})
            if self._captured is not None:
                images[IMAGE_CAPTURED] = (self._captured_seq, self._captured)
        return version, state, images


def command_state(cmd) -> Optional[dict]:
    if cmd is None:
        return None
    return {"forward_m_s": _num(cmd.forward_m_s), "right_m_s": _num(cmd.right_m_s),
            "climb_m_s": _num(-cmd.down_m_s) if _num(cmd.down_m_s) is not None else None,
            "yaw_rate_deg_s": _num(math.degrees(cmd.yaw_rate_rad_s)) if _num(cmd.yaw_rate_rad_s) is not None
            else None}


def step_state(info) -> dict:
    """A repeat step as the page shows it (JSON-safe)."""
    truth = info.true_pose
    return {"t_s": _num(info.t_s), "mode": info.mode, "distance_m": _num(info.distance_m),
            "confidence": _num(info.confidence), "node": int(info.node), "similarity": _num(info.similarity),
            "dx_px": _num(info.dx_px), "dy_px": _num(info.dy_px), "command": command_state(info.command),
            "action": info.action, "reasons": list(info.reasons), "clamped": bool(info.clamped),
            "battery_pct": _num(info.battery_pct), "altitude_m": _num(info.altitude_m),
            "link_ok": bool(info.link_ok),
            "true_xy_m": [_num(truth[0]), _num(truth[1])] if truth is not None else None,
            "reverse": bool(getattr(info, "reverse", False)), "confirmed": bool(getattr(info, "confirmed", False)),
            "lateral": lateral_state(getattr(info, "lateral", None)),
            # the view of the node that matched (0: the taught one) and what learning did with this frame
            "experience": int(getattr(info, "experience", 0)), "learned": getattr(info, "learned", None),
            "learned_experience": getattr(info, "learned_experience", None)}


def lateral_state(lat) -> Optional[dict]:
    """The lateral offset estimate as the page shows it (None when the loop has none)."""
    if lat is None:
        return None
    return {"offset_m": _num(lat.offset_m), "std_m": _num(lat.std_m), "usable": bool(lat.usable),
            "status": str(lat.status)}


def teach_state(teach: dict) -> dict:
    return {"nodes": int(teach["nodes"]), "distance_m": _num(teach["distance_m"]),
            "seconds": _num(teach["seconds"]), "loop_hz": _num(teach["loop_hz"]),
            "last_spacing_m": _num(teach["last_spacing_m"])}
