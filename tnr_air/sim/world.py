"""The simulated world: textured planar quads, point lights and a sky box.

A quad is a parallelogram `origin + a*u + b*v` (a, b in [0, 1]); texture column 0..W runs along `u`, row
0..H along `v`. Its front is the side from which the texture reads the right way round (u to the right, v
downwards), i.e. the side that u x v points away from. One-sided quads are culled from behind.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from tnr_air.sim.textures import Texture

LAYER_GROUND = 0  # ground, floors and ceilings: drawn first, they never cover anything standing on them
LAYER_OBJECT = 1  # everything else, drawn back to front


@dataclass
class Quad:
    origin: np.ndarray  # (3,) world position of texture pixel (0, 0)
    u: np.ndarray  # (3,) edge along texture columns
    v: np.ndarray  # (3,) edge along texture rows
    texture: Texture
    two_sided: bool = False
    layer: int = LAYER_OBJECT
    self_lit: bool = False  # lamps, screens: the scene's lighting does not darken them
    max_distance_m: float = float("inf")  # small things are not drawn beyond this
    # level of detail for ground grids: a tile is replaced by its children while the camera is closer than
    # `lod_open_m` to its centre, and is drawn only while its parent (centre, distance) is open
    lod_open_m: float = 0.0
    lod_parent_center: Optional[np.ndarray] = None
    lod_parent_open_m: float = float("inf")

    def corners(self) -> np.ndarray:
        o, u, v = self.origin, self.u, self.v
        return np.stack([o, o + u, o + u + v, o + v])


@dataclass(frozen=True)
class PointLight:
    position: np.ndarray  # (3,) world NED
    rgb: tuple[float, float, float] = (1.0, 0.85, 0.6)
    intensity: float = 1.0  # light at `radius_m` from the lamp, relative to full daylight
    radius_m: float = 6.0


@dataclass
class SkyBox:
    """Six faces at infinity (only the camera's rotation moves them), one texture set per condition,
    made on first use by `make_faces(seed, condition)`."""

    seed: int
    make_faces: Callable[[int, str], list[Quad]]
    _faces: dict[str, list[Quad]] = field(default_factory=dict)

    def faces(self, condition: str) -> list[Quad]:
        if condition not in self._faces:
            self._faces[condition] = self.make_faces(self.seed, condition)
        return self._faces[condition]


@dataclass
class World:
    name: str
    quads: list[Quad]
    lights: list[PointLight] = field(default_factory=list)
    sky: Optional[SkyBox] = None
    indoor: bool = False
    background_rgb: tuple[int, int, int] = (0, 0, 0)  # where no quad and no sky is drawn
    draw_distance_m: float = 120.0
    path: Optional[np.ndarray] = None  # (N, 3) the route the scene was built around, if any

    def __post_init__(self) -> None:
        self.refresh()

    def refresh(self) -> None:
        """Rebuild the packed arrays the renderer uses; call it after changing `quads`."""
        n = len(self.quads)
        self.corners = np.zeros((n, 4, 3))
        self.normals = np.zeros((n, 3))
        for i, q in enumerate(self.quads):
            self.corners[i] = q.corners()
            nrm = np.cross(q.u, q.v)
            self.normals[i] = nrm / max(np.linalg.norm(nrm), 1e-12)
        self.us = np.array([q.u for q in self.quads], float).reshape(n, 3)
        self.vs = np.array([q.v for q in self.quads], float).reshape(n, 3)
        self.centroids = self.corners.mean(axis=1)
        self.radii = np.linalg.norm(self.corners - self.centroids[:, None], axis=2).max(axis=1)
        self.two_sided = np.array([q.two_sided for q in self.quads], bool)
        self.layers = np.array([q.layer for q in self.quads], int)
        self.max_distance = np.array([q.max_distance_m for q in self.quads], float)
        self.lod_open = np.array([q.lod_open_m for q in self.quads], float)
        self.lod_parent_open = np.array([q.lod_parent_open_m for q in self.quads], float)
        self.lod_parent_center = np.array([q.lod_parent_center if q.lod_parent_center is not None
                                           else self.centroids[i] for i, q in enumerate(self.quads)],
                                          float).reshape(n, 3)


# --- building blocks ------------------------------------------------------------------------------------------

def wall(p0, p1, z_top_m: float, z_bottom_m: float, texture: Texture, two_sided: bool = False,
         layer: int = LAYER_OBJECT, self_lit: bool = False) -> Quad:
    """A vertical quad from horizontal point p0 to p1 (x, y); its front is the side from which p0 -> p1
    runs to the viewer's right."""
    p0 = np.array([p0[0], p0[1], z_top_m], float)
    p1 = np.array([p1[0], p1[1], z_top_m], float)
    return Quad(p0, p1 - p0, np.array([0.0, 0.0, z_bottom_m - z_top_m]), texture, two_sided, layer, self_lit)


def facing_wall(a, b, z_top_m: float, z_bottom_m: float, texture: Texture, viewer_xy,
                two_sided: bool = False) -> Quad:
    """A vertical quad between a and b whose front faces the point `viewer_xy`."""
    q = wall(a, b, z_top_m, z_bottom_m, texture, two_sided)
    to_viewer = np.array([viewer_xy[0], viewer_xy[1], q.origin[2]]) - q.origin
    if np.dot(np.cross(q.u, q.v), to_viewer) > 0:  # front would face away: swap the ends
        q = wall(b, a, z_top_m, z_bottom_m, texture, two_sided)
    return q


def horizontal(x0: float, y0: float, size_x_m: float, size_y_m: float, z_m: float, texture: Texture,
               from_above: bool = True) -> Quad:
    """A ground/floor tile (front up, seen from above) or a ceiling tile (front down)."""
    if from_above:
        return Quad(np.array([x0, y0, z_m]), np.array([size_x_m, 0, 0.0]), np.array([0, size_y_m, 0.0]),
                    texture, False, LAYER_GROUND)
    return Quad(np.array([x0, y0, z_m]), np.array([0, size_y_m, 0.0]), np.array([size_x_m, 0, 0.0]),
                texture, False, LAYER_GROUND)


def billboard_cross(x: float, y: float, z_bottom_m: float, width_m: float, height_m: float,
                    texture: Texture, angle_rad: float = 0.0) -> list[Quad]:
    """Two crossed vertical two-sided quads (a tree crown, a bush): they look solid from every side."""
    quads = []
    for a in (angle_rad, angle_rad + np.pi / 2):
        d = 0.5 * width_m * np.array([np.cos(a), np.sin(a)])
        quads.append(wall((x - d[0], y - d[1]), (x + d[0], y + d[1]), z_bottom_m - height_m, z_bottom_m,
                          texture, two_sided=True))
    return quads


def box(x: float, y: float, size_x_m: float, size_y_m: float, height_m: float, side_textures: list[Texture],
        top: Optional[Texture] = None, z_ground_m: float = 0.0) -> list[Quad]:
    """A closed box on the ground with its faces outwards (walls, pillars, kiosks). `side_textures` gives
    the north, west, south and east faces (cycled when shorter)."""
    hx, hy = size_x_m / 2, size_y_m / 2
    c = [(x + hx, y + hy), (x + hx, y - hy), (x - hx, y - hy), (x - hx, y + hy)]
    zt = z_ground_m - height_m
    quads = [wall(c[i], c[(i + 1) % 4], zt, z_ground_m, side_textures[i % len(side_textures)])
             for i in range(4)]  # corners run anticlockwise seen from above, so every front faces out
    if top is not None:
        quads.append(horizontal(x - hx, y - hy, size_x_m, size_y_m, zt, top))
    return quads
