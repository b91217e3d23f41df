"""Seasons of the outdoor scene: summer (the scene as built), autumn and winter.

The scene builders make every texture for summer first, from the scene's own random stream, and then hand
the ones a season changes (grass, the path, tree crowns, roofs, the foot of walls, the hills) to a `Season`,
which draws from a stream of its own. So the world's geometry, every object and every summer texture are the
same in every season, and a summer world is exactly the world as it was before seasons existed.
"""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np

from tnr_air.sim import textures as tx

SEASONS = ("summer", "autumn", "winter")
SeasonName = Literal["summer", "autumn", "winter"]

# leaf colours of an autumn crown (each tree takes two of them) and of the leaves fallen on the ground
AUTUMN_LEAVES = ((225, 185, 40), (215, 120, 25), (180, 55, 25), (140, 85, 35), (120, 140, 40))
SNOW_SHADE = (196, 204, 218)  # snow in the shade of its own bumps (a little blue)
SNOW_LIGHT = (246, 248, 252)


def _luminance(img: np.ndarray) -> np.ndarray:
    """[0, 1] brightness of an RGB uint8 image, stretched to its own range."""
    g = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).astype(np.float32)
    lo, hi = float(g.min()), float(g.max())
    return (g - lo) / max(hi - lo, 1e-6)


