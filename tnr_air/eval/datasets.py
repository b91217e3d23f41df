"""Readers for evaluation image sets.

Teach/repeat pair layout (the GRIEF layout): two directories of images; images pair up by file name; the
repeat directory holds `displacements.txt` where line k is "dx dy" for the k-th image in sorted order: a
feature at (x, y) in the teach image appears near (x + dx, y + dy) in the repeat image.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

# the file types OpenCV's imread reads (its documentation's list); any other file whose header OpenCV recognises
# counts too, so a format added by a newer OpenCV is read without a change here
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".jpe", ".png", ".bmp", ".dib", ".tif", ".tiff", ".webp", ".avif", ".jp2",
                  ".ppm", ".pgm", ".pbm", ".pnm", ".pxm", ".pfm", ".sr", ".ras", ".exr", ".hdr", ".pic", ".gif")


class DatasetError(ValueError):
    """An evaluation directory is missing, empty or inconsistent; the message names the file."""


def is_image(path: Path) -> bool:
    """An image OpenCV reads: by its suffix, or by its header (a file named otherwise)."""
    if path.suffix.lower() in IMAGE_SUFFIXES:
        return True
    try:
        return path.is_file() and bool(cv2.haveImageReader(str(path)))
    except cv2.error:
        return False


def list_images(directory: Path) -> list[Path]:
    """The images in `directory`, sorted by name (text files such as displacements.txt are left out)."""
    directory = Path(directory)
    if not directory.is_dir():
        raise DatasetError(f"{directory}: not a directory")
    files = sorted(p for p in directory.iterdir() if p.is_file() and is_image(p))
    if not files:
        raise DatasetError(f"{directory}: no images (any format OpenCV reads: {', '.join(IMAGE_SUFFIXES)})")
    return files


def read_rgb(path: Path) -> np.ndarray:
    """An image as RGB uint8 (grey and 16-bit images converted), or a DatasetError naming the file."""
    try:
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    except cv2.error as exc:
        raise DatasetError(f"{path}: cannot decode image: {exc}") from None
    if img is None:
        raise DatasetError(f"{path}: cannot decode image (damaged, or a format this OpenCV does not read)")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


@dataclass(frozen=True)
class ShiftPair:
    name: str
    teach: Path
    repeat: Path
    dx: float
    dy: float


def read_shift_pairs(teach_dir: Path, repeat_dir: Path) -> list[ShiftPair]:
    """Pairs by file name with ground truth from `repeat_dir/displacements.txt`."""
    teach = {p.name: p for p in list_images(teach_dir)}
    repeat = list_images(repeat_dir)
    gt_file = Path(repeat_dir) / "displacements.txt"
    if not gt_file.is_file():
        raise DatasetError(f"{gt_file}: ground-truth file missing (line k = 'dx dy' for the k-th repeat image)")
    rows = []
    for i, line in enumerate(gt_file.read_text().splitlines()):
        if not line.strip():
            continue
        parts = line.split()
        try:
            rows.append((float(parts[0]), float(parts[1]) if len(parts) > 1 else 0.0))
        except (ValueError, IndexError):
            raise DatasetError(f"{gt_file}:{i + 1}: expected 'dx dy', got {line!r}") from None
    if len(rows) != len(repeat):
        raise DatasetError(f"{gt_file}: {len(rows)} lines for {len(repeat)} images in {repeat_dir}")
    pairs = []
    for p, (dx, dy) in zip(repeat, rows):
        if p.name not in teach:
            raise DatasetError(f"{p}: no teach image named {p.name} in {teach_dir}")
        pairs.append(ShiftPair(p.name, teach[p.name], p, dx, dy))
    return pairs


def read_place_sets(teach_dir: Path, repeat_dir: Path) -> tuple[list[Path], list[Path], list[int]]:
    """Teach images, repeat images and, for each repeat image, the index of its own place among the teach images."""
    teach = list_images(teach_dir)
    index = {p.name: i for i, p in enumerate(teach)}
    repeat = [p for p in list_images(repeat_dir) if p.name in index]
    if not repeat:
        raise DatasetError(f"{repeat_dir}: no image shares a file name with {teach_dir}")
    return teach, repeat, [index[p.name] for p in repeat]
