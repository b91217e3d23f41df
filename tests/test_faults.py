"""Faults on real tnr-air processes mid-flight, through every backend, asserting what the vehicle saw.

- a hung loop (the process lives, its loop does not): the dead-man hands the vehicle back after hang_timeout_s:
  PX4 (MAVLink and MAVSDK) sees its setpoint stream stop and its own offboard-loss failsafe acts; ArduPilot is
  switched to LAND and lands; the Tello is told to land;
- a killed process: nothing keeps commanding; PX4 leaves OFFBOARD, ArduPilot stops at its GUIDED timeout and
  holds, the Tello lands by itself;
- SIGTERM and SIGHUP on `tnr-air teach` and `tnr-air repeat`: they land as Ctrl-C does, close the route and the
  flight log, and exit with 128 + the signal.
"""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("pymavlink")
pytest.importorskip("djitellopy")
pytest.importorskip("av")

from tnr_air.standins.tello_peer import TelloPeer  # noqa: E402
from tnr_air.vehicles.base import wait_until  # noqa: E402
from vehicle_helpers import (cli_env, free_port, hold_key, mavlink_pair, quick_uav, run_cli, start_cli,  # noqa: E402
                             tello_config_yaml)

HANG_TIMEOUT_S = 3.0  # the default, as a user gets it
BACKENDS = [("tello", None), ("mavlink", "ardupilot"), ("mavlink", "px4"), ("mavsdk", "px4")]
FLIGHT_SCRIPT = Path(__file__).with_name("fault_flight.py")


def _backend_available(backend: str) -> None:
    if backend == "mavsdk":
        mavsdk = pytest.importorskip("mavsdk")
        if not hasattr(mavsdk, "Configuration"):
            pytest.skip("the MAVSDK backend needs mavsdk >= 4")


class Flight:
    """A stand-in and a real tnr-air teach process flying it (tests/fault_flight.py)."""

    def __init__(self, backend: str, flavour, tmp_path: Path, hang_after_s=None, tello_auto_land_s: float = 15.0):
        _backend_available(backend)
        self.backend, self.flavour = backend, flavour
        args = []
        if backend == "tello":
            state, video = free_port(), free_port()
            self.peer = TelloPeer(client_state_port=state, client_video_port=video, climb_m_s=2.0,
                                  auto_land_s=tello_auto_land_s, uav=quick_uav("tello")).start()
            connect = f"127.0.0.1:{self.peer.address[1]}"
            args = ["--state-port", state, "--video-port", video]
        else:
            self.peer, cfg = mavlink_pair(flavour, url="mavsdk" if backend == "mavsdk" else "pymavlink")
            connect = cfg.connect
        if hang_after_s is not None:
            args += ["--hang-after", hang_after_s]
        self.route = tmp_path / "route.db"
        self.proc = subprocess.Popen([sys.executable, str(FLIGHT_SCRIPT), backend, connect, str(self.route),
                                      *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                     text=True, env=cli_env())
        self.lines: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.strip())

    def stamp(self, word: str, timeout_s: float) -> float:
        """time.monotonic() that the process printed with `word`."""
        assert wait_until(lambda: any(x.startswith(word) for x in self.lines), timeout_s, poll_s=0.05), \
            f"{self.backend}/{self.flavour}: no '{word}' from the flight process: {self.lines}"
        return float(next(x for x in self.lines if x.startswith(word)).split()[1])

    def setpoints(self) -> int:
        """How many commands the vehicle has received so far."""
        return len(self.peer.rc_history) if self.backend == "tello" else self.peer.received_setpoints

    def airborne(self) -> bool:
        return self.peer.uav.is_airborne()

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=5)
        self.peer.stop()


@pytest.mark.parametrize("backend,flavour", BACKENDS)
def test_a_hung_loop_hands_the_vehicle_back(backend, flavour, tmp_path):
    flight = Flight(backend, flavour, tmp_path, hang_after_s=2.0)
    try:
        hung_t = flight.stamp("hanging", 60.0)
        # until the dead-man: zero velocity keeps the vehicle hovering under the hung loop
        time.sleep(max(0.0, hung_t + 1.5 - time.monotonic()))
        assert flight.airborne()
        if backend != "tello":
            assert flight.peer.mode in ("GUIDED", "OFFBOARD")
        vn, ve, _ = flight.peer.uav.velocity_ned()
        assert abs(vn) < 0.1 and abs(ve) < 0.1
        if flavour == "px4":  # the setpoints stop: PX4's own offboard-loss failsafe (here: Hold) acts
            assert wait_until(lambda: flight.peer.mode != "OFFBOARD", HANG_TIMEOUT_S + 3.0)
            handed_back_s = time.monotonic() - hung_t
            n = flight.setpoints()
            time.sleep(0.5)
            assert flight.setpoints() == n
            assert flight.peer.mode == "AUTO.LOITER" and flight.airborne()
        elif flavour == "ardupilot":  # switched to LAND, and it lands
            assert wait_until(lambda: flight.peer.mode == "LAND", HANG_TIMEOUT_S + 3.0)
            handed_back_s = time.monotonic() - hung_t
            assert wait_until(lambda: not flight.airborne(), 10.0)
        else:  # the Tello is told to land
            assert wait_until(lambda: "land" in flight.peer.commands, HANG_TIMEOUT_S + 3.0)
            handed_back_s = time.monotonic() - hung_t
            assert wait_until(lambda: not flight.peer.flying, 10.0)
        assert HANG_TIMEOUT_S - 0.5 <= handed_back_s <= HANG_TIMEOUT_S + 2.5, handed_back_s
        assert flight.proc.poll() is None  # the process is still alive: only its loop hung
    finally:
        flight.close()


