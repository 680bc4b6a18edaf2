"""``coopnav demo``: the README's main job on an embedded default.

It simulates the default flights with fixed seeds, runs what the project can run on them and
writes a summary. As the pipeline grows (vision front-end, filters, factor graphs, report),
each stage is added here; a stage whose module is not installed is reported as skipped, never
silently.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from .cli import print_table
from .flightstats import flight_statistics
from .io.csvio import atomic_write_bytes
from .sim.simulate import simulate_flight

__all__ = ["run_demo", "DEMO_SEEDS"]

#: Fixed seeds of the demo flights (not the presets' own seeds).
DEMO_SEEDS = {"ft1": 7101, "canyon": 7404}


def run_demo(out: str | Path, quick: bool = False) -> dict:
    """Simulate the demo flights and print their statistics.

    Parameters
    ----------
    out : path
        Output folder (flights in ``out/<preset>``, ``out/summary.json``).
    quick : bool
        Shorter flights (tests).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summary: dict = {"flights": {}}
    t0 = time.perf_counter()
    for preset, seed in DEMO_SEEDS.items():
        flight = out / preset
        if not (flight / "flight.yaml").exists():
            simulate_flight(preset, flight, seed=seed, duration_s=120.0 if quick else None, images=True,
                            progress=sys.stderr.isatty(), overwrite=True)
        entry: dict = {"seed": seed, "dir": str(flight)}
        if preset != "canyon":
            entry["stats"] = flight_statistics(flight)
            print_table(entry["stats"], f"{preset} (seed {seed}): paper Tables 2-4 statistics")
        summary["flights"][preset] = entry
    summary["runtime_s"] = time.perf_counter() - t0
    atomic_write_bytes(out / "summary.json", json.dumps(summary, indent=2).encode())
    print(f"demo written to {out}", file=sys.stderr)
    return summary
