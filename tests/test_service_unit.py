"""The systemd unit in configs/systemd starts a command that tnr-air accepts, with restart rules that match its
exit statuses."""

import configparser
import shlex
import shutil
import subprocess
from pathlib import Path

import pytest

from tnr_air.cli import build_parser
from tnr_air.exit_codes import Exit, for_signal

UNIT = Path(__file__).resolve().parent.parent / "configs" / "systemd" / "tnr-air-repeat@.service"


def _unit() -> configparser.ConfigParser:
    unit = configparser.ConfigParser(strict=False, interpolation=None)
    unit.optionxform = str  # systemd's keys are case-sensitive
    unit.read(UNIT)
    return unit


def test_the_unit_starts_a_repeat_that_tnr_air_accepts():
    service = _unit()["Service"]
    argv = shlex.split(service["ExecStart"].replace("%i", "yard"))
    assert Path(argv[0]).name == "tnr-air"
    args = build_parser().parse_args(argv[1:])  # argparse exits on an option tnr-air does not have
    assert args.command == "repeat" and args.start_on_switch
    assert args.vehicle == "mavlink" and str(args.route).endswith("/yard.db")
    assert "OMP_WAIT_POLICY=PASSIVE" in service["Environment"].split()


def test_the_unit_restarts_except_on_bad_input_and_lets_a_landing_finish():
    service = _unit()["Service"]
    assert service["Restart"] == "always"
    assert [int(s) for s in service["RestartPreventExitStatus"].split()] == [Exit.USAGE]
    assert for_signal(15) in [int(s) for s in service["SuccessExitStatus"].split()]
    assert service["KillSignal"] == "SIGTERM"
    assert float(service["TimeoutStopSec"]) >= 60  # a landing from a few metres, after SIGTERM


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed")
def test_systemd_reads_the_unit(tmp_path):
    target = tmp_path / "tnr-air-repeat@yard.service"
    target.write_text(UNIT.read_text())
    out = subprocess.run(["systemd-analyze", "verify", str(target)], capture_output=True, text=True, timeout=60)
    # the paths under /opt and /etc do not exist here; what matters is that every key is one systemd knows
    bad = [line for line in out.stderr.splitlines() if "Unknown key" in line or "Invalid" in line
           or "Failed to parse" in line]
    assert not bad, out.stderr
