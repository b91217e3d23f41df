"""`tnr-air vehicle check|peer`: talk to a vehicle backend, and fly a short test of its responses.

`check` connects and reports every subsystem as its own step (tnr_air/vehicles/preflight.py); with `--fly` it
takes off to a safe height, yaws left and right at a small rate, climbs and descends a little, measures the
camera's latency, lands, and prints commanded against measured responses. Exit status 0 only when every step
passed, 1 when a step failed, 3 when the vehicle could not be reached; `--json FILE` writes the steps (name, ok,
commanded, measured, unit, note), the warnings and what was found.

`peer` runs a stand-in vehicle on 127.0.0.1 (a Tello, or a MAVLink autopilot as ArduPilot or PX4) so that
`check` and the backends can be tried without hardware.
"""

from __future__ import annotations

import json
import logging
import sys
import time
from pathlib import Path
from typing import Optional

from tnr_air.exit_codes import Exit
from tnr_air.vehicles.base import Vehicle, VehicleError

log = logging.getLogger(__name__)


def register(subparsers) -> None:
    from tnr_air.commands import positive_seconds

    parser = subparsers.add_parser("vehicle", help="check a vehicle backend, or run a stand-in vehicle",
                                   description="Connect to a vehicle, report it, and optionally fly a test.")
    sub = parser.add_subparsers(dest="vehicle_command", metavar="ACTION", required=True)

    p = sub.add_parser("check", help="connect, report, and with --fly test the responses in flight")
    p.add_argument("--vehicle", choices=VEHICLES, required=True,
                   help="rover: an ArduPilot Rover over MAVLink (also --vehicle mavlink with platform.kind: ground)")
    p.add_argument("--connect", default=None,
                   help="mavlink: a connection string (udpin:0.0.0.0:14550, tcp:127.0.0.1:5760, "
                        "/dev/ttyACM0,57600); mavsdk: a MAVSDK URL (udpin://0.0.0.0:14540, "
                        "serial:///dev/ttyACM0:57600); tello: HOST or HOST:COMMAND_PORT")
    p.add_argument("--config", type=Path, default=None, help="platform YAML (tello: / mavlink: sections)")
    p.add_argument("--camera", default=None, help="mavlink/mavsdk: '', 'sim', a device index, a file or a URL")
    p.add_argument("--fly", action="store_true", help="take off, yaw, climb, descend and land")
    p.add_argument("--height", type=float, default=1.5, help="takeoff height in m (default 1.5)")
    p.add_argument("--yaw-rate-deg-s", type=float, default=20.0, help="yaw test rate (default 20 deg/s)")
    p.add_argument("--climb-m-s", type=float, default=0.3, help="climb/descent test rate (default 0.3 m/s)")
    p.add_argument("--step-s", type=float, default=3.0, help="duration of each test step (default 3 s)")
    p.add_argument("--json", type=Path, default=None, help="write the steps to this JSON file")
    p.set_defaults(func=_check)

    p = sub.add_parser("peer", help="run a stand-in vehicle on 127.0.0.1 (Ctrl-C stops it)")
    p.add_argument("flavour", choices=("tello", "ardupilot", "px4", "rover"),
                   help="rover: ArduPilot Rover (a ground robot in GUIDED)")
    p.add_argument("--connect", default=None,
                   help="ardupilot/px4: the peer's own connection string (default udpout:127.0.0.1:14550, "
                        "as PX4 SITL sends; tcpin:127.0.0.1:5760 serves as ArduPilot SITL does); "
                        "tello: the command port to listen on (default 18889)")
    p.add_argument("--seconds", type=positive_seconds, default=600.0, help="stop after this long (default 600)")
    p.add_argument("--camera", choices=("panorama", "sim"), default="panorama",
                   help="tello: what its camera sees: a textured panorama (default) or the simulator's world")
    p.add_argument("--position-after-s", type=float, default=3.0,
                   help="ardupilot/px4: seconds until a position estimate (arming is refused before)")
    p.add_argument("--frame", choices=("ackermann", "skid"), default="ackermann",
                   help="rover: how it steers, as Rover SITL's models: ackermann (a car, Rover's default: turns "
                        "only while moving, within TURN_RADIUS 0.9 m) or skid (turns on the spot)")
    p.add_argument("--boot", action="store_true",
                   help="ardupilot/rover: boot as ArduCopter SITL started at the same moment as tnr-air, with its "
                        "measured timings: initialised after 0.5 s, 'EKF3 IMU0 origin set' at 19 s, the position "
                        "estimate (LOCAL_POSITION_NED; GUIDED refused armed before) at 40.6 s")
    p.set_defaults(func=_peer)


VEHICLES = ("sim", "tello", "mavlink", "mavsdk", "rover")


