"""The route store: one SQLite file per route, written node by node while teaching, read lazily for repeat.

Crash safety: the file is in WAL mode with synchronous=FULL, and each node (with the commands recorded since
the previous one) is one transaction, so a killed process or a power cut loses at most the node being
written and the file opens cleanly afterwards. `close()` checkpoints the WAL and switches the file back to a
rollback journal, so a finished route is a single self-contained file. Every blob carries a CRC-32, so damage
inside a node is reported as such rather than decoded into wrong data. The schema is in docs/route.md.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import sqlite3
import struct
import zlib
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Optional

import cv2
import numpy as np

from tnr_air.config import ConfigError, RouteStorageConfig, from_dict
from tnr_air.features.base import Features
from tnr_air.route import codec
from tnr_air.route.errors import RouteError
from tnr_air.route.metadata import SCHEMA_VERSION, RouteMetadata, utc_now
from tnr_air.values import Pose, VelocityCommand

log = logging.getLogger(__name__)

APPLICATION_ID = 0x544E5241  # "TNRA" in the SQLite header: marks the file as a tnr-air route
SQLITE_MAGIC = b"SQLite format 3\x00"
COMMAND_BATCH = 256  # commands buffered before they are written without waiting for the next node
ROW_OVERHEAD_BYTES = 200  # SQLite record and b-tree overhead of one node's four rows, for the size budget

# schema 2, the route index: what is made from the whole route once it is taught (end of teaching, `tnr-air route
# upgrade`, or a repeat that opens a route without it): each node's impostor level (its mean HoS similarity to
# unrelated images of the route), the VLAD vocabulary and each node's VLAD vector. The meta keys `impostor` and
# `vlad` hold the settings they were made with.
INDEX_TABLES = {
    "node_impostor": "CREATE TABLE node_impostor (idx INTEGER PRIMARY KEY, level REAL NOT NULL)",
    "node_vlad": "CREATE TABLE node_vlad (idx INTEGER PRIMARY KEY, dim INTEGER NOT NULL, vector BLOB NOT NULL, "
                 "crc32 INTEGER NOT NULL)",
    "vocabulary": "CREATE TABLE vocabulary (id INTEGER PRIMARY KEY CHECK (id = 0), words INTEGER NOT NULL, "
                  "dim INTEGER NOT NULL, centroids BLOB NOT NULL, crc32 INTEGER NOT NULL)",
}
# schema 3, experiences: what later repeats saw at a node, each one row (whole or absent after a crash); the
# feature columns are as node_features. Rows with pending = 1 belong to a flight whose outcome is not known yet
# (tnr_air/route/experiences.py): readers skip them, and the next writer deletes those a crash left.
EXPERIENCES_TABLE = (
    "CREATE TABLE experiences (id INTEGER PRIMARY KEY AUTOINCREMENT, node INTEGER NOT NULL, added_utc TEXT NOT NULL, "
    "flight TEXT NOT NULL, dx_px REAL NOT NULL, dy_px REAL NOT NULL, lateral_m REAL, similarity REAL NOT NULL, "
    "brightness REAL NOT NULL, conditions TEXT NOT NULL, matched INTEGER NOT NULL DEFAULT 0, "
    "last_matched_utc TEXT, pending INTEGER NOT NULL DEFAULT 0, "
    "count INTEGER NOT NULL, dim INTEGER NOT NULL, encoding TEXT NOT NULL, image_width INTEGER NOT NULL, "
    "image_height INTEGER NOT NULL, scale_x REAL NOT NULL, scale_y REAL NOT NULL, keypoints BLOB NOT NULL, "
    "descriptors BLOB NOT NULL, scores BLOB NOT NULL, global_dim INTEGER NOT NULL, global BLOB NOT NULL, "
    "thumb_jpeg BLOB NOT NULL, crc32 INTEGER NOT NULL)")
EXPERIENCES_INDEX = "CREATE INDEX experiences_node ON experiences (node)"
EXPERIENCE_FIELDS = ("id, node, added_utc, flight, dx_px, dy_px, lateral_m, similarity, brightness, conditions, "
                     "matched, last_matched_utc")  # what `Experience` holds, in its order
SCHEMA = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE nodes (
    idx INTEGER PRIMARY KEY, distance_m REAL NOT NULL, time_s REAL NOT NULL,
    x_m REAL NOT NULL, y_m REAL NOT NULL, z_m REAL NOT NULL, yaw_rad REAL NOT NULL,
    cmd_forward_m_s REAL NOT NULL, cmd_right_m_s REAL NOT NULL, cmd_down_m_s REAL NOT NULL,
    cmd_yaw_rate_rad_s REAL NOT NULL,
    shift_dx_px REAL, shift_dy_px REAL, shift_similarity REAL);
CREATE TABLE node_features (
    idx INTEGER PRIMARY KEY, count INTEGER NOT NULL, dim INTEGER NOT NULL, encoding TEXT NOT NULL,
    image_width INTEGER NOT NULL, image_height INTEGER NOT NULL, scale_x REAL NOT NULL, scale_y REAL NOT NULL,
    keypoints BLOB NOT NULL, descriptors BLOB NOT NULL, scores BLOB NOT NULL, crc32 INTEGER NOT NULL);
CREATE TABLE node_global (idx INTEGER PRIMARY KEY, dim INTEGER NOT NULL, vector BLOB NOT NULL,
    crc32 INTEGER NOT NULL);
CREATE TABLE node_images (idx INTEGER PRIMARY KEY, width INTEGER NOT NULL, height INTEGER NOT NULL,
    quality INTEGER NOT NULL, jpeg BLOB NOT NULL, crc32 INTEGER NOT NULL);
CREATE TABLE commands (id INTEGER PRIMARY KEY, time_s REAL NOT NULL, distance_m REAL NOT NULL,
    forward_m_s REAL NOT NULL, right_m_s REAL NOT NULL, down_m_s REAL NOT NULL, yaw_rate_rad_s REAL NOT NULL);
""" + "".join(f"{statement};\n" for statement in (*INDEX_TABLES.values(), EXPERIENCES_TABLE, EXPERIENCES_INDEX))
TABLES = ("meta", "nodes", "node_features", "node_global", "node_images", "commands")  # every schema version


