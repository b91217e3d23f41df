"""Platform configuration: one YAML file per platform, validated on load.

Every section is a dataclass; `load_config` maps the YAML onto them and rejects an unknown key, a missing
required key, a wrong type or a value out of range with a `ConfigError` that names the key
(e.g. ``features.max_keypoints``). Angles are degrees in the file (``*_deg``) and radians in code.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Optional

import yaml


class ConfigError(ValueError):
    """A configuration value is missing, unknown or invalid; the message names the key."""


def _check(cond: bool, key: str, msg: str) -> None:
    if not cond:
        raise ConfigError(f"{key}: {msg}")


@dataclass(frozen=True)
class PlatformConfig:
    name: str = "sim"
    kind: Literal["uav", "ground"] = "uav"
    # ground robots (ground/adapter.py; docs/vehicles.md): skid turns on the spot (skid-steer, differential drive),
    # ackermann is a car (turns only while moving, within min_turn_radius_m); auto reads it from the autopilot
    # (ArduPilot Rover's SERVOn_FUNCTION) and is skid where the robot cannot say
    steering: Literal["auto", "skid", "ackermann"] = "auto"
    min_turn_radius_m: Optional[float] = None  # a car's tightest turn; None: the autopilot's (Rover's TURN_RADIUS)

    def validate(self, key: str) -> None:
        r = self.min_turn_radius_m
        _check(r is None or (math.isfinite(r) and r > 0), f"{key}.min_turn_radius_m",
               "must be a positive number of metres (or null: the autopilot's TURN_RADIUS)")


@dataclass(frozen=True)
class CameraConfig:
    """Pinhole intrinsics of the camera at its native resolution (pixels)."""

    width: int = 960
    height: int = 720
    hfov_deg: float = 82.6  # Tello's horizontal field of view
    fx: Optional[float] = None  # derived from hfov_deg when not given
    fy: Optional[float] = None
    cx: Optional[float] = None
    cy: Optional[float] = None

    def validate(self, key: str) -> None:
        _check(self.width > 0, f"{key}.width", "must be positive")
        _check(self.height > 0, f"{key}.height", "must be positive")
        _check(0 < self.hfov_deg < 180, f"{key}.hfov_deg", "must be in (0, 180)")
        for name in ("fx", "fy"):
            v = getattr(self, name)
            _check(v is None or v > 0, f"{key}.{name}", "must be positive")

    @property
    def focal_x(self) -> float:
        return self.fx if self.fx is not None else self.width / 2 / math.tan(math.radians(self.hfov_deg) / 2)

    @property
    def focal_y(self) -> float:
        return self.fy if self.fy is not None else self.focal_x

    @property
    def principal(self) -> tuple[float, float]:
        return (self.cx if self.cx is not None else (self.width - 1) / 2,
                self.cy if self.cy is not None else (self.height - 1) / 2)


EXTRACTORS = ("xfeat", "aliked", "d2net", "sift", "orb")


@dataclass(frozen=True)
class FeaturesConfig:
    """Local-feature extraction. `working_width`/`working_height` is the resolution the network sees."""

    extractor: Literal["xfeat", "aliked", "d2net", "sift", "orb"] = "xfeat"
    max_keypoints: int = 1024
    # The working resolution: with keep_aspect, the input's aspect ratio at `working_pixels` (rounded to
    # multiples of 32); without it, exactly working_width x working_height (the paper squashes to 336 x 336).
    keep_aspect: bool = True
    working_pixels: int = 512 * 192
    working_width: int = 336
    working_height: int = 336
    variant: Optional[str] = None  # aliked: t16 | n16 | n16rot | n32
    weights: Optional[str] = None  # d2net: path to d2_tf.pth
    multiscale: bool = False  # d2net: scales 0.5, 1, 2
    detection_threshold: float = 0.0  # xfeat/aliked; 0 keeps the max_keypoints strongest
    device: Literal["auto", "cpu", "cuda"] = "auto"
    threads: int = 2  # CPU threads of the network's inference
    # xfeat on a CPU: ONNX Runtime where installed (auto), else torch; docs/repeat.md has the measurements
    runtime: Literal["auto", "onnxruntime", "torch"] = "auto"
    # repeat: extract the next frame in a worker while the loop acts on the one before (tnr_air/extract_ahead.py);
    # auto: in real time while not tracking, where threads >= 2 (stage 1's search beside it); always; off
    extract_ahead: Literal["auto", "always", "off"] = "auto"

    def validate(self, key: str) -> None:
        _check(self.max_keypoints >= 8, f"{key}.max_keypoints", "must be at least 8")
        _check(32 <= self.working_width <= 4096, f"{key}.working_width", "must be in [32, 4096]")
        _check(32 <= self.working_height <= 4096, f"{key}.working_height", "must be in [32, 4096]")
        _check(32 * 32 <= self.working_pixels <= 4096 * 4096, f"{key}.working_pixels", "must be in [1024, 16777216]")
        _check(self.threads >= 1, f"{key}.threads", "must be at least 1")
        _check(self.detection_threshold >= 0, f"{key}.detection_threshold", "must be >= 0")
        if self.variant is not None:
            _check(self.extractor == "aliked", f"{key}.variant", "only the aliked extractor has variants")
            _check(self.variant in ("t16", "n16", "n16rot", "n32"), f"{key}.variant",
                   f"unknown ALIKED variant {self.variant!r}; choose t16, n16, n16rot or n32")


# Matching per extractor, tuned on grief-seasons (bench/accuracy.py): (neighbours, min_similarity). Descriptor
# cosines mean different things per network: ALIKED's and ORB's good matches sit lower than XFeat's, and only
# XFeat, SIFT and ORB gain from voting two neighbours.
HOS_MATCHING_DEFAULTS: dict[str, tuple[int, float]] = {
    "xfeat": (2, 0.65),
    "aliked": (1, 0.5),
    "sift": (2, 0.6),
    "orb": (2, 0.5),
    "d2net": (1, 0.6),  # the paper's mutual nearest neighbours
}


@dataclass(frozen=True)
class HosConfig:
    """Histogram of shifts, in pixels of the working resolution."""

    bin_px: float = 2.0
    sigma_px: float = 4.0
    max_shift_x_px: float = 168.0
    max_shift_y_px: float = 84.0
    min_matches: int = 5
    # descriptor cosine below which a match is ignored; None: the extractor's default (HOS_MATCHING_DEFAULTS)
    min_similarity: Optional[float] = None
    # 1: mutual nearest neighbours (the paper). n >= 2: every query keypoint votes for its n nearest reference
    # keypoints; under seasonal change the true match is often the second, and wrong votes scatter.
    # None: the extractor's default
    neighbours: Optional[int] = None
    refine_radius_px: float = 8.0
    # descriptor matmul. float32 (default) gives the same votes on every CPU; auto takes bfloat16 where the CPU
    # or GPU has it natively (faster there, a few pairs of 101 differ on grief-seasons); bfloat16 forces it
    precision: Literal["auto", "float32", "bfloat16"] = "float32"
    # who computes the float32 product and its nearest neighbours on a CPU: auto takes ONNX Runtime where it is
    # installed (its matmul is 2-3x faster than torch's on an AMD CPU, docs/vpr.md), torch otherwise
    runtime: Literal["auto", "torch"] = "auto"

    def for_extractor(self, extractor: str) -> "HosConfig":
        """This config with the unset matching keys filled in with `extractor`'s defaults."""
        neighbours, min_similarity = HOS_MATCHING_DEFAULTS.get(extractor, HOS_MATCHING_DEFAULTS["xfeat"])
        return dataclasses.replace(
            self, neighbours=self.neighbours if self.neighbours is not None else neighbours,
            min_similarity=self.min_similarity if self.min_similarity is not None else min_similarity)

    def validate(self, key: str) -> None:
        _check(self.bin_px > 0, f"{key}.bin_px", "must be positive")
        _check(self.sigma_px >= 0, f"{key}.sigma_px", "must be >= 0")
        _check(self.max_shift_x_px > self.bin_px, f"{key}.max_shift_x_px", "must exceed bin_px")
        _check(self.max_shift_y_px > self.bin_px, f"{key}.max_shift_y_px", "must exceed bin_px")
        _check(self.min_matches >= 1, f"{key}.min_matches", "must be at least 1")
        _check(self.neighbours is None or 1 <= self.neighbours <= 8, f"{key}.neighbours",
               "must be 1 (mutual nearest neighbours) to 8")
        _check(self.min_similarity is None or -1 <= self.min_similarity < 1, f"{key}.min_similarity",
               "must be in [-1, 1)")
        _check(self.refine_radius_px > 0, f"{key}.refine_radius_px", "must be positive")


