"""Pilot input for teaching: a gamepad (SDL through pygame), the terminal keyboard, or nothing (RC passive).

Sticks and keys give values in [-1, 1] per axis; `shape_axis` applies the dead zone and expo, and
`to_velocity` scales by the platform's limits (the safety section of the config).
"""

from __future__ import annotations

import math
import os
import select
import sys
import threading
import time
from dataclasses import dataclass
from typing import Callable, Optional

from tnr_air.config import Config
from tnr_air.teach import PilotCommand
from tnr_air.values import VelocityCommand

KEY_HELP = ("keys: w/s forward/back, a/d yaw left/right, q/e left/right, r/f up/down, space hover, "
            "l land and finish, x EMERGENCY motor stop")


def shape_axis(value: float, dead_zone: float = 0.08, expo: float = 0.3) -> float:
    """Dead zone (rescaled so the output starts at 0 just outside it), then expo: (1-e)*x + e*x^3."""
    if not math.isfinite(value):
        return 0.0
    v = max(-1.0, min(1.0, value))
    if abs(v) <= dead_zone:
        return 0.0
    v = math.copysign((abs(v) - dead_zone) / (1.0 - dead_zone), v)
    return (1.0 - expo) * v + expo * v ** 3


@dataclass(frozen=True)
class Axes:
    forward: float = 0.0
    right: float = 0.0
    up: float = 0.0
    yaw: float = 0.0  # positive: turn right


def to_velocity(axes: Axes, cfg: Config, dead_zone: float = 0.08, expo: float = 0.3) -> VelocityCommand:
    s = cfg.safety

    def f(v):
        return shape_axis(v, dead_zone, expo)

    fwd = f(axes.forward)
    return VelocityCommand(forward_m_s=fwd * (s.max_forward_m_s if fwd >= 0 else s.max_backward_m_s),
                           right_m_s=f(axes.right) * s.max_lateral_m_s,
                           down_m_s=-f(axes.up) * s.max_vertical_m_s,
                           yaw_rate_rad_s=f(axes.yaw) * math.radians(s.max_yaw_rate_deg_s))


KEYMAP = {"w": Axes(forward=1), "s": Axes(forward=-1), "a": Axes(yaw=-1), "d": Axes(yaw=1),
          "q": Axes(right=-1), "e": Axes(right=1), "r": Axes(up=1), "f": Axes(up=-1)}


class KeyboardPilot:
    """The terminal as a joystick: a held key (auto-repeat) keeps its axis at full; released, it returns to 0
    after `hold_s`. Reads stdin in cbreak mode in a daemon thread; restores the terminal on close."""

    def __init__(self, cfg: Config, speed: float = 0.6, hold_s: float = 0.35, stream=None):
        self.cfg = cfg
        self.speed = speed
        self.hold_s = hold_s
        self._stream = stream or sys.stdin
        self._last: dict[str, float] = {}
        self._land = self._emergency = False
        self._stop = threading.Event()
        self._saved = None
        self._thread = threading.Thread(target=self._read, name="keyboard-pilot", daemon=True)

    def start(self) -> "KeyboardPilot":
        if self._stream.isatty():
            import termios
            import tty

            fd = self._stream.fileno()
            self._saved = termios.tcgetattr(fd)
            tty.setcbreak(fd)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._saved is not None:
            import termios

            termios.tcsetattr(self._stream.fileno(), termios.TCSADRAIN, self._saved)
            self._saved = None

    def press(self, key: str, now_s: Optional[float] = None) -> None:
        key = key.lower()
        now = time.monotonic() if now_s is None else now_s
        if key == "l" or key in ("\n", "\r"):
            self._land = True
        elif key == "x":
            self._emergency = True
        elif key == " ":
            self._last.clear()
        elif key in KEYMAP:
            self._last[key] = now

    def _read(self) -> None:
        fd = self._stream.fileno()
        while not self._stop.is_set():
            ready, _, _ = select.select([fd], [], [], 0.1)
            if ready:
                ch = os.read(fd, 1).decode(errors="ignore")
                if ch:
                    self.press(ch)

    def next_command(self, now_s: float) -> Optional[PilotCommand]:
        now = time.monotonic()
        if self._emergency:
            return PilotCommand(emergency=True)
        if self._land:
            return PilotCommand(land=True)
        total = Axes()
        for key, t in list(self._last.items()):
            if now - t <= self.hold_s:
                a = KEYMAP[key]
                total = Axes(total.forward + a.forward, total.right + a.right, total.up + a.up, total.yaw + a.yaw)
        scaled = Axes(*(self.speed * v for v in (total.forward, total.right, total.up, total.yaw)))
        return PilotCommand(to_velocity(scaled, self.cfg, dead_zone=0.0, expo=0.0))


class GamepadPilot:
    """An SDL game controller through pygame. Mode 2: left stick = climb (up/down) and yaw; right stick =
    forward and lateral. Button 0 (A/cross): land and finish; button 1 (B/circle): emergency stop."""

    def __init__(self, cfg: Config, index: int = 0, dead_zone: float = 0.08, expo: float = 0.3):
        try:
            os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
            import pygame
        except ImportError as exc:
            raise RuntimeError("a gamepad needs pygame: pip install pygame") from exc
        pygame.joystick.init()
        pygame.display.init()
        if pygame.joystick.get_count() <= index:
            raise RuntimeError(f"no gamepad {index} found ({pygame.joystick.get_count()} connected)")
        self._pg = pygame
        self.stick = pygame.joystick.Joystick(index)
        self.stick.init()
        self.cfg, self.dead_zone, self.expo = cfg, dead_zone, expo

    @property
    def name(self) -> str:
        return self.stick.get_name()

    def next_command(self, now_s: float) -> Optional[PilotCommand]:
        self._pg.event.pump()
        s = self.stick
        if s.get_numbuttons() > 1 and s.get_button(1):
            return PilotCommand(emergency=True)
        if s.get_numbuttons() > 0 and s.get_button(0):
            return PilotCommand(land=True)
        ax = [s.get_axis(i) for i in range(s.get_numaxes())] + [0.0] * 4
        # SDL: axis 0/1 left stick x/y, 3/4 (or 2/3) right stick x/y; y is negative when pushed forward
        rx, ry = (ax[3], ax[4]) if s.get_numaxes() >= 5 else (ax[2], ax[3])
        axes = Axes(forward=-ry, right=rx, up=-ax[1], yaw=ax[0])
        return PilotCommand(to_velocity(axes, self.cfg, self.dead_zone, self.expo))

    def close(self) -> None:
        self._pg.joystick.quit()


class PassivePilot:
    """RC teaching on a MAVLink vehicle: the pilot flies with the transmitter, tnr-air only records. It sends
    no setpoints (the teach loop is told `passive=True`); the command it reports is zero. `stop_when()` (e.g.
    the pilot's recording switch is down) finishes the route."""

    def __init__(self, stop_when: Optional[Callable[[], bool]] = None):
        self.finished = False
        self.stop_when = stop_when

    def next_command(self, now_s: float) -> Optional[PilotCommand]:
        if self.stop_when is not None and self.stop_when():
            self.finished = True
        return None if self.finished else PilotCommand()