@pytest.mark.parametrize("backend,flavour", BACKENDS)
def test_a_killed_process_leaves_nothing_commanding(backend, flavour, tmp_path):
    flight = Flight(backend, flavour, tmp_path, tello_auto_land_s=1.0)
    try:
        flying_t = flight.stamp("flying", 60.0)
        time.sleep(max(0.0, flying_t + 1.0 - time.monotonic()))
        assert flight.airborne()
        flight.proc.kill()
        flight.proc.wait(timeout=5)
        time.sleep(0.2)
        n = flight.setpoints()
        time.sleep(0.5)
        assert flight.setpoints() == n  # nothing flows for a dead tnr-air
        if flavour == "px4":
            assert wait_until(lambda: flight.peer.mode == "AUTO.LOITER", 2.0)
        elif flavour == "ardupilot":  # GUIDED stops after GUID_TIMEOUT and holds
            time.sleep(3.2)
            assert flight.peer.mode == "GUIDED" and flight.airborne()
            assert max(abs(v) for v in flight.peer.uav.velocity_ned()) < 0.1
        else:  # the Tello lands by itself after its command timeout (15 s; 1 s here)
            assert wait_until(lambda: not flight.peer.flying, 4.0)
    finally:
        flight.close()


# --- SIGTERM and SIGHUP on the real CLI --------------------------------------------------------------------------

class TelloCli:
    """A stand-in Tello with video and a config file for a `tnr-air` process."""

    def __init__(self, tmp_path: Path, name: str):
        self.state, self.video = free_port(), free_port()
        self.peer = TelloPeer(client_state_port=self.state, client_video_port=self.video, climb_m_s=2.0,
                              uav=quick_uav("tello")).start()
        self.config = tmp_path / f"{name}.yaml"
        self.config.write_text(tello_config_yaml(self.peer, self.state, self.video))


def _nodes_written(route: Path) -> int:
    """The nodes a running teach has committed so far (its route file is SQLite in WAL mode: readable meanwhile)."""
    import sqlite3

    if not route.exists():
        return 0
    try:
        with sqlite3.connect(f"file:{route}?mode=ro", uri=True, timeout=1.0) as db:
            return int(db.execute("SELECT COUNT(*) FROM nodes").fetchone()[0])
    except sqlite3.Error:  # created but not yet set up
        return 0


@pytest.fixture(scope="module")
def sigterm_teach(tmp_path_factory):
    """`tnr-air teach --vehicle tello --input keyboard`, flown forward until it has recorded what the tests need
    (4 nodes over more than 5 m), then SIGTERM."""
    tmp = tmp_path_factory.mktemp("sigterm_teach")
    tello = TelloCli(tmp, "teach")
    route = tmp / "route.db"
    proc = subprocess.Popen([sys.executable, "-m", "tnr_air.cli", "teach", "--vehicle", "tello", "--config",
                             str(tello.config), "--input", "keyboard", "--route", str(route)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=cli_env())
    stop = threading.Event()
    threading.Thread(target=hold_key, args=(proc, "w", stop), daemon=True).start()
    try:
        assert wait_until(lambda: _nodes_written(route) >= 4 and tello.peer.uav.pose().x_m > 6.0, 120.0, poll_s=0.2), \
            f"the keyboard teach recorded {_nodes_written(route)} nodes, at x {tello.peer.uav.pose().x_m:.1f} m"
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=60)
        stop.set()
        yield {"proc": proc, "out": out, "peer": tello.peer, "route": route}
    finally:
        stop.set()
        if proc.poll() is None:
            proc.kill()
        tello.peer.stop()


def test_sigterm_lands_a_teach_and_keeps_the_route(sigterm_teach):
    from tnr_air.route import RouteMap

    proc, peer = sigterm_teach["proc"], sigterm_teach["peer"]
    assert proc.returncode == 143, sigterm_teach["out"]
    # the stop line says why it stopped and where the vehicle is (the altitude is the Tello's own last report,
    # which can lag touchdown by a report or two: 0.1-0.2 m has been read on the ground)
    stop = re.search(r"\(interrupted \(SIGTERM\)\); landed: on the ground, altitude (\d+\.\d) m", sigterm_teach["out"])
    assert stop and float(stop.group(1)) <= 0.3, sigterm_teach["out"]
    assert not peer.flying and "land" in peer.commands  # it landed before it exited
    with RouteMap.open(sigterm_teach["route"]) as route:  # closed cleanly: complete and readable
        assert len(route) >= 4 and route.distances[-1] > 5.0


