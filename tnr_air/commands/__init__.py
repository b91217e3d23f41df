"""Subcommands of the `tnr-air` CLI, one module each."""

from __future__ import annotations

import argparse
import math


def positive_seconds(text: str) -> float:
    """An argparse type for a time limit: a number of seconds above zero (a limit of -3 s or 0 s is a typo)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"{text} s: a time limit must be a number of seconds above 0")
    return value