@dataclass(frozen=True)
class NodeShift:
    """Image shift of the next node against this one (px of the feature keypoints) and its HoS similarity."""

    dx_px: float
    dy_px: float
    similarity: float


@dataclass(frozen=True)
class RouteNode:
    index: int
    distance_m: float
    time_s: float
    pose: Pose
    command: VelocityCommand
    shift_to_next: Optional[NodeShift] = None


@dataclass(frozen=True)
class CommandLog:
    """Every command sent while teaching: time_s (M,), distance_m (M,), velocity (M, 4) as forward, right,
    down (m/s, body FRD) and yaw rate (rad/s)."""

    time_s: np.ndarray
    distance_m: np.ndarray
    velocity: np.ndarray

    def __len__(self) -> int:
        return int(self.time_s.shape[0])


def _crc(*blobs: bytes) -> int:
    crc = 0
    for b in blobs:
        crc = zlib.crc32(b, crc)
    return crc


def _finite(where: str, **values: float) -> None:
    for name, v in values.items():
        if not math.isfinite(v):
            raise RouteError(f"{where}: {name} is {v!r}, not a finite number")


# --- writing ---------------------------------------------------------------------------------------------------

class RouteWriter:
    """Writes a route while teaching. Use `RouteWriter.create(path, metadata)` as a context manager."""

    def __init__(self, path: Path, conn: sqlite3.Connection, metadata: RouteMetadata,
                 storage: RouteStorageConfig):
        self.path = path
        self.metadata = metadata
        self.storage = storage
        self._conn: Optional[sqlite3.Connection] = conn
        self._count = 0
        self._last_distance_m = -math.inf
        self._global_dim: Optional[int] = None
        self._pending: list[tuple] = []

    @classmethod
    def create(cls, path: str | os.PathLike, metadata: RouteMetadata,
               storage: Optional[RouteStorageConfig] = None) -> "RouteWriter":
        """Create a new route file. An existing file is never overwritten: recorded routes are kept."""
        path = Path(path)
        storage = storage or RouteStorageConfig()
        if not path.parent.is_dir():
            raise RouteError(f"{path}: directory {path.parent} does not exist")
        try:
            # exclusive creation: of two writers racing for one name, one gets an error, neither overwrites
            with open(path, "xb"):
                pass
        except FileExistsError:
            raise RouteError(f"{path}: already exists; a route is never overwritten (choose another name)") from None
        except OSError as exc:
            raise RouteError(f"{path}: cannot create the route file: {exc}") from exc
        conn = None
        try:
            conn = sqlite3.connect(str(path), isolation_level=None)
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute("PRAGMA synchronous=FULL")
            conn.execute("BEGIN IMMEDIATE")
            conn.execute(f"PRAGMA application_id={APPLICATION_ID}")
            conn.execute(f"PRAGMA user_version={SCHEMA_VERSION}")
            # statement by statement: executescript would commit the open transaction
            for statement in SCHEMA.split(";"):
                if statement.strip():
                    conn.execute(statement)
            rows = metadata.to_rows()
            rows.update(format="tnr-air route", storage=_storage_dict(storage), complete=False)
            conn.executemany("INSERT INTO meta (key, value) VALUES (?, ?)",
                             [(k, json.dumps(v)) for k, v in rows.items()])
            conn.execute("COMMIT")
        except sqlite3.Error as exc:
            if conn is not None:
                conn.close()
            for leftover in (path, Path(f"{path}-wal"), Path(f"{path}-shm")):  # holds no node yet
                leftover.unlink(missing_ok=True)
            raise RouteError(f"{path}: cannot create the route file: {exc}") from exc
        log.info("route %s: created (%s, %dx%d)", path, metadata.extractor, metadata.working_width,
                 metadata.working_height)
        return cls(path, conn, metadata, storage)

    @classmethod
    def resume(cls, path: str | os.PathLike) -> "RouteWriter":
        """Reopen a route to add nodes after its last one: teaching interrupted by a crash or a battery swap.
        The route keeps its metadata and storage settings; distances go on from `last_distance_m`."""
        path = Path(path)
        with RouteMap.open(path) as route:
            metadata, info, count = route.metadata, route.info, len(route)
            last_distance = route.node(-1).distance_m if count else -math.inf
            global_dim = route.global_descriptor(-1).size if count else None
        try:
            storage = from_dict(RouteStorageConfig, info.get("storage", {}), "storage")
        except ConfigError as exc:
            raise RouteError(f"{path}: damaged: stored storage settings: {exc}") from None
        try:
            conn = sqlite3.connect(str(path), isolation_level=None)
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute("PRAGMA synchronous=FULL")
            conn.execute("BEGIN IMMEDIATE")
            conn.execute("INSERT OR REPLACE INTO meta (key, value) VALUES ('complete', 'false')")
            # new nodes change every node's sample of unrelated images: the levels are made again at the end
            if route_version(conn) >= 2:
                for table in INDEX_TABLES:
                    conn.execute(f"DELETE FROM {table}")
                conn.execute("DELETE FROM meta WHERE key IN ('impostor', 'vlad')")
            conn.execute("COMMIT")
        except sqlite3.Error as exc:
            raise RouteError(f"{path}: cannot reopen the route for writing: {exc}") from exc
        writer = cls(path, conn, metadata, storage)
        writer._count, writer._last_distance_m, writer._global_dim = count, last_distance, global_dim
        log.info("route %s: resumed after node %d at %.2f m", path, count - 1, last_distance)
        return writer

    @property
    def last_distance_m(self) -> float:
        """Distance of the last node written (-inf before the first): a resumed teach continues from it."""
        return self._last_distance_m

    def __len__(self) -> int:
        return self._count

    def __enter__(self) -> "RouteWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        # leaving on an exception keeps every node written, marked as an interrupted teach
        self.close(complete=exc_type is None)

    def add_command(self, time_s: float, distance_m: float, command: VelocityCommand) -> None:
        """Record one command sent to the vehicle; written with the next node, or in batches."""
        self._require_open()
        _finite(f"{self.path}: command", time_s=time_s, distance_m=distance_m)
        row = (float(time_s), float(distance_m), *map(float, command.as_array()))
        _finite(f"{self.path}: command", **dict(zip(("forward_m_s", "right_m_s", "down_m_s", "yaw_rate_rad_s"),
                                                     row[2:])))
        self._pending.append(row)
        if len(self._pending) >= COMMAND_BATCH:
            self._transaction(lambda: None)

    def add_node(self, *, distance_m: float, time_s: float, pose: Pose, command: VelocityCommand,
                 image: np.ndarray, features: Features, global_descriptor: np.ndarray,
                 shift_from_previous: Optional[NodeShift] = None) -> int:
        """Store the next node and commit it (with the commands recorded since the last node) in one
        transaction. `image` is RGB uint8 (resized to the working resolution here); `shift_from_previous`
        is this node's shift against the previous one, stored as the previous node's shift to the next.
        Returns the node's index."""
        self._require_open()
        where = f"{self.path}: node {self._count}"
        _finite(where, distance_m=distance_m, time_s=time_s, x_m=pose.x_m, y_m=pose.y_m, z_m=pose.z_m,
                yaw_rad=pose.yaw_rad)
        if distance_m < self._last_distance_m:
            raise RouteError(f"{where}: distance {distance_m:.3f} m is before the previous node's "
                             f"{self._last_distance_m:.3f} m; distances along a route never decrease")
        cmd = command.as_array()
        if not np.isfinite(cmd).all():
            raise RouteError(f"{where}: command {command} has a non-finite value")
        if shift_from_previous is not None:
            if self._count == 0:
                raise RouteError(f"{where}: the first node has no previous node to shift from")
            _finite(where, dx_px=shift_from_previous.dx_px, dy_px=shift_from_previous.dy_px,
                    similarity=shift_from_previous.similarity)
        feature_row = self._encode_features(features, where)
        global_row = self._encode_global(global_descriptor, where)
        image_row = self._encode_image(image, where, len(feature_row[7]) + len(feature_row[8])
                                       + len(feature_row[9]) + len(global_row[1]))
        index = self._count

        def write() -> None:
            conn = self._conn
            conn.execute("INSERT INTO nodes VALUES (?,?,?,?,?,?,?,?,?,?,?,NULL,NULL,NULL)",
                         (index, float(distance_m), float(time_s), *map(float, pose.as_tuple()),
                          *map(float, cmd)))
            conn.execute("INSERT INTO node_features VALUES (?,?,?,?,?,?,?,?,?,?,?,?)", (index, *feature_row))
            conn.execute("INSERT INTO node_global VALUES (?,?,?,?)", (index, *global_row))
            conn.execute("INSERT INTO node_images VALUES (?,?,?,?,?,?)", (index, *image_row))
            if shift_from_previous is not None:
                s = shift_from_previous
                conn.execute("UPDATE nodes SET shift_dx_px=?, shift_dy_px=?, shift_similarity=? WHERE idx=?",
                             (float(s.dx_px), float(s.dy_px), float(s.similarity), index - 1))

        self._transaction(write)
        self._count += 1
        self._last_distance_m = float(distance_m)
        return index

    def set_shift(self, index: int, shift: NodeShift) -> None:
        """Store node `index`'s shift to the next node afterwards (committed at once)."""
        self._require_open()
        if not 0 <= index < self._count:
            raise RouteError(f"{self.path}: no node {index} to set a shift on (route has {self._count})")
        _finite(f"{self.path}: node {index}", dx_px=shift.dx_px, dy_px=shift.dy_px, similarity=shift.similarity)
        self._transaction(lambda: self._conn.execute(
            "UPDATE nodes SET shift_dx_px=?, shift_dy_px=?, shift_similarity=? WHERE idx=?",
            (float(shift.dx_px), float(shift.dy_px), float(shift.similarity), index)))

    def close(self, complete: bool = True) -> None:
        """Write the remaining commands, record whether teaching ended normally (`complete`) and fold the WAL
        into the one file."""
        if self._conn is None:
            return
        conn = self._conn
        try:
            self._transaction(lambda: conn.executemany(
                "INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)",
                [(k, json.dumps(v)) for k, v in (("complete", bool(complete)), ("closed_utc", utc_now()),
                                                 ("node_count", self._count))]))
        except RouteError as exc:
            self._conn = None
            conn.close()
            raise RouteError(f"{exc}; closing failed, the nodes written so far are kept in the file and its "
                             "-wal file: keep both") from exc
        self._conn = None
        try:
            conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
            conn.execute("PRAGMA journal_mode=DELETE")
        except sqlite3.OperationalError as exc:
            # another process is reading the route: it stays in WAL mode, complete and sound
            log.warning("%s: left in WAL mode (%s); keep the -wal file with it until it is opened again",
                        self.path, exc)
        finally:
            conn.close()
        log.info("route %s: closed with %d nodes%s", self.path, self._count, "" if complete else " (interrupted)")

    # -- internals ---------------------------------------------------------------------------------------------
    def _require_open(self) -> None:
        if self._conn is None:
            raise RouteError(f"{self.path}: the route writer is closed")

    def _transaction(self, body) -> None:
        """Run `body` and write the buffered commands in one transaction; the buffer is emptied only once
        the commit has succeeded, so a failed write loses nothing that is still in memory."""
        conn = self._conn
        pending = len(self._pending)
        try:
            conn.execute("BEGIN IMMEDIATE")
            body()
            if pending:
                conn.executemany(
                    "INSERT INTO commands (time_s, distance_m, forward_m_s, right_m_s, down_m_s, yaw_rate_rad_s) "
                    "VALUES (?,?,?,?,?,?)", self._pending[:pending])
            conn.execute("COMMIT")
            del self._pending[:pending]
        except BaseException as exc:
            if conn.in_transaction:
                try:
                    conn.execute("ROLLBACK")
                except sqlite3.Error:  # the original error says more
                    log.exception("%s: rollback failed", self.path)
            if isinstance(exc, sqlite3.Error):
                raise RouteError(f"{self.path}: writing failed: {exc}") from exc
            raise

    def _encode_features(self, f: Features, where: str) -> tuple:
        return encode_features(f, self.metadata.descriptor_dim, self.storage, where)

    def _encode_global(self, vector: np.ndarray, where: str) -> tuple:
        v = np.asarray(vector, np.float32).reshape(-1)
        row = encode_global(v, self._global_dim or v.size, where)
        self._global_dim = v.size
        return row

    def _encode_image(self, image: np.ndarray, where: str, other_bytes: int) -> tuple:
        w, h = self.metadata.working_width, self.metadata.working_height
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            shape = getattr(image, "shape", None)
            raise RouteError(f"{where}: image must be an (H, W, 3) uint8 RGB array, got {shape}")
        if image.shape[:2] != (h, w):
            interp = cv2.INTER_AREA if image.shape[1] > w else cv2.INTER_LINEAR
            image = cv2.resize(image, (w, h), interpolation=interp)
        st = self.storage
        quality = st.jpeg_quality
        blob = codec.encode_jpeg(image, quality)
        if st.max_bytes_per_node is not None:
            # the image is the one part that can shrink: lower its quality until the node fits its budget
            budget = st.max_bytes_per_node - other_bytes - ROW_OVERHEAD_BYTES
            while len(blob) > budget and quality > st.min_jpeg_quality:
                quality = max(st.min_jpeg_quality, quality - 5)
                blob = codec.encode_jpeg(image, quality)
            if len(blob) > budget:
                log.warning("%s: node takes %d bytes, over the %d-byte budget even at JPEG quality %d", where,
                            len(blob) + other_bytes + ROW_OVERHEAD_BYTES, st.max_bytes_per_node, quality)
        return (w, h, quality, blob, _crc(blob))


