"""`tnr-air console LOG`: a flight log (MCAP) in the console page, with a time slider.

The page downloads the steps once (/replay/log) and moves through them locally; camera images come one at a
time from /replay/image/K. With the route file (--route), the taught image of the matched node is shown too.
Nothing is written: the log and the route are only read.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Optional

from tnr_air.flightlog import read_flight_log


def _num(value) -> Optional[float]:
    try:
        f = float(value)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def record_state(r: dict) -> dict:
    """A flight log step record in the shape the page shows live steps in."""
    down = _num(r.get("down_m_s"))
    yaw = _num(r.get("yaw_rate_rad_s"))
    truth = r.get("true_pose")
    return {"t_s": _num(r.get("t_s")), "mode": r.get("mode"), "distance_m": _num(r.get("distance_m")),
            "confidence": _num(r.get("confidence")), "node": r.get("node"), "similarity": _num(r.get("similarity")),
            "dx_px": _num(r.get("dx_px")), "dy_px": _num(r.get("dy_px")),
            "command": {"forward_m_s": _num(r.get("forward_m_s")), "right_m_s": _num(r.get("right_m_s")),
                        "climb_m_s": -down if down is not None else None,
                        "yaw_rate_deg_s": math.degrees(yaw) if yaw is not None else None},
            "action": r.get("action"), "reasons": r.get("reasons") or [], "clamped": bool(r.get("clamped")),
            "battery_pct": _num(r.get("battery_pct")), "altitude_m": _num(r.get("altitude_m")),
            "link_ok": r.get("link_ok", True),
            "true_xy_m": [_num(truth[0]), _num(truth[1])] if isinstance(truth, list) and len(truth) >= 2 else None,
            "reverse": bool(r.get("reverse")),
            "lateral": {"offset_m": _num(r.get("lateral_m")), "std_m": _num(r.get("lateral_std_m")),
                        "usable": bool(r.get("lateral_usable")), "status": r.get("lateral_status") or "-"}
            if "lateral_status" in r else None,
            "experience": int(r.get("experience") or 0), "learned": r.get("learned"),
            "learned_experience": r.get("learned_experience")}


class LogReplay:
    """A flight log as a console source (the server's `replay` and `source`)."""

    def __init__(self, log_path: Path, route_path: Optional[Path] = None):
        self.log_path = Path(log_path)
        data = read_flight_log(self.log_path)
        if not data["steps"]:
            raise ValueError(f"{self.log_path}: the flight log has no steps to replay")
        self._images = [jpeg for _t, jpeg in data["images"]]
        self._route_path = Path(route_path) if route_path is not None else None
        route = data["route"]
        if route is not None:
            route = {"distances_m": route.get("distances_m", []), "xy_m": route.get("xy_m", []),
                     "nodes": len(route.get("xy_m", [])), "name": self.log_path.name}
        self._route = route
        self.ended = data["ended"]  # why the log ends early (cut off by a crash, damaged), or None
        self.json_text = json.dumps({"name": self.log_path.name, "route": route, "ended": self.ended,
                                     "steps": [record_state(r) for r in data["steps"]],
                                     "image_times_s": [t for t, _ in data["images"]],
                                     "taught_images": self._route_path is not None}, separators=(",", ":"))
        self.steps = len(data["steps"])

    def image(self, index: int) -> bytes:
        if not 0 <= index < len(self._images):
            raise IndexError(f"image {index} of {len(self._images)}")
        return self._images[index]

    # ConsoleSource
    def hello(self) -> dict:
        return {"phase": "replay", "live": False, "route": self._route, "token_required": False}

    def snapshot(self):
        return 0, None, {}

    def route_path(self) -> Optional[Path]:
        return self._route_path

    def version(self) -> int:
        return 0

    def set_frame_wanted(self, wanted: bool) -> None:
        pass
