"""The exit statuses of every `tnr-air` command, one table, so that scripts can tell the outcomes apart.

    0    success: the route was taught, the repeat reached the end of the route (whatever the end action), the
         demo completed every case, every preflight step passed
    1    the job ran and did not succeed: a repeat stopped short (localisation lost, geofence, low battery, stale
         camera: the safety layer landed, hovered or handed back), a teach recorded fewer than 2 nodes, a
         preflight step failed, a demo case did not complete
    2    bad input, nothing flown: arguments, config, route, weights, data
    3    the vehicle refused or failed: no connection, arming, takeoff or landing refused, link lost
    4    the pilot took over (RC mode switch, or the console's PILOT TAKES OVER): tnr-air stopped commanding
    128+N  stopped by signal N after landing or handing back: 130 Ctrl-C (SIGINT), 143 SIGTERM, 129 SIGHUP
"""

from __future__ import annotations

import enum


class Exit(enum.IntEnum):
    OK = 0
    FAILED = 1
    USAGE = 2
    VEHICLE = 3
    PILOT = 4


def for_signal(signum: int) -> int:
    """The shell's convention for a process stopped by a signal."""
    return 128 + int(signum)

