"""The preflight check behind `tnr-air vehicle check`: every subsystem its own step, and the test flight.

On the ground each subsystem is a step of its own, so that one that fails (a Tello without video, an autopilot
still booting) fails only its step and the overall result, and everything else is still reported:
- Tello: link, SDK version, battery, state telemetry and its rate, camera (decodable frames, frame rate);
- MAVLink/MAVSDK: link (heartbeat), telemetry streams and their rates, position estimate, battery, mode, the
  autopilot's own failsafe for a lost companion (with a warning where it is a straight return home), camera.
With `fly`: take off, yaw left and right, climb, descend, land; each response is measured by fitting a
first-order step response to the telemetry over the whole step (so a slow platform is not read as a weak one),
and the camera's latency is measured from the picture's motion against the telemetry's yaw
(tnr_air/vehicles/latency.py).
"""

from __future__ import annotations

import contextlib
import logging
import math
import sys
import time
from dataclasses import asdict, dataclass, field
from typing import Callable, Optional

import numpy as np

from tnr_air.values import VelocityCommand
from tnr_air.vehicles.base import Vehicle, VehicleError, wait_until
from tnr_air.vehicles.latency import WORK_WIDTH, measure_latency, shrink

log = logging.getLogger(__name__)

CONTROL_PERIOD_S = 0.05
STREAM_WAIT_S = 15.0  # an autopilot that just booted may take this long to stream what it was asked for
NOT_STREAMS = ("COMMAND_ACK", "STATUSTEXT", "PARAM_VALUE", "AUTOPILOT_VERSION", "HOME_POSITION")
CAMERA_SAMPLE_S = 2.0
MIN_CAMERA_FPS = 5.0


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
    warnings: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return bool(self.steps) and all(s.ok for s in self.steps)

    @property
    def connected(self) -> bool:
        return bool(self.steps) and self.steps[0].name == "link" and self.steps[0].ok

    def to_json(self) -> dict:
        return {"vehicle": self.vehicle, "ok": self.ok, "info": self.info, "warnings": self.warnings,
                "steps": [asdict(s) for s in self.steps]}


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
    for w in report.warnings:
        print(f"WARNING: {w}", file=out)
    print(f"result: {'all steps passed' if report.ok else 'FAILED'}", file=out)


# --- on the ground -------------------------------------------------------------------------------------------

def _battery_step(vehicle: Vehicle, low_pct: float) -> Step:
    pct = vehicle.telemetry().battery_pct
    return Step("battery", pct is not None and pct > low_pct, None, pct, "%",
                "no battery report" if pct is None else f"takes off above {low_pct:.0f}%")


def tello_steps(vehicle, cfg) -> list[Step]:
    steps = []
    try:
        sdk = vehicle.query("sdk?")
        steps.append(Step("sdk", True, note=f"SDK {sdk}"))
    except VehicleError as exc:
        steps.append(Step("sdk", False, note=str(exc)))
    steps.append(_battery_step(vehicle, cfg.tello.low_battery_pct))
    time.sleep(1.0)  # a second of state packets to measure their rate
    rate = vehicle.state_rate_hz()
    steps.append(Step("state telemetry", rate >= 5.0, 10.0, rate, "Hz", "state packets (the Tello sends 10 Hz)"))
    return steps


