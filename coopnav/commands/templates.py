"""``coopnav templates build`` and ``coopnav inspect``: the offline template database (the
dashed box of the paper's Figure 3) and contact sheets for judging the rendered frames."""

from __future__ import annotations

from pathlib import Path


def cmd_templates_build(args) -> int:
    from ..cli import emit_json, print_table
    from ..sim.scenario import list_presets, load_scenario
    from ..templates import build_template_database

    # The database must come from *other* flights: refuse seeds of the shipped presets.
    forbid = sorted({load_scenario(p).seed for p in list_presets()})
    db = build_template_database(args.flights, args.out, forbid_seeds=forbid if not args.allow_preset_seeds else ())
    info = {"out": str(args.out), "templates": len(db.templates),
            "ranges_m": [round(float(t.range_m), 1) for t in db.templates]}
    if args.json:
        emit_json(info)
    else:
        print_table(info, f"template database written to {args.out}")
    return 0


def cmd_inspect(args) -> int:
    from ..cli import emit_json, print_table
    from ..inspect import make_contact_sheet

    info = make_contact_sheet(args.flight, args.out, vehicle=args.vehicle)
    if args.json:
        emit_json(info)
    else:
        print_table({k: v for k, v in info.items() if not isinstance(v, (list, dict))}, f"contact sheet in {args.out}")
    return 0


def register(sub) -> None:
    """Add ``templates`` and ``inspect`` to the CLI."""
    t = sub.add_parser("templates", help="offline template database (paper Figure 3, dashed box)")
    tsub = t.add_subparsers(dest="templates_command", required=True, metavar="ACTION")
    b = tsub.add_parser("build", help="extract target templates in range bins from labelled flights")
    b.add_argument("flights", nargs="+", type=Path, help="flight folders with rendered frames and labels")
    b.add_argument("--out", required=True, type=Path, help="database folder")
    b.add_argument("--allow-preset-seeds", action="store_true",
                   help="accept flights simulated with a preset's own seed (not for the shipped database)")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=cmd_templates_build)

    s = sub.add_parser("inspect", help="contact sheet of zoomed target crops and full frames with the truth box")
    s.add_argument("flight", type=Path)
    s.add_argument("--out", required=True, type=Path)
    s.add_argument("--vehicle", default=None, help="camera vehicle (default: the first with cam0 and labels)")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_inspect)
