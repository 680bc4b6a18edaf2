"""``coopnav track``, ``coopnav sweep`` and ``coopnav track-sequence`` (docs/vision.md).

Each prints its figures of merit as a table on stderr, or as one JSON object on stdout with
``--json``. Parameters of the front-end are changed with ``--set key=value`` (any field of
:class:`vision.params.TrackerParams`, e.g. ``--set tau_det=0.81 --set polarity=both``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["register"]

_TABLE_KEYS = ("frames", "CD", "MD", "FA", "WD", "FA_WD", "N_upd", "err_u_mean_px",
               "err_u_std_px", "err_v_mean_px", "err_v_std_px", "fps")


def _params(args):
    from vision.params import TrackerParams

    return TrackerParams().replace_from_strings(args.set or [])


def _table(metrics: dict) -> dict:
    out = {k: metrics[k] for k in _TABLE_KEYS if k in metrics}
    for k, v in (metrics.get("action") or {}).items():
        out[f"action_{k}"] = v
    return out


def _print_backgrounds(metrics: dict, title: str) -> None:
    from coopnav.cli import print_table

    rows = metrics.get("by_background")
    if rows:
        print_table({g: f"{r['frames']:5d} frames  CD {r['CD']:6.2f}  MD {r['MD']:6.2f}  "
                        f"FA {r['FA']:6.2f}  WD {r['WD']:6.2f}" for g, r in rows.items()}, title)


def cmd_track(args) -> int:
    from coopnav.cli import emit_json, print_table
    from coopnav.pipeline.track import run_tracker

    params = _params(args)
    _, metrics = run_tracker(args.flight, params, templates=args.templates, out=args.out,
                             tracker=args.tracker, threads=args.threads,
                             progress=not args.quiet and not args.json, attitude=args.attitude)
    if args.json:
        emit_json(metrics)
    else:
        print_table(_table(metrics), f"track {args.flight} -> {metrics.get('track_csv')}")
        _print_backgrounds(metrics, "  by background")
        if len(metrics.get("targets", {})) > 1:
            for name, m in metrics["targets"].items():
                print_table(_table(m), f"  target {name}")
                _print_backgrounds(m, f"  target {name} by background")
    return 0


def cmd_sweep(args) -> int:
    from coopnav.cli import emit_json, print_table
    from coopnav.pipeline.sweep import run_sweep

    params = _params(args)
    res = run_sweep(args.flight, args.param, params, templates=args.templates, mode=args.mode,
                    out_dir=args.out, tracker=args.tracker, plot=not args.no_plot,
                    progress=not args.quiet and not args.json, attitude=args.attitude)
    if args.json:
        emit_json(res)
    else:
        print_table({f"{res['param']}={r['value']}": f"CD {r['CD']:6.2f}  MD {r['MD']:6.2f}  "
                     f"FA {r['FA']:5.2f}  WD {r['WD']:5.2f}  FA+WD {r['FA_WD']:5.2f}"
                     for r in res["rows"]},
                    f"sweep {res['param']} ({res['mode']}) on {args.flight} -> {res['csv']}"
                    + (f", {res['png']}" if res["png"] else ""))
    return 0


def cmd_track_sequence(args) -> int:
    from coopnav.cli import emit_json, print_table
    from coopnav.pipeline.realseq import run_sequence

    params = _params(args)
    explicit = {s.split("=", 1)[0].strip() for s in (args.set or [])}
    _, metrics = run_sequence(args.source, args.gt, args.gt_format, params, seed=args.seed,
                              focal_px=args.focal_px, mask_top=args.mask_top, fps=args.fps,
                              profile=args.hint_profile, set_rate=True, explicit=explicit,
                              threads=args.threads, out=args.out, max_frames=args.max_frames,
                              progress=not args.quiet and not args.json)
    if args.json:
        emit_json(metrics)
    else:
        print_table(_table(metrics), f"track-sequence {args.source} (seed {args.seed}, "
                    f"hints {args.hint_profile})")
    return 0


def _common(s: argparse.ArgumentParser) -> None:
    s.add_argument("--set", action="append", metavar="KEY=VALUE", default=[],
                   help="override a tracker parameter (repeatable), e.g. --set tau_det=0.81")
    s.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    s.add_argument("--threads", type=int, default=1,
                   help="OpenCV threads while tracking (default 1: the one-core fps figure)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")


def _attitude(s) -> None:
    s.add_argument("--attitude", choices=("ahrs", "filter"), default="ahrs",
                   help="attitude hint: the autopilot's ahrs0 (the paper's, default) or the "
                        "tracker's own navigation filter without the camera (docs/vision.md §4)")


def register(subparsers) -> None:
    """Add the vision commands to the ``coopnav`` CLI."""
    s = subparsers.add_parser("track", help="run the vision front-end on a flight and score it")
    s.add_argument("flight", type=Path, help="flight folder with rendered frames and labels")
    s.add_argument("--templates", type=Path, default=None,
                   help="template database folder (default: the shipped data/templates)")
    s.add_argument("--out", type=Path, default=None,
                   help="results table (default FLIGHT/results/track.csv)")
    s.add_argument("--tracker", default=None, help="camera vehicle (default: the first one)")
    _attitude(s)
    _common(s)
    s.set_defaults(func=cmd_track)

    s = subparsers.add_parser("sweep", help="sweep one tracker parameter (paper Figs. 13-14)")
    s.add_argument("flight", type=Path)
    s.add_argument("--param", required=True, metavar="NAME=START:STOP:STEP",
                   help="e.g. tau_det=0.70:0.90:0.01 or W_v_det=20:200:10 (or NAME=v1,v2,...)")
    s.add_argument("--mode", choices=("detection", "full"), default="detection",
                   help="detection: every frame by the detector alone (the paper's Section "
                   "5.3, default); full: the whole tracking state machine")
    s.add_argument("--templates", type=Path, default=None)
    s.add_argument("--out", type=Path, default=None,
                   help="folder of the table and plot (default FLIGHT/results)")
    s.add_argument("--tracker", default=None)
    s.add_argument("--no-plot", action="store_true", help="no PNG")
    _attitude(s)
    _common(s)
    s.set_defaults(func=cmd_sweep)

    s = subparsers.add_parser("track-sequence",
                              help="run the front-end on real footage with ground-truth boxes")
    s.add_argument("source", type=Path, help="video file or folder of frames")
    s.add_argument("--gt", required=True, type=Path, help="ground truth, one box per frame")
    s.add_argument("--gt-format", choices=("xywh", "yolo"), default="xywh")
    s.add_argument("--seed", type=int, default=0, help="seed of the simulated hint errors")
    s.add_argument("--hint-profile", choices=("ft1", "ft2", "ft3"), default="ft1",
                   help="which flight of the paper's Tables 3-4 the hint errors follow")
    s.add_argument("--focal-px", type=float, default=1000.0, help="assumed focal length, px")
    s.add_argument("--mask-top", type=int, default=90,
                   help="rows masked at the top (burned-in text; 0 for clean footage)")
    s.add_argument("--fps", type=float, default=None,
                   help="frame rate (default: the video's, 25 for a frame folder)")
    s.add_argument("--max-frames", type=int, default=None, help="only the first N frames")
    s.add_argument("--out", type=Path, default=None, help="write per-frame results (CSV)")
    _common(s)
    s.set_defaults(func=cmd_track_sequence)
