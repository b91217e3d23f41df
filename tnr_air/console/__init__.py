"""The pilot console: a live web page for teach and repeat (camera, taught image, route map, commands, LAND and
PILOT TAKES OVER buttons), and a replay of flight logs. Served by tnr-air itself (aiohttp), no internet needed.

Modules: access (bind address, token, request rules), requests (button requests to the flight loop), slot
(latest-value handover), live (the loop's side), replay (flight logs), server (HTTP and WebSocket).
"""

from tnr_air.console.access import Binding, ConsoleAccessError, make_binding, parse_bind
from tnr_air.console.live import LiveConsole
from tnr_air.console.requests import PilotRequest, PilotRequests

__all__ = ["Binding", "ConsoleAccessError", "LiveConsole", "PilotRequest", "PilotRequests", "make_binding",
           "parse_bind", "open_replay"]


def open_replay(log_path, route_path=None, bind="8765", token=None):
    """A started console server showing a flight log; returns the server (its .url, .close())."""
    from tnr_air.console.replay import LogReplay
    from tnr_air.console.server import ConsoleServer

    replay = LogReplay(log_path, route_path)
    server = ConsoleServer(make_binding(*parse_bind(bind), token), replay, None, replay=replay)
    server.start()
    return server
