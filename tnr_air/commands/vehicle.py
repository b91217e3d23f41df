"""`tnr-air vehicle check|peer`: talk to a vehicle backend, and fly a short test of its responses.

`check` connects and reports what it finds (autopilot, firmware, battery, position estimate, camera
resolution and frame rate); with `--fly` it takes off to a safe height, yaws left and right at a small rate,
climbs and descends a little, lands, and prints commanded against measured responses. Exit status 0 only when
every step passed; `--json FILE` writes the steps (name, ok, commanded, measured, unit, note).

`peer` runs a stand-in vehicle on 127.0.0.1 (a Tello, or a MAVLink autopilot as ArduPilot or PX4) so that
`check` and the backends can be tried without hardware.
"""

from __future__ import annotations

import json
import logging
import math
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Optional

from tnr_air.values import VelocityCommand
from tnr_air.vehicles.base import Vehicle, VehicleError

log = logging.getLogger(__name__)

CONTROL_PERIOD_S = 0.05


def register(subparsers) -> None:
    parser = subparsers.add_parser("vehicle", help="check a vehicle backend, or run a stand-in vehicle",
                                   description="Connect to a vehicle, report it, and optionally fly a test.")
    sub = parser.add_subparsers(dest="vehicle_command", metavar="ACTION", required=True)

    p = sub.add_parser("check", help="connect, report, and with --fly test the responses in flight")
    p.add_argument("--vehicle", choices=("tello", "mavlink", "mavsdk", "sim"), required=True)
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
    p.add_argument("flavour", choices=("tello", "ardupilot", "px4"))
    p.add_argument("--connect", default=None,
                   help="ardupilot/px4: the peer's own connection string (default udpout:127.0.0.1:14550, "
                        "as PX4 SITL sends; tcpin:127.0.0.1:5760 serves as ArduPilot SITL does); "
                        "tello: the command port to listen on (default 18889)")
    p.add_argument("--seconds", type=float, default=600.0, help="stop after this long (default 600)")
    p.add_argument("--camera", choices=("panorama", "sim"), default="panorama",
                   help="tello: what its camera sees: a textured panorama (default) or the simulator's world")
    p.add_argument("--position-after-s", type=float, default=3.0,
                   help="ardupilot/px4: seconds until a position estimate (arming is refused before)")
    p.set_defaults(func=_peer)


# --- results -----------------------------------------------------------------------------------------------

@dataclass
class Step:
    name: str
    ok: bool
    commanded: Optional[float] = None
    measured: Optional[float] = None
    unit: str = ""
    note: str = ""

    def __post_init__(self) -> None:  # numpy scalars from a backend's telemetry would not go into JSON
        self.ok = bool(self.ok)
        self.commanded = None if self.commanded is None else float(self.commanded)
        self.measured = None if self.measured is None else float(self.measured)


@dataclass
class Report:
    vehicle: str
    info: dict = field(default_factory=dict)
    steps: list[Step] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return bool(self.steps) and all(s.ok for s in self.steps)

    def to_json(self) -> dict:
        return {"vehicle": self.vehicle, "ok": self.ok, "info": self.info, "steps": [asdict(s) for s in self.steps]}


def _fmt(v: Optional[float]) -> str:
    return "-" if v is None else f"{v:.2f}"


def print_report(report: Report, out=sys.stdout) -> None:
    print(f"vehicle: {report.vehicle}", file=out)
    for k, v in report.info.items():
        print(f"  {k}: {v}", file=out)
    rows = [(s.name, _fmt(s.commanded), _fmt(s.measured), s.unit, "ok" if s.ok else "FAIL", s.note)
            for s in report.steps]
    head = ("step", "commanded", "measured", "unit", "result", "note")
    widths = [max(len(str(r[i])) for r in rows + [head]) for i in range(len(head))]
    line = "  ".join(h.ljust(w) for h, w in zip(head, widths))
    print(line, file=out)
    print("-" * len(line), file=out)
    for r in rows:
        print("  ".join(str(c).ljust(w) for c, w in zip(r, widths)), file=out)
    print(f"result: {'all steps passed' if report.ok else 'FAILED'}", file=out)


# --- making the vehicle ------------------------------------------------------------------------------------

