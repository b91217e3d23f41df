"""DJI Tello backend, wrapping djitellopy.

Velocity commands (body FRD, m/s and rad/s) become `rc <right> <forward> <up> <yaw>` in -100..100 through the
per-axis scale factors of `TelloConfig`. The shared keep-alive (tnr_air/vehicles/keepalive.py) re-sends the
current rc command at `keepalive_hz`, sends zero when no command came for `command_timeout_s`, and lands when
none came for `hang_timeout_s` (tnr-air's loop hung: the dead-man); it also watches the state packets (no packet
for `link_timeout_s`: link lost, land) and the battery (at or below `low_battery_pct`: land). It is a daemon
thread with a stop event: when tnr-air dies nothing keeps flowing, and the Tello lands by itself 15 s after its
last command.

Video: a Tello that answers commands but sends no video still connects (`video_error` says why there is none),
so that `tnr-air vehicle check` can report everything else; the loops refuse to take off without a frame.
Frames are stamped with their arrival time minus the stream's lag, so that the safety layer sees how old a
picture really is: `video_latency_s` (measured by `tnr-air vehicle check --fly`), or the lag measured in flight
(tnr_air/vehicles/latency.py: the picture's pan against the state's yaw, whenever the vehicle yaws), whichever
is larger.

djitellopy binds its command-reply and state sockets once per process, at module level, on the ports set in
its class attributes when the first `Tello` is made; a later backend in the same process must use the same
`local_command_port` and `state_port` (checked, with a clear error). Each backend removes its own entry from
djitellopy's per-host table when it closes, so no replies or state leak into the next one.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from typing import Optional

from tnr_air.config import TelloConfig
from tnr_air.values import Frame, Telemetry, VelocityCommand
from tnr_air.vehicles.base import Vehicle, VehicleError
from tnr_air.vehicles.keepalive import HandedBack, KeepAlive

log = logging.getLogger(__name__)


def _djitellopy():
    try:
        import djitellopy.tello as dt
    except ImportError as exc:
        raise VehicleError("the Tello backend needs djitellopy: pip install djitellopy") from exc
    return dt


def rc_from_velocity(cmd: VelocityCommand, cfg: TelloConfig) -> tuple[int, int, int, int]:
    """Body FRD velocity -> Tello rc (left/right, forward/back, up/down, yaw), each clamped to -100..100."""
    def clamp(v: float) -> int:
        return int(max(-100, min(100, round(v))))

    return (clamp(cmd.right_m_s * cfg.rc_per_m_s_right),
            clamp(cmd.forward_m_s * cfg.rc_per_m_s_forward),
            clamp(-cmd.down_m_s * cfg.rc_per_m_s_up),  # FRD down -> Tello up
            clamp(math.degrees(cmd.yaw_rate_rad_s) * cfg.rc_per_deg_s_yaw))  # both clockwise-positive


class TelloVehicle(Vehicle):
    name = "tello"

    def __init__(self, config: TelloConfig | None = None):
        self.cfg = config or TelloConfig()
        self._tello = None
        self._reader = None  # djitellopy BackgroundFrameRead
        self._cmd_lock = threading.Lock()  # one request/response command at a time (djitellopy has one queue)
        self._state_lock = threading.Lock()
        self._keepalive: Optional[KeepAlive] = None
        self._flying = False
        self._link_ok = True
        self._landed_reason = ""  # why the backend landed on its own (battery, link)
        self._last_state: Optional[dict] = None
        self._last_state_t = 0.0
        self._state_times: deque = deque(maxlen=64)  # arrival times of state packets (their rate)
        self._last_image = None
        self._frame: Optional[Frame] = None
        self._frame_seq = 0
        self.video_error = ""  # why there is no video ('' while there is, or none was asked for)
        self.latency = None  # LatencyTracker while the video runs

    # --- connection -----------------------------------------------------------------------------------------

    def connect(self) -> None:
        dt = _djitellopy()
        self._bind_djitellopy_ports(dt)
        cfg = self.cfg
        # djitellopy logs every command (rc at 20 Hz) at INFO; keep its warnings only
        dt.Tello.LOGGER.setLevel(logging.DEBUG if log.isEnabledFor(logging.DEBUG) else logging.WARNING)
        tello = dt.Tello(host=cfg.host, retry_count=cfg.retry_count, vs_udp=cfg.video_port)
        tello.address = (cfg.host, cfg.command_port)  # the class attribute is also the local bind port
        tello.VS_UDP_IP = cfg.video_ip
        self._tello = tello
        self._link_ok, self._landed_reason, self._flying = True, "", False
        self._last_state, self._last_image, self._frame = None, None, None
        self.video_error = ""
        try:
            self._run("command", timeout_s=cfg.response_timeout_s)
            self._wait_first_state()
            self._keepalive = KeepAlive("tello", period_s=1.0 / cfg.keepalive_hz,
                                        command_timeout_s=cfg.command_timeout_s,
                                        hang_timeout_s=cfg.hang_timeout_s, send=self._send_rc,
                                        active=lambda: self._link_ok and self._flying and not self._landed_reason,
                                        hand_back=self._auto_land, housekeeping=self._housekeeping)
            self._keepalive.start()
            if cfg.video:
                try:
                    from tnr_air.vehicles.latency import LatencyTracker

                    self.latency = LatencyTracker(cfg.video_focal_px)
                    self._start_video(dt)
                except VehicleError as exc:  # the rest of the Tello works: report it, refuse to fly on it
                    self.video_error = str(exc)
                    log.error("%s", exc)
        except Exception:
            self.close()  # leaves no entry in djitellopy's tables and no thread behind
            raise
        log.info("tello: connected to %s:%d, battery %s%%", cfg.host, cfg.command_port,
                 self._state().get("bat", "?"))

    def _bind_djitellopy_ports(self, dt) -> None:
        cfg = self.cfg
        if dt.threads_initialized:
            bound_cmd = dt.client_socket.getsockname()[1]
            if dt.Tello.STATE_UDP_PORT != cfg.state_port or (cfg.local_command_port and
                                                             bound_cmd != cfg.local_command_port):
                raise VehicleError(
                    f"djitellopy already listens on command port {bound_cmd} and state port "
                    f"{dt.Tello.STATE_UDP_PORT} in this process (it binds them once); tello.local_command_port="
                    f"{cfg.local_command_port}, tello.state_port={cfg.state_port} need a new process")
            return
        dt.Tello.CONTROL_UDP_PORT = cfg.local_command_port
        dt.Tello.STATE_UDP_PORT = cfg.state_port

    def _wait_first_state(self) -> None:
        deadline = time.monotonic() + self.cfg.link_timeout_s
        while time.monotonic() < deadline:
            if self._poll_state():
                return
            time.sleep(0.02)
        raise VehicleError(f"tello: no state packet on port {self.cfg.state_port} within "
                           f"{self.cfg.link_timeout_s:.1f} s after 'command' (is the state port right?)")

    def _start_video(self, dt) -> None:
        self._run("streamon", timeout_s=self.cfg.response_timeout_s)
        self._tello.stream_on = True
        try:
            # djitellopy's reader opens the stream with PyAV; it blocks until the first packets arrive
            self._reader = dt.BackgroundFrameRead(self._tello, self._tello.get_udp_video_address())
        except Exception as exc:  # TelloException, av errors
            raise VehicleError(f"tello: no video on {self._tello.get_udp_video_address()}: {exc}") from exc
        self._tello.background_frame_read = self._reader
        self._reader.start()

    def close(self) -> None:
        if self._keepalive is not None:
            self._keepalive.stop()
        tello, self._tello = self._tello, None
        if tello is None:
            return
        reader, self._reader = self._reader, None
        if reader is not None:
            reader.stopped = True  # the worker closes the stream at its next frame
            reader.worker.join(timeout=1.0)
        tello.background_frame_read = None
        if self._link_ok and tello.stream_on:
            try:
                with self._cmd_lock:
                    tello.send_control_command("streamoff", timeout=max(1, int(self.cfg.response_timeout_s)))
            except Exception as exc:
                log.warning("tello: streamoff on close failed: %s", exc)
        tello.stream_on = False
        tello.is_flying = False  # landing was the caller's business (Vehicle.__exit__); end() must not block
        tello.end()  # removes this host's entry from djitellopy's tables

    # --- commands -------------------------------------------------------------------------------------------

    def _run(self, command: str, timeout_s: float) -> None:
        """A request/response command; the Tello's own reply becomes the VehicleError's text."""
        if self._tello is None:
            raise VehicleError("tello: not connected")
        dt = _djitellopy()
        with self._cmd_lock:
            try:
                self._tello.send_control_command(command, timeout=max(1, int(math.ceil(timeout_s))))
            except dt.TelloException as exc:
                raise VehicleError(f"tello refused '{command}': {exc}") from exc

    def query(self, command: str) -> str:
        """A read command ('battery?', 'sdk?', 'sn?'), answered in the Tello's own words."""
        if self._tello is None:
            raise VehicleError("tello: not connected")
        dt = _djitellopy()
        with self._cmd_lock:
            try:
                return self._tello.send_read_command(command)
            except dt.TelloException as exc:
                raise VehicleError(f"tello: '{command}' failed: {exc}") from exc

    def takeoff(self, height_m: float | None = None) -> None:
        self._check_can_command()
        target = self.cfg.takeoff_height_m if height_m is None else height_m
        bat = self._state().get("bat")
        if isinstance(bat, (int, float)) and bat <= self.cfg.low_battery_pct:
            raise VehicleError(f"tello: battery {bat}% is at or below tello.low_battery_pct "
                               f"({self.cfg.low_battery_pct:.0f}%): not taking off")
        with self._keepalive.paused():  # no rc, and no dead-man, while the Tello climbs on its own
            self._keepalive.restart()
            self._run("takeoff", timeout_s=self.cfg.takeoff_timeout_s)
            self._flying = True
            self._tello.is_flying = True
            climb_cm = int(round((target - (self._altitude() or 0.0)) * 100))
            if climb_cm >= 20:  # the Tello's 'up' takes 20..500 cm
                self._run(f"up {min(500, climb_cm)}", timeout_s=self.cfg.takeoff_timeout_s)
        self.send_velocity(VelocityCommand.zero())

    def land(self) -> None:
        if not self._flying:
            return
        if not self._link_ok:  # no reply will come: send and go (the keep-alive already sent it on the loss)
            log.error("tello: link lost; 'land' sent without waiting for an answer")
            self._tello.send_command_without_return("land")
            return
        with self._keepalive.paused():
            self._run("land", timeout_s=self.cfg.takeoff_timeout_s)
        self._flying = False
        if self._tello is not None:
            self._tello.is_flying = False

    def emergency_stop(self) -> None:
        if self._tello is not None:
            self._tello.send_command_without_return("emergency")
        self._flying = False

    def send_velocity(self, cmd: VelocityCommand) -> None:
        self._check_can_command()
        try:
            self._keepalive.command(cmd)  # the keep-alive sends it with its next rc (keepalive_hz)
        except HandedBack as exc:
            raise VehicleError(f"tello: landed by itself: {exc}") from None

    def hover(self) -> None:
        if self._link_ok and not self._landed_reason and self._keepalive is not None:
            try:
                self._keepalive.command(VelocityCommand.zero())
            except HandedBack:
                pass

    def hand_back(self, reason: str) -> None:
        """No autopilot to hand to: land."""
        self._auto_land(reason)

    def _check_can_command(self) -> None:
        if self._tello is None:
            raise VehicleError("tello: not connected")
        if not self._link_ok:
            raise VehicleError(f"tello: link lost (no state packet for {self.cfg.link_timeout_s:.1f} s)")
        if self._landed_reason:
            raise VehicleError(f"tello: landed by itself: {self._landed_reason}")

    # --- the keep-alive's duties ----------------------------------------------------------------------------

    def _housekeeping(self, now: float) -> None:
        self._poll_state()
        self._poll_frame()
        if self._link_ok and now - self._last_state_t > self.cfg.link_timeout_s:
            self._on_link_lost()
            return
        if not (self._link_ok and self._flying) or self._landed_reason:
            return
        bat = self._state().get("bat")
        if isinstance(bat, (int, float)) and bat <= self.cfg.low_battery_pct:
            self._auto_land(f"battery {bat}% <= {self.cfg.low_battery_pct:.0f}%")

    def _send_rc(self, cmd: VelocityCommand) -> None:
        if self._cmd_lock.acquire(blocking=False):  # not while a request/response command is in progress
            try:
                self._tello.send_rc_control(*rc_from_velocity(cmd, self.cfg))
            except OSError as exc:
                log.warning("tello: rc send failed: %s", exc)
            finally:
                self._cmd_lock.release()

    def _on_link_lost(self) -> None:
        self._link_ok = False
        log.error("tello: link lost: no state packet for %.1f s; commanding land", self.cfg.link_timeout_s)
        if self._flying:
            # no reply will come; the Tello also lands by itself 15 s after its last command
            try:
                for _ in range(3):
                    self._tello.send_command_without_return("land")
            except OSError as exc:
                log.warning("tello: land on link loss could not be sent: %s", exc)

    def _auto_land(self, reason: str) -> None:
        """Land by itself (battery, the dead-man, a hand-back): nothing is commanded afterwards."""
        if self._landed_reason:
            return
        log.error("tello: %s; landing", reason)
        self._landed_reason = reason
        if self._keepalive is not None:
            self._keepalive.mark_handed_back(reason)
        try:
            self.land()
        except VehicleError as exc:
            log.error("tello: automatic landing failed: %s", exc)

    def _poll_state(self) -> bool:
        """djitellopy replaces the state dict on every packet: a new object is a new packet."""
        if self._tello is None:
            return False
        try:
            state = self._tello.get_current_state()
        except KeyError:  # host entry removed (closing)
            return False
        if state and state is not self._last_state:
            self._last_state = state
            self._last_state_t = time.monotonic()
            self._state_times.append(self._last_state_t)
            if self.latency is not None and isinstance(state.get("yaw"), (int, float)):
                self.latency.add_yaw(self._last_state_t, math.radians(state["yaw"]))
            return True
        return False

    def state_rate_hz(self, window_s: float = 2.0) -> float:
        """Measured rate of the state packets over the last `window_s`."""
        now = time.monotonic()
        recent = [t for t in self._state_times if now - t <= window_s]
        return (len(recent) - 1) / (recent[-1] - recent[0]) if len(recent) > 2 and recent[-1] > recent[0] else 0.0

    def _poll_frame(self) -> None:
        """djitellopy's reader replaces its frame array on every decoded frame: a new object is a new frame,
        stamped on arrival (within one keep-alive period, or at the caller's latest_frame())."""
        reader = self._reader
        if reader is None:
            return
        image = reader.frame
        with self._state_lock:  # the keep-alive thread and the caller both poll
            if image is None or image is self._last_image:
                return
            first = self._last_image is None
            self._last_image = image
            if first and not image.any():  # djitellopy's placeholder before the first decoded frame
                return
            self._frame_seq += 1
            arrival = time.monotonic()
            if self.latency is not None:
                self.latency.add_frame(arrival, image)
            # the picture was taken the stream's lag before it arrived
            self._frame = Frame(image=image, stamp=arrival - self.video_latency_s(), seq=self._frame_seq)

    def video_latency_s(self) -> float:
        """The stream's lag: the configured one, or the one measured in flight when that is larger."""
        measured = self.latency.latency_s if self.latency is not None else None
        return max(self.cfg.video_latency_s, measured or 0.0)

    # --- readings -------------------------------------------------------------------------------------------

    def _state(self) -> dict:
        return self._last_state or {}

    def _altitude(self) -> Optional[float]:
        h = self._state().get("h")
        return h / 100.0 if isinstance(h, (int, float)) else None

    def latest_frame(self) -> Optional[Frame]:
        self._poll_frame()
        return self._frame

    def telemetry(self) -> Telemetry:
        s = self._state()

        def num(key: str, scale: float = 1.0) -> Optional[float]:
            v = s.get(key)
            return float(v) * scale if isinstance(v, (int, float)) else None

        vel = (num("vgx", 0.1), num("vgy", 0.1), num("vgz", 0.1))  # dm/s
        deg = math.pi / 180
        return Telemetry(
            stamp=self._last_state_t, battery_pct=num("bat"), altitude_m=self._altitude(),
            roll_rad=num("roll", deg), pitch_rad=num("pitch", deg), yaw_rad=num("yaw", deg),
            velocity_ned_m_s=vel if None not in vel else None,  # type: ignore[arg-type]
            armed=self._flying, flying=self._flying, link_ok=self._link_ok, mode="sdk",
            extra={k: v for k, v in (("tof_m", num("tof", 0.01)), ("flight_time_s", num("time")),
                                     ("landed_reason", self._landed_reason or None)) if v is not None})
