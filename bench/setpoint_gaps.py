"""Gaps between the setpoints a MAVLink autopilot receives while tnr-air's loop works at full load.

A real teach flight runs in its own process (tests/fault_flight.py: the teach loop, XFeat on every frame, the
route written node by node, and the real pymavlink or MAVSDK backend with its keep-alive) against the PX4 or
ArduPilot stand-in on 127.0.0.1, with `--load N` busy processes beside it (default 2: both cores taken). The
stand-in notes when each setpoint arrives; PX4 leaves OFFBOARD after COM_OF_LOSS_T (1 s) without one.

    python bench/setpoint_gaps.py [--seconds 20] [--load 2]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from tempfile import TemporaryDirectory

import _common
import numpy as np
from faults import SCRIPT, free_port

from tnr_air.standins.flight import PeerUav
from tnr_air.standins.mavlink_peer import MavlinkPeer
from tnr_air.table import format_table
from tnr_air.vehicles.base import wait_until

BACKENDS = [("mavlink", "px4"), ("mavlink", "ardupilot"), ("mavsdk", "px4")]


def gaps(backend: str, flavour: str, seconds: float, tmp: Path) -> dict:
    port = free_port()
    peer = MavlinkPeer(flavour, f"udpout:127.0.0.1:{port}", climb_m_s=3.0, land_m_s=3.0,
                       uav=PeerUav(flavour, max_vertical_m_s=3.0)).start()
    connect = f"udpin://127.0.0.1:{port}" if backend == "mavsdk" else f"udpin:127.0.0.1:{port}"
    route = tmp / f"{backend}-{flavour}-{time.monotonic_ns()}.db"
    log = open(tmp / "flight.log", "a")
    proc = subprocess.Popen([sys.executable, str(SCRIPT), backend, connect, str(route), "--max-seconds",
                             str(seconds + 60)], stdout=subprocess.PIPE, stderr=log, text=True,
                            env={**os.environ, "OMP_WAIT_POLICY": "PASSIVE"})
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(x.strip() for x in proc.stdout), daemon=True).start()
    try:
        if not wait_until(lambda: any(x.startswith("flying") for x in lines), 120.0, 0.05):
            raise RuntimeError(f"{backend}/{flavour}: the flight did not start")
        t0 = time.monotonic()
        wait_until(lambda: proc.poll() is not None, seconds, 0.2)  # the flight flies on meanwhile
        t1 = time.monotonic()
        stamps = np.array([t for t in list(peer.setpoint_times) if t0 <= t <= t1])
    finally:
        proc.kill()
        proc.wait()
        peer.stop()
        log.close()
    d = np.diff(stamps)
    return {"backend": f"{backend} ({flavour})", "setpoints": len(stamps), "rate_hz": len(stamps) / (t1 - t0),
            "median_s": float(np.median(d)), "p99_s": float(np.percentile(d, 99)), "max_s": float(d.max()),
            "over_0.3": int((d > 0.3).sum())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=20.0, help="seconds measured per backend")
    ap.add_argument("--load", type=int, default=2, help="busy processes beside the flight")
    args = ap.parse_args()
    load_before = _common.load_average()
    rows = []
    with TemporaryDirectory() as tmp, _common.BusyLoad(args.load):
        for backend, flavour in BACKENDS:
            rows.append(gaps(backend, flavour, args.seconds, Path(tmp)))
    print(f"Gaps between setpoints received during a teach flight, {args.seconds:.0f} s per backend, "
          f"{args.load} busy processes beside it; load average before: {load_before}; {_common.machine()}")
    print(format_table(rows, [("backend", "backend", None), ("setpoints", "setpoints", None),
                              ("rate_hz", "rate Hz", ".1f"), ("median_s", "median gap s", ".3f"),
                              ("p99_s", "p99 gap s", ".3f"), ("max_s", "max gap s", ".3f"),
                              ("over_0.3", "gaps > 0.3 s", None)]))


if __name__ == "__main__":
    main()
