"""Sweep son-filter settings on canyon flights: ``ins+los+pr2`` against the ``gnss-ins`` twin.

Each variant is a set of :meth:`coopnav.estimation.son.SonConfig.from_name` overrides
(``shadow_apply_above=0.5``, ``shadow_enabled=false``, ``pr_memory_s=30`` …); every variant
runs on the same flights, whose ``gnss-ins`` RMSE is computed once. The figures of the shadow-
matching table of docs/son.md come from::

    python tools/son_sweep.py --seeds 9501 9503 9504 9508 9509 \\
        --variant off:shadow_enabled=false --variant 0.15:shadow_apply_above=0.15 \\
        --variant 0.5:shadow_apply_above=0.5

Flights are simulated into ``--work`` (default a temporary folder) unless already there. Prints
one row per variant: the ratio per flight and its mean, the mean horizontal RMSE and the mean
position NEES (χ²(3): 3 when consistent).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from coopnav.estimation.son import SonConfig, full_sky_flight, run_son  # noqa: E402
from coopnav.io import Flight  # noqa: E402
from coopnav.sim.simulate import simulate_flight  # noqa: E402


def _value(text: str):
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def parse_variant(spec: str) -> tuple[str, dict]:
    """``name:key=value,key=value`` → ``(name, {key: value})``; ``name:`` is the default."""
    name, sep, rest = spec.partition(":")
    if not sep or not name:
        raise ValueError(f"--variant {spec!r}: expected NAME:key=value[,key=value...]")
    over = {}
    for item in filter(None, rest.split(",")):
        k, eq, v = item.partition("=")
        if not eq or not k:
            raise ValueError(f"--variant {spec!r}: {item!r} is not key=value")
        over[k.strip()] = _value(v.strip())
    return name, over


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", required=True)
    ap.add_argument("--variant", action="append", default=[], help="NAME:key=value[,key=value] (repeatable)")
    ap.add_argument("--config", default="ins+los+pr2")
    ap.add_argument("--work", type=Path, default=None, help="where the flights are (kept)")
    args = ap.parse_args(argv)
    variants = [parse_variant(v) for v in args.variant] or [("default", {})]
    for _, over in variants:  # a typo fails now, not after the simulations
        SonConfig.from_name(args.config, **over)
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        gnss = {}
        for seed in args.seeds:
            d = work / f"canyon_{seed}"
            if not (d / "flight.yaml").is_file():
                simulate_flight("canyon", d, seed=seed, images=False, progress=False, overwrite=True)
            twin = work / f"canyon_{seed}_full"
            if not (twin / "flight.yaml").is_file():
                full_sky_flight(Flight.open(d), twin)
            cfg = SonConfig.from_name("gnss-ins", los_seed=seed, init_seed=seed)
            gnss[seed] = run_son(twin, cfg).summary["pos_rmse_m"]
        print(f"{args.config} / gnss-ins on seeds {' '.join(map(str, args.seeds))}")
        for name, over in variants:
            ratio, horiz, nees = [], [], []
            for seed in args.seeds:
                cfg = SonConfig.from_name(args.config, los_source="truth", los_seed=seed, init_seed=seed, **over)
                s = run_son(work / f"canyon_{seed}", cfg).summary
                ratio.append(s["pos_rmse_m"] / gnss[seed])
                horiz.append(s["horiz_rmse_m"])
                nees.append(s["nees_mean"])
            print(f"  {name:<16} ratios {' '.join(f'{r:.2f}' for r in ratio)}  mean {np.mean(ratio):.2f} | "
                  f"horizontal {np.mean(horiz):.2f} m | NEES {' '.join(f'{n:.1f}' for n in nees)}  "
                  f"mean {np.mean(nees):.1f}", flush=True)


if __name__ == "__main__":
    main()
