"""Pilot requests from the console (LAND, PILOT TAKES OVER, RETURN), handed to the flight loop.

The web server thread files a request; the teach or repeat loop reads `pending()` once per step and acts on it
through its own stop path (the same one a safety decision or the pilot's own "land" takes), then reports what
it did with `done()`. Nothing here touches the vehicle.
"""

from __future__ import annotations

import enum
import threading
import time
from dataclasses import dataclass
from typing import Optional


class PilotRequest(str, enum.Enum):
    LAND = "land"
    TAKE_OVER = "take_over"  # hover once, then stop commanding: the pilot flies
    RETURN = "return"  # repeat: turn back and fly the route to its start


# a request replaces a pending one only if it ranks at least as high: the pilot's hands win, then landing
_RANK = {PilotRequest.RETURN: 0, PilotRequest.LAND: 1, PilotRequest.TAKE_OVER: 2}


@dataclass(frozen=True)
class RequestOutcome:
    request: PilotRequest
    outcome: str  # what the vehicle did, in words
    wall_s: float  # time.time() when the loop reported it


class PilotRequests:
    """Thread-safe: `request()` from any thread, `pending()` and `done()` from the flight loop."""

    def __init__(self):
        self._lock = threading.Lock()
        self._pending: Optional[PilotRequest] = None
        self._outcomes: list[RequestOutcome] = []

    def request(self, kind: PilotRequest | str) -> PilotRequest:
        """File a request; TAKE_OVER supersedes LAND, which supersedes RETURN (the pilot's hands win, as in the
        safety layer)."""
        try:
            kind = PilotRequest(kind)
        except ValueError:
            raise ValueError(f"unknown pilot request {kind!r}; expected one of "
                             f"{', '.join(r.value for r in PilotRequest)}") from None
        with self._lock:
            if self._pending is None or _RANK[kind] >= _RANK[self._pending]:
                self._pending = kind
            return self._pending

    def pending(self) -> Optional[PilotRequest]:
        """The request the loop has to act on this step (it stays pending until `done()`)."""
        return self._pending  # one attribute read: atomic, no lock on the loop's path

    def done(self, kind: PilotRequest | str, outcome: str) -> None:
        """The loop acted on `kind`; `outcome` says what the vehicle did."""
        kind = PilotRequest(kind)
        with self._lock:
            if self._pending is kind:
                self._pending = None
            self._outcomes.append(RequestOutcome(kind, outcome, time.time()))

    def outcomes(self) -> list[RequestOutcome]:
        with self._lock:
            return list(self._outcomes)
