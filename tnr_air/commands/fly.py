"""`tnr-air teach` and `tnr-air repeat`: the two flights, on any vehicle backend."""

from __future__ import annotations

import sys
from pathlib import Path


def _vehicle_args(p) -> None:
    from tnr_air.commands.vehicle import VEHICLES

    p.add_argument("--vehicle", choices=VEHICLES, default="sim",
                   help="backend (default: sim); rover: an ArduPilot Rover over MAVLink (also --vehicle mavlink "
                        "with platform.kind: ground)")
    p.add_argument("--config", type=Path, help="platform config YAML (configs/PLATFORM.yaml)")
    p.add_argument("--route", type=Path, required=True, help="route map file (SQLite, e.g. routes/NAME.db)")
    p.add_argument("--connect", help="Tello HOST[:PORT] or a MAVLink connection string (overrides the config)")
    p.add_argument("--camera", help="MAVLink camera: sim, a device index, a file or an RTSP/GStreamer URL")
    p.add_argument("--scenario", default="default", help="sim: scenario name or YAML file (default: default)")
    from tnr_air.commands import positive_seconds

    p.add_argument("--max-seconds", type=positive_seconds, help="stop after this many seconds of flight (above 0)")
    p.add_argument("--start-on-switch", action="store_true",
                   help="MAVLink: the pilot takes off and flies to the start by hand, then hands over from the "
                        "transmitter: repeat starts when the pilot selects GUIDED/OFFBOARD (or raises "
                        "mavlink.start_channel); teach --input rc records while mavlink.start_channel is raised. "
                        "Flipping back gives control back at once")
    from tnr_air.commands.console import add_console_args

    add_console_args(p)


def register(sub) -> None:
    t = sub.add_parser("teach", help="fly a route once (joystick, keyboard, RC or a scenario) and record it",
                       description="Records a route map while a pilot flies. With --vehicle sim the scenario's "
                                   "scripted pilot flies; otherwise --input chooses the pilot.")
    _vehicle_args(t)
    t.add_argument("--input", choices=["auto", "gamepad", "keyboard", "rc", "scenario"], default="auto",
                   help="pilot input: auto = scenario for sim, else a gamepad if one is connected, else the "
                        "keyboard; rc = passive (MAVLink: the pilot flies with the transmitter, tnr-air records)")
    t.add_argument("--overwrite", action="store_true", help="replace an existing route file")
    t.set_defaults(func=run_teach)

    r = sub.add_parser("repeat", help="fly a taught route again from what the camera sees",
                       description="Localises along the route (particle filter over visual place recognition "
                                   "and odometry) and steers by the image shift against the taught images.")
    _vehicle_args(r)
    r.add_argument("--start", choices=["teach", "repeat", "end"], default="repeat",
                   help="sim: start where the teach started, at the scenario's repeat start (default), or at the "
                        "end of the taught route")
    r.add_argument("--reverse", action="store_true",
                   help="fly the route back to its start from where the vehicle is (the end, or anywhere along it): "
                        "a multirotor flies tail first with the camera facing the taught way")
    r.add_argument("--log", type=Path, help="flight log (MCAP; default: ROUTE with .repeat-TIME.mcap)")
    r.add_argument("--no-learn", dest="learn", action="store_false", default=None,
                   help="add nothing to the route on this flight (by default a flight that completes keeps new "
                        "views of the nodes it passed; config experiences.learn: false turns it off for good)")
    r.set_defaults(func=run_repeat)


