"""What the flight log costs the repeat loop per step, for each way of getting it to the disk.

A 10 Hz flight of --seconds is written as the repeat loop writes it (its step records, a 640 x 480 camera JPEG
every 5th step, each image its own), and every `step()` call is timed: its wall time (median, p99, max: what the
loop waits), the loop thread's own CPU time for it (steady on a busy machine, where wall times are not), and the
CPU time the writer's thread spends besides, per step. Rows:
- `1 MB chunks in the loop (before)`: MCAP's default chunking, nothing on the disk until a chunk is full (a kill
  lost up to 1 MB, about 10 s of this flight);
- `flush 1 s + fsync in the loop`: the chunk closed, written and fsync'd at least once a second, in the step;
- `flush 1 s, writer thread`: the same on the writer's own thread, without fsync (survives a kill, not a power
  loss);
- `flush 1 s + fsync, writer thread (default)`.

    python bench/flightlog.py [--seconds 120] [--dir DIR]
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
import time
from pathlib import Path

import _common
import cv2
import numpy as np

from tnr_air.flightlog import FlightLogWriter
from tnr_air.repeat import StepInfo
from tnr_air.standins.scene import PanoramaScene
from tnr_air.table import format_table
from tnr_air.values import Pose, VelocityCommand

LOOP_S = 0.1


class FlushInLoop(FlightLogWriter):
    """The flush and fsync done in the loop's own step (what the writer thread avoids)."""

    def __init__(self, path):
        super().__init__(path, flush_every_s=None, sync=False)
        self._last_flush_t = -1e9

    def step(self, record, jpeg=None):
        super().step(record, jpeg)
        if record["t_s"] - self._last_flush_t >= 1.0:
            self._writer.flush()
            os.fsync(self._file.fileno())
            self._last_flush_t = record["t_s"]


VARIANTS = [("1 MB chunks in the loop (before)", FlightLogWriter, {"flush_every_s": None, "sync": False}),
            ("flush 1 s + fsync in the loop", FlushInLoop, {}),
            ("flush 1 s, writer thread", FlightLogWriter, {"sync": False}),
            ("flush 1 s + fsync, writer thread (default)", FlightLogWriter, {})]


def flight(seconds: float):
    scene = PanoramaScene(640, 480)
    for i in range(int(seconds / LOOP_S)):
        t = i * LOOP_S
        info = StepInfo(t, "tracking", 0.4 * t, 0.83, i // 8, 0.61, 4.2, -1.3,
                        VelocityCommand(forward_m_s=0.5, right_m_s=0.02, yaw_rate_rad_s=0.01), "fly",
                        ["lateral: +3 cm"], False, 5, {"extract": 18.4, "recognize": 10.2, "filter": 0.6,
                                                       "lateral": 8.1, "control": 0.5}, 81.0, 1.52, True,
                        true_pose=(0.4 * t, 0.01, -1.5, 0.0))
        jpeg = None
        if i % 5 == 0:
            image = scene(Pose(0.4 * t, 0.01 * math.sin(t), -1.5, 0.3 * math.sin(0.05 * t)))
            jpeg = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 70])[1]
        yield info.record(), None if jpeg is None else jpeg.tobytes()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=120.0, help="flight length (default 120 s, 1200 steps)")
    ap.add_argument("--dir", type=Path, help="where to write the logs (default: a temporary folder)")
    args = ap.parse_args()
    steps = list(flight(args.seconds))
    rows = []
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        for name, cls, kw in VARIANTS:
            path = Path(tmp) / "flight.mcap"
            cpu0 = time.process_time()
            log = cls(path, **kw)
            wall, cpu = [], []
            for record, jpeg in steps:
                t0, c0 = time.perf_counter(), time.thread_time()
                log.step(record, jpeg)
                wall.append(time.perf_counter() - t0)
                cpu.append(time.thread_time() - c0)
            t0 = time.perf_counter()
            log.close()
            close_ms = 1e3 * (time.perf_counter() - t0)
            writer_cpu = time.process_time() - cpu0 - sum(cpu)  # the writer thread's, and close()'s
            us = 1e6 * np.array(wall)
            rows.append({"variant": name, "median": float(np.median(us)), "p99": float(np.percentile(us, 99)),
                         "max": float(us.max()) / 1e3, "cpu": 1e6 * float(np.mean(cpu)),
                         "thread": 1e6 * writer_cpu / len(steps), "kb_s": path.stat().st_size / 1024 / args.seconds,
                         "close": close_ms})
            path.unlink()
    print(f"{_common.machine()}; {len(steps)} steps of a {args.seconds:.0f} s flight at {1 / LOOP_S:.0f} Hz, "
          f"a 640 x 480 JPEG every 5th step; logs in {args.dir or tempfile.gettempdir()}")
    print(format_table(rows, [("variant", "writer", None), ("median", "step() median us", ".0f"),
                              ("p99", "p99 us", ".0f"), ("max", "max ms", ".1f"),
                              ("cpu", "loop CPU us/step", ".0f"), ("thread", "writer thread CPU us/step", ".0f"),
                              ("kb_s", "KiB per s of flight", ".1f"), ("close", "close ms", ".1f")]))


if __name__ == "__main__":
    main()
