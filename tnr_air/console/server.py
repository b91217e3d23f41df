"""The console's web server: aiohttp on its own thread and event loop.

Routes (all behind the access rules of `access.py`):
    GET  /                 the page (static/index.html); /static/* its script and style
    GET  /ws               WebSocket push channel: a "hello" (phase, route), then updates
    GET  /route/image/{i}  a taught node's image as stored (JPEG)
    GET  /replay/log       replay only: the flight log's steps and route (JSON)
    GET  /replay/image/{k} replay only: the k-th camera image of the log (JPEG)
    POST /api/land, /api/take_over, /api/return   the buttons (answer 202: filed; the outcome comes over /ws)

The flight loop never waits for the server nor makes a system call for it: it only overwrites a latest-value
slot, and the server looks at the slot's version every POLL_S while a page is connected. (Waking the server
from the loop would cost the loop a system call, and with it a wait for the GIL of up to the interpreter's
switch interval.)

Flow control on /ws: the server sends one update (a JSON text message, then the binary images that changed)
and sends the next only after the page answers "ready", always built from the newest state. A slow browser
gets fewer updates, never a queue, and a camera frame is JPEG-encoded only when some client is ready for it
(once, shared by all clients).
"""

from __future__ import annotations

import asyncio
import json
import logging
import struct
import threading
from pathlib import Path
from typing import Optional, Protocol

import cv2
import numpy as np
from aiohttp import WSMsgType, web

from tnr_air.console.access import BUTTON_HEADER, Binding, host_ok, request_token, token_ok
from tnr_air.console.requests import PilotRequest, PilotRequests

log = logging.getLogger(__name__)

STATIC = Path(__file__).with_name("static")
# binary WebSocket messages: 1 byte kind, 4 bytes little-endian sequence number, then the JPEG
IMAGE_CAMERA, IMAGE_TAUGHT, IMAGE_CAPTURED = 1, 2, 3
JPEG_QUALITY = 80
POLL_S = 0.004  # how often the server looks for a new state while a page is connected


class ConsoleSource(Protocol):
    """What the server shows: a live flight (LiveConsole) or a flight log (LogReplay)."""

    def hello(self) -> dict: ...

    def version(self) -> int:
        """Grows with every change (cheap: read every POLL_S)."""

    def snapshot(self) -> tuple[int, Optional[dict], dict]:
        """(version, state, images): images maps an image kind to (seq, RGB array or JPEG bytes, or None for
        a taught node's image that the server reads from the route)."""

    def route_path(self) -> Optional[Path]: ...

    def set_frame_wanted(self, wanted: bool) -> None: ...


