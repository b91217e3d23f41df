"""The repeat camera's sideways offset from the taught path, from parallax against the taught images.

A heading error shifts near and far features alike; a sideways offset shifts near features more than far ones.
So the offset is measurable wherever the taught view holds features at known, different depths:

1. Structure of a taught node (once per node, cached): the node and a neighbouring node are a stereo pair (the
   one behind, which still sees the node's near points, and the one ahead, merged). Their
   relative pose comes from the images (essential matrix with the camera intrinsics, OpenCV's USAC), checked
   against the odometry of the teach flight (direction of travel, turn between them) and scaled by the
   odometry baseline. The matched keypoints are triangulated into 3-D points in the node's camera frame (x right,
   y down, z along the optical axis), keeping those seen at enough parallax.
2. Measurement (per frame): the query's keypoints matched to the node's that have a depth (mutual nearest
   neighbours among the pairs that move by about the image shift) give 2-D/3-D correspondences; the query
   camera's pose relative to the node (centre C, rotation R) is the robust least-squares fit of their projections (Gauss-Newton with Cauchy weights, from the heading the image shift
   gives). C_x is the offset to the right of the taught camera; its standard deviation comes from the fit's
   covariance. The offset is not observable when C_x and the heading explain the matches alike (all points
   far or at one depth) or when too few points match: the covariance then grows, and a measurement less
   certain than `max_measurement_std_m` is not used. Between two nodes both are measured against. The offset is
   then taken from the taught path where the camera is (the neighbouring nodes give it in a turn).
   Through a learned view (the frame matched one of the node's experiences better than its taught view): the view
   has 3-D points of its own (`view_structure`), triangulated with a view the same flight learned at a neighbouring
   node, and placed in the node's frame by the view's own pose against the taught node (measured once, like a
   frame). The query is fitted to those, so a night frame needs correspondences with the dusk view only, not with
   the day's taught image as well. A view without a partner falls back to the taught node's points found in it.
3. Fusion (`LateralFilter`): a Kalman filter over (offset, drift): between frames the offset moves by the body's
   own lateral velocity plus its forward speed times the measured heading error plus a drift (wind, slowly
   varying, relaxing to 0 without measurements, at most `max_drift_m_s`); measurements further than `gate_sigma`
   standard deviations from the prediction are rejected.

Signs: offset > 0 means the vehicle is to the right of the taught path (body FRD, right positive), so a
multirotor corrects it with a negative `right_m_s`. docs/repeat.md derives it and lists the limits.
"""

from __future__ import annotations

import dataclasses
import math
from collections import OrderedDict
from dataclasses import dataclass
from typing import Optional

import cv2
import numpy as np
import torch
from filterpy.kalman import KalmanFilter

from tnr_air.config import CameraConfig, LateralConfig
from tnr_air.features.base import Features


def camera_matrix(camera: CameraConfig) -> np.ndarray:
    cx, cy = camera.principal
    return np.array([[camera.focal_x, 0.0, cx], [0.0, camera.focal_y, cy], [0.0, 0.0, 1.0]])


def yaw_rotation(heading_rad: float) -> np.ndarray:
    """R taking node-camera coordinates to those of a camera turned right by `heading_rad` (about camera y, down)."""
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def heading_of(rotation: np.ndarray) -> float:
    """The right-positive heading of the camera whose rotation (node -> camera coordinates) is `rotation`: the
    camera's optical axis in node coordinates is the rotation's third row."""
    return math.atan2(float(rotation[2, 0]), float(rotation[2, 2]))


# --- 1. structure of a taught node ------------------------------------------------------------------------------

@dataclass(frozen=True)
class NodeStructure:
    """3-D points of a taught node: `keypoints` (M,) index the node's keypoints, `points` (M, 3) are in its camera
    frame (x right, y down, z forward, metres), triangulated with node `partner` over `baseline_m` (with several
    partners merged: the first one's)."""

    node: int
    partner: int
    baseline_m: float
    keypoints: np.ndarray
    points: np.ndarray

    def __len__(self) -> int:
        return int(self.keypoints.shape[0])


def expected_motion(pose_a, pose_b) -> tuple[np.ndarray, float]:
    """From odometry poses (x, y, z, yaw; NED, yaw right-positive) of two nodes: the centre of b in a's camera
    frame (x right, y down, z forward) and the turn from a to b (rad, positive right)."""
    dx, dy, dz = (float(pose_b[i] - pose_a[i]) for i in range(3))
    c, s = math.cos(pose_a[3]), math.sin(pose_a[3])
    forward, right = c * dx + s * dy, -s * dx + c * dy
    turn = (float(pose_b[3] - pose_a[3]) + math.pi) % (2 * math.pi) - math.pi
    return np.array([right, dz, forward]), turn


