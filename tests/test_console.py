"""The pilot console: access rules over HTTP, the LAND / PILOT TAKES OVER path through the flight loops, and the
page itself in headless Chromium (skipped when /usr/bin/chromium or /usr/bin/chromedriver is missing)."""

from __future__ import annotations

import asyncio
import json
import logging
import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest

aiohttp = pytest.importorskip("aiohttp")

from tnr_air.console import (ConsoleAccessError, LiveConsole, PilotRequest, PilotRequests,  # noqa: E402
                             make_binding, open_replay, parse_bind)
from tnr_air.console.access import BUTTON_HEADER, TOKEN_HEADER  # noqa: E402

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")


# -- a short simulated route ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def short_route(short_taught_route):
    scenario, cfg, route_path, _, _ = short_taught_route
    return scenario, cfg, route_path


class Flight:
    """A simulated repeat on its own thread, shown on `console`."""

    def __init__(self, short_route, console, log_path=None, max_seconds=60.0):
        from tnr_air.vehicles.sim import SimVehicle

        self.scenario, self.cfg, self.route_path = short_route
        self.console = console
        self.vehicle = SimVehicle(self.scenario, start="teach")
        self.log_path = log_path
        self.max_seconds = max_seconds
        self.result = self.telemetry = self.error = None
        self.steps: list = []
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        from tnr_air.repeat import repeat
        from tnr_air.route import RouteMap

        def on_step(info):
            self.steps.append(info)
            self.console.publish(info)

        try:
            with RouteMap.open(self.route_path) as route, self.vehicle:
                self.console.show_route(route)
                self.result = repeat(self.vehicle, self.cfg, route, log_path=self.log_path, on_step=on_step,
                                     max_seconds=self.max_seconds, rng=np.random.default_rng(0),
                                     requests=self.console.requests)
                self.telemetry = self.vehicle.telemetry()
                self.console.ended(self.result.reason)
        except BaseException as exc:  # reported by join()
            self.error = exc

    def start(self) -> "Flight":
        self._thread.start()
        return self

    def join(self, timeout_s: float = 60.0) -> None:
        self._thread.join(timeout_s)
        assert not self._thread.is_alive(), "the repeat did not end"
        if self.error is not None:
            raise self.error

    def wait_steps(self, n: int, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while len(self.steps) < n and self._thread.is_alive() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert len(self.steps) >= n, f"only {len(self.steps)} repeat steps in {timeout_s:.0f} s"


def _run(coro):
    return asyncio.run(coro)


# -- access rules --------------------------------------------------------------------------------------------
def test_bind_spec_and_token_policy():
    assert parse_bind("8765") == ("127.0.0.1", 8765)
    assert parse_bind("0.0.0.0:9000") == ("0.0.0.0", 9000)
    assert parse_bind("[::1]:9000") == ("::1", 9000)
    for bad in ("abc", "127.0.0.1:99999", "example.com:80"):
        with pytest.raises(ConsoleAccessError):
            parse_bind(bad)
    assert make_binding("127.0.0.1", 1).token is None  # local: no token unless one is given
    assert make_binding("127.0.0.1", 1, "given-token").token == "given-token"
    for host in ("0.0.0.0", "127.0.0.2", "192.168.1.5"):
        token = make_binding(host, 1).token
        assert token and len(token) >= 16
        assert token in make_binding(host, 1, token).url
    with pytest.raises(ConsoleAccessError, match="at least 8"):
        make_binding("0.0.0.0", 1, "short")


def test_requests_take_over_supersedes_land():
    r = PilotRequests()
    assert r.pending() is None
    r.request("land")
    assert r.pending() is PilotRequest.LAND
    r.request(PilotRequest.TAKE_OVER)
    r.request("land")
    assert r.pending() is PilotRequest.TAKE_OVER
    r.done(PilotRequest.TAKE_OVER, "hover sent")
    assert r.pending() is None and r.outcomes()[-1].outcome == "hover sent"
    with pytest.raises(ValueError, match="unknown pilot request"):
        r.request("fly-to-the-moon")


def test_non_loopback_needs_the_token_and_buttons_take_post_only(caplog):
    # 127.0.0.2 counts as non-local: the console makes a token (only 127.0.0.x is ever contacted here)
    console = LiveConsole("127.0.0.2:0")
    console.start()
    token = console.binding.token
    assert token and token in console.url

    async def check():
        async with aiohttp.ClientSession() as s:
            async def status(method, path, token_=None, headers=None):
                url = console.address(path, with_token=False) + (f"?token={token_}" if token_ else "")
                async with s.request(method, url, headers=headers or {}) as r:
                    return r.status

            assert await status("GET", "/") == 401
            assert await status("GET", "/", "wrong-token-x") == 401
            assert await status("GET", "/ws") == 401
            assert await status("GET", "/static/console.js") == 401
            assert await status("POST", "/api/land", headers={BUTTON_HEADER: "1"}) == 401
            assert await status("GET", "/", token) == 200
            assert await status("GET", "/static/console.js", token) == 200
            assert await status("GET", "/api/land", token) == 405  # buttons: POST only
            assert await status("POST", "/api/land", token) == 403  # without the console's header
            assert await status("POST", "/api/land", headers={BUTTON_HEADER: "1", "Host": "evil.example:80",
                                                              TOKEN_HEADER: token}) == 403
            assert console.requests.pending() is None
            assert await status("POST", "/api/land", headers={BUTTON_HEADER: "1", TOKEN_HEADER: token}) == 202
            assert console.requests.pending() is PilotRequest.LAND
            # the page cannot change anything else
            assert await status("POST", "/api/config", token, {BUTTON_HEADER: "1"}) == 404
            assert await status("PUT", "/api/land", token, {BUTTON_HEADER: "1"}) == 405

    try:
        with caplog.at_level(logging.WARNING, logger="tnr_air.console.server"):
            _run(check())
    finally:
        console.close()
    refused = [r.getMessage() for r in caplog.records if "refused" in r.getMessage()]
    assert any("/ws" in m and "token" in m for m in refused), refused
    assert any("POST only" in m for m in refused), refused


def test_loopback_console_needs_no_token():
    console = LiveConsole("127.0.0.1:0")
    console.start()

    async def check():
        async with aiohttp.ClientSession() as s:
            async with s.get(console.address("/")) as r:
                assert r.status == 200 and "tnr-air console" in await r.text()
            async with s.ws_connect(console.address("/ws", "ws")) as ws:
                hello = json.loads((await ws.receive(timeout=5)).data)
                assert hello["type"] == "hello" and hello["live"] is True

    try:
        _run(check())
    finally:
        console.close()


def test_cli_has_the_console_options():
    from tnr_air.cli import build_parser

    parser = build_parser()
    for argv in (["teach", "--route", "r.db"], ["repeat", "--route", "r.db"], ["demo"]):
        args = parser.parse_args(argv + ["--console", "0.0.0.0:9000", "--console-token", "a-long-token"])
        assert args.console == "0.0.0.0:9000" and args.console_token == "a-long-token"
    args = parser.parse_args(["console", "flight.mcap", "--port", "9001"])
    assert args.bind == "9001" and args.log == Path("flight.mcap")


# -- the flight loops act on the requests ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def taken_over_flight(short_route, tmp_path_factory):
    """A repeat ended by PILOT TAKES OVER pressed over HTTP after a few steps; it also leaves a flight log."""
    console = LiveConsole("127.0.0.1:0")
    console.start()
    log_path = tmp_path_factory.mktemp("console-log") / "flight.mcap"
    flight = Flight(short_route, console, log_path).start()
    try:
        flight.wait_steps(12)

        async def press():
            async with aiohttp.ClientSession() as s:
                async with s.post(console.address("/api/take_over"), headers={BUTTON_HEADER: "1"}) as r:
                    assert r.status == 202

        _run(press())
        flight.join()
    finally:
        console.close()
    return flight, console.requests.outcomes(), log_path


def test_return_flies_the_route_back_to_its_start(short_route):
    """RETURN pressed over HTTP a few metres along the route: the flight turns back and ends at the route's start."""
    console = LiveConsole("127.0.0.1:0")
    console.start()
    flight = Flight(short_route, console).start()
    try:
        deadline = time.monotonic() + 90
        while not (flight.steps and flight.steps[-1].mode == "tracking" and flight.steps[-1].distance_m > 4.0):
            assert time.monotonic() < deadline and flight._thread.is_alive(), "the repeat did not get 4 m along"
            time.sleep(0.05)
        pressed_at = len(flight.steps)

        async def press():
            async with aiohttp.ClientSession() as s:
                async with s.post(console.address("/api/return"), headers={BUTTON_HEADER: "1"}) as r:
                    assert r.status == 202 and (await r.json())["pending"] == "return"

        _run(press())
        flight.join()
    finally:
        console.close()
    result, steps = flight.result, flight.steps
    assert result.completed and result.reverse and result.reason == "end of the route"
    assert result.turned_back_at_step >= pressed_at - 1
    assert [o.request for o in console.requests.outcomes()] == [PilotRequest.RETURN]
    assert "turning back" in console.requests.outcomes()[0].outcome
    back = [i for i in steps[result.turned_back_at_step + 1:] if i.action == "fly"]
    assert back and all(i.reverse for i in back) and np.mean([i.command.forward_m_s < 0 for i in back]) > 0.9
    assert steps[-1].distance_m < 1.0
    x, y = flight.vehicle.true_pose.position[:2]
    assert math.hypot(x, y) < 1.0  # the taught route starts at the origin


def test_the_console_state_says_which_view_matched():
    """The state the page reads names the view of the node that matched (0: taught) and what learning did."""
    from tnr_air.repeat import StepInfo
    from tnr_air.values import VelocityCommand

    console = LiveConsole("127.0.0.1:0")

    def state(**kw):
        console.publish(StepInfo(1.0, "tracking", 3.0, 0.9, 4, 2.5, 10.0, 1.0, VelocityCommand.zero(), "fly", [],
                                 False, 3, {}, **kw))
        return json.loads(json.dumps(console.snapshot()[1]))  # as sent: JSON-safe

    s = state()
    assert (s["experience"], s["learned"], s["learned_experience"]) == (0, None, None)
    s = state(experience=7, learned="matched", learned_experience=7)
    assert (s["node"], s["experience"], s["learned"], s["learned_experience"]) == (4, 7, "matched", 7)
    # a replayed flight log shows the same fields
    from tnr_air.console.replay import record_state

    record = StepInfo(1.0, "tracking", 3.0, 0.9, 4, 2.5, 10.0, 1.0, VelocityCommand.zero(), "fly", [], False, 3,
                      {}, experience=7, learned="added", learned_experience=9).record()
    r = record_state(json.loads(json.dumps(record)))
    assert (r["experience"], r["learned"], r["learned_experience"]) == (7, "added", 9)
    assert record_state({})["experience"] == 0  # a log from before experiences


def test_requests_rank_take_over_then_land_then_return():
    r = PilotRequests()
    assert r.request("return") is PilotRequest.RETURN
    assert r.request("land") is PilotRequest.LAND  # landing supersedes returning
    assert r.request("return") is PilotRequest.LAND  # and is not undone by it
    r.done("land", "landed")
    assert r.pending() is None


def test_console_request_joins_the_safety_decision_most_severe_wins():
    from tnr_air.control.safety import SafetyAction, SafetyDecision
    from tnr_air.repeat import _with_request
    from tnr_air.values import VelocityCommand

    fly = SafetyDecision(VelocityCommand(1.0, 0, 0, 0.1), SafetyAction.FLY, [])
    landed, applied = _with_request(fly, PilotRequest.LAND)
    assert applied and landed.action is SafetyAction.LAND and landed.command == VelocityCommand.zero()
    assert landed.reasons == ["console: land"]
    pilot = SafetyDecision(VelocityCommand.zero(), SafetyAction.PILOT, ["pilot override"])
    assert _with_request(pilot, PilotRequest.LAND) == (pilot, False)  # the RC pilot already has it
    hand_back = SafetyDecision(VelocityCommand.zero(), SafetyAction.HAND_BACK, ["low battery"])
    assert _with_request(hand_back, PilotRequest.LAND) == (hand_back, False)
    taken, applied = _with_request(hand_back, PilotRequest.TAKE_OVER)
    assert applied and taken.action is SafetyAction.PILOT and "low battery" in taken.reasons


def test_take_over_hovers_and_stops_commanding_without_landing(taken_over_flight):
    flight, outcomes, _ = taken_over_flight
    assert "console: pilot takes over" in flight.result.reason
    assert not flight.result.completed
    assert flight.steps[-1].action == "pilot"
    assert flight.telemetry.flying, "a take-over must not land"
    assert [o.request for o in outcomes] == [PilotRequest.TAKE_OVER]
    assert "stopped commanding" in outcomes[0].outcome


def test_teach_lands_on_console_request(short_route, tmp_path):
    from tnr_air.route import RouteMap
    from tnr_air.teach import ScriptedPilot, teach
    from tnr_air.vehicles.sim import SimVehicle

    scenario, cfg, _ = short_route
    console = LiveConsole("127.0.0.1:0")
    console.start()
    vehicle = SimVehicle(scenario, start="teach")
    on_status, on_node = console.teach_callbacks(vehicle)
    seen = []

    def node(index, frame):
        on_node(index, frame)
        if index == 2:
            console.requests.request("land")  # as the LAND button does

    def status(s):
        on_status(s)
        _, state, images = console.snapshot()
        seen.append((state["phase"], state["teach"]["nodes"], sorted(images)))

    try:
        console.set_phase("teach")
        with vehicle:
            result = teach(vehicle, cfg, tmp_path / "r.db", ScriptedPilot(scenario.pilot()), on_status=status,
                           on_node=node, requests=console.requests)
    finally:
        console.close()
    assert result.reason == "console: land" and result.completed
    assert not vehicle.telemetry().flying and vehicle.telemetry().altitude_m < 0.05
    assert console.requests.outcomes()[0].outcome.startswith("landed")
    assert seen[-1][0] == "teach" and seen[-1][1] >= 3 and 3 in seen[-1][2]  # node count, last captured image
    with RouteMap.open(tmp_path / "r.db") as route:
        assert len(route) >= 3


# -- the page in a real browser ----------------------------------------------------------------------------------
@pytest.fixture
def browser():
    if not (CHROMIUM.exists() and CHROMEDRIVER.exists()):
        pytest.skip("headless Chromium not installed (apt-get install chromium chromium-driver)")
    webdriver = pytest.importorskip("selenium.webdriver")
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                "--window-size=1600,1100", "--no-proxy-server"):
        options.add_argument(arg)
    driver = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=options)
    driver.set_page_load_timeout(20)
    yield driver
    driver.quit()


