"""Renders a `World` through a pinhole camera: one homography warp per visible quad, back to front.

Each planar quad maps to the image by an exact homography H = K [R u/w, R v/h, R (o - c)] (texture pixel
-> image pixel), so cv2.warpPerspective draws it with perfect perspective and depth: no mesh, no GPU.
Quads are drawn sky first, then ground, then objects from far to near (painter's algorithm); a quad that
crosses the near plane is clipped there and drawn through the mask of its clipped outline.
"""

from __future__ import annotations

from typing import Optional, Sequence

import cv2
import numpy as np

from tnr_air.sim.geometry import PinholeCamera, Pose, cam_from_world
from tnr_air.sim.lighting import Lighting, Look, corner_light, finish, fog_amount, look_for
from tnr_air.sim.world import Quad, World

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


class Renderer:
    """Draws one world through one camera. Reuse it across frames: it keeps its work buffers."""

    def __init__(self, world: World, camera: PinholeCamera, near_m: float = NEAR_M) -> None:
        self.world = world
        self.camera = camera
        self.near_m = near_m
        self._lamp_pos = np.array([lt.position for lt in world.lights], float).reshape(-1, 3)
        self._lamp_rgb = np.array([np.asarray(lt.rgb) * lt.intensity for lt in world.lights], float).reshape(-1, 3)
        self._lamp_radius = np.array([lt.radius_m for lt in world.lights], float)
        self._frame = np.zeros((camera.height, camera.width, 3), np.uint8)
        self._light = np.ones((camera.height, camera.width, 3), np.float32)
        self._mask = np.zeros((camera.height, camera.width), np.uint8)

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
        return finish(raw, look, lighting, t_s, rng, motion)

    def render_raw(self, pose: Pose, look: Look, lighting: Lighting) -> np.ndarray:
        """The image before exposure, blur and noise (a new array)."""
        frame = self._frame
        frame[:] = self.world.background_rgb
        rot = cam_from_world(pose)
        cam_pos = pose.position
        # spatially varying light (lamps, headlight) needs a per-pixel light buffer; daylight is one
        # gain per quad, applied while drawing
        lightmap = look.lamps > 0 or (lighting.headlight if lighting.headlight is not None
                                      else lighting.condition == "night")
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

    def _homography(self, rot: np.ndarray, q: Quad, origin_rel: np.ndarray, w: int, h: int) -> np.ndarray:
        cols = np.stack([rot @ q.u / w, rot @ q.v / h, rot @ origin_rel], axis=1)
        return self.camera.K @ cols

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

    def _draw_sky(self, q: Quad, rot: np.ndarray) -> None:
        pts = q.corners() @ rot.T
        uv = self._outline(pts)
        if uv is not None:
            # one mip level for all faces (from texels per radian vs pixels per radian), so no seams show
            ratio = q.texture.width / (np.pi / 2) / self.camera.fx
            lvl = min(max(int(np.log2(max(ratio, 1.0))), 0), len(q.texture.levels) - 1)
            self._draw(q, uv, rot, q.origin, None, None, light_map=None, level=lvl)

    def _draw_world(self, rot: np.ndarray, cam_pos: np.ndarray, look: Look, lighting: Lighting,
                    lightmap: bool) -> None:
        w = self.world
        if not w.quads:
            return
        dist = np.linalg.norm(w.centroids - cam_pos, axis=1)
        facing = w.two_sided | (np.einsum("nd,nd->n", w.normals, cam_pos - w.corners[:, 0]) < 0)
        in_range = (dist - w.radii < np.minimum(w.draw_distance_m, w.max_distance))
        lod = ((np.linalg.norm(w.lod_parent_center - cam_pos, axis=1) < w.lod_parent_open)
               & (dist >= w.lod_open))
        cand = np.nonzero(facing & in_range & lod)[0]
        cam_corners = (w.corners[cand] - cam_pos) @ rot.T  # (M, 4, 3)
        keep = cam_corners[:, :, 2].max(axis=1) > self.near_m
        cand, cam_corners = cand[keep], cam_corners[keep]
        outlines, visible = [], []
        for i, pts in zip(cand, cam_corners):
            uv = self._outline(pts)
            if uv is not None:
                outlines.append(uv)
                visible.append(i)
        if not visible:
            return
        vis = np.array(visible)
        order = np.lexsort((-dist[vis], w.layers[vis]))  # layer first, then far to near
        cam_axis = rot[2]  # optical axis in world coordinates
        light = corner_light(look, lighting, w.corners[vis], w.normals[vis], w.two_sided[vis],
                             self._lamp_pos, self._lamp_rgb, self._lamp_radius, cam_pos, cam_axis)
        fog = fog_amount(look, dist[vis])
        fog_rgb = np.asarray(look.fog_rgb, float)
        for j in order:
            q = w.quads[vis[j]]
            night_tex = look.night_textures and q.texture.night_levels is not None
            if q.self_lit or night_tex:
                corner = np.ones((4, 3))
            else:
                corner = light[j]
            if lightmap:
                self._draw(q, outlines[j], rot, q.origin - cam_pos, None, None, light_map=corner,
                           night=night_tex)
            else:
                gain = corner.mean(axis=0) * (1.0 - fog[j])
                self._draw(q, outlines[j], rot, q.origin - cam_pos, gain, fog_rgb * fog[j], light_map=None,
                           night=night_tex)

    def _draw(self, q: Quad, uv: np.ndarray, rot: np.ndarray, origin_rel: np.ndarray,
              gain: Optional[np.ndarray], offset: Optional[np.ndarray], light_map: Optional[np.ndarray],
              night: bool = False, level: Optional[int] = None) -> None:
        cam = self.camera
        x0, y0 = max(int(np.floor(uv[:, 0].min())), 0), max(int(np.floor(uv[:, 1].min())), 0)
        x1, y1 = min(int(np.ceil(uv[:, 0].max())) + 1, cam.width), min(int(np.ceil(uv[:, 1].max())) + 1, cam.height)
        rw, rh = x1 - x0, y1 - y0
        if rw <= 0 or rh <= 0:
            return
        tex = q.texture
        area = 0.5 * abs(np.dot(uv[:, 0], np.roll(uv[:, 1], 1)) - np.dot(uv[:, 1], np.roll(uv[:, 0], 1)))
        lvl = tex.level_for(area) if level is None else level
        levels = tex.night_levels if night else tex.levels
        src = levels[lvl]
        shift = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
        h_roi = shift @ self._homography(rot, q, origin_rel, src.shape[1], src.shape[0])
        patch = cv2.warpPerspective(src, h_roi, (rw, rh), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        mask = self._mask[:rh, :rw]
        mask[:] = 0
        pts = np.round((uv - (x0, y0)) * 16).astype(np.int32)
        cv2.fillConvexPoly(mask, pts, 255, cv2.LINE_8, 4)
        if tex.alpha_levels is not None:
            a = tex.alpha_levels[lvl]
            alpha = cv2.warpPerspective(a, h_roi, (rw, rh), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                                        borderValue=0)
            cv2.threshold(alpha, 127, 255, cv2.THRESH_BINARY, dst=alpha)
            cv2.bitwise_and(mask, alpha, dst=mask)
        if gain is not None and (offset is not None or np.any(np.abs(gain - 1.0) > 1e-3)):
            m = np.zeros((3, 4), np.float32)
            m[0, 0], m[1, 1], m[2, 2] = gain
            if offset is not None:
                m[:, 3] = offset
            patch = cv2.transform(patch, m)
        cv2.copyTo(patch, mask, self._frame[y0:y1, x0:x1])
        if light_map is not None:
            lm = np.empty((2, 2, 3), np.float32)
            lm[0, 0], lm[0, 1], lm[1, 1], lm[1, 0] = light_map
            h_light = shift @ self._homography(rot, q, origin_rel, 1, 1)  # light-map pixel (0..1) = quad corner
            lpatch = cv2.warpPerspective(lm, h_light, (rw, rh), flags=cv2.INTER_LINEAR,
                                         borderMode=cv2.BORDER_REPLICATE)
            cv2.copyTo(lpatch, mask, self._light[y0:y1, x0:x1])
