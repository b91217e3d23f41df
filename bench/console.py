"""The pilot console's speed: camera frames per second reaching a client, capture-to-display delay, and what
the console costs the control loop per step.

    python bench/console.py [--seconds 8] [--rate 30]

A loop thread publishes repeat steps (640 x 480 simulator images, 1000 particles) at --rate Hz, as the repeat
loop's on_step does, and times each `publish()`. Each step also does a fixed piece of work (Python and numpy,
like a control step); its time against the same loop without a console is what the console's server thread
takes from the loop (the GIL it holds for JSON and WebSocket frames), beyond publish() itself.
Clients on loopback, each in its own process: aiohttp's WebSocket client (decodes each JPEG, as a page draws
it), a slow client (200 ms per frame: frames must be dropped, not queued), and headless Chromium showing the
real page (when /usr/bin/chromium and /usr/bin/chromedriver are installed). Delay: from the loop handing the
frame to the console to the client having decoded it (the page: drawn it).
"""

import argparse
import asyncio
import json
import multiprocessing
import threading
import time
from pathlib import Path

import _common
import cv2
import numpy as np

from tnr_air.console import LiveConsole
from tnr_air.repeat import StepInfo
from tnr_air.table import format_table
from tnr_air.values import VelocityCommand

WIDTH, HEIGHT = 640, 480


def sim_frames(n: int = 12) -> list[np.ndarray]:
    """Simulator images along the default route, at 640 x 480."""
    from tnr_air.sim.scenario import load_scenario
    from tnr_air.values import Pose
    from tnr_air.vehicles.sim import SimVehicle

    scenario = load_scenario("default")
    vehicle = SimVehicle(scenario, start="teach")
    vehicle.connect()
    p = vehicle.true_pose
    frames = []
    for i in range(n):
        pose = Pose(p.x_m + 0.4 * i, p.y_m, p.z_m - 1.5, p.yaw_rad)
        frames.append(cv2.resize(vehicle.render(pose), (WIDTH, HEIGHT), interpolation=cv2.INTER_LINEAR))
    vehicle.close()
    return frames


def work() -> float:
    """A stand-in for a control step's own computing: a few ms of Python (holding the GIL, as the loop's
    Python parts do) and numpy."""
    a = np.linspace(0.0, 1.0, 20000)
    total = float(np.tanh(a).sum())
    for v in range(200000):
        total += v * 1e-9
    return total


class Loop:
    """Publishes steps at `rate_hz` on its own thread; records the cost of each publish()."""

    def __init__(self, console, frames, rate_hz: float, seconds: float):
        self.console, self.frames, self.period, self.seconds = console, frames, 1.0 / rate_hz, seconds
        self.stop = threading.Event()  # ends the loop before `seconds` are up
        self.costs_ms: list[float] = []
        self.work_ms: list[float] = []
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.rng = np.random.default_rng(0)

    def run(self) -> None:
        t0 = time.monotonic()
        i = 0
        while time.monotonic() - t0 < self.seconds and not self.stop.is_set():
            frame = self.frames[i % len(self.frames)].copy()  # a new image each step, as a camera gives
            cv2.putText(frame, str(i), (20, 40), cv2.FONT_HERSHEY_SIMPLEX, 1.2, (255, 255, 255), 2)
            info = StepInfo(i * self.period, "tracking", 0.1 * i, 0.9, i % 10, 0.5, 3.0, -1.0,
                            VelocityCommand(0.5, 0.0, -0.1, 0.05), "fly", [], False, 5, {}, 80.0, 1.5, True,
                            self.rng.uniform(0, 20, 1000), (0.1 * i, 0.0, -1.5, 0.0), frame)
            start = time.perf_counter()
            work()
            mid = time.perf_counter()
            if self.console is not None:
                self.console.publish(info)
            self.work_ms.append(1e3 * (mid - start))
            self.costs_ms.append(1e3 * (time.perf_counter() - mid))
            i += 1
            time.sleep(max(0.0, t0 + i * self.period - time.monotonic()))


async def ws_client(url: str, seconds: float, work_s: float = 0.0) -> dict:
    import aiohttp

    delays, frames = [], 0
    async with aiohttp.ClientSession() as s:
        async with s.ws_connect(url, max_msg_size=0) as ws:
            t_end = time.monotonic() + seconds
            t_first = None
            state, waiting = None, 0
            while time.monotonic() < t_end:
                try:
                    msg = await ws.receive(timeout=max(0.1, t_end - time.monotonic()))
                except asyncio.TimeoutError:
                    break
                if msg.type == aiohttp.WSMsgType.TEXT:
                    data = json.loads(msg.data)
                    if data["type"] != "state":
                        continue
                    state, waiting = data["state"], len(data["images"])
                elif msg.type == aiohttp.WSMsgType.BINARY:
                    waiting -= 1
                    if msg.data[0] == 1:  # the camera
                        image = cv2.imdecode(np.frombuffer(msg.data[5:], np.uint8), cv2.IMREAD_COLOR)
                        if image is None or image.shape[:2] != (HEIGHT, WIDTH):
                            raise RuntimeError("the console sent a camera frame that does not decode to 640x480")
                        delays.append(1e3 * (time.time() - state["wall_s"]))
                        frames += 1
                        t_first = t_first or time.monotonic()
                else:
                    break
                if waiting <= 0 and state is not None:
                    if work_s:
                        await asyncio.sleep(work_s)
                    await ws.send_str("ready")
            span = time.monotonic() - (t_first or time.monotonic())
    return {"fps": (frames - 1) / span if frames > 1 and span > 0 else 0.0, "delays": delays}


