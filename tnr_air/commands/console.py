"""`tnr-air console LOG`: replay a flight log in the pilot console; and the `--console` options of
`tnr-air teach`, `tnr-air repeat` and `tnr-air demo`."""

from __future__ import annotations

import time
from pathlib import Path


def _console_module(*names):
    """Names from tnr_air.console, or a clear exit when its web server library is missing."""
    try:
        import tnr_air.console as console
    except ModuleNotFoundError as exc:
        if exc.name == "aiohttp":
            raise SystemExit("tnr-air: error: the pilot console needs aiohttp: pip install aiohttp") from None
        raise
    return tuple(getattr(console, n) for n in names)


def add_console_args(p) -> None:
    """--console and --console-token on a flight command."""
    p.add_argument("--console", metavar="[HOST:]PORT",
                   help="serve the pilot console (live page with LAND / PILOT TAKES OVER) on this port; host "
                        "defaults to 127.0.0.1; any other address requires a token")
    p.add_argument("--console-token", metavar="TOKEN",
                   help="the console's access token (default: a random one when not bound to 127.0.0.1)")


def open_console(args):
    """A started LiveConsole when --console was given (its URL printed), else None."""
    if not getattr(args, "console", None):
        if getattr(args, "console_token", None):
            raise SystemExit("tnr-air: error: --console-token needs --console [HOST:]PORT")
        return None
    import sys

    ConsoleAccessError, LiveConsole = _console_module("ConsoleAccessError", "LiveConsole")

    try:
        console = LiveConsole(args.console, args.console_token)
        url = console.start()
    except (ConsoleAccessError, OSError, RuntimeError) as exc:
        print(f"tnr-air: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    print(f"pilot console: {url}  (L: land, P: pilot takes over)", flush=True)
    if console.binding.host in ("0.0.0.0", "::"):
        import socket

        other = console.address("/").replace(console.binding.host, socket.gethostname(), 1)
        print(f"  from another computer: {other}", flush=True)
    return console


def register(sub) -> None:
    p = sub.add_parser("console", help="replay a flight log in the pilot console (web page with a time slider)",
                       description="Serves the pilot console showing a flight log written by `tnr-air repeat` or "
                                   "the demo: camera, route from above, estimate, commands, with a time slider. "
                                   "Read only: nothing on the page changes the log, a route or any setting.")
    p.add_argument("log", type=Path, help="flight log (.mcap)")
    p.add_argument("--route", type=Path, help="the route file, to show the matched taught images too")
    p.add_argument("--port", "--console", dest="bind", default="8765", metavar="[HOST:]PORT",
                   help="where to serve (default: 127.0.0.1:8765)")
    p.add_argument("--console-token", metavar="TOKEN",
                   help="access token (default: a random one when not bound to 127.0.0.1)")
    p.set_defaults(func=run)


def run(args) -> int:
    ConsoleAccessError, open_replay = _console_module("ConsoleAccessError", "open_replay")

    if not args.log.is_file():
        raise FileNotFoundError(f"{args.log}: flight log not found")
    if args.route is not None and not args.route.is_file():
        raise FileNotFoundError(f"{args.route}: route file not found")
    try:
        server = open_replay(args.log, args.route, args.bind, args.console_token)
    except (ConsoleAccessError, ValueError) as exc:
        print(f"tnr-air console: error: {exc}")
        return 2
    print(f"replaying {args.log} at {server.url}  (Ctrl-C to stop)", flush=True)
    if server.replay.ended:
        print(f"{args.log}: {server.replay.ended}", flush=True)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
    return 0
