"""How fast each backend's vehicle is handed back when tnr-air's loop hangs, or left alone when tnr-air dies.

A real teach flight runs in its own process (tests/fault_flight.py: the teach loop and a real backend, djitellopy,
pymavlink or MAVSDK, against a stand-in on 127.0.0.1); its pilot input then blocks (a hung loop), or the process
is killed. Measured on the stand-in, per backend and fault: how long until the vehicle sees the last command,
and until its own failsafe (or tnr-air's hand-back) acts.

    python bench/faults.py [--runs 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path
from tempfile import TemporaryDirectory

import _common

from tnr_air.standins.flight import PeerUav
from tnr_air.standins.mavlink_peer import MavlinkPeer
from tnr_air.standins.tello_peer import TelloPeer
from tnr_air.table import format_table
from tnr_air.vehicles.base import wait_until

SCRIPT = Path(__file__).resolve().parents[1] / "tests" / "fault_flight.py"
BACKENDS = [("tello", None), ("mavlink", "ardupilot"), ("mavlink", "px4"), ("mavsdk", "px4")]


def free_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def fly(backend: str, flavour, fault: str, tmp: Path) -> dict:
    args = []
    if backend == "tello":
        state, video = free_port(), free_port()
        peer = TelloPeer(client_state_port=state, client_video_port=video, climb_m_s=2.0, auto_land_s=15.0,
                         uav=PeerUav("tello", max_vertical_m_s=2.0)).start()
        connect = f"127.0.0.1:{peer.address[1]}"
        args = ["--state-port", state, "--video-port", video]
    else:
        port = free_port()
        peer = MavlinkPeer(flavour, f"udpout:127.0.0.1:{port}", climb_m_s=3.0, land_m_s=3.0,
                           uav=PeerUav(flavour, max_vertical_m_s=3.0)).start()
        connect = f"udpin://127.0.0.1:{port}" if backend == "mavsdk" else f"udpin:127.0.0.1:{port}"
    if fault == "hang":
        args += ["--hang-after", 2.0]
    env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE"}
    log = open(tmp / "flight.log", "a")  # the flight's own log, for a run that goes wrong
    route = tmp / f"{backend}-{flavour}-{fault}-{time.monotonic_ns()}.db"  # a route is never overwritten
    proc = subprocess.Popen([sys.executable, str(SCRIPT), backend, connect, str(route), *map(str, args)],
                            stdout=subprocess.PIPE, stderr=log, text=True, env=env)
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(x.strip() for x in proc.stdout), daemon=True).start()
    count = (lambda: len(peer.rc_history)) if backend == "tello" else (lambda: peer.received_setpoints)
    try:
        word = "hanging" if fault == "hang" else "flying"
        if not wait_until(lambda: any(x.startswith(word) for x in lines), 90.0, 0.05):
            log.flush()
            raise RuntimeError(f"{backend}/{flavour}: the flight did not start:\n"
                               + (tmp / "flight.log").read_text()[-2000:])
        t0 = float(next(x for x in lines if x.startswith(word)).split()[1])
        if fault == "kill":
            time.sleep(max(0.0, t0 + 1.0 - time.monotonic()))
            t0 = time.monotonic()
            proc.kill()
        # the last command the vehicle received, and its reaction
        last_n, last_t = count(), time.monotonic()
        reaction_t = None
        deadline = t0 + 20.0
        while time.monotonic() < deadline and reaction_t is None:
            n = count()
            if n != last_n:
                last_n, last_t = n, time.monotonic()
            if backend == "tello":
                done = "land" in peer.commands[-3:] or not peer.flying
            elif flavour == "px4":
                done = peer.mode != "OFFBOARD"
            else:
                done = peer.mode == "LAND" if fault == "hang" else \
                    time.monotonic() - last_t > peer.params["GUID_TIMEOUT"]
            if done:
                reaction_t = time.monotonic()
            time.sleep(0.02)
        return {"backend": f"{backend} ({flavour or 'tello'})", "fault": fault,
                "last_command_s": last_t - t0, "reaction_s": (reaction_t - t0) if reaction_t else float("nan"),
                "reaction": {("tello", "hang"): "land", ("tello", "kill"): "lands itself after 15 s"}.get(
                    (backend, fault)) or ("offboard-loss failsafe" if flavour == "px4" else
                                          ("LAND" if fault == "hang" else "stops after GUID_TIMEOUT, holds"))}
    finally:
        if proc.poll() is None:
            proc.kill()
        peer.stop()
        log.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    rows = []
    with TemporaryDirectory() as tmp:
        for backend, flavour in BACKENDS:
            for fault in ("hang", "kill"):
                if backend == "tello" and fault == "kill":
                    continue  # the Tello's own 15 s timeout is not ours to measure
                runs = [fly(backend, flavour, fault, Path(tmp)) for _ in range(args.runs)]
                rows.append({**runs[0], "last_command_s": statistics.median(r["last_command_s"] for r in runs),
                             "reaction_s": statistics.median(r["reaction_s"] for r in runs), "runs": len(runs)})
    print(f"Hung loop (pilot input blocks) and killed process, seconds from the fault; median of {args.runs} runs; "
          f"{_common.machine()}")
    print(format_table(rows, [("backend", "backend", None), ("fault", "fault", None),
                              ("last_command_s", "last command s", ".2f"), ("reaction_s", "vehicle reacts s", ".2f"),
                              ("reaction", "reaction", None), ("runs", "runs", None)]))


if __name__ == "__main__":
    main()
