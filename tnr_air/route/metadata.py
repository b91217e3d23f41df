"""Route metadata: what a route was taught with, and the check that repeat uses the same setup."""

from __future__ import annotations

import dataclasses
import datetime
import math
from dataclasses import dataclass, field
from typing import Any

from tnr_air.route.errors import RouteError

SCHEMA_VERSION = 3  # 3: learned experiences (table experiences); 2: the route index; 1 and 2 are read and upgraded
UNITS = {
    "distance": "m", "time": "s", "angle": "rad",
    "position": "m, local NED-like (x ahead/north, y right/east, z down)",
    "velocity": "m/s body FRD, yaw rate rad/s",
    "image_shift": "px of the feature keypoints (camera image)",
}


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels of the camera's native resolution."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_config(cls, camera) -> "CameraIntrinsics":
        cx, cy = camera.principal
        return cls(camera.width, camera.height, float(camera.focal_x), float(camera.focal_y), float(cx), float(cy))


@dataclass(frozen=True)
class RouteMetadata:
    platform: str
    platform_kind: str
    camera: CameraIntrinsics
    working_width: int
    working_height: int
    extractor: str
    extractor_version: str
    weights_hash: str
    descriptor_dim: int
    global_descriptor: str = "pooled"
    capture: dict = field(default_factory=dict)  # the CaptureConfig the route was taught with
    odometry_source: str = ""
    created_utc: str = ""
    software_version: str = ""
    schema_version: int = SCHEMA_VERSION
    units: dict = field(default_factory=lambda: dict(UNITS))

    @classmethod
    def from_setup(cls, cfg, extractor, odometry_source: str = "") -> "RouteMetadata":
        """Metadata for teaching (or for checking a route before repeat) with config `cfg` and `extractor`
        (anything with name, version, weights_hash(), descriptor_dim and working_size(w, h))."""
        from tnr_air import __version__

        cam = cfg.camera
        ww, wh = extractor.working_size(cam.width, cam.height)
        return cls(platform=cfg.platform.name, platform_kind=cfg.platform.kind,
                   camera=CameraIntrinsics.from_config(cam), working_width=int(ww), working_height=int(wh),
                   extractor=extractor.name, extractor_version=str(extractor.version),
                   weights_hash=str(extractor.weights_hash()), descriptor_dim=int(extractor.descriptor_dim),
                   global_descriptor=cfg.vpr.global_descriptor, capture=dataclasses.asdict(cfg.route.capture),
                   odometry_source=odometry_source, created_utc=utc_now(), software_version=__version__)

    def to_rows(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_rows(cls, rows: dict[str, Any], where: str) -> "RouteMetadata":
        names = {f.name: f for f in dataclasses.fields(cls)}
        required = [n for n, f in names.items()
                    if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
        missing = [n for n in required if n not in rows]
        if missing:
            raise RouteError(f"{where}: route metadata is damaged: missing {', '.join(missing)}")
        kwargs = {n: rows[n] for n in names if n in rows}
        try:
            kwargs["camera"] = CameraIntrinsics(**kwargs["camera"])
            return cls(**kwargs)
        except TypeError as exc:
            raise RouteError(f"{where}: route metadata is damaged: {exc}") from None

    def differences(self, expected: "RouteMetadata") -> list[str]:
        """What makes this route unusable with the `expected` setup (empty when compatible)."""
        out = []
        if self.extractor != expected.extractor:
            out.append(f"extractor is {self.extractor!r}, configured {expected.extractor!r}")
        elif self.weights_hash != expected.weights_hash:
            out.append(f"{self.extractor} weights hash is {self.weights_hash}, configured {expected.weights_hash}")
        if self.descriptor_dim != expected.descriptor_dim:
            out.append(f"descriptor dimension is {self.descriptor_dim}, configured {expected.descriptor_dim}")
        # the stage-1 descriptor is not checked: every route stores the pooled one per node, and the VLAD vocabulary
        # and vectors are made from the stored features once the route is taught (tnr_air/route/upgrade.py)
        if (self.working_width, self.working_height) != (expected.working_width, expected.working_height):
            out.append(f"working resolution is {self.working_width}x{self.working_height}, configured "
                       f"{expected.working_width}x{expected.working_height}")
        a, b = self.camera, expected.camera
        if (a.width, a.height) != (b.width, b.height):
            out.append(f"camera resolution is {a.width}x{a.height}, configured {b.width}x{b.height}")
        for name in ("fx", "fy", "cx", "cy"):
            va, vb = getattr(a, name), getattr(b, name)
            if not math.isclose(va, vb, rel_tol=1e-3, abs_tol=0.05):
                out.append(f"camera {name} is {va:.2f} px, configured {vb:.2f} px")
        return out


def utc_now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
