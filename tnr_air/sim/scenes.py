"""Scene builders: an outdoor route (ground, buildings, trees, lamps, posters, hills) and an indoor corridor.

Both are built around the route's path (an (N, 3) polyline in world NED) so that objects line both sides
of it, keep clear of it, and every stretch of the route looks different.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Optional

import cv2
import numpy as np

from tnr_air.config import ConfigError
from tnr_air.sim import textures as tx
from tnr_air.sim.seasons import SEASONS, Season, SeasonName
from tnr_air.sim.sky import build_skybox
from tnr_air.sim.textures import PhotoLibrary, Texture
from tnr_air.sim.world import (LAYER_OBJECT, PointLight, Quad, World, billboard_cross, facing_wall, horizontal,
                               wall)


@dataclass(frozen=True)
class SceneConfig:
    """The `scene:` section of a scenario."""

    kind: Literal["outdoor", "corridor"] = "outdoor"
    seed: int = 1
    density: float = 1.0  # how many objects line the route, relative to the default
    corridor_width_m: float = 2.0  # corridor: whole metres, the grid is 1 m
    corridor_height_m: float = 2.7
    season: SeasonName = "summer"  # outdoor: summer (green), autumn (coloured leaves), winter (bare, snow)

    def validate(self, key: str) -> None:
        if self.kind == "corridor" and self.season != "summer":
            raise ConfigError(f"{key}.season: a corridor has no seasons (only kind: outdoor takes "
                              f"{', '.join(repr(s) for s in SEASONS)})")
        if not 0 < self.density <= 4:
            raise ConfigError(f"{key}.density: must be in (0, 4]")
        if not 1 <= self.corridor_width_m <= 10:
            raise ConfigError(f"{key}.corridor_width_m: must be in [1, 10]")
        if not 2 <= self.corridor_height_m <= 10:
            raise ConfigError(f"{key}.corridor_height_m: must be in [2, 10]")


def build_world(cfg: SceneConfig, path: Optional[np.ndarray] = None) -> World:
    """The world for a scene config around a route path (default: 60 m straight north from the origin)."""
    if path is None:
        path = straight_path(60.0)
    path = np.asarray(path, float)
    if path.ndim != 2 or path.shape[1] != 3 or len(path) < 2:
        raise ValueError("path must be an (N >= 2, 3) array of NED points")
    if cfg.kind == "outdoor":
        return outdoor_world(path, cfg.seed, cfg.density, cfg.season)
    return corridor_world(path, cfg.seed, cfg.corridor_width_m, cfg.corridor_height_m)


def straight_path(length_m: float, altitude_m: float = 1.5, step_m: float = 1.0) -> np.ndarray:
    n = max(2, int(length_m / step_m) + 1)
    return np.stack([np.linspace(0, length_m, n), np.zeros(n), np.full(n, -altitude_m)], axis=1)


def distance_to_path(points_xy: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Horizontal distance from each (x, y) point to the path polyline."""
    p = np.atleast_2d(points_xy)[:, None, :2]
    a, b = path[:-1, None, :2].transpose(1, 0, 2), path[1:, None, :2].transpose(1, 0, 2)
    ab = b - a
    t = np.clip(np.einsum("psd,psd->ps", p - a, ab) / np.maximum(np.einsum("psd,psd->ps", ab, ab), 1e-12), 0, 1)
    d = np.linalg.norm(p - (a + t[..., None] * ab), axis=2)
    return d.min(axis=1)


def _extended(path: np.ndarray, length_m: float) -> np.ndarray:
    """The path continued straight for `length_m` beyond both ends (the heading of its last metre)."""
    def beyond(pts: np.ndarray) -> np.ndarray:
        d = np.linalg.norm(pts[:, :2] - pts[0, :2], axis=1)
        far = np.nonzero(d > 1.0)[0]
        if not len(far):
            return pts[:1]
        step = pts[0] - pts[far[0]]
        return pts[:1] + step / np.linalg.norm(step[:2]) * length_m

    return np.vstack([beyond(path), path, beyond(path[::-1])])


