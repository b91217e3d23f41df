"""Progress on stderr: bars (tqdm), quiet when the output is not a terminal unless asked, and a wait told while it
lasts (`WaitLine`)."""

from __future__ import annotations

import logging
import sys
import time
from typing import Iterable, Optional


def bar(items: Iterable, desc: str, total: int | None = None) -> Iterable:
    from tqdm import tqdm

    return tqdm(items, desc=desc, total=total, file=sys.stderr, leave=False, dynamic_ncols=True,
                disable=None if not sys.stderr.isatty() else False)


class WaitLine:
    """A wait told while it lasts, updated rather than repeated: on a terminal one stderr line rewritten in place;
    elsewhere (a service's journal, a pipe) a log line when it starts and then every `every_s`."""

    def __init__(self, logger: logging.Logger, every_s: float = 10.0):
        self._log = logger
        self._every_s = every_s
        self._tty = sys.stderr.isatty()
        self._shown = ""  # what the terminal line shows now
        self._logged_t: Optional[float] = None

    def update(self, text: str) -> None:
        if self._tty:
            if text != self._shown:
                sys.stderr.write("\r" + text.ljust(len(self._shown)))
                sys.stderr.flush()
                self._shown = text
            return
        now = time.monotonic()
        if self._logged_t is None or now - self._logged_t >= self._every_s:
            self._logged_t = now
            self._log.info("%s", text)

    def end(self, text: str, level: int = logging.INFO) -> None:
        """The wait is over: `text` says how it ended (always logged)."""
        if self._shown:
            sys.stderr.write("\n")
            sys.stderr.flush()
            self._shown = ""
        self._log.log(level, "%s", text)
