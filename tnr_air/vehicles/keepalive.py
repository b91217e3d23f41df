"""The one keep-alive every backend uses: the thread that keeps a vehicle commanded between its caller's
commands, and the dead-man that stops it when the caller has gone silent.

Every `period_s` the thread runs the backend's `housekeeping(now)` (heartbeats, link, mode and battery checks),
then, while `active()` says the backend is commanding, hands `send(cmd)` the command in force:
- the caller's last command while it is fresh;
- zero velocity (hover) once no command came for `command_timeout_s` (a slow loop, a long pause);
- nothing at all once no command came for `hang_timeout_s`: the loop has hung (a stuck extractor, a deadlock, a
  full disk) while the process lives on. The dead-man then calls `hand_back(reason)` once and refuses every
  later command: the backend gives the vehicle back to the autopilot (PX4: the setpoint stream stops, so PX4's
  own offboard-loss failsafe acts; ArduPilot: the configured mode, LAND by default; Tello: it lands).

The backend's own blocking actions (takeoff, landing) run inside `paused()`: nothing is sent and the dead-man
does not count meanwhile, and its timer starts again when they end; inside `holding()` (waiting for the
autopilot to accept the command mode) sending goes on and only the dead-man waits. The thread is a daemon with
a stop event, so when tnr-air dies nothing keeps flowing and the autopilot's failsafe acts within its own timeout.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from typing import Callable, Iterator, Optional

from tnr_air.values import VelocityCommand

log = logging.getLogger(__name__)


class HandedBack(RuntimeError):
    """Raised by `KeepAlive.command` after the dead-man (or the backend) handed the vehicle back."""


class KeepAlive:
    def __init__(self, name: str, *, period_s: float, command_timeout_s: float, hang_timeout_s: float,
                 send: Callable[[VelocityCommand], None], active: Callable[[], bool],
                 hand_back: Callable[[str], None], housekeeping: Optional[Callable[[float], None]] = None):
        if not 0 < command_timeout_s < hang_timeout_s:
            raise ValueError(f"{name}: need 0 < command_timeout_s ({command_timeout_s}) < hang_timeout_s "
                             f"({hang_timeout_s})")
        self.name = name
        self.period_s = period_s
        self.command_timeout_s = command_timeout_s
        self.hang_timeout_s = hang_timeout_s
        self._send = send
        self._active = active
        self._hand_back = hand_back
        self._housekeeping = housekeeping
        self.lock = threading.RLock()  # a command and its sending, or one tick's sending, at a time
        self._cmd = VelocityCommand.zero()
        self._cmd_t = time.monotonic()
        self._paused = 0
        self._holding = 0
        self._handed_back = ""
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None

    # --- the caller's side ---------------------------------------------------------------------------------

    def command(self, cmd: VelocityCommand, send_now: bool = False) -> None:
        """The caller's newest command (its age is what the dead-man watches); `send_now` sends it at once."""
        with self.lock:
            if self._handed_back:
                raise HandedBack(self._handed_back)
            self._cmd, self._cmd_t = cmd, time.monotonic()
            if send_now and self._active():
                self._send(cmd)

    def restart(self) -> None:
        """Commanding begins (or begins again after a hand-back the pilot undid): zero velocity, fresh timer."""
        with self.lock:
            self._cmd, self._cmd_t, self._handed_back = VelocityCommand.zero(), time.monotonic(), ""

    def mark_handed_back(self, reason: str) -> None:
        """The backend gave the vehicle back by itself (e.g. a hand-back asked by the safety layer)."""
        with self.lock:
            self._handed_back = self._handed_back or reason

    @property
    def handed_back(self) -> str:
        """Why the vehicle was handed back ('' while it was not)."""
        return self._handed_back

    @contextlib.contextmanager
    def paused(self) -> Iterator[None]:
        """A blocking action of the backend's own: no sending and no dead-man meanwhile."""
        with self.lock:
            self._paused += 1
        try:
            yield
        finally:
            with self.lock:
                self._paused -= 1
                self._cmd_t = time.monotonic()

    @contextlib.contextmanager
    def holding(self) -> Iterator[None]:
        """The backend waits on the autopilot while setpoints must keep flowing (PX4 enters OFFBOARD only with a
        live stream): sending goes on, the dead-man does not count meanwhile."""
        with self.lock:
            self._holding += 1
        try:
            yield
        finally:
            with self.lock:
                self._holding -= 1
                self._cmd_t = time.monotonic()

    def current(self, now: Optional[float] = None) -> VelocityCommand:
        """The command in force: the caller's while fresh, else zero."""
        now = time.monotonic() if now is None else now
        with self.lock:
            return self._cmd if now - self._cmd_t <= self.command_timeout_s else VelocityCommand.zero()

    # --- the thread ----------------------------------------------------------------------------------------

    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name=f"{self.name}-keepalive", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._thread = None

    def _loop(self) -> None:
        while not self._stop.wait(self.period_s):
            try:
                self._tick(time.monotonic())
            except Exception:  # the keep-alive must keep watching
                log.exception("%s: keep-alive step failed", self.name)

    def _tick(self, now: float) -> None:
        if self._housekeeping is not None:
            self._housekeeping(now)
        hung = None
        with self.lock:
            if self._paused or self._handed_back or not self._active():
                return
            silent_s = now - self._cmd_t
            if silent_s > self.hang_timeout_s and not self._holding:
                hung = (f"dead-man: no command from tnr-air's loop for {silent_s:.1f} s "
                        f"(hang_timeout_s {self.hang_timeout_s:.1f} s)")
                self._handed_back = hung
            else:
                self._send(self._cmd if silent_s <= self.command_timeout_s else VelocityCommand.zero())
        if hung is not None:
            log.error("%s: %s; handing the vehicle back", self.name, hung)
            try:
                self._hand_back(hung)
            except Exception:
                log.exception("%s: handing the vehicle back failed", self.name)