def _resample(path: np.ndarray, step_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every `step_m` along the path and the unit horizontal tangent at each."""
    seg = np.linalg.norm(np.diff(path[:, :2], axis=0), axis=1)
    s = np.concatenate([[0], np.cumsum(seg)])
    at = np.arange(0, s[-1] + 1e-9, step_m)
    pts = np.stack([np.interp(at, s, path[:, k]) for k in range(3)], axis=1)
    tang = np.gradient(pts[:, :2], axis=0)
    tang /= np.maximum(np.linalg.norm(tang, axis=1, keepdims=True), 1e-9)
    return pts, tang


# --- outdoor ---------------------------------------------------------------------------------------------------

def _ground_variants(rng, photos: PhotoLibrary, kind: str, n: int, size_px: int, size_m: float,
                     season: Season) -> list[Texture]:
    base = photos.get("gravel" if kind == "path" else "grass")[:, :, 0].astype(np.float32)
    out = []
    for _ in range(n):
        y, x = rng.integers(0, base.shape[0] - size_px // 2, 2)
        crop = np.roll(np.roll(base, -y, 0), -x, 1)[:size_px // 2 * 2, :size_px // 2 * 2]
        crop = cv2.resize(np.rot90(crop, int(rng.integers(4))).copy(), (size_px, size_px))
        patch = tx.fractal_noise(rng, size_px, size_px, octaves=4, base_cells=2)
        g = (crop / 255.0) * (0.75 + 0.5 * patch)
        if kind == "path":
            img = tx.colorize(np.clip(g, 0, 1), (70, 62, 55), (205, 190, 170))
        else:
            hue = rng.uniform(0.85, 1.15)
            img = tx.colorize(np.clip(g, 0, 1), np.array((30, 55, 15)) * hue, np.array((140, 185, 70)) * hue)
            for _ in range(int(rng.integers(0, 6))):  # flowers, leaves, stones
                c = tuple(int(v) for v in rng.integers(60, 255, 3))
                cv2.circle(img, tuple(int(v) for v in rng.integers(0, size_px, 2)), int(rng.integers(2, 6)), c, -1)
        if not season.summer:
            img = (season.path if kind == "path" else season.grass)(img, size_px / size_m)
        out.append(Texture.from_image(img))
    return out


PATH_HALF_WIDTH_M = 1.5


def _path_tile(grass: Texture, gravel: Texture, x0: float, y0: float, size_m: float, path_pts: np.ndarray) -> Texture:
    """A grass tile with the gravel path painted in where it crosses, with a soft edge: the path keeps its
    curved outline at every level of detail instead of following the tile grid."""
    g, p = grass.levels[0], gravel.levels[0]
    n = g.shape[0]
    # only the stretch of path near this tile matters (segments keep both ends when either is near)
    centre = np.array([x0 + size_m / 2, y0 + size_m / 2])
    near = np.linalg.norm(path_pts[:, :2] - centre, axis=1) < size_m + 4.0
    near = near | np.roll(near, 1) | np.roll(near, -1)
    if near.sum() >= 2:
        idx = np.nonzero(near)[0]
        path_pts = path_pts[idx[0]:idx[-1] + 1]
    coarse = 48  # distance to the path on a coarse grid, resized: it varies smoothly
    t = (np.arange(coarse) + 0.5) / coarse * size_m
    gx, gy = np.meshgrid(x0 + t, y0 + t, indexing="ij")  # texture columns run along x (u), rows along y (v)
    d = distance_to_path(np.stack([gx.ravel(), gy.ravel()], 1), path_pts).reshape(coarse, coarse).T
    d = cv2.resize(d.astype(np.float32), (n, n), interpolation=cv2.INTER_LINEAR)
    w = np.clip((PATH_HALF_WIDTH_M + 0.08 - d) / 0.16, 0, 1)[..., None]
    gravel_img = cv2.resize(p, (n, n)) if p.shape[0] != n else p
    return Texture.from_image((g * (1 - w) + gravel_img * w).astype(np.uint8))


def _ground(rng, photos: PhotoLibrary, path: np.ndarray, margin_m: float, season: Season) -> list[Quad]:
    """A three-level grid: 32 m tiles far away, 8 m in the middle distance, 2 m near the path. Tiles the
    path crosses get their own texture with the path painted in."""
    lo = path[:, :2].min(axis=0) - margin_m
    hi = path[:, :2].max(axis=0) + margin_m
    sizes, open_m = (32.0, 8.0, 2.0), (64.0, 12.0)
    grass = {s: _ground_variants(rng, photos, "grass", 12, 256 if s == 2.0 else 192, s, season) for s in sizes}
    gravel = {s: _ground_variants(rng, photos, "path", 4, 256 if s == 2.0 else 192, s, season) for s in sizes}
    path_pts, _ = _resample(path, 1.0)
    quads: list[Quad] = []
    lo = np.floor(lo / 32.0) * 32.0
    n = np.ceil((hi - lo) / 32.0).astype(int)

    def add(x0, y0, level, parent_center, parent_open):
        s = sizes[level]
        center = np.array([x0 + s / 2, y0 + s / 2, 0.0])
        d_center = distance_to_path(center[None, :2], path_pts)[0]
        can_open = level < 2 and d_center - s * 0.71 < (10.0 if level == 1 else 40.0)
        tex = grass[s][rng.integers(len(grass[s]))]
        if d_center < s * 0.71 + PATH_HALF_WIDTH_M + 0.1:
            tex = _path_tile(tex, gravel[s][rng.integers(len(gravel[s]))], x0, y0, s, path_pts)
        q = horizontal(x0, y0, s, s, 0.0, tex)
        q.lod_open_m = open_m[level] if can_open else 0.0
        q.lod_parent_center = parent_center
        q.lod_parent_open_m = parent_open
        quads.append(q)
        if can_open:
            k = int(sizes[level] / sizes[level + 1])
            for i in range(k):
                for j in range(k):
                    add(x0 + i * sizes[level + 1], y0 + j * sizes[level + 1], level + 1, center, open_m[level])

    for i in range(n[0]):
        for j in range(n[1]):
            add(lo[0] + 32.0 * i, lo[1] + 32.0 * j, 0, None, float("inf"))
    return quads


def _panels(a, b, z_top: float, z_bottom: float, image: np.ndarray, viewer_xy, max_width_m: float = 3.0,
            night: Optional[np.ndarray] = None) -> list[Quad]:
    """A wall from a to b split into panels (so that depth sorting stays right), sharing one image."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    length = float(np.linalg.norm(b - a))
    k = max(1, int(math.ceil(length / max_width_m)))
    q = facing_wall(a, b, z_top, z_bottom, Texture.from_image(image[:8, :8]), viewer_xy)
    start = q.origin[:2]
    step = q.u[:2] / k
    w = image.shape[1]
    out = []
    for i in range(k):
        c0, c1 = int(round(i * w / k)), int(round((i + 1) * w / k))
        tex = Texture.from_image(image[:, c0:c1], night=None if night is None else night[:, c0:c1])
        out.append(wall(start + i * step, start + (i + 1) * step, z_top, z_bottom, tex))
    return out


def _building(rng, photos, season: Season, center, tangent, side: int, label: str, width: float, depth: float,
              height: float) -> list[Quad]:
    """A box building whose front (towards the path) is centred on `center`."""
    t = tangent / np.linalg.norm(tangent)
    n = np.array([-t[1], t[0]]) * side  # away from the path
    c = center + n * depth / 2
    corners = [c - t * width / 2 - n * depth / 2, c + t * width / 2 - n * depth / 2,
               c + t * width / 2 + n * depth / 2, c - t * width / 2 + n * depth / 2]
    wall_rgb = rng.integers(90, 235, 3)
    photo = photos.get(str(rng.choice(tx.PHOTO_NAMES)))
    quads = []
    px_per_m = 48.0
    for k in range(4):
        a, b = corners[k], corners[(k + 1) % 4]
        length = float(np.linalg.norm(b - a))
        outside = (a + b) / 2 + ((a + b) / 2 - c) * 2.0
        face_px_per_m = 64.0 if k == 0 else px_per_m
        if k == 0:  # the face towards the path: windows, door, sign, poster, at higher resolution
            day, night = tx.window_facade(rng, length, height, face_px_per_m, wall_rgb, label, photo)
        else:
            day, night = tx.window_facade(rng, length, height, face_px_per_m, wall_rgb * 0.9, label)
        if not season.summer:
            day, night = season.wall_foot(day, face_px_per_m), season.wall_foot(night, face_px_per_m, night=True)
        quads += _panels(a, b, -height, 0.0, day, outside, night=night)
    roof = season.roof(tx.colorize(tx.fractal_noise(rng, 128, 128), (60, 60, 65), (140, 135, 130)))
    x0, y0 = np.min(corners, axis=0)
    x1, y1 = np.max(corners, axis=0)
    quads.append(horizontal(x0 + 0.3, y0 + 0.3, max(x1 - x0 - 0.6, 0.5), max(y1 - y0 - 0.6, 0.5), -height,
                            Texture.from_image(roof)))
    return quads


def _tree(rng, season: Season, x, y) -> list[Quad]:
    h = rng.uniform(4, 9)
    crown = rng.uniform(2.5, 5)
    bark = tx.colorize(tx.fractal_noise(rng, 128, 32, octaves=5, base_cells=8), (45, 30, 20), (120, 95, 70))
    trunk_h = h - crown * 0.7
    angle = rng.uniform(0, np.pi)
    quads = billboard_cross(x, y, 0.0, 0.35, trunk_h, Texture.from_image(bark), angle)
    rgb, alpha = season.crown(*tx.foliage(rng, 256))
    quads += billboard_cross(x, y, -trunk_h + crown * 0.3, crown, crown, Texture.from_image(rgb, alpha), angle)
    for q in quads:
        q.max_distance_m = 90.0
    return quads


def _lamp(rng, x, y) -> tuple[list[Quad], PointLight]:
    h = 4.5
    metal = tx.colorize(tx.fractal_noise(rng, 64, 16), (50, 55, 60), (120, 125, 130))
    quads = billboard_cross(x, y, 0.0, 0.14, h, Texture.from_image(metal), rng.uniform(0, np.pi))
    head = np.full((16, 32, 3), (255, 240, 200), np.uint8)
    lamp = horizontal(x - 0.25, y - 0.15, 0.5, 0.3, -h + 0.05, Texture.from_image(head), from_above=False)
    lamp.layer = LAYER_OBJECT  # a lamp head, depth-sorted with the objects
    lamp.self_lit = True
    quads.append(lamp)
    for q in quads:
        q.max_distance_m = 70.0
    return quads, PointLight(np.array([x, y, -h + 0.3]), (1.0, 0.82, 0.55), 1.0, 4.0)


def _poster(rng, photos, center, tangent, side) -> list[Quad]:
    """A two-post billboard with a photo facing the path and a plain back."""
    t = tangent / np.linalg.norm(tangent)
    w, h, z0 = rng.uniform(2, 3.5), rng.uniform(1.4, 2.2), rng.uniform(0.6, 1.2)
    photo = photos.get(str(rng.choice(tx.PHOTO_NAMES)))
    img = cv2.resize(photo, (int(w * 80), int(h * 80)), interpolation=cv2.INTER_AREA)
    cv2.rectangle(img, (0, 0), (img.shape[1] - 1, img.shape[0] - 1), (30, 30, 30), 6)
    a, b = center - t * w / 2, center + t * w / 2
    n = np.array([-t[1], t[0]]) * side
    front = facing_wall(a, b, -(z0 + h), -z0, Texture.from_image(img), center - n * 5)
    back_img = tx.colorize(tx.fractal_noise(rng, 64, 96), (70, 70, 75), (150, 150, 155))
    back = facing_wall(a, b, -(z0 + h), -z0, Texture.from_image(back_img), center + n * 5)
    post = tx.colorize(tx.fractal_noise(rng, 32, 8), (40, 40, 40), (90, 90, 90))
    quads = [front, back]
    for p in (a + t * 0.2, b - t * 0.2):
        quads += billboard_cross(p[0], p[1], 0.0, 0.1, z0, Texture.from_image(post))
    return quads


def _fence(rng, photos, season: Season, center, tangent, side) -> list[Quad]:
    t = tangent / np.linalg.norm(tangent)
    length, h = rng.uniform(3, 7), rng.uniform(0.8, 2.0)
    style = rng.integers(3)
    wpx, hpx = int(length * 60), int(h * 60)
    if style == 0:
        img = tx.bricks(rng, wpx, hpx, base_rgb=rng.integers(90, 200, 3))
    elif style == 1:
        img = cv2.resize(tx.planks(rng, hpx, wpx).transpose(1, 0, 2), (wpx, hpx))
    else:  # a concrete wall with a painted mural (a photo) on it
        img = tx.colorize(tx.fractal_noise(rng, hpx, wpx, octaves=6), (110, 110, 105), (190, 188, 180))
        photo = photos.get(str(rng.choice(tx.PHOTO_NAMES)))
        mw = int(wpx * 0.5)
        mh = min(int(mw * photo.shape[0] / photo.shape[1]), hpx - 4)
        x0 = int(rng.integers(2, wpx - mw - 1))
        img[2:2 + mh, x0:x0 + mw] = cv2.resize(photo, (mw, mh), interpolation=cv2.INTER_AREA)
    img = season.wall_foot(img, 60.0)
    a, b = center - t * length / 2, center + t * length / 2
    return [wall(a, b, -h, 0.0, Texture.from_image(img), two_sided=True)], length / 2


def _place(rng, photos, season, k, p, t, n, side, free, placed, quads, lights) -> bool:
    """Try to put one random object beside path point p (tangent t, left normal n) on `side`."""
    roll = rng.random()
    if roll < 0.22:
        off = rng.uniform(6.5, 11)
        c = p[:2] + n * side * off
        label = f"{chr(65 + k % 26)}{k}{'LR'[side > 0]}"
        width, depth, height = rng.uniform(6, 12), rng.uniform(5, 9), rng.uniform(4, 12)
        r = max(width, depth) / 2 + 0.5
        cc = c + n * side * r * 0.5
        if not free(cc, r, clearance=5.0):  # checked before the (costly) facades are made
            return False
        quads += _building(rng, photos, season, c, t, side, label, width, depth, height)
        placed.append((cc, r))
    elif roll < 0.5:
        c = p[:2] + n * side * rng.uniform(3, 7) + t * rng.uniform(-1, 1)
        if not free(c, 1.5):
            return False
        quads += _tree(rng, season, *c)
        placed.append((c, 1.5))
    elif roll < 0.62:
        c = p[:2] + n * side * rng.uniform(2.5, 3.5)
        if not free(c, 0.3):
            return False
        qs, light = _lamp(rng, *c)
        quads += qs
        lights.append(light)
        placed.append((c, 0.3))
    elif roll < 0.8:
        c = p[:2] + n * side * rng.uniform(3.5, 7)
        if not free(c, 1.8):
            return False
        quads += _poster(rng, photos, c, t, side)
        placed.append((c, 1.8))
    else:
        c = p[:2] + n * side * rng.uniform(3, 6)
        qs, r = _fence(rng, photos, season, c, t, side)
        if not free(c, r):
            return False
        quads += qs
        placed.append((c, r))
    return True


def outdoor_world(path: np.ndarray, seed: int = 1, density: float = 1.0, season: str = "summer") -> World:
    """Textured ground with a gravel path along the route, and on both sides buildings, trees, lamps,
    billboards and fences at 2-15 m, more trees at 15-40 m, hills and sky at infinity. Every season has the
    same geometry and objects (tnr_air/sim/seasons.py)."""
    rng = np.random.default_rng(seed)
    season_ = Season(season, seed)
    photos = PhotoLibrary()
    quads = _ground(rng, photos, path, margin_m=70.0, season=season_)
    lights: list[PointLight] = []
    placed: list[tuple[np.ndarray, float]] = []  # footprint centre, radius

    def free(c, r, clearance=2.0):
        if distance_to_path(c[None], path)[0] < r + clearance:
            return False
        return all(np.linalg.norm(c - pc) > r + pr + 0.3 for pc, pr in placed)

    # objects also stand beyond both ends of the route, so that its first and last views are not empty
    pts, tang = _resample(_extended(path, 20.0), 3.0 / density)
    for k, (p, t) in enumerate(zip(pts, tang)):
        n = np.array([-t[1], t[0]])
        for side in (-1, 1):
            for _attempt in range(3):  # a slot blocked by a neighbour gets another kind of object
                if _place(rng, photos, season_, k, p, t, n, side, free, placed, quads, lights):
                    break
        # far trees give the depth spread between near objects and the hills at infinity
        for _ in range(2):
            side = rng.choice((-1, 1))
            c = p[:2] + n * side * rng.uniform(15, 40) + t * rng.uniform(-2, 2)
            if free(c, 1.5, clearance=12.0):
                quads += _tree(rng, season_, *c)
                placed.append((c, 1.5))
    return World("outdoor", quads, lights, build_skybox(seed, season_), indoor=False, background_rgb=(120, 130, 110),
                 draw_distance_m=150.0, path=path)


# --- corridor --------------------------------------------------------------------------------------------------

WALL_PX_PER_M = 96


def _corridor_panel(rng, photos, section_rgb, kind: str, label: str, height_m: float) -> np.ndarray:
    """One 1 m wide wall panel: plain paint (low texture), a door, a poster, a notice board or a radiator."""
    w, h = WALL_PX_PER_M, int(height_m * WALL_PX_PER_M)
    base = np.asarray(section_rgb, np.float32)
    n = tx.fractal_noise(rng, h, w, octaves=4, base_cells=2)
    img = tx.grain(rng, tx.colorize(n, base * 0.92, np.minimum(base * 1.04, 255)), 2.5)
    px = WALL_PX_PER_M
    skirting = h - int(0.1 * px)
    img[skirting:] = (70, 60, 55)
    img[int(h - 1.0 * px):int(h - 0.96 * px)] = (base * 0.7).astype(np.uint8)  # a rail at 1 m
    if kind == "door":
        d0, d1 = int(0.08 * px), int(0.92 * px)
        top = int(h - 2.05 * px)
        cv2.rectangle(img, (d0 - 4, top - 4), (d1 + 4, skirting), (60, 55, 50), -1)
        door = cv2.resize(tx.planks(rng, h, d1 - d0).transpose(1, 0, 2), (d1 - d0, skirting - top))
        img[top:skirting, d0:d1] = door
        cv2.circle(img, (d1 - 10, int(h - 1.0 * px)), 4, (200, 190, 150), -1)
        cv2.rectangle(img, (d0 + 10, top - int(0.3 * px)), (d1 - 10, top - 8), (235, 235, 235), -1)
        cv2.putText(img, label, (d0 + 12, top - 14), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (20, 20, 20), 1, cv2.LINE_AA)
    elif kind == "poster":
        photo = photos.get(str(rng.choice(tx.PHOTO_NAMES)))
        pw = int(0.8 * px)
        ph = int(pw * photo.shape[0] / photo.shape[1])
        y0 = int(h - 1.8 * px)
        img[y0:y0 + ph, 10:10 + pw] = cv2.resize(photo, (pw, ph), interpolation=cv2.INTER_AREA)
    elif kind == "board":
        y0 = int(h - 1.85 * px)
        cv2.rectangle(img, (6, y0), (w - 6, y0 + int(0.7 * px)), (150, 110, 70), -1)
        for _ in range(4):  # paper notes with text lines
            x, y = int(rng.integers(8, w - 40)), int(rng.integers(y0 + 4, y0 + int(0.5 * px)))
            cv2.rectangle(img, (x, y), (x + 30, y + 22), (245, 245, 240), -1)
            for li in range(3):
                ly = y + 5 + 6 * li
                cv2.line(img, (x + 3, ly), (x + 27 - int(rng.integers(0, 10)), ly), (40, 40, 40), 1)
    elif kind == "radiator":
        y0, y1 = int(h - 0.75 * px), int(h - 0.2 * px)
        cv2.rectangle(img, (8, y0), (w - 8, y1), (225, 225, 220), -1)
        for x in range(12, w - 10, 8):
            cv2.line(img, (x, y0 + 3), (x, y1 - 3), (170, 170, 165), 2)
    elif kind == "extinguisher":
        cv2.rectangle(img, (40, int(h - 0.9 * px)), (56, int(h - 0.4 * px)), (200, 20, 20), -1)
        cv2.putText(img, label, (20, int(h - 1.4 * px)), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (30, 30, 30), 1)
    return img


def corridor_world(path: np.ndarray, seed: int = 1, width_m: float = 2.0, height_m: float = 2.7) -> World:
    """Corridors on a 1 m grid: every cell within width/2 of the path is floor; walls stand on every edge
    between floor and not-floor. Painted walls are low-texture; doors, radiators and lamps repeat."""
    rng = np.random.default_rng(seed)
    photos = PhotoLibrary()
    lo = np.floor(path[:, :2].min(axis=0)) - width_m - 2
    hi = np.ceil(path[:, :2].max(axis=0)) + width_m + 2
    nx, ny = int(hi[0] - lo[0]), int(hi[1] - lo[1])
    cx = lo[0] + 0.5 + np.arange(nx)
    cy = lo[1] + 0.5 + np.arange(ny)
    gx, gy = np.meshgrid(cx, cy, indexing="ij")
    free = (distance_to_path(np.stack([gx.ravel(), gy.ravel()], 1), path) < width_m / 2).reshape(nx, ny)
    z_ceiling = -height_m
    floor_tex = []
    for _ in range(8):
        f = tx.fractal_noise(rng, 96, 96, octaves=5, base_cells=3)
        img = tx.grain(rng, tx.colorize(f, (120, 110, 95), (170, 160, 140)), 5)
        cv2.rectangle(img, (0, 0), (95, 95), (90, 85, 75), 1)  # tile joints
        for _ in range(int(rng.integers(0, 4))):  # scuffs
            p = tuple(int(v) for v in rng.integers(0, 96, 2))
            cv2.ellipse(img, p, (int(rng.integers(3, 12)), 2), float(rng.uniform(0, 180)), 0, 360, (95, 85, 75), -1)
        floor_tex.append(Texture.from_image(img))
    ceil_img = tx.grain(rng, np.full((96, 96, 3), 228, np.uint8), 3)
    cv2.rectangle(ceil_img, (0, 0), (95, 95), (180, 180, 180), 2)
    ceil_tex = Texture.from_image(ceil_img)
    lamp_tex = Texture.from_image(np.full((8, 32, 3), (255, 250, 235), np.uint8))
    quads: list[Quad] = []
    lights: list[PointLight] = []
    # muted paint, one colour per 12 m section: long stretches look alike, as in real buildings
    section_colours = [np.clip(rng.integers(165, 225) + rng.integers(-18, 18, 3), 0, 255) for _ in range(6)]
    panel_kinds = ["plain"] * 6 + ["door", "door", "radiator", "poster", "board", "extinguisher"]
    door_no = 100
    for i in range(nx):
        for j in range(ny):
            if not free[i, j]:
                continue
            x0, y0 = lo[0] + i, lo[1] + j
            quads.append(horizontal(x0, y0, 1.0, 1.0, 0.0, floor_tex[rng.integers(len(floor_tex))]))
            quads.append(horizontal(x0, y0, 1.0, 1.0, z_ceiling, ceil_tex, from_above=False))
            if (i + j) % 3 == 0:  # a ceiling lamp every few cells: repeated structure
                lamp = horizontal(x0 + 0.35, y0 + 0.1, 0.3, 0.8, z_ceiling + 0.03, lamp_tex, from_above=False)
                lamp.layer = LAYER_OBJECT  # a fixture hangs below the ceiling: depth-sorted, not ground
                lamp.self_lit = True
                quads.append(lamp)
                lights.append(PointLight(np.array([x0 + 0.5, y0 + 0.5, z_ceiling + 0.2]), (1.0, 0.97, 0.9),
                                         0.8, 2.5))
            centre = (x0 + 0.5, y0 + 0.5)
            section = section_colours[int((x0 + y0) // 12) % len(section_colours)]
            for di, dj, a, b in ((1, 0, (x0 + 1, y0), (x0 + 1, y0 + 1)), (-1, 0, (x0, y0), (x0, y0 + 1)),
                                 (0, 1, (x0, y0 + 1), (x0 + 1, y0 + 1)), (0, -1, (x0, y0), (x0 + 1, y0))):
                ii, jj = i + di, j + dj
                if 0 <= ii < nx and 0 <= jj < ny and free[ii, jj]:
                    continue
                kind = panel_kinds[rng.integers(len(panel_kinds))]
                door_no += 1
                img = _corridor_panel(rng, photos, section, kind, f"{door_no}", height_m)
                quads.append(facing_wall(a, b, z_ceiling, 0.0, Texture.from_image(img), centre))
    for q in quads:
        q.max_distance_m = 45.0
    return World("corridor", quads, lights, None, indoor=True, background_rgb=(30, 30, 30),
                 draw_distance_m=45.0, path=path)
