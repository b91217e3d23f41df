"""The one error type of route files; messages name the file and what is wrong with it."""

from __future__ import annotations


class RouteError(RuntimeError):
    """A route file is missing, not a route, damaged, too new, or incompatible with the configured setup."""
