"""Extraction time per image for every backend at 336x336 and 640x480 on 2 CPU threads.

    python bench/features.py [--repeats N] [--d2net-weights d2_tf.pth]
"""

import argparse

import _common  # noqa: F401  (sets OMP_WAIT_POLICY before torch loads)
import cv2
import skimage.data

from tnr_air.config import FeaturesConfig
from tnr_air.features import create_extractor
from tnr_air.table import format_table


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--d2net-weights", help="d2_tf.pth; without it D2-Net runs on generated weights (same cost)")
    args = ap.parse_args()
    _common.set_threads(args.threads)
    photo = skimage.data.astronaut()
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
                                 working_height=h, max_keypoints=1024,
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
