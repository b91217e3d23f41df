#!/usr/bin/env python3
"""The two commands of the quick start, from a fresh clone with only Python:

    python3 run.py demo [ARGS]   teach a route in the simulator and repeat it (`tnr-air demo ARGS`)
    python3 run.py test [ARGS]   the tests (`python -m pytest -q ARGS`)

Either sets up the virtual environment first when it is missing or stale (scripts/install.sh: the CPU build of
torch and everything else; a few minutes), so nothing needs activating. TNR_VENV names another environment
directory.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / os.environ.get("TNR_VENV", ".venv")
# the environment is stale when what built it changed
INPUTS = ("pyproject.toml", "scripts/install.sh")


def _fingerprint() -> str:
    h = hashlib.sha256()
    for name in INPUTS:
        h.update((ROOT / name).read_bytes())
    return h.hexdigest()


def ensure_venv() -> Path:
    stamp = VENV / ".installed"
    python = VENV / "bin" / "python"
    if python.exists() and stamp.exists() and stamp.read_text().strip() == _fingerprint():
        return python
    print(f"[run.py] setting up {VENV.name} (first use, or pyproject.toml / scripts/install.sh changed) ...",
          flush=True)
    subprocess.run(["bash", str(ROOT / "scripts" / "install.sh")], check=True,
                   env={**os.environ, "VENV": str(VENV), "PYTHON": sys.executable})
    stamp.write_text(_fingerprint() + "\n")
    return python


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in ("demo", "test"):
        print(__doc__.strip())
        return 2
    python = ensure_venv()
    env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE"}  # torch's OpenMP threads stall a busy machine otherwise
    if argv[0] == "demo":
        command = [str(python), "-m", "tnr_air.cli", "demo", *argv[1:]]
    else:
        command = [str(python), "-m", "pytest", "-q", *argv[1:]]
    return subprocess.run(command, cwd=ROOT, env=env).returncode


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
