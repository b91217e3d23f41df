"""A sky box at infinity: sky, clouds or stars, and a ridge of distant hills on the horizon.

Only the camera's rotation moves it, as real distant content does, so a pure yaw of the camera shifts it by
exactly f * tan(angle) and a sideways move not at all.
"""

from __future__ import annotations

import functools
from typing import Optional

import numpy as np
import cv2

from tnr_air.sim.seasons import Season
from tnr_air.sim.textures import Texture, fractal_noise
from tnr_air.sim.world import LAYER_OBJECT, Quad, SkyBox

FACE_PX = 512
PANO_W, PANO_H = 2048, 1024  # azimuth 0..360 deg x elevation +90..-90 deg

# (origin, u, v) of each face of a cube of half-size 1 around the camera, fronts facing inwards
_FACES = {
    "north": ((1, -1, -1), (0, 2, 0), (0, 0, 2)),
    "east": ((1, 1, -1), (-2, 0, 0), (0, 0, 2)),
    "south": ((-1, 1, -1), (0, -2, 0), (0, 0, 2)),
    "west": ((-1, -1, -1), (2, 0, 0), (0, 0, 2)),
    "up": ((-1, -1, -1), (0, 2, 0), (2, 0, 0)),
    "down": ((1, -1, 1), (0, 2, 0), (-2, 0, 0)),
}

_COLOURS = {  # horizon, zenith, cloud, hills, ground below the horizon
    "day": ((205, 220, 240), (60, 115, 200), (250, 250, 252), (95, 115, 110), (120, 130, 105)),
    "dusk": ((250, 150, 85), (35, 35, 85), (190, 110, 120), (45, 38, 48), (55, 45, 45)),
    "night": ((14, 16, 30), (2, 3, 9), (22, 24, 36), (4, 4, 7), (5, 5, 7)),
}


def _seamless(noise: np.ndarray) -> np.ndarray:
    """Make a noise field wrap around in azimuth (axis 1): blend it with itself shifted by half a turn,
    weighted so that the seam of each copy falls where that copy has no weight."""
    w = noise.shape[1]
    wgt = (0.5 - 0.5 * np.cos(2 * np.pi * (np.arange(w) + 0.5) / w)).astype(np.float32)
    out = noise * wgt + np.roll(noise, w // 2, axis=1) * (1 - wgt)
    lo, hi = float(out.min()), float(out.max())
    return (out - lo) / max(hi - lo, 1e-6)


def _panorama(rng: np.random.Generator, condition: str, season: Optional[Season] = None) -> np.ndarray:
    colours = _COLOURS[condition]
    if season is not None and not season.summer:  # the hills and the land below the horizon change
        colours = colours[:3] + (season.hills(colours[3], colours[0]), season.hills(colours[4], colours[0]))
    horizon, zenith, cloud, hills, ground = (np.asarray(c, np.float32) for c in colours)
    el = np.linspace(90, -90, PANO_H, dtype=np.float32)[:, None]  # degrees, row 0 = zenith
    up = np.clip(el / 90.0, 0, 1) ** 0.6
    img = (horizon + up[..., None] * (zenith - horizon)) * np.ones((1, PANO_W, 1), np.float32)
    clouds = _seamless(fractal_noise(rng, PANO_H // 2, PANO_W // 2, octaves=7, base_cells=6))
    clouds = cv2.resize(clouds, (PANO_W, PANO_H))
    cover = np.clip((clouds - 0.5) * 3.0, 0, 1) * (el > 1.0)
    img += cover[..., None] * (cloud - img) * 0.9
    if condition == "night":
        n_stars = 2500
        r = rng.integers(0, PANO_H // 2 - 10, n_stars)
        c = rng.integers(0, PANO_W - 1, n_stars)
        b = rng.uniform(80, 255, n_stars).astype(np.float32)[:, None]
        img[r, c] = b
        img[r, c + 1] = b * 0.6  # two pixels wide, so that a star survives the warp's interpolation
    # the hill ridge: periodic noise in azimuth gives its elevation, 0.5 to 6 degrees
    ridge = _seamless(fractal_noise(rng, 1, PANO_W, octaves=7, base_cells=5))[0]
    ridge_el = 0.5 + 5.5 * ridge
    texture = _seamless(fractal_noise(rng, PANO_H // 4, PANO_W // 4, octaves=5, base_cells=40))
    texture = cv2.resize(texture, (PANO_W, PANO_H))[..., None]
    hill = np.broadcast_to(el < ridge_el[None, :], (PANO_H, PANO_W))
    img[hill] = hills * (0.75 + 0.5 * texture[hill])
    below = np.broadcast_to(el < 0, (PANO_H, PANO_W))
    img[below] = ground * (0.8 + 0.4 * texture[below])
    if condition == "night":  # lights of distant houses on the hills
        for _ in range(120):
            cc = int(rng.integers(0, PANO_W))
            rr = int(PANO_H / 2 - rng.uniform(0.1, ridge_el[cc] - 0.1) * PANO_H / 180)
            cv2.circle(img, (cc, rr), 1, (255, 200, 120), -1, cv2.LINE_AA)
    return np.clip(img, 0, 255).astype(np.uint8)


def _face_image(pano: np.ndarray, origin, u, v) -> np.ndarray:
    s = (np.arange(FACE_PX, dtype=np.float32) + 0.5) / FACE_PX
    a, b = np.meshgrid(s, s)
    o, uu, vv = (np.asarray(x, np.float32) for x in (origin, u, v))
    d = o + a[..., None] * uu + b[..., None] * vv
    az = np.degrees(np.arctan2(d[..., 1], d[..., 0])) % 360.0
    el = np.degrees(np.arctan2(-d[..., 2], np.hypot(d[..., 0], d[..., 1])))
    map_x = (az / 360.0 * PANO_W).astype(np.float32)
    map_y = ((90.0 - el) / 180.0 * (PANO_H - 1)).astype(np.float32)
    return cv2.remap(pano, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)


def sky_faces(seed: int, condition: str, season: Optional[Season] = None) -> list[Quad]:
    """The six sky-box quads for one condition (the same clouds and hills for every condition and season of a
    seed; the season colours the hills)."""
    if condition not in _COLOURS:
        raise ValueError(f"no sky for condition {condition!r}; choose one of {', '.join(_COLOURS)}")
    pano = _panorama(np.random.default_rng(seed), condition, season)
    quads = []
    for origin, u, v in _FACES.values():
        tex = Texture.from_image(_face_image(pano, origin, u, v))
        quads.append(Quad(np.asarray(origin, float), np.asarray(u, float), np.asarray(v, float), tex,
                          False, LAYER_OBJECT, self_lit=True))
    return quads


def build_skybox(seed: int, season: Optional[Season] = None) -> SkyBox:
    """A sky box whose faces are made on first use of each condition (each takes a fraction of a second)."""
    return SkyBox(seed=seed, make_faces=functools.partial(sky_faces, season=season))
