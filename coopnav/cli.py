"""The ``coopnav`` command line.

Every command that produces figures of merit prints them as ONE JSON object on stdout with
``--json``; human-readable tables, progress bars and messages go to stderr (DESIGN §8). Bad
input never produces a traceback: the error names the file, line and field (or parameter) and
the exit status is 1 (2 for a malformed command line).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

__all__ = ["main", "build_parser"]


def _eprint(*args) -> None:
    print(*args, file=sys.stderr)


def _json_default(o):
    import numpy as np

    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _clean(o):
    """NaN/inf are not JSON: report them as null."""
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    return o


def emit_json(obj) -> None:
    """Print one JSON object on stdout."""
    print(json.dumps(_clean(json.loads(json.dumps(obj, default=_json_default))), sort_keys=False))


def print_table(d: dict, title: str | None = None) -> None:
    """A two-column table on stderr."""
    if title:
        _eprint(title)
    width = max((len(str(k)) for k in d), default=0)
    for k, v in d.items():
        if isinstance(v, float):
            v = f"{v:.4g}"
        _eprint(f"  {str(k):<{width}}  {v}")


# ----------------------------------------------------------------------------------- commands
def cmd_simulate(args) -> int:
    from .sim.scenario import parse_set_options
    from .sim.simulate import simulate_flight

    summary = simulate_flight(
        args.preset,
        args.out,
        seed=args.seed,
        duration_s=args.duration,
        camera_rate_hz=args.camera_rate,
        images=not args.no_images,
        progress=not args.quiet,
        overwrite=args.force,
        overrides=parse_set_options(args.overrides) or None,
    )
    if args.json:
        emit_json(summary)
    else:
        print_table(summary, f"simulated {summary['scenario']} (seed {summary['seed']}) into {args.out}")
    return 0


def cmd_validate(args) -> int:
    from .io import summarize_flight, validate_flight

    errors = validate_flight(args.dir)
    if errors:
        for e in errors:
            _eprint(f"error: {e}")
        _eprint(f"{len(errors)} error(s) in {args.dir}")
        if args.json:
            emit_json({"valid": False, "errors": [str(e) for e in errors]})
        return 1
    summary = summarize_flight(args.dir)
    if args.json:
        emit_json({"valid": True, **summary})
    else:
        _print_summary(summary, args.dir)
    return 0


def _num(x, fmt: str) -> str:
    """Format a number, or '-' for a missing one (a one-row stream has no rate)."""
    return format(x, fmt) if isinstance(x, (int, float)) else "-"


def _print_summary(summary: dict, root) -> None:
    """Vehicles, sensors, durations and rates of a valid flight, as a table on stderr."""
    from .io import Flight

    rendered = Flight.open(root).meta.images
    _eprint(f"{root}: valid — scenario {summary.get('scenario')}, seed {summary.get('seed')}, "
            f"{_num(summary.get('duration_s'), '.1f')} s, origin {summary.get('origin')}")
    for name, v in summary.get("vehicles", {}).items():
        targets = f", targets {', '.join(v['targets'])}" if v.get("targets") else ""
        _eprint(f"  {name} ({v.get('role')}{targets})")
        for stream, st in v.get("streams", {}).items():
            _eprint(f"    {stream:<20} {st.get('rows', 0):>7} rows  {_num(st.get('duration_s'), '8.1f')} s"
                    f"  {_num(st.get('rate_hz'), '8.3f')} Hz")
        for cam, im in v.get("images", {}).items():
            what = f"{im.get('count')} frames {im.get('width')}x{im.get('height')}" if rendered else "not rendered"
            _eprint(f"    {cam + ' images':<20} {what}")
    for r in summary.get("relative", []):
        _eprint(f"  relative {r['base']} -> {r['rover']}: {r.get('epochs', r.get('rows'))} epochs, "
                f"{_num(r.get('rate_hz'), '.3f')} Hz")
    for k in summary.get("links", []):
        _eprint(f"  link {k['from']} -> {k['to']}: {k.get('rows')} messages, {_num(k.get('rate_hz'), '.3f')} Hz")


def cmd_stats(args) -> int:
    from .flightstats import flight_statistics

    stats = flight_statistics(args.dir, tracker=args.tracker, target=args.target)
    if args.json:
        emit_json(stats)
    else:
        print_table(stats, f"statistics of {args.dir} (paper Tables 2-4)")
    return 0


def cmd_demo(args) -> int:
    from .demo import run_demo

    summary = run_demo(args.out, quick=args.quick)
    if args.json:
        emit_json(summary)
    return 0


# ----------------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="coopnav",
        description="Cooperative UAV navigation: simulate flights, track the cooperative UAV, estimate attitude "
        "and position, compare EKFs and factor graphs.",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("simulate", help="simulate a flight from a scenario preset or file")
    s.add_argument(
        "--preset", required=True, help="preset name (ft1, ft2, ft3, ft1-2dep, canyon) or a scenario YAML file"
    )
    s.add_argument("--out", required=True, type=Path, help="output flight folder")
    s.add_argument("--seed", type=int, default=None, help="random seed (default: the scenario's)")
    s.add_argument("--duration", type=float, default=None, help="flight duration, s (default: the scenario's)")
    s.add_argument("--camera-rate", type=float, default=None, help="camera frame rate, Hz")
    s.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="override a scenario value: link.KEY=VALUE or VEHICLE.SECTION.KEY=VALUE, SECTION one of "
                        "gnss, imu, mag, baro, ahrs (e.g. --set son.gnss.nlos_prob=0.3; repeatable)")
    s.add_argument("--no-images", action="store_true", help="write cam0/data.csv and labels but no PNG frames")
    s.add_argument("--force", action="store_true", help="overwrite an existing flight folder")
    s.add_argument("--quiet", action="store_true", help="no progress bars")
    s.add_argument("--json", action="store_true", help="print the summary as one JSON object on stdout")
    s.set_defaults(func=cmd_simulate)

    s = sub.add_parser("validate", help="check a flight folder against the dataset format")
    s.add_argument("dir", type=Path)
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_validate)

    s = sub.add_parser("stats", help="flight statistics in the form of the paper's Tables 2-4")
    s.add_argument("dir", type=Path)
    s.add_argument("--tracker", default=None, help="vehicle with the camera (default: the first one)")
    s.add_argument("--target", default=None, help="target vehicle (default: the tracker's first target)")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_stats)

    import importlib

    from .commands import MODULES

    for name in MODULES:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:  # a real import error inside the module: do not hide it
                raise
            continue
        mod.register(sub)

    s = sub.add_parser("demo", help="the main job end to end on an embedded default")
    s.add_argument("--out", type=Path, default=Path("results/demo"))
    s.add_argument("--quick", action="store_true", help="shorter flights (for tests)")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_demo)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``coopnav`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    func: Callable = args.func
    try:
        return int(func(args) or 0)
    except KeyboardInterrupt:
        _eprint("interrupted")
        return 130
    except (ValueError, OSError) as exc:
        # Dataset, configuration and parameter errors carry file/line/field in their message.
        _eprint(f"error: {exc}")
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