class Season:
    """Turns summer textures into the season's. Every method returns its input unchanged in summer."""

    def __init__(self, name: str, seed: int) -> None:
        if name not in SEASONS:
            raise ValueError(f"unknown season {name!r}; choose one of {', '.join(SEASONS)}")
        self.name = name
        self.rng = np.random.default_rng([seed, SEASONS.index(name), 0x5EA5])

    @property
    def summer(self) -> bool:
        return self.name == "summer"

    # --- the ground ---------------------------------------------------------------------------------------------

    def grass(self, img: np.ndarray, px_per_m: float) -> np.ndarray:
        if self.name == "autumn":
            lum = _luminance(img)
            dry = tx.colorize(lum, (48, 42, 14), (178, 160, 72))  # faded, yellowing grass
            out = cv2.addWeighted(img, 0.35, dry, 0.65, 0.0)
            return self._fallen_leaves(out, px_per_m, per_m2=60.0)
        if self.name == "winter":
            return self._snow(img, px_per_m, show_through=0.08, shade=SNOW_SHADE, light=SNOW_LIGHT)
        return img

    def path(self, img: np.ndarray, px_per_m: float) -> np.ndarray:
        if self.name == "autumn":
            return self._fallen_leaves(img, px_per_m, per_m2=20.0)
        if self.name == "winter":  # trodden snow: greyer than the fields, the gravel showing in patches
            return self._snow(img, px_per_m, show_through=0.25, shade=(140, 137, 134), light=(196, 196, 200))
        return img

    def _snow(self, img: np.ndarray, px_per_m: float, show_through: float, shade, light) -> np.ndarray:
        h, w = img.shape[:2]
        rng = self.rng
        # drifts: a soft, low-contrast undulation with a faint sparkle, as fresh snow has (low contrast, so
        # that neighbouring ground tiles, each with its own drifts, meet without a visible seam)
        size_m = w / max(px_per_m, 1e-6)
        drift = tx.fractal_noise(rng, h, w, octaves=3, base_cells=int(np.clip(size_m * 3, 4, 48)), persistence=0.5)
        snow = tx.grain(rng, tx.colorize(0.6 + 0.3 * drift, shade, light), 2.5)
        # where the cover is thin, what lies below shows through, darkened and wet, in patches ~0.5 m across
        thin = tx.fractal_noise(rng, h, w, octaves=4, base_cells=int(np.clip(size_m * 2, 4, 64)), persistence=0.6)
        cut = np.quantile(thin, show_through)
        below = np.clip((cut + 0.04 - thin) / 0.08, 0, 1)[..., None]
        under = (img.astype(np.float32) * 0.7)
        return (snow * (1 - below) + under * below).astype(np.uint8)

    def _fallen_leaves(self, img: np.ndarray, px_per_m: float, per_m2: float) -> np.ndarray:
        h, w = img.shape[:2]
        area_m2 = (w / px_per_m) * (h / px_per_m)
        radius_px = 0.05 * px_per_m  # a leaf is about 10 cm across
        rng = self.rng
        colours = np.asarray(AUTUMN_LEAVES, np.float32)
        if radius_px < 1.5:  # too small to draw: the leaves tint the ground by how much of it they cover
            cover = min(0.6, per_m2 * np.pi * 0.05 ** 2) * (0.5 + tx.fractal_noise(rng, h, w, octaves=3))
            tint = colours[rng.integers(len(colours), size=(h, w))]
            out = img.astype(np.float32) * (1 - cover[..., None]) + tint * cover[..., None]
            return out.astype(np.uint8)
        out = img.copy()
        n = int(min(per_m2 * area_m2, 4000))
        xy = rng.uniform(0, (w, h), size=(n, 2))
        for k in range(n):
            c = colours[rng.integers(len(colours))] * rng.uniform(0.7, 1.1)
            axes = (max(1, int(radius_px * rng.uniform(0.6, 1.2))), max(1, int(radius_px * rng.uniform(0.3, 0.6))))
            cv2.ellipse(out, (int(xy[k, 0]), int(xy[k, 1])), axes, float(rng.uniform(0, 180)), 0, 360,
                        [int(v) for v in np.clip(c, 0, 255)], -1, cv2.LINE_AA)
        return out

    # --- trees, roofs, walls ------------------------------------------------------------------------------------

    def crown(self, rgb: np.ndarray, alpha: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A tree crown (RGB, alpha) in the season: autumn colours and a thinner crown; winter bare branches
        with snow along their tops."""
        rng = self.rng
        if self.name == "autumn":
            lum = _luminance(rgb)
            a, b = (np.asarray(AUTUMN_LEAVES[i], np.float32) for i in rng.choice(len(AUTUMN_LEAVES), 2, replace=False))
            # the two colours mix leaf by leaf: the crown's pattern of light and dark changes, not only its hue
            mix = tx.fractal_noise(rng, *rgb.shape[:2], octaves=4, base_cells=16, persistence=0.7)[..., None]
            light = a * (1 - mix) + b * mix
            out = (light * (0.25 + 0.85 * lum[..., None])).clip(0, 255).astype(np.uint8)
            gaps = tx.fractal_noise(rng, *alpha.shape, octaves=5, base_cells=12) < 0.4  # leaves already fallen
            return out, np.where(gaps, 0, alpha).astype(np.uint8)
        if self.name == "winter":
            return self._bare_branches(rgb.shape[0])
        return rgb, alpha

    def _bare_branches(self, size_px: int) -> tuple[np.ndarray, np.ndarray]:
        rng = self.rng
        mask = np.zeros((size_px, size_px), np.uint8)

        def grow(x, y, angle, length, width, depth):
            x1, y1 = x + length * np.sin(angle), y - length * np.cos(angle)
            cv2.line(mask, (int(x), int(y)), (int(x1), int(y1)), 255, max(1, int(round(width))), cv2.LINE_AA)
            if depth == 0 or width < 1.0:
                return
            for _ in range(int(rng.integers(2, 4))):
                grow(x1, y1, angle + rng.uniform(-0.75, 0.75), length * rng.uniform(0.55, 0.8),
                     width * rng.uniform(0.55, 0.75), depth - 1)

        grow(size_px / 2, size_px - 1, rng.uniform(-0.1, 0.1), size_px * 0.3, size_px * 0.06, 5)
        alpha = np.where(mask > 100, 255, 0).astype(np.uint8)
        bark = tx.colorize(tx.fractal_noise(rng, size_px, size_px, octaves=4, base_cells=8), (40, 32, 26),
                           (105, 90, 75))
        on_top = (alpha > 0) & (np.roll(alpha, 2, axis=0) == 0)  # the upper edge of each branch
        bark[on_top] = SNOW_LIGHT
        return bark, alpha

    def roof(self, img: np.ndarray) -> np.ndarray:
        if self.name == "winter":
            return self._snow(img, img.shape[1] / 8.0, show_through=0.05, shade=SNOW_SHADE, light=SNOW_LIGHT)
        return img

    def wall_foot(self, img: np.ndarray, px_per_m: float, night: bool = False) -> np.ndarray:
        """Winter: snow banked against the foot of a wall or fence, 10-35 cm deep with a ragged top."""
        if self.name != "winter":
            return img
        h, w = img.shape[:2]
        top = tx.fractal_noise(self.rng, 1, w, octaves=4, base_cells=max(2, int(w / px_per_m)))[0]
        depth_px = (0.10 + 0.25 * top) * px_per_m
        rows = np.arange(h, dtype=np.float32)[:, None]
        covered = rows >= h - depth_px[None, :]
        out = img.copy()
        snow = np.asarray(SNOW_SHADE if not night else (20, 21, 24), np.uint8)
        out[covered] = snow
        return out

    def hills(self, hills_rgb, horizon_rgb) -> tuple[float, float, float]:
        """The colour of the distant hills on the sky box."""
        h = np.asarray(hills_rgb, np.float32)
        if self.name == "autumn":
            h = h * np.array([1.3, 0.95, 0.65])
        elif self.name == "winter":  # snow-covered: pale, taking on the sky's tint
            h = 0.3 * h + 0.7 * np.asarray(horizon_rgb, np.float32)
        return tuple(float(v) for v in np.clip(h, 0, 255))
