"""Factor graphs (GTSAM) against the EKFs: speed, where the time goes, and accuracy.

Measured side by side in one run, on one core (the machine is shared: ratios are the result,
absolute times indicative):

1. **Speed** — a 6-min ft1 flight (100 Hz IMU, LOS at 1 Hz, config ``los-cdgps``, truth LOS):
   the chief EKF (``run_chief``) against iSAM2 with keyframes at the camera exposures (1 Hz),
   the same with keyframes at camera ∪ GNSS epochs (2 Hz), and the batch solver; and the
   5-min canyon flight (son, ``ins+los+pr2``) EKF against iSAM2. Median of 3 runs; the
   ``realtime_factor`` is flight time / run time as ``coopnav estimate`` reports it.
2. **Where the time goes** — a cProfile of the 1 Hz iSAM2 run by stage: GTSAM's C++ (the
   ``ISAM2.update`` elimination, preintegration, ``predict``, marginals: the own time of the
   pybind calls, which excludes the Python callbacks they make), the Python error functions of
   the ``CustomFactor``s (called from C++ at every (re)linearisation), the Python that creates
   factors, preintegrates and predicts outputs, and the measurement building shared with the
   EKF.
3. **Accuracy** (issue 7's acceptance) — ft1 and ft1-2dep (``los-cdgps``: heading RMSE) and
   canyon (``ins+los+pr2``: 3-D position RMSE) on seeds that are not the presets', EKF vs iSAM2
   vs batch, with the checks ``batch ≤ ekf`` and ``isam2 ≤ 1.1 ekf``. On the canyon the EKF of
   the checks is that of the graph's model (``son.NO_STATES``: no Gauss–Markov states, no
   Doppler); the full son EKF is reported beside it (``ekf_full``).

``--speed`` / ``--accuracy`` run one part only (the JSON keeps the other part's last result);
``--seeds N`` (default 3, at most 5). Prints tables and writes ``benchmarks/out/bench_graph.json``.
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import json
import pstats
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from coopnav.estimation import chief as ch  # noqa: E402
from coopnav.estimation import graph as gr  # noqa: E402
from coopnav.estimation import son as sn  # noqa: E402
from coopnav.io import Flight  # noqa: E402
from coopnav.sim.simulate import simulate_flight  # noqa: E402

SPEED_SEED, SPEED_DURATION_S = 7101, 360.0
SON_SPEED_SEED = 7301
#: acceptance seeds (none of them is a preset's: ft1 1001, ft1-2dep 1201, canyon 4004)
ACC_SEEDS = {"ft1": (7111, 7112, 7113, 7114, 7115), "ft1-2dep": (7211, 7212, 7213, 7214, 7215),
             "canyon": (7311, 7312, 7313, 7314, 7315)}

_CB = {"error", "error_offset", "chief_los_residual", "father_los_residual", "mag_residual", "baro_residual",
       "gnss_position_residual", "gnss_velocity_residual", "pseudorange_residual", "_unit_and_projector", "skew",
       "_cross", "res"}
STAGES = (
    ("GTSAM C++ (update/elimination, preintegration, predict, marginals)",
     lambda f, n: f == "~" and "gtsam" in n),
    ("Python CustomFactor callbacks (error functions)",
     lambda f, n: f.endswith("filters/graph/factors.py") and n in _CB),
    ("Python factor creation (noise, anchors)", lambda f, n: f.endswith("filters/graph/factors.py")
     or (f.endswith("filters/graph/builder.py") and n in ("measurement_factor", "anchor", "keyframe_of"))),
    ("Python preintegration feed (samples, loop)", lambda f, n: f.endswith("filters/graph/builder.py")),
    ("Python iSAM2 driver, records", lambda f, n: f.endswith("filters/graph/solvers.py") and n != "outputs"),
    ("outputs (filters.ins + covariance propagation)", lambda f, n: (f.endswith("filters/graph/solvers.py")
                                                                     and n == "outputs") or f.endswith("filters/ins.py")
     or f.endswith("filters/errorstate.py")),
    ("building measurements (coopnav.estimation, shared with the EKF)", lambda f, n: "coopnav/" in f),
    ("numpy / other built-ins", lambda f, n: "numpy" in f or f == "~"),
)


def _flight(tmp: Path, preset: str, seed: int, duration=None) -> Flight:
    out = tmp / f"{preset}_s{seed}"
    if not (out / "flight.yaml").is_file():
        simulate_flight(preset, out, seed=seed, duration_s=duration, images=False, progress=False, overwrite=True)
    return Flight.open(out)


def _median_run(fn, n=3) -> tuple[float, dict]:
    walls, last = [], None
    for _ in range(n):
        t = time.perf_counter()
        last = fn()
        walls.append(time.perf_counter() - t)
    return statistics.median(walls), last.summary


def _profile(fn) -> tuple[dict, list, float]:
    prof = cProfile.Profile()
    t = time.perf_counter()
    prof.enable()
    fn()
    prof.disable()
    wall = time.perf_counter() - t
    st = pstats.Stats(prof)
    by = {name: 0.0 for name, _ in STAGES}
    by["other Python"] = 0.0
    top = []
    for (file, _line, name), (_cc, nc, tt, _ct, _callers) in st.stats.items():
        for stage, pred in STAGES:
            if pred(file, name):
                by[stage] += tt
                break
        else:
            by["other Python"] += tt
        top.append((tt, nc, f"{Path(file).name}:{name}"))
    top.sort(reverse=True)
    return by, top[:14], wall


def speed(tmp: Path) -> dict:
    fl = _flight(tmp, "ft1", SPEED_SEED, SPEED_DURATION_S)
    cfg = ch.config_from_options("los-cdgps", {"los": "truth"}, fl)
    rows = {}
    cases = {
        "ekf": lambda: ch.run_chief(fl, cfg),
        "isam2 (1 Hz keyframes: camera)": lambda: gr.run_chief(fl, cfg, "isam2", gr.GraphConfig(keyframes="camera")),
        "isam2 (2 Hz keyframes: camera+GNSS)": lambda: gr.run_chief(fl, cfg, "isam2",
                                                                     gr.GraphConfig(keyframes="union")),
        "batch (1 Hz, incl. its iSAM2 pass)": lambda: gr.run_chief(fl, cfg, "batch"),
    }
    for name, fn in cases.items():
        wall, s = _median_run(fn)
        rows[name] = {"wall_s": wall, "runtime_s": s["runtime_s"], "realtime_factor": s["realtime_factor"],
                      "heading_rmse_deg": s["heading_rmse_deg"], "keyframes": s.get("keyframes")}
    flc = _flight(tmp, "canyon", SON_SPEED_SEED)
    cfs = sn.config_from_options("ins+los+pr2", {"los": "truth"}, flc)
    for name, fn in {"son ekf": lambda: sn.run_son(flc, cfs),
                     "son isam2 (1 Hz keyframes: camera)": lambda: gr.run_son(flc, cfs, "isam2")}.items():
        wall, s = _median_run(fn)
        rows[name] = {"wall_s": wall, "runtime_s": s["runtime_s"], "realtime_factor": s["realtime_factor"],
                      "pos_rmse_m": s["pos_rmse_m"], "keyframes": s.get("keyframes")}
    by, top, wall = _profile(lambda: gr.run_chief(fl, cfg, "isam2"))
    by_son, top_son, wall_son = _profile(lambda: gr.run_son(flc, cfs, "isam2"))
    e, i1 = rows["ekf"], rows["isam2 (1 Hz keyframes: camera)"]
    out = {"seed": SPEED_SEED, "duration_s": SPEED_DURATION_S, "rows": rows,
           "isam2_over_ekf_runtime": i1["runtime_s"] / e["runtime_s"],
           "son_isam2_over_ekf_runtime": rows["son isam2 (1 Hz keyframes: camera)"]["runtime_s"]
           / rows["son ekf"]["runtime_s"],
           "profile_chief": {"wall_s_profiled": wall, "by_stage_s": by, "top": top},
           "profile_son": {"wall_s_profiled": wall_son, "by_stage_s": by_son, "top": top_son}}
    print(f"speed: ft1 {SPEED_DURATION_S:.0f} s (seed {SPEED_SEED}), canyon 300 s (seed {SON_SPEED_SEED}); "
          "median of 3", file=sys.stderr)
    print(f"  {'method':40s} {'runtime_s':>10s} {'x realtime':>10s} {'keyframes':>9s}  accuracy", file=sys.stderr)
    for name, r in rows.items():
        acc = (f"heading {r['heading_rmse_deg']:.4f} deg" if "heading_rmse_deg" in r
               else f"pos {r['pos_rmse_m']:.2f} m")
        print(f"  {name:40s} {r['runtime_s']:10.2f} {r['realtime_factor']:10.1f} {str(r['keyframes']):>9s}  {acc}",
              file=sys.stderr)
    print(f"  iSAM2 / EKF runtime: chief {out['isam2_over_ekf_runtime']:.1f}x, son "
          f"{out['son_isam2_over_ekf_runtime']:.1f}x", file=sys.stderr)
    for label, b, w in (("chief", by, wall), ("son", by_son, wall_son)):
        print(f"where the time goes ({label} iSAM2, profiled {w:.2f} s; own time by stage):", file=sys.stderr)
        tot = sum(b.values())
        for k, v in sorted(b.items(), key=lambda kv: -kv[1]):
            print(f"  {k:66s} {v:7.2f} s  {100 * v / tot:5.1f} %", file=sys.stderr)
    return out


def accuracy(tmp: Path, n_seeds: int) -> dict:
    rows, checks = [], []
    for preset, seeds in ACC_SEEDS.items():
        for seed in seeds[:n_seeds]:
            fl = _flight(tmp, preset, seed)
            if preset == "canyon":
                cfg = sn.config_from_options("ins+los+pr2", {"los": "truth"}, fl)
                # the graph solves the son model without the Gauss–Markov states and the Doppler
                # (sn.NO_STATES): the checks compare it with the EKF of that model; the full EKF
                # is reported beside it
                runs = {"ekf": sn.run_son(fl, cfg.replace_flat(**sn.NO_STATES)), "isam2": gr.run_son(fl, cfg, "isam2"),
                        "batch": gr.run_son(fl, cfg, "batch"), "ekf_full": sn.run_son(fl, cfg)}
                key = "pos_rmse_m"
            else:
                cfg = ch.config_from_options("los-cdgps", {"los": "truth"}, fl)
                runs = {"ekf": ch.run_chief(fl, cfg), "isam2": gr.run_chief(fl, cfg, "isam2"),
                        "batch": gr.run_chief(fl, cfg, "batch")}
                key = "heading_rmse_deg"
            r = {"preset": preset, "seed": seed, "metric": key}
            for m, run in runs.items():
                s = run.summary
                r[m] = {k: s.get(k) for k in (key, "nees_mean", "nees_in_95_pct", "los_used", "los_rejected",
                                               "pr_used", "runtime_s", "realtime_factor") if k in s}
            ok_b = r["batch"][key] <= r["ekf"][key]
            ok_i = r["isam2"][key] <= 1.1 * r["ekf"][key]
            r["batch_le_ekf"], r["isam2_within_10pct"] = bool(ok_b), bool(ok_i)
            rows.append(r)
            checks.append(ok_b and ok_i)
            shutil_rmtree(fl.root)
    print("accuracy (los-cdgps heading RMSE deg for ft1/ft1-2dep, ins+los+pr2 3-D position RMSE m for canyon):",
          file=sys.stderr)
    head = (f"  {'preset':9s} {'seed':>5s} {'ekf':>9s} {'isam2':>9s} {'batch':>9s} {'ekf full':>9s}"
            f"  {'NEES ekf/isam2/batch':>22s}")
    print(head + "  checks  (son: ekf = the graph's model, sn.NO_STATES; ekf full = with the states)",
          file=sys.stderr)
    for r in rows:
        k = r["metric"]
        nees = "/".join(f"{r[m]['nees_mean']:.1f}" for m in ("ekf", "isam2", "batch"))
        full = f"{r['ekf_full'][k]:9.4f}" if "ekf_full" in r else f"{'':9s}"
        print(f"  {r['preset']:9s} {r['seed']:5d} {r['ekf'][k]:9.4f} {r['isam2'][k]:9.4f} {r['batch'][k]:9.4f} {full}  "
              f"{nees:>22s}  batch<=ekf {'ok' if r['batch_le_ekf'] else 'FAIL'}, "
              f"isam2<=1.1ekf {'ok' if r['isam2_within_10pct'] else 'FAIL'}", file=sys.stderr)
    return {"rows": rows, "all_pass": all(checks)}


def shutil_rmtree(path: Path) -> None:
    import shutil

    shutil.rmtree(path, ignore_errors=True)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speed", action="store_true", help="speed and profile only")
    ap.add_argument("--accuracy", action="store_true", help="accuracy only")
    ap.add_argument("--seeds", type=int, default=3, help="seeds per preset for the accuracy part (max 5)")
    args = ap.parse_args(argv)
    both = not (args.speed or args.accuracy)
    out: dict = {}
    with tempfile.TemporaryDirectory(prefix="bench-graph-") as tmp:
        tmp = Path(tmp)
        if both or args.speed:
            out["speed"] = speed(tmp)
        if both or args.accuracy:
            out["accuracy"] = accuracy(tmp, max(1, min(args.seeds, 5)))
    dest = Path(__file__).resolve().parent / "out"
    dest.mkdir(exist_ok=True)
    path = dest / "bench_graph.json"
    if not both and path.is_file():  # one part re-measured: keep the other's last result
        with contextlib.suppress(ValueError):
            out = {**json.loads(path.read_text()), **out}
    path.write_text(json.dumps(out, indent=1, default=float))
    print(f"wrote {dest / 'bench_graph.json'}", file=sys.stderr)


if __name__ == "__main__":
    main()
