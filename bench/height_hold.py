"""How well each backend holds the height it was asked for on PX4, with and without the height hold.

The PX4 stand-in (tnr_air/standins/mavlink_peer.py) reproduces what PX4 SIH did under velocity-only OFFBOARD
setpoints: its height wanders with the horizontal speed (0.6 m lost in 10 s at 1 m/s forward, 0.9 m gained
backward). Per backend (pymavlink, MAVSDK) and `mavlink.hold_height` (true: the default; false: velocity-only
setpoints, as before): take off to 3.0 m, fly 10 s forward at 1 m/s, hover 3 s, fly 10 s backward at 1 m/s, and
report where the takeoff ended and the height change of each leg (the stand-in's true height).

    python bench/height_hold.py [--height 3.0] [--leg-s 10]
"""

from __future__ import annotations

import argparse
import logging
import socket
import time

import _common

from tnr_air.config import MavlinkConfig
from tnr_air.standins.flight import PeerUav
from tnr_air.standins.mavlink_peer import MavlinkPeer
from tnr_air.table import format_table
from tnr_air.values import VelocityCommand
from tnr_air.vehicles.mavlink import MavlinkVehicle


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def fly(vehicle, cmd: VelocityCommand, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        vehicle.send_velocity(cmd)
        time.sleep(0.05)


def flight(backend: str, hold: bool, height_m: float, leg_s: float) -> dict:
    port = free_port()
    peer = MavlinkPeer("px4", f"udpout:127.0.0.1:{port}", uav=PeerUav("px4", vertical_time_constant_s=0.9),
                       max_lifetime_s=120.0).start()
    connect = f"udpin://127.0.0.1:{port}" if backend == "mavsdk" else f"udpin:127.0.0.1:{port}"
    cfg = MavlinkConfig(connect=connect, heartbeat_timeout_s=5.0, takeoff_height_m=height_m, hold_height=hold)
    if backend == "mavsdk":
        from tnr_air.vehicles.mavsdk_backend import MavsdkVehicle as Backend
    else:
        Backend = MavlinkVehicle
    try:
        with Backend(cfg) as v:
            v.takeoff()
            fly(v, VelocityCommand.zero(), 2.0)
            heights = [peer.uav.altitude_m]
            for cmd, seconds in ((VelocityCommand(forward_m_s=1.0), leg_s), (VelocityCommand.zero(), 3.0),
                                 (VelocityCommand(forward_m_s=-1.0), leg_s)):
                fly(v, cmd, seconds)
                heights.append(peer.uav.altitude_m)
            reported = v.telemetry().altitude_m
    finally:
        peer.stop()
    return {"backend": backend, "hold": "yes" if hold else "no (velocity only)", "start": heights[0],
            "forward": heights[1] - heights[0], "hover": heights[2] - heights[1], "back": heights[3] - heights[2],
            "error": reported - heights[3]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--height", type=float, default=3.0)
    ap.add_argument("--leg-s", type=float, default=10.0)
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    rows = [flight(backend, hold, args.height, args.leg_s) for backend in ("mavlink", "mavsdk")
            for hold in (False, True)]
    print(f"PX4 stand-in, takeoff to {args.height:.1f} m, then {args.leg_s:.0f} s at 1 m/s forward, 3 s hover, "
          f"{args.leg_s:.0f} s at 1 m/s backward: height change of each leg (m, true height); "
          f"{_common.machine()}")
    print(format_table(rows, [("backend", "backend", None), ("hold", "height hold", None),
                              ("start", "height after takeoff", ".2f"), ("forward", "forward", "+.2f"),
                              ("hover", "hover 3 s", "+.2f"), ("back", "backward", "+.2f"),
                              ("error", "reported - true", "+.2f")]))


if __name__ == "__main__":
    main()