def make_vehicle(kind: str, config_path: Optional[Path], connect: Optional[str],
                 camera: Optional[str]) -> Vehicle:
    from tnr_air.config import load_config
    from tnr_air.vehicles import create_vehicle

    return create_vehicle(kind, load_config(config_path), connect, camera)


def describe(vehicle: Vehicle) -> dict:
    """What was found: autopilot, firmware, battery, position estimate."""
    t = vehicle.telemetry()
    info: dict = {"backend": vehicle.name, "battery_pct": t.battery_pct, "mode": t.mode or None,
                  "altitude_m": t.altitude_m}
    if hasattr(vehicle, "info"):
        mav = vehicle.info()
        info.update(autopilot=mav["autopilot"], firmware=mav["firmware"] or None,
                    position_estimate=mav["position_estimate"])
    elif hasattr(vehicle, "query"):
        for key, command in (("sdk", "sdk?"), ("serial", "sn?")):
            try:
                info[key] = vehicle.query(command)
            except VehicleError as exc:
                info[key] = f"unknown ({exc})"
        info["position_estimate"] = False  # a Tello reports height and velocity, not position
    else:
        info["position_estimate"] = t.position_ned_m is not None
    return info


def measure_camera(vehicle: Vehicle, seconds: float = 1.0) -> dict:
    configured = getattr(getattr(vehicle, "cfg", None), "camera", None)
    if configured == "" or getattr(getattr(vehicle, "cfg", None), "video", None) is False:
        return {"camera": "none configured"}
    seqs, first, last = set(), None, None
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        f = vehicle.latest_frame()
        if f is not None:
            if f.seq not in seqs:
                seqs.add(f.seq)
                first = first or f
                last = f
        time.sleep(0.005)
    if last is None:
        return {"camera": f"no frames in {seconds:.0f} s"}
    h, w = last.image.shape[:2]
    fps = (len(seqs) - 1) / (last.stamp - first.stamp) if len(seqs) > 1 and last.stamp > first.stamp else None
    return {"camera": f"{w}x{h}", "camera_fps": round(fps, 1) if fps else None}


# --- the flight test ---------------------------------------------------------------------------------------

def _hold(vehicle: Vehicle, cmd: VelocityCommand, seconds: float, sample: Callable[[], Optional[float]],
          clock: Callable[[], float]) -> list[tuple[float, float]]:
    """Send `cmd` at the control rate for `seconds` (wall time); sample (time, value) each period."""
    samples = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        vehicle.send_velocity(cmd)
        value = sample()
        if value is not None:
            samples.append((clock(), value))
        time.sleep(CONTROL_PERIOD_S)
    return samples