def _setup(args, start="teach", command="teach"):
    from tnr_air.commands.vehicle import open_vehicle
    from tnr_air.config import ConfigError, load_config

    cfg = load_config(args.config)
    camera = args.camera if args.camera is not None else cfg.mavlink.camera
    if args.vehicle in ("mavlink", "mavsdk", "rover") and not camera:
        raise ConfigError(f"{command} steers and records by the camera: --camera '' (or mavlink.camera: '') gives "
                          f"it none; name one (a device index, a file, an RTSP/GStreamer URL, or sim)")
    scenario = None
    if args.vehicle == "sim":
        from tnr_air.demo import sim_config
        from tnr_air.sim.scenario import load_scenario

        scenario = load_scenario(args.scenario)
        cfg = sim_config(scenario, cfg)
        if start == "end":
            from tnr_air.sim.pilot import pose_along

            start = pose_along(*scenario.taught_path(), 1.0)
    if args.start_on_switch and args.vehicle not in ("mavlink", "mavsdk", "rover"):
        from tnr_air.vehicles.base import VehicleError

        what = "a Tello has no mode switch: `tnr-air repeat` takes off by itself" if args.vehicle == "tello" else \
            "the simulator has no transmitter"
        raise VehicleError(f"--start-on-switch needs a MAVLink vehicle ({what})")
    vehicle = open_vehicle(args.vehicle, cfg, args.connect, args.camera, scenario=scenario, start=start)
    return cfg, scenario, vehicle


def _status(text: str) -> None:
    if sys.stderr.isatty():
        sys.stderr.write("\r" + text[:160].ljust(160))
        sys.stderr.flush()


def run_teach(args) -> int:
    from tnr_air.pilot_input import KEY_HELP, GamepadPilot, KeyboardPilot, PassivePilot
    from tnr_air.teach import ScriptedPilot, teach

    if args.route.exists() and not args.overwrite:
        raise FileExistsError(f"{args.route}: exists; choose another name or pass --overwrite")
    if args.route.exists():
        args.route.unlink()
    args.route.parent.mkdir(parents=True, exist_ok=True)
    cfg, scenario, vehicle = _setup(args)
    channel = cfg.mavlink.start_channel
    if args.start_on_switch and (args.input != "rc" or channel is None):
        raise FileNotFoundError("teach --start-on-switch records while an RC switch is raised: it needs --input rc "
                                "and mavlink.start_channel in the config")
    kind = args.input
    if kind == "auto":
        kind = "scenario" if scenario is not None else "gamepad"
    pilot, passive = None, False
    if kind == "scenario":
        if scenario is None:
            raise FileNotFoundError("--input scenario needs --vehicle sim")
        pilot = ScriptedPilot(scenario.pilot())
    elif kind == "rc":
        pilot, passive = PassivePilot(), True
    elif kind == "gamepad":
        try:
            pilot = GamepadPilot(cfg)
            print(f"gamepad: {pilot.name} (A: land and finish, B: emergency stop)")
        except RuntimeError as exc:
            if args.input == "gamepad":
                raise
            print(f"{exc}; using the keyboard")
            kind = "keyboard"
    if kind == "keyboard":
        pilot = KeyboardPilot(cfg).start()
        print(KEY_HELP)

    def status(s):
        bat = f"{s.battery_pct:.0f}%" if s.battery_pct is not None else "-"
        _status(f"teach: {s.nodes} nodes, {s.distance_m:6.1f} m, {s.seconds:6.1f} s, {s.loop_hz:5.1f} Hz, "
                f"battery {bat}, last spacing {s.last_spacing_m:.2f} m")

    from tnr_air.commands.console import open_console

    console = open_console(args)
    try:
        with vehicle:
            hooks = {}
            if args.start_on_switch:  # the pilot flies; recording runs while the switch is up
                high = cfg.mavlink.start_channel_high_us
                pilot = PassivePilot(stop_when=lambda: (vehicle.rc_channel_us(channel) or 0) < high - 200)

                def switch_up():  # waited for once the network is loaded: recording starts at the switch
                    print(f"waiting for the pilot to raise RC channel {channel} in the air ...", flush=True)
                    vehicle.await_pilot_start(channel, high, take_command=False)

                hooks["start_when"] = switch_up
            if console is not None:
                console.set_phase("teach")
                console_status, on_node = console.teach_callbacks(vehicle)

                def both(s):
                    status(s)
                    console_status(s)

                hooks |= {"on_status": both, "on_node": on_node, "requests": console.requests}
            result = teach(vehicle, cfg, args.route, pilot, passive=passive, max_seconds=args.max_seconds,
                           **({"on_status": status} | hooks))
            if console is not None:
                console.ended(result.reason)
    finally:
        if hasattr(pilot, "close"):
            pilot.close()
        if console is not None:
            console.close()
    print(f"\nroute {result.route}: {result.nodes} nodes, {result.length_m:.1f} m, {result.seconds:.0f} s "
          f"({result.reason}); {result.vehicle}", flush=True)
    return result.exit_code


