"""The keep-alive's own timing (tnr_air/vehicles/keepalive.py): what it sends between the caller's commands, and
the warning when its thread was starved (an overloaded computer; PX4 leaves OFFBOARD after COM_OF_LOSS_T)."""

import logging
import time

from tnr_air.values import VelocityCommand
from tnr_air.vehicles.keepalive import KeepAlive


def test_a_starved_stream_is_logged_with_its_gap(caplog):
    sent: list[float] = []
    stalls = {"left": 1}

    def housekeeping(now: float) -> None:
        if len(sent) == 5 and stalls["left"]:  # one tick held up, as a thread starved of CPU is
            stalls["left"] = 0
            time.sleep(0.6)

    ka = KeepAlive("test", period_s=0.05, command_timeout_s=0.5, hang_timeout_s=3.0,
                   send=lambda cmd: sent.append(time.monotonic()), active=lambda: True,
                   hand_back=lambda reason: None, housekeeping=housekeeping)
    with caplog.at_level(logging.WARNING, logger="tnr_air.vehicles.keepalive"):
        ka.start()
        try:
            deadline = time.monotonic() + 3.0
            while time.monotonic() < deadline and len(sent) < 15:
                ka.command(VelocityCommand(forward_m_s=0.5))
                time.sleep(0.05)
        finally:
            ka.stop()
    gaps = [b - a for a, b in zip(sent, sent[1:])]
    assert max(gaps) > 0.55
    warnings = [r.getMessage() for r in caplog.records if "no command sent for" in r.getMessage()]
    assert len(warnings) == 1, warnings
    assert "is the computer overloaded" in warnings[0]
