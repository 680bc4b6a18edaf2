"""Father/son EKF: runtime and realtime factor on a 5-min canyon flight, side by side with peers;
``--acceptance`` also measures the issue-6 accuracy criteria on seeds nobody tuned on.

Runtime peers, all in the same run on the same flight (one process, one core):

- ``ins``: the strapdown mechanization + covariance propagation alone (no measurement), i.e.
  what any filter on this IMU must pay;
- ``ins+los+pr2`` with the ``joseph`` engine (the pure-function Joseph update of
  :func:`filters.errorstate.correct`) instead of filterpy's ``ExtendedKalmanFilter.update``;
- ``ins+los+pr2`` without shadow matching (what the city-model constraint costs).

Each configuration is run ``--repeat`` times (default 3) and the fastest wall time is kept
(the machine is shared: the minimum is the least disturbed). ``realtime_factor`` = flight
duration / run time; the ratios to ``ins`` say what the aiding costs.

``--acceptance [--seeds S …]`` simulates each seed (canyon preset) with three data links —
the preset's, a perfect one (no drop-out, no latency), and a degraded one (30 % drop-outs,
0.3 s latency) — and reports, per seed and per initialisation (``auto``: fix/father;
``aligned``: the son enters the canyon aligned, see ``docs/son.md``):

- ``ins+los+pr2`` RMSE / ``gnss-ins`` RMSE (criterion ≤ 1.5);
- ``ins`` RMSE / ``ins+los+pr0`` RMSE (criterion ≥ 10; ``ins+los+pr0`` max error reported);
- degraded-link / perfect-link RMSE of ``ins+los+pr2`` − 1 (criterion < 25 %);
- ``ins+los+pr2`` without shadow matching (``noSM``: ``--no-shadow``), on the same flights;
- the same ``ins+los+pr2`` and ``gnss-ins`` with the previous filter design as a peer
  (:data:`LEGACY`: near-constant errors as memory-inflated noise, no Doppler, no bias states),
  on the same flights in the same run.

Prints tables; writes ``benchmarks/out/son.json`` (runtime) and
``benchmarks/out/son_acceptance.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from coopnav.estimation.son import LEGACY, SonConfig, full_sky_flight, run_son  # noqa: E402
from coopnav.io import Flight  # noqa: E402
from coopnav.sim.simulate import simulate_flight  # noqa: E402

OUT = Path(__file__).resolve().parent / "out"
PERFECT = {"drop_prob": 0.0, "latency_s": 0.0, "latency_jitter_s": 0.0}
DEGRADED = {"drop_prob": 0.3, "latency_s": 0.3}


def runtime(tmp: Path, seed: int, repeat: int) -> dict:
    out = tmp / "rt"
    simulate_flight("canyon", out, seed=seed, images=False, progress=False, overwrite=True)
    fl = Flight.open(out)
    twin = Flight.open(full_sky_flight(fl, tmp / "rt_full"))
    cases = {
        "ins": (fl, SonConfig.from_name("ins", los_seed=seed)),
        "ins+los+pr2": (fl, SonConfig.from_name("ins+los+pr2", los_seed=seed)),
        "ins+los+pr2/joseph": (fl, SonConfig.from_name("ins+los+pr2", los_seed=seed, engine="joseph")),
        "ins+los+pr2/no-shadow": (fl, SonConfig.from_name("ins+los+pr2", los_seed=seed, shadow_enabled=False)),
        "ins+los+pr2/legacy": (fl, SonConfig.from_name("ins+los+pr2", los_seed=seed, **LEGACY)),
        "ins+los+pr4": (fl, SonConfig.from_name("ins+los+pr4", los_seed=seed)),
        "gnss-ins": (twin, SonConfig.from_name("gnss-ins", los_seed=seed)),
    }
    rows = {}
    for name, (f, cfg) in cases.items():
        best = None
        for _ in range(repeat):
            s = run_son(f, cfg).summary
            if best is None or s["runtime_s"] < best["runtime_s"]:
                best = s
        rows[name] = {k: best[k] for k in ("runtime_s", "cpu_s", "realtime_factor", "duration_s", "los_used",
                                           "pr_used", "late_replayed")}
        # the machine is shared: CPU time is what the filter costs when others compete for the cores
        rows[name]["realtime_factor_cpu"] = best["duration_s"] / best["cpu_s"]
    base = rows["ins"]["runtime_s"]
    for r in rows.values():
        r["ratio_to_ins"] = r["runtime_s"] / base
    print(f"runtime, canyon seed {seed}, {rows['ins']['duration_s']:.0f} s flight, best of {repeat}")
    print(f"  {'config':<20} {'runtime_s':>9} {'cpu_s':>7} {'realtime':>9} {'rt(cpu)':>8} {'x ins':>6} {'LOS':>5} "
          f"{'PR':>5} {'replays':>7}")
    for k, r in rows.items():
        print(f"  {k:<20} {r['runtime_s']:9.3f} {r['cpu_s']:7.3f} {r['realtime_factor']:9.1f} "
              f"{r['realtime_factor_cpu']:8.1f} {r['ratio_to_ins']:6.2f} {r['los_used']:5d} {r['pr_used']:5d} "
              f"{r['late_replayed']:7d}")
    return {"seed": seed, "repeat": repeat, "rows": rows}


def _run(flight, name, seed, init, **kw):
    cfg = SonConfig.from_name(name, los_seed=seed, init_seed=seed, init_mode=init, **kw)
    return run_son(flight, cfg).summary


def acceptance(tmp: Path, seeds: list[int]) -> dict:
    res = []
    for seed in seeds:
        flights = {}
        for tag, over in (("preset", None), ("perfect", PERFECT), ("degraded", DEGRADED)):
            out = tmp / f"s{seed}_{tag}"
            simulate_flight("canyon", out, seed=seed, images=False, progress=False, overwrite=True,
                            overrides={"link": over} if over else None)
            flights[tag] = Flight.open(out)
        twin = Flight.open(full_sky_flight(flights["preset"], tmp / f"s{seed}_full"))
        for init in ("auto", "aligned"):
            row = {"seed": seed, "init": init}
            for name in ("ins", "ins+los+pr0", "ins+los+pr2"):
                s = _run(flights["preset"], name, seed, init)
                row[name] = {k: s[k] for k in ("pos_rmse_m", "horiz_rmse_m", "vert_rmse_m", "pos_max_m", "nees_mean",
                                               "heading_rmse_deg")}
            cfg = replace(SonConfig.from_name("gnss-ins", los_seed=seed, init_seed=seed, init_mode=init))
            s = run_son(twin, cfg).summary
            row["gnss-ins"] = {k: s[k] for k in ("pos_rmse_m", "horiz_rmse_m", "vert_rmse_m", "pos_max_m", "nees_mean",
                                                 "heading_rmse_deg")}
            s = _run(flights["preset"], "ins+los+pr2", seed, init, shadow_enabled=False)
            row["pr2_no_shadow"] = {k: s[k] for k in ("pos_rmse_m", "horiz_rmse_m", "vert_rmse_m", "nees_mean",
                                                      "heading_rmse_deg")}
            for tag in ("perfect", "degraded"):
                s = _run(flights[tag], "ins+los+pr2", seed, init)
                row[f"pr2_{tag}"] = {k: s[k] for k in ("pos_rmse_m", "nees_mean", "los_used", "los_rejected")}
                row[f"pr2_{tag}"]["frames"] = s["los_frames"]
            for name, f in (("ins+los+pr2", flights["preset"]), ("gnss-ins", twin)):
                kw = {k: v for k, v in LEGACY.items() if name != "gnss-ins" or not k.startswith("los_")}
                s = _run(f, name, seed, init, **kw)
                row[f"legacy {name}"] = {k: s[k] for k in ("pos_rmse_m", "nees_mean", "heading_rmse_deg")}
            row["ratio_pr2_gnss"] = row["ins+los+pr2"]["pos_rmse_m"] / row["gnss-ins"]["pos_rmse_m"]
            row["no_shadow_ratio_pr2_gnss"] = row["pr2_no_shadow"]["pos_rmse_m"] / row["gnss-ins"]["pos_rmse_m"]
            row["legacy_ratio_pr2_gnss"] = (row["legacy ins+los+pr2"]["pos_rmse_m"]
                                            / row["legacy gnss-ins"]["pos_rmse_m"])
            row["ratio_ins_pr0"] = row["ins"]["pos_rmse_m"] / row["ins+los+pr0"]["pos_rmse_m"]
            row["link_worsening_pct"] = 100.0 * (row["pr2_degraded"]["pos_rmse_m"] / row["pr2_perfect"]["pos_rmse_m"]
                                                 - 1.0)
            res.append(row)
    print("acceptance (canyon): RMSE m; criteria pr2/gnss <= 1.5, ins/pr0 >= 10, link < 25 %")
    print(f"  {'seed':>5} {'init':<8} {'ins':>9} {'pr0':>6} {'pr0max':>6} {'pr2':>6} {'gnss':>6} {'pr2/gnss':>8} "
          f"{'ins/pr0':>8} {'perf':>6} {'degr':>6} {'link%':>6} {'hdg2':>5} {'nees2':>6} | {'noSM':>6} {'noSM/g':>6} "
          f"| {'L pr2':>6} {'L gnss':>6} {'L ratio':>7}")
    for r in res:
        print(f"  {r['seed']:>5} {r['init']:<8} {r['ins']['pos_rmse_m']:9.0f} {r['ins+los+pr0']['pos_rmse_m']:6.2f} "
              f"{r['ins+los+pr0']['pos_max_m']:6.1f} {r['ins+los+pr2']['pos_rmse_m']:6.2f} "
              f"{r['gnss-ins']['pos_rmse_m']:6.2f} {r['ratio_pr2_gnss']:8.2f} {r['ratio_ins_pr0']:8.0f} "
              f"{r['pr2_perfect']['pos_rmse_m']:6.2f} {r['pr2_degraded']['pos_rmse_m']:6.2f} "
              f"{r['link_worsening_pct']:6.1f} {r['ins+los+pr2']['heading_rmse_deg']:5.2f} "
              f"{r['ins+los+pr2']['nees_mean']:6.2f} | {r['pr2_no_shadow']['pos_rmse_m']:6.2f} "
              f"{r['no_shadow_ratio_pr2_gnss']:6.2f} | {r['legacy ins+los+pr2']['pos_rmse_m']:6.2f} "
              f"{r['legacy gnss-ins']['pos_rmse_m']:6.2f} {r['legacy_ratio_pr2_gnss']:7.2f}")
    return {"seeds": seeds, "rows": res}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=9201, help="seed of the runtime flight")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--acceptance", action="store_true", help="also measure the issue-6 accuracy criteria")
    ap.add_argument("--seeds", type=int, nargs="+", default=[9401, 9402, 9403, 9404, 9405], help="acceptance seeds")
    args = ap.parse_args(argv)
    OUT.mkdir(exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="bench-son-") as tmp:
        rt = runtime(Path(tmp), args.seed, args.repeat)
        (OUT / "son.json").write_text(json.dumps(rt, indent=2))
        if args.acceptance:
            acc = acceptance(Path(tmp), args.seeds)
            (OUT / "son_acceptance.json").write_text(json.dumps(acc, indent=2))


if __name__ == "__main__":
    main()