@dataclass(frozen=True)
class VprConfig:
    """Two-stage place recognition."""

    top_k: int = 60  # grief-seasons: keeps the true place for 97% of queries (95% at 50); docs/vpr.md
    # stage 1: VLAD over a vocabulary learned from the route (stored in it), or the pooled grid descriptor
    global_descriptor: Literal["vlad", "pooled"] = "vlad"
    vlad_words: int = 64  # VLAD vocabulary size (the vector has words x descriptor-dimension values)
    exact_search_max: int = 20000  # above this many nodes, stage 1 uses an approximate (HNSW) index
    # stage 2 ranks by HoS similarity divided by the node's mean similarity to this many other map images (more
    # than `impostor_gap` nodes away): a node full of generic texture (foliage) scores high against anything.
    # 0 ranks by the raw similarity.
    impostor_samples: int = 64
    impostor_gap: int = 2
    # a global search compares its top_k candidates with the query's `coarse_keypoints` strongest keypoints first,
    # and only the best `finalists` of them with all (they alone are returned); 0 compares all with all keypoints.
    # grief-seasons: the same recall@1 and within +-1 as all 60 with all keypoints, at a third of the cost
    finalists: int = 8
    coarse_keypoints: int = 256

    def validate(self, key: str) -> None:
        _check(self.top_k >= 1, f"{key}.top_k", "must be at least 1")
        _check(self.finalists >= 0, f"{key}.finalists", "must be >= 0 (0: every candidate with every keypoint)")
        _check(self.coarse_keypoints >= 1, f"{key}.coarse_keypoints", "must be at least 1")
        _check(2 <= self.vlad_words <= 1024, f"{key}.vlad_words", "must be in [2, 1024]")
        _check(self.impostor_samples >= 0, f"{key}.impostor_samples", "must be >= 0")
        _check(self.impostor_gap >= 0, f"{key}.impostor_gap", "must be >= 0")
        _check(self.exact_search_max >= 1, f"{key}.exact_search_max", "must be at least 1")


@dataclass(frozen=True)
class CaptureConfig:
    """When teaching captures a node: spacing shrinks from max to min as the route turns (SSM-Nav2)."""

    min_spacing_m: float = 0.5  # spacing in the sharpest turns
    max_spacing_m: float = 2.0  # spacing on straights
    turn_window_m: float = 2.0  # heading change is measured over the last this many metres
    turn_heading_change_for_min_deg: float = 30.0  # heading change over the window that gives min spacing
    turn_rate_for_min_deg_s: Optional[float] = 30.0  # yaw rate that gives min spacing; None: ignore yaw rate
    yaw_rate_window_s: float = 0.5  # yaw rate is averaged over this long
    max_heading_change_deg: Optional[float] = 20.0  # capture after this much turning, even on the spot
    max_image_shift_px: Optional[float] = None  # capture when the view moved this far from the last node

    def validate(self, key: str) -> None:
        _check(self.min_spacing_m > 0, f"{key}.min_spacing_m", "must be positive")
        _check(self.max_spacing_m >= self.min_spacing_m, f"{key}.max_spacing_m", "must be >= min_spacing_m")
        _check(self.turn_window_m > 0, f"{key}.turn_window_m", "must be positive")
        _check(self.turn_heading_change_for_min_deg > 0, f"{key}.turn_heading_change_for_min_deg",
               "must be positive")
        _check(self.turn_rate_for_min_deg_s is None or self.turn_rate_for_min_deg_s > 0,
               f"{key}.turn_rate_for_min_deg_s", "must be positive (or null to ignore yaw rate)")
        _check(self.yaw_rate_window_s > 0, f"{key}.yaw_rate_window_s", "must be positive")
        _check(self.max_heading_change_deg is None or self.max_heading_change_deg > 0,
               f"{key}.max_heading_change_deg", "must be positive (or null)")
        _check(self.max_image_shift_px is None or self.max_image_shift_px > 0, f"{key}.max_image_shift_px",
               "must be positive (or null)")


