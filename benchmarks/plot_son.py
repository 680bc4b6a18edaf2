"""Son position error per configuration on one canyon flight → ``docs/img/son_errors.png`` (+ JSON).

``python benchmarks/plot_son.py [--seed 9101] [--out docs/img/son_errors.png]``

Simulates the canyon preset with ``--seed`` (geometry only) and its full-sky twin, runs every
configuration of :data:`coopnav.estimation.son.CONFIGS` with the default initialisation
(``auto``: the father + LOS here) and with the ``aligned`` start, and plots the 3-D position
error against time, one panel per initialisation (log scale: ``ins`` drifts by kilometres).
Writes the RMSEs to ``benchmarks/out/son_errors.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from coopnav.estimation.son import CONFIGS, SonConfig, full_sky_flight, run_son  # noqa: E402
from coopnav.io import Flight  # noqa: E402
from coopnav.sim.simulate import simulate_flight  # noqa: E402

SHOWN = ("ins", "ins+pr2", "ins+los+pr0", "ins+los+pr1", "ins+los+pr2", "ins+los+pr3", "ins+los+pr4", "gnss-ins")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=9101)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "img" / "son_errors.png")
    a = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        simulate_flight("canyon", Path(tmp) / "c", seed=a.seed, images=False, progress=False)
        fl = Flight.open(Path(tmp) / "c")
        twin = Flight.open(full_sky_flight(fl, Path(tmp) / "full"))
        for init in ("auto", "aligned"):
            res[init] = {}
            for name in CONFIGS:
                cfg = SonConfig.from_name(name, los_seed=a.seed, init_seed=a.seed, init_mode=init)
                r = run_son(twin if cfg.full_sky else fl, cfg)
                res[init][name] = {"t": r.series["t"], "err": np.linalg.norm(r.series["e_pos"], axis=1),
                                   "summary": {k: r.summary[k] for k in ("pos_rmse_m", "horiz_rmse_m", "vert_rmse_m",
                                                                         "pos_max_m", "nees_mean",
                                                                         "heading_rmse_deg")}}
    fig, axes = plt.subplots(2, 1, figsize=(8.0, 7.0), sharex=True)
    colors = {n: f"C{i}" for i, n in enumerate(SHOWN)}
    for ax, init in zip(axes, ("auto", "aligned")):
        for name in SHOWN:
            d = res[init][name]
            ls = "--" if name == "gnss-ins" else "-"
            ax.semilogy(d["t"], np.maximum(d["err"], 1e-2), lw=1.0, ls=ls, color=colors[name],
                        label=f"{name} ({d['summary']['pos_rmse_m']:.3g} m)")
        ax.set_ylim(0.1, 2e4)
        ax.set_ylabel("3-D position error (m)")
        what = "father + LOS + baro start (auto)" if init == "auto" else "aligned start (heading 1°, gyro 50°/h)"
        ax.set_title(f"son EKF, canyon seed {a.seed}: {what}; legend: RMSE", fontsize=9)
        ax.grid(True, which="both", lw=0.3, alpha=0.5)
        ax.legend(fontsize=7, loc="upper left", ncol=2)
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.out, dpi=110)
    figures = {"seed": a.seed, "plot": str(a.out),
               "rmse": {init: {n: d["summary"] for n, d in res[init].items()} for init in res}}
    d = ROOT / "benchmarks" / "out"
    d.mkdir(exist_ok=True)
    (d / "son_errors.json").write_text(json.dumps(figures, indent=2))
    print(f"{'config':<14} {'auto RMSE m':>12} {'aligned RMSE m':>15}")
    for n in CONFIGS:
        au, al = res["auto"][n]["summary"], res["aligned"][n]["summary"]
        print(f"{n:<14} {au['pos_rmse_m']:12.2f} {al['pos_rmse_m']:15.2f}")
    print(f"plot {a.out}")


if __name__ == "__main__":
    main()