def rate_of(samples: list[tuple[float, float]], unwrap: bool = False) -> Optional[float]:
    """Least-squares slope over the second half (after the response has settled)."""
    pts = samples[len(samples) // 2:]
    if unwrap and pts:
        out, prev, acc = [], pts[0][1], 0.0
        for t, v in pts:
            acc += math.remainder(v - prev, 2 * math.pi)
            prev = v
            out.append((t, pts[0][1] + acc))
        pts = out
    if len(pts) < 3 or pts[-1][0] - pts[0][0] <= 0:
        return None
    n = len(pts)
    mt = sum(t for t, _ in pts) / n
    mv = sum(v for _, v in pts) / n
    den = sum((t - mt) ** 2 for t, _ in pts)
    return sum((t - mt) * (v - mv) for t, v in pts) / den if den > 0 else None


def _rate_ok(commanded: float, measured: Optional[float]) -> bool:
    return measured is not None and measured * commanded > 0 and 0.5 <= measured / commanded <= 1.5


def fly_test(vehicle: Vehicle, report: Report, height_m: float, yaw_rate_deg_s: float, climb_m_s: float,
             step_s: float) -> None:
    def clock() -> float:
        return vehicle.telemetry().stamp or time.monotonic()

    vehicle.takeoff(height_m)
    alt = vehicle.telemetry().altitude_m
    report.steps.append(Step("takeoff", alt is not None and abs(alt - height_m) <= 0.25 * height_m + 0.2,
                             height_m, alt, "m"))
    if not report.steps[-1].ok:
        return
    settle_s = min(0.5, step_s / 2)
    _hold(vehicle, VelocityCommand.zero(), settle_s, lambda: None, clock)
    yaw = lambda: vehicle.telemetry().yaw_rad  # noqa: E731
    altitude = lambda: vehicle.telemetry().altitude_m  # noqa: E731
    for name, sign in (("yaw left", -1.0), ("yaw right", 1.0)):
        cmd_rad_s = sign * math.radians(yaw_rate_deg_s)
        samples = _hold(vehicle, VelocityCommand(yaw_rate_rad_s=cmd_rad_s), step_s, yaw, clock)
        measured = rate_of(samples, unwrap=True)
        report.steps.append(Step(name, _rate_ok(cmd_rad_s, measured), math.degrees(cmd_rad_s),
                                 None if measured is None else math.degrees(measured), "deg/s",
                                 "" if measured is not None else "no yaw telemetry"))
        _hold(vehicle, VelocityCommand.zero(), settle_s, lambda: None, clock)
    for name, up in (("climb", climb_m_s), ("descend", -climb_m_s)):
        samples = _hold(vehicle, VelocityCommand(down_m_s=-up), step_s, altitude, clock)
        measured = rate_of(samples)
        report.steps.append(Step(name, _rate_ok(up, measured), up, measured, "m/s (up)",
                                 "" if measured is not None else "no altitude telemetry"))
        _hold(vehicle, VelocityCommand.zero(), settle_s, lambda: None, clock)
    vehicle.land()
    t = vehicle.telemetry()
    report.steps.append(Step("land", not t.flying, 0.0, t.altitude_m, "m"))


def run_check(vehicle: Vehicle, report: Report, fly: bool, **fly_args) -> None:
    try:
        vehicle.connect()
    except VehicleError as exc:
        report.steps.append(Step("connect", False, note=str(exc)))
        return
    try:
        report.steps.append(Step("connect", True))
        report.info.update(describe(vehicle))
        report.info.update(measure_camera(vehicle))
        if fly:
            fly_test(vehicle, report, **fly_args)
    except VehicleError as exc:
        report.steps.append(Step("flight", False, note=str(exc)))
        log.error("vehicle check: %s", exc)
    finally:
        vehicle.__exit__(None, None, None)  # hover, land when flying, close


# a test flight stays gentle: limits on what the options may ask for
CHECK_LIMITS = {"--height": (0.5, 10.0), "--step-s": (0.3, 10.0), "--climb-m-s": (0.05, 1.0),
                "--yaw-rate-deg-s": (2.0, 90.0)}


def _check(args) -> int:
    for name, value in (("--height", args.height), ("--step-s", args.step_s), ("--climb-m-s", args.climb_m_s),
                        ("--yaw-rate-deg-s", args.yaw_rate_deg_s)):
        low, high = CHECK_LIMITS[name]
        if not low <= value <= high:
            print(f"tnr-air: error: {name} must be in [{low:g}, {high:g}], got {value:g}", file=sys.stderr)
            return 2
    try:
        vehicle = make_vehicle(args.vehicle, args.config, args.connect, args.camera)
    except VehicleError as exc:
        print(f"tnr-air: error: {exc}", file=sys.stderr)
        return 2
    report = Report(args.vehicle)
    run_check(vehicle, report, args.fly, height_m=args.height, yaw_rate_deg_s=args.yaw_rate_deg_s,
              climb_m_s=args.climb_m_s, step_s=args.step_s)
    print_report(report)
    if args.json is not None:
        args.json.write_text(json.dumps(report.to_json(), indent=2))
    return 0 if report.ok else 1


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
        from tnr_air.standins.mavlink_peer import MavlinkPeer

        url = args.connect or "udpout:127.0.0.1:14550"
        peer = MavlinkPeer(args.flavour, url, position_estimate_after_s=args.position_after_s,
                           max_lifetime_s=args.seconds)
        mirror = {"udpout": "udpin", "tcpin": "tcp", "udpin": "udpout", "tcp": "tcpin"}
        scheme, _, rest = url.partition(":")
        where = f"{args.flavour} on {url}; try: tnr-air vehicle check --vehicle mavlink " \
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