def run_repeat(args) -> int:
    import time

    from tnr_air.repeat import repeat
    from tnr_air.route import RouteError, RouteMap

    cfg, _scenario, vehicle = _setup(args, start=args.start, command="repeat")
    log_path = args.log or args.route.with_suffix(f".repeat-{time.strftime('%Y%m%d-%H%M%S')}.mcap")

    def status(i):
        dx = f"{i.dx_px:+6.1f}" if i.dx_px is not None else "  -   "
        dy = f"{i.dy_px:+6.1f}" if i.dy_px is not None else "  -   "
        c = i.command
        lat = i.lateral
        known = lat is not None and lat.offset_m is not None
        side = f"{100 * lat.offset_m:+5.0f}+-{100 * lat.std_m:<3.0f}cm" if known else "     -      "
        _status(f"{'back ' if i.reverse else ''}{i.mode:12s} {i.distance_m:6.1f} m conf {i.confidence:.2f} "
                f"node {i.node:4d} dx {dx} dy {dy} side {side} fwd {c.forward_m_s:+.2f} right {c.right_m_s:+.2f} "
                f"yaw {c.yaw_rate_rad_s:+.2f} down {c.down_m_s:+.2f} view {i.experience:<3d} {i.action}"
                + (f" ({i.learned} {i.learned_experience})" if i.learned else "")
                + (f" (slow computer: side fitted on 1 frame in {i.lateral_every})" if i.lateral_every > 1 else ""))

    from tnr_air.commands.console import open_console

    console = open_console(args)
    on_step, requests = status, None
    if console is not None:
        requests = console.requests

        def status_and_console(i):
            status(i)
            console.publish(i)

        on_step = status_and_console

    from tnr_air.route.inspection import require_repeatable
    from tnr_air.route.upgrade import ensure_route_index

    with RouteMap.open(args.route) as route:  # bad input, before anything connects to the vehicle
        require_repeatable(route)
    try:
        upgraded = ensure_route_index(args.route, cfg)  # an older route gets them once, before the flight
    except RouteError as exc:  # e.g. a read-only file: the flight makes them in memory (or open says what is wrong)
        upgraded = f"{exc}; the levels are made in memory for this flight"
    if upgraded:
        print(upgraded)
    try:
        with RouteMap.open(args.route) as route, vehicle:
            if console is not None:
                console.show_route(route)
            result = repeat(vehicle, cfg, route, log_path=log_path, max_seconds=args.max_seconds,
                            backend=args.vehicle, on_step=on_step, requests=requests, reverse=args.reverse,
                            start_on_switch=args.start_on_switch, learn=args.learn)
            if console is not None:
                console.ended(result.reason)
    finally:
        if console is not None:
            console.close()
    where = "back towards the start, " if result.reverse else ""
    print(f"\n{'completed' if result.completed else 'stopped'}: {result.reason}; {where}"
          f"{result.where()}, {result.loop_hz:.1f} Hz; log {log_path}",
          flush=True)
    if result.learning:
        print(f"learned: {result.experiences_added} new experience(s) kept in {args.route}"
              + (f", {result.experiences_dropped} dropped (the flight did not end at the route's end, tracking, "
                 "or its fix was lost)" if result.experiences_dropped else "")
              + f"; an existing view matched well at {result.experiences_matched} node(s)"
              + (f"; median score {result.learn_median_score:.1f}" if result.learn_median_score is not None else "")
              + (" (a new light as a whole: every node passed was learned)" if result.learned_whole_flight else ""),
              flush=True)
    return result.exit_code

