"""SIGTERM and SIGHUP are a Ctrl-C: a service manager stopping tnr-air, or a closed terminal, gets the same
landing or hand-back, and the same clean close of the route and the flight log, as a pilot's Ctrl-C.

The first of SIGINT, SIGTERM or SIGHUP raises `Interrupted` (a KeyboardInterrupt) in the main thread, where the
loops catch it and bring the vehicle to rest; later ones are only logged, so that a second signal cannot cut the
landing short (SIGKILL still ends the process, and then the autopilot's own failsafe acts).
"""

from __future__ import annotations

import logging
import signal
import threading

log = logging.getLogger(__name__)

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
_stopping = False


class Interrupted(KeyboardInterrupt):
    """Ctrl-C or a stop signal; `signum` says which."""

    def __init__(self, signum: int):
        self.signum = int(signum)
        super().__init__("Ctrl-C" if self.signum == signal.SIGINT else signal.Signals(self.signum).name)


def signal_number(exc: BaseException) -> int:
    """The signal behind a KeyboardInterrupt (a plain one is a Ctrl-C)."""
    return getattr(exc, "signum", int(signal.SIGINT))


def _on_signal(signum, _frame) -> None:
    global _stopping
    name = signal.Signals(signum).name
    if _stopping:
        log.warning("%s: already stopping; the landing or hand-back finishes first (SIGKILL ends the process)",
                    name)
        return
    _stopping = True
    log.warning("%s: stopping as on Ctrl-C", name)
    raise Interrupted(signum)


def stop_on_signals() -> None:
    """Install the handlers (main thread only; elsewhere nothing happens)."""
    if threading.current_thread() is not threading.main_thread():
        return
    for sig in STOP_SIGNALS:
        signal.signal(sig, _on_signal)
