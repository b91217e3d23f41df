"""Routes that learn, in the simulator: taught in summer by day, flown in autumn and winter, beside a route that
never learns.

Each route (`default`, `curved`) is taught once in summer by day, in calm air. Then, for every seed, a fresh copy
of the taught route is flown from its start in autumn by day, in winter at dusk and in winter at night, in that
order, each repeat learning from what it sees (experiences.learn) and so flying against what the ones before it
added; and another fresh copy, which never learns, is flown in winter at night. Every repeat flies in the
closed-loop bench's wind and noisy response (bench/closed_loop.py, the seed's), with the same filter seed.
Deviation is from the true taught path, from the first tracking step on; `first fix s` is the simulated time from
the repeat's first step to its first confirmed fix; `added` the experiences the flight added to the route;
`median score` the median of its nodes' best scores against their views, which judges the flight as a whole
(experiences.flight_novelty_score).

A build whose repeat cannot learn yet flies the learning route with learning off: every repeat then matches the
summer teach only (the `learn` column says what was flown).

    python bench/experiences.py [--routes default curved] [--seeds 3] [--config PLATFORM.yaml] [--json FILE]

One repeat takes 1.5-3 minutes of wall time on the 2-core machine with other work beside it (load average about 7;
a repeat that never finds a fix ends sooner), so the default run (2 routes x 3 seeds x 4 repeats, 2 teach flights)
takes about an hour there; `--routes default --seeds 1` about 9 minutes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import time
from pathlib import Path

import _common
import numpy as np

from closed_loop import disturbed
from tnr_air.config import load_config, replace
from tnr_air.demo import RepeatCase, repeat_case, sim_config, teach_route
from tnr_air.route import RouteMap
from tnr_air.sim.scenario import load_scenario
from tnr_air.table import format_table

# (season, lighting, learns): the learning route's repeats in order, then the never-learned route's
LEARNING_FLIGHTS = (("autumn", "day"), ("winter", "dusk"), ("winter", "night"))
NEVER_LEARNED_FLIGHTS = (("winter", "night"),)


def can_learn(cfg) -> bool:
    """Whether this build's repeat learns (the `experiences.learn` switch exists)."""
    return hasattr(cfg, "experiences") and hasattr(cfg.experiences, "learn")


def with_learning(cfg, learn: bool):
    return replace(cfg, experiences=replace(cfg.experiences, learn=learn)) if can_learn(cfg) else cfg


def experience_count(route_path: Path) -> int:
    with RouteMap.open(route_path) as route:
        return len(route.experiences()) if hasattr(route, "experiences") else 0


def fly(scenario, cfg, route_path: Path, taught_xy, world, season: str, lighting: str, learn: bool,
        seed: int) -> dict:
    """One repeat from the route's start; its row."""
    first = {"t0": None, "fix": None}

    def on_step(info):
        if first["t0"] is None:
            first["t0"] = info.t_s
        if first["fix"] is None and info.confirmed:
            first["fix"] = info.t_s

    before = experience_count(route_path)
    t0 = time.monotonic()
    # the scenario says the season too, so that a learned view's conditions name the world flown (it is passed built)
    scenario = dataclasses.replace(scenario, scene=dataclasses.replace(scenario.scene, season=season))
    r = repeat_case(disturbed(scenario, seed), with_learning(cfg, learn), route_path, taught_xy,
                    RepeatCase(f"{season} {lighting}", lighting=lighting), world=world, seed=seed, on_step=on_step)
    wall = time.monotonic() - t0
    after = experience_count(route_path)
    added = r.get("experiences_added", max(0, after - before))
    fix = first["fix"] - first["t0"] if first["fix"] is not None else None
    finite = {k: r[k] if np.isfinite(r[k]) else None for k in ("mean_dev_cm", "max_dev_cm")}  # None: never tracked
    return {"route": scenario.name, "season": season, "lighting": lighting, "learn": learn, "seed": seed,
            "completed": r["completed"], **finite,
            "final_error_cm": r["final_error_cm"], "seconds_to_first_fix": fix, "experiences_added": int(added),
            "experiences": after, "median_score": r.get("learn_median_score"), "reason": r["reason"],
            "loop_hz": r["loop_hz"], "wall_s": wall}


