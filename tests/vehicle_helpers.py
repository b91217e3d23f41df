"""What the vehicle tests share: free ports on 127.0.0.1, a stand-in and a backend config that point at each
other, flying a command for a while, and running `tnr-air` as a real process."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from tnr_air.config import MavlinkConfig, TelloConfig
from tnr_air.standins.flight import PeerUav
from tnr_air.standins.mavlink_peer import MavlinkPeer
from tnr_air.standins.tello_peer import TelloPeer
from tnr_air.values import VelocityCommand

REPO = Path(__file__).resolve().parents[1]


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def quick_uav(flavour: str, **overrides) -> PeerUav:
    """The platform's dynamics, climbing and landing faster to keep the tests short."""
    return PeerUav(flavour, **{"max_vertical_m_s": 3.0 if flavour != "tello" else 2.0, **overrides})


def mavlink_pair(flavour: str, peer_kw: dict | None = None, url: str = "pymavlink", **cfg_kw):
    """A started stand-in autopilot sending to a fresh port (as PX4 SITL does to 14550) and a backend config
    listening there, as a pymavlink connection string or a MAVSDK URL (`url="mavsdk"`)."""
    port = free_port()
    kw = {"climb_m_s": 3.0, "land_m_s": 3.0, "uav": quick_uav(flavour), **(peer_kw or {})}
    peer = MavlinkPeer(flavour, f"udpout:127.0.0.1:{port}", **kw).start()
    connect = f"udpin://127.0.0.1:{port}" if url == "mavsdk" else f"udpin:127.0.0.1:{port}"
    defaults = dict(connect=connect, heartbeat_timeout_s=3.0, link_timeout_s=1.5, arm_timeout_s=5.0,
                    takeoff_height_m=1.2, takeoff_timeout_s=10.0)
    return peer, MavlinkConfig(**{**defaults, **cfg_kw})


def tello_pair(state_port: int, video: bool = False, **peer_kw) -> tuple[TelloPeer, TelloConfig]:
    """A started stand-in Tello on a free port and a backend config for it. djitellopy binds its state port once
    per process, so every backend of a process shares `state_port`."""
    video_port = free_port()
    peer = TelloPeer(client_state_port=state_port, client_video_port=video_port,
                     **{"climb_m_s": 2.0, "uav": quick_uav("tello"), **peer_kw}).start()
    cfg = TelloConfig(host="127.0.0.1", command_port=peer.address[1], local_command_port=0, state_port=state_port,
                      video_ip="127.0.0.1", video_port=video_port, video=video, response_timeout_s=2.0,
                      retry_count=1, link_timeout_s=0.6, takeoff_height_m=1.0)
    return peer, cfg


def tello_config_yaml(peer: TelloPeer, state_port: int, video_port: int | None = None, **extra) -> str:
    """A config file's text for a `tnr-air` process flying the stand-in Tello."""
    lines = ["tello:", "  host: 127.0.0.1", f"  command_port: {peer.address[1]}", "  local_command_port: 0",
             f"  state_port: {state_port}", "  response_timeout_s: 2.0", "  retry_count: 1", "  video_ip: 127.0.0.1"]
    if video_port is None:
        lines.append("  video: false")
    else:
        lines.append(f"  video_port: {video_port}")
    lines += [f"  {k}: {v}" for k, v in extra.items()]
    return "\n".join(lines) + "\n"


def fly(vehicle, cmd: VelocityCommand, seconds: float) -> None:
    """Send `cmd` at 20 Hz for `seconds`, as a loop would."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        vehicle.send_velocity(cmd)
        time.sleep(0.05)


def check_body_frame_motion(vehicle, peer) -> None:
    """Forward flies along the nose, right 90 degrees clockwise of it, a negative down climbs: what a backend
    sends must move the stand-in that way (body FRD)."""
    import math

    def course() -> float:  # direction of travel in NED, from the simulated vehicle's velocity
        vn, ve, _ = peer.uav.velocity_ned()
        return math.atan2(ve, vn)

    fly(vehicle, VelocityCommand(forward_m_s=1.0), 0.7)
    yaw = peer.uav.pose().yaw_rad
    assert math.hypot(*peer.uav.velocity_ned()[:2]) > 0.7
    assert abs(math.remainder(course() - yaw, 2 * math.pi)) < 0.15  # forward = along the nose
    fly(vehicle, VelocityCommand(right_m_s=1.0), 0.7)
    assert abs(math.remainder(course() - (yaw + math.pi / 2), 2 * math.pi)) < 0.2  # right = nose + 90 deg
    alt = peer.uav.altitude_m
    fly(vehicle, VelocityCommand(down_m_s=-1.0), 0.6)
    assert peer.uav.altitude_m - alt > 0.3  # negative down climbs


def cli_env() -> dict:
    return {**os.environ, "OMP_WAIT_POLICY": "PASSIVE", "PYTHONUNBUFFERED": "1"}


def run_cli(*args, timeout: float = 120.0, **kw) -> subprocess.CompletedProcess:
    """`tnr-air ARGS` as a real process, to its end."""
    return subprocess.run([sys.executable, "-m", "tnr_air.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO, env=cli_env(), **kw)


def start_cli(*args, **kw) -> subprocess.Popen:
    """`tnr-air ARGS` as a real process, running on (stdout and stderr in one pipe, text)."""
    return subprocess.Popen([sys.executable, "-m", "tnr_air.cli", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, cwd=REPO, env=cli_env(), **kw)


def hold_key(proc: subprocess.Popen, key: str, stop: threading.Event) -> None:
    """A pilot holding a key on the keyboard of `tnr-air teach --input keyboard` (the terminal auto-repeats it),
    until `stop` or the process ends."""
    while not stop.is_set() and proc.poll() is None:
        try:
            proc.stdin.write(key)
            proc.stdin.flush()
        except (BrokenPipeError, ValueError):
            return
        time.sleep(0.1)