def triangulate_pair(node: int, feats: Features, partner: int, partner_feats: Features, odometry_centre: np.ndarray,
                     odometry_turn_rad: float, K: np.ndarray, hos, cfg: LateralConfig) -> Optional[NodeStructure]:
    """The node's 3-D points from the pair (node, partner), or None when the pair gives no trustworthy geometry
    (too few matches, a pose the odometry contradicts, a turn on the spot)."""
    baseline = float(np.linalg.norm(odometry_centre))
    if not cfg.min_baseline_m <= baseline <= cfg.max_baseline_m:
        return None
    ia, ib = hos.mutual_matches(feats, partner_feats)
    if ia.size < cfg.min_points:
        return None
    pa = feats.keypoints[ia].astype(np.float64)
    pb = partner_feats.keypoints[ib].astype(np.float64)
    E, mask = cv2.findEssentialMat(pa, pb, K, cv2.USAC_FAST, 0.999, cfg.pair_threshold_px)
    if E is None or E.shape != (3, 3) or mask is None:
        return None
    _, R, t, mask = cv2.recoverPose(E, pa, pb, K, mask=mask.copy())
    inlier = mask.ravel() > 0
    if inlier.sum() < cfg.min_points:
        return None
    centre = (-R.T @ t).ravel()  # the partner's camera centre in the node's frame, unit length
    expected = odometry_centre / baseline
    if math.degrees(math.acos(min(1.0, float(centre @ expected)))) > cfg.max_pair_direction_error_deg:
        return None
    if abs(math.degrees(heading_of(R) - odometry_turn_rad)) > cfg.max_pair_turn_error_deg:
        return None
    t_m = t.ravel() * baseline
    P1 = K @ np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = K @ np.hstack([R, t_m[:, None]])
    Xh = cv2.triangulatePoints(P1, P2, pa[inlier].T, pb[inlier].T)
    with np.errstate(divide="ignore", invalid="ignore"):
        X = (Xh[:3] / Xh[3]).T
    Xb = X @ R.T + t_m
    c2 = centre * baseline
    ray_a = X / np.maximum(np.linalg.norm(X, axis=1, keepdims=True), 1e-12)
    ray_b = X - c2
    ray_b /= np.maximum(np.linalg.norm(ray_b, axis=1, keepdims=True), 1e-12)
    parallax = np.degrees(np.arccos(np.clip((ray_a * ray_b).sum(1), -1.0, 1.0)))
    good = (np.isfinite(X).all(1) & (X[:, 2] > cfg.min_depth_m) & (Xb[:, 2] > cfg.min_depth_m)
            & (X[:, 2] < cfg.max_depth_m) & (parallax >= cfg.min_parallax_deg))
    if good.sum() < cfg.min_points:
        return None
    return NodeStructure(node, partner, baseline, ia[inlier][good], X[good])


def merge_structures(pairs: list[NodeStructure]) -> NodeStructure:
    """One node's points from several pairs; a keypoint triangulated twice keeps the first pair's depth."""
    first = pairs[0]
    keypoints, points = [first.keypoints], [first.points]
    seen = set(first.keypoints.tolist())
    for pair in pairs[1:]:
        new = np.array([k not in seen for k in pair.keypoints.tolist()], bool)
        keypoints.append(pair.keypoints[new])
        points.append(pair.points[new])
        seen.update(pair.keypoints[new].tolist())
    return NodeStructure(first.node, first.partner, first.baseline_m, np.concatenate(keypoints),
                         np.concatenate(points))


# --- 2. one measurement -----------------------------------------------------------------------------------------

@dataclass(frozen=True)
class OffsetMeasurement:
    """The query camera relative to the taught node's camera, from one frame."""

    lateral_m: float  # offset of the camera centre to the right of the node's camera
    std_m: float  # its standard deviation (the fit's covariance, times LateralConfig.std_scale)
    along_m: float  # ahead of the node's camera
    heading_rad: float  # turned right of the node's camera
    points: int  # correspondences used (Cauchy weight above one half)
    node: int


@dataclass(frozen=True)
class ViewOfNode:
    """A learned view of a node as the lateral fit uses it: its id, features and shift to the taught view, and
    `partners`: (node, id, features, shift) of views the same flight learned at neighbouring nodes, nearest first
    (read only while the view has no structure yet: `LateralEstimator.has_view_structure`)."""

    exp_id: int
    features: Features
    shift_px: tuple[float, float]
    partners: tuple = ()


