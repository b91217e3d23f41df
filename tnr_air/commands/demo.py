"""`tnr-air demo`: teach and repeat in the simulator, with a table and a report."""

from __future__ import annotations

from pathlib import Path

COLUMNS = [("scenario", "scenario", None), ("method", "method", None), ("completed", "completed", None),
           ("mean_dev_cm", "mean dev cm", ".0f"), ("max_dev_cm", "max dev cm", ".0f"),
           ("final_error_cm", "final err cm", ".0f"), ("loop_hz", "loop Hz", ".1f")]


def register(sub) -> None:
    p = sub.add_parser(
        "demo", help="teach a route in the simulator and repeat it (normal, shifted, middle start, night, return)",
        description="Teaches the scenario's route in the simulator, repeats it from the start, from 0.3 m to the "
                    "side, from the middle and at night, flies it back from where the first repeat ended to its "
                    "start, prints a table and writes a report with pictures.")
    p.add_argument("--scenario", default="default", help="scenario name or YAML file (default: default)")
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="report directory (default: out/demo)")
    p.add_argument("--config", type=Path, help="platform config YAML (the camera comes from the scenario)")
    p.add_argument("--quick", action="store_true", help="a short route (first straight and turn) for a smoke test")
    p.add_argument("--json", type=Path, metavar="FILE", help="also write the table as JSON")
    from tnr_air.commands.console import add_console_args

    add_console_args(p)
    p.set_defaults(func=run)

    r = sub.add_parser("report", help="turn a flight log (MCAP) into pictures",
                       description="Plots the distance estimate and confidence over time, the shifts, the "
                                   "commands and the lateral offset with its uncertainty of a repeat flight log "
                                   "(against ground truth for simulated flights), and sums up the lateral offset.")
    r.add_argument("log", type=Path, help="flight log written by `tnr-air repeat` or the demo (.mcap)")
    r.add_argument("--out", type=Path, help="directory for the pictures (default: beside the log)")
    r.set_defaults(func=run_report)


def run(args) -> int:
    import time

    from tnr_air.commands.console import open_console
    from tnr_air.demo import run_demo, table_rows, write_json
    from tnr_air.table import format_table

    console = open_console(args)
    t0 = time.monotonic()
    try:
        result = run_demo(args.out, args.scenario, quick=args.quick, config_path=args.config, console=console,
                          progress=lambda msg: print(f"[{time.monotonic() - t0:6.1f} s] {msg}", flush=True))
        if console is not None:
            console.ended("demo finished")
    finally:
        if console is not None:
            console.close()
    if not result["rows"]:
        print("stopped from the pilot console before any repeat: no table, no report")
        return 1
    print()
    print(format_table(result["rows"], COLUMNS))
    print(f"\nreport: {args.out / 'report.md'} (top_view.png, deviation.png, localisation.png); "
          f"flight logs: {args.out}/repeat_*.mcap; total {time.monotonic() - t0:.0f} s")
    if args.json:
        write_json(result["rows"], args.json)
        print(f"wrote {args.json}")
    return 0 if all(r["completed"] for r in table_rows(result["rows"])) else 1


def run_report(args) -> int:
    from tnr_air.flightlog import read_flight_log
    from tnr_air.report import experiences_summary, lateral_summary, log_report

    data = read_flight_log(args.log)
    if data["ended"]:  # a crash's log: what it holds is the flight up to there
        print(f"{args.log}: {data['ended']}")
    for p in log_report(args.log, args.out or args.log.parent, data):
        print(f"wrote {p}")
    print(lateral_summary(data["steps"]))
    print(experiences_summary(data["steps"]))
    return 0