@dataclass(frozen=True)
class RouteStorageConfig:
    """How nodes are stored in the route file (see docs/route.md for the bytes per node)."""

    descriptor_encoding: Literal["int4", "int8", "float16"] = "int4"
    max_keypoints: Optional[int] = None  # keep the strongest this many per node; None: all
    jpeg_quality: int = 85
    min_jpeg_quality: int = 50  # quality is lowered down to this to keep a node within max_bytes_per_node
    max_bytes_per_node: Optional[int] = 65536  # None: no limit

    def validate(self, key: str) -> None:
        _check(self.max_keypoints is None or self.max_keypoints >= 1, f"{key}.max_keypoints",
               "must be at least 1 (or null for all)")
        _check(1 <= self.jpeg_quality <= 100, f"{key}.jpeg_quality", "must be in [1, 100]")
        _check(1 <= self.min_jpeg_quality <= self.jpeg_quality, f"{key}.min_jpeg_quality",
               "must be in [1, jpeg_quality]")
        _check(self.max_bytes_per_node is None or self.max_bytes_per_node >= 4096, f"{key}.max_bytes_per_node",
               "must be at least 4096 (or null)")


@dataclass(frozen=True)
class RouteConfig:
    capture: CaptureConfig = field(default_factory=CaptureConfig)
    storage: RouteStorageConfig = field(default_factory=RouteStorageConfig)


@dataclass(frozen=True)
class OdometryConfig:
    """Where distance and pose come from. auto: vehicle telemetry when it reports motion, else dead reckoning."""

    source: Literal["auto", "telemetry", "dead_reckoning", "wheel"] = "auto"
    time_constant_s: float = 0.4  # first-order response of the vehicle to a velocity command
    vertical_time_constant_s: Optional[float] = None  # None: time_constant_s
    yaw_time_constant_s: Optional[float] = None  # None: time_constant_s
    speed_scale: float = 1.0  # achieved / commanded speed, calibrated per platform
    position_deadband_m: float = 0.05  # telemetry positions only: ignore moves smaller than this (noise)

    def validate(self, key: str) -> None:
        _check(self.time_constant_s >= 0, f"{key}.time_constant_s", "must be >= 0")
        for name in ("vertical_time_constant_s", "yaw_time_constant_s"):
            _check(getattr(self, name) is None or getattr(self, name) >= 0, f"{key}.{name}", "must be >= 0")
        _check(self.speed_scale > 0, f"{key}.speed_scale", "must be positive")
        _check(self.position_deadband_m >= 0, f"{key}.position_deadband_m", "must be >= 0")