def autopilot_steps(vehicle, cfg, fly: bool) -> tuple[list[Step], list[str]]:
    from tnr_air.vehicles.autopilot import FAILSAFE_PARAMS

    steps, warnings = [], []
    wanted = cfg.mavlink.telemetry_hz
    # what the backend asks for (MAVSDK takes the battery at PX4's own, slower rate)
    required = ("ATTITUDE", "SYS_STATUS") if vehicle.name == "mavlink" else ("ATTITUDE",)
    t0 = time.monotonic()
    while True:  # two seconds of streams at a time, until they all flow (an autopilot that just booted may not)
        time.sleep(2.0)
        rates = vehicle.message_rates(2.0)
        arrived = all(rates.get(n, 0.0) > 0 for n in required)
        if arrived or time.monotonic() - t0 > STREAM_WAIT_S:
            break
    attitude = rates.get("ATTITUDE", 0.0)
    streams = {n: r for n, r in sorted(rates.items()) if r > 0 and n not in NOT_STREAMS}
    note = ", ".join(f"{n} {r:.1f} Hz" for n, r in streams.items()) or "nothing but heartbeats"
    steps.append(Step("streams", arrived and attitude >= 0.5 * wanted, wanted, attitude, "Hz",
                      f"{note} (measured over 2 s, {time.monotonic() - t0:.0f} s after connecting)"))
    steps.append(_position_step(vehicle, cfg, fly))
    steps.append(_battery_step(vehicle, cfg.safety.low_battery_pct))
    mode = vehicle.telemetry().mode
    steps.append(Step("mode", bool(mode), note=f"{mode or 'unknown'} (tnr-air commands in {vehicle.command_mode})"))
    params = vehicle.read_params(FAILSAFE_PARAMS[vehicle.flavour])
    known = {k: v for k, v in params.items() if v is not None}
    text, warn = describe_failsafe(vehicle.flavour, known)
    warnings += warn
    steps.append(Step("failsafe", bool(known), note=text))
    return steps, warnings


def _position_step(vehicle, cfg, fly: bool) -> Step:
    """With a flight ahead, an autopilot that booted with tnr-air is waited for as the flight would wait
    (`wait_ready`, up to mavlink.boot_timeout_s): an estimate that comes late but within it passes."""
    t0 = time.monotonic()
    if not fly:
        ok = vehicle.position_estimate_ok()
        return Step("position estimate", ok, note="" if ok else
                    f"none yet (an autopilot still booting: --fly waits up to {cfg.mavlink.boot_timeout_s:.0f} s, "
                    f"mavlink.boot_timeout_s)")
    try:
        vehicle.wait_ready()
    except VehicleError as exc:
        return Step("position estimate", False, note=str(exc))
    waited = time.monotonic() - t0
    return Step("position estimate", True, note=f"after {waited:.1f} s" if waited >= 0.5 else "")


PX4_OBL_ACTIONS = {0: "Position mode", 1: "Altitude mode", 2: "Manual", 3: "Return", 4: "Land", 5: "Hold",
                   6: "Terminate", 7: "Disarm"}
ARDUPILOT_GCS_ACTIONS = {0: "disabled", 1: "RTL", 2: "continue the mission", 3: "SmartRTL or RTL",
                         4: "SmartRTL or land", 5: "land", 6: "DO_LAND_START or RTL", 7: "brake or land"}


def describe_failsafe(flavour: str, params: dict) -> tuple[str, list[str]]:
    """What the autopilot does when tnr-air stops commanding or dies, in words, and warnings about it."""
    warnings = []
    if not params:
        return "failsafe parameters unreadable", ["the autopilot did not answer the failsafe parameter requests"]
    if flavour == "px4":
        loss_t = params.get("COM_OF_LOSS_T")
        action = PX4_OBL_ACTIONS.get(int(params["COM_OBL_RC_ACT"]), "?") if "COM_OBL_RC_ACT" in params else "?"
        if action == "Return":
            warnings.append("PX4 returns home in a straight line when tnr-air stops (COM_OBL_RC_ACT 3): over a "
                            "route with obstacles prefer Land (4) or Hold (5)")
        return f"offboard lost after {loss_t:.1f} s (COM_OF_LOSS_T), then {action} (COM_OBL_RC_ACT)", warnings
    guid = params.get("GUID_TIMEOUT")
    gcs = ARDUPILOT_GCS_ACTIONS.get(int(params.get("FS_GCS_ENABLE", 0)), "?")
    text = (f"GUIDED stops and holds {guid:.1f} s after the last setpoint (GUID_TIMEOUT)" if guid is not None else
            "GUID_TIMEOUT unknown") + f"; GCS failsafe: {gcs} (FS_GCS_ENABLE)"
    if gcs == "disabled":
        warnings.append("ArduPilot holds in GUIDED when tnr-air dies (FS_GCS_ENABLE 0): keep the transmitter at "
                        "hand, or set FS_GCS_ENABLE with tnr-air's system id as the GCS (SYSID_MYGCS)")
    elif gcs in ("RTL", "DO_LAND_START or RTL"):
        warnings.append(f"ArduPilot's GCS failsafe is {gcs}: a straight return home over a route that may have "
                        f"obstacles; prefer SmartRTL (3, 4) or land (5)")
    return text, warnings


