"""Textures: photos from scikit-image's sample data and procedural patterns, with mip levels.

Everything is RGB uint8. A `Texture` keeps a pyramid so that a far quad is warped from a level whose
size is close to its size on screen: warping a big texture into a few pixels aliases into noise, which
would make learned features match worse on far objects than a real camera does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import cv2
import numpy as np


@dataclass
class Texture:
    """An RGB texture with an optional alpha mask, and its mip pyramid (level 0 = full size)."""

    levels: list[np.ndarray]
    alpha_levels: Optional[list[np.ndarray]] = None
    night_levels: Optional[list[np.ndarray]] = None  # what the texture looks like with its own lights on

    @staticmethod
    def from_image(rgb: np.ndarray, alpha: Optional[np.ndarray] = None, night: Optional[np.ndarray] = None,
                   min_size_px: int = 4) -> "Texture":
        rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
        return Texture(_pyramid(rgb, min_size_px),
                       None if alpha is None else _pyramid(np.ascontiguousarray(alpha, np.uint8), min_size_px),
                       None if night is None else _pyramid(np.ascontiguousarray(night, np.uint8), min_size_px))

    @property
    def width(self) -> int:
        return self.levels[0].shape[1]

    @property
    def height(self) -> int:
        return self.levels[0].shape[0]

    def level_for(self, screen_area_px: float) -> int:
        """The mip level whose area is closest to (a bit above) the quad's area on screen."""
        if screen_area_px <= 1:
            return len(self.levels) - 1
        lvl = int(0.5 * math.log2(max(self.width * self.height / screen_area_px, 1.0)) - 0.3)
        return min(max(lvl, 0), len(self.levels) - 1)


def _pyramid(img: np.ndarray, min_size_px: int) -> list[np.ndarray]:
    levels = [img]
    while min(levels[-1].shape[:2]) >= 2 * min_size_px:
        levels.append(cv2.pyrDown(levels[-1]))
    return levels


# --- photo textures -------------------------------------------------------------------------------------------

PHOTO_NAMES = ("astronaut", "coffee", "chelsea", "rocket", "hubble_deep_field", "immunohistochemistry",
               "colorwheel", "camera", "coins", "moon", "text", "page", "clock", "cell", "retina")
GROUND_PHOTO_NAMES = ("grass", "gravel", "brick")


def load_photo(name: str) -> np.ndarray:
    """A sample photo from skimage.data as RGB uint8 (grey images are replicated to 3 channels)."""
    import skimage.data

    loader = getattr(skimage.data, name, None)
    if loader is None:
        raise ValueError(f"skimage.data has no image named {name!r}")
    img = np.asarray(loader())
    if img.dtype == bool:
        img = img.astype(np.uint8) * 255
    if img.dtype != np.uint8:
        img = np.clip(img * 255 if img.max() <= 1 else img, 0, 255).astype(np.uint8)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    return np.ascontiguousarray(img[:, :, :3])


class PhotoLibrary:
    """Loads each sample photo once per library (the scene builders share one)."""

    def __init__(self) -> None:
        self._cache: dict[str, np.ndarray] = {}

    def get(self, name: str) -> np.ndarray:
        if name not in self._cache:
            self._cache[name] = load_photo(name)
        return self._cache[name]


# --- procedural patterns --------------------------------------------------------------------------------------

def fractal_noise(rng: np.random.Generator, height: int, width: int, octaves: int = 5,
                  base_cells: int = 4, persistence: float = 0.55) -> np.ndarray:
    """Value noise in [0, 1], summed over octaves (float32 (H, W))."""
    out = np.zeros((height, width), np.float32)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        cells = base_cells * 2 ** o
        gh = max(2, int(round(cells * height / max(width, height))) + 1)
        gw = max(2, cells + 1)
        grid = rng.random((gh, gw)).astype(np.float32)
        out += amp * cv2.resize(grid, (width, height), interpolation=cv2.INTER_CUBIC)
        total += amp
        amp *= persistence
    out /= total
    lo, hi = float(out.min()), float(out.max())
    return (out - lo) / max(hi - lo, 1e-6)