class JpegCache:
    """One encoding per (kind, seq), shared by every client."""

    def __init__(self):
        self._lock = threading.Lock()  # encodings run on executor threads, one client's may meet another's
        self._key = {}
        self._data = {}

    def get(self, kind: int, seq: int, image) -> bytes:
        with self._lock:
            return self._get(kind, seq, image)

    def _get(self, kind: int, seq: int, image) -> bytes:
        if self._key.get(kind) != seq:
            if isinstance(image, (bytes, bytearray)):
                data = bytes(image)
            else:
                ok, buf = cv2.imencode(".jpg", cv2.cvtColor(np.asarray(image), cv2.COLOR_RGB2BGR),
                                       [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
                if not ok:
                    raise ValueError(f"JPEG encoding failed for an image of shape {np.shape(image)}")
                data = buf.tobytes()
            self._key[kind], self._data[kind] = seq, data
        return self._data[kind]


class ConsoleServer:
    def __init__(self, binding: Binding, source: ConsoleSource, requests: Optional[PilotRequests] = None,
                 replay=None):
        self.binding = binding
        self.source = source
        self.requests = requests
        self.replay = replay  # LogReplay for `tnr-air console LOG`, else None
        self.port = binding.port
        self._thread: Optional[threading.Thread] = None
        self._loop: Optional[asyncio.AbstractEventLoop] = None
        self._runner: Optional[web.AppRunner] = None
        self._changed: Optional[asyncio.Event] = None
        self._clients = 0
        self._ready_clients = 0
        self._sent: dict[int, tuple] = {}  # per page: the (version, outcome count) it was last sent
        self._jpegs = JpegCache()
        self._route = None  # RouteMap opened in the server thread (SQLite connections stay in their thread)
        self._started = threading.Event()
        self._start_error: Optional[BaseException] = None
        self._stop: Optional[asyncio.Event] = None

    # -- lifetime (called from the flight's thread) --------------------------------------------------------------
    def start(self, timeout_s: float = 10.0) -> str:
        self._thread = threading.Thread(target=self._run, name="tnr-air-console", daemon=True)
        self._thread.start()
        if not self._started.wait(timeout_s):
            raise RuntimeError(f"console: the web server did not start within {timeout_s:.0f} s")
        if self._start_error is not None:
            raise OSError(f"console: cannot serve on {self.binding.host}:{self.binding.port}: "
                          f"{self._start_error}") from self._start_error
        return self.url

    @property
    def url(self) -> str:
        return self.address("/")

    def address(self, path: str = "/", scheme: str = "http", with_token: bool = True) -> str:
        """An address on the running server (the real port when it was started on port 0)."""
        return Binding(self.binding.host, self.port, self.binding.token).address(path, scheme, with_token)

    def close(self, linger_s: float = 0.0) -> None:
        """Stop serving; with `linger_s`, first give connected pages up to that long to receive the newest
        state (the confirmation of a LAND that ended the flight, say)."""
        import time

        deadline = time.monotonic() + linger_s
        while time.monotonic() < deadline and self._pages_behind():
            time.sleep(0.05)
        if self._loop is not None and self._stop is not None and self._thread is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
            self._thread.join(timeout=5.0)

    # -- server thread -----------------------------------------------------------------------------------------
    def _run(self) -> None:
        loop = asyncio.new_event_loop()
        asyncio.set_event_loop(loop)
        self._loop = loop
        try:
            loop.run_until_complete(self._serve())
        except BaseException as exc:  # reported by start()
            self._start_error = exc
            self._started.set()
        finally:
            if self._route is not None:
                self._route.close()
            loop.close()

    async def _serve(self) -> None:
        self._changed = asyncio.Event()
        self._stop = asyncio.Event()
        app = web.Application(middlewares=[self._guard])
        app.add_routes([web.get("/", self._page), web.get("/static/{name}", self._static),
                        web.get("/ws", self._ws), web.get("/route/image/{index}", self._route_image),
                        web.get("/replay/log", self._replay_log), web.get("/replay/image/{index}", self._replay_image),
                        web.post("/api/{request}", self._button)])
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.binding.host, self.binding.port)
        await site.start()
        if self._runner.addresses:
            self.port = self._runner.addresses[0][1]  # port 0: the one the system chose
        self._started.set()
        watcher = asyncio.create_task(self._watch())
        await self._stop.wait()
        watcher.cancel()
        await self._runner.cleanup()

    def _pages_behind(self) -> bool:
        now = (self.source.version(), len(self.requests.outcomes()) if self.requests is not None else 0)
        return any(sent != now for sent in list(self._sent.values()))

    async def _watch(self) -> None:
        """Wake the push tasks when the source or the request outcomes changed."""
        seen = None
        while True:
            await asyncio.sleep(POLL_S if self._clients else 0.1)
            now = (self.source.version(), len(self.requests.outcomes()) if self.requests is not None else 0)
            if now != seen:
                seen = now
                self._wake()

    def _wake(self) -> None:
        changed, self._changed = self._changed, asyncio.Event()
        changed.set()

    @web.middleware
    async def _guard(self, request: web.Request, handler):
        peer = request.remote
        if not token_ok(self.binding.token, request_token(request)):
            log.warning("console: refused %s %s from %s: missing or wrong token", request.method, request.path, peer)
            return web.Response(status=401, text="401: this console needs its access token (?token=...)\n")
        if not host_ok(self.binding, request.headers.get("Host")):
            log.warning("console: refused %s %s from %s: Host %r is not the console's address",
                        request.method, request.path, peer, request.headers.get("Host"))
            return web.Response(status=403, text="403: wrong Host header\n")
        if request.path.startswith("/api/"):
            if request.method != "POST":
                log.warning("console: refused %s %s from %s: buttons take POST only", request.method,
                            request.path, peer)
                return web.Response(status=405, text="405: POST only\n", headers={"Allow": "POST"})
            if request.headers.get(BUTTON_HEADER) != "1":
                log.warning("console: refused POST %s from %s: no %s header", request.path, peer, BUTTON_HEADER)
                return web.Response(status=403, text=f"403: the {BUTTON_HEADER} header is missing\n")
        try:
            response = await handler(request)
        except web.HTTPMethodNotAllowed:
            log.warning("console: refused %s %s from %s: method not allowed", request.method, request.path, peer)
            raise
        response.headers.setdefault("Cache-Control", "no-store")
        response.headers.setdefault("X-Content-Type-Options", "nosniff")
        response.headers.setdefault("Referrer-Policy", "no-referrer")  # the token stays out of Referer
        return response

    async def _page(self, request: web.Request) -> web.Response:
        return web.FileResponse(STATIC / "index.html", headers={
            "Content-Security-Policy": "default-src 'self'; img-src 'self' blob:; connect-src 'self'; "
                                       "frame-ancestors 'none'"})

    async def _static(self, request: web.Request) -> web.StreamResponse:
        name = request.match_info["name"]
        if name not in ("console.js", "console.css"):
            raise web.HTTPNotFound()
        return web.FileResponse(STATIC / name)

    async def _button(self, request: web.Request) -> web.Response:
        name = request.match_info["request"]
        try:
            kind = PilotRequest(name)
        except ValueError:
            raise web.HTTPNotFound(text=f"no such request {name!r}") from None
        if self.requests is None:
            return web.json_response({"ok": False, "error": "nothing is flying (replay)"}, status=409)
        filed = self.requests.request(kind)
        log.warning("console: %s requested from %s", kind.value, request.remote)
        self._wake()
        return web.json_response({"ok": True, "pending": filed.value}, status=202)

    def _taught_jpeg(self, index: int) -> Optional[bytes]:
        """A node's stored image, or None (no route, no such node, a damaged row: the page shows none)."""
        from tnr_air.route import RouteError, RouteMap

        path = self.source.route_path()
        if path is None:
            return None
        try:
            if self._route is None or self._route.path != path:
                self._route = RouteMap.open(path)
            return self._route.image_jpeg(index)
        except (RouteError, ValueError, LookupError, OSError) as exc:
            log.debug("console: no image for node %s: %s", index, exc)
            return None

    async def _route_image(self, request: web.Request) -> web.Response:
        try:
            data = self._taught_jpeg(int(request.match_info["index"]))
        except ValueError:
            data = None
        if data is None:
            raise web.HTTPNotFound(text="no such node image")
        return web.Response(body=data, content_type="image/jpeg")

    async def _replay_log(self, request: web.Request) -> web.Response:
        if self.replay is None:
            raise web.HTTPNotFound(text="not replaying a log")
        return web.Response(text=self.replay.json_text, content_type="application/json")

    async def _replay_image(self, request: web.Request) -> web.Response:
        if self.replay is None:
            raise web.HTTPNotFound(text="not replaying a log")
        try:
            data = self.replay.image(int(request.match_info["index"]))
        except (ValueError, IndexError):
            raise web.HTTPNotFound(text="no such image") from None
        return web.Response(body=data, content_type="image/jpeg")

    async def _ws(self, request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=20.0, max_msg_size=64 * 1024)
        await ws.prepare(request)
        ready = asyncio.Event()  # set while the page waits for an update
        ready.set()
        self._set_ready(+1)
        pusher = asyncio.create_task(self._push(ws, ready))
        self._clients += 1
        try:
            async for msg in ws:
                if msg.type == WSMsgType.TEXT and msg.data == "ready" and not ready.is_set():
                    ready.set()
                    self._set_ready(+1)
        finally:
            self._sent.pop(id(ws), None)
            self._clients -= 1
            pusher.cancel()
            if ready.is_set():
                self._set_ready(-1)
        return ws

    def _set_ready(self, delta: int) -> None:
        # the live source fetches teach-time camera frames only while some page waits for one
        self._ready_clients = max(0, self._ready_clients + delta)
        self.source.set_frame_wanted(self._ready_clients > 0)

    async def _push(self, ws: web.WebSocketResponse, ready: asyncio.Event) -> None:
        await ws.send_str(json.dumps({"type": "hello", **self.source.hello()}))
        sent_version, sent_images = -1, {}
        sent_outcomes = 0
        sent_hello = None
        while not ws.closed:
            await ready.wait()
            hello = self.source.hello()
            key = (hello["phase"], id(hello["route"]))
            if key != sent_hello:  # a new phase or route: the page sets up again
                if sent_hello is not None:
                    await ws.send_str(json.dumps({"type": "hello", **hello}))
                sent_hello = key
            version, state, images = self.source.snapshot()
            outcomes = self.requests.outcomes() if self.requests is not None else []
            if version == sent_version and len(outcomes) == sent_outcomes:
                changed = self._changed
                await changed.wait()
                continue
            ready.clear()
            self._set_ready(-1)
            fresh = {kind: seq_image for kind, seq_image in images.items() if sent_images.get(kind) != seq_image[0]}
            blobs = []
            for kind, (seq, image) in fresh.items():
                if image is None:  # a taught node's image, as stored in the route (already a JPEG)
                    image = self._taught_jpeg(seq)
                    if image is None:
                        continue
                data = await asyncio.get_running_loop().run_in_executor(None, self._jpegs.get, kind, seq, image)
                blobs.append(struct.pack("<BI", kind, seq & 0xFFFFFFFF) + data)
                sent_images[kind] = seq
            message = {"type": "state", "version": version, "state": state,
                       "pending": (self.requests.pending().value if self.requests is not None
                                   and self.requests.pending() is not None else None),
                       "outcomes": [{"request": o.request.value, "outcome": o.outcome, "wall_s": o.wall_s}
                                    for o in outcomes],
                       "images": sorted(fresh)}
            await ws.send_str(json.dumps(message, separators=(",", ":")))
            for blob in blobs:
                await ws.send_bytes(blob)
            sent_version, sent_outcomes = version, len(outcomes)
            self._sent[id(ws)] = (version, sent_outcomes)