def _wait(driver, predicate, timeout_s: float, what: str):
    from selenium.webdriver.support.ui import WebDriverWait

    try:
        return WebDriverWait(driver, timeout_s, poll_frequency=0.1).until(lambda d: predicate(d))
    except Exception:
        raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}; page says: "
                             f"{driver.execute_script('return JSON.stringify(document.body.dataset)')}") from None


def _data(driver, key):
    return driver.execute_script(f"return document.body.dataset.{key} || null")


def test_browser_live_repeat_then_land(short_route, browser, tmp_path):
    from selenium.webdriver.common.by import By

    console = LiveConsole("127.0.0.1:0")
    console.start()
    flight = Flight(short_route, console, tmp_path / "flight.mcap").start()
    try:
        browser.get(console.url)
        _wait(browser, lambda d: _data(d, "phase") == "repeat", 30, "the repeat phase")
        _wait(browser, lambda d: int(_data(d, "frames") or 0) >= 3, 40, "camera frames")
        first = float(_wait(browser, lambda d: _data(d, "distance"), 10, "an estimate"))
        _wait(browser, lambda d: abs(float(_data(d, "distance") or first) - first) > 0.05, 40,
              "the estimate to move")
        # far enough along that the flight back lasts (it ends within safety.end_margin_m of the start)
        _wait(browser, lambda d: float(_data(d, "distance") or 0.0) > 2.5, 40, "the vehicle 2.5 m along")
        browser.save_screenshot(str(tmp_path / "console-repeat.png"))
        assert browser.find_element(By.ID, "lateral").text not in ("", "-")  # the offset from the path
        assert not browser.find_element(By.ID, "return").get_attribute("disabled")
        browser.find_element(By.ID, "return").click()
        _wait(browser, lambda d: _data(d, "reverse") == "1", 40, "the flight turning back")
        assert browser.find_element(By.ID, "direction").text == "back to the start"
        assert not browser.find_element(By.ID, "land").get_attribute("disabled")
        browser.find_element(By.ID, "land").click()
        _wait(browser, lambda d: _data(d, "outcome") == "land", 40, "the LAND confirmation")
        banner = browser.find_element(By.ID, "banner").text
        browser.save_screenshot(str(tmp_path / "console-landed.png"))
        flight.join()
    finally:
        console.close()
    assert "LAND done" in banner and "landed" in banner
    assert "console: land" in flight.result.reason and flight.result.reverse
    assert not flight.telemetry.flying and abs(flight.telemetry.altitude_m) < 0.05
    assert (tmp_path / "console-repeat.png").stat().st_size > 10_000


def test_browser_replay_slider_moves_the_view(taken_over_flight, short_route, browser, tmp_path):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    _, _, log_path = taken_over_flight
    server = open_replay(log_path, short_route[2], "127.0.0.1:0")
    try:
        browser.get(server.url)
        _wait(browser, lambda d: _data(d, "step") == "0", 20, "the first step")
        label0 = browser.find_element(By.ID, "slider-label").text
        slider = browser.find_element(By.ID, "slider")
        slider.send_keys(Keys.END)
        last = int(slider.get_attribute("max"))
        assert last >= 10
        _wait(browser, lambda d: _data(d, "step") == str(last), 10, "the slider's last step")
        assert browser.find_element(By.ID, "slider-label").text != label0
        assert browser.find_element(By.ID, "land").get_attribute("disabled")  # nothing to command in a replay
        browser.save_screenshot(str(tmp_path / "console-replay.png"))
    finally:
        server.close()
