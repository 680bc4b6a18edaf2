"""Issue 5's accuracy criteria on fresh seeds: the chief EKF fed by the vision front-end.

For each seed this simulates an ``ft1`` and an ``ft1-2dep`` flight with rendered frames, runs
the tracker (``coopnav track``), then the chief EKF (``coopnav estimate --case chief``) with

- ``los-cdgps`` and vision LOS (the acceptance row: heading, roll, pitch RMSE ≤ 0.10° on ft1,
  heading ≤ 0.05° on ft1-2dep);
- ``los-cdgps`` with truth LOS on the same flight (what the filter reaches with a perfect
  tracker);
- ``gnss-ins-mag`` (the magnetometer-limited heading, degrees);
- ``los-cdgps`` with 10 % of the vision LOS replaced by one 2° off (heading worse by < 20 %,
  every injected one rejected).

Usage::

    python tools/chief_acceptance.py --seeds 8101 8102 8103 [--work DIR] [--keep]

Prints one table and writes ``DIR/chief_acceptance.json``. Each flight takes about a minute
to render and track on one core.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from coopnav.estimation import chief as ch  # noqa: E402
from coopnav.pipeline.track import run_tracker  # noqa: E402
from coopnav.sim.simulate import simulate_flight  # noqa: E402

KEYS = ("heading_rmse_deg", "roll_rmse_deg", "pitch_rmse_deg", "heading_max_deg", "nees_mean", "los_used",
        "los_rejected", "recoveries", "alignments")


def _estimate(flight: Path, config: str, **opts) -> dict:
    s = ch.estimate(flight, "ekf", config=config, **opts)
    return {k: s[k] for k in KEYS if k in s} | {"los_frames": s.get("los_frames")}


def measure(flight: Path) -> dict:
    """Tracker figures and the four filter rows of one rendered flight."""
    _, tr = run_tracker(flight, progress=False)
    row = {"tracker": {k: tr[k] for k in ("CD", "MD", "FA", "WD", "FA_WD", "fps") if k in tr}}
    row["vision"] = _estimate(flight, "los-cdgps", los="vision")
    row["truth"] = _estimate(flight, "los-cdgps", los="truth")
    row["mag"] = _estimate(flight, "gnss-ins-mag")
    row["outliers"] = _estimate(flight, "los-cdgps", los="vision", outlier_frac=0.1)
    h0, h1 = row["vision"]["heading_rmse_deg"], row["outliers"]["heading_rmse_deg"]
    row["outliers"]["heading_change_pct"] = 100.0 * (h1 / h0 - 1.0)
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[8101, 8102, 8103])
    ap.add_argument("--presets", nargs="+", default=["ft1", "ft1-2dep"])
    ap.add_argument("--work", type=Path, default=None, help="folder for the flights (default: a temporary one)")
    ap.add_argument("--keep", action="store_true", help="keep the flights")
    args = ap.parse_args(argv)
    work = args.work or Path(tempfile.mkdtemp(prefix="chief_acc_"))
    work.mkdir(parents=True, exist_ok=True)
    out: dict = {}
    print(f"{'flight':>16} {'CD':>5} {'WD':>5} | {'hdg vis':>7} {'roll':>6} {'pitch':>6} {'rec':>3} | "
          f"{'hdg truth':>9} | {'hdg mag':>7} | {'outl %':>6} {'rej':>4}")
    for preset in args.presets:
        for seed in args.seeds:
            name = f"{preset}_{seed}"
            flight = work / name
            if not (flight / "flight.yaml").is_file():
                simulate_flight(preset, flight, seed=seed, images=True, progress=False)
            r = measure(flight)
            out[name] = r
            v, o = r["vision"], r["outliers"]
            print(f"{name:>16} {r['tracker']['CD']:5.1f} {r['tracker']['WD']:5.1f} | {v['heading_rmse_deg']:7.3f} "
                  f"{v['roll_rmse_deg']:6.3f} {v['pitch_rmse_deg']:6.3f} {v['recoveries']:3d} | "
                  f"{r['truth']['heading_rmse_deg']:9.3f} | {r['mag']['heading_rmse_deg']:7.2f} | "
                  f"{o['heading_change_pct']:+6.1f} {o['los_rejected']:4d}", flush=True)
            if not args.keep:
                shutil.rmtree(flight, ignore_errors=True)
    (work / "chief_acceptance.json").write_text(json.dumps(out, indent=1, default=float))
    print(f"written {work / 'chief_acceptance.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