def _camera_configured(vehicle: Vehicle) -> bool:
    cfg = getattr(vehicle, "cfg", None)
    return not (getattr(cfg, "camera", None) == "" or getattr(cfg, "video", None) is False)


def camera_step(vehicle: Vehicle) -> Step:
    """Decodable frames and their rate, sampled for CAMERA_SAMPLE_S."""
    if not _camera_configured(vehicle):
        return Step("camera", True, note="none configured")
    video_error = getattr(vehicle, "video_error", "")
    if video_error:
        return Step("camera", False, note=video_error)
    seqs, first, last, blank = set(), None, None, 0
    end = time.monotonic() + CAMERA_SAMPLE_S
    while time.monotonic() < end:
        f = vehicle.latest_frame()
        if f is not None and f.seq not in seqs:
            seqs.add(f.seq)
            blank += int(not f.image.any())
            first = first or f
            last = f
        time.sleep(0.005)
    if last is None:
        return Step("camera", False, note=f"no frames in {CAMERA_SAMPLE_S:.0f} s")
    h, w = last.image.shape[:2]
    fps = (len(seqs) - 1) / (last.stamp - first.stamp) if len(seqs) > 1 and last.stamp > first.stamp else 0.0
    note = f"{w}x{h}, {len(seqs)} decoded frames in {CAMERA_SAMPLE_S:.0f} s" + (f", {blank} blank" if blank else "")
    return Step("camera", fps >= MIN_CAMERA_FPS and blank < len(seqs), None, fps, "fps", note)


# --- the test flight -----------------------------------------------------------------------------------------

def fit_first_order(samples: list[tuple[float, float]], t0: float, max_tau_s: float = 3.0
                    ) -> Optional[tuple[float, float, float, float]]:
    """Fit the response of a first-order lag with a dead time to a step in the commanded rate at t0,

        x(t) = a + v0 t + (r - v0) (t' - tau (1 - exp(-t'/tau))),   t' = max(0, t - t0 - d),

    with v0 the rate the vehicle still had at t0 (it may not have come to rest after the step before) and d the
    time before the step takes effect (the link, the autopilot's setpoint handling, a stall in either): the
    steady-state rate r, the time constant tau, the dead time d and the RMS residual. Without d, half a second
    of latency reads as a long time constant and a steady rate far beyond any sample. d is at most half the
    samples' span (the other half shows the response). None with too few samples."""
    pts = [(t - t0, v) for t, v in samples if t >= t0]
    if len(pts) < 5 or pts[-1][0] - pts[0][0] <= 0.5:
        return None
    t = np.array([p[0] for p in pts])
    x = np.array([p[1] for p in pts])
    taus = np.arange(0.0, max_tau_s + 1e-9, 0.02)
    best = None
    for dead in np.arange(0.0, (t[-1] - t[0]) / 2 + 1e-9, 0.02):
        late = np.maximum(t - dead, 0.0)
        # every time constant at once: (taus, samples) ramps, a least-squares fit per row
        with np.errstate(divide="ignore", invalid="ignore"):
            ramp = np.where(taus[:, None] > 0, late - taus[:, None] * (1.0 - np.exp(-late / taus[:, None])), late)
        a = np.stack([ramp, t - ramp, np.ones_like(ramp)], axis=2)
        coef = np.linalg.pinv(a) @ x
        rms = np.sqrt(np.mean((np.einsum("kij,kj->ki", a, coef) - x) ** 2, axis=1))
        k = int(np.argmin(rms))
        if best is None or rms[k] < best[3] - 1e-12:
            best = (float(coef[k, 0]), float(taus[k]), float(dead), float(rms[k]))
    return best


def _unwrap(samples: list[tuple[float, float]]) -> list[tuple[float, float]]:
    out, acc = [], 0.0
    for i, (t, v) in enumerate(samples):
        if i:
            acc += math.remainder(v - samples[i - 1][1], 2 * math.pi)
        out.append((t, samples[0][1] + acc))
    return out