def colorize(gray01: np.ndarray, dark_rgb, light_rgb) -> np.ndarray:
    """Map a [0, 1] field between two colours."""
    d = np.asarray(dark_rgb, np.float32)
    light = np.asarray(light_rgb, np.float32)
    img = d + gray01[..., None] * (light - d)
    return np.clip(img, 0, 255).astype(np.uint8)


def tint(gray_or_rgb: np.ndarray, rgb_gain, offset: float = 0.0) -> np.ndarray:
    img = gray_or_rgb.astype(np.float32)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    return np.clip(img * np.asarray(rgb_gain, np.float32) + offset, 0, 255).astype(np.uint8)


def grain(rng: np.random.Generator, img: np.ndarray, strength: float) -> np.ndarray:
    """Fine per-pixel grain so that flat paint still has a little texture, as real walls do."""
    n = rng.normal(0.0, strength, img.shape[:2]).astype(np.float32)[..., None]
    return np.clip(img.astype(np.float32) + n, 0, 255).astype(np.uint8)


def bricks(rng: np.random.Generator, width: int, height: int, brick_px=(48, 20), mortar_px: int = 3,
           base_rgb=(150, 62, 45)) -> np.ndarray:
    bw, bh = brick_px
    img = np.empty((height, width, 3), np.uint8)
    img[:] = (175, 170, 160)
    base = np.asarray(base_rgb, np.float32)
    for row, y in enumerate(range(0, height, bh)):
        off = (bw // 2) * (row % 2)
        for x in range(-off, width, bw):
            col = np.clip(base * rng.uniform(0.75, 1.2) + rng.normal(0, 8, 3), 0, 255)
            cv2.rectangle(img, (x + mortar_px, y + mortar_px), (x + bw - 1, y + bh - 1), col.tolist(), -1)
    return grain(rng, img, 9)


def planks(rng: np.random.Generator, width: int, height: int, plank_px: int = 24) -> np.ndarray:
    """Wooden planks running left-right (fences, doors)."""
    rows = []
    for _ in range(0, height, plank_px):
        streak = fractal_noise(rng, plank_px, width, octaves=4, base_cells=2)
        streak = cv2.resize(streak[:, ::8], (width, plank_px))  # stretched grain along the plank
        shade = rng.uniform(0.8, 1.15)
        rows.append(colorize(streak, np.array((90, 58, 30)) * shade, np.array((170, 120, 70)) * shade))
        rows[-1][-2:] = (50, 32, 18)
    return grain(rng, np.concatenate(rows, axis=0)[:height], 5)


def foliage(rng: np.random.Generator, size_px: int) -> tuple[np.ndarray, np.ndarray]:
    """A round-ish tree crown: RGB and alpha (the crown is ragged, with gaps)."""
    n = fractal_noise(rng, size_px, size_px, octaves=6, base_cells=3, persistence=0.6)
    yy, xx = np.mgrid[0:size_px, 0:size_px].astype(np.float32)
    r = np.hypot((xx - size_px / 2) / (size_px / 2), (yy - size_px / 2) / (size_px / 2))
    alpha = ((1.0 - r) * 1.6 + (n - 0.5) * 1.3 > 0.25).astype(np.uint8) * 255
    hue = rng.uniform(0.7, 1.2)
    leaves = fractal_noise(rng, size_px, size_px, octaves=4, base_cells=24, persistence=0.7)
    rgb = colorize(0.55 * n + 0.45 * leaves, np.array((18, 45, 12)) * hue, np.array((110, 170, 60)) * hue)
    return rgb, alpha


def window_facade(rng: np.random.Generator, width_m: float, height_m: float, px_per_m: float,
                  wall_rgb, label: str, photo: Optional[np.ndarray] = None) -> tuple[np.ndarray, np.ndarray]:
    """A building face: textured wall, a grid of windows, a door, a sign with a unique label and maybe a
    poster. Returns the day image and the night image (some windows lit, the rest dark)."""
    w, h = max(8, int(width_m * px_per_m)), max(8, int(height_m * px_per_m))
    n = fractal_noise(rng, h, w, octaves=6, base_cells=3)
    base = np.asarray(wall_rgb, np.float32)
    day = colorize(n, base * 0.7, np.minimum(base * 1.25, 255))
    day = grain(rng, day, 7)
    night = (day.astype(np.float32) * 0.08).astype(np.uint8)
    win_w, win_h = int(1.2 * px_per_m), int(1.4 * px_per_m)
    cols = max(1, int(width_m / 2.6))
    floors = max(1, int((height_m - 0.5) / 3.0))
    frame_rgb = rng.integers(30, 230, 3).tolist()
    for f in range(floors):
        y0 = int((height_m - 3.0 * (f + 1) + 0.8) * px_per_m)
        for c in range(cols):
            if f == 0 and c == cols // 2:
                continue  # the door goes here
            x0 = int(((c + 0.5) * width_m / cols - 0.6) * px_per_m)
            glass = np.array(rng.integers(40, 110, 3)) + np.array((0, 20, 40))
            cv2.rectangle(day, (x0 - 3, y0 - 3), (x0 + win_w + 3, y0 + win_h + 3), frame_rgb, -1)
            cv2.rectangle(day, (x0, y0), (x0 + win_w, y0 + win_h), glass.tolist(), -1)
            # a reflection streak and a cross bar, so that each window has corners and gradients inside
            cv2.line(day, (x0 + win_w // 4, y0 + win_h), (x0 + win_w // 2, y0), (200, 210, 220), 2)
            cv2.line(day, (x0 + win_w // 2, y0), (x0 + win_w // 2, y0 + win_h), frame_rgb, 2)
            if rng.random() < 0.4:
                lit = (255, rng.integers(190, 240), rng.integers(90, 170))
                cv2.rectangle(night, (x0, y0), (x0 + win_w, y0 + win_h), [int(v) for v in lit], -1)
                cv2.line(night, (x0 + win_w // 2, y0), (x0 + win_w // 2, y0 + win_h), (40, 30, 20), 2)
    door_x = int(((cols // 2 + 0.5) * width_m / cols - 0.55) * px_per_m)
    door_y = int((height_m - 2.2) * px_per_m)
    door_rgb = rng.integers(20, 200, 3).tolist()
    for img in (day, night):
        cv2.rectangle(img, (door_x, door_y), (door_x + int(1.1 * px_per_m), h), door_rgb if img is day
                      else (10, 8, 6), -1)
    # sign with a unique label above the door: text gives strong, unique corners
    sx, sy = door_x - int(0.3 * px_per_m), door_y - int(0.6 * px_per_m)
    sign_rgb = rng.integers(0, 255, 3).tolist()
    cv2.rectangle(day, (sx, sy), (sx + int(1.8 * px_per_m), sy + int(0.45 * px_per_m)), sign_rgb, -1)
    ink = (255, 255, 255) if sum(sign_rgb) < 380 else (0, 0, 0)
    cv2.putText(day, label, (sx + 4, sy + int(0.36 * px_per_m)), cv2.FONT_HERSHEY_SIMPLEX,
                0.011 * px_per_m, ink, max(1, int(px_per_m / 30)), cv2.LINE_AA)
    cv2.rectangle(night, (sx, sy), (sx + int(1.8 * px_per_m), sy + int(0.45 * px_per_m)),
                  [int(v * 0.8) for v in sign_rgb], -1)  # signs are lit at night
    if photo is not None and width_m >= 4:
        pw = int(min(width_m * 0.3, 3.0) * px_per_m)
        ph = int(pw * photo.shape[0] / photo.shape[1])
        px = int(0.05 * w) if rng.random() < 0.5 else w - pw - int(0.05 * w)
        py = max(0, h - ph - int(0.4 * px_per_m))
        poster = cv2.resize(photo, (pw, ph), interpolation=cv2.INTER_AREA)
        day[py:py + ph, px:px + pw] = poster[: h - py]
        night[py:py + ph, px:px + pw] = (poster[: h - py] * 0.15).astype(np.uint8)
    return day, night