@pytest.mark.parametrize("sig,code", [(signal.SIGTERM, 143), (signal.SIGHUP, 129)])
def test_a_stop_signal_lands_a_repeat_and_closes_its_flight_log(sigterm_teach, tmp_path, sig, code):
    from tnr_air.flightlog import FlightLogError, read_flight_log

    def steps_on_disk() -> int:  # what a reader finds of the log while the repeat writes on
        try:
            return len(read_flight_log(log)["steps"])
        except (FileNotFoundError, FlightLogError):
            return 0

    tello = TelloCli(tmp_path, "repeat")
    log = tmp_path / "repeat.mcap"
    proc = start_cli("repeat", "--vehicle", "tello", "--config", tello.config, "--route", sigterm_teach["route"],
                     "--log", log)
    try:
        assert wait_until(lambda: tello.peer.flying and tello.peer.uav.altitude_m > 0.8, 60.0)
        assert wait_until(lambda: steps_on_disk() > 5, 60.0, poll_s=0.2), "the repeat logged no steps"
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=60)
        assert proc.returncode == code, out
        assert f"interrupted ({signal.Signals(sig).name})" in out
        assert not tello.peer.flying and "land" in tello.peer.commands
        steps = read_flight_log(log)["steps"]
        assert len(steps) > 5  # the log was closed, so it reads to its end
    finally:
        if proc.poll() is None:
            proc.kill()
        tello.peer.stop()


def test_a_killed_repeat_leaves_a_flight_log_that_reports_up_to_the_kill(sigterm_teach, tmp_path):
    """SIGKILL mid-repeat, as a crash or a power loss ends it: `tnr-air report` on its log exits 0, covers the
    flight to within a second or two of the kill, and says that the log was cut off."""
    from tnr_air.flightlog import FlightLogError, read_flight_log

    tello = TelloCli(tmp_path, "killed")
    log = tmp_path / "killed.mcap"
    proc = start_cli("repeat", "--vehicle", "tello", "--config", tello.config, "--route", sigterm_teach["route"],
                     "--log", log)

    def last_t():  # what a reader finds on the disk now, while the repeat writes on
        try:
            steps = read_flight_log(log)["steps"]
        except (FileNotFoundError, FlightLogError):
            return None
        return steps[-1]["t_s"] if steps else None

    try:
        assert wait_until(lambda: last_t() is not None, 60.0, poll_s=0.1), "no step of the repeat reached the disk"
        first_seen = time.monotonic()  # the loop's clock started at or before this: its first step is flushed at once
        assert wait_until(lambda: (last_t() or 0.0) >= 3.0, 30.0, poll_s=0.2)
        time.sleep(0.6)  # not a wait for anything: the kill falls between two of the writer's flushes
        assert proc.poll() is None, "the repeat ended before it could be killed"
        proc.kill()
        killed_at = time.monotonic()
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
        tello.peer.stop()
    flown_s = killed_at - first_seen  # at least this much of the flight had been flown when it was killed
    report = run_cli("report", log, "--out", tmp_path / "report")
    assert report.returncode == 0, report.stdout + report.stderr
    assert "cut off at t=" in report.stdout and "killed or lost power" in report.stdout, report.stdout
    assert (tmp_path / "report" / "killed_report.png").is_file()
    data = read_flight_log(log)
    assert data["ended"].startswith("cut off at t=")
    assert data["steps"][-1]["t_s"] >= flown_s - 2.0, (data["steps"][-1]["t_s"], flown_s)
    times = [s["t_s"] for s in data["steps"]]
    assert times == sorted(times) and data["route"] is not None and data["images"]


def test_a_lagging_video_is_stale_and_the_repeat_lands(sigterm_teach, tmp_path):
    """Frames 1.5 s old (the Tello's measured video latency, tello.video_latency_s) are as stale as a frozen
    camera: the repeat hovers, then lands after safety.stale_land_after_s."""
    tello = TelloCli(tmp_path, "repeat")
    config = tmp_path / "lagging.yaml"
    config.write_text(tello.config.read_text() + "  video_latency_s: 1.5\nsafety:\n  stale_land_after_s: 3.0\n")
    log = tmp_path / "lagging.mcap"
    proc = start_cli("repeat", "--vehicle", "tello", "--config", config, "--route", sigterm_teach["route"],
                     "--log", log)
    try:
        out, _ = proc.communicate(timeout=90)
        assert proc.returncode == 1, out
        assert "stale inputs for" in out and "land" in out
        assert not tello.peer.flying and "land" in tello.peer.commands
        moved = max(abs(r[1]) for r in tello.peer.rc_history) if tello.peer.rc_history else 0
        assert moved == 0  # it never flew forward on those pictures
    finally:
        if proc.poll() is None:
            proc.kill()
        tello.peer.stop()