@dataclass(frozen=True)
class ViewStructure:
    """A learned view's 3-D points in its node's frame (`structure.keypoints` index the view's keypoints) and the
    standard deviation of the view's own lateral position there, which every offset measured through it shares."""

    structure: NodeStructure
    pose_std_m: float


def solve_pose(points: np.ndarray, pixels: np.ndarray, K: np.ndarray, heading0_rad: float, robust_px: float,
               iterations: int = 12) -> Optional[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """Camera centre C (3,), rotation R (node -> camera), covariance of C (3, 3) and the final weights, for 3-D
    points (N, 3) in node coordinates seen at `pixels` (N, 2): minimises the Cauchy-weighted reprojection error
    by Gauss-Newton from C = 0 and the heading `heading0_rad`. None when the fit is degenerate."""
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    C = np.zeros(3)
    R = yaw_rotation(heading0_rad)
    w = np.ones(len(points))
    H = None
    for _ in range(iterations):
        p = (points - C) @ R.T  # (N, 3) in the camera's frame
        z = p[:, 2]
        if (z <= 1e-3).mean() > 0.5:
            return None
        z = np.maximum(z, 1e-3)
        r = np.concatenate([fx * p[:, 0] / z + cx - pixels[:, 0], fy * p[:, 1] / z + cy - pixels[:, 1]])
        n = len(points)
        du = np.zeros((n, 3))  # d(u)/d(p) and d(v)/d(p), (N, 3) each
        du[:, 0], du[:, 2] = fx / z, -fx * p[:, 0] / z ** 2
        dv = np.zeros((n, 3))
        dv[:, 1], dv[:, 2] = fy / z, -fy * p[:, 1] / z ** 2
        # p = R (X - C): dp/dC = -R; a small rotation R <- exp([d]x) R changes p by d x p, so
        # du . (d x p) = d . (p x du)
        J = np.empty((2 * n, 6))
        J[:n, :3], J[n:, :3] = -du @ R, -dv @ R
        J[:n, 3:], J[n:, 3:] = np.cross(p, du), np.cross(p, dv)
        e2 = r[:n] ** 2 + r[n:] ** 2
        w = 1.0 / (1.0 + e2 / robust_px ** 2)  # Cauchy: a wrong match or a wrong depth barely pulls
        ww = np.concatenate([w, w])
        H = J.T @ (J * ww[:, None])
        try:
            step = -np.linalg.solve(H, J.T @ (ww * r))
        except np.linalg.LinAlgError:
            return None
        C = C + step[:3]
        R = cv2.Rodrigues(step[3:])[0] @ R
        if np.abs(step).max() < 1e-5:
            break
    if H is None:
        return None
    # covariance: the weighted residual variance times the inverse of the information matrix
    p = (points - C) @ R.T
    z = np.maximum(p[:, 2], 1e-3)
    r = np.concatenate([fx * p[:, 0] / z + cx - pixels[:, 0], fy * p[:, 1] / z + cy - pixels[:, 1]])
    ww = np.concatenate([w, w])
    dof = max(1.0, float(ww.sum()) - 6.0)
    sigma2 = float((ww * r ** 2).sum()) / dof
    try:
        cov = sigma2 * np.linalg.inv(H)
    except np.linalg.LinAlgError:
        return None
    return C, R, cov[:3, :3], w


def guided_matches(query: Features, ref: Features, shift_px: tuple[float, float], radius_px: float,
                   min_similarity: float) -> tuple[np.ndarray, np.ndarray]:
    """Mutual nearest neighbours among the pairs that move by about the image shift: a reference keypoint at r is
    a candidate for a query keypoint at q only within `radius_px` of q - r = shift (the HoS peak), so each point
    has a few rivals and a weaker descriptor match (night against day) still counts. Indices into query and ref."""
    none = np.zeros(0, np.int64)
    if len(query) == 0 or len(ref) == 0:
        return none, none
    with torch.inference_mode():  # torch's matmul: numpy's BLAS stalls when other processes share the cores
        q_xy = torch.from_numpy(query.keypoints)
        predicted = torch.from_numpy(ref.keypoints) + torch.tensor(shift_px, dtype=torch.float32)
        sim = torch.from_numpy(query.descriptors) @ torch.from_numpy(ref.descriptors).T
        sim[torch.cdist(q_xy, predicted) > radius_px] = -2.0
        value, best_r = sim.max(1)
        best_q = sim.argmax(0)
        q = torch.arange(len(query))
        keep = (best_q[best_r] == q) & (value >= min_similarity)
        return q[keep].numpy(), best_r[keep].numpy()


def _with_depth(feats: Features, index: np.ndarray) -> Features:
    return Features(feats.keypoints[index], feats.descriptors[index], feats.scores[index], feats.image_size,
                    feats.scale)


def measure_offset(query: Features, node_feats: Features, structure: NodeStructure, K: np.ndarray, hos,
                   cfg: LateralConfig, heading0_rad: float = 0.0,
                   shift_px: Optional[tuple[float, float]] = None,
                   view: Optional[tuple[Features, tuple[float, float]]] = None) -> Optional[OffsetMeasurement]:
    """The query camera's offset from the taught node's, or None with too few correspondences or a failed fit.
    `shift_px`: the image shift against the node (HoS, composed to the taught view), which guides the matching
    when given. `view`: a learned view of the node (its features, its shift to the taught view) that the query
    matched better than the taught one: the node's 3-D points are found in the view (matched to the taught
    keypoints around the view's stored shift) and the query is matched to those, so the offset is still the
    query's from the taught camera (the offset composed through the view, with no offset of its own to store)."""
    # matched against the node's keypoints that have a depth only: fewer rivals for each, so more mutual matches
    points3 = _with_depth(node_feats, structure.keypoints)
    depth = structure.points
    if view is not None:
        view_feats, (vdx, vdy) = view
        iv, j = guided_matches(view_feats, points3, (vdx, vdy), cfg.match_radius_px, cfg.min_similarity)
        if iv.size < cfg.min_points:
            return None
        points3, depth = _with_depth(view_feats, iv), depth[j]
        if shift_px is not None and all(v is not None for v in shift_px):
            shift_px = (shift_px[0] - vdx, shift_px[1] - vdy)  # against the view itself
    if shift_px is not None and all(v is not None and math.isfinite(v) for v in shift_px):
        iq, j = guided_matches(query, points3, shift_px, cfg.match_radius_px, cfg.min_similarity)
    else:
        iq, j = hos.mutual_matches(query, points3)
    if iq.size < cfg.min_points:
        return None
    points = depth[j]
    pixels = query.keypoints[iq].astype(np.float64)
    fit = solve_pose(points, pixels, K, heading0_rad, cfg.robust_px)
    if fit is None:
        return None
    C, R, cov, w = fit
    inliers = int((w > 0.5).sum())
    std = math.sqrt(max(float(cov[0, 0]), 0.0)) * cfg.std_scale
    if inliers < cfg.min_points or not math.isfinite(std) or not np.isfinite(C).all():
        return None
    return OffsetMeasurement(float(C[0]), std, float(C[2]), heading_of(R), inliers, structure.node)


def _bound(cache: OrderedDict, size: int) -> None:
    while len(cache) > size:
        cache.popitem(last=False)


# --- 3. fusion over time ----------------------------------------------------------------------------------------

@dataclass(frozen=True)
class LateralEstimate:
    """The fused offset (None before the first accepted measurement) and what this frame contributed."""

    offset_m: Optional[float]  # to the right of the taught path
    std_m: Optional[float]
    drift_m_s: Optional[float]  # the part of the lateral velocity the filter attributes to wind and the like
    usable: bool  # certain enough to steer by (std <= LateralConfig.max_std_m)
    measurement: Optional[OffsetMeasurement] = None
    status: str = ""  # why there is no measurement this frame, or "measured" / "rejected"
    drift_std_m_s: Optional[float] = None  # the drift's std (the controller's deadband shrinks the drift by it)

    @staticmethod
    def none(status: str) -> "LateralEstimate":
        return LateralEstimate(None, None, None, False, None, status)


class LateralFilter:
    """Kalman filter over x = (offset m, drift m/s). predict(dt, lateral_velocity): the offset moves by the
    velocity the vehicle knows of (its lateral speed plus forward speed times heading error) plus the drift, which
    relaxes to 0 over `drift_time_constant_s`;
    update(measurement) fuses a measured offset, rejecting one beyond `gate_sigma` of the prediction unless
    `reset_after_rejections` come in a row (the estimate was wrong, not the measurements)."""

    def __init__(self, cfg: LateralConfig):
        self.cfg = cfg
        self.reset()

    def reset(self) -> None:
        self.kf: Optional[KalmanFilter] = None
        self._rejected = 0

    @property
    def initialised(self) -> bool:
        return self.kf is not None

    def predict(self, dt_s: float, lateral_velocity_m_s: float = 0.0) -> None:
        if self.kf is None or not dt_s > 0:
            return
        kf, cfg = self.kf, self.cfg
        # the drift is a slowly varying wind: it relaxes to 0 over drift_time_constant_s, so that a drift learnt
        # from a few measurements is not flown against for long once they stop
        decay = math.exp(-dt_s / cfg.drift_time_constant_s)
        kf.F = np.array([[1.0, dt_s], [0.0, decay]])
        kf.B = np.array([[dt_s], [0.0]])
        kf.Q = np.diag([cfg.offset_noise_m_per_sqrt_s ** 2 * dt_s, cfg.drift_noise_m_s_per_sqrt_s ** 2 * dt_s])
        v = lateral_velocity_m_s if math.isfinite(lateral_velocity_m_s) else 0.0
        kf.predict(u=np.array([[v]]))

    def update(self, m: OffsetMeasurement) -> bool:
        """Fuse `m`; returns whether it was accepted."""
        cfg = self.cfg
        if self.kf is None:
            self._start(m)
            return True
        kf = self.kf
        innovation = m.lateral_m - float(kf.x[0, 0])
        s = float(kf.P[0, 0]) + m.std_m ** 2
        if innovation ** 2 > cfg.gate_sigma ** 2 * s:
            self._rejected += 1
            if self._rejected >= cfg.reset_after_rejections:
                self._start(m)
                return True
            return False
        self._rejected = 0
        kf.R = np.array([[m.std_m ** 2]])
        kf.update(np.array([[m.lateral_m]]))
        # a multirotor's own velocity loop rejects most of the wind: a larger drift is measurements biased alike
        # (one node's wrong depths, wrong night-time matches), and flying against it would follow the bias
        kf.x[1, 0] = float(np.clip(kf.x[1, 0], -cfg.max_drift_m_s, cfg.max_drift_m_s))
        return True

    def _start(self, m: OffsetMeasurement) -> None:
        kf = KalmanFilter(dim_x=2, dim_z=1, dim_u=1)
        kf.x = np.array([[m.lateral_m], [0.0]])
        kf.P = np.diag([m.std_m ** 2, self.cfg.initial_drift_std_m_s ** 2])
        kf.H = np.array([[1.0, 0.0]])
        self.kf = kf
        self._rejected = 0

    def state(self) -> tuple[Optional[float], Optional[float], Optional[float], Optional[float]]:
        """(offset, its std, drift, its std); all None before the first measurement."""
        if self.kf is None:
            return None, None, None, None
        P = self.kf.P
        return (float(self.kf.x[0, 0]), math.sqrt(max(float(P[0, 0]), 0.0)), float(self.kf.x[1, 0]),
                math.sqrt(max(float(P[1, 1]), 0.0)))


# --- the whole: what the repeat loop calls ----------------------------------------------------------------------

def known_velocity(telemetry, command) -> tuple[float, float]:
    """(forward, right) body speed as the loop knows it: the vehicle's reported velocity, else the last command."""
    v = telemetry.velocity_body_m_s() if telemetry is not None else None
    if v is not None and all(math.isfinite(x) for x in v[:2]):
        return float(v[0]), float(v[1])
    return (float(command.forward_m_s), float(command.right_m_s)) if command is not None else (0.0, 0.0)


class LateralEstimator:
    """Per loop step: `step(now_s, query, node, dx_px, dy_px, velocity)` -> LateralEstimate.

    `route`: a RouteMap (or anything with `features(i)`, `poses()` (N, 4) and `__len__`); `hos`: the recogniser's
    HistogramOfShifts (its matching settings). Node structures are made when a node is first needed and cached
    (`cache_nodes` of them)."""

    def __init__(self, route, camera: CameraConfig, hos, cfg: LateralConfig, cache_nodes: int = 64):
        self.route = route
        self.K = camera_matrix(camera)
        self.hos = hos
        self.cfg = cfg
        self.filter = LateralFilter(cfg)
        self._poses = np.asarray(route.poses(), float)
        self._cache: OrderedDict[int, Optional[NodeStructure]] = OrderedDict()
        self._cache_nodes = cache_nodes
        # per learned view (by id): its pose against its node, and its own 3-D points
        self._view_poses: OrderedDict[int, Optional[OffsetMeasurement]] = OrderedDict()
        self._view_cache: OrderedDict[int, Optional[ViewStructure]] = OrderedDict()
        self._last_s: Optional[float] = None
        self._heading: float = 0.0  # the last measured heading error (rad, right positive)
        self._window: Optional[dict] = None  # this call's taught features, read beforehand (`nodes_needed`)

    def nodes_needed(self, node: int, through_view: bool = False) -> range:
        """The nodes whose features a step at `node` can read: the node, the neighbour measured beside it, and
        the partners their depth comes from (two nodes either side of each); `through_view`: a learned view's
        structure is yet to be made, whose partner views up to two nodes away are placed against their nodes."""
        reach = 4 if through_view else 3
        return range(max(0, node - reach), min(len(self._poses), node + reach + 1))

    def has_view_structure(self, exp_id: int) -> bool:
        """Whether the learned view's structure was made (or found impossible) already."""
        return exp_id in self._view_cache

    def view_pose(self, node: int, exp_id: int, feats: Features,
                  shift_px: tuple[float, float]) -> Optional[OffsetMeasurement]:
        """A learned view's camera against its taught node's (measured like a frame, once per view), or None."""
        if exp_id in self._view_poses:
            return self._view_poses[exp_id]
        structure = self.structure(node)
        m = None
        if structure is not None and all(v is not None and math.isfinite(v) for v in shift_px):
            m = measure_offset(feats, self._features(node), structure, self.K, self.hos, self.cfg,
                               -math.atan(shift_px[0] / self.K[0, 0]), shift_px)
            if m is not None and m.std_m > self.cfg.max_measurement_std_m:
                m = None
        self._view_poses[exp_id] = m
        _bound(self._view_poses, 4 * self._cache_nodes)
        return m

    def _view_world_pose(self, node: int, pose: OffsetMeasurement) -> np.ndarray:
        """(x, y, z, yaw) of a learned view's camera, from its node's taught pose and its pose against it."""
        x, y, z, yaw = self._poses[node]
        c, s = math.cos(yaw), math.sin(yaw)
        return np.array([x + c * pose.along_m - s * pose.lateral_m, y + s * pose.along_m + c * pose.lateral_m, z,
                         yaw + pose.heading_rad])

    def view_structure(self, node: int, view: ViewOfNode) -> Optional[ViewStructure]:
        """The learned view's own 3-D points in the node's frame: triangulated with the nearest partner view
        behind and the nearest ahead that give depth (as a taught node's), the pair's baseline and direction
        checked against where the two views' poses put them, then moved into the node's frame by the view's pose.
        None without a pose or a partner that gives depth."""
        if view.exp_id in self._view_cache:
            self._view_cache.move_to_end(view.exp_id)
            return self._view_cache[view.exp_id]
        result = None
        pose = self.view_pose(node, view.exp_id, view.features, view.shift_px)
        if pose is not None and not self._sharp_turn(node):
            def placed(side):  # the partners on that side, nearest first, with a pose against their node
                for p_node, p_id, p_feats, p_shift in view.partners:
                    if (p_node - node) * side in (1, 2):
                        p_pose = self.view_pose(p_node, p_id, p_feats, p_shift)
                        if p_pose is not None:
                            yield p_node, p_feats, self._view_world_pose(p_node, p_pose)

            own = self._with_nearest(node, view.features, self._view_world_pose(node, pose),
                                     (placed(-1), placed(1)))
            if own is not None:
                # view camera -> node camera: X_node = R^T X_view + C (row vectors: X_view R)
                points = own.points @ yaw_rotation(pose.heading_rad) + np.array([pose.lateral_m, 0.0, pose.along_m])
                result = ViewStructure(NodeStructure(node, own.partner, own.baseline_m, own.keypoints, points),
                                       pose.std_m)
        self._view_cache[view.exp_id] = result
        _bound(self._view_cache, self._cache_nodes)
        return result

    def _features(self, node: int) -> Features:
        if self._window is not None:
            return self._window[node]
        return self.route.features(node)

    def reset(self) -> None:
        """Forget the fused offset (localisation was lost: the next node may be anywhere)."""
        self.filter.reset()
        self._last_s = None
        self._heading = 0.0

    def structure(self, node: int) -> Optional[NodeStructure]:
        """Node `node`'s 3-D points, from the nearest neighbour behind it and the nearest ahead that give depth
        (up to two nodes away), merged: the node behind sees the node's near points (which the one ahead has
        lost from view), the one ahead adds points the other misses."""
        if node in self._cache:
            self._cache.move_to_end(node)
            return self._cache[node]
        feats = self._features(node)
        if self._sharp_turn(node):
            self._cache[node] = None
            return None

        def taught(side):  # the neighbours on that side, nearest first (their features read only when tried)
            for partner in (node + side, node + 2 * side):
                if 0 <= partner < len(self._poses):
                    yield partner, self._features(partner), self._poses[partner]

        merged = self._with_nearest(node, feats, self._poses[node], (taught(-1), taught(1)))
        self._cache[node] = merged
        _bound(self._cache, self._cache_nodes)
        return merged

    def _with_nearest(self, node: int, feats: Features, pose: np.ndarray, sides) -> Optional[NodeStructure]:
        """3-D points of the image `feats` taken at `pose` (x, y, z, yaw) for node `node`: triangulated with the
        nearest candidate behind and the nearest ahead that give depth, merged. `sides`: for behind, then ahead,
        candidates (node, features, pose) nearest first; a side's later ones are not read once one gave depth."""
        found = []
        for candidates in sides:
            for partner, partner_feats, partner_pose in candidates:
                centre, turn = expected_motion(pose, partner_pose)
                pair = triangulate_pair(node, feats, partner, partner_feats, centre, turn, self.K, self.hos,
                                        self.cfg)
                if pair is not None:
                    found.append(pair)
                    break
        return merge_structures(found) if found else None

    def _from_path(self, m: OffsetMeasurement) -> OffsetMeasurement:
        """The offset and heading from the taught path where the camera is, rather than from the node's camera
        line: in a turn the path leaves that line (by about curvature * along^2 / 2: 6 cm 0.4 m past a node on a
        1.4 m radius), so the neighbouring nodes' positions in the node's frame give the path there. The standard
        deviation gets the floor `min_measurement_std_m` (frames against one node share its depth errors) and
        grows by `along_std_m_per_m` per metre beyond 0.5 m from the node."""
        n = m.node
        lo, hi = max(0, n - 1), min(len(self._poses) - 1, n + 1)
        path = np.array([expected_motion(self._poses[n], self._poses[i])[0][[0, 2]] for i in range(lo, hi + 1)])
        x, z = path[:, 0], path[:, 1]  # right, forward of the node's camera
        offset, heading = m.lateral_m, m.heading_rad
        if len(z) >= 2 and np.all(np.diff(z) > 1e-3):
            k = int(np.clip(np.searchsorted(z, m.along_m) - 1, 0, len(z) - 2))
            t = (m.along_m - z[k]) / (z[k + 1] - z[k])
            if -1.0 <= t <= 2.0:  # not beyond the neighbours: no extrapolation
                direction = math.atan2(x[k + 1] - x[k], z[k + 1] - z[k])  # the path's heading there, right positive
                offset = (m.lateral_m - (x[k] + t * (x[k + 1] - x[k]))) * math.cos(direction)
                heading = m.heading_rad - direction
        beyond = max(0.0, abs(m.along_m) - 0.5)  # further than this from the node the error grows
        # the floor grows as the points get fewer: a few matches (at night) are often wrong the same way frame
        # after frame, which the filter would otherwise average as if independent
        floor = self.cfg.min_measurement_std_m * max(1.0, self.cfg.full_weight_points / max(m.points, 1))
        std = math.sqrt(m.std_m ** 2 + floor ** 2 + (self.cfg.along_std_m_per_m * beyond) ** 2)
        return dataclasses.replace(m, lateral_m=float(offset), heading_rad=float(heading), std_m=std)

    def _sharp_turn(self, node: int) -> bool:
        """Whether the route turns faster than max_pair_turn_deg_per_m between the node and a neighbour: there
        even the views beside the node do not separate offset from heading well (the curved route's 120 degree
        turn at 1.2 m radius gave confident errors of 20-40 cm)."""
        for other in (node - 1, node + 1):
            if 0 <= other < len(self._poses):
                centre, turn = expected_motion(self._poses[node], self._poses[other])
                if abs(math.degrees(turn)) > self.cfg.max_pair_turn_deg_per_m * max(float(np.linalg.norm(centre)),
                                                                                    1e-6):
                    return True
        return False

    def step(self, now_s: float, query: Optional[Features], node: Optional[int], dx_px: Optional[float],
             dy_px: Optional[float], velocity_m_s: tuple[float, float],
             shifts: Optional[dict] = None, node_features: Optional[dict] = None,
             view: Optional[ViewOfNode] = None) -> LateralEstimate:
        """One loop step. `node`: the taught node to compare with, None while not localised (the estimate is
        reset: the next node may be anywhere); `query`: the new frame's features, None without a new frame (the
        filter coasts); `dx_px`, `dy_px`: the image shift against the node (it guides the matching, and the fit
        starts at the heading it suggests);
        `velocity_m_s`: (forward, right) body speed as known (`known_velocity`); `shifts`: {node: (dx, dy)} of the
        nodes place recognition compared this frame (a neighbour found there is not compared again);
        `node_features`: {node: Features} for `nodes_needed(node)`, read by the caller (a step in another thread
        than the route's reads nothing from the route itself); `view`: when the node's match was one of its
        learned views: the node is measured through it (its own structure, else the node's points found in it),
        `dx_px`, `dy_px` being the shift composed to the taught view."""
        self._window = node_features
        try:
            return self._step(now_s, query, node, dx_px, dy_px, velocity_m_s, shifts, view)
        finally:
            self._window = None

    def _step(self, now_s, query, node, dx_px, dy_px, velocity_m_s, shifts, view=None) -> LateralEstimate:
        if node is None:
            self.reset()
            return LateralEstimate.none("not localised")
        self._predict(now_s, *velocity_m_s)
        if query is None:
            return self._estimate(None, "no new frame")
        has_shift = dx_px is not None and dy_px is not None and math.isfinite(dx_px) and math.isfinite(dy_px)
        m, why = self.measure(query, node, (dx_px, dy_px) if has_shift else None, view)
        found = [m] if m is not None else []
        if m is not None and abs(m.along_m) > self.cfg.second_node_along_m:
            # between two nodes (up to 2 m apart, and the filter's estimate lags or leads): the neighbour on that
            # side is measured against too and both are fused; one node's depth errors then count half
            other = node + (1 if m.along_m > 0 else -1)
            if 0 <= other < len(self._poses):
                shift = (shifts or {}).get(other)
                if shift is None:
                    r = self.hos.compare(query, [self._features(other)])[0]
                    shift = (r.dx, r.dy)
                m2, _ = self.measure(query, other, shift if shift[0] is not None else None)
                if m2 is not None:
                    found.append(m2)
        if not found:
            return self._estimate(None, why)
        usable = [self._from_path(x) for x in found if x.std_m <= self.cfg.max_measurement_std_m]
        if not usable:
            return self._estimate(m, "not observable (far or flat scene)")
        accepted = False
        for x in usable:
            accepted |= self.filter.update(x)
        self._heading = usable[0].heading_rad
        return self._estimate(usable[0], "measured" if accepted else "rejected (inconsistent with the estimate)")

    def measure(self, query: Features, node: int, shift_px,
                view: Optional[ViewOfNode] = None) -> tuple[Optional[OffsetMeasurement], str]:
        """One measurement against `node` (through its learned `view` when given), or None and why not; the
        filter is not touched (`step` fuses it). `shift_px`: the image shift composed to the taught view, or None."""
        structure = self.structure(node)
        if structure is None:
            return None, "no depth at this node (a sharp turn or one on the spot, too few matches)"
        heading0 = -math.atan(shift_px[0] / self.K[0, 0]) if shift_px is not None else 0.0
        if view is not None:
            own = self.view_structure(node, view)
            if own is not None:
                vdx, vdy = view.shift_px
                m = measure_offset(query, view.features, own.structure, self.K, self.hos, self.cfg, heading0,
                                   (shift_px[0] - vdx, shift_px[1] - vdy) if shift_px is not None else None)
                # the view's own position error is in every frame measured through it: fewer points than a
                # taught node's fit needs can tip the fused offset (view_min_points)
                if m is not None and m.points >= self.cfg.view_min_points:
                    return dataclasses.replace(m, std_m=math.hypot(m.std_m, own.pose_std_m)), ""
        m = measure_offset(query, self._features(node), structure, self.K, self.hos, self.cfg, heading0,
                           shift_px, (view.features, view.shift_px) if view is not None else None)
        return m, "" if m is not None else "too few correspondences"

    def _predict(self, now_s: float, forward_m_s: float, right_m_s: float) -> None:
        if self._last_s is not None:
            # moving forward with the camera turned right of the taught heading drifts right
            v = right_m_s + forward_m_s * math.sin(self._heading)
            self.filter.predict(now_s - self._last_s, v)
        self._last_s = now_s

    def _estimate(self, m: Optional[OffsetMeasurement], status: str) -> LateralEstimate:
        offset, std, drift, drift_std = self.filter.state()
        usable = std is not None and std <= self.cfg.max_std_m
        return LateralEstimate(offset, std, drift, usable, m, status, drift_std)
