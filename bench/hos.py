"""Histogram-of-shifts time for K = 1, 10, 50 candidates at 512 and 1024 keypoints (2 CPU threads).

    python bench/hos.py
"""

import argparse

import _common  # noqa: F401
import numpy as np

from tnr_air.config import HosConfig
from tnr_air.features import Features
from tnr_air.table import format_table
from tnr_air.vpr.hos import HistogramOfShifts, PaddedFeatures


def features(rng, n, dim=64):
    d = rng.normal(size=(n, dim)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return Features(rng.uniform(0, 336, (n, 2)).astype(np.float32), d, rng.uniform(0, 1, n).astype(np.float32),
                    (336, 336))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    _common.set_threads(args.threads)
    rng = np.random.default_rng(0)
    rows = []
    # the default matmul is `auto`: bfloat16 where the CPU has it natively (AMX/AVX512-BF16), else float32
    for precision, neighbours in (("bfloat16", 2), ("float32", 2), ("bfloat16", 1), ("float32", 1)):
        hos = HistogramOfShifts(HosConfig(precision=precision, neighbours=neighbours))
        for n in (512, 1024):
            query = features(rng, n)
            for k in (1, 10, 50):
                refs = PaddedFeatures.stack([features(rng, n) for _ in range(k)])
                ms = _common.time_ms(lambda: hos.compare(query, refs), repeats=15 if k < 50 else 5)
                rows.append({"precision": precision, "neighbours": "2 nearest" if neighbours == 2 else "mutual",
                             "keypoints": n, "K": k, "ms": ms, "ms_per_pair": ms / k})
    print(f"Histogram of shifts, median ms per call (padded references prepared once); {args.threads} threads; "
          f"{_common.machine()}")
    print(format_table(rows, [("precision", "matmul", None), ("neighbours", "matches", None),
                              ("keypoints", "keypoints", None), ("K", "K", None),
                              ("ms", "ms/call", ".1f"), ("ms_per_pair", "ms/pair", ".2f")]))


if __name__ == "__main__":
    main()
