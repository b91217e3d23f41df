"""A stand-in DJI Tello on 127.0.0.1: the Tello SDK over UDP, flying a simulated UAV.

- Commands arrive on the command port; replies ('ok', 'error ...', query values) go back to the sender.
  'rc a b c d' gets no reply, as on the real Tello.
- After 'command', state packets go at 10 Hz to the client's IP on its state port, in the Tello's format.
- After 'streamon', an H.264 (Annex B) stream, encoded with PyAV/libx264, goes in 1460-byte datagrams to the
  client's video port; the camera is rendered from the simulated pose by `frame_source(pose)`.
- As the real Tello: it lands by itself after `auto_land_s` without any command.
- What real Tellos' video does in the field: `video=False` answers 'streamon' with 'ok' and sends nothing (a
  Tello whose video link is down); `video_delay_s` sends each frame that much after it was rendered (the stream
  lags 0.3-4 s outdoors); `garbled_datagrams` sends that many datagrams of noise at the start of each stream.

State units as the Tello sends them: angles in degrees, vgx/vgy/vgz in dm/s (start-heading NED, z down),
h and tof in cm, bat in percent, time in seconds of motor run.

Every loop is bounded by `stop()` and by `max_lifetime_s`.
"""

from __future__ import annotations

import logging
import math
import socket
import threading
import time
from fractions import Fraction
from typing import Callable, Optional

import numpy as np

from tnr_air.values import Pose
from tnr_air.standins.base import StandIn
from tnr_air.standins.flight import PeerUav
from tnr_air.standins.scene import PanoramaScene

log = logging.getLogger(__name__)

VIDEO_DATAGRAM_BYTES = 1460
TAKEOFF_HEIGHT_M = 0.8


