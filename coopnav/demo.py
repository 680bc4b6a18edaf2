"""``coopnav demo``: the README's main job end to end on an embedded default.

1. Simulates two flights with fixed seeds (:data:`DEMO_SEEDS`): ``ft1`` **with rendered
   frames** (architecture 1, chief/deputy) and ``canyon`` (architecture 2, father/son)
   **without frames** — the son's LOS is the label's centroid with 0.5 px noise; rendering the
   canyon too would add ~30 s for no new kind of result (the vision front-end is exercised on
   ft1).
2. Runs :func:`coopnav.pipeline.run.run_pipeline` on each (:data:`DEMO_PLAN`): on ft1 the vision
   front-end, the τ_det detection sweep (Figure 13, 0.70–0.90 in steps of 0.02), the chief EKF
   in its three configurations and the factor graph (iSAM2 and batch) on the two LOS
   configurations; on canyon the son EKF in all twelve configurations and the graph on
   ``ins+los+pr0`` and ``ins+los+pr2``. The graph runs only on the configurations with a LOS
   to keep ``make demo`` well inside its 5-minute budget (a graph run costs 4–11 s against
   ~1.5 s for the EKF; measured timings are in ``summary.json`` under ``extra``).
3. Writes ``DIR/report.html`` (self-contained) and ``DIR/summary.json`` with
   :func:`coopnav.report.build_report`, and prints the headline table on stderr.

The two flights are processed in two processes in parallel when the machine has two cores or
more. Everything is resumable: flights already simulated with the same seed and duration and
stages already done are reused (``coopnav run``'s manifests), so a second ``make demo`` only
rebuilds the report.

``quick=True`` (tests): 120 s flights, a 3-value sweep, fewer son configurations.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from .report import build_report, format_cell

__all__ = ["DEMO_PLAN", "DEMO_SEEDS", "run_demo"]

#: fixed seeds of the demo flights (not the presets' own seeds)
DEMO_SEEDS = {"ft1": 7101, "canyon": 7404}

#: per flight: case, rendered frames, (methods, configs) passes, sweeps; ``quick`` variants
DEMO_PLAN: dict[str, dict] = {
    "ft1": {
        "case": "chief", "images": True,
        "passes": [(("ekf",), ("gnss-ins-mag", "los-dgps", "los-cdgps")),
                   (("isam2", "batch"), ("los-dgps", "los-cdgps"))],
        "sweeps": ("tau_det=0.70:0.90:0.02",),
        "quick": {"duration_s": 120.0, "sweeps": ("tau_det=0.78:0.86:0.04",)},
    },
    "canyon": {
        "case": "son", "images": False,
        "passes": [(("ekf",), None),  # every configuration
                   (("isam2", "batch"), ("ins+los+pr0", "ins+los+pr2"))],
        "sweeps": (),
        "quick": {"duration_s": 120.0,
                  "passes": [(("ekf",), ("ins", "ins+pr2", "ins+los+pr2", "gnss-ins")),
                             (("isam2", "batch"), ("ins+los+pr2",))]},
    },
}


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _flight_ok(path: Path, seed: int, duration_s: float | None, images: bool) -> bool:
    """Whether ``path`` already holds the demo flight (same seed, duration and rendering)."""
    from coopnav.io import Flight

    if not (path / "flight.yaml").is_file():
        return False
    try:
        meta = Flight.open(path).meta
    except (ValueError, OSError):
        return False
    if meta.seed != seed or bool(meta.images) != images:
        return False
    return duration_s is None or abs(float(meta.duration_s) - duration_s) < 1.0


def _branch(name: str, out: str, quick: bool) -> dict:
    """Simulate one demo flight (unless present) and run its pipeline passes; returns timings."""
    from coopnav.pipeline.run import run_pipeline
    from coopnav.sim.simulate import simulate_flight

    plan = DEMO_PLAN[name]
    q = plan["quick"] if quick else {}
    duration = q.get("duration_s")
    flight = Path(out) / name
    seed = DEMO_SEEDS[name]
    t0 = time.perf_counter()
    timings: dict = {}
    if _flight_ok(flight, seed, duration, plan["images"]):
        _log(f"[{name}] flight present ({flight}), not re-simulated")
        timings["simulate_s"] = 0.0
    else:
        _log(f"[{name}] simulating (seed {seed}{', with frames' if plan['images'] else ''}) ...")
        simulate_flight(name, flight, seed=seed, duration_s=duration, images=plan["images"], progress=False,
                        overwrite=True)
        timings["simulate_s"] = time.perf_counter() - t0
        _log(f"[{name}] simulated in {timings['simulate_s']:.1f} s")
    stages = []
    for i, (methods, configs) in enumerate(q.get("passes", plan["passes"])):
        res = run_pipeline(flight, plan["case"], methods, configs, sweeps=q.get("sweeps", plan["sweeps"]) if i == 0
                           else (), progress=False, log=lambda s, n=name: _log(f"[{n}] {s}"))
        stages += res["stages"]
    timings["pipeline_s"] = sum(s["wall_s"] for s in stages)
    timings["total_s"] = time.perf_counter() - t0
    return {"flight": str(flight), "timings": timings,
            "stages": [{k: s[k] for k in ("name", "status", "wall_s")} for s in stages]}


def _print_headline(rows: list[dict]) -> None:
    head = ["flight", "case", "method", "config", "figure", "value", "NEES mean", "NEES in 95%"]
    cells = [[r["flight"], r["case"], str(r["method"]), str(r["config"]), r["figure"], format_cell(r["value"]),
              format_cell(r["nees_mean"]), format_cell(r["nees_in_95_pct"])] for r in rows]
    widths = [max(len(h), *(len(c[i]) for c in cells)) if cells else len(h) for i, h in enumerate(head)]
    _log("  ".join(h.rjust(w) for h, w in zip(head, widths)))
    for c in cells:
        _log("  ".join(x.rjust(w) for x, w in zip(c, widths)))


def run_demo(out: str | Path, quick: bool = False) -> dict:
    """Simulate, process and report the demo flights.

    Parameters
    ----------
    out : path-like
        Output folder: the flights in ``out/ft1`` and ``out/canyon`` (their results in their
        ``results/``), ``out/report.html``, ``out/summary.json``, ``out/figures/``.
    quick : bool
        Shorter flights and fewer configurations (tests).

    Returns
    -------
    dict
        The content of ``out/summary.json`` (:func:`coopnav.report.build_report`), with
        ``extra`` = ``{"quick", "runtime_s", "branches"}`` (per-flight timings and stages).
    """
    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    names = list(DEMO_PLAN)
    branches: dict[str, dict] = {}
    if (os.cpu_count() or 1) >= 2:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        # spawn: a clean interpreter per branch (no forked threads of the parent)
        with ProcessPoolExecutor(max_workers=len(names), mp_context=mp.get_context("spawn")) as ex:
            futs = {n: ex.submit(_branch, n, str(out), quick) for n in names}
            for n in names:
                branches[n] = futs[n].result()
    else:
        for n in names:
            branches[n] = _branch(n, str(out), quick)
    t_rep = time.perf_counter()
    extra = {"quick": bool(quick), "branches": branches}
    summary = build_report([branches[n]["flight"] for n in names], out, title="coopnav demo — ft1 (chief/deputy) "
                           "and canyon (father/son)", extra=extra)
    report_s = time.perf_counter() - t_rep
    runtime = time.perf_counter() - t0
    summary["extra"]["report_s"] = report_s
    summary["extra"]["runtime_s"] = runtime
    from coopnav.pipeline.run import write_json

    write_json(out / "summary.json", summary)
    _log("")
    _print_headline(summary["headline"])
    _log(f"demo: {runtime:.1f} s (report {report_s:.1f} s) -> {out / 'report.html'}, {out / 'summary.json'}")
    return summary