def encode_features(f: Features, descriptor_dim: int, storage: RouteStorageConfig, where: str) -> tuple:
    """A node_features row (without its key) in the route's storage settings: count, dim, encoding, image size,
    scale, the three blobs and their CRC. The strongest `storage.max_keypoints` are kept."""
    kp, desc, scores = f.keypoints, f.descriptors, f.scores
    n = kp.shape[0]
    if kp.shape != (n, 2) or desc.ndim != 2 or desc.shape[0] != n or scores.shape != (n,):
        raise RouteError(f"{where}: features have inconsistent shapes: keypoints {kp.shape}, descriptors "
                         f"{desc.shape}, scores {scores.shape}")
    if desc.shape[1] != descriptor_dim:
        raise RouteError(f"{where}: descriptors are {desc.shape[1]}-D, the route's extractor gives "
                         f"{descriptor_dim}-D")
    if not (np.isfinite(kp).all() and np.isfinite(desc).all() and np.isfinite(scores).all()):
        raise RouteError(f"{where}: features hold non-finite values")
    limit = storage.max_keypoints
    if limit is not None and n > limit:
        keep = np.sort(np.argsort(-scores, kind="stable")[:limit])
        kp, desc, scores, n = kp[keep], desc[keep], scores[keep], limit
    encoding = storage.descriptor_encoding
    try:
        kp_blob = codec.encode_keypoints(kp)
    except ValueError as exc:
        raise RouteError(f"{where}: {exc}") from None
    d_blob = codec.encode_descriptors(desc, encoding)
    s_blob = codec.encode_float16(scores)
    return (n, desc.shape[1], encoding, int(f.image_size[0]), int(f.image_size[1]), float(f.scale[0]),
            float(f.scale[1]), kp_blob, d_blob, s_blob, _crc(kp_blob, d_blob, s_blob))