def summary(rows: list[dict]) -> list[dict]:
    """One row per route, season, lighting and learn over the seeds."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["route"], r["season"], r["lighting"], r["learn"]), []).append(r)
    out = []
    for (route, season, lighting, learn), rs in groups.items():
        done = [r for r in rs if r["completed"]]
        maxes = [r["max_dev_cm"] for r in rs if r["max_dev_cm"] is not None]
        fixes = [r["seconds_to_first_fix"] for r in rs if r["seconds_to_first_fix"] is not None]
        out.append({"route": route, "season": season, "lighting": lighting, "learn": learn,
                    "completed": f"{len(done)}/{len(rs)}",
                    "mean_dev_cm": float(np.mean([r["mean_dev_cm"] for r in done])) if done else None,
                    "worst_max_dev_cm": float(np.max(maxes)) if maxes else None,
                    "median_first_fix_s": float(np.median(fixes)) if fixes else None,
                    "fixed": f"{len(fixes)}/{len(rs)}",
                    "experiences_added": float(np.mean([r["experiences_added"] for r in rs]))})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--routes", nargs="+", default=["default", "curved"])
    ap.add_argument("--seeds", type=int, default=3, help="seeds per route (default 3)")
    ap.add_argument("--out", type=Path, default=Path("out/experiences"))
    ap.add_argument("--config", type=Path, help="the platform config to fly with (default: the built-in defaults)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    if args.seeds < 1:
        ap.error("--seeds must be at least 1")
    _common.set_threads(2)
    rows: list[dict] = []
    t_start = time.monotonic()
    for name in args.routes:
        scenario = dataclasses.replace(load_scenario(name), control_period_s=0.1)
        cfg = sim_config(scenario, load_config(args.config) if args.config else None)
        learns = can_learn(cfg)
        if not learns:
            print("this build's repeat does not learn: the learning route flies with learning off", flush=True)
        out = args.out / name
        out.mkdir(parents=True, exist_ok=True)
        taught = out / "taught.db"
        taught_xy, info = teach_route(scenario, cfg, taught)
        print(f"{name}: taught in summer by day, {info['nodes']} nodes, {info['length_m']:.1f} m", flush=True)
        worlds = {s: dataclasses.replace(scenario, scene=dataclasses.replace(scenario.scene, season=s)).build_world()
                  for s in {s for s, _ in LEARNING_FLIGHTS + NEVER_LEARNED_FLIGHTS}}
        for seed in range(args.seeds):
            for flights, learn, copy in ((LEARNING_FLIGHTS, learns, "learning"),
                                         (NEVER_LEARNED_FLIGHTS, False, "never")):
                route_path = out / f"{copy}-{seed}.db"
                shutil.copyfile(taught, route_path)  # a closed route: the database file is all of it
                for season, lighting in flights:
                    r = fly(scenario, cfg, route_path, taught_xy, worlds[season], season, lighting, learn, seed)
                    rows.append(r)
                    fix = f"{r['seconds_to_first_fix']:.1f} s" if r["seconds_to_first_fix"] is not None else "never"
                    dev = (f"mean {r['mean_dev_cm']:.0f} cm max {r['max_dev_cm']:.0f} cm" if r["max_dev_cm"] is not None
                           else "never tracked")
                    print(f"  seed {seed} {season:6s} {lighting:5s} learn={str(learn):5s} completed={r['completed']} "
                          f"{dev}, first fix {fix}, "
                          f"+{r['experiences_added']} experiences"
                          + (f", median score {r['median_score']:.1f}" if r["median_score"] is not None else "")
                          + f" ({r['wall_s']:.0f} s)", flush=True)
            if args.json:  # after every seed: a long run cut short keeps what it measured
                args.json.write_text(json.dumps(rows, indent=2))
    print(f"\nTaught in summer by day, repeated in autumn and winter in light wind ({time.monotonic() - t_start:.0f} s "
          f"wall); {_common.machine()}")
    print(format_table(rows, [("route", "route", None), ("season", "season", None), ("lighting", "lighting", None),
                              ("learn", "learn", None), ("seed", "seed", None), ("completed", "completed", None),
                              ("mean_dev_cm", "mean dev cm", ".0f"), ("max_dev_cm", "max dev cm", ".0f"),
                              ("seconds_to_first_fix", "first fix s", ".1f"),
                              ("experiences_added", "added", None), ("experiences", "in route", None),
                              ("median_score", "median score", ".1f")]))
    print(f"\nOver {args.seeds} seeds (mean dev: over the completed flights; worst max: over the flights that tracked)")
    print(format_table(summary(rows), [
        ("route", "route", None), ("season", "season", None), ("lighting", "lighting", None),
        ("learn", "learn", None), ("completed", "completed", None), ("mean_dev_cm", "mean dev cm", ".0f"),
        ("worst_max_dev_cm", "worst max cm", ".0f"), ("fixed", "fixed", None),
        ("median_first_fix_s", "median first fix s", ".1f"), ("experiences_added", "added (mean)", ".1f")]))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
