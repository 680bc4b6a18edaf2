"""``coopnav run``, ``coopnav report`` and ``coopnav montecarlo`` (docs/pipeline.md).

- ``coopnav run FLIGHT --case chief|son [--methods ekf,isam2,batch] [--configs ...] [--force]``:
  frames → vision → LOS → filters → errors (:func:`coopnav.pipeline.run.run_pipeline`), one
  progress bar on stderr, every result in ``FLIGHT/results/``, done stages skipped.
- ``coopnav report FLIGHT [FLIGHT ...] [--out DIR]``: ``report.html`` + ``summary.json``
  (:func:`coopnav.report.build_report`).
- ``coopnav montecarlo --preset NAME --runs N [--workers K] [--scheduler tcp://HOST:PORT]``:
  a seeded campaign on dask.distributed (:func:`coopnav.montecarlo.run_campaign`).

Each prints a table on stderr, or one JSON object on stdout with ``--json``.
"""

from __future__ import annotations

import sys
from pathlib import Path

__all__ = ["register"]

_ROW_KEYS = {"chief": ("heading_rmse_deg", "roll_rmse_deg", "pitch_rmse_deg", "pos_rmse_m", "nees_mean",
                       "nees_in_95_pct", "los_used", "los_rejected", "runtime_s"),
             "son": ("pos_rmse_m", "horiz_rmse_m", "vert_rmse_m", "nees_mean", "nees_in_95_pct", "los_used",
                     "pr_used", "runtime_s")}


def _eprint(*a) -> None:
    print(*a, file=sys.stderr)


def _split(values) -> list[str] | None:
    """``--methods ekf,isam2 batch`` → ``[ekf, isam2, batch]`` (None when not given)."""
    if not values:
        return None
    out = [v.strip() for item in values for v in str(item).split(",") if v.strip()]
    return out or None


def _grid(head: list[str], cells: list[list[str]]) -> None:
    widths = [max(len(h), *(len(c[i]) for c in cells)) if cells else len(h) for i, h in enumerate(head)]
    _eprint("  " + "  ".join(h.rjust(w) for h, w in zip(head, widths)))
    for c in cells:
        _eprint("  " + "  ".join(x.rjust(w) for x, w in zip(c, widths)))


def _print_rows(case: str, rows: list[dict]) -> None:
    from coopnav.report import format_cell

    keys = [k for k in _ROW_KEYS[case] if any(k in r for r in rows)]
    _grid(["method", "config", *keys],
          [[str(r.get("method")), str(r.get("config")), *[format_cell(r.get(k)) for k in keys]] for r in rows])


def _options(args) -> dict:
    opts = {}
    for k in ("los", "seed", "converge_s", "output_rate", "engine"):
        v = getattr(args, k, None)
        if v is not None:
            opts[k] = v
    return opts


def cmd_run(args) -> int:
    from coopnav.cli import emit_json
    from coopnav.pipeline.run import run_pipeline

    quiet = args.quiet or args.json
    log = None
    if not quiet:
        from tqdm import tqdm

        def log(line: str) -> None:  # above the progress bar, on stderr
            tqdm.write(line, file=sys.stderr)
    res = run_pipeline(args.flight, args.case, _split(args.methods), _split(args.configs), options=_options(args),
                       force=args.force, sweeps=args.sweep or (), templates=args.templates, progress=not quiet,
                       log=log)
    if args.report:
        from coopnav.report import report_flight

        summ = report_flight(args.flight)
        res["report"] = summ["html"]
    if args.json:
        emit_json(res)
    else:
        ran = sum(s["status"] == "ran" for s in res["stages"])
        _eprint(f"run {args.case} on {args.flight}: {ran} stage(s) run, {len(res['stages']) - ran} skipped or "
                f"external, {res['wall_s']:.1f} s; results in {Path(args.flight) / 'results'}")
        _print_rows(args.case, res["rows"])
        if res.get("report"):
            _eprint(f"report: {res['report']}")
    return 0


def cmd_report(args) -> int:
    from coopnav.cli import emit_json
    from coopnav.report import build_report

    flights = list(args.flight)
    out = args.out if args.out is not None else (flights[0] / "results" if len(flights) == 1 else None)
    if out is None:
        raise ValueError("--out: required with several flights")
    summ = build_report(flights, out)
    if args.json:
        emit_json(summ)
    else:
        _eprint(f"report: {summ['html']} ({len(summ['figures'])} figures), numbers in {Path(out) / 'summary.json'}")
        for f in summ["flights"]:
            for case in ("chief", "son"):
                if case in f:
                    _eprint(f"{f['name']} — {case}")
                    _print_rows(case, f[case]["rows"])
    return 0


