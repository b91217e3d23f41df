"""A "latest value" slot between the flight loop and the console server.

The loop overwrites the value (never waits, never queues); readers take whatever is newest and skip what
they missed. A version number tells a reader whether anything changed since it last looked.

One writer (the flight loop). The version and the value live in one tuple that is replaced in a single
assignment, which is atomic in CPython: no lock, so the writer can never wait on a reader.
"""

from __future__ import annotations

from typing import Generic, Optional, TypeVar

T = TypeVar("T")


class LatestSlot(Generic[T]):
    def __init__(self):
        self._cell: tuple[int, Optional[T]] = (0, None)

    def publish(self, value: T) -> int:
        version = self._cell[0] + 1
        self._cell = (version, value)
        return version

    def latest(self) -> tuple[int, Optional[T]]:
        """(version, value); version 0 means nothing was published yet."""
        return self._cell

    @property
    def version(self) -> int:
        return self._cell[0]
