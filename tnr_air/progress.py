"""Progress bars on stderr (tqdm), quiet when the output is not a terminal unless asked."""

from __future__ import annotations

import sys
from typing import Iterable


def bar(items: Iterable, desc: str, total: int | None = None) -> Iterable:
    from tqdm import tqdm

    return tqdm(items, desc=desc, total=total, file=sys.stderr, leave=False, dynamic_ncols=True,
                disable=None if not sys.stderr.isatty() else False)