@dataclass(frozen=True)
class Config:
    platform: PlatformConfig = field(default_factory=PlatformConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    features: FeaturesConfig = field(default_factory=FeaturesConfig)
    hos: HosConfig = field(default_factory=HosConfig)
    vpr: VprConfig = field(default_factory=VprConfig)
    route: RouteConfig = field(default_factory=RouteConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    tello: "TelloConfig" = field(default_factory=lambda: TelloConfig())
    mavlink: "MavlinkConfig" = field(default_factory=lambda: MavlinkConfig())
    localize: "LocalizeConfig" = field(default_factory=lambda: LocalizeConfig())
    lateral: "LateralConfig" = field(default_factory=lambda: LateralConfig())
    control: "ControlConfig" = field(default_factory=lambda: ControlConfig())
    safety: "SafetyConfig" = field(default_factory=lambda: SafetyConfig())
    experiences: "ExperiencesConfig" = field(default_factory=lambda: ExperiencesConfig())


# --- vehicle backends (tnr_air/vehicles/tello.py, tnr_air/vehicles/mavlink.py) ---------------------------------

@dataclass(frozen=True)
class TelloConfig:
    """DJI Tello over its UDP SDK. Ports are the Tello's defaults; change them for a stand-in or a relay."""

    host: str = "192.168.10.1"
    command_port: int = 8889  # the Tello's command port (we send 'command', 'rc ...' there)
    local_command_port: int = 8889  # the port djitellopy binds on this side for replies (0: any free port)
    state_port: int = 8890  # the port on this side where the Tello sends its state packets
    video_ip: str = "0.0.0.0"  # the address on this side where the H.264 stream arrives
    video_port: int = 11111
    video: bool = True
    # the video stream's lag behind the state packets (measured by `tnr-air vehicle check --fly`); frames are
    # stamped this much before their arrival, so that the safety layer sees their real age
    video_latency_s: float = 0.0
    video_hfov_deg: float = 82.6  # the camera's field of view, for the lag measured in flight (the Tello's 82.6)
    response_timeout_s: float = 7.0
    takeoff_timeout_s: float = 20.0
    retry_count: int = 3
    keepalive_hz: float = 20.0  # rc re-send rate; the Tello lands by itself after 15 s without a command
    command_timeout_s: float = 0.5  # no send_velocity for this long: the keep-alive sends zero (hover)
    hang_timeout_s: float = 3.0  # no send_velocity for this long (tnr-air's loop hung): the dead-man lands
    link_timeout_s: float = 2.0  # no state packet for this long: link lost, land
    low_battery_pct: float = 15.0  # at or below: land
    takeoff_height_m: float = 1.0  # the Tello's own takeoff height is about 0.8-1 m; climb to reach this
    # rc units (-100..100) per unit of command; calibrate with `tnr-air vehicle check --fly`
    rc_per_m_s_forward: float = 100.0
    rc_per_m_s_right: float = 100.0
    rc_per_m_s_up: float = 100.0
    rc_per_deg_s_yaw: float = 1.0

    @property
    def video_focal_px(self) -> float:
        """The focal length in pixels at the 160-pixel width the lag is measured at (from video_hfov_deg)."""
        return 80.0 / math.tan(math.radians(self.video_hfov_deg) / 2)

    def validate(self, key: str) -> None:
        _check(bool(self.host), f"{key}.host", "must not be empty")
        for name in ("command_port", "state_port", "video_port"):
            _check(0 < getattr(self, name) < 65536, f"{key}.{name}", "must be a port in 1..65535")
        _check(0 <= self.local_command_port < 65536, f"{key}.local_command_port", "must be a port in 0..65535")
        for name in ("response_timeout_s", "takeoff_timeout_s", "keepalive_hz", "command_timeout_s",
                     "link_timeout_s", "rc_per_m_s_forward", "rc_per_m_s_right", "rc_per_m_s_up",
                     "rc_per_deg_s_yaw"):
            _check(getattr(self, name) > 0, f"{key}.{name}", "must be positive")
        _check(self.retry_count >= 1, f"{key}.retry_count", "must be at least 1")
        _check(0 <= self.video_latency_s <= 10, f"{key}.video_latency_s", "must be in [0, 10] s")
        _check(10 <= self.video_hfov_deg < 180, f"{key}.video_hfov_deg", "must be in [10, 180) degrees")
        _check(self.hang_timeout_s > self.command_timeout_s, f"{key}.hang_timeout_s",
               "must exceed command_timeout_s")
        _check(0 <= self.low_battery_pct < 100, f"{key}.low_battery_pct", "must be in [0, 100)")
        _check(0.3 <= self.takeoff_height_m <= 10, f"{key}.takeoff_height_m", "must be in [0.3, 10]")


@dataclass(frozen=True)
class MavlinkConfig:
    """PX4 or ArduPilot over MAVLink (pymavlink). `connect` is a pymavlink/MAVProxy connection string."""

    connect: str = "udpin:0.0.0.0:14550"
    baud: int = 57600  # serial only, when `connect` gives no ",BAUD"
    source_system: int = 1  # the companion shares the vehicle's system id ...
    source_component: int = 191  # ... as MAV_COMP_ID_ONBOARD_COMPUTER
    heartbeat_timeout_s: float = 10.0  # waiting for the autopilot's first heartbeat
    link_timeout_s: float = 3.0  # no heartbeat for this long: link lost, stop commanding
    command_timeout_s: float = 0.5  # no send_velocity for this long: the keep-alive sends zero velocity
    # no send_velocity for this long (tnr-air's loop hung): the dead-man hands the vehicle back (PX4: setpoints
    # stop, its offboard-loss failsafe acts; ArduPilot: hand_back_mode)
    hang_timeout_s: float = 3.0
    hand_back_mode: str = "LAND"  # ArduPilot: the mode a hand-back switches to (LAND, RTL, SMART_RTL, BRAKE...)
    # --start-on-switch: an RC channel (1..18) whose switch starts tnr-air when raised above start_channel_high_us
    # (repeat: as selecting GUIDED/OFFBOARD does; teach --input rc: records while it is high); null: none
    start_channel: Optional[int] = None
    start_channel_high_us: int = 1700
    setpoint_hz: float = 20.0  # keep-alive re-send rate of the current setpoint (PX4 needs > 2 Hz)
    telemetry_hz: float = 10.0  # rate requested for position, attitude and battery messages
    # a companion started with its vehicle: before anything flies, wait this long (from the end of connecting) for
    # the autopilot's position estimate (ArduCopter SITL took 40.6 s; a GPS cold start outdoors may take longer)
    boot_timeout_s: float = 120.0
    arm_timeout_s: float = 30.0  # retry arming this long while the autopilot refuses (after the estimate)
    ack_timeout_s: float = 3.0
    takeoff_height_m: float = 2.0
    takeoff_timeout_s: float = 30.0
    velocity_frame: Literal["auto", "body_ned", "body_offset_ned"] = "auto"
    # PX4: hold the height asked for while flying (pymavlink: a position z in the setpoint; MAVSDK: a climb
    # correction); false: velocity-only setpoints, under which PX4's height wanders with the horizontal speed
    hold_height: bool = True
    signing_key_file: Optional[str] = None  # MAVLink 2 signing: 32 raw bytes or 64 hex digits
    camera: str = ""  # "" none, "sim", a device index ("0"), a file, or an RTSP/GStreamer URL

    def validate(self, key: str) -> None:
        _check(bool(self.connect), f"{key}.connect", "must not be empty")
        _check(self.baud > 0, f"{key}.baud", "must be positive")
        _check(1 <= self.source_system <= 255, f"{key}.source_system", "must be in 1..255")
        _check(1 <= self.source_component <= 255, f"{key}.source_component", "must be in 1..255")
        for name in ("heartbeat_timeout_s", "command_timeout_s", "telemetry_hz", "boot_timeout_s", "arm_timeout_s",
                     "ack_timeout_s", "takeoff_timeout_s"):
            _check(getattr(self, name) > 0, f"{key}.{name}", "must be positive")
        _check(self.link_timeout_s >= 1.5, f"{key}.link_timeout_s", "must be at least 1.5 s (heartbeats come at 1 Hz)")
        _check(self.hang_timeout_s > self.command_timeout_s, f"{key}.hang_timeout_s",
               "must exceed command_timeout_s")
        _check(self.start_channel is None or 1 <= self.start_channel <= 18, f"{key}.start_channel",
               "must be an RC channel 1..18 (or null)")
        _check(1000 < self.start_channel_high_us < 2000, f"{key}.start_channel_high_us", "must be in (1000, 2000) us")
        _check(self.hand_back_mode in ("LAND", "RTL", "SMART_RTL", "BRAKE", "LOITER", "POSHOLD", "HOLD"),
               f"{key}.hand_back_mode", "must be one of LAND, RTL, SMART_RTL, BRAKE, LOITER, POSHOLD, HOLD (Rover)")
        _check(self.setpoint_hz > 2, f"{key}.setpoint_hz", "must exceed 2 Hz (PX4 leaves OFFBOARD below that)")
        _check(0.5 <= self.takeoff_height_m <= 100, f"{key}.takeoff_height_m", "must be in [0.5, 100]")


# --- generic mapping of plain data onto the dataclasses -------------------------------------------------------

def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _convert(value: Any, tp: Any, key: str) -> Any:
    origin = typing.get_origin(tp)
    if origin is typing.Union or origin is types.UnionType:
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        _check(len(inner) == 1, key, "unsupported union type")
        return _convert(value, inner[0], key)
    if origin is Literal:
        choices = typing.get_args(tp)
        _check(value in choices, key, f"{value!r} is not one of {', '.join(map(repr, choices))}")
        return value
    if origin in (tuple, list):
        _check(isinstance(value, (list, tuple)), key, f"expected a list, got {type(value).__name__}")
        args = typing.get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            _check(len(value) == len(args), key, f"expected {len(args)} values, got {len(value)}")
            return tuple(_convert(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
        elem = args[0] if args else Any
        out = [_convert(v, elem, f"{key}[{i}]") for i, v in enumerate(value)]
        return tuple(out) if origin is tuple else out
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, key)
    if tp is Any:
        return value
    if tp is bool:
        _check(isinstance(value, bool), key, f"expected true/false, got {value!r}")
        return value
    if tp is int:
        _check(isinstance(value, int) and not isinstance(value, bool), key, f"expected an integer, got {value!r}")
        return value
    if tp is float:
        _check(isinstance(value, (int, float)) and not isinstance(value, bool), key,
               f"expected a number, got {value!r}")
        _check(math.isfinite(value), key, f"expected a finite number, got {value!r}")
        return float(value)
    if tp is str:
        _check(isinstance(value, str), key, f"expected a string, got {value!r}")
        return value
    raise ConfigError(f"{key}: unsupported type {_type_name(tp)}")


def from_dict(cls: type, data: Any, key: str = "") -> Any:
    """Build dataclass `cls` from a mapping, naming the offending key on any error."""
    where = key or "config"
    if data is None:
        data = {}
    _check(isinstance(data, dict), where, f"expected a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - names)
    if unknown:
        prefix = f"{key}." if key else ""
        raise ConfigError(f"{prefix}{unknown[0]}: unknown key (known: {', '.join(sorted(names))})")
    kwargs = {}
    for f in dataclasses.fields(cls):
        sub = f"{key}.{f.name}" if key else f.name
        if f.name in data:
            kwargs[f.name] = _convert(data[f.name], hints[f.name], sub)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"{sub}: required key is missing")
    obj = cls(**kwargs)
    validate = getattr(obj, "validate", None)
    if validate is not None:
        validate(key or cls.__name__.lower())
    return obj


def to_dict(obj: Any) -> dict:
    return dataclasses.asdict(obj)


def load_config(path: str | Path | None = None, overrides: dict | None = None) -> Config:
    """Load and validate a platform config; None gives the built-in defaults. `overrides` is a nested dict."""
    data: dict = {}
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise ConfigError(f"{p}: config file not found")
        try:
            data = yaml.safe_load(p.read_text()) or {}
        except yaml.YAMLError as exc:
            raise ConfigError(f"{p}: not valid YAML: {exc}") from exc
        if not isinstance(data, dict):
            raise ConfigError(f"{p}: expected a mapping at the top level")
    if overrides:
        data = _merge(data, overrides)
    try:
        return from_dict(Config, data)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}" if path else str(exc)) from None


def _merge(base: dict, extra: dict) -> dict:
    out = dict(base)
    for k, v in extra.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def replace(obj: Any, **changes: Any) -> Any:
    """dataclasses.replace that re-validates the result."""
    new = dataclasses.replace(obj, **changes)
    validate = getattr(new, "validate", None)
    if validate is not None:
        validate(type(new).__name__.lower())
    return new


# --- repeat: localisation, control, safety (tnr_air/localize, tnr_air/control; docs/repeat.md) -----------------

@dataclass(frozen=True)
class LocalizeConfig:
    """Particle filter over the distance along the route (tnr_air/localize/particle_filter.py)."""

    particles: int = 1000
    motion_noise_fraction: float = 0.1  # odometry error (1 sigma) as a share of each distance increment ...
    motion_noise_m: float = 0.03  # ... plus this much (1 sigma) per predict() call
    # scores are HoS similarity / the node's impostor level: 1 is what unrelated images score
    score_exponent: float = 2.0  # likelihood = max(score, 1) ** exponent; an unscored node counts as 1
    evidence_score_none: float = 1.35  # agreement: a score at or below this is no evidence for the place ...
    evidence_score_full: float = 2.5  # ... at or above this full evidence (linear between)
    agreement_smoothing: float = 0.2  # weight of the newest frame in the running agreement (part of confidence) ...
    agreement_fall_smoothing: float = 0.05  # ... and while the agreement falls
    blind_decay: float = 0.02  # the agreement shrinks by this share per frame without information (black frame)
    min_peak_score: float = 0.0  # a frame whose best score is at or below this carries no information
    resample_ess_fraction: float = 0.5  # resample when the effective sample size drops below this share
    resampler: Literal["systematic", "stratified"] = "systematic"
    mode_window_m: float = 1.0  # estimate: weighted mean of the particles within +-this of the densest spot
    confidence_window_m: float = 1.0  # confidence: share of the weight within +-this of the estimate
    reseed_below_confidence: float = 0.3  # below this confidence, each update re-seeds ...
    reseed_fraction: float = 0.02  # ... this share of the particles (recovery)
    reseed_at_scores: float = 0.5  # share of re-seeded particles put at the frame's scored nodes; rest uniform
    tracking_confidence: float = 0.6  # INITIALISING/LOST -> TRACKING at or above this confidence ...
    tracking_after_updates: int = 3  # ... for this many updates in a row
    lost_confidence: float = 0.25  # TRACKING -> LOST below this confidence ...
    lost_after_updates: int = 20  # ... for this many updates in a row
    lost_reseed_fraction: float = 0.5  # share of the particles re-seeded uniformly on becoming LOST
    # LOST -> TRACKING at this lower confidence where the estimate lies within +-reacquire_window_m (plus the
    # motion noise of the distance flown since) of where the lost (confirmed) fix has gone by odometry: found
    # again where it was expected (a weak night stretch), not anywhere; the fix is provisional as any other
    reacquire_confidence: float = 0.3
    reacquire_window_m: float = 2.0
    # a fix (TRACKING from INITIALISING or LOST) is only confirmed once the vehicle has flown this far along the
    # route in TRACKING: until then a confidence below lost_confidence is LOST at once, and the agreement is
    # forgotten (one view can match a place that is not there; flying on it breaks the match)
    confirm_distance_m: float = 1.0
    candidate_window_m: float = 3.0  # TRACKING: compare nodes within +-max(this, 2 spread) of the estimate ...
    candidate_max_nodes: int = 21  # ... but at most this many (bounded cost per frame)

    def validate(self, key: str) -> None:
        _check(self.particles >= 10, f"{key}.particles", "must be at least 10")
        _check(self.motion_noise_fraction >= 0, f"{key}.motion_noise_fraction", "must be >= 0")
        _check(self.motion_noise_m >= 0, f"{key}.motion_noise_m", "must be >= 0")
        _check(self.score_exponent > 0, f"{key}.score_exponent", "must be positive")
        _check(self.evidence_score_none >= 0, f"{key}.evidence_score_none", "must be >= 0")
        _check(self.evidence_score_full > self.evidence_score_none, f"{key}.evidence_score_full",
               "must exceed evidence_score_none")
        _check(self.min_peak_score >= 0, f"{key}.min_peak_score", "must be >= 0")
        _check(0 < self.agreement_smoothing <= 1, f"{key}.agreement_smoothing", "must be in (0, 1]")
        _check(0 < self.agreement_fall_smoothing <= 1, f"{key}.agreement_fall_smoothing", "must be in (0, 1]")
        _check(0 <= self.blind_decay < 1, f"{key}.blind_decay", "must be in [0, 1)")
        _check(0 < self.resample_ess_fraction <= 1, f"{key}.resample_ess_fraction", "must be in (0, 1]")
        _check(self.mode_window_m > 0, f"{key}.mode_window_m", "must be positive")
        _check(self.confidence_window_m > 0, f"{key}.confidence_window_m", "must be positive")
        for name in ("reseed_below_confidence", "reseed_fraction", "reseed_at_scores", "lost_reseed_fraction"):
            _check(0 <= getattr(self, name) <= 1, f"{key}.{name}", "must be in [0, 1]")
        _check(0 < self.tracking_confidence <= 1, f"{key}.tracking_confidence", "must be in (0, 1]")
        _check(0 <= self.lost_confidence < self.tracking_confidence, f"{key}.lost_confidence",
               "must be in [0, tracking_confidence)")
        _check(self.lost_confidence < self.reacquire_confidence <= 1, f"{key}.reacquire_confidence",
               "must be in (lost_confidence, 1] (above tracking_confidence it is tracking_confidence)")
        _check(self.reacquire_window_m >= 0, f"{key}.reacquire_window_m", "must be >= 0")
        _check(self.tracking_after_updates >= 1, f"{key}.tracking_after_updates", "must be at least 1")
        _check(self.lost_after_updates >= 1, f"{key}.lost_after_updates", "must be at least 1")
        _check(self.confirm_distance_m >= 0, f"{key}.confirm_distance_m", "must be >= 0")
        _check(self.candidate_window_m > 0, f"{key}.candidate_window_m", "must be positive")
        _check(self.candidate_max_nodes >= 3, f"{key}.candidate_max_nodes", "must be at least 3")


@dataclass(frozen=True)
class LateralConfig:
    """The sideways offset from the taught path, from parallax against the taught images
    (tnr_air/localize/lateral.py; docs/repeat.md)."""

    min_points: int = 9  # fewer 2-D/3-D correspondences (or triangulated points): no measurement
    # through a learned view's own 3-D points at least this many: its pose error is in every such frame, and at
    # night 10-15 correspondences gave offsets 30-40 cm off that the filter took as agreeing (bench/experiences.py)
    view_min_points: int = 16
    min_baseline_m: float = 0.3  # a taught pair closer than this (a turn on the spot) gives no depth
    max_baseline_m: float = 4.0
    pair_threshold_px: float = 1.0  # essential-matrix inlier threshold between two taught images
    max_pair_direction_error_deg: float = 20.0  # the pair's direction of travel must agree with odometry ...
    max_pair_turn_error_deg: float = 5.0  # ... and so must its turn
    # a node where the route turns faster than this (per metre to a neighbour) gives no measurement: the rotation
    # swamps the short baselines (the curved route's 120 degree turn, at 50 deg/m, still helps the loop)
    max_pair_turn_deg_per_m: float = 90.0
    min_depth_m: float = 0.2
    max_depth_m: float = 60.0
    min_parallax_deg: float = 1.0  # a point seen at a smaller angle between the pair has no usable depth
    match_radius_px: float = 60.0  # guided matching: a pair must move by the image shift within this ...
    min_similarity: float = 0.5  # ... and match at this descriptor cosine (mutual nearest neighbours)
    robust_px: float = 2.0  # Cauchy scale of the pose fit: residuals well beyond this barely count
    std_scale: float = 1.3  # the fit's standard deviation times this is the measurement's
    max_measurement_std_m: float = 0.25  # a less certain measurement is not used (far or flat scene)
    min_measurement_std_m: float = 0.03  # fused with at least this std: frames against one node share its errors,
    full_weight_points: int = 20  # with fewer correspondences the floor grows as full_weight_points / points
    along_std_m_per_m: float = 0.08  # ... and more per metre the camera is beyond 0.5 m from the node
    second_node_along_m: float = 0.3  # this far from the node, the neighbour on that side is measured as well
    max_std_m: float = 0.08  # the fused offset is steered by only while its standard deviation is below this
    gate_sigma: float = 4.0  # a measurement further than this many sigma from the prediction is rejected ...
    reset_after_rejections: int = 5  # ... unless this many come in a row (then the filter starts again)
    offset_noise_m_per_sqrt_s: float = 0.03  # random walk of the offset the model does not explain
    drift_noise_m_s_per_sqrt_s: float = 0.015  # how fast the drift (wind) may change ...
    drift_time_constant_s: float = 10.0  # ... relaxing to 0 over this long, and at most
    max_drift_m_s: float = 0.1
    initial_drift_std_m_s: float = 0.1

    def validate(self, key: str) -> None:
        _check(self.min_points >= 6, f"{key}.min_points", "must be at least 6 (a pose has 6 unknowns)")
        _check(self.view_min_points >= self.min_points, f"{key}.view_min_points", "must be at least min_points")
        _check(0 < self.min_baseline_m < self.max_baseline_m, f"{key}.min_baseline_m",
               "must satisfy 0 < min_baseline_m < max_baseline_m")
        _check(0 < self.min_depth_m < self.max_depth_m, f"{key}.min_depth_m",
               "must satisfy 0 < min_depth_m < max_depth_m")
        _check(-1 <= self.min_similarity < 1, f"{key}.min_similarity", "must be in [-1, 1)")
        for name in ("pair_threshold_px", "max_pair_direction_error_deg", "max_pair_turn_error_deg",
                     "max_pair_turn_deg_per_m", "robust_px", "match_radius_px", "std_scale", "max_measurement_std_m",
                     "max_std_m", "gate_sigma", "drift_time_constant_s", "max_drift_m_s"):
            _check(getattr(self, name) > 0, f"{key}.{name}", "must be positive")
        for name in ("min_parallax_deg", "min_measurement_std_m", "along_std_m_per_m", "second_node_along_m",
                     "offset_noise_m_per_sqrt_s", "drift_noise_m_s_per_sqrt_s", "initial_drift_std_m_s"):
            _check(getattr(self, name) >= 0, f"{key}.{name}", "must be >= 0")
        _check(self.reset_after_rejections >= 1, f"{key}.reset_after_rejections", "must be at least 1")
        _check(self.full_weight_points >= 1, f"{key}.full_weight_points", "must be at least 1")


@dataclass(frozen=True)
class ControlConfig:
    """Image shift -> yaw and vertical rate, forward speed from the taught profile (tnr_air/control)."""

    yaw_gain_per_s: float = 1.0  # yaw rate (rad/s) per radian of horizontal image offset, atan(dx / fx)
    vertical_gain_m_s_per_rad: float = 1.0  # descent rate (m/s) per radian of vertical offset, atan(dy / fy)
    node_shift_weight: float = 0.0  # 0..1: share of the stored node-to-node shift expected here taken off dx, dy
    yaw_feedforward: bool = True  # fly the taught heading change per metre (turns) on top of the correction
    vertical_feedforward: bool = True  # fly the taught altitude change per metre (climbs)
    profile_window_m: float = 1.0  # the taught profile is averaged over this much route around the estimate
    min_progress_m_s: float = 0.15  # the taught forward speed is at least this while the route goes on
    turn_slowdown_start_deg_s: float = 10.0  # |yaw rate| where forward speed starts to drop ...
    turn_slowdown_full_deg_s: float = 45.0  # ... and where it reaches turn_speed_factor
    turn_speed_factor: float = 0.4
    confidence_slow: float = 0.3  # at or below this confidence: low_confidence_speed_factor ...
    confidence_full_speed: float = 0.6  # ... ramping linearly to full speed at this confidence
    low_confidence_speed_factor: float = 0.3  # creep on at low confidence: the next node is what restores it
    confirm_speed_factor: float = 0.7  # forward speed factor while a fix is not confirmed yet (localize:)
    no_shift_yaw: Literal["feedforward", "zero"] = "feedforward"  # yaw rate when no shift is available
    no_shift_speed_factor: float = 0.5  # forward speed factor when no shift is available
    # the lateral offset from the images (lateral:): strafe (right_m_s), steer (yaw towards the path, for
    # vehicles that cannot move sideways), off; auto = strafe on a uav, steer on a ground robot
    lateral_mode: Literal["auto", "strafe", "steer", "off"] = "auto"
    # the offset and drift flown are shrunk towards 0 by this many of their stds: at night, in calm air, offsets
    # of a few cm within their uncertainty were mostly wrong matches, and flying them doubled the max deviation
    lateral_deadband_sigma: float = 1.0
    lateral_gain_per_s: float = 2.0  # strafe: right_m_s = -gain * offset - drift
    lateral_drift_compensation: float = 1.0  # strafe: share of the estimated drift (wind) flown against
    lateral_steer_gain_per_s: float = 1.0  # steer: turn towards the path by atan(gain * offset / speed) ...
    lateral_steer_speed_m_s: float = 0.3  # ... with the speed never taken below this (Stanley's softening)

    def validate(self, key: str) -> None:
        _check(self.yaw_gain_per_s >= 0, f"{key}.yaw_gain_per_s", "must be >= 0")
        for name in ("lateral_gain_per_s", "lateral_steer_gain_per_s"):
            _check(getattr(self, name) >= 0, f"{key}.{name}", "must be >= 0")
        _check(0 <= self.lateral_drift_compensation <= 1, f"{key}.lateral_drift_compensation", "must be in [0, 1]")
        _check(self.lateral_deadband_sigma >= 0, f"{key}.lateral_deadband_sigma", "must be >= 0")
        _check(self.lateral_steer_speed_m_s > 0, f"{key}.lateral_steer_speed_m_s", "must be positive")
        _check(self.vertical_gain_m_s_per_rad >= 0, f"{key}.vertical_gain_m_s_per_rad", "must be >= 0")
        _check(0 <= self.node_shift_weight <= 1, f"{key}.node_shift_weight", "must be in [0, 1]")
        _check(self.profile_window_m > 0, f"{key}.profile_window_m", "must be positive")
        _check(0 <= self.min_progress_m_s <= 1.0, f"{key}.min_progress_m_s", "must be in [0, 1] m/s")
        _check(self.turn_slowdown_start_deg_s >= 0, f"{key}.turn_slowdown_start_deg_s", "must be >= 0")
        _check(self.turn_slowdown_full_deg_s > self.turn_slowdown_start_deg_s, f"{key}.turn_slowdown_full_deg_s",
               "must exceed turn_slowdown_start_deg_s")
        _check(0 <= self.confidence_slow < self.confidence_full_speed <= 1, f"{key}.confidence_slow",
               "must satisfy 0 <= confidence_slow < confidence_full_speed <= 1")
        for name in ("turn_speed_factor", "low_confidence_speed_factor", "no_shift_speed_factor",
                     "confirm_speed_factor"):
            _check(0 <= getattr(self, name) <= 1, f"{key}.{name}", "must be in [0, 1]")


@dataclass(frozen=True)
class SafetyConfig:
    """The layer between the controller and the vehicle (tnr_air/control/safety.py). null disables a rule."""

    max_forward_m_s: float = 1.0
    max_backward_m_s: float = 0.0
    max_lateral_m_s: float = 0.5
    max_vertical_m_s: float = 0.5
    max_yaw_rate_deg_s: float = 45.0
    min_altitude_m: Optional[float] = 0.5  # altitude band (telemetry altitude, positive up)
    max_altitude_m: Optional[float] = 10.0
    altitude_recover_m_s: float = 0.2  # vertical speed back into the band
    altitude_approach_s: float = 1.0  # towards a band edge, vertical speed <= distance to the edge / this
    geofence_m: Optional[float] = 5.0  # horizontal distance from the taught path beyond which: hover, land
    geofence_hover_s: float = 2.0
    low_battery_pct: float = 20.0  # at or below: low_battery_action
    low_battery_action: Literal["auto", "land", "hand_back"] = "auto"  # auto: hand_back on mavlink, else land
    lost_land_after_s: Optional[float] = 10.0  # localisation lost: hover (stop), land after this long
    end_action: Literal["hover", "land", "return"] = "hover"  # return: fly the route back to its start
    end_margin_m: float = 0.5  # the route ends this far before its last node
    return_end_action: Literal["hover", "land"] = "land"  # back at the start after a return
    # link lost: hover, land after stale_land_after_s; "return": if the link comes back before that, fly the route
    # back to its start instead of going on
    link_lost_action: Literal["land", "return"] = "land"
    frame_timeout_s: float = 1.0  # no new camera frame for this long: stale
    decision_timeout_s: float = 0.5  # the command was computed this long ago: stale
    stale_land_after_s: Optional[float] = 5.0  # stale or invalid inputs: zero velocity, land after this long

    @property
    def max_yaw_rate_rad_s(self) -> float:
        return math.radians(self.max_yaw_rate_deg_s)

    def validate(self, key: str) -> None:
        for name in ("max_forward_m_s", "max_backward_m_s", "max_lateral_m_s", "max_vertical_m_s",
                     "max_yaw_rate_deg_s", "end_margin_m", "geofence_hover_s"):
            _check(getattr(self, name) >= 0, f"{key}.{name}", "must be >= 0")
        for name in ("altitude_recover_m_s", "altitude_approach_s", "frame_timeout_s", "decision_timeout_s"):
            _check(getattr(self, name) > 0, f"{key}.{name}", "must be positive")
        if self.min_altitude_m is not None and self.max_altitude_m is not None:
            _check(self.min_altitude_m < self.max_altitude_m, f"{key}.max_altitude_m", "must exceed min_altitude_m")
        _check(self.geofence_m is None or self.geofence_m > 0, f"{key}.geofence_m", "must be positive (or null)")
        _check(0 <= self.low_battery_pct < 100, f"{key}.low_battery_pct", "must be in [0, 100)")
        for name in ("lost_land_after_s", "stale_land_after_s"):
            _check(getattr(self, name) is None or getattr(self, name) >= 0, f"{key}.{name}", "must be >= 0 (or null)")


# --- routes that learn (tnr_air/route/learning.py, tnr_air/route/experiences.py; docs/route.md) ------------------

@dataclass(frozen=True)
class ExperiencesConfig:
    """What a repeat adds to the route it flies: a new view of a node where the node's views match it weakly.
    Scores are HoS similarity / the node's impostor level, as localize.*: 1 is what unrelated images score."""

    learn: bool = True  # `tnr-air repeat` learns (`--no-learn` turns it off for one flight)
    max_per_node: int = 3  # learned views kept per node besides the taught one (the least useful go first)
    novelty_score: float = 3.0  # a frame is a new view when its best score against the node's views is below this
    min_score: float = 1.6  # ... but not below this: a weaker match's shift to the taught view is not trusted
    # a flight whose nodes score a median below this against their views shows the whole route in a new light
    # (dusk, snow): every node it passed at a confirmed fix is learned, not only those below novelty_score; 0: off.
    # Measured medians: winter dusk after a summer teach 3.7-5.3, autumn by day 7.6-10.8, day repeats 7.9-12.6
    flight_novelty_score: float = 7.0

    def validate(self, key: str) -> None:
        _check(0 <= self.max_per_node <= 32, f"{key}.max_per_node", "must be in [0, 32]")
        _check(self.min_score >= 1.0, f"{key}.min_score", "must be >= 1 (what unrelated images score)")
        _check(self.novelty_score > self.min_score, f"{key}.novelty_score", "must exceed min_score")
        _check(self.flight_novelty_score == 0 or self.flight_novelty_score > self.min_score,
               f"{key}.flight_novelty_score", "must exceed min_score (or be 0: off)")
