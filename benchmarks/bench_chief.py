"""Chief/deputy EKF speed: a 6-min flight with a 100 Hz IMU, where the time goes, and peers.

Measured in one run, on one core (the machine is shared: the ratios are the result, absolute
times are indicative):

- the full ``los-cdgps`` run (truth LOS at 1 Hz, GNSS at 1 Hz, magnetometer until the first
  LOS, every LOS applied ~0.55 s late by re-propagation) — ``runtime_s`` and
  ``realtime_factor`` as ``coopnav estimate`` reports them (median of 3);
- peer 1, the same filter with the pure Joseph-form ``correct`` instead of filterpy's
  ``ExtendedKalmanFilter.update`` (DESIGN §7: is filterpy the bottleneck?);
- peer 2, strapdown integration alone (``filters.ins.integrate`` over the same samples): the
  floor any filter on this mechanization pays;
- a cProfile breakdown of one run by stage (own time of the functions of each stage).

Prints a table and writes ``benchmarks/out/bench_chief.json``.
"""

from __future__ import annotations

import cProfile
import json
import pstats
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from coopnav.estimation import common as cm  # noqa: E402
from coopnav.estimation.chief import ChiefConfig, run_chief  # noqa: E402
from coopnav.io import Flight  # noqa: E402
from coopnav.sim.simulate import simulate_flight  # noqa: E402

SEED = 777
DURATION_S = 360.0

# stage → predicate on (file, function name) of a profile entry
STAGES = (
    ("strapdown (ins._step)", lambda f, n: f.endswith("filters/ins.py") and n in ("_step", "_dcm_into")),
    ("covariance step (Phi P Phi' + Qd)", lambda f, n: f.endswith("filters/errorstate.py")
     and n in ("_flush", "_step_matrices", "discretize")),
    ("EKF update engine", lambda f, n: "filterpy" in f or (f.endswith("filters/errorstate.py") and n == "correct")),
    ("gating, injection, reset", lambda f, n: f.endswith("filters/errorstate.py")
     and n in ("_apply", "_inject", "_threshold", "_count", "_nominal", "_trusted")),
    ("measurement models", lambda f, n: "filters/models" in f or f.endswith("filters/measurements.py")),
    ("IMU loop, snapshots, replay", lambda f, n: f.endswith("filters/errorstate.py")
     and n in ("_advance", "_late", "_restore", "_take_snapshot", "_maybe_snapshot", "update", "<lambda>")),
    ("outputs (estimate_at)", lambda f, n: f.endswith("filters/errorstate.py") and n == "estimate_at"),
    ("building measurements (coopnav.estimation)", lambda f, n: "coopnav/estimation" in f),
    ("numpy / linalg", lambda f, n: "numpy" in f or f.startswith("~") or "<built-in" in n or "method '" in n),
)


def _profile(flight, cfg) -> tuple[dict, list]:
    prof = cProfile.Profile()
    prof.enable()
    run_chief(flight, cfg)
    prof.disable()
    st = pstats.Stats(prof)
    by_stage = {name: 0.0 for name, _ in STAGES}
    by_stage["other"] = 0.0
    top = []
    for (file, _line, name), (_cc, nc, tt, _ct, _callers) in st.stats.items():
        for stage, pred in STAGES:
            if pred(file, name):
                by_stage[stage] += tt
                break
        else:
            by_stage["other"] += tt
        top.append((tt, nc, f"{Path(file).name}:{name}"))
    top.sort(reverse=True)
    return by_stage, top[:12]


def main() -> None:
    out: dict = {"seed": SEED, "flight_duration_s": DURATION_S}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "ft1_6min"
        simulate_flight("ft1", path, seed=SEED, duration_s=DURATION_S, images=False, progress=False)
        flight = Flight.open(path)
        cfg = ChiefConfig.from_name("los-cdgps", los_seed=SEED)
        run_chief(flight, cfg)  # warm the table cache and the imports
        runs = {}
        for engine in ("filterpy", "joseph"):
            c = ChiefConfig.from_name("los-cdgps", los_seed=SEED, engine=engine)
            times = []
            for _ in range(3):
                r = run_chief(flight, c)
                times.append(r.summary["cpu_s"])
            runs[engine] = (statistics.median(times), r.summary)
        imu = cm.load_imu(flight, "chief")
        fixes = cm.load_gnss_fixes(flight, "chief")
        state0, _, _ = cm.initial_state(imu, fixes, cm.ahrs_attitude(flight, "chief"))
        env, _ = cm.environment(flight)
        from filters.ins import integrate

        t0 = time.process_time()
        integrate(state0, imu.t, imu.w_b, imu.f_b, env)
        t_ins = time.process_time() - t0
        by_stage, top = _profile(flight, cfg)
    s = runs["filterpy"][1]
    dur = s["duration_s"]
    out.update({
        "imu_samples": int(dur * 100) + 1,
        "los_used": s["los_used"],
        "late_replayed": s["late_replayed"],
        "runtime_s": runs["filterpy"][0],
        "realtime_factor": dur / runs["filterpy"][0],
        "runtime_joseph_s": runs["joseph"][0],
        "ratio_filterpy_over_joseph": runs["filterpy"][0] / runs["joseph"][0],
        "strapdown_only_s": t_ins,
        "ratio_filter_over_strapdown": runs["filterpy"][0] / t_ins,
        "profile_own_time_s": by_stage,
        "profile_top": [{"own_s": tt, "calls": nc, "function": fn} for tt, nc, fn in top],
        "heading_rmse_deg": s["heading_rmse_deg"],
    })
    print(f"{'quantity':<44} value")
    for k, v in out.items():
        if isinstance(v, float):
            print(f"{k:<44} {v:.4g}")
        elif isinstance(v, int):
            print(f"{k:<44} {v}")
    total = sum(by_stage.values())
    print(f"\n{'profile: stage (own time)':<44} {'s':>7} {'share':>6}")
    for k, v in sorted(by_stage.items(), key=lambda kv: -kv[1]):
        print(f"{k:<44} {v:7.3f} {100 * v / total:5.1f}%")
    print(f"\n{'profile: top functions':<44} {'s':>7} {'calls':>8}")
    for tt, nc, fn in top:
        print(f"{fn:<44} {tt:7.3f} {nc:8d}")
    d = Path(__file__).resolve().parent / "out"
    d.mkdir(exist_ok=True)
    (d / "bench_chief.json").write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
