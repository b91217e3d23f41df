"""Extraction time per image: XFeat ours (ONNX Runtime, and torch as before) against stock kornia XFeat,
interleaved in one run; then every backend at 336x336 and 640x480.

    python bench/features.py [--threads N] [--repeats N] [--load N] [--xfeat-only] [--d2net-weights d2_tf.pth]
"""

import argparse
import dataclasses
import time

import _common  # noqa: F401  (sets OMP_WAIT_POLICY before torch loads)
import cv2
import numpy as np
import skimage.data

from tnr_air.config import FeaturesConfig
from tnr_air.features import create_extractor
from tnr_air.table import format_table


def xfeat_interleaved(photo, threads: int, repeats: int) -> list[dict]:
    """Ours on ONNX Runtime, ours on torch (the extractor before ONNX Runtime) and kornia's own
    `XFeat.detectAndCompute`, one call of each in turn, `repeats` rounds: the same load for all three."""
    import torch

    rows = []
    for w, h in [(352, 288), (640, 480)]:
        img = cv2.resize(photo, (w, h))
        cfg = FeaturesConfig(extractor="xfeat", keep_aspect=False, working_width=w, working_height=h,
                             max_keypoints=1024, threads=threads)
        ours = create_extractor(cfg)
        before = create_extractor(dataclasses.replace(cfg, runtime="torch"))
        stock = before.model  # kornia's XFeat with the same weights
        x = torch.from_numpy(img).permute(2, 0, 1)[None].float() / 255.0

        def kornia_xfeat():
            with torch.inference_mode():
                stock.detectAndCompute(x, top_k=1024)

        calls = {f"xfeat, ours ({ours.runtime})": lambda: ours.extract(img),
                 "xfeat, ours (torch, before)": lambda: before.extract(img),
                 "kornia XFeat.detectAndCompute": kornia_xfeat}
        times: dict[str, list] = {k: [] for k in calls}
        for f in calls.values():
            f(), f()
        for _ in range(repeats):
            for k, f in calls.items():
                t0 = time.perf_counter()
                f()
                times[k].append(1e3 * (time.perf_counter() - t0))
        ref = float(np.median(times["xfeat, ours (torch, before)"]))
        for k, v in times.items():
            rows.append({"backend": k, "size": f"{w}x{h}", "ms": float(np.median(v)),
                         "p95": float(np.percentile(v, 95)), "speedup": ref / float(np.median(v))})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--load", type=int, default=0, help="busy processes beside it")
    ap.add_argument("--xfeat-only", action="store_true", help="only the interleaved XFeat comparison")
    ap.add_argument("--d2net-weights", help="d2_tf.pth; without it D2-Net runs on generated weights (same cost)")
    args = ap.parse_args()
    _common.set_threads(args.threads)
    photo = skimage.data.astronaut()
    load_before = _common.load_average()
    with _common.BusyLoad(args.load):
        rows = xfeat_interleaved(photo, args.threads, max(args.repeats, 30))
    print(f"XFeat extraction, interleaved, ms per image; {args.threads} threads, {args.load} busy processes beside it; "
          f"load average before: {load_before}; {_common.machine()}")
    print(format_table(rows, [("backend", "extractor", None), ("size", "size", None), ("ms", "median ms", ".1f"),
                              ("p95", "p95 ms", ".1f"), ("speedup", "vs ours before", ".2f")]))
    if args.xfeat_only:
        return
    backends = [("xfeat", None), ("aliked", "t16"), ("aliked", "n16"), ("sift", None), ("orb", None), ("d2net", None)]
    weights = args.d2net_weights
    if weights is None:
        import tempfile

        import torch

        from tnr_air.features.d2net import expected_state_shapes

        weights = tempfile.mktemp(suffix=".pth")
        torch.save({"model": {k: torch.randn(shape) * 0.05 for k, shape in expected_state_shapes().items()}},
                   weights)
    rows = []
    for w, h in [(336, 336), (640, 480)]:
        img = cv2.resize(photo, (w, h))
        for name, variant in backends:
            cfg = FeaturesConfig(extractor=name, variant=variant, keep_aspect=False, working_width=w,
                                 working_height=h, max_keypoints=1024, threads=args.threads,
                                 weights=weights if name == "d2net" else None)
            ext = create_extractor(cfg)
            reps = max(3, args.repeats // (10 if name == "d2net" else 1))
            ms = _common.time_ms(lambda: ext.extract(img), repeats=reps, warmup=2)
            rows.append({"backend": name + (f"-{variant}" if variant else ""), "size": f"{w}x{h}",
                         "ms": ms, "keypoints": len(ext.extract(img))})
            print(f"  {rows[-1]['backend']} {rows[-1]['size']}: {ms:.1f} ms", flush=True)
    print(f"\nExtraction, median ms per image, {args.threads} threads; {_common.machine()}")
    print(format_table(rows, [("backend", "backend", None), ("size", "size", None), ("ms", "ms/image", ".1f"),
                              ("keypoints", "keypoints", None)]))


if __name__ == "__main__":
    main()