def open_vehicle(kind: str, cfg, connect: Optional[str] = None, camera: Optional[str] = None, scenario=None,
                 start="teach") -> Vehicle:
    """The backend `kind` for `cfg`; a ground robot (`rover`, or `platform.kind: ground` over MAVLink) is an
    ArduPilot Rover behind the differential-drive adapter (ground/adapter.py)."""
    from tnr_air.config import replace
    from tnr_air.vehicles import create_vehicle

    if kind == "rover" or (kind == "mavlink" and cfg.platform.kind == "ground"):
        from ground.adapter import mavlink_rover

        mav = cfg.mavlink
        # an empty camera is no camera, not "not given"
        mav = replace(mav, **({"connect": connect} if connect else {}), **({"camera": camera} if camera is not None
                                                                        else {}))
        return mavlink_rover(replace(cfg, mavlink=mav, platform=replace(cfg.platform, kind="ground")))
    return create_vehicle(kind, cfg, connect, camera, scenario=scenario, start=start)


def make_vehicle(kind: str, config_path: Optional[Path], connect: Optional[str],
                 camera: Optional[str]) -> tuple[Vehicle, object]:
    """The backend and the config it was made from."""
    from tnr_air.config import load_config

    cfg = load_config(config_path)
    return open_vehicle(kind, cfg, connect, camera), cfg


# a test flight stays gentle: limits on what the options may ask for
CHECK_LIMITS = {"--height": (0.5, 10.0), "--step-s": (0.3, 10.0), "--climb-m-s": (0.05, 1.0),
                "--yaw-rate-deg-s": (2.0, 90.0)}


def _check(args) -> int:
    for name, value in (("--height", args.height), ("--step-s", args.step_s), ("--climb-m-s", args.climb_m_s),
                        ("--yaw-rate-deg-s", args.yaw_rate_deg_s)):
        low, high = CHECK_LIMITS[name]
        if not low <= value <= high:
            print(f"tnr-air: error: {name} must be in [{low:g}, {high:g}], got {value:g}", file=sys.stderr)
            return Exit.USAGE
    from tnr_air.vehicles.preflight import Report, print_report, run_check

    try:
        vehicle, cfg = make_vehicle(args.vehicle, args.config, args.connect, args.camera)
    except VehicleError as exc:
        print(f"tnr-air: error: {exc}", file=sys.stderr)
        return Exit.USAGE
    report = Report(args.vehicle)
    run_check(vehicle, report, cfg, args.fly, height_m=args.height, yaw_rate_deg_s=args.yaw_rate_deg_s,
              climb_m_s=args.climb_m_s, step_s=args.step_s)
    print_report(report)
    if args.json is not None:
        args.json.write_text(json.dumps(report.to_json(), indent=2))
    if not report.connected:
        return Exit.VEHICLE
    return Exit.OK if report.ok else Exit.FAILED


# --- stand-in vehicles -------------------------------------------------------------------------------------

def _peer(args) -> int:
    if args.flavour == "tello":
        from tnr_air.standins.tello_peer import TelloPeer

        if args.connect and not args.connect.isdigit():
            print(f"tnr-air: error: --connect {args.connect!r}: a Tello peer takes a port number", file=sys.stderr)
            return 2
        port = int(args.connect) if args.connect else 18889
        frame_source = None
        if args.camera == "sim":
            from tnr_air.vehicles.sim import sim_frame_source

            frame_source = sim_frame_source()
        peer = TelloPeer(command_port=port, max_lifetime_s=args.seconds, frame_source=frame_source,
                         **({"video_width": 480, "video_height": 360, "video_fps": 15} if frame_source else {}))
        where = f"Tello SDK on 127.0.0.1:{port}; try: tnr-air vehicle check --vehicle tello " \
                f"--connect 127.0.0.1:{port} --fly"
    else:
        from tnr_air.standins.mavlink_peer import ARDUCOPTER_SITL_BOOT, MavlinkPeer

        if args.boot and args.flavour == "px4":
            print("tnr-air: error: --boot: the measured boot is ArduPilot's (ardupilot, rover)", file=sys.stderr)
            return 2
        if args.position_after_s < 0:
            print("tnr-air: error: --position-after-s must be 0 or more", file=sys.stderr)
            return 2
        url = args.connect or "udpout:127.0.0.1:14550"
        rover = args.flavour == "rover"
        timing = ARDUCOPTER_SITL_BOOT if args.boot else {"position_estimate_after_s": args.position_after_s}
        peer = MavlinkPeer("ardupilot" if rover else args.flavour, url, rover=rover, rover_frame=args.frame,
                           max_lifetime_s=args.seconds, **timing)
        mirror = {"udpout": "udpin", "tcpin": "tcp", "udpin": "udpout", "tcp": "tcpin"}
        scheme, _, rest = url.partition(":")
        name = f"rover ({args.frame})" if rover else args.flavour
        where = f"{name} on {url}; try: tnr-air vehicle check --vehicle {'rover' if rover else 'mavlink'} " \
                f"--connect {mirror.get(scheme, scheme)}:{rest} --fly"
    print(where, flush=True)
    with peer:
        try:
            end = time.monotonic() + args.seconds
            while time.monotonic() < end:
                time.sleep(0.2)
        except KeyboardInterrupt:
            pass
    return 0
