"""`tnr-air demo`: teach a route in the simulator, repeat it from several starts and at night, and report.

Scenarios (all from one taught route): normal start, start 0.3 m to the side, start half-way along, the normal
start at night, and the return: from where the normal repeat ended, the route flown back to its start (tail
first). Deviation is measured on the simulator's ground truth: the horizontal distance of the repeat vehicle from
the path it flew while teaching.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from tnr_air.config import Config, load_config
from tnr_air.eval.path import PathProgress, PathRef
from tnr_air.report import demo_report
from tnr_air.route import RouteMap
from tnr_air.sim.pilot import pose_along
from tnr_air.sim.scenario import Scenario, load_scenario
from tnr_air.teach import ScriptedPilot, teach
from tnr_air.values import Pose
from tnr_air.vehicles.sim import SimVehicle

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RepeatCase:
    name: str
    along_fraction: float = 0.0
    lateral_m: float = 0.0
    lighting: str = "day"
    reverse: bool = False  # fly back to the start, from where the first case's flight ended


CONVERGED_M = 0.10  # a flight from a start off the path has converged once it is this close to the path

CASES = (RepeatCase("normal start"), RepeatCase("0.3 m shifted start", lateral_m=0.3),
         RepeatCase("start in the middle", along_fraction=0.5), RepeatCase("night", lighting="night"),
         RepeatCase("return", reverse=True))


def sim_config(scenario: Scenario, base: Optional[Config] = None) -> Config:
    """The platform config with the scenario's camera (what a real platform's config would say)."""
    cfg = base or load_config()
    kind = "ground" if scenario.vehicle.preset == "ground" else "uav"
    return dataclasses.replace(cfg, camera=scenario.camera,
                               platform=dataclasses.replace(cfg.platform, name=f"sim-{scenario.vehicle.preset}",
                                                            kind=kind))


class _RecordingPilot(ScriptedPilot):
    """The scenario's scripted pilot, recording the vehicle's true path as it flies (for evaluation only)."""

    def __init__(self, scenario: Scenario, vehicle: SimVehicle):
        super().__init__(scenario.pilot())
        self.vehicle = vehicle
        self.path: list[tuple[float, float]] = []

    def next_command(self, now_s):
        p = self.vehicle.true_pose
        self.path.append((p.x_m, p.y_m))
        return super().next_command(now_s)


def teach_route(scenario: Scenario, cfg: Config, route_path: Path, console=None) -> tuple[np.ndarray, dict]:
    """Teach the scenario's route; returns the true taught path (N, 2) and a summary. `console`: a
    tnr_air.console.LiveConsole to show the flight on (and take LAND / PILOT TAKES OVER from)."""
    route_path.unlink(missing_ok=True)
    vehicle = SimVehicle(scenario, start="teach")
    t0 = time.monotonic()
    with vehicle:
        pilot = _RecordingPilot(scenario, vehicle)
        if console is None:
            result = teach(vehicle, cfg, route_path, pilot)
        else:
            console.set_phase("teach")
            on_status, on_node = console.teach_callbacks(vehicle)
            result = teach(vehicle, cfg, route_path, pilot, on_status=on_status, on_node=on_node,
                           requests=console.requests)
    return np.array(pilot.path), {"nodes": result.nodes, "length_m": result.length_m,
                                  "wall_s": time.monotonic() - t0, "completed": result.completed}


def repeat_case(scenario: Scenario, cfg: Config, route_path: Path, taught_xy: np.ndarray, case: RepeatCase,
                log_path: Optional[Path] = None, world=None, seed: int = 0,
                on_step: Optional[Callable] = None, console=None, start: Optional[Pose] = None) -> dict:
    """Repeat the taught route from the case's start (or `start`); deviation and localisation against ground
    truth. A reverse case flies back to the route's start and is measured against it. `console`: a
    tnr_air.console.LiveConsole to show the flight on (and take LAND / PILOT TAKES OVER from)."""
    from tnr_air.repeat import repeat

    if start is None:
        start = pose_along(*scenario.taught_path(), 1.0 if case.reverse else case.along_fraction, case.lateral_m)
    lighting = dataclasses.replace(scenario.lighting, condition=case.lighting)
    sc = dataclasses.replace(scenario, lighting=lighting)
    vehicle = SimVehicle(sc, start=Pose(start.x_m, start.y_m, start.z_m, start.yaw_rad), world=world)
    ref = PathRef(taught_xy)
    progress = PathProgress(ref)
    series = {"t": [], "est_m": [], "true_m": [], "dev_m": [], "mode": [], "xy": []}

    def record(info):
        if info.true_pose is not None:
            dev = ref.project(info.true_pose[:2])[0]  # from any part of the taught path
            s_true = progress.update(info.true_pose[:2])
            series["t"].append(info.t_s)
            series["est_m"].append(info.distance_m)
            series["true_m"].append(s_true)
            series["dev_m"].append(dev)
            series["mode"].append(info.mode)
            series["xy"].append(info.true_pose[:2])
        if on_step is not None:
            on_step(info)
        if console is not None:
            console.publish(info)

    with RouteMap.open(route_path) as route, vehicle:
        if console is not None:
            console.show_route(route)
        t0 = time.monotonic()
        result = repeat(vehicle, cfg, route, log_path=log_path, on_step=record,
                        max_seconds=3.0 * scenario.route_seconds() + 30.0, rng=np.random.default_rng(seed),
                        requests=console.requests if console is not None else None, reverse=case.reverse)
        wall = time.monotonic() - t0
        final = vehicle.true_pose
        goal = ref.xy[0] if case.reverse else ref.xy[-1]
        end_err = float(np.linalg.norm(np.asarray(final.position[:2]) - goal))
    # deviation while following the route: from the first tracking step on (the start may be off the path)
    modes = series["mode"]
    first = next((i for i, m in enumerate(modes) if m == "tracking"), len(modes))
    dev = np.array(series["dev_m"][first:]) if first < len(modes) else np.array([np.nan])
    completed = bool(result.completed and end_err < 1.5)  # it got there for real, not only by its estimate
    # from a start off the path: how far along the path it flew until it was within 10 cm of it
    close = np.flatnonzero(dev < CONVERGED_M)
    along = np.array(series["true_m"][first:]) if first < len(modes) else np.array([np.nan])
    converge_m = float(abs(along[close[0]] - along[0])) if close.size else None
    return {"scenario": case.name, "method": "tnr-air", "completed": completed,
            "mean_dev_cm": float(np.mean(dev) * 100), "max_dev_cm": float(np.max(dev) * 100),
            "final_error_cm": end_err * 100, "loop_hz": result.steps / max(wall, 1e-9),
            "converge_m": converge_m, "reason": result.reason, "series": series, "final_pose": final,
            "experiences_added": result.experiences_added, "learn_median_score": result.learn_median_score}


def run_demo(out_dir: Path, scenario_name: str = "default", quick: bool = False,
             cases=CASES, progress: Callable[[str], None] = print, config_path: Optional[Path] = None,
             console=None) -> dict:
    """Teach, repeat every case, write the report; returns {'teach': ..., 'rows': [...]}. `console`: a
    LiveConsole showing each flight; after its LAND or PILOT TAKES OVER the demo flies no further case."""
    out_dir.mkdir(parents=True, exist_ok=True)
    scenario = load_scenario(scenario_name)
    if quick:  # the first straight and turn only: the test suite's end-to-end run
        scenario = dataclasses.replace(scenario, route=scenario.route[:3])
    # 10 Hz control, as a Tello's video loop: the demo then runs faster than real time on 2 CPU cores
    scenario = dataclasses.replace(scenario, control_period_s=0.1)
    cfg = sim_config(scenario, load_config(config_path) if config_path else None)
    route_path = out_dir / "route.db"
    progress(f"teaching '{scenario.name}' ({scenario.route_seconds():.0f} s of flight) ...")
    taught_xy, teach_info = teach_route(scenario, cfg, route_path, console=console)
    progress(f"  taught {teach_info['nodes']} nodes over {teach_info['length_m']:.1f} m "
             f"in {teach_info['wall_s']:.1f} s")
    world = scenario.build_world()
    rows = []
    for i, case in enumerate(cases):
        if console is not None and console.requests.outcomes():
            progress("the pilot stopped the demo from the console: no further flights")
            break
        start = None
        if case.reverse:  # back from where the first flight ended
            if not rows:
                continue
            end = rows[0]["final_pose"]  # at the taught height (the first flight may have landed)
            start = Pose(end.x_m, end.y_m, float(scenario.taught_path()[0][-1, 2]), end.yaw_rad)
        progress(f"repeat {i + 1}/{len(cases)}: {case.name} ...")
        row = repeat_case(scenario, cfg, route_path, taught_xy, case, log_path=out_dir / f"repeat_{i + 1}.mcap",
                          world=world, seed=i, console=console, start=start)
        rows.append(row)
        progress(f"  {'completed' if row['completed'] else 'NOT completed'}: mean deviation "
                 f"{row['mean_dev_cm']:.0f} cm, max {row['max_dev_cm']:.0f} cm, {row['loop_hz']:.1f} Hz"
                 f" ({row['reason']})")
    if rows:  # none when the pilot stopped the demo during teach
        demo_report(out_dir, taught_xy, rows)
    return {"teach": teach_info, "rows": rows}


def table_rows(rows: list[dict]) -> list[dict]:
    keys = ("scenario", "method", "completed", "mean_dev_cm", "max_dev_cm", "loop_hz")
    return [{k: r[k] for k in keys} for r in rows]


def write_json(rows: list[dict], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(table_rows(rows), indent=2))
