"""What every stand-in shares: its threads, started together and stopped together, and a lifetime that ends
them by itself, so that a test that forgets to stop one leaves nothing running for long."""

from __future__ import annotations

import threading
import time
from typing import Callable


class StandIn:
    def __init__(self, name: str, loops: list[Callable[[], None]], max_lifetime_s: float):
        self.max_lifetime_s = max_lifetime_s
        self._stop = threading.Event()
        self._boot_t = time.monotonic()
        self._threads = [threading.Thread(target=f, name=f"{name}-{f.__name__}", daemon=True) for f in loops]

    def start(self):
        self._boot_t = time.monotonic()
        for t in self._threads:
            t.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            if t.is_alive() and t is not threading.current_thread():
                t.join(timeout=2.0)
        self._close()

    def _close(self) -> None:
        """Release the stand-in's sockets (after its threads have ended)."""

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _alive(self) -> bool:
        return not self._stop.is_set() and time.monotonic() - self._boot_t < self.max_lifetime_s