def encode_global(v: np.ndarray, dim: int, where: str) -> tuple:
    """A node_global row (without its key): dim, the float16 blob, its CRC."""
    if v.size == 0 or not np.isfinite(v).all():
        raise RouteError(f"{where}: the global descriptor is empty or not finite")
    if v.size != dim:
        raise RouteError(f"{where}: global descriptor has {v.size} values, earlier nodes {dim}")
    blob = codec.encode_float16(v)
    return (v.size, blob, _crc(blob))


def _storage_dict(storage: RouteStorageConfig) -> dict:
    return dataclasses.asdict(storage)


def route_version(conn: sqlite3.Connection) -> int:
    return int(conn.execute("PRAGMA user_version").fetchone()[0])


def upgrade_schema(conn: sqlite3.Connection) -> int:
    """Inside the caller's write transaction: add the tables an older route lacks (schema 1: the route index;
    schema 2: experiences) and mark it as the current schema. Nothing recorded changes. Returns the version
    before."""
    before = route_version(conn)
    if before >= SCHEMA_VERSION:
        return before
    have = {r[0] for r in conn.execute("SELECT name FROM sqlite_master")}
    wanted = ({**INDEX_TABLES} if before < 2 else {}) | {"experiences": EXPERIENCES_TABLE,
                                                         "experiences_node": EXPERIENCES_INDEX}
    for name, statement in wanted.items():
        if name not in have:
            conn.execute(statement)
    conn.execute(f"PRAGMA user_version={SCHEMA_VERSION}")
    conn.execute("INSERT OR REPLACE INTO meta (key, value) VALUES ('schema_version', ?)", (json.dumps(SCHEMA_VERSION),))
    return before


