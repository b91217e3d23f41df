"""Flight logs cut off or damaged at any byte (tnr_air/flightlog.py): the reader never raises anything but a
FlightLogError, gives a prefix of the flight that grows with the bytes it has, and keeps everything the writer
had flushed before the cut. The log of a real process killed mid-repeat is in tests/test_faults.py."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tnr_air.flightlog import FlightLogError, FlightLogWriter, read_flight_log
from tnr_air.repeat import StepInfo
from tnr_air.standins.scene import PanoramaScene
from tnr_air.values import Pose, VelocityCommand

STEP_S = 0.1  # the flight's clock between steps (a 10 Hz loop)
STEPS = 240


class Written(tuple):
    """(the log's bytes, what it reads as whole, [(where a chunk starts and ends in the file, steps up to its
    end)]), shown briefly."""

    def __repr__(self) -> str:
        return f"<flight log of {len(self[0])} bytes, {len(self[1]['steps'])} steps>"


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """A 24 s flight written as the repeat loop writes it (its step records, a camera JPEG every 5th step), and
    where each of its chunks ends: a cut after that byte must keep every step up to the chunk's last."""
    from mcap.reader import make_reader

    path = tmp_path_factory.mktemp("flightlog") / "flight.mcap"
    scene = PanoramaScene(320, 240)
    with FlightLogWriter(path, sync=False) as log:
        log.route(np.arange(10.0), np.c_[np.arange(10.0), np.zeros(10)])
        for i in range(STEPS):
            t = i * STEP_S
            info = StepInfo(t, "tracking" if i > 20 else "initialising", 0.3 * t, 0.8, i // 10, 0.5, 3.0, -1.0,
                            VelocityCommand(forward_m_s=0.5, yaw_rate_rad_s=0.01 * i), "fly", [], False, 5,
                            {"extract": 20.0}, 80.0, 1.5, True, true_pose=(0.3 * t, 0.0, -1.5, 0.0))
            jpeg = None
            if i % log.image_every == 0:
                image = scene(Pose(0.3 * t, 0.0, -1.5, 0.02 * i))
                jpeg = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 70])[1]
            log.step(info.record(), None if jpeg is None else jpeg.tobytes())
    raw = path.read_bytes()
    full = read_flight_log(path)
    assert full["ended"] is None and len(full["steps"]) == STEPS and len(full["images"]) == STEPS // 5
    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    step_ns = [round(s["t_s"] * 1e9) for s in full["steps"]]
    flushed = [(c.chunk_start_offset, c.chunk_start_offset + c.chunk_length,
                sum(ns <= c.message_end_time for ns in step_ns)) for c in chunks]
    return Written((raw, full, flushed))


def _read_cut(tmp_path, raw: bytes, name: str = "cut.mcap"):
    path = tmp_path / name
    path.write_bytes(raw)
    try:
        return read_flight_log(path)
    except FlightLogError as exc:
        assert str(path) in str(exc)
        return None


def test_the_writer_flushes_at_least_once_a_second_of_flight(written):
    _raw, full, flushed = written
    assert flushed[0][2] == 1  # the first step at once
    times = [full["steps"][n - 1]["t_s"] for _start, _end, n in flushed]
    assert max(np.diff(times)) <= 1.0 + 1e-9


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cuts=st.lists(st.floats(0.0, 1.0), min_size=2, max_size=2))
def test_a_log_cut_at_any_byte_reads_as_a_growing_prefix_with_everything_flushed(written, tmp_path, cuts):
    raw, full, flushed = written
    counts = []
    for k in sorted(int(c * len(raw)) for c in cuts):
        data = _read_cut(tmp_path, raw[:k])
        steps = [] if data is None else data["steps"]
        images = [] if data is None else data["images"]
        assert steps == full["steps"][:len(steps)] and images == full["images"][:len(images)]
        promised = max((n for _start, end, n in flushed if end <= k), default=0)
        assert len(steps) >= promised  # nothing flushed before the cut is lost
        if data is not None and data["ended"] is None:  # cut only in its summary, after the last step
            assert len(steps) == STEPS
        elif data is not None:
            assert data["ended"] == f"cut off at t={steps[-1]['t_s']:.1f} s (the log ended without its footer: " \
                                    "the program was killed or lost power)"
        counts.append(len(steps))
    assert counts == sorted(counts)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(where=st.floats(0.0, 1.0), junk=st.binary(min_size=1, max_size=16))
def test_a_damaged_log_gives_a_clear_error_or_the_flight_up_to_the_damage(written, tmp_path, where, junk):
    raw, full, _flushed = written
    at = int(where * (len(raw) - len(junk)))
    damaged = raw[:at] + junk + raw[at + len(junk):]
    data = _read_cut(tmp_path, damaged, "damaged.mcap")  # never a traceback: a FlightLogError at worst
    if data is not None:
        assert data["steps"] == full["steps"][:len(data["steps"])]
        assert data["images"] == full["images"][:len(data["images"])]
        if data["ended"] is not None:
            assert data["ended"].startswith(("damaged at byte", "cut off at t="))


def test_a_log_damaged_mid_flight_says_where_and_reads_up_to_there(written, tmp_path):
    raw, full, flushed = written
    middle = len(flushed) // 2
    at = flushed[middle][0] + 200  # inside the middle chunk's compressed data
    data = _read_cut(tmp_path, raw[:at] + bytes(b ^ 0xFF for b in raw[at:at + 64]) + raw[at + 64:])
    assert data is not None and data["ended"].startswith(f"damaged at byte {flushed[middle][0]} of {len(raw)}")
    assert len(data["steps"]) == flushed[middle - 1][2]


def test_files_that_are_no_flight_log_are_named_errors(tmp_path):
    for name, content in (("empty.mcap", b""), ("text.mcap", b"not a flight log at all\n"),
                          ("magic.mcap", b"\x89MCAP0\r\n")):
        path = tmp_path / name
        path.write_bytes(content)
        with pytest.raises(FlightLogError, match=name):
            read_flight_log(path)


def test_the_console_replay_of_a_cut_off_log_says_so(written, tmp_path):
    from tnr_air.console.replay import LogReplay

    raw, full, flushed = written
    path = tmp_path / "cut.mcap"
    path.write_bytes(raw[:flushed[5][1] + 10])  # just past the sixth chunk
    replay = LogReplay(path)
    assert replay.steps == flushed[5][2] and replay.ended.startswith("cut off at t=")
    assert json.loads(replay.json_text)["ended"] == replay.ended
