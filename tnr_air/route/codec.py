"""Compact binary encodings of what a route node holds (features, vectors, images).

- keypoints: uint16 pairs at 1/8 px with a 1 px offset, covering [-1, 8190.875] px;
- descriptors: int4 (two per byte, each row scaled by its largest |value|), int8 (x 127) or float16; rows are
  re-normalised on decoding, so a per-row scale need not be stored;
- scores and global descriptors: float16;
- images: JPEG of RGB at the working resolution.
Decoders check sizes and values and raise ValueError, which the store turns into a RouteError naming the node.
"""

from __future__ import annotations

import cv2
import numpy as np

KEYPOINT_STEPS_PER_PX = 8
KEYPOINT_OFFSET_PX = 1.0
KEYPOINT_MAX_PX = (65535 / KEYPOINT_STEPS_PER_PX) - KEYPOINT_OFFSET_PX
DESCRIPTOR_ENCODINGS = ("int4", "int8", "float16")
_FLOAT16_MAX = float(np.finfo(np.float16).max)


def encode_keypoints(keypoints: np.ndarray) -> bytes:
    kp = np.asarray(keypoints, np.float64).reshape(-1, 2)
    if kp.size and (kp.min() < -KEYPOINT_OFFSET_PX or kp.max() > KEYPOINT_MAX_PX):
        raise ValueError(f"keypoint coordinates span [{kp.min():.1f}, {kp.max():.1f}] px, outside the stored "
                         f"range [-{KEYPOINT_OFFSET_PX:g}, {KEYPOINT_MAX_PX:g}] px")
    q = np.round((kp + KEYPOINT_OFFSET_PX) * KEYPOINT_STEPS_PER_PX).astype("<u2")
    return q.tobytes()


def decode_keypoints(blob: bytes, count: int) -> np.ndarray:
    if len(blob) != count * 4:
        raise ValueError(f"keypoints take {len(blob)} bytes, expected {count * 4} for {count} keypoints")
    q = np.frombuffer(blob, "<u2").reshape(count, 2)
    return (q.astype(np.float32) / KEYPOINT_STEPS_PER_PX - KEYPOINT_OFFSET_PX).astype(np.float32)


def descriptor_bytes(count: int, dim: int, encoding: str) -> int:
    if encoding == "int4":
        return count * ((dim + 1) // 2)
    if encoding == "int8":
        return count * dim
    if encoding == "float16":
        return count * dim * 2
    raise ValueError(f"unknown descriptor encoding {encoding!r}; known: {', '.join(DESCRIPTOR_ENCODINGS)}")


def encode_descriptors(descriptors: np.ndarray, encoding: str) -> bytes:
    d = np.asarray(descriptors, np.float32)
    if encoding == "float16":
        return d.astype("<f2").tobytes()
    if encoding == "int8":
        return np.clip(np.round(d * 127), -127, 127).astype(np.int8).tobytes()
    if encoding == "int4":
        peak = np.abs(d).max(axis=1, keepdims=True) if d.size else np.ones((d.shape[0], 1), np.float32)
        q = np.clip(np.round(d / np.maximum(peak, 1e-12) * 7), -7, 7).astype(np.int16) + 8  # 1..15
        if d.shape[1] % 2:
            q = np.concatenate([q, np.full((q.shape[0], 1), 8, np.int16)], axis=1)  # pad with a zero
        packed = (q[:, 0::2] << 4) | q[:, 1::2]
        return packed.astype(np.uint8).tobytes()
    raise ValueError(f"unknown descriptor encoding {encoding!r}; known: {', '.join(DESCRIPTOR_ENCODINGS)}")


def decode_descriptors(blob: bytes, count: int, dim: int, encoding: str) -> np.ndarray:
    expected = descriptor_bytes(count, dim, encoding)
    if len(blob) != expected:
        raise ValueError(f"descriptors take {len(blob)} bytes, expected {expected} for {count} x {dim} {encoding}")
    if encoding == "float16":
        d = np.frombuffer(blob, "<f2").reshape(count, dim).astype(np.float32)
    elif encoding == "int8":
        d = np.frombuffer(blob, np.int8).reshape(count, dim).astype(np.float32)
    else:
        packed = np.frombuffer(blob, np.uint8).reshape(count, (dim + 1) // 2)
        q = np.empty((count, packed.shape[1] * 2), np.int16)
        q[:, 0::2] = packed >> 4
        q[:, 1::2] = packed & 0x0F
        if count and (q[:, :dim].min() < 1 or q[:, :dim].max() > 15):
            raise ValueError("int4 descriptors hold codes outside 1..15")
        d = (q[:, :dim] - 8).astype(np.float32)
    if not np.isfinite(d).all():
        raise ValueError("descriptors hold non-finite values")
    norms = np.linalg.norm(d, axis=1, keepdims=True)
    if count and norms.min() <= 0:
        raise ValueError("a descriptor is all zeros")
    return (d / np.maximum(norms, 1e-12)).astype(np.float32)


def encode_float16(values: np.ndarray) -> bytes:
    v = np.asarray(values, np.float32).reshape(-1)
    return np.clip(v, -_FLOAT16_MAX, _FLOAT16_MAX).astype("<f2").tobytes()


def decode_float16(blob: bytes, count: int, what: str) -> np.ndarray:
    if len(blob) != count * 2:
        raise ValueError(f"{what} take {len(blob)} bytes, expected {count * 2} for {count} values")
    v = np.frombuffer(blob, "<f2").astype(np.float32)
    if not np.isfinite(v).all():
        raise ValueError(f"{what} hold non-finite values")
    return v


def encode_scaled_int8(vector: np.ndarray) -> bytes:
    """A vector as its largest magnitude (float32) and int8 codes of value / that * 127: a 4,096-value VLAD
    vector in 4 KiB. Decoded vectors are unit-normalised again (their direction is what stage 1 compares)."""
    v = np.asarray(vector, np.float32).reshape(-1)
    peak = float(np.abs(v).max()) if v.size else 0.0
    q = np.round(v / peak * 127).astype(np.int8) if peak > 0 else np.zeros(v.size, np.int8)
    return np.float32(peak).astype("<f4").tobytes() + q.tobytes()


def decode_scaled_int8(blob: bytes, count: int, what: str) -> np.ndarray:
    if len(blob) != 4 + count:
        raise ValueError(f"{what} take {len(blob)} bytes, expected {4 + count} for {count} values")
    peak = float(np.frombuffer(blob[:4], "<f4")[0])
    if not (np.isfinite(peak) and peak >= 0):
        raise ValueError(f"{what} hold a non-finite scale")
    v = np.frombuffer(blob[4:], np.int8).astype(np.float32)
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else v


def encode_jpeg(rgb: np.ndarray, quality: int) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def decode_jpeg(blob: bytes, width: int, height: int) -> np.ndarray:
    bgr = cv2.imdecode(np.frombuffer(blob, np.uint8), cv2.IMREAD_COLOR) if blob else None
    if bgr is None:
        raise ValueError("the image is not a decodable JPEG")
    if bgr.shape[:2] != (height, width):
        raise ValueError(f"the image is {bgr.shape[1]}x{bgr.shape[0]}, expected {width}x{height}")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
