"""Rebuild the default template database shipped in ``data/templates/``.

The paper builds its database from "previous, ad hoc flight experiments": here, from three
simulated flights with the geometry of ft1, ft2 and ft3 but seeds that no preset uses
(9101, 9202, 9303), so the templates never come from a flight they are evaluated on.

    .venv/bin/python tools/make_default_templates.py [--work DIR]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from coopnav.sim.scenario import list_presets, load_scenario  # noqa: E402
from coopnav.sim.simulate import simulate_flight  # noqa: E402
from coopnav.templates import build_template_database  # noqa: E402

SOURCES = {"ft1": 9101, "ft2": 9202, "ft3": 9303}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--work", type=Path, default=None, help="keep the source flights here (default: a temp dir)")
    ap.add_argument("--out", type=Path, default=ROOT / "data" / "templates")
    args = ap.parse_args()
    preset_seeds = sorted({load_scenario(p).seed for p in list_presets()})
    work = args.work or Path(tempfile.mkdtemp(prefix="coopnav-templates-"))
    try:
        flights = []
        for preset, seed in SOURCES.items():
            d = work / preset
            if not (d / "flight.yaml").exists():
                simulate_flight(preset, d, seed=seed, images=True, progress=True, overwrite=True)
            flights.append(d)
        db = build_template_database(flights, args.out, forbid_seeds=preset_seeds)
        print(f"{len(db.templates)} templates written to {args.out}")
    finally:
        if args.work is None:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