def browser_client(url: str, seconds: float):
    chromium, driver_path = Path("/usr/bin/chromium"), Path("/usr/bin/chromedriver")
    if not (chromium.exists() and driver_path.exists()):
        return None
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = str(chromium)
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                "--window-size=1600,1100", "--no-proxy-server"):
        options.add_argument(arg)
    driver = webdriver.Chrome(service=Service(str(driver_path)), options=options)
    try:
        driver.get(url)
        t_load = time.monotonic() + 30.0
        while int(driver.execute_script("return document.body.dataset.frames || 0")) < 5 and time.monotonic() < t_load:
            time.sleep(0.1)  # page load and the first frames
        delays, t0 = [], time.monotonic()
        t_end = t0 + seconds
        frames0 = int(driver.execute_script("return document.body.dataset.frames || 0"))
        while time.monotonic() < t_end:
            d = driver.execute_script("return document.body.dataset.delayMs || null")
            if d is not None:
                delays.append(float(d))
            time.sleep(0.1)
        frames = int(driver.execute_script("return document.body.dataset.frames || 0")) - frames0
        fps = frames / (time.monotonic() - t0)
    finally:
        driver.quit()
    return {"fps": fps, "delays": delays}


def _client_process(kind: str, url_ws: str, url_page: str, seconds: float, out) -> None:
    try:
        if kind == "browser":
            out.put(browser_client(url_page, seconds))
        else:
            out.put(asyncio.run(ws_client(url_ws, seconds, 0.2 if kind == "slow" else 0.0)))
    except Exception as exc:  # reported by the parent
        out.put({"error": repr(exc)})


def baseline_work_ms(frames, rate_hz: float, seconds: float) -> float:
    loop = Loop(None, frames, rate_hz, seconds)
    loop.run()
    return float(np.median(loop.work_ms))


def run_case(name: str, kind: str, frames, rate_hz: float, seconds: float, base_work_ms: float):
    console = LiveConsole("127.0.0.1:0")
    console.start()
    ctx = multiprocessing.get_context("spawn")
    out = ctx.Queue()
    proc = ctx.Process(target=_client_process, args=(kind, console.address("/ws", "ws"), console.url, seconds, out))
    proc.start()
    loop = Loop(console, frames, rate_hz, seconds + 60.0)  # until the client (its own process) has measured
    loop.thread.start()
    try:
        result = out.get(timeout=seconds + 60)
    finally:
        loop.stop.set()
        proc.join(10)
        loop.thread.join()
        console.close()
    if result is None:
        return None
    if "error" in result:
        raise RuntimeError(f"{name}: {result['error']}")
    delays = np.array(result["delays"] or [np.nan])
    costs = np.array(loop.costs_ms)
    return {"client": name, "fps": result["fps"], "delay_med": float(np.nanmedian(delays)),
            "delay_p95": float(np.nanpercentile(delays, 95)), "cost_mean": float(costs.mean()),
            "cost_p99": float(np.percentile(costs, 99)), "cost_max": float(costs.max()),
            "slowdown": float(np.median(loop.work_ms)) - base_work_ms}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=8.0, help="per client (default 8)")
    ap.add_argument("--rate", type=float, default=30.0, help="loop steps (camera frames) per second (default 30)")
    args = ap.parse_args()
    frames = sim_frames()
    base = baseline_work_ms(frames, args.rate, args.seconds)
    rows = []
    cases = [("aiohttp WebSocket client", "ws"), ("slow client (200 ms per frame)", "slow"),
             ("headless Chromium (the page)", "browser")]
    for name, kind in cases:
        row = run_case(name, kind, frames, args.rate, args.seconds, base)
        if row is None:
            print(f"{name}: skipped (not installed)")
            continue
        rows.append(row)
    print(f"\nconsole on loopback, {WIDTH}x{HEIGHT} frames published at {args.rate:.0f} Hz; {_common.machine()}\n")
    print(format_table(rows, [("client", "client", None), ("fps", "frames/s", ".1f"),
                              ("delay_med", "delay median ms", ".0f"), ("delay_p95", "delay p95 ms", ".0f"),
                              ("cost_mean", "publish mean ms", ".3f"), ("cost_p99", "publish p99 ms", ".3f"),
                              ("cost_max", "publish max ms", ".2f"),
                              ("slowdown", "step slower by ms", "+.2f")]))
    print(f"(the step's own work takes {base:.1f} ms without a console)")
    print("\ntargets: >= 15 frames/s, delay <= 150 ms, loop cost <= 5 ms per step")


if __name__ == "__main__":
    main()
