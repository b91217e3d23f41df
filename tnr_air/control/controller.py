"""From the image shift against the nearest taught node to a body-frame velocity command.

Sign derivation (body FRD: yaw rate positive = turning right; image x to the right, y downwards; pinhole camera
looking forward with focal lengths fx, fy in pixels):

Heading. A far feature at bearing b (to the right of the camera axis) is imaged at x = cx + fx * tan(b). Taught,
the vehicle had heading h_t; now it has h = h_t + e (e > 0: yawed to the right of the taught heading). The same
world feature now lies at bearing b - e, so for a feature on the taught axis (b = 0)

    dx = x_now - x_taught = fx * tan(-e) - 0   =>   atan(dx / fx) = -e.

Yawed right (e > 0) the world appears shifted left (dx < 0). To remove e the vehicle must turn left (negative
yaw rate), so

    yaw_rate = -K * e = +K * atan(dx / fx)        [rad/s, K = yaw_gain_per_s].

(Written with a left-positive yaw, as in ROS FLU, the same law reads yaw_rate = -K * atan(dx / fx).)

Altitude. A feature at depth D and height p (positive up) is imaged at y = cy + fy * (a - p) / D for a camera
at altitude a (features below the camera appear below the image centre). Taught at a_t, now at a = a_t + e_z:

    dy = y_now - y_taught = fy * e_z / D   =>   atan(dy / fy) ~ e_z / D.

Too high (e_z > 0) the features appear lower (dy > 0) and the vehicle must descend, i.e. positive down speed:

    down_m_s = +K_z * atan(dy / fy)               [m/s, K_z = vertical_gain_m_s_per_rad].

Between nodes, even a perfect repeat sees part of the shift from this node to the next (the view changes along
the route, most in turns). With node_shift_weight w the shift expected at this distance from the stored
node-to-node shift is taken off: dx' = dx - w * expected_dx (same for dy); w = 0 uses the raw shift.

Lateral offset. With the offset e of the camera to the right of the taught path (tnr_air/localize/lateral.py;
e > 0: right of the path) and the drift b the filter attributes to wind, a vehicle that can strafe flies

    right_m_s = -K_l * e' - c * b'                [m/s, K_l = lateral_gain_per_s, c = lateral_drift_compensation]

(right of the path: move left), where e' and b' are e and b shrunk towards 0 by k times their standard deviations
(k = lateral_deadband_sigma): what the estimate says within its own uncertainty is not flown (at night a few wrong
matches hold it a few cm off, and flying that doubled the calm-air max deviation). One that cannot (ground robot,
fixed wing) turns towards the path, Stanley style: the heading to hold is theta = -atan(K_s * e' / max(|v|, v0))
from the path's, i.e. an extra yaw rate K * theta.
Driving backwards the same heading change moves the vehicle the other way, so the extra yaw rate changes sign.
Nothing is done with an estimate that is not certain enough (LateralEstimate.usable false).

A car (a ground robot with Ackermann steering, min_turn_radius_m R) turns only while it moves: its yaw rate is at
most |v| / R at forward speed v, whichever way it drives (its autopilot reverses the steering when backing up, so a
yaw rate keeps its sign). The whole yaw rate (feed-forward, heading and lateral correction) is limited to that; a
turn sharper than the radius is driven at full lock, slowed down in the turn as any sharp turn is, never stopped
(the repeat always makes progress, see below), and `turn_limited` says so.

Reverse (fly the route back to its start): the forward speed is the taught speed at this distance, negated; the
feed-forward turn and climb per metre times that negative speed fly the taught turns and climbs backwards. The
camera still faces the taught way, so the image shift and the lateral offset mean what they mean forwards.

Forward speed: the taught forward speed at the estimated distance (at least min_progress_m_s while the route goes
on: a stretch the pilot flew slowly, or turned on the spot, must not stop the repeat), slowed in turns (linear
ramp on |yaw rate|) and at low confidence (linear ramp between two confidence thresholds). The taught
turns and climbs are flown as feed-forward: heading (altitude) change per metre of the taught profile times the
forward speed now commanded, so slowing down in a turn keeps its radius. With no shift (black frame, too few
matches) there is no correction: the yaw rate is the feed-forward only (no_shift_yaw: feedforward) or zero
(no_shift_yaw: zero), and the speed is scaled by no_shift_speed_factor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

from tnr_air.config import ControlConfig
from tnr_air.control.profile import TaughtProfile
from tnr_air.values import VelocityCommand


def yaw_correction_rad_s(dx_px: float, fx_px: float, gain_per_s: float) -> float:
    """Yaw rate (rad/s, positive right) that turns towards the taught heading, from dx = x_now - x_taught."""
    return gain_per_s * math.atan(dx_px / fx_px)


def down_correction_m_s(dy_px: float, fy_px: float, gain_m_s_per_rad: float) -> float:
    """Downward speed (m/s, positive down) that returns to the taught altitude, from dy = y_now - y_taught."""
    return gain_m_s_per_rad * math.atan(dy_px / fy_px)


def lateral_mode(mode: str, kind: str) -> str:
    """The lateral control a platform gets: control.lateral_mode, with auto = strafe on a uav, steer on the
    ground."""
    if mode == "auto":
        return "steer" if kind == "ground" else "strafe"
    return mode


def shrink(value: float, by: float) -> float:
    """`value` moved towards 0 by `by` (and 0 within it): what an estimate says beyond its own uncertainty."""
    return math.copysign(max(0.0, abs(value) - by), value)


def strafe_correction_m_s(offset_m: float, drift_m_s: float, gain_per_s: float, compensation: float) -> float:
    """Sideways speed (m/s, positive right) that removes an offset `offset_m` to the right of the path."""
    return -(gain_per_s * offset_m + compensation * drift_m_s)


def steer_correction_rad_s(offset_m: float, forward_m_s: float, steer_gain_per_s: float, soft_speed_m_s: float,
                           yaw_gain_per_s: float) -> float:
    """Extra yaw rate (rad/s, positive right) that turns towards the path (Stanley), for vehicles that cannot
    strafe; its sign follows the direction of travel."""
    theta = -math.atan(steer_gain_per_s * offset_m / max(abs(forward_m_s), soft_speed_m_s))
    return yaw_gain_per_s * theta * (1.0 if forward_m_s >= 0 else -1.0)


def limit_turn_to_radius(yaw_rate_rad_s: float, forward_m_s: float, min_turn_radius_m: Optional[float]) -> float:
    """The yaw rate a car can make at `forward_m_s`: at most |v| / R, with its sign (forwards or backwards); a
    robot without a turning radius (None: skid-steer, differential drive) turns on the spot, unlimited here."""
    if min_turn_radius_m is None:
        return yaw_rate_rad_s
    limit = abs(forward_m_s) / min_turn_radius_m
    return max(-limit, min(limit, yaw_rate_rad_s))


def ramp(value: float, at_low: float, at_high: float, low_factor: float, high_factor: float) -> float:
    """Linear from low_factor at `at_low` to high_factor at `at_high`, constant outside."""
    if value <= at_low:
        return low_factor
    if value >= at_high:
        return high_factor
    return low_factor + (high_factor - low_factor) * (value - at_low) / (at_high - at_low)


@dataclass(frozen=True)
class ControlOutput:
    """The command and how it came about (for the flight log and the console)."""

    command: VelocityCommand
    taught_forward_m_s: float
    speed_factor: float  # commanded / taught forward speed
    yaw_feedforward_rad_s: float
    yaw_correction_rad_s: float
    down_feedforward_m_s: float
    down_correction_m_s: float
    has_shift: bool
    right_correction_m_s: float = 0.0  # strafe towards the path
    lateral_yaw_rad_s: float = 0.0  # steer towards the path (included in the command's yaw rate)
    turn_limited: bool = False  # a car: the yaw rate asked for was more than its turning radius allows


class Controller:
    """Shift -> velocity command. `fx_px`, `fy_px`: focal lengths in pixels of the images the shifts were measured
    in (CameraConfig.focal_x / focal_y for full-resolution keypoints). `min_turn_radius_m`: a car's tightest turn
    (None: it turns on the spot)."""

    def __init__(self, profile: TaughtProfile, fx_px: float, fy_px: float, cfg: Optional[ControlConfig] = None,
                 kind: str = "uav", min_turn_radius_m: Optional[float] = None):
        for name, f in (("fx_px", fx_px), ("fy_px", fy_px)):
            if not (math.isfinite(f) and f > 0):
                raise ValueError(f"{name} is {f!r}, must be a positive focal length in pixels")
        self.profile = profile
        self.fx_px = float(fx_px)
        self.fy_px = float(fy_px)
        self.cfg = cfg if cfg is not None else ControlConfig()
        self.lateral_mode = lateral_mode(self.cfg.lateral_mode, kind)
        if min_turn_radius_m is not None and not (math.isfinite(min_turn_radius_m) and min_turn_radius_m > 0):
            raise ValueError(f"min_turn_radius_m is {min_turn_radius_m!r}, must be a positive number of metres")
        self.min_turn_radius_m = min_turn_radius_m

    def command(self, distance_m: float, confidence: float, node_index: Optional[int],
                dx_px: Optional[float], dy_px: Optional[float], lateral=None, reverse: bool = False,
                confirming: bool = False) -> ControlOutput:
        """The command for one frame. `distance_m`, `confidence`, `node_index` come from the localisation
        estimate; (dx_px, dy_px) is the shift of the current image against node `node_index` (None, or
        non-finite, when there is none); `lateral` the fused lateral offset (a LateralEstimate, or None);
        `reverse`: fly back towards the start of the route; `confirming`: the fix is not confirmed yet (fly on
        it slowly: a wrong one is broken within a metre)."""
        if not math.isfinite(distance_m):
            raise ValueError(f"distance_m is {distance_m!r}, not a finite distance")
        if not math.isfinite(confidence):
            raise ValueError(f"confidence is {confidence!r}, not a finite number")
        cfg = self.cfg
        has_shift = (node_index is not None and dx_px is not None and dy_px is not None
                     and math.isfinite(dx_px) and math.isfinite(dy_px))

        yaw_corr = down_corr = 0.0
        if has_shift:
            exp_dx, exp_dy = (self.profile.expected_shift_px(distance_m, node_index)
                              if cfg.node_shift_weight > 0 else (0.0, 0.0))
            yaw_corr = yaw_correction_rad_s(dx_px - cfg.node_shift_weight * exp_dx, self.fx_px, cfg.yaw_gain_per_s)
            down_corr = down_correction_m_s(dy_px - cfg.node_shift_weight * exp_dy, self.fy_px,
                                            cfg.vertical_gain_m_s_per_rad)

        taught_forward = max(0.0, self.profile.forward_m_s(distance_m))  # repeat never flies backwards
        # the route goes on (flying back: towards its start): a repeat always makes progress
        if (distance_m > self.profile.motion_start_m) if reverse else (distance_m < self.profile.motion_end_m):
            taught_forward = max(taught_forward, cfg.min_progress_m_s)
        heading_rate_rad_m = self.profile.heading_rate_rad_m(distance_m) if cfg.yaw_feedforward else 0.0
        if not has_shift and cfg.no_shift_yaw == "zero":
            heading_rate_rad_m = 0.0
        # the turn the vehicle is about to fly, at the taught speed: what decides how much to slow down
        turn_rad_s = abs(heading_rate_rad_m * taught_forward + yaw_corr)
        factor = ramp(turn_rad_s, math.radians(cfg.turn_slowdown_start_deg_s),
                      math.radians(cfg.turn_slowdown_full_deg_s), 1.0, cfg.turn_speed_factor)
        factor *= ramp(confidence, cfg.confidence_slow, cfg.confidence_full_speed, cfg.low_confidence_speed_factor,
                       1.0)
        if not has_shift:
            factor *= cfg.no_shift_speed_factor
        if confirming:
            factor *= cfg.confirm_speed_factor
        forward = taught_forward * factor * (-1.0 if reverse else 1.0)

        yaw_ff = heading_rate_rad_m * forward  # taught heading change per metre at the speed flown now
        down_ff = self.profile.down_rate_m_m(distance_m) * forward if cfg.vertical_feedforward else 0.0
        right = lateral_yaw = 0.0
        if lateral is not None and lateral.usable:
            # only what the estimate says beyond its own uncertainty is flown
            k = cfg.lateral_deadband_sigma
            offset = shrink(lateral.offset_m, k * (lateral.std_m or 0.0))
            if self.lateral_mode == "strafe":
                drift = shrink(lateral.drift_m_s or 0.0, k * (lateral.drift_std_m_s or 0.0))
                right = strafe_correction_m_s(offset, drift, cfg.lateral_gain_per_s, cfg.lateral_drift_compensation)
            elif self.lateral_mode == "steer":
                lateral_yaw = steer_correction_rad_s(offset, forward, cfg.lateral_steer_gain_per_s,
                                                     cfg.lateral_steer_speed_m_s, cfg.yaw_gain_per_s)
        yaw = yaw_ff + yaw_corr + lateral_yaw
        turn = limit_turn_to_radius(yaw, forward, self.min_turn_radius_m)
        cmd = VelocityCommand(forward_m_s=forward, right_m_s=right, down_m_s=down_ff + down_corr, yaw_rate_rad_s=turn)
        return ControlOutput(cmd, taught_forward, factor, yaw_ff, yaw_corr, down_ff, down_corr, has_shift, right,
                             lateral_yaw, turn_limited=abs(turn - yaw) > 1e-9)
