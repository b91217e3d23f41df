"""Renders a `World` through a pinhole camera: one homography warp per visible quad, back to front.

Each planar quad maps to the image by an exact homography H = K [R u, R v, R (o - c)] (quad coordinates
(a, b) in [0, 1]^2 -> image pixel); inverting it per pixel and sampling the texture with cv2.remap draws the
quad with perfect perspective and depth: no mesh, no GPU.
Quads are drawn sky first, then ground, then objects from far to near (painter's algorithm); a quad that
crosses the near plane is clipped there and drawn through the mask of its clipped outline.
"""

from __future__ import annotations

from typing import Optional, Sequence

import cv2
import numpy as np

from tnr_air.sim.geometry import PinholeCamera, cam_from_world
from tnr_air.sim.lighting import Lighting, Look, corner_light, finish, fog_amount, headlight_on, look_for, noise_bank
from tnr_air.sim.world import Quad, World
from tnr_air.values import Pose

NEAR_M = 0.05


def clip_near(points_cam: np.ndarray, near_m: float) -> np.ndarray:
    """Clip a convex polygon (K, 3) in camera coordinates to z >= near (Sutherland-Hodgman on one plane)."""
    out = []
    n = len(points_cam)
    for i in range(n):
        a, b = points_cam[i], points_cam[(i + 1) % n]
        a_in, b_in = a[2] >= near_m, b[2] >= near_m
        if a_in:
            out.append(a)
        if a_in != b_in:
            t = (near_m - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out) if out else np.zeros((0, 3))


LIGHT_GRID = 4  # light-map samples per side: light is bilinear between the corners, so few are needed
_GRID_T = np.linspace(0.0, 1.0, LIGHT_GRID, dtype=np.float32)


def _light_grid(corner_light: np.ndarray) -> np.ndarray:
    """Bilinear light map (G, G, 3) from the light at corners 0 (0,0), 1 (1,0), 2 (1,1), 3 (0,1)."""
    c = np.asarray(corner_light, np.float32)
    a = _GRID_T[None, :, None]  # along u (columns)
    b = _GRID_T[:, None, None]  # along v (rows)
    return ((1 - a) * (1 - b) * c[0] + a * (1 - b) * c[1] + a * b * c[2] + (1 - a) * b * c[3]).astype(np.float32)


