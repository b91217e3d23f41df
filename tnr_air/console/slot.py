"""A "latest value" slot between the flight loop and the console server.

The loop overwrites the value (never waits, never queues); readers take whatever is newest and skip what
they missed. A version number tells a reader whether anything changed since it last looked.
"""

from __future__ import annotations

import threading
from typing import Callable, Generic, Optional, TypeVar

T = TypeVar("T")


class LatestSlot(Generic[T]):
    def __init__(self):
        self._lock = threading.Lock()  # held for two assignments only: the writer never waits noticeably
        self._value: Optional[T] = None
        self._version = 0
        self._on_change: Optional[Callable[[], None]] = None

    def publish(self, value: T) -> int:
        with self._lock:
            self._value = value
            self._version += 1
            version = self._version
        notify = self._on_change
        if notify is not None:
            notify()
        return version

    def latest(self) -> tuple[int, Optional[T]]:
        """(version, value); version 0 means nothing was published yet."""
        with self._lock:
            return self._version, self._value

    def on_change(self, notify: Optional[Callable[[], None]]) -> None:
        """`notify()` runs in the publisher's thread after each publish; it must be cheap and non-blocking."""
        self._on_change = notify
