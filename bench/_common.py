"""Shared set-up for the benchmarks: passive OpenMP waiting, a fixed thread count, the machine's description."""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}"


def set_threads(n: int = 2) -> None:
    import torch

    torch.set_num_threads(n)


def time_ms(fn, repeats: int = 20, warmup: int = 3) -> float:
    """Median wall time of fn() in ms."""
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        samples.append((time.perf_counter() - t0) * 1000)
    samples.sort()
    return samples[len(samples) // 2]


class BusyLoad:
    """`n` processes that keep a core busy each, for a reproducible "with load beside it": started on entry,
    ended by their ids on exit, and ending by themselves after `max_s` should this process die first."""

    def __init__(self, n: int, max_s: float = 1800.0):
        self.n, self.max_s = n, max_s
        self.procs: list = []

    def __enter__(self) -> "BusyLoad":
        import subprocess

        spin = f"import time\nend = time.monotonic() + {self.max_s}\nwhile time.monotonic() < end:\n    pass\n"
        self.procs = [subprocess.Popen([sys.executable, "-c", spin]) for _ in range(self.n)]
        return self

    def __exit__(self, *exc) -> None:
        for p in self.procs:
            p.kill()
        for p in self.procs:
            p.wait()


def load_average() -> str:
    """The 1, 5 and 15 minute load averages, as `uptime` prints them."""
    return ", ".join(f"{x:.2f}" for x in os.getloadavg())
