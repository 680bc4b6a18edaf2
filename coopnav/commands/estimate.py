"""``coopnav estimate`` and ``coopnav compare``: run the navigation filters of a case on a flight.

``coopnav estimate FLIGHT --case chief --method ekf [--los vision|truth] [--relpos cdgps|dgps]
[--no-mag] [--json]`` writes ``FLIGHT/results/<case>_<method>.csv`` and prints the figures of
merit (``heading_rmse_deg, roll_rmse_deg, pitch_rmse_deg, heading_max_deg, pos_rmse_m,
nees_mean, nees_in_95_pct, los_used, los_rejected, converge_s, runtime_s, realtime_factor``
and more). ``coopnav compare FLIGHT --case chief --json`` prints ``{"rows": [...]}``, one row
per (method, configuration) with the same keys plus ``method`` and ``config``.

The case is dispatched through :mod:`coopnav.estimation` (a registry of case modules); every
case adds its own flags. A case that does not exist yet fails with a clear error.
"""

from __future__ import annotations

import argparse
from pathlib import Path

_TABLE_KEYS = ("heading_rmse_deg", "roll_rmse_deg", "pitch_rmse_deg", "heading_max_deg", "pos_rmse_m",
               "nees_mean", "nees_in_95_pct", "los_used", "los_rejected", "runtime_s", "realtime_factor")


def _common(p: argparse.ArgumentParser, compare: bool) -> None:
    p.add_argument("flight", type=Path, help="flight folder")
    p.add_argument("--case", required=True, help="estimation case: chief (architecture 1) or son (architecture 2)")
    if compare:
        p.add_argument("--methods", nargs="+", default=None, help="methods to compare (default: all of the case)")
    else:
        p.add_argument("--method", default="ekf", help="estimation method (default ekf)")
    p.add_argument("--los", choices=("vision", "truth"), default=None,
                   help="LOS source: the tracker's results/track.csv (vision) or the truth labels + pixel noise "
                        "(truth); default: vision for a flight with images, truth for a geometry-only one")
    p.add_argument("--seed", type=int, default=None,
                   help="seed of the synthetic noise (truth LOS, injected outliers); default: the flight's")
    p.add_argument("--converge-s", type=float, default=None, dest="converge_s",
                   help="errors are counted from this long after the start, s (default: 60 for the chief, "
                        "0 (the whole flight) for the son)")
    p.add_argument("--engine", choices=("filterpy", "joseph"), default=None,
                   help="EKF update engine (default filterpy)")
    p.add_argument("--output-rate", type=float, default=None, dest="output_rate",
                   help="rate of the results CSV and of the error statistics, Hz (default 10)")
    if not compare:
        p.add_argument("--out", type=Path, default=None,
                       help="results CSV (default FLIGHT/results/<case>_<method>.csv)")
    p.add_argument("--json", action="store_true", help="print the figures as one JSON object on stdout")


def cmd_estimate(args) -> int:
    from coopnav.cli import emit_json, print_table
    from coopnav.estimation import load_case

    case = load_case(args.case)
    summary = case.estimate_from_args(args)
    if args.json:
        emit_json(summary)
    else:
        print_table({k: summary[k] for k in _TABLE_KEYS if k in summary},
                    f"{args.case}/{summary.get('method', args.method)} {summary.get('config', '')} on {args.flight}")
    return 0


def cmd_compare(args) -> int:
    import sys

    from coopnav.cli import emit_json
    from coopnav.estimation import load_case

    case = load_case(args.case)
    rows = case.compare_from_args(args)
    if args.json:
        emit_json({"rows": rows})
    else:
        keys = [k for k in _TABLE_KEYS if any(k in r for r in rows)]
        head = ["method", "config", *keys]
        cells = [[str(r.get("method", "")), str(r.get("config", ""))]
                 + [f"{r[k]:.4g}" if isinstance(r.get(k), float) else str(r.get(k, "")) for k in keys]
                 for r in rows]
        widths = [max(len(h), *(len(c[i]) for c in cells)) if cells else len(h) for i, h in enumerate(head)]
        print(f"compare {args.case} on {args.flight}", file=sys.stderr)
        print("  " + "  ".join(h.rjust(w) for h, w in zip(head, widths)), file=sys.stderr)
        for c in cells:
            print("  " + "  ".join(x.rjust(w) for x, w in zip(c, widths)), file=sys.stderr)
    return 0


def register(subparsers) -> None:
    """Add ``estimate`` and ``compare`` (and every available case's own flags)."""
    from coopnav.estimation import available_cases

    e = subparsers.add_parser("estimate", help="run a navigation filter on a flight (results CSV + figures)")
    _common(e, compare=False)
    e.set_defaults(func=cmd_estimate)
    c = subparsers.add_parser("compare", help="compare methods and configurations of a case on a flight")
    _common(c, compare=True)
    c.set_defaults(func=cmd_compare)
    for mod in available_cases().values():
        adder = getattr(mod, "add_arguments", None)
        if adder is not None:
            adder(e, c)
