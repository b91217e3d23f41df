"""Baselines for the closed-loop benchmark, flown in the same simulator as tnr-air.

- `replay`: the taught command stream played back by time from the moment the repeat starts (dead reckoning
  only: no camera). It cannot know where along the route it starts.
- `bearnav`: BearNav-like: the same replay, plus a yaw correction from the SIFT histogram-of-shifts against the
  taught node at the odometry distance (no localisation, no particle filter).
"""

from __future__ import annotations

from typing import Callable, Optional

import cv2
import numpy as np

from tnr_air.config import Config, replace
from tnr_air.control.controller import yaw_correction_rad_s
from tnr_air.control.safety import clamp_command
from tnr_air.features import create_extractor
from tnr_air.odometry import create_odometry
from tnr_air.route import RouteMap
from tnr_air.values import VelocityCommand
from tnr_air.vehicles.base import Vehicle
from tnr_air.vpr.hos import HistogramOfShifts


def _command_at(times: np.ndarray, velocity: np.ndarray, t: float) -> VelocityCommand:
    i = int(np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 1))
    return VelocityCommand(*map(float, velocity[i]))


def replay(vehicle: Vehicle, cfg: Config, route: RouteMap, *, correct_with_sift: bool = False,
           on_step: Optional[Callable[[float, VelocityCommand], None]] = None) -> dict:
    """Fly the taught commands again (optionally with BearNav-style yaw correction). Returns a summary."""
    log = route.commands()
    if len(log) == 0:
        raise ValueError(f"{route.path}: the route has no recorded commands to replay")
    times = log.time_s - log.time_s[0]
    clock = vehicle.clock
    extractor = hos = sift_cfg = None
    node_feats: dict[int, object] = {}
    if correct_with_sift:
        sift_cfg = replace(cfg, features=replace(cfg.features, extractor="sift"))
        extractor = create_extractor(sift_cfg.features)
        hos = HistogramOfShifts(sift_cfg.hos.for_extractor("sift"))
    odometry = create_odometry(cfg.odometry)
    distances = route.distances
    vehicle.takeoff()
    t0 = clock()
    last_seq = None
    correction = 0.0
    steps = 0
    while clock() - t0 <= times[-1]:
        now = clock() - t0
        cmd = _command_at(times, log.velocity, now)
        if correct_with_sift:
            odo = odometry.update(clock(), cmd, vehicle.telemetry())
            frame = vehicle.latest_frame()
            if frame is not None and frame.seq != last_seq:
                last_seq = frame.seq
                node = int(np.clip(np.searchsorted(distances, odo.distance_m), 0, len(distances) - 1))
                if node not in node_feats:  # the taught image (stored at the working size), described with SIFT
                    node_feats[node] = extractor.extract(route.image(node))
                ref = node_feats[node]
                w, h = ref.image_size
                live = cv2.resize(frame.image, (w, h), interpolation=cv2.INTER_AREA)
                r = hos.compare(extractor.extract(live), [ref])[0]
                dx_camera_px = r.dx * frame.image.shape[1] / w if r.has_shift else None
                correction = yaw_correction_rad_s(dx_camera_px, cfg.camera.focal_x, cfg.control.yaw_gain_per_s) \
                    if dx_camera_px is not None else 0.0
            cmd = VelocityCommand(cmd.forward_m_s, cmd.right_m_s, cmd.down_m_s, cmd.yaw_rate_rad_s + correction)
        cmd = clamp_command(cmd, cfg.safety)
        vehicle.send_velocity(cmd)
        steps += 1
        if on_step is not None:
            on_step(now, cmd)
    vehicle.hover()
    return {"steps": steps, "seconds": clock() - t0, "completed": True}