class FlightRecorder:
    """Sends a command at the control rate for a while, sampling telemetry and (small) camera frames."""

    def __init__(self, vehicle: Vehicle):
        self.vehicle = vehicle
        self.frames: list[tuple[float, np.ndarray]] = []
        self.yaws: list[tuple[float, float]] = []
        self._last_seq = None

    def hold(self, cmd: VelocityCommand, seconds: float,
             sample: Callable[[], Optional[float]] = lambda: None) -> tuple[float, list[tuple[float, float]]]:
        """(when the command began, (stamp, value) samples)."""
        values = []
        start = time.monotonic()
        while time.monotonic() - start < seconds:
            self.vehicle.send_velocity(cmd)
            t = self.vehicle.telemetry()
            stamp = t.stamp or time.monotonic()
            value = sample()
            if value is not None:
                values.append((stamp, value))
            if t.yaw_rad is not None and (not self.yaws or stamp > self.yaws[-1][0]):
                self.yaws.append((stamp, t.yaw_rad))
            f = self.vehicle.latest_frame()
            if f is not None and f.seq != self._last_seq:
                self._last_seq = f.seq
                self.frames.append((f.stamp, shrink(f.image)))
            time.sleep(CONTROL_PERIOD_S)
        return start, values


def measured_step(rec: "FlightRecorder", name: str, cmd: VelocityCommand, commanded: float, sample, step_s: float,
                  unit_scale: float, unit: str, unwrap: bool = False, settle_s: float = 0.0) -> Step:
    """Hold `cmd` for `step_s` and fit the response; a step that reads wrong is flown once more (a stall in the
    telemetry, a gust), and the second reading counts, with the first one in the note."""
    def once() -> Step:
        start, samples = rec.hold(cmd, step_s, sample)
        fit = fit_first_order(_unwrap(samples) if unwrap else samples, start)
        return _response_step(name, commanded, fit, step_s, unit_scale, unit)

    first = once()
    if first.ok:
        return first
    rec.hold(VelocityCommand.zero(), settle_s)
    second = once()
    read = f"{first.measured:.2f}" if first.measured is not None else "nothing"
    second.note = f"{second.note}; measured twice, the first try read {read}"
    return second


def _response_step(name: str, commanded: float, fit, step_s: float, unit_scale: float, unit: str) -> Step:
    if fit is None:
        return Step(name, False, commanded * unit_scale, None, unit, "no telemetry to measure it")
    rate, tau, dead, rms = fit
    ok = rate * commanded > 0 and 0.5 <= rate / commanded <= 1.5
    return Step(name, ok, commanded * unit_scale, rate * unit_scale, unit,
                f"steady rate of a first-order fit over {step_s:.1f} s: time constant {tau:.2f} s, "
                f"dead time {dead:.2f} s, residual {rms * unit_scale:.3f}")


def steering_step(vehicle: Vehicle) -> Step:
    """How a ground robot steers (ground/adapter.py): skid-steer, or a car and its turning radius."""
    problem = getattr(vehicle, "steering_problem", "")
    return Step("steering", not problem, None, getattr(vehicle, "min_turn_radius_m", None), "m",
                problem or getattr(vehicle, "steering_note", "skid"))


