"""Time per stage of one repeat step (extraction, recognition, filter, lateral offset, control) in a simulated
repeat.

    python bench/repeat_step.py
Runs the short demo route at the default working resolution and at the paper's 336 x 336.
"""

import argparse
import dataclasses
import tempfile
from pathlib import Path

import _common  # noqa: F401
import numpy as np

from tnr_air.config import replace
from tnr_air.demo import RepeatCase, repeat_case, sim_config, teach_route
from tnr_air.sim.scenario import load_scenario
from tnr_air.table import format_table


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="default")
    args = ap.parse_args()
    _common.set_threads(2)
    sc = load_scenario(args.scenario)
    sc = dataclasses.replace(sc, route=sc.route[:3], control_period_s=0.1)
    base = sim_config(sc)
    rows = []
    for label, feats in (("default (352x288)", base.features),
                         ("336x336", replace(base.features, keep_aspect=False, working_width=336,
                                             working_height=336))):
        cfg = replace(base, features=feats)
        with tempfile.TemporaryDirectory() as d:
            route = Path(d) / "route.db"
            xy, _ = teach_route(sc, cfg, route)
            stages: dict[str, list] = {}

            def collect(info):
                if "extract" in info.stage_ms:  # steps that processed a new frame
                    for k, v in info.stage_ms.items():
                        stages.setdefault(k, []).append(v)
                    stages.setdefault("total", []).append(sum(info.stage_ms.values()))

            repeat_case(sc, cfg, route, xy, RepeatCase("normal start"), on_step=collect)
        for k, v in stages.items():
            a = np.array(v[5:])  # skip warm-up
            rows.append({"config": label, "stage": k, "median_ms": float(np.median(a)),
                         "p95_ms": float(np.percentile(a, 95)), "frames": len(a)})
    print(f"Repeat step, ms per frame (stage 1 runs only while not tracking); {_common.machine()}")
    print(format_table(rows, [("config", "working size", None), ("stage", "stage", None),
                              ("median_ms", "median ms", ".1f"), ("p95_ms", "p95 ms", ".1f"),
                              ("frames", "frames", None)]))


if __name__ == "__main__":
    main()
