"""A real teach flight in a process of its own, for the fault tests (tests/test_faults.py): tnr-air's teach loop
and a real backend (djitellopy, pymavlink or MAVSDK) against a stand-in on 127.0.0.1.

Its pilot flies forward; with `--hang-after S` it then blocks for good, as a stuck input driver, extractor or
disk would: the process lives on, its loop does not. Without it the pilot flies on until the process is killed
or signalled (bounded by --max-seconds). It prints `flying T` when the loop has started and `hanging T` when the
pilot stops answering (T: time.monotonic(), the same clock in every process of the machine).

    python tests/fault_flight.py BACKEND CONNECT ROUTE [--hang-after S] [--state-port N --video-port N]
"""

from __future__ import annotations

import argparse
import os
import threading
import time

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from tnr_air.config import load_config, replace  # noqa: E402
from tnr_air.standins.scene import PanoramaScene  # noqa: E402
from tnr_air.teach import PilotCommand, teach  # noqa: E402
from tnr_air.values import VelocityCommand  # noqa: E402


class ForwardThenHang:
    def __init__(self, hang_after_s):
        self.hang_after_s = hang_after_s
        self.t0 = None

    def next_command(self, now_s):
        if self.t0 is None:
            self.t0 = time.monotonic()
            print(f"flying {self.t0:.3f}", flush=True)
        if self.hang_after_s is not None and time.monotonic() - self.t0 > self.hang_after_s:
            print(f"hanging {time.monotonic():.3f}", flush=True)
            threading.Event().wait()  # for ever
        return PilotCommand(VelocityCommand(forward_m_s=0.3))


def make_vehicle(args, cfg):
    if args.backend == "tello":
        from tnr_air.vehicles.tello import TelloVehicle

        host, port = args.connect.split(":")
        return TelloVehicle(replace(cfg.tello, host=host, command_port=int(port), local_command_port=0,
                                    state_port=args.state_port, video_ip="127.0.0.1", video_port=args.video_port,
                                    response_timeout_s=2.0, retry_count=1))
    mav = replace(cfg.mavlink, connect=args.connect, camera="sim", heartbeat_timeout_s=5.0, arm_timeout_s=10.0,
                  takeoff_height_m=1.2, takeoff_timeout_s=15.0)
    if args.backend == "mavlink":
        from tnr_air.vehicles.mavlink import MavlinkVehicle

        return MavlinkVehicle(mav, frame_source=PanoramaScene(320, 240))
    from tnr_air.vehicles.mavsdk_backend import MavsdkVehicle

    return MavsdkVehicle(mav, frame_source=PanoramaScene(320, 240))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("backend", choices=("tello", "mavlink", "mavsdk"))
    ap.add_argument("connect")
    ap.add_argument("route")
    ap.add_argument("--hang-after", type=float)
    ap.add_argument("--state-port", type=int, default=8890)
    ap.add_argument("--video-port", type=int, default=11111)
    ap.add_argument("--max-seconds", type=float, default=60.0)
    args = ap.parse_args()
    cfg = load_config()
    with make_vehicle(args, cfg) as vehicle:
        teach(vehicle, cfg, args.route, ForwardThenHang(args.hang_after), max_seconds=args.max_seconds)


if __name__ == "__main__":
    main()
