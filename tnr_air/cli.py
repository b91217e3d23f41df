"""The `tnr-air` command. Each subcommand lives in its own module under tnr_air/commands and registers itself."""

from __future__ import annotations

import os

# torch's OpenMP threads busy-wait by default and stall a busy 2-core machine; this must precede `import torch`.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import importlib  # noqa: E402
import logging  # noqa: E402
import sys  # noqa: E402

from tnr_air import __version__  # noqa: E402

# module names under tnr_air.commands; each has `register(subparsers)` that sets `func` on its parser
COMMANDS = ["demo", "fly", "eval", "route", "dataset", "vehicle", "console"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tnr-air",
        description="Visual teach-and-repeat for drones: teach a route once, fly it again from what the camera sees.",
    )
    parser.add_argument("--version", action="version", version=f"tnr-air {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more logging: -v adds tnr-air's debug messages and other libraries' INFO messages, "
                             "-vv everything")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            mod = importlib.import_module(f"tnr_air.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name and exc.name.startswith("tnr_air.commands"):
                continue
            raise
        mod.register(sub)
    return parser


# the loggers of tnr-air's own packages; every other logger belongs to a library
OWN_LOGGERS = ("tnr_air", "ground", "__main__")


def setup_logging(verbosity: int) -> None:
    """tnr-air's own messages from INFO on; other libraries' only from WARNING on (faiss's loader, for one,
    reports at INFO the optional builds it did not find, which reads as an error), unless asked: -v shows
    tnr-air's DEBUG and the libraries' INFO messages, -vv everything."""
    logging.basicConfig(level=(logging.WARNING, logging.INFO, logging.DEBUG)[min(verbosity, 2)],
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    for name in OWN_LOGGERS:
        logging.getLogger(name).setLevel(logging.DEBUG if verbosity else logging.INFO)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging(args.verbose)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    from tnr_air.config import ConfigError
    from tnr_air.eval.datasets import DatasetError
    from tnr_air.exit_codes import Exit, for_signal
    from tnr_air.features import FeatureError
    from tnr_air.flightlog import FlightLogError
    from tnr_air.route import RouteError
    from tnr_air.signals import signal_number, stop_on_signals
    from tnr_air.vehicles.base import VehicleError

    stop_on_signals()  # SIGTERM and SIGHUP land as Ctrl-C does
    try:
        return int(args.func(args) or 0)
    except VehicleError as exc:
        print(f"tnr-air: vehicle error: {exc}", file=sys.stderr)
        return Exit.VEHICLE
    except (ConfigError, FeatureError, DatasetError, RouteError, FlightLogError, FileNotFoundError,
            FileExistsError) as exc:
        print(f"tnr-air: error: {exc}", file=sys.stderr)
        return Exit.USAGE
    except KeyboardInterrupt as exc:
        print(f"tnr-air: interrupted ({exc or 'Ctrl-C'})", file=sys.stderr)
        return for_signal(signal_number(exc))


if __name__ == "__main__":
    sys.exit(main())