class Renderer:
    """Draws one world through one camera. Reuse it across frames: it keeps its work buffers (so one
    renderer serves one thread; make one per thread)."""

    def __init__(self, world: World, camera: PinholeCamera, near_m: float = NEAR_M) -> None:
        self.world = world
        self.camera = camera
        self.near_m = near_m
        self._lamp_pos = np.array([lt.position for lt in world.lights], float).reshape(-1, 3)
        self._lamp_rgb = np.array([np.asarray(lt.rgb) * lt.intensity for lt in world.lights], float).reshape(-1, 3)
        self._lamp_radius = np.array([lt.radius_m for lt in world.lights], float)
        self._frame = np.zeros((camera.height, camera.width, 3), np.uint8)
        self._light = np.ones((camera.height, camera.width, 3), np.float32)
        self._ones = np.ones((camera.height, camera.width, 3), np.float32)
        self._mask = np.zeros((camera.height, camera.width), np.uint8)
        self._noise = noise_bank(camera.height, camera.width)
        self._xs = np.arange(camera.width, dtype=np.float32)
        self._ys = np.arange(camera.height, dtype=np.float32)

    # --- public ---------------------------------------------------------------------------------------------

    def render(self, pose: Pose, lighting: Optional[Lighting] = None, t_s: float = 0.0,
               body_velocity: Optional[Sequence[float]] = None) -> np.ndarray:
        """An RGB uint8 image (H, W, 3) of the world seen from `pose` (the body pose; the camera looks along
        body x). `body_velocity` = (forward, right, down m/s, yaw rate rad/s) sets the motion blur."""
        lighting = lighting or Lighting()
        look = look_for(lighting.condition, self.world.indoor)
        raw = self.render_raw(pose, look, lighting)
        motion = self._image_motion_px(body_velocity) if body_velocity is not None else (0.0, 0.0)
        rng = np.random.default_rng((lighting.seed, int(round(t_s * 1000)) & 0xFFFFFFFF))
        return finish(raw, look, lighting, t_s, rng, motion, self._noise)

    def render_raw(self, pose: Pose, look: Look, lighting: Lighting) -> np.ndarray:
        """The image before exposure, blur and noise (a new array)."""
        frame = self._frame
        frame[:] = self.world.background_rgb
        rot = cam_from_world(pose)
        cam_pos = pose.position
        # spatially varying light (lamps, headlight) needs a per-pixel light buffer; daylight is one
        # gain per quad, applied while drawing
        lightmap = look.lamps > 0 or (headlight_on(lighting) and look.headlight > 0)
        if lightmap:
            self._light[:] = 1.0
        if self.world.sky is not None and look.sky != "none":
            for q in self.world.sky.faces(look.sky):
                self._draw_sky(q, rot)
        self._draw_world(rot, cam_pos, look, lighting, lightmap)
        if lightmap:
            lit = frame.astype(np.float32)
            lit *= self._light
            return np.clip(lit, 0, 255).astype(np.uint8)
        return frame.copy()

    # --- internals ------------------------------------------------------------------------------------------

    def _image_motion_px(self, v: Sequence[float]) -> tuple[float, float]:
        """Image speed (px/s) of a point 5 m ahead at the image centre: yaw and sideways/vertical motion."""
        fwd, right, down, yaw_rate = (float(a) for a in v)
        ref_depth_m = 5.0
        return (-self.camera.fx * (yaw_rate + right / ref_depth_m), -self.camera.fy * down / ref_depth_m)

    def _outline(self, pts_cam: np.ndarray) -> Optional[np.ndarray]:
        """Image polygon (K, 2) of a quad's camera-frame corners, clipped to the near plane; None if hidden."""
        if pts_cam[:, 2].min() < self.near_m:
            pts_cam = clip_near(pts_cam, self.near_m)
            if len(pts_cam) < 3:
                return None
        cam = self.camera
        uv = np.empty((len(pts_cam), 2))
        uv[:, 0] = cam.fx * pts_cam[:, 0] / pts_cam[:, 2] + cam.cx
        uv[:, 1] = cam.fy * pts_cam[:, 1] / pts_cam[:, 2] + cam.cy
        if (uv[:, 0].max() < 0 or uv[:, 0].min() > cam.width or uv[:, 1].max() < 0
                or uv[:, 1].min() > cam.height):
            return None
        return uv

    def _homographies(self, rot: np.ndarray, u: np.ndarray, v: np.ndarray, origin_rel: np.ndarray) -> np.ndarray:
        """Inverse homographies (M, 3, 3): image pixel -> quad coordinates (a, b) in [0, 1]^2."""
        cols = np.stack([u @ rot.T, v @ rot.T, origin_rel @ rot.T], axis=2)  # (M, 3, 3), columns u, v, o
        return np.linalg.inv(self.camera.K[None] @ cols)

    def _draw_sky(self, q: Quad, rot: np.ndarray) -> None:
        pts = q.corners() @ rot.T
        uv = self._outline(pts)
        if uv is not None:
            # one mip level for all faces (from texels per radian vs pixels per radian), so no seams show
            ratio = q.texture.width / (np.pi / 2) / self.camera.fx
            lvl = min(max(int(np.log2(max(ratio, 1.0))), 0), len(q.texture.levels) - 1)
            hi = self._homographies(rot, q.u[None], q.v[None], q.origin[None])[0]
            self._draw(q, uv, 0.0, hi, None, None, light_map=None, level=lvl)

    def _draw_world(self, rot: np.ndarray, cam_pos: np.ndarray, look: Look, lighting: Lighting,
                    lightmap: bool) -> None:
        w, cam = self.world, self.camera
        if not w.quads:
            return
        dist = np.linalg.norm(w.centroids - cam_pos, axis=1)
        # signed distance of the camera from each quad's plane, negative on the front side; a camera in
        # the plane sees the quad edge-on (nothing to draw, and a singular homography)
        plane_m = np.einsum("nd,nd->n", w.normals, cam_pos - w.corners[:, 0])
        facing = np.where(w.two_sided, np.abs(plane_m) > 1e-6, plane_m < -1e-6)
        in_range = (dist - w.radii < np.minimum(w.draw_distance_m, w.max_distance))
        lod = ((np.linalg.norm(w.lod_parent_center - cam_pos, axis=1) < w.lod_parent_open)
               & (dist >= w.lod_open))
        cand = np.nonzero(facing & in_range & lod)[0]
        cam_corners = (w.corners[cand] - cam_pos) @ rot.T  # (M, 4, 3)
        z = cam_corners[:, :, 2]
        keep = z.max(axis=1) > self.near_m
        cand, cam_corners, z = cand[keep], cam_corners[keep], z[keep]
        # quads wholly in front of the near plane: project, cull and measure them all at once
        front = z.min(axis=1) >= self.near_m
        zs = np.where(front[:, None], z, 1.0)
        uv_all = np.empty(cam_corners.shape[:2] + (2,))
        uv_all[..., 0] = cam.fx * cam_corners[..., 0] / zs + cam.cx
        uv_all[..., 1] = cam.fy * cam_corners[..., 1] / zs + cam.cy
        lo, hi_ = uv_all.min(axis=1), uv_all.max(axis=1)
        on_screen = (hi_[:, 0] >= 0) & (lo[:, 0] <= cam.width) & (hi_[:, 1] >= 0) & (lo[:, 1] <= cam.height)
        x, y = uv_all[..., 0], uv_all[..., 1]
        area_all = 0.5 * np.abs(np.sum(x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y, axis=1))
        # sub-pixel quads add nothing a camera would resolve
        keep_front = front & on_screen & (area_all >= 0.5)
        outlines: dict[int, np.ndarray] = {int(k): uv_all[k] for k in np.nonzero(keep_front)[0]}
        areas = {int(k): float(area_all[k]) for k in outlines}
        for k in np.nonzero(~front)[0]:
            uv = self._outline(cam_corners[k])
            if uv is not None:
                outlines[int(k)] = uv
                areas[int(k)] = float(cam.width * cam.height)  # close up: the finest level
        if not outlines:
            return
        sel = np.array(sorted(outlines))
        vis = cand[sel]
        order = np.lexsort((-dist[vis], w.layers[vis]))  # layer first, then far to near
        inv_h = self._homographies(rot, w.us[vis], w.vs[vis], w.corners[vis, 0] - cam_pos)
        light = corner_light(look, lighting, w.corners[vis], w.normals[vis], w.two_sided[vis],
                             self._lamp_pos, self._lamp_rgb, self._lamp_radius, cam_pos, rot[2])
        fog = fog_amount(look, dist[vis])
        fog_rgb = np.asarray(look.fog_rgb, float)
        ones = np.ones((4, 3))
        for j in order:
            q = w.quads[vis[j]]
            k = int(sel[j])
            night_tex = look.night_textures and q.texture.night_levels is not None
            corner = ones if (q.self_lit or night_tex) else light[j]
            if lightmap and np.ptp(corner, axis=0).max() > 0.03:
                self._draw(q, outlines[k], areas[k], inv_h[j], None, None, light_map=corner, night=night_tex)
            else:  # light even across the quad: one gain, and (with a light buffer) light 1 under it
                gain = corner.mean(axis=0) * (1.0 - fog[j])
                self._draw(q, outlines[k], areas[k], inv_h[j], gain, fog_rgb * fog[j], light_map=None,
                           night=night_tex, reset_light=lightmap)

    def _draw(self, q: Quad, uv: np.ndarray, area_px: float, inv_h: np.ndarray, gain: Optional[np.ndarray],
              offset: Optional[np.ndarray], light_map: Optional[np.ndarray], night: bool = False,
              level: Optional[int] = None, reset_light: bool = False) -> None:
        cam = self.camera
        x0, y0 = max(int(uv[:, 0].min()), 0), max(int(uv[:, 1].min()), 0)
        x1, y1 = min(int(uv[:, 0].max()) + 2, cam.width), min(int(uv[:, 1].max()) + 2, cam.height)
        rw, rh = x1 - x0, y1 - y0
        if rw <= 0 or rh <= 0:
            return
        tex = q.texture
        lvl = tex.level_for(area_px) if level is None else level
        src = (tex.night_levels if night else tex.levels)[lvl]
        map_x, map_y = self._maps(inv_h, src.shape[1], src.shape[0], x0, y0, rw, rh, False)
        patch = cv2.remap(src, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        mask = self._mask[:rh, :rw]
        mask[:] = 0
        pts = np.round((uv - (x0, y0)) * 16).astype(np.int32)
        cv2.fillConvexPoly(mask, pts, 255, cv2.LINE_8, 4)
        if tex.alpha_levels is not None:
            alpha = cv2.remap(tex.alpha_levels[lvl], map_x, map_y, cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            cv2.threshold(alpha, 127, 255, cv2.THRESH_BINARY, dst=alpha)
            cv2.bitwise_and(mask, alpha, dst=mask)
        if gain is not None and (offset is not None or np.any(np.abs(gain - 1.0) > 1e-3)):
            m = np.zeros((3, 4), np.float32)
            m[0, 0], m[1, 1], m[2, 2] = gain
            if offset is not None:
                m[:, 3] = offset
            patch = cv2.transform(patch, m)
        cv2.copyTo(patch, mask, self._frame[y0:y1, x0:x1])
        if reset_light:
            cv2.copyTo(self._ones[:rh, :rw], mask, self._light[y0:y1, x0:x1])
        if light_map is not None:
            grid = _light_grid(light_map)
            lx, ly = self._maps(inv_h, grid.shape[1], grid.shape[0], x0, y0, rw, rh, True)
            lpatch = cv2.remap(grid, lx, ly, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            cv2.copyTo(lpatch, mask, self._light[y0:y1, x0:x1])

    def _maps(self, inv_h: np.ndarray, src_w: int, src_h: int, x0: int, y0: int, rw: int, rh: int,
              corners_at_pixels: bool) -> tuple[np.ndarray, np.ndarray]:
        """cv2.remap maps (float32 (rh, rw)) sampling a source image over the quad, for an image region.

        Texture pixels tile the quad (pixel i covers [i, i+1] / size); with `corners_at_pixels` the first
        and last pixels sit on the corners instead. We evaluate the inverse homography ourselves and use
        cv2.remap rather than cv2.warpPerspective, which in OpenCV 5.1 can hang for some homographies."""
        if corners_at_pixels:
            sx, sy, off = src_w - 1, src_h - 1, 0.0
        else:
            sx, sy, off = src_w, src_h, 0.5
        r2 = inv_h[2].astype(np.float32)
        r0 = (inv_h[0] * sx - off * inv_h[2]).astype(np.float32)
        r1 = (inv_h[1] * sy - off * inv_h[2]).astype(np.float32)
        x = self._xs[x0:x0 + rw]
        y = self._ys[y0:y0 + rh, None]
        den = (x * r2[0] + (r2[2] + 1e-12)) + y * r2[1]
        map_x = (x * r0[0] + r0[2]) + y * r0[1]
        map_y = (x * r1[0] + r1[2]) + y * r1[1]
        # a pixel on the plane's horizon divides by 0 (a camera at the ground's height sees the ground edge-on)
        with np.errstate(divide="ignore", invalid="ignore"):
            map_x /= den
            map_y /= den
        # far-off values (pixels beyond the plane's horizon) are clipped so that remap's fixed point is safe
        for m, size in ((map_x, src_w), (map_y, src_h)):
            np.nan_to_num(m, copy=False, nan=-2.0, posinf=size + 1.0, neginf=-2.0)
            np.clip(m, -2.0, size + 1.0, out=m)
        return map_x, map_y