def write_route_index(path: str | os.PathLike, *, impostor: Optional[tuple[np.ndarray, dict]] = None,
                      vlad: Optional[tuple[np.ndarray, np.ndarray, dict]] = None) -> int:
    """Store the route index, in one transaction (a crash leaves the route as it was): `impostor` = (every node's
    level, settings), `vlad` = (vocabulary (W, D), every node's vector (N, W * D), settings); a part left None is
    kept as it is (both None: only the schema upgrade). An older route becomes the current schema in the same
    transaction (nothing recorded in it changes). Returns the schema version before."""
    path = Path(path)
    with RouteMap.open(path) as route:
        count = len(route)
    rows: list[tuple[str, list]] = []
    meta = []
    if impostor is not None:
        levels, settings = np.asarray(impostor[0], float).reshape(-1), impostor[1]
        if levels.size != count:
            raise RouteError(f"{path}: {levels.size} impostor levels for {count} nodes")
        if not (np.isfinite(levels).all() and (levels > 0).all()):
            raise RouteError(f"{path}: impostor levels must be positive and finite")
        rows.append(("INSERT INTO node_impostor (idx, level) VALUES (?, ?)",
                     [(i, float(v)) for i, v in enumerate(levels)]))
        meta.append(("impostor", settings, "node_impostor"))
    if vlad is not None:
        vocabulary, vectors, settings = np.asarray(vlad[0], np.float32), np.asarray(vlad[1], np.float32), vlad[2]
        if vectors.shape != (count, vocabulary.size) or not np.isfinite(vectors).all():
            raise RouteError(f"{path}: VLAD vectors of shape {vectors.shape} for {count} nodes and "
                             f"{vocabulary.shape[0]} words of {vocabulary.shape[1]}-D")
        blobs = [codec.encode_scaled_int8(v) for v in vectors]
        rows.append(("INSERT INTO node_vlad (idx, dim, vector, crc32) VALUES (?, ?, ?, ?)",
                     [(i, vectors.shape[1], b, _crc(b)) for i, b in enumerate(blobs)]))
        words = codec.encode_float16(vocabulary)
        rows.append(("INSERT INTO vocabulary (id, words, dim, centroids, crc32) VALUES (0, ?, ?, ?, ?)",
                     [(vocabulary.shape[0], vocabulary.shape[1], words, _crc(words))]))
        meta.append(("vlad", settings, "node_vlad"))
    conn = None
    try:
        conn = sqlite3.connect(str(path), isolation_level=None)
        conn.execute("BEGIN IMMEDIATE")
        before = upgrade_schema(conn)
        for key, settings, table in meta:
            conn.execute(f"DELETE FROM {table}")
            if table == "node_vlad":
                conn.execute("DELETE FROM vocabulary")
            conn.execute("INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)", (key, json.dumps(settings)))
        for sql, values in rows:
            conn.executemany(sql, values)
        conn.execute("COMMIT")
    except sqlite3.Error as exc:
        if conn is not None and conn.in_transaction:
            conn.execute("ROLLBACK")
        raise RouteError(f"{path}: cannot store the route index (the route is unchanged): {exc}") from exc
    finally:
        if conn is not None:
            conn.close()
    return before


# --- reading ---------------------------------------------------------------------------------------------------

def _check_header(path: Path) -> None:
    """Tell a non-SQLite or truncated file apart before SQLite gives its terse 'file is not a database'."""
    size = path.stat().st_size
    if size == 0:
        raise RouteError(f"{path}: not a route file: the file is empty")
    with path.open("rb") as fh:
        header = fh.read(100)
    if not header.startswith(SQLITE_MAGIC):
        raise RouteError(f"{path}: not a route file: no SQLite header (another kind of file, or its header "
                         "is damaged)")
    if len(header) < 100:
        raise RouteError(f"{path}: truncated: only {size} bytes, shorter than an SQLite header")
    page_size = struct.unpack(">H", header[16:18])[0]
    page_size = 65536 if page_size == 1 else page_size
    if page_size < 512 or page_size & (page_size - 1):
        raise RouteError(f"{path}: damaged: the SQLite header gives an invalid page size {page_size}")
    change_counter, pages, valid_for = (struct.unpack(">I", header[o:o + 4])[0] for o in (24, 28, 92))
    if size % page_size:
        raise RouteError(f"{path}: truncated or damaged: {size} bytes is not a whole number of "
                         f"{page_size}-byte pages")
    if change_counter == valid_for and pages * page_size > size:
        raise RouteError(f"{path}: truncated: {size} bytes, its header says {pages * page_size}")