class TelloPeer(StandIn):
    def __init__(self, *, host: str = "127.0.0.1", command_port: int = 0, client_state_port: int = 8890,
                 client_video_port: int = 11111, frame_source: Optional[Callable[[Pose], np.ndarray]] = None,
                 video_width: int = 320, video_height: int = 240, video_fps: int = 30, battery_pct: float = 90.0,
                 rc_full_m_s: float = 1.0, rc_full_yaw_deg_s: float = 100.0, climb_m_s: float = 1.0,
                 auto_land_s: float = 15.0, max_lifetime_s: float = 120.0, uav: Optional[PeerUav] = None,
                 video: bool = True, video_delay_s: float = 0.0, garbled_datagrams: int = 0):
        self.uav = uav or PeerUav("tello")
        self.frame_source = frame_source or PanoramaScene(video_width, video_height)
        self.video_width, self.video_height, self.video_fps = video_width, video_height, video_fps
        self.battery_pct = battery_pct
        self.rc_full_m_s = rc_full_m_s  # speed at rc 100
        self.rc_full_yaw_deg_s = rc_full_yaw_deg_s
        self.climb_m_s = climb_m_s
        self.auto_land_s = auto_land_s
        self.max_lifetime_s = max_lifetime_s
        self.client_state_port = client_state_port
        self.client_video_port = client_video_port
        self.video = video
        self.video_delay_s = video_delay_s
        self.garbled_datagrams = garbled_datagrams

        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((host, command_port))
        self._sock.settimeout(0.05)
        self._out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # state and video
        self.address = self._sock.getsockname()
        self._silent = threading.Event()  # link loss: nothing goes out
        self._client_ip: Optional[str] = None
        self._sdk_mode = False
        self._stream_on = False
        self._flying = False
        self._last_command_t = time.monotonic()
        self._motor_time_s = 0.0
        self._target_alt_m: Optional[float] = None  # set while takeoff/land/up/down move the vehicle
        self.commands: list[str] = []  # every command received, in order (tests look at it)
        self.rc_history: list[tuple[int, int, int, int]] = []
        self.unheard: list[bytes] = []
        super().__init__("tello-peer", [self._command_loop, self._physics_loop, self._video_loop], max_lifetime_s)

    # --- control from the test -----------------------------------------------------------------------------

    def _close(self) -> None:
        self._sock.close()
        self._out.close()

    def go_silent(self) -> None:
        """Link loss: stop answering, stop state packets and video."""
        self._silent.set()

    def set_battery(self, pct: float) -> None:
        self.battery_pct = pct

    @property
    def flying(self) -> bool:
        return self._flying

    @property
    def stream_on(self) -> bool:
        return self._stream_on

    # --- protocol ------------------------------------------------------------------------------------------

    def _command_loop(self) -> None:
        while self._alive():
            try:
                data, addr = self._sock.recvfrom(2048)
            except socket.timeout:
                continue
            except OSError:
                break
            if self._silent.is_set():
                self.unheard.append(data)  # what the client sent into the dead link (tests look at it)
                continue
            try:
                text = data.decode("utf-8").strip()
            except UnicodeDecodeError:
                self._reply("error", addr)
                continue
            self._client_ip = addr[0]
            self._last_command_t = time.monotonic()
            self.commands.append(text)
            reply = self._handle(text)
            if reply is not None:
                self._reply(reply, addr)

    def _reply(self, text: str, addr) -> None:
        if not self._silent.is_set():
            try:
                self._sock.sendto(text.encode("utf-8"), addr)
            except OSError:
                pass

    def _handle(self, text: str) -> Optional[str]:
        words = text.split()
        if not words:
            return "error"
        cmd, args = words[0], words[1:]
        if cmd == "command":
            self._sdk_mode = True
            return "ok"
        if not self._sdk_mode:
            return None  # the real Tello ignores SDK commands until 'command'
        if cmd == "rc":
            return self._rc(args)
        queries = {"battery?": lambda: str(int(self.battery_pct)), "speed?": lambda: "100.0",
                   "time?": lambda: f"{int(self._motor_time_s)}s",
                   "height?": lambda: f"{int(round(self.uav.altitude_m * 10))}dm",
                   "sdk?": lambda: "20", "sn?": lambda: "0TQZSTANDIN01", "wifi?": lambda: "90",
                   "temp?": lambda: "60~62C", "tof?": lambda: f"{int(max(100, self.uav.altitude_m * 1000))}mm"}
        if cmd in queries:
            return queries[cmd]()
        if cmd == "takeoff":
            if self.battery_pct < 10:
                return "error No valid imu"  # what Tellos answer in many refusal cases
            if self._flying:
                return "error Not joystick"
            self.uav.motors_on = True
            self._flying = True
            return "ok" if self._move_vertical_to(TAKEOFF_HEIGHT_M) else "error Motor stop"
        if cmd == "land":
            if not self._flying:
                return "error Not joystick"
            ok = self._move_vertical_to(0.0)
            self.uav.motors_on = False
            self._flying = False
            return "ok" if ok else "error"
        if cmd == "emergency":
            self.uav.motors_on = False
            self._flying = False
            return "ok"
        if cmd in ("up", "down"):
            if not self._flying or len(args) != 1 or not args[0].isdigit() or not 20 <= int(args[0]) <= 500:
                return "error"
            dz = int(args[0]) / 100 * (1 if cmd == "up" else -1)
            return "ok" if self._move_vertical_to(max(0.3, self.uav.altitude_m + dz)) else "error"
        if cmd == "streamon":
            self._stream_on = True
            return "ok"
        if cmd == "streamoff":
            self._stream_on = False
            return "ok"
        if cmd == "port" and len(args) == 2 and all(a.isdigit() for a in args):
            self.client_state_port, self.client_video_port = int(args[0]), int(args[1])
            return "ok"
        if cmd in ("keepalive", "speed", "setfps", "setresolution", "setbitrate", "downvision"):
            return "ok"
        return f"unknown command: {cmd}"

    def _rc(self, args: list[str]) -> None:
        try:
            a, b, c, d = (max(-100, min(100, int(v))) for v in args)
        except ValueError:
            return None
        self.rc_history.append((a, b, c, d))
        if self._flying and self._target_alt_m is None:
            full = self.rc_full_m_s
            self.uav.command(b / 100 * full, a / 100 * full, -c / 100 * full,
                             math.radians(d / 100 * self.rc_full_yaw_deg_s))
        return None

    def _move_vertical_to(self, alt_m: float, timeout_s: float = 10.0) -> bool:
        """Blocking, as the Tello answers a move only when it is done."""
        self._target_alt_m = alt_m
        deadline = time.monotonic() + timeout_s
        try:
            while self._alive() and time.monotonic() < deadline:
                err = alt_m - self.uav.altitude_m
                if abs(err) < 0.03 or (alt_m <= 0.0 and self.uav.altitude_m <= 0.01):
                    self.uav.command(0.0, 0.0, 0.0, 0.0)
                    return True
                self.uav.command(0.0, 0.0, -math.copysign(min(self.climb_m_s, 3 * abs(err) + 0.1), err), 0.0)
                time.sleep(0.02)
            return False
        finally:
            self._target_alt_m = None
            self._last_command_t = time.monotonic()  # the no-command timer runs from the end of a move

    # --- physics and state ---------------------------------------------------------------------------------

    def state_line(self) -> str:
        p = self.uav.pose()
        vn, ve, vd = self.uav.velocity_ned()
        h_cm = int(round(p.altitude_m * 100))
        return (f"mid:-1;x:0;y:0;z:0;mpry:0,0,0;pitch:{int(round(math.degrees(p.pitch_rad)))};"
                f"roll:{int(round(math.degrees(p.roll_rad)))};yaw:{int(round(math.degrees(p.yaw_rad)))};"
                f"vgx:{int(round(vn * 10))};vgy:{int(round(ve * 10))};vgz:{int(round(vd * 10))};"
                f"templ:60;temph:62;tof:{max(10, h_cm + 10)};h:{h_cm};bat:{int(self.battery_pct)};"
                f"baro:{100.0 + p.altitude_m:.2f};time:{int(self._motor_time_s)};"
                f"agx:0.00;agy:0.00;agz:-1000.00;\r\n")

    def _physics_loop(self) -> None:
        period = 0.02
        next_state_t = last_t = time.monotonic()
        while self._alive():
            t0 = time.monotonic()
            dt = min(0.1, t0 - last_t)  # the time that really passed (a loaded machine runs late), at most 0.1 s
            last_t = t0
            self.uav.step(dt)
            if self._flying:
                self._motor_time_s += dt
                self.battery_pct = max(0.0, self.battery_pct - dt * 0.01)
                if t0 - self._last_command_t > self.auto_land_s and self._target_alt_m is None:
                    log.warning("tello peer: no command for %.0f s, landing by itself", self.auto_land_s)
                    self._last_command_t = t0
                    threading.Thread(target=self._handle, args=("land",), daemon=True).start()
            if self._sdk_mode and self._client_ip and not self._silent.is_set() and t0 >= next_state_t:
                next_state_t = t0 + 0.1
                try:
                    self._out.sendto(self.state_line().encode("ascii"), (self._client_ip, self.client_state_port))
                except OSError:
                    pass
            time.sleep(max(0.0, period - (time.monotonic() - t0)))

    # --- video ---------------------------------------------------------------------------------------------

    def _new_encoder(self):
        import av

        codec = av.CodecContext.create("libx264", "w")
        codec.width, codec.height = self.video_width, self.video_height
        codec.pix_fmt = "yuv420p"
        codec.time_base = Fraction(1, self.video_fps)
        codec.framerate = Fraction(self.video_fps, 1)
        codec.gop_size = self.video_fps  # a keyframe (with SPS/PPS in band) every second, as the Tello
        codec.options = {"preset": "ultrafast", "tune": "zerolatency"}
        return codec

    def _video_loop(self) -> None:
        import av

        codec = None
        pts = 0
        period = 1.0 / self.video_fps
        backlog: list[tuple[float, bytes]] = []  # (when to send, datagram): the stream's lag
        noise = np.random.default_rng(7)
        while self._alive():
            t0 = time.monotonic()
            if not (self._stream_on and self._client_ip and self.video) or self._silent.is_set():
                codec = None  # a new stream starts with a keyframe
                backlog.clear()
                time.sleep(0.05)
                continue
            if codec is None:
                codec = self._new_encoder()
                backlog += [(t0, noise.integers(0, 256, VIDEO_DATAGRAM_BYTES, dtype=np.uint8).tobytes())
                            for _ in range(self.garbled_datagrams)]
            rgb = self.frame_source(self.uav.pose())
            frame = av.VideoFrame.from_ndarray(rgb, format="rgb24").reformat(format="yuv420p")
            frame.pts = pts
            pts += 1
            for packet in codec.encode(frame):
                data = bytes(packet)
                backlog += [(t0 + self.video_delay_s, data[i: i + VIDEO_DATAGRAM_BYTES])
                            for i in range(0, len(data), VIDEO_DATAGRAM_BYTES)]
            now = time.monotonic()
            while backlog and backlog[0][0] <= now:
                try:
                    self._out.sendto(backlog.pop(0)[1], (self._client_ip, self.client_video_port))
                except OSError:
                    return
            time.sleep(max(0.0, period - (time.monotonic() - t0)))
