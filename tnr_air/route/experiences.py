"""Learned experiences: what later repeats saw at a route's nodes, kept beside the taught view (schema 3).

A node's views are its taught view (experience 0: the node's own features, shift 0 by definition) and its learned
experiences (ids >= 1, never reused in a route). An experience stores its shift to the taught view (dx_px, dy_px:
a feature at x in the taught image is near x + dx in the experience's image) and its lateral offset from it, so
that a query matched against it composes its shift to the taught view as dx_qt = dx_et + dx_qe.

Crash safety, as teaching's: the route is in WAL mode with synchronous=FULL while it is written, and each
experience is one row in one transaction, so after a kill every experience is whole or absent. A repeat writes its
experiences as pending (`add(..., pending=True)`): readers skip them, `finish_flight(flight, keep)` commits them
(keep) or deletes them, and the next `ExperienceWriter.open` deletes the pending rows a killed flight left.

The bound: at most `max_per_node` learned experiences per node. When a node has more, the least useful older ones
go (fewest matches, then the oldest); the one just added stays (it was added because no view matched it), and the
taught view is never touched. Match counts are kept in memory and written every NOTE_FLUSH_S and at close, so the
loop does not wait on the disk for them.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import logging
import math
import os
import sqlite3
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence

import cv2
import numpy as np

from tnr_air.config import ConfigError, RouteStorageConfig, from_dict
from tnr_air.features.base import Features
from tnr_air.route import codec
from tnr_air.route.errors import RouteError
from tnr_air.route.metadata import utc_now
from tnr_air.route.store import RouteMap, _crc, encode_features, encode_global, upgrade_schema

log = logging.getLogger(__name__)

MAX_EXPERIENCE_BYTES = 65536  # one experience row: features, global descriptor, thumbnail and SQLite's overhead
ROW_OVERHEAD_BYTES = 300  # SQLite record and b-tree overhead of one experience row, for that budget
THUMB_WIDTH = 160  # px; the thumbnail is for people (`route experiences`, the console), not for matching
THUMB_QUALITY = 70
NOTE_FLUSH_S = 5.0


@dataclass(frozen=True)
class Experience:
    """One learned view of a node (metadata; the features are read with RouteMap.experience_features)."""

    id: int
    node: int
    added_utc: str
    flight: str  # the flight that added it (its flight log's name)
    dx_px: float  # shift to the taught view, px of the feature keypoints
    dy_px: float
    lateral_m: Optional[float]  # lateral offset (right positive) from the taught path when it was seen
    similarity: float  # how well the best existing view matched it when it was added (score, / impostor level)
    brightness: float  # mean grey level of the frame, 0..255
    conditions: dict = field(default_factory=dict)  # JSON: what is known of the light, the season, the time
    matched: int = 0  # how often a repeat matched it since
    last_matched_utc: Optional[str] = None


def experience_rows(rows: list, path: Path) -> list[Experience]:
    out = []
    for r in rows:
        try:
            conditions = json.loads(r[9])
        except ValueError:
            raise RouteError(f"{path}: damaged: experience {r[0]} conditions are not JSON") from None
        out.append(Experience(int(r[0]), int(r[1]), r[2], r[3], float(r[4]), float(r[5]),
                              None if r[6] is None else float(r[6]), float(r[7]), float(r[8]), conditions,
                              int(r[10]), r[11]))
    return out


def utc_days_ago(days: float) -> str:
    """The UTC time `days` ago, in the format experiences store (ISO 8601 strings compare in time order)."""
    t = datetime.datetime.now(datetime.timezone.utc) - datetime.timedelta(days=days)
    return t.isoformat(timespec="seconds")


def make_thumbnail(image_bgr: np.ndarray) -> bytes:
    img = np.asarray(image_bgr)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise RouteError(f"an experience's thumbnail must be an (H, W, 3) uint8 image, got {img.shape}")
    h, w = img.shape[:2]
    if w > THUMB_WIDTH:
        img = cv2.resize(img, (THUMB_WIDTH, max(1, round(h * THUMB_WIDTH / w))), interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, THUMB_QUALITY])
    if not ok:
        raise RouteError("JPEG encoding of an experience's thumbnail failed")
    return buf.tobytes()


class ExperienceWriter:
    """Adds, counts and drops a route's learned experiences: a read-write connection of its own, used beside the
    read-only RouteMap a repeat flies by. `ExperienceWriter.open(path)`, as a context manager."""

    def __init__(self, path: Path, conn: sqlite3.Connection, nodes: int, descriptor_dim: int, global_dim: int,
                 storage: RouteStorageConfig, max_per_node: int):
        self.path = path
        self.max_per_node = max_per_node
        self._conn: Optional[sqlite3.Connection] = conn
        self._nodes = nodes
        self._descriptor_dim = descriptor_dim
        self._global_dim = global_dim
        self._storage = storage
        self._matches: dict[int, list] = {}  # id -> [count, last UTC] not yet written
        self._next_id = 1
        self._flushed = time.monotonic()

    @classmethod
    def open(cls, path: str | os.PathLike, max_per_node: int = 3) -> "ExperienceWriter":
        """Open a route to learn into. A schema-1 or -2 route gains the experiences table (in one transaction);
        pending experiences a killed flight left are deleted."""
        path = Path(path)
        if max_per_node < 0:
            raise ValueError(f"max_per_node must be >= 0, got {max_per_node}")
        with RouteMap.open(path) as route:
            nodes, metadata, info = len(route), route.metadata, route.info
            global_dim = route.global_descriptor(0).size if nodes else 0
        try:
            storage = from_dict(RouteStorageConfig, info.get("storage", {}), "storage")
        except ConfigError as exc:
            raise RouteError(f"{path}: damaged: stored storage settings: {exc}") from None
        conn = None
        try:
            # check_same_thread off: a repeat writes from one worker thread (tnr_air/route/learning.py), one call
            # at a time
            conn = sqlite3.connect(str(path), isolation_level=None, timeout=10, check_same_thread=False)
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute("PRAGMA synchronous=FULL")
            conn.execute("BEGIN IMMEDIATE")
            before = upgrade_schema(conn)
            dropped = conn.execute("DELETE FROM experiences WHERE pending=1").rowcount
            seq = conn.execute("SELECT seq FROM sqlite_sequence WHERE name='experiences'").fetchone()
            top = conn.execute("SELECT MAX(id) FROM experiences").fetchone()[0]
            conn.execute("COMMIT")
        except sqlite3.Error as exc:
            if conn is not None:
                if conn.in_transaction:
                    conn.execute("ROLLBACK")
                conn.close()
            raise RouteError(f"{path}: cannot open the route to learn into: {exc}") from exc
        if before < 3:
            log.info("%s: route schema %d upgraded to 3 (experiences)", path, before)
        if dropped:
            log.info("%s: deleted %d pending experience(s) of a flight that did not finish", path, dropped)
        writer = cls(path, conn, nodes, metadata.descriptor_dim, global_dim, storage, max_per_node)
        writer._next_id = max(seq[0] if seq else 0, top or 0) + 1
        return writer

    def __enter__(self) -> "ExperienceWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()

    def add(self, node: int, features: Features, global_vector: np.ndarray, thumbnail_bgr: np.ndarray,
            dx_px: float, dy_px: float, lateral_m: Optional[float], similarity: float, brightness: float,
            conditions: dict, flight: str, pending: bool = False, exp_id: Optional[int] = None) -> int:
        """Store one experience of `node` in one transaction and return its id. `pending`: it belongs to a
        flight whose outcome is not known yet (see finish_flight); otherwise the bound applies at once.
        `exp_id`: an id from reserve_id(), so that a caller writing in another thread knows it beforehand."""
        self._require_open()
        exp_id = self.reserve_id() if exp_id is None else int(exp_id)
        where = f"{self.path}: experience of node {node}"
        if not 0 <= int(node) < self._nodes:
            raise RouteError(f"{where}: no such node (route has {self._nodes})")
        for name, v in (("dx_px", dx_px), ("dy_px", dy_px), ("similarity", similarity), ("brightness", brightness),
                        ("lateral_m", 0.0 if lateral_m is None else lateral_m)):
            if not math.isfinite(float(v)):
                raise RouteError(f"{where}: {name} is {v!r}, not a finite number")
        thumb = make_thumbnail(thumbnail_bgr)
        g = encode_global(np.asarray(global_vector, np.float32).reshape(-1), self._global_dim, where)
        feats = self._fit_budget(features, len(thumb) + len(g[1]), where)
        n, dim, enc, w, h, sx, sy, kp_b, d_b, s_b, _ = feats
        row = (exp_id, int(node), utc_now(), str(flight), float(dx_px), float(dy_px),
               None if lateral_m is None else float(lateral_m), float(similarity), float(brightness),
               json.dumps(conditions), int(bool(pending)), n, dim, enc, w, h, sx, sy, kp_b, d_b, s_b, g[0], g[1],
               thumb, _crc(kp_b, d_b, s_b, g[1], thumb))

        def write():
            cur = self._conn.execute(
                "INSERT INTO experiences (id, node, added_utc, flight, dx_px, dy_px, lateral_m, similarity, "
                "brightness, conditions, pending, count, dim, encoding, image_width, image_height, scale_x, scale_y, "
                "keypoints, descriptors, scores, global_dim, global, thumb_jpeg, crc32) "
                "VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)", row)
            if not pending:
                self._apply_bound(int(node), keep=cur.lastrowid)
            return cur.lastrowid

        return int(self._transaction(write))

    def reserve_id(self) -> int:
        """The id the next experience gets (ids are never reused: one writer learns into a route at a time)."""
        exp_id, self._next_id = self._next_id, self._next_id + 1
        return exp_id

    def finish_flight(self, flight: str, keep: bool, drop: Sequence[int] = ()) -> int:
        """A flight's outcome is known: commit its pending experiences (`keep`, then the bound applies), less the
        ids in `drop`, or delete them. One transaction. Returns how many were kept (0 when deleted)."""
        self._require_open()

        def write():
            self._conn.executemany("DELETE FROM experiences WHERE id=? AND pending=1", [(int(i),) for i in drop])
            rows = self._conn.execute("SELECT id, node FROM experiences WHERE pending=1 AND flight=? ORDER BY id",
                                      (flight,)).fetchall()
            if not keep:
                self._conn.execute("DELETE FROM experiences WHERE pending=1 AND flight=?", (flight,))
                return 0
            self._conn.execute("UPDATE experiences SET pending=0 WHERE pending=1 AND flight=?", (flight,))
            for exp_id, node in rows:
                self._apply_bound(node, keep=exp_id)
            return len(rows)

        return int(self._transaction(write))

    def note_match(self, exp_id: int, when_utc: Optional[str] = None) -> None:
        """A repeat matched experience `exp_id` (0, the taught view, is not counted). Written in batches."""
        if exp_id <= 0:
            return
        entry = self._matches.setdefault(int(exp_id), [0, None])
        entry[0] += 1
        entry[1] = when_utc or utc_now()
        if time.monotonic() - self._flushed >= NOTE_FLUSH_S:
            self.flush()

    def flush(self) -> None:
        """Write the match counts held in memory."""
        self._flushed = time.monotonic()
        if not self._matches or self._conn is None:
            return
        updates = [(count, when, exp_id) for exp_id, (count, when) in self._matches.items()]
        self._transaction(lambda: self._conn.executemany(
            "UPDATE experiences SET matched = matched + ?, last_matched_utc = ? WHERE id = ?", updates))
        self._matches.clear()

    def forget(self, *, older_than_days: Optional[float] = None, all_learned: bool = False) -> int:
        """Delete learned experiences added more than `older_than_days` ago, or all of them; the taught views
        stay. Returns how many were deleted."""
        self._require_open()
        if all_learned:
            return int(self._transaction(lambda: self._conn.execute("DELETE FROM experiences").rowcount))
        if older_than_days is None or not (older_than_days >= 0 and math.isfinite(older_than_days)):
            raise ValueError(f"older_than_days must be a number >= 0, got {older_than_days!r}")
        cutoff = utc_days_ago(older_than_days)
        return int(self._transaction(lambda: self._conn.execute(
            "DELETE FROM experiences WHERE added_utc < ?", (cutoff,)).rowcount))

    def close(self) -> None:
        """Write the match counts and fold the WAL back into the one file (left in WAL mode, sound, when another
        connection still reads the route)."""
        if self._conn is None:
            return
        try:
            self.flush()
        finally:
            conn, self._conn = self._conn, None
            try:
                conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
                conn.execute("PRAGMA journal_mode=DELETE")
            except sqlite3.OperationalError as exc:
                log.debug("%s: left in WAL mode (%s)", self.path, exc)
            finally:
                conn.close()

    # -- internals ---------------------------------------------------------------------------------------------
    def _require_open(self) -> None:
        if self._conn is None:
            raise RouteError(f"{self.path}: the experience writer is closed")

    def _transaction(self, body):
        conn = self._conn
        try:
            conn.execute("BEGIN IMMEDIATE")
            result = body()
            conn.execute("COMMIT")
            return result
        except BaseException as exc:
            if conn.in_transaction:
                try:
                    conn.execute("ROLLBACK")
                except sqlite3.Error:
                    log.exception("%s: rollback failed", self.path)
            if isinstance(exc, sqlite3.Error):
                raise RouteError(f"{self.path}: writing experiences failed: {exc}") from exc
            raise

    def _apply_bound(self, node: int, keep: int) -> None:
        """Drop the least useful learned experiences of `node` beyond the bound (never `keep`)."""
        victims = self._conn.execute(  # least useful first
            "SELECT id FROM experiences WHERE node=? AND pending=0 AND id<>? ORDER BY matched, added_utc, id",
            (node, keep)).fetchall()
        if self.max_per_node == 0:  # a bound of 0 keeps nothing learned
            victims.append((keep,))
        excess = len(victims) + 1 - max(1, self.max_per_node)
        if excess > 0:
            self._conn.executemany("DELETE FROM experiences WHERE id=?", victims[:excess])

    def _fit_budget(self, features: Features, other_bytes: int, where: str) -> tuple:
        """The features encoded as the route stores a node's, their weakest keypoints dropped until the whole
        experience fits MAX_EXPERIENCE_BYTES."""
        per_kp = 4 + 2 + codec.descriptor_bytes(1, self._descriptor_dim, self._storage.descriptor_encoding)
        room = (MAX_EXPERIENCE_BYTES - other_bytes - ROW_OVERHEAD_BYTES) // per_kp
        limit = self._storage.max_keypoints
        storage = self._storage
        if len(features) > room and (limit is None or limit > room):
            storage = dataclasses.replace(storage, max_keypoints=max(1, int(room)))
        return encode_features(features, self._descriptor_dim, storage, where)
