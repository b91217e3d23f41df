"""Particle filter cost per frame against route length (tnr_air.localize).

Routes of 100 to 100,000 nodes (1 m apart); a vehicle flies along at up to 0.25 m per frame with noisy odometry and
synthetic place-recognition scores peaked at the true node (4 times the nodes' impostor level there). Each row
times predict() + update() + estimate() + candidate_nodes(), the filter's whole work per frame (not the making of
the scores), in two regimes:
- tracking: the scores of the candidate_nodes() the filter asks for (at most candidate_max_nodes);
- global: the top-10 of a stage-1 search over the route (the true neighbourhood and random distractors), as
  while INITIALISING or LOST.
The filter's tracking cost must not grow with the route (no per-frame work is O(route)); "error" is the mean
distance error over the timed tracking frames.

    python bench/localize.py                  # a few seconds on a laptop CPU
    python bench/localize.py --particles 2000 --frames 500
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from tnr_air.config import LocalizeConfig
from tnr_air.localize import LocalizationMode, ParticleFilter

MAX_STEP_M = 0.25  # distance flown per frame (less on short routes, so the timed frames stay on the route)
IMPOSTOR_LEVEL = 0.3  # every node's impostor level: unrelated images score about this


def scores_near(d: np.ndarray, true_m: float, nodes, rng: np.random.Generator) -> dict[int, float]:
    """HoS-like similarities: about the impostor level away from the vehicle, 4 times it at the true node (a
    place that stands out, as by day: the filter's absolute confidence then lets it track)."""
    nodes = np.asarray(nodes, int)
    s = IMPOSTOR_LEVEL * (1.0 + 3.0 * np.exp(-0.5 * (d[nodes] - true_m) ** 2) + rng.uniform(-0.2, 0.2, nodes.size))
    return {int(i): float(v) for i, v in zip(nodes, s)}


def top_k(d: np.ndarray, true_m: float, rng: np.random.Generator, k: int = 10, distractors: int = 4) -> list[int]:
    j = int(np.searchsorted(d, true_m))
    near = list(range(max(0, j - (k - distractors) // 2), min(d.size, j + (k - distractors + 1) // 2)))
    return near + [int(i) for i in rng.integers(0, d.size, distractors)]


def run(n_nodes: int, cfg: LocalizeConfig, frames: int, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    d = np.arange(n_nodes, dtype=float)
    t0 = time.perf_counter()
    pf = ParticleFilter(d, cfg, np.random.default_rng(seed + 1), impostor_levels=np.full(n_nodes, IMPOSTOR_LEVEL))
    build_ms = (time.perf_counter() - t0) * 1e3
    settle = 50
    step_m = min(MAX_STEP_M, 0.9 * float(d[-1]) / (2 * frames + settle))
    true_m = 0.05 * float(d[-1])

    def frame(global_search: bool) -> tuple[float, float, int]:
        """One frame; returns the filter's time (s), its error (m) and the number of nodes scored."""
        nonlocal true_m
        true_m += step_m
        cands = pf.candidate_nodes()
        nodes = top_k(d, true_m, rng) if global_search or cands is None else cands
        scores = scores_near(d, true_m, nodes, rng)  # made outside the timing: only the filter is timed
        odometry_m = step_m * (1 + rng.normal(0, 0.05))
        t0 = time.perf_counter()
        pf.predict(odometry_m)
        pf.update(scores)
        est = pf.estimate()
        pf.candidate_nodes()
        return time.perf_counter() - t0, abs(est.distance_m - true_m), len(nodes)

    global_s = [frame(global_search=True)[0] for _ in range(frames)]  # from the uniform start
    for _ in range(settle):
        frame(global_search=False)
    tracking = pf.mode is LocalizationMode.TRACKING
    timed = [frame(global_search=False) for _ in range(frames)]
    track_s = [t for t, _, _ in timed]
    return dict(nodes=n_nodes, build_ms=build_ms, global_ms=1e3 * float(np.mean(global_s)),
                track_ms=1e3 * float(np.mean(track_s)), track_p95_ms=1e3 * float(np.percentile(track_s, 95)),
                error_m=float(np.mean([e for _, e, _ in timed])), candidates=max(n for _, _, n in timed),
                tracking=tracking)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--particles", type=int, default=LocalizeConfig().particles)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--nodes", type=int, nargs="+", default=[100, 1_000, 10_000, 100_000])
    args = ap.parse_args()
    cfg = LocalizeConfig(particles=args.particles)
    print(f"{args.particles} particles, {args.frames} timed frames per regime, nodes 1 m apart\n")
    header = (f"{'nodes':>8} {'build ms':>9} {'global ms/frame':>16} {'tracking ms/frame':>18} {'p95 ms':>7} "
              f"{'candidates':>11} {'error m':>8}")
    print(header)
    print("-" * len(header))
    for n in args.nodes:
        r = run(n, cfg, args.frames)
        note = "" if r["tracking"] else "  (not tracking)"
        print(f"{r['nodes']:>8} {r['build_ms']:>9.2f} {r['global_ms']:>16.3f} {r['track_ms']:>18.3f} "
              f"{r['track_p95_ms']:>7.3f} {r['candidates']:>11} {r['error_m']:>8.3f}{note}")
    print("\nms/frame: predict + update + estimate + candidate_nodes (the scores are made outside the timing);\n"
          "global: a top-10 over the route per frame, from the uniform start; candidates: most nodes scored per\n"
          "tracking frame; error: mean distance error while tracking.")


if __name__ == "__main__":
    main()