def drive_test(vehicle: Vehicle, report: Report, cfg, yaw_rate_deg_s: float, step_s: float, speed_m_s: float = 0.5
               ) -> None:
    """A ground robot's test: take command (a Rover's GUIDED), drive forward, turn both ways, stop. No takeoff,
    no altitude. A skid-steer robot turns on the spot; a car only while it moves, at most |v| / R: it turns
    while driving forward at `speed_m_s`, asked for the test's rate or, where the radius allows less, for that."""
    vehicle.takeoff()
    report.steps.append(Step("take command", True, note=f"mode {vehicle.telemetry().mode or '-'}"))
    speed_m_s = min(speed_m_s, getattr(vehicle, "max_speed_m_s", speed_m_s))  # what the adapter lets it drive
    rec = FlightRecorder(vehicle)
    heading = vehicle.telemetry().yaw_rad or 0.0
    start_xy = vehicle.telemetry().position_ned_m

    def along() -> Optional[float]:  # metres along the heading at the start
        p = vehicle.telemetry().position_ned_m
        if p is None or start_xy is None:
            return None
        return (p[0] - start_xy[0]) * math.cos(heading) + (p[1] - start_xy[1]) * math.sin(heading)

    report.steps.append(measured_step(rec, "drive forward", VelocityCommand(forward_m_s=speed_m_s), speed_m_s,
                                      along, step_s, 1.0, "m/s"))
    yaw = lambda: vehicle.telemetry().yaw_rad  # noqa: E731
    radius = getattr(vehicle, "min_turn_radius_m", None)
    forward = speed_m_s if radius else 0.0
    asked = math.radians(yaw_rate_deg_s)
    turn = min(asked, forward / radius) if radius else asked
    how = "on the spot"
    if radius:
        how = (f"while driving {forward:.2f} m/s: a car turns at most |v|/R = {math.degrees(forward / radius):.1f} "
               f"deg/s (turning radius {radius:.2f} m)")
        if turn < asked:
            how += f"; the {yaw_rate_deg_s:.0f} deg/s asked for is more"
    for name, sign in (("turn left", -1.0), ("turn right", 1.0)):
        step = measured_step(rec, name, VelocityCommand(forward_m_s=forward, yaw_rate_rad_s=sign * turn),
                             sign * turn, yaw, step_s, 180 / math.pi, "deg/s", unwrap=True)
        step.note = f"{how}; {step.note}"
        report.steps.append(step)

    def speed() -> Optional[float]:
        v = vehicle.telemetry().velocity_ned_m_s
        return math.hypot(v[0], v[1]) if v is not None else None

    _, samples = rec.hold(VelocityCommand.zero(), step_s, speed)
    settled = [v for _, v in samples[len(samples) // 2:]]
    still = max(settled) if settled else None
    report.steps.append(Step("stop", still is not None and still < 0.1, 0.0, still, "m/s",
                             "highest speed over the second half of the stop"))
    vehicle.land()  # a ground robot's land: stop where it is


def fly_test(vehicle: Vehicle, report: Report, cfg, height_m: float, yaw_rate_deg_s: float, climb_m_s: float,
             step_s: float) -> None:
    if vehicle.kind == "ground":
        drive_test(vehicle, report, cfg, yaw_rate_deg_s, step_s)
        return
    vehicle.takeoff(height_m)
    alt = vehicle.telemetry().altitude_m
    report.steps.append(Step("takeoff", alt is not None and vehicle.telemetry().flying and alt >= 0.5 * height_m,
                             height_m, alt, "m", "done when the autopilot says so; altitude at least half the target"))
    if not report.steps[-1].ok:
        return
    rec = FlightRecorder(vehicle)
    settle_s = min(1.0, step_s / 2)
    yaw = lambda: vehicle.telemetry().yaw_rad  # noqa: E731
    altitude = lambda: vehicle.telemetry().altitude_m  # noqa: E731
    # the vehicle's own responses to velocity setpoints (what dead reckoning models), without PX4's height held
    with getattr(vehicle, "velocity_only", contextlib.nullcontext)():
        rec.hold(VelocityCommand.zero(), settle_s)
        for name, sign in (("yaw left", -1.0), ("yaw right", 1.0)):
            rate = sign * math.radians(yaw_rate_deg_s)
            report.steps.append(measured_step(rec, name, VelocityCommand(yaw_rate_rad_s=rate), rate, yaw, step_s,
                                              180 / math.pi, "deg/s", unwrap=True, settle_s=settle_s))
            rec.hold(VelocityCommand.zero(), settle_s)
        for name, up in (("climb", climb_m_s), ("descend", -climb_m_s)):
            report.steps.append(measured_step(rec, name, VelocityCommand(down_m_s=-up), up, altitude, step_s, 1.0,
                                              "m/s (up)", settle_s=settle_s))
            rec.hold(VelocityCommand.zero(), settle_s)
    report.steps.append(latency_step(vehicle, cfg, rec))
    vehicle.land()
    t = vehicle.telemetry()
    report.steps.append(Step("land", not t.flying, 0.0, t.altitude_m, "m"))


def latency_step(vehicle: Vehicle, cfg, rec: FlightRecorder) -> Step:
    if not _camera_configured(vehicle):
        return Step("camera latency", True, unit="s", note="no camera configured")
    if not rec.frames:
        return Step("camera latency", False, unit="s", note="no camera frames in flight")
    fx = cfg.camera.focal_x * WORK_WIDTH / cfg.camera.width  # the recorded frames are WORK_WIDTH wide
    m = measure_latency(rec.frames, rec.yaws, fx)
    configured = cfg.tello.video_latency_s if vehicle.name == "tello" else 0.0
    if m is None:
        return Step("camera latency", False, unit="s", note=f"the picture's motion did not follow the yaw steps "
                    f"({len(rec.frames)} frames): is camera.hfov_deg right, does the camera see texture?")
    latency = configured + m.latency_s
    limit = cfg.safety.frame_timeout_s
    note = (f"picture's pan against the telemetry's yaw over {m.window_s:.1f} s of flight, {m.frames} frames "
            f"(correlation {m.correlation:.2f})")
    if vehicle.name == "tello" and abs(latency - configured) > 0.1:
        note += f"; set tello.video_latency_s: {latency:.2f} (now {configured:.2f})"
    return Step("camera latency", latency <= limit, limit, latency, "s", note)


def run_check(vehicle: Vehicle, report: Report, cfg, fly: bool, **fly_args) -> None:
    """Fill `report`: every ground step, then the flight test with `fly`. Never raises on a vehicle's refusal:
    it becomes a failed step."""
    try:
        vehicle.connect()
    except VehicleError as exc:
        report.steps.append(Step("link", False, note=str(exc)))
        return
    try:
        report.steps.append(Step("link", True, note=_link_note(vehicle)))
        report.info.update(describe(vehicle))
        if hasattr(vehicle, "message_rates"):
            steps, warnings = autopilot_steps(vehicle, cfg, fly)
            report.steps += steps
            report.warnings += warnings
        elif hasattr(vehicle, "query"):
            report.steps += tello_steps(vehicle, cfg)
        else:
            report.steps.append(_battery_step(vehicle, cfg.safety.low_battery_pct))
        if vehicle.kind == "ground":
            report.steps.append(steering_step(vehicle))
        report.steps.append(camera_step(vehicle))
        unready = next((s for s in report.steps if s.name == "position estimate" and not s.ok), None)
        if fly and unready is not None:  # nothing flies before the autopilot can hold a position
            report.steps.append(Step("flight", False, note="not flown: no position estimate"))
        elif fly:
            fly_test(vehicle, report, cfg, **fly_args)
    except VehicleError as exc:
        report.steps.append(Step("flight", False, note=str(exc)))
        log.error("vehicle check: %s", exc)
    finally:
        vehicle.__exit__(None, None, None)  # hover, land when flying, close


def _link_note(vehicle: Vehicle) -> str:
    if hasattr(vehicle, "info"):
        i = vehicle.info()
        return f"{i.get('autopilot')} {i.get('firmware') or ''}, system {i.get('system')}".replace("  ", " ")
    if hasattr(vehicle, "query"):
        return f"{vehicle.cfg.host}:{vehicle.cfg.command_port} answered 'command'"
    return vehicle.name


def describe(vehicle: Vehicle) -> dict:
    """What was found: autopilot, firmware, battery, mode."""
    t = vehicle.telemetry()
    info: dict = {"backend": vehicle.name, "battery_pct": t.battery_pct, "mode": t.mode or None,
                  "altitude_m": t.altitude_m}
    if hasattr(vehicle, "info"):
        mav = vehicle.info()
        info.update(autopilot=mav["autopilot"], firmware=mav["firmware"] or None)
    elif hasattr(vehicle, "query"):
        try:
            info["serial"] = vehicle.query("sn?")
        except VehicleError as exc:
            info["serial"] = f"unknown ({exc})"
    return info