def cmd_montecarlo(args) -> int:
    from coopnav.cli import emit_json
    from coopnav.montecarlo import print_campaign, run_campaign

    res = run_campaign(args.preset, args.runs, args.out, case=args.case, method=args.method, config=args.config,
                       seed0=args.seed0, duration_s=args.duration, images=args.images, workers=args.workers,
                       scheduler=args.scheduler, force=args.force, progress=not (args.quiet or args.json),
                       overrides=args.overrides)
    if args.json:
        emit_json(res)
    else:
        print_campaign(res)
    return 1 if res["failed"] else 0


def register(subparsers) -> None:
    """Add ``run``, ``report`` and ``montecarlo`` to the ``coopnav`` CLI."""
    s = subparsers.add_parser("run", help="frames -> vision -> LOS -> filters -> errors on a flight (resumable)")
    s.add_argument("flight", type=Path, help="flight folder")
    s.add_argument("--case", required=True, choices=("chief", "son"),
                   help="chief (architecture 1, attitude) or son (architecture 2, position)")
    s.add_argument("--methods", nargs="+", default=None, metavar="M",
                   help="ekf, isam2, batch (comma- or space-separated; default: the case's methods, as compare)")
    s.add_argument("--configs", nargs="+", default=None, metavar="C",
                   help="configurations (default: all of the case, as compare)")
    s.add_argument("--los", choices=("vision", "truth"), default=None,
                   help="LOS source (default: vision for a flight with frames, else truth labels + pixel noise)")
    s.add_argument("--seed", type=int, default=None, help="seed of the synthetic LOS noise (default: the flight's)")
    s.add_argument("--converge-s", type=float, default=None, dest="converge_s",
                   help="errors counted from this long after the start, s (default: 60 for the chief, 0 for the son)")
    s.add_argument("--output-rate", type=float, default=None, dest="output_rate",
                   help="rate of the results CSV and error statistics, Hz (default 10)")
    s.add_argument("--engine", choices=("filterpy", "joseph"), default=None, help="EKF update engine")
    s.add_argument("--sweep", action="append", default=[], metavar="NAME=START:STOP:STEP",
                   help="also run a detection sweep (repeatable), e.g. tau_det=0.70:0.90:0.02 (paper Fig. 13)")
    s.add_argument("--templates", type=Path, default=None, help="template database (default: the shipped one)")
    s.add_argument("--force", action="store_true", help="re-run every stage, even those that are done")
    s.add_argument("--report", action="store_true", help="then write FLIGHT/results/report.html")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.add_argument("--json", action="store_true", help="print the result as one JSON object on stdout")
    s.set_defaults(func=cmd_run)

    s = subparsers.add_parser("report", help="HTML report (figures embedded) + summary.json of processed flights")
    s.add_argument("flight", type=Path, nargs="+", help="flight folder(s) processed by coopnav run")
    s.add_argument("--out", type=Path, default=None,
                   help="output folder (default FLIGHT/results for one flight; required for several)")
    s.add_argument("--json", action="store_true", help="print summary.json on stdout")
    s.set_defaults(func=cmd_report)

    s = subparsers.add_parser("montecarlo", help="seeded Monte Carlo campaign on dask.distributed (resumable)")
    s.add_argument("--preset", required=True, help="scenario preset (ft1, ft2, ft3, ft1-2dep, canyon) or file")
    s.add_argument("--runs", type=int, required=True, help="number of runs (seeds seed0 .. seed0+N-1)")
    s.add_argument("--workers", type=int, default=2, help="local cluster: worker processes, 1 thread each (default 2)")
    s.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="use this running dask scheduler instead of a local cluster")
    s.add_argument("--case", choices=("chief", "son"), default=None,
                   help="estimation case (default: son for a scenario with a son, else chief)")
    s.add_argument("--method", default="ekf", help="ekf, isam2 or batch (default ekf)")
    s.add_argument("--config", default=None,
                   help="configuration (default los-cdgps for the chief, ins+los+pr2 for the son)")
    s.add_argument("--duration", type=float, default=None, help="flight duration, s (default: the preset's)")
    s.add_argument("--seed0", type=int, default=None, help="first seed (default 10000)")
    s.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="a scenario value for every run, as for simulate (e.g. --set son.gnss.nlos_prob=0.3)")
    s.add_argument("--images", action="store_true",
                   help="render frames and run the vision front-end (default: no images, LOS from the labels "
                        "+ pixel noise, ~10x faster)")
    s.add_argument("--out", type=Path, default=None,
                   help="campaign folder (default results/montecarlo/<preset>-<case>-<method>-<config>)")
    s.add_argument("--force", action="store_true", help="discard the finished runs of the campaign folder")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.add_argument("--json", action="store_true", help="print the aggregate as one JSON object on stdout")
    s.set_defaults(func=cmd_montecarlo)
