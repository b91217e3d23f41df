"""Kill a real teaching process with SIGKILL mid-write: the route opens cleanly and keeps every committed node."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from tnr_air.route import RouteMap
from tnr_air.route.inspection import verify

WRITER = textwrap.dedent("""
    import sys
    import numpy as np
    from tnr_air.values import Pose
    from tnr_air.route import RouteWriter
    from tnr_air.route.synthetic import synthetic_features, synthetic_image, synthetic_metadata
    from tnr_air.values import VelocityCommand

    rng = np.random.default_rng(0)
    writer = RouteWriter.create(sys.argv[1], synthetic_metadata())
    i = 0
    while True:  # teach forever; the test kills us
        for k in range(5):
            writer.add_command(i + 0.2 * k, 0.5 * i, VelocityCommand(1.0, 0, 0, 0))
        writer.add_node(distance_m=0.5 * i, time_s=float(i), pose=Pose(0.5 * i, 0, -1, 0),
                        command=VelocityCommand(1.0, 0, 0, 0), image=synthetic_image(rng),
                        features=synthetic_features(rng, 1024), global_descriptor=np.ones(64, np.float32))
        print(i, flush=True)  # node i is committed
        i += 1
""")


@pytest.mark.parametrize("kill_after_nodes", [3, 25])
def test_sigkill_mid_teach_loses_at_most_the_node_being_written(tmp_path, kill_after_nodes):
    path = tmp_path / "route.db"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]), OMP_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE, text=True, env=env)
    committed = -1
    try:
        deadline = time.monotonic() + 60
        while committed < kill_after_nodes - 1:
            line = proc.stdout.readline()
            assert line, f"writer died early with status {proc.poll()}"
            committed = int(line)
            assert time.monotonic() < deadline, "writer too slow"
        time.sleep(0.013)  # land somewhere inside a later node's write
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        for line in proc.stdout:  # nodes reported after we read, before the kill landed
            committed = int(line)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL

    report = verify(path)
    assert report.ok, report.problems
    assert any("interrupted" in n for n in report.notes)
    with RouteMap.open(path) as route:
        n = len(route)
        # every reported node is there; at most the one being written when killed is not (or is, complete)
        assert committed + 1 <= n <= committed + 2
        assert not route.complete
        for i in range(n):
            assert len(route.features(i)) == 1024
            assert route.image(i).shape == (336, 336, 3)
            assert route.node(i).distance_m == 0.5 * i
        assert len(route.commands()) == 5 * n  # each node's commands were committed with it


def test_resume_after_interruption(tmp_path):
    from tnr_air.route import RouteWriter
    from tnr_air.route.synthetic import write_synthetic_route

    path = tmp_path / "route.db"
    abandoned = write_synthetic_route(path, nodes=4, close=False)
    abandoned._conn.close()  # drop the connection without RouteWriter.close(), as a crash does
    w = RouteWriter.resume(path)
    assert len(w) == 4 and w.last_distance_m == 3.0
    import numpy as np

    from tnr_air.route.synthetic import synthetic_features, synthetic_image
    from tnr_air.values import Pose, VelocityCommand

    rng = np.random.default_rng(5)
    assert w.add_node(distance_m=w.last_distance_m + 1.0, time_s=10.0, pose=Pose(), command=VelocityCommand(),
                      image=synthetic_image(rng), features=synthetic_features(rng, 256),
                      global_descriptor=np.ones(64, np.float32)) == 4
    w.close()
    assert verify(path).ok
    with RouteMap.open(path) as route:
        assert len(route) == 5 and route.complete and route.distances[-1] == 4.0
