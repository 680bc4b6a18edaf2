"""Monte Carlo NEES of the chief/deputy EKF → ``docs/img/chief_nees.png`` (+ JSON figures).

``python benchmarks/plot_chief_nees.py [--runs 20] [--preset ft1] [--duration S] [--seed0 500]``

Top: the attitude NEES averaged over the runs at each 1-s epoch with its two-sided 95 % χ²
band (3 dof, N runs). Bottom: every run's heading error and the filter's ±1σ/±2σ heading
envelope (RMS over the runs), in degrees. Writes ``benchmarks/out/chief_nees.json``.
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

from coopnav.estimation.chief import ChiefConfig, monte_carlo  # noqa: E402


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--preset", default="ft1")
    ap.add_argument("--duration", type=float, default=None, help="flight duration, s (default: the preset's)")
    ap.add_argument("--seed0", type=int, default=500)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "img" / "chief_nees.png")
    a = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    seeds = list(range(a.seed0, a.seed0 + a.runs))
    with tempfile.TemporaryDirectory() as tmp:
        mc = monte_carlo(a.preset, seeds, tmp, ChiefConfig.from_name("los-cdgps"), duration_s=a.duration)
    rep = mc.report
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8.0, 6.4), sharex=True)
    ax1.plot(mc.t, rep.values, lw=1.0, color="C0", label=f"average NEES, {rep.n_runs} runs")
    ax1.axhline(rep.lo, color="k", ls="--", lw=0.8, label=f"95 % band [{rep.lo:.2f}, {rep.hi:.2f}]")
    ax1.axhline(rep.hi, color="k", ls="--", lw=0.8)
    ax1.axhline(3.0, color="0.6", lw=0.6)
    ax1.set_ylabel("attitude NEES (3 dof)")
    ax1.set_ylim(0, max(8.0, float(np.percentile(rep.values, 99)) * 1.1))
    ax1.set_title(f"chief EKF, {a.preset} los-cdgps (truth LOS 0.5 px): {100 * rep.fraction_inside:.1f} % of the "
                  f"epochs inside, mean {rep.mean:.2f}", fontsize=9)
    ax1.legend(fontsize=8, loc="upper right")
    for k in range(mc.err_deg.shape[0]):
        ax2.plot(mc.t, mc.err_deg[k, :, 2], lw=0.5, color="C1", alpha=0.5)
    sig = np.sqrt(np.mean(mc.sigma_deg[:, :, 2] ** 2, axis=0))
    for m, ls in ((1, "-"), (2, "--")):
        ax2.plot(mc.t, m * sig, color="k", lw=0.8, ls=ls, label=f"±{m}σ (filter)")
        ax2.plot(mc.t, -m * sig, color="k", lw=0.8, ls=ls)
    ax2.set_ylim(-0.15, 0.15)
    ax2.set_ylabel("heading error (deg)")
    ax2.set_xlabel("time (s)")
    ax2.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.out, dpi=110)
    after = mc.t >= 60.0
    figures = {
        "preset": a.preset, "runs": a.runs, "seeds": seeds, "duration_s": a.duration,
        "anees_mean": rep.mean, "fraction_inside": rep.fraction_inside, "band": [rep.lo, rep.hi],
        "heading_rmse_deg_per_run": np.sqrt(np.mean(mc.err_deg[:, after, 2] ** 2, axis=1)).tolist(),
        "roll_rmse_deg_per_run": np.sqrt(np.mean(mc.err_deg[:, after, 0] ** 2, axis=1)).tolist(),
        "pitch_rmse_deg_per_run": np.sqrt(np.mean(mc.err_deg[:, after, 1] ** 2, axis=1)).tolist(),
        "plot": str(a.out),
    }
    d = ROOT / "benchmarks" / "out"
    d.mkdir(exist_ok=True)
    (d / "chief_nees.json").write_text(json.dumps(figures, indent=2))
    print(f"ANEES mean {rep.mean:.3f}, {100 * rep.fraction_inside:.1f} % inside [{rep.lo:.2f}, {rep.hi:.2f}] "
          f"({rep.n_runs} runs); plot {a.out}")


if __name__ == "__main__":
    main()
