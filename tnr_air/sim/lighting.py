"""Lighting conditions (day, dusk, night) and the camera's own effects (exposure, motion blur, noise).

The renderer asks this module for the light falling on each corner of each visible quad (ambient + sun +
lamps + the vehicle's headlight); after drawing, `finish` applies exposure, motion blur and sensor noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Optional

import cv2
import numpy as np

from tnr_air.config import ConfigError

CONDITIONS = ("day", "dusk", "night")


@dataclass(frozen=True)
class Lighting:
    """How a scene is lit and how the camera exposes it (the `lighting:` section of a scenario)."""

    condition: Literal["day", "dusk", "night"] = "day"
    exposure: float = 1.0  # gain on the final image (1 = as rendered)
    exposure_drift: float = 0.0  # amplitude of a slow auto-exposure swing, as a fraction of the gain
    exposure_period_s: float = 20.0
    motion_blur: bool = False
    shutter_s: float = 0.02  # exposure time that sets the motion-blur length
    noise_std: Optional[float] = None  # sensor noise (8-bit levels); None: the condition's own
    headlight: Optional[bool] = None  # None: on at night only
    seed: int = 0  # sensor noise seed

    def validate(self, key: str) -> None:
        if self.exposure <= 0:
            raise ConfigError(f"{key}.exposure: must be positive")
        if not 0 <= self.exposure_drift < 1:
            raise ConfigError(f"{key}.exposure_drift: must be in [0, 1)")
        if self.exposure_period_s <= 0:
            raise ConfigError(f"{key}.exposure_period_s: must be positive")
        if self.shutter_s < 0:
            raise ConfigError(f"{key}.shutter_s: must be >= 0")
        if self.noise_std is not None and self.noise_std < 0:
            raise ConfigError(f"{key}.noise_std: must be >= 0")

    def gain_at(self, t_s: float) -> float:
        return self.exposure * (1.0 + self.exposure_drift * math.sin(2 * math.pi * t_s / self.exposure_period_s))


@dataclass(frozen=True)
class Look:
    """The physical side of a condition: light colours and strengths, haze, sensor noise."""

    ambient_rgb: tuple[float, float, float]
    sun_rgb: tuple[float, float, float]
    sun_dir: tuple[float, float, float]  # unit vector the sunlight travels along (world NED)
    fog_rgb: tuple[int, int, int]
    visibility_m: float  # distance at which haze covers 63 % of an object
    noise_std: float
    lamps: float  # how bright the scene's lamps are (0 = off)
    headlight: float  # brightness of the vehicle's headlight 2 m ahead, where it is on
    night_textures: bool  # use textures' night images (lit windows, lit signs)
    sky: str  # which sky-box set to draw ("none": no sky)
    lamps_on_fraction: float = 1.0  # share of the scene's lamps that are lit (by lamp index)


def _unit(v) -> tuple[float, float, float]:
    a = np.asarray(v, float)
    return tuple(a / np.linalg.norm(a))


OUTDOOR_LOOKS = {
    "day": Look((0.55, 0.57, 0.62), (0.55, 0.53, 0.48), _unit((0.4, 0.6, 0.7)), (205, 215, 230), 450.0,
                1.5, 0.0, 0.8, False, "day"),
    "dusk": Look((0.30, 0.25, 0.27), (0.45, 0.26, 0.13), _unit((-0.6, -0.75, 0.18)), (150, 110, 105), 260.0,
                 3.0, 0.8, 0.8, False, "dusk"),
    "night": Look((0.03, 0.035, 0.05), (0.0, 0.0, 0.0), _unit((0, 0, 1)), (10, 12, 18), 1e9,
                  7.0, 0.9, 0.55, True, "night"),
}
INDOOR_LOOKS = {  # indoors "day" means the ceiling lights are on, "night" that only a few are
    "day": Look((0.55, 0.55, 0.53), (0.0, 0.0, 0.0), _unit((0, 0, 1)), (200, 200, 200), 1e9,
                2.0, 0.25, 0.8, False, "none", 1.0),
    "dusk": Look((0.30, 0.28, 0.26), (0.0, 0.0, 0.0), _unit((0, 0, 1)), (120, 110, 100), 1e9,
                 3.0, 0.25, 0.8, False, "none", 0.5),
    "night": Look((0.03, 0.03, 0.035), (0.0, 0.0, 0.0), _unit((0, 0, 1)), (5, 5, 5), 1e9,
                  7.0, 0.5, 0.55, True, "none", 0.12),
}


def look_for(condition: str, indoor: bool) -> Look:
    table = INDOOR_LOOKS if indoor else OUTDOOR_LOOKS
    if condition not in table:
        raise ValueError(f"unknown lighting condition {condition!r}; choose one of {', '.join(CONDITIONS)}")
    return table[condition]


def headlight_on(lighting: Lighting) -> bool:
    return lighting.headlight if lighting.headlight is not None else lighting.condition == "night"


def corner_light(look: Look, lighting: Lighting, corners: np.ndarray, normals: np.ndarray,
                 two_sided: np.ndarray, lamp_pos: np.ndarray, lamp_rgb: np.ndarray, lamp_radius: np.ndarray,
                 cam_pos: np.ndarray, cam_axis: np.ndarray) -> np.ndarray:
    """Light (M, 4, 3) on each corner of M quads, 1 = full daylight. `normals` point to each quad's back;
    lamps are (L, 3) positions, (L, 3) colours times intensity and (L,) radii."""
    m = corners.shape[0]
    light = np.broadcast_to(np.asarray(look.ambient_rgb), (m, 4, 3)).copy()
    front = -normals  # unit vector out of each quad's front
    if any(look.sun_rgb):
        cos_sun = front @ -np.asarray(look.sun_dir)
        cos_sun = np.where(two_sided, np.abs(cos_sun), np.maximum(cos_sun, 0.0))
        light += cos_sun[:, None, None] * np.asarray(look.sun_rgb)[None, None, :]
    if look.lamps_on_fraction < 1.0 and len(lamp_pos):
        step = max(1, int(round(1.0 / max(look.lamps_on_fraction, 1e-3))))
        lamp_pos, lamp_rgb, lamp_radius = lamp_pos[::step], lamp_rgb[::step], lamp_radius[::step]
    if look.lamps > 0 and len(lamp_pos):
        d = lamp_pos[None, None, :, :] - corners[:, :, None, :]  # (M, 4, L, 3)
        dist2 = np.einsum("mcld,mcld->mcl", d, d)
        cos_in = np.einsum("mcld,md->mcl", d, front) / np.sqrt(np.maximum(dist2, 1e-6))
        cos_in = np.where(two_sided[:, None, None], np.abs(cos_in), np.maximum(cos_in, 0.0))
        fall = look.lamps * (0.3 + 0.7 * cos_in) / (1.0 + dist2 / lamp_radius[None, None, :] ** 2)
        light += fall @ lamp_rgb
    if headlight_on(lighting) and look.headlight > 0:
        d = corners - cam_pos  # (M, 4, 3)
        dist = np.linalg.norm(d, axis=2)
        cos_axis = (d @ cam_axis) / np.maximum(dist, 1e-6)
        cone = np.clip((cos_axis - 0.55) / 0.35, 0.0, 1.0) ** 1.5  # about 60 degrees wide, soft edge
        cos_in = np.abs(np.einsum("mcd,md->mc", d, front)) / np.maximum(dist, 1e-6)
        light += (look.headlight * cone * (0.3 + 0.7 * cos_in) / (1.0 + (dist / 2.0) ** 2))[..., None] \
            * np.array([1.0, 0.97, 0.9])
    return light


def fog_amount(look: Look, distance_m: np.ndarray) -> np.ndarray:
    return 1.0 - np.exp(-np.asarray(distance_m) / look.visibility_m)


def blur_kernel(du_px: float, dv_px: float) -> Optional[np.ndarray]:
    """A line kernel for an image motion of (du, dv) pixels during the exposure; None below a pixel."""
    length = math.hypot(du_px, dv_px)
    if length < 1.0:
        return None
    size = int(math.ceil(length)) | 1
    k = np.zeros((size, size), np.float32)
    c = size // 2
    cv2.line(k, (int(round(c - du_px / 2)), int(round(c - dv_px / 2))),
             (int(round(c + du_px / 2)), int(round(c + dv_px / 2))), 1.0, 1, cv2.LINE_AA)
    return k / k.sum()


NOISE_MARGIN_PX = 32


def noise_bank(height: int, width: int, seed: int = 0) -> np.ndarray:
    """Standard normal noise a little larger than a frame; each frame uses a random crop of it, which is
    ten times cheaper than drawing fresh noise and looks the same to a feature detector."""
    rng = np.random.default_rng(seed)
    return rng.standard_normal((height + NOISE_MARGIN_PX, width + NOISE_MARGIN_PX, 3), dtype=np.float32)


def finish(image: np.ndarray, look: Look, lighting: Lighting, t_s: float, rng: np.random.Generator,
           image_motion_px: tuple[float, float] = (0.0, 0.0), bank: Optional[np.ndarray] = None) -> np.ndarray:
    """Exposure, motion blur and sensor noise on a rendered uint8 RGB image (returns a new image).
    `bank` (from `noise_bank`) supplies the noise; without it fresh noise is drawn from `rng`."""
    img = image
    if lighting.motion_blur:
        k = blur_kernel(image_motion_px[0] * lighting.shutter_s, image_motion_px[1] * lighting.shutter_s)
        if k is not None:
            img = cv2.filter2D(img, -1, k, borderType=cv2.BORDER_REPLICATE)
    gain = lighting.gain_at(t_s)
    noise_std = look.noise_std if lighting.noise_std is None else lighting.noise_std
    if noise_std <= 0 and abs(gain - 1.0) < 1e-6:
        return img if img is not image else image.copy()
    f = img.astype(np.float32)
    if abs(gain - 1.0) > 1e-6:
        f *= gain
    if noise_std > 0:
        h, w = f.shape[:2]
        if bank is not None and bank.shape[0] >= h + NOISE_MARGIN_PX and bank.shape[1] >= w + NOISE_MARGIN_PX:
            oy, ox = (int(v) for v in rng.integers(0, NOISE_MARGIN_PX, 2))
            noise = bank[oy:oy + h, ox:ox + w]
        else:
            noise = rng.standard_normal(f.shape, dtype=np.float32)
        # read noise plus shot noise that grows with brightness; a dark, gained-up image is grainier
        std = cv2.sqrt(np.maximum(f, 0.0) * (1.0 / 255.0))
        std *= noise_std * 0.7
        std += noise_std * 0.7
        f += noise * std
    return np.clip(f, 0, 255).astype(np.uint8)