class RouteMap:
    """A route opened for reading. Opening reads only the metadata and the node count; node rows, features,
    images and descriptors are read when asked for, and decoded features are kept in a small cache (the
    cached Features are shared: do not modify them in place). The node count is taken at opening, so a route
    still being taught can be read; reopen it to see newer nodes."""

    def __init__(self, path: Path, conn: sqlite3.Connection, metadata: RouteMetadata, info: dict,
                 cache_nodes: int = 64):
        self.path = path
        self.metadata = metadata
        self.info = info  # the meta rows that are not RouteMetadata: format, storage, complete, closed_utc, ...
        self._conn = conn
        # indices run 0..N-1 (the writer guarantees it, verify checks it): MAX is a b-tree lookup, COUNT a scan
        last = self._query("SELECT MAX(idx) FROM nodes", "counting nodes")[0][0]
        self._count = 0 if last is None else int(last) + 1
        self._cache: OrderedDict[int, Features] = OrderedDict()
        self._cache_nodes = cache_nodes
        self._distances: Optional[np.ndarray] = None
        self._global: Optional[np.ndarray] = None
        self.version = route_version(conn)

    @classmethod
    def open(cls, path: str | os.PathLike, expect: Optional[RouteMetadata] = None) -> "RouteMap":
        """Open a route read-only; with `expect`, refuse one taught with another extractor or camera."""
        path = Path(path)
        if not path.is_file():
            raise RouteError(f"{path}: no such route file")
        _check_header(path)
        try:
            conn = sqlite3.connect(path.resolve().as_uri() + "?mode=ro", uri=True, isolation_level=None)
        except sqlite3.Error as exc:
            raise RouteError(f"{path}: cannot open: {exc}") from exc
        try:
            route = cls._from_connection(path, conn)
        except BaseException:
            conn.close()
            raise
        if expect is not None:
            route.check_compatible(expect)
        return route

    @classmethod
    def _from_connection(cls, path: Path, conn: sqlite3.Connection) -> "RouteMap":
        try:
            app_id = conn.execute("PRAGMA application_id").fetchone()[0]
            version = conn.execute("PRAGMA user_version").fetchone()[0]
            tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        except sqlite3.OperationalError as exc:
            if Path(str(path) + "-wal").exists():
                raise RouteError(f"{path}: cannot read the -wal file left by an interrupted teach ({exc}); "
                                 "copy the route with its -wal file to a writable place") from exc
            raise RouteError(f"{path}: cannot read: {exc}") from exc
        except sqlite3.DatabaseError as exc:
            raise RouteError(f"{path}: not a route file or damaged: {exc}") from exc
        if app_id != APPLICATION_ID:
            kind = f"an SQLite database with tables {', '.join(sorted(tables))}" if tables else "an empty SQLite db"
            raise RouteError(f"{path}: not a route file: {kind}, without the tnr-air route mark")
        if version > SCHEMA_VERSION:
            raise RouteError(f"{path}: route schema version {version} is newer than this tnr-air reads "
                             f"({SCHEMA_VERSION}); upgrade tnr-air to open it")
        if version < 1:
            raise RouteError(f"{path}: damaged: route schema version {version} is invalid")
        missing = [t for t in TABLES + (tuple(INDEX_TABLES) if version >= 2 else ())
                   + (("experiences",) if version >= 3 else ()) if t not in tables]
        if missing:
            raise RouteError(f"{path}: damaged: missing table(s) {', '.join(missing)}")
        try:
            raw = dict(conn.execute("SELECT key, value FROM meta"))
            rows = {k: json.loads(v) for k, v in raw.items()}
        except (sqlite3.DatabaseError, ValueError) as exc:
            raise RouteError(f"{path}: damaged: cannot read the route metadata: {exc}") from exc
        metadata = RouteMetadata.from_rows(rows, str(path))
        names = set(metadata.to_rows())
        info = {k: v for k, v in rows.items() if k not in names}
        return cls(path, conn, metadata, info)

    def close(self) -> None:
        self._conn.close()

    def __enter__(self) -> "RouteMap":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()

    def __len__(self) -> int:
        return self._count

    @property
    def complete(self) -> bool:
        """False when teaching did not end normally (a crash, an error): the nodes the route holds are sound."""
        return bool(self.info.get("complete", False))

    def check_compatible(self, expected: RouteMetadata) -> None:
        """Raise RouteError when this route cannot be repeated with the `expected` setup."""
        problems = self.metadata.differences(expected)
        if problems:
            raise RouteError(f"{self.path}: taught with another setup than the one configured: "
                             + "; ".join(problems))
        if self.metadata.extractor_version != expected.extractor_version:
            log.warning("%s: taught with %s %s, running %s", self.path, self.metadata.extractor,
                        self.metadata.extractor_version, expected.extractor_version)

    # -- per node ----------------------------------------------------------------------------------------------
    def node(self, index: int) -> RouteNode:
        i = self._index(index)
        r = self._query("SELECT * FROM nodes WHERE idx=?", f"reading node {i}", (i,))
        if not r:
            raise RouteError(f"{self.path}: damaged: node {i} is missing")
        return self._node_from_row(r[0])

    def nodes(self) -> Iterator[RouteNode]:
        for row in self._query("SELECT * FROM nodes ORDER BY idx", "reading nodes"):
            yield self._node_from_row(row)

    def features(self, index: int) -> Features:
        i = self._index(index)
        if i in self._cache:
            self._cache.move_to_end(i)
            return self._cache[i]
        r = self._query("SELECT count, dim, encoding, image_width, image_height, scale_x, scale_y, keypoints, "
                        "descriptors, scores, crc32 FROM node_features WHERE idx=?", f"reading node {i}", (i,))
        if not r:
            raise RouteError(f"{self.path}: damaged: the features of node {i} are missing")
        self._check_crc(i, "features", r[0][10], *r[0][7:10])
        feats = self._decode_features(r[0], f"node {i}")
        self._cache[i] = feats
        if len(self._cache) > self._cache_nodes:
            self._cache.popitem(last=False)
        return feats

    def image(self, index: int) -> np.ndarray:
        """The node's image, RGB uint8 at the working resolution."""
        w, h, jpeg = self._image_row(index)
        try:
            return codec.decode_jpeg(jpeg, w, h)
        except ValueError as exc:
            raise RouteError(f"{self.path}: damaged: node {self._index(index)} image: {exc}") from None

    def image_jpeg(self, index: int) -> bytes:
        """The node's image as stored (JPEG bytes), for exporting without re-encoding."""
        return self._image_row(index)[2]

    def global_descriptor(self, index: int) -> np.ndarray:
        i = self._index(index)
        r = self._query("SELECT dim, vector, crc32 FROM node_global WHERE idx=?", f"reading node {i}", (i,))
        if not r:
            raise RouteError(f"{self.path}: damaged: the global descriptor of node {i} is missing")
        dim, blob, crc = r[0]
        self._check_crc(i, "global descriptor", crc, blob)
        try:
            return codec.decode_float16(blob, dim, "global descriptor values")
        except ValueError as exc:
            raise RouteError(f"{self.path}: damaged: node {i}: {exc}") from None

    # -- whole route -------------------------------------------------------------------------------------------
    @property
    def distances(self) -> np.ndarray:
        """(N,) float64 distance of each node along the route, metres."""
        if self._distances is None:
            rows = self._query("SELECT distance_m FROM nodes ORDER BY idx", "reading distances")
            self._distances = np.array([r[0] for r in rows], float).reshape(-1)
        return self._distances

    def poses(self) -> np.ndarray:
        """(N, 4) float64: x, y, z (m) and yaw (rad) of each node."""
        rows = self._query("SELECT x_m, y_m, z_m, yaw_rad FROM nodes ORDER BY idx", "reading poses")
        return np.array(rows, float).reshape(-1, 4)

    def times(self) -> np.ndarray:
        rows = self._query("SELECT time_s FROM nodes ORDER BY idx", "reading times")
        return np.array([r[0] for r in rows], float).reshape(-1)

    def global_descriptors(self) -> np.ndarray:
        """(N, G) float32, one global descriptor per node (read once, then kept)."""
        if self._global is None:
            rows = self._query("SELECT idx, dim, vector, crc32 FROM node_global ORDER BY idx",
                               "reading global descriptors")
            if len(rows) != self._count:
                raise RouteError(f"{self.path}: damaged: {len(rows)} global descriptors for {self._count} nodes")
            dim = rows[0][1] if rows else 0
            for i, d, blob, crc in rows:
                self._check_crc(i, "global descriptor", crc, blob)
                if d != dim or len(blob) != 2 * dim:
                    raise RouteError(f"{self.path}: damaged: node {i} global descriptor has {d} values, node 0 {dim}")
            matrix = np.frombuffer(b"".join(r[2] for r in rows), "<f2").reshape(len(rows), dim).astype(np.float32)
            if not np.isfinite(matrix).all():
                bad = int(np.where(~np.isfinite(matrix).all(axis=1))[0][0])
                raise RouteError(f"{self.path}: damaged: node {bad} global descriptor holds non-finite values")
            self._global = matrix
        return self._global

    def impostor_levels(self, settings: Optional[dict] = None) -> Optional[np.ndarray]:
        """(N,) every node's impostor level, or None when the route holds none (schema 1, an interrupted or
        resumed teach) or, given `settings`, when they were made with other settings."""
        stored = self.info.get("impostor")
        if self.version < 2 or stored is None or (settings is not None and stored != settings):
            return None
        rows = self._query("SELECT idx, level FROM node_impostor ORDER BY idx", "reading impostor levels")
        if len(rows) != self._count or any(i != k for k, (i, _) in enumerate(rows)):
            return None
        levels = np.array([v for _, v in rows], float)
        if not (np.isfinite(levels).all() and (levels > 0).all()):
            raise RouteError(f"{self.path}: damaged: impostor levels hold non-positive or non-finite values")
        return levels

    def vlad(self, settings: Optional[dict] = None) -> Optional[tuple[np.ndarray, np.ndarray]]:
        """(vocabulary (W, D), every node's VLAD vector (N, W * D)), or None when the route holds none (or, given
        `settings`, ones made with other settings)."""
        stored = self.info.get("vlad")
        if self.version < 2 or stored is None or (settings is not None and stored != settings):
            return None
        voc = self._query("SELECT words, dim, centroids, crc32 FROM vocabulary", "reading the VLAD vocabulary")
        rows = self._query("SELECT idx, dim, vector, crc32 FROM node_vlad ORDER BY idx", "reading VLAD vectors")
        if not voc or len(rows) != self._count:
            return None
        words, dim, blob, crc = voc[0]
        if _crc(blob) != crc:
            raise RouteError(f"{self.path}: damaged: the VLAD vocabulary: checksum mismatch")
        try:
            vocabulary = codec.decode_float16(blob, words * dim, "the VLAD vocabulary").reshape(words, dim)
            vectors = np.empty((len(rows), words * dim), np.float32)
            for k, (i, d, vblob, vcrc) in enumerate(rows):
                if i != k or d != words * dim:
                    raise ValueError(f"node {i}: a {d}-value VLAD vector for {words} x {dim}")
                self._check_crc(i, "VLAD vector", vcrc, vblob)
                vectors[k] = codec.decode_scaled_int8(vblob, d, f"node {i} VLAD vector")
        except ValueError as exc:
            raise RouteError(f"{self.path}: damaged: {exc}") from None
        return vocabulary, vectors

    def commands(self) -> CommandLog:
        rows = self._query("SELECT time_s, distance_m, forward_m_s, right_m_s, down_m_s, yaw_rate_rad_s "
                           "FROM commands ORDER BY id", "reading commands")
        a = np.array(rows, float).reshape(-1, 6)
        return CommandLog(a[:, 0].copy(), a[:, 1].copy(), a[:, 2:].copy())

    def size_bytes(self) -> int:
        """Bytes on disk, including a -wal file left by an interrupted teach."""
        wal = Path(str(self.path) + "-wal")
        return self.path.stat().st_size + (wal.stat().st_size if wal.exists() else 0)

    def integrity_check(self) -> list[str]:
        """SQLite's own check of the whole file; an empty list when it is sound."""
        rows = self._query("PRAGMA integrity_check", "checking integrity")
        return [r[0] for r in rows if r[0] != "ok"]

    # -- experiences (schema 3; tnr_air/route/experiences.py) --------------------------------------------------
    def experiences(self, node: Optional[int] = None) -> list:
        """The learned experiences (metadata only, no blobs) of `node`, or of every node when None, ordered by
        node and id; empty on a route without any (schema 1 or 2). Pending ones (a flight not yet over) are
        not included."""
        from tnr_air.route.experiences import experience_rows

        if self.version < 3:
            return []
        where, params = ("AND node=?", (self._index(node),)) if node is not None else ("", ())
        return experience_rows(self._query(
            f"SELECT {EXPERIENCE_FIELDS} FROM experiences WHERE pending=0 {where} ORDER BY node, id",
            "reading experiences", params), self.path)

    def experience_features(self, exp_id: int) -> Features:
        """The features of learned experience `exp_id`, checked and decoded as a node's are."""
        r = self._experience_blob_row(exp_id, "count, dim, encoding, image_width, image_height, scale_x, scale_y, "
                                              "keypoints, descriptors, scores, crc32, global, thumb_jpeg")
        self._check_experience_crc(exp_id, r[10], *r[7:10], r[11], r[12])
        return self._decode_features(r[:11], f"experience {exp_id}")

    def experience_thumbnail(self, exp_id: int) -> np.ndarray:
        """The small RGB image stored with learned experience `exp_id`."""
        r = self._experience_blob_row(exp_id, "keypoints, descriptors, scores, global, thumb_jpeg, crc32")
        self._check_experience_crc(exp_id, r[5], *r[:5])
        rgb = cv2.imdecode(np.frombuffer(r[4], np.uint8), cv2.IMREAD_COLOR)
        if rgb is None:
            raise RouteError(f"{self.path}: damaged: experience {exp_id} thumbnail is not a decodable JPEG")
        return cv2.cvtColor(rgb, cv2.COLOR_BGR2RGB)

    def experience_globals(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(ids (E,) int64, nodes (E,) int64, vectors (E, G) float32): every learned experience's global
        descriptor (the pooled one, as node_global); empty arrays on a route without experiences."""
        if self.version < 3:
            return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 0), np.float32)
        rows = self._query("SELECT id, node, global_dim, global, keypoints, descriptors, scores, thumb_jpeg, crc32 "
                           "FROM experiences WHERE pending=0 ORDER BY node, id", "reading experience descriptors")
        vectors = []
        for exp_id, _, dim, g, kp, d, sc, thumb, crc in rows:
            self._check_experience_crc(exp_id, crc, kp, d, sc, g, thumb)
            try:
                vectors.append(codec.decode_float16(g, dim, f"experience {exp_id} global descriptor values"))
            except ValueError as exc:
                raise RouteError(f"{self.path}: damaged: {exc}") from None
        dims = {v.size for v in vectors}
        if len(dims) > 1:
            raise RouteError(f"{self.path}: damaged: experience global descriptors of sizes {sorted(dims)}")
        ids = np.array([r[0] for r in rows], np.int64)
        nodes = np.array([r[1] for r in rows], np.int64)
        return ids, nodes, (np.stack(vectors) if vectors else np.zeros((0, 0), np.float32))

    def _experience_blob_row(self, exp_id: int, columns: str) -> tuple:
        r = self._query(f"SELECT {columns} FROM experiences WHERE id=? AND pending=0", f"reading experience {exp_id}",
                        (int(exp_id),)) if self.version >= 3 else []
        if not r:
            raise KeyError(f"{self.path}: no experience {exp_id}")
        return r[0]

    def _check_experience_crc(self, exp_id: int, crc: int, *blobs: bytes) -> None:
        if _crc(*blobs) != crc:
            raise RouteError(f"{self.path}: damaged: experience {exp_id}: checksum mismatch")

    # -- internals ---------------------------------------------------------------------------------------------
    def _decode_features(self, row: tuple, what: str) -> Features:
        """A node_features-shaped row (checksum already checked by the caller) as Features."""
        n, dim, enc, w, h, sx, sy, kp_b, d_b, s_b, _ = row
        try:
            return Features(codec.decode_keypoints(kp_b, n), codec.decode_descriptors(d_b, n, dim, enc),
                            codec.decode_float16(s_b, n, "scores"), (int(w), int(h)), (float(sx), float(sy)))
        except (ValueError, TypeError) as exc:
            raise RouteError(f"{self.path}: damaged: {what} features: {exc}") from None

    def _index(self, index: int) -> int:
        i = int(index)
        if i < 0:
            i += self._count
        if not 0 <= i < self._count:
            raise IndexError(f"{self.path}: node {index} out of range (route has {self._count} nodes)")
        return i

    def _query(self, sql: str, doing: str, params: tuple = ()) -> list:
        try:
            return self._conn.execute(sql, params).fetchall()
        except sqlite3.DatabaseError as exc:
            raise RouteError(f"{self.path}: damaged or truncated ({exc}) while {doing}") from exc

    def _check_crc(self, i: int, what: str, crc: int, *blobs: bytes) -> None:
        if _crc(*blobs) != crc:
            raise RouteError(f"{self.path}: damaged: node {i} {what}: checksum mismatch")

    def _image_row(self, index: int) -> tuple[int, int, bytes]:
        i = self._index(index)
        r = self._query("SELECT width, height, jpeg, crc32 FROM node_images WHERE idx=?", f"reading node {i}", (i,))
        if not r:
            raise RouteError(f"{self.path}: damaged: the image of node {i} is missing")
        w, h, jpeg, crc = r[0]
        self._check_crc(i, "image", crc, jpeg)
        return int(w), int(h), jpeg

    def _node_from_row(self, r) -> RouteNode:
        idx, dist, t, x, y, z, yaw, cf, cr, cd, cy, sdx, sdy, ssim = r
        values = (dist, t, x, y, z, yaw, cf, cr, cd, cy)
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in values):
            raise RouteError(f"{self.path}: damaged: node {idx} holds a non-numeric or non-finite value")
        shift = NodeShift(sdx, sdy, ssim) if sdx is not None else None
        return RouteNode(int(idx), float(dist), float(t), Pose(x, y, z, yaw), VelocityCommand(cf, cr, cd, cy), shift)
