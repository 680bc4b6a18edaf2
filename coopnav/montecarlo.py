"""``coopnav montecarlo``: seeded Monte Carlo campaigns on dask.distributed, resumable.

A campaign runs ``N`` simulations of one preset with the seeds ``seed0, seed0 + 1, …,
seed0 + N − 1`` and, on each, one estimation (case, method, configuration); it aggregates the
figures of merit over the runs with confidence intervals and the average NEES over the runs
with its χ² band.

Execution. Every run is one task on a dask.distributed cluster: a ``LocalCluster`` of
``workers`` processes with one thread each by default (the filters are single-threaded Python:
processes, not threads, give the parallelism), or the running scheduler given as
``tcp://HOST:PORT``. A task simulates the flight into a temporary folder of its worker,
estimates, returns a small result (the summary row and the NEES/error series on a 1 s grid)
and deletes the folder; the *client* writes it, so the workers of a remote cluster need
coopnav installed but no shared file system.

Images. By default the flights are simulated **without images** and the LOS is the label's
centroid plus Gaussian pixel noise (``--los truth``, σ 0.5 px, seeded with the run's seed):
rendering and tracking cost ~10× the filter. ``images=True`` renders the frames and runs the
vision front-end on the worker (LOS ``vision``).

Resuming. The campaign folder holds ``campaign.json`` (the manifest: preset, case, method,
configuration, seed0, duration, images, the seeds, the code digest), one result file per run
``runs/seed_<seed>.json`` written atomically as soon as its task finishes, and ``summary.json``
(the aggregate). Re-running the same command computes only the seeds without a valid result
file (an interrupted campaign resumes where it stopped; a larger ``--runs`` extends it). A
result file whose key (parameters + code digest of :func:`coopnav.pipeline.run.code_digest`)
differs is recomputed; a folder made with other parameters is refused unless ``force``.

Aggregates (:func:`aggregate`): for each figure of merit the mean, sample standard deviation,
the 95 % confidence interval of the mean (Student t), median, min, max; for the RMSE figures
also the campaign RMSE ``sqrt(mean(rmse²))`` with the interval of ``mean(rmse²)`` carried
through the square root; the average NEES per epoch over the runs (attitude for the chief,
position for the son, 3 dof) after ``converge_s`` with the two-sided 95 % band of
χ²(3N)/N and the share of epochs inside it.
"""

from __future__ import annotations

import hashlib
import json
import math
import shutil
import signal
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "CampaignSpec",
    "DEFAULT_CONFIG",
    "DEFAULT_SEED0",
    "FIGURES",
    "aggregate",
    "default_case",
    "print_campaign",
    "run_campaign",
    "run_one",
]

#: first seed of a campaign unless given (not any preset's own seed)
DEFAULT_SEED0 = 10000
#: configuration of each case unless given
DEFAULT_CONFIG = {"chief": "los-cdgps", "son": "ins+los+pr2"}
#: figures of merit aggregated per case (keys of the ``coopnav compare`` rows)
FIGURES = {
    "chief": ("heading_rmse_deg", "roll_rmse_deg", "pitch_rmse_deg", "heading_max_deg", "pos_rmse_m",
              "nees_mean", "nees_in_95_pct", "los_used", "los_rejected"),
    "son": ("pos_rmse_m", "horiz_rmse_m", "vert_rmse_m", "pos_max_m", "nees_mean", "nees_in_95_pct", "los_used",
            "los_rejected", "pr_used"),
}
_RMSE = ("heading_rmse_deg", "roll_rmse_deg", "pitch_rmse_deg", "pos_rmse_m", "horiz_rmse_m", "vert_rmse_m")
_FORMAT = 1


@dataclass(frozen=True)
class CampaignSpec:
    """What a campaign computes (everything but the number of runs).

    Attributes
    ----------
    preset : str
        Scenario preset or file.
    case, method, config : str
    seed0 : int
    duration_s : float or None
        Flight duration override, s.
    images : bool
        Render frames and track (else LOS from the labels).
    overrides : tuple of str
        Scenario values as ``--set`` items (``son.gnss.nlos_prob=0.3``, ``link.drop_prob=0.3``;
        :func:`coopnav.sim.scenario.parse_set_options`), in order (a later one wins).
    """

    preset: str
    case: str
    method: str
    config: str
    seed0: int
    duration_s: float | None
    images: bool
    overrides: tuple[str, ...] = ()

    def key(self) -> str:
        """SHA-256 of the spec, the result format and the code digest."""
        from coopnav.pipeline.run import code_digest

        blob = json.dumps({"spec": asdict(self), "format": _FORMAT, "code": code_digest()}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()


def default_case(preset: str) -> str:
    """``son`` for a scenario with a vehicle of role son, else ``chief``."""
    import yaml

    from coopnav.sim.scenario import resolve_scenario

    doc = yaml.safe_load(Path(resolve_scenario(preset)).read_text()) or {}
    roles = {v.get("role") for v in doc.get("vehicles", []) if isinstance(v, Mapping)}
    return "son" if "son" in roles else "chief"


def _check_spec(spec: CampaignSpec, runs: int) -> None:
    from coopnav.pipeline.run import available_methods, case_configs

    if isinstance(runs, bool) or int(runs) != runs or runs < 1:
        raise ValueError(f"--runs: must be an integer >= 1, got {runs!r}")
    if spec.method not in available_methods(spec.case):
        raise ValueError(f"--method: case {spec.case!r} has methods {list(available_methods(spec.case))}, "
                         f"got {spec.method!r}")
    if spec.config not in case_configs(spec.case):
        raise ValueError(f"--config: case {spec.case!r} has configurations {list(case_configs(spec.case))}, "
                         f"got {spec.config!r}")
    if spec.duration_s is not None and not (math.isfinite(spec.duration_s) and spec.duration_s > 0):
        raise ValueError(f"--duration: must be > 0 s, got {spec.duration_s!r}")
    if spec.overrides:  # a bad value fails now, not in every worker
        from coopnav.sim.scenario import load_scenario, parse_set_options
        from coopnav.sim.simulate import check_late_sections

        over = parse_set_options(spec.overrides)
        check_late_sections(load_scenario(spec.preset, overrides=over), images=spec.images, overrides=over)


# ------------------------------------------------------------------------------ one run
def _grid_series(case: str, run) -> dict:
    """NEES and errors of a run every 1 s from its first output (the aggregation grid)."""
    if case == "chief":
        s = run.metrics.get("series")
        nees_key, err = "nees_att", (lambda s, i: np.degrees(s["err_euler"][i]))
    else:
        s = run.series
        nees_key, err = "nees_pos", (lambda s, i: s["e_pos"][i])
    if s is None:
        return {"t": [], "nees": [], "err": []}
    t = np.asarray(s["t"]) - float(s["t"][0])
    grid = np.arange(0.0, t[-1] + 1e-9, 1.0)
    i = np.clip(np.searchsorted(t, grid - 1e-6), 0, t.size - 1)
    return {"t": t[i].tolist(), "nees": np.asarray(s[nees_key])[i].tolist(), "err": err(s, i).tolist()}


def run_one(spec: Mapping, seed: int, key: str) -> dict:
    """One run of a campaign (executed on a dask worker).

    Simulates the flight into a temporary folder, tracks (``images``), estimates and returns
    ``{seed, key, row, series, wall_s, worker}`` (``row``: the ``coopnav compare`` row without
    its path, JSON-ready; ``series``: ``t`` s from the first output, ``nees`` and ``err`` on a
    1 s grid). The folder is always deleted.
    """
    import os
    import socket
    import tempfile

    from coopnav.io import Flight
    from coopnav.pipeline.run import _run_estimation, jsonable
    from coopnav.sim.scenario import parse_set_options
    from coopnav.sim.simulate import simulate_flight

    t0 = time.perf_counter()
    sp = CampaignSpec(**{**spec, "overrides": tuple(spec.get("overrides") or ())})
    tmp = Path(tempfile.mkdtemp(prefix=f"coopnav-mc-{seed}-"))
    try:
        out = tmp / "flight"
        simulate_flight(sp.preset, out, seed=int(seed), duration_s=sp.duration_s, images=sp.images, progress=False,
                        overwrite=True, overrides=parse_set_options(sp.overrides) or None)
        if sp.images:
            from coopnav.pipeline.track import run_tracker

            run_tracker(out, progress=False)
        opts = {"los": "vision" if sp.images else "truth", "seed": int(seed)}
        run = _run_estimation(sp.case, Flight.open(out), sp.method, sp.config, opts, tmp / "twin")
        row = {"method": sp.method, "config": sp.config, **run.summary}
        return {"seed": int(seed), "key": key, "row": jsonable(row), "series": _grid_series(sp.case, run),
                "wall_s": time.perf_counter() - t0, "worker": f"{socket.gethostname()}:{os.getpid()}"}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


# ------------------------------------------------------------------------------ aggregation
def _stats(vals: Sequence[float], prob: float = 0.95) -> dict:
    from scipy.stats import t as student

    x = np.asarray([v for v in vals if v is not None and math.isfinite(v)], dtype=float)
    n = int(x.size)
    nan = float("nan")
    if n == 0:
        return {"n": 0, "mean": nan, "std": nan, "ci95_lo": nan, "ci95_hi": nan, "median": nan, "min": nan,
                "max": nan}
    mean = float(x.mean())
    std = float(x.std(ddof=1)) if n > 1 else nan
    half = float(student.ppf(0.5 + prob / 2, n - 1) * std / math.sqrt(n)) if n > 1 else nan
    return {"n": n, "mean": mean, "std": std, "ci95_lo": mean - half, "ci95_hi": mean + half,
            "median": float(np.median(x)), "min": float(x.min()), "max": float(x.max())}


def aggregate(case: str, results: Sequence[Mapping], converge_s: float | None = None, prob: float = 0.95) -> dict:
    """Figures of merit over the runs of a campaign.

    Parameters
    ----------
    case : {"chief", "son"}
    results : sequence of dict
        :func:`run_one` outputs.
    converge_s : float, optional
        Epochs of the average NEES counted from this time, s (default: the rows' ``converge_s``).
    prob : float
        Confidence level of the intervals and probability of the NEES band.

    Returns
    -------
    dict
        ``n_results``, ``converge_s``; ``metrics`` (figure → ``n, mean, std, ci95_lo, ci95_hi, median, min, max``);
        ``rmse`` (RMSE figure → ``value, ci95_lo, ci95_hi``: the campaign RMSE); ``anees``
        (``dof, n_runs, epochs, mean, lo, hi, in_band_pct, t, values``: the average NEES per
        epoch over the runs with its band).
    """
    from filters.consistency import chi2_bounds

    rows = [r["row"] for r in results]
    metrics = {k: _stats([r.get(k) for r in rows], prob) for k in FIGURES[case]}
    rmse = {}
    for k in _RMSE:
        if k not in FIGURES[case]:
            continue
        st = _stats([None if r.get(k) is None else float(r[k]) ** 2 for r in rows], prob)
        rmse[k] = {"value": math.sqrt(st["mean"]) if st["n"] else float("nan"),
                   "ci95_lo": math.sqrt(max(st["ci95_lo"], 0.0)) if math.isfinite(st["ci95_lo"]) else float("nan"),
                   "ci95_hi": math.sqrt(max(st["ci95_hi"], 0.0)) if math.isfinite(st["ci95_hi"]) else float("nan")}
    if converge_s is None:
        cs = [r.get("converge_s") for r in rows if r.get("converge_s") is not None]
        converge_s = float(cs[0]) if cs else 0.0
    series = [r["series"] for r in results if r["series"]["nees"]]
    anees: dict = {"dof": 3, "n_runs": len(series), "epochs": 0, "mean": float("nan"), "lo": float("nan"),
                   "hi": float("nan"), "in_band_pct": float("nan"), "t": [], "values": []}
    if series:
        m = min(len(s["nees"]) for s in series)
        A = np.array([[np.nan if v is None else v for v in s["nees"][:m]] for s in series], dtype=float)
        t = np.asarray(series[0]["t"][:m], dtype=float)
        values = np.nanmean(A, axis=0)
        sel = (t >= converge_s - 1e-9) & np.isfinite(values)
        lo, hi = chi2_bounds(3, len(series), prob)
        anees.update({"epochs": int(sel.sum()), "lo": lo, "hi": hi, "t": t.tolist(), "values": values.tolist()})
        if sel.any():
            v = values[sel]
            anees["mean"] = float(v.mean())
            anees["in_band_pct"] = 100.0 * float(np.mean((v >= lo) & (v <= hi)))
    return {"n_results": len(results), "converge_s": converge_s, "metrics": metrics, "rmse": rmse,
            "anees": anees}


# ------------------------------------------------------------------------------ campaign
def _override_items(overrides) -> tuple[str, ...]:
    if isinstance(overrides, str | bytes | Mapping):
        raise TypeError(f"overrides: expected a list of --set items (KEY=VALUE), got {type(overrides).__name__}")
    return tuple(str(o) for o in overrides or ())


def _campaign_dir(spec: CampaignSpec) -> Path:
    stem = Path(str(spec.preset)).stem
    # campaigns with other scenario values do not share a folder
    tag = f"-set{hashlib.sha256(json.dumps(spec.overrides).encode()).hexdigest()[:8]}" if spec.overrides else ""
    return Path("results") / "montecarlo" / f"{stem}{tag}-{spec.case}-{spec.method}-{spec.config}"


def _read_result(path: Path, key: str) -> dict | None:
    try:
        r = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(r, dict) or r.get("key") != key or "row" not in r or "series" not in r:
        return None
    return r


def _client(workers: int, scheduler: str | None):
    import logging

    from distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler, timeout="30s"), None
    if isinstance(workers, bool) or int(workers) != workers or workers < 1:
        raise ValueError(f"--workers: must be an integer >= 1, got {workers!r}")
    import warnings

    with warnings.catch_warnings():
        # no dashboard; the scheduler's small HTTP server (health routes) takes another port if
        # 8787 is busy (another cluster) and says so: not worth a warning here
        warnings.filterwarnings("ignore", message=r"(?s).*Port \d+ is already in use")
        cluster = LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None, silence_logs=logging.ERROR)
    return Client(cluster), cluster


def run_campaign(preset: str, runs: int, out: str | Path | None = None, *, case: str | None = None,
                 method: str = "ekf", config: str | None = None, seed0: int | None = None,
                 duration_s: float | None = None, images: bool = False, workers: int = 2,
                 scheduler: str | None = None, force: bool = False, progress: bool = True,
                 overrides=()) -> dict:
    """Run (or resume) a Monte Carlo campaign.

    Parameters
    ----------
    preset : str
        Scenario preset or file.
    runs : int
        Number of runs ``N`` (seeds ``seed0 … seed0 + N − 1``).
    out : path-like, optional
        Campaign folder (default ``results/montecarlo/<preset>-<case>-<method>-<config>``).
    case : {"chief", "son"}, optional
        Default :func:`default_case`.
    method : str
        ``ekf``, ``isam2`` or ``batch``.
    config : str, optional
        Default :data:`DEFAULT_CONFIG` of the case.
    seed0 : int, optional
        Default :data:`DEFAULT_SEED0`.
    duration_s : float, optional
        Flight duration override, s.
    images : bool
        Render and track (slow); default LOS from the labels.
    workers : int
        Worker processes of the local cluster (1 thread each).
    scheduler : str, optional
        Address of a running scheduler (``tcp://HOST:PORT``); then ``workers`` is ignored.
    force : bool
        Discard the finished runs of the folder (and a manifest with other parameters).
    progress : bool
        tqdm bar on stderr.
    overrides : sequence of str
        Scenario values, ``--set`` items (``son.gnss.nlos_prob=0.3``), applied to every run.

    Returns
    -------
    dict
        ``campaign`` (folder), ``spec``, ``runs``, ``seeds``, ``computed`` (seeds run now),
        ``reused`` (seeds read from their files), ``failed`` (``{seed, error}``), the
        :func:`aggregate` keys (``metrics``, ``rmse``, ``anees``), ``wall_s``, ``workers``,
        ``scheduler``, ``images``.

    Raises
    ------
    ValueError
        Bad parameters; a campaign folder made with other parameters (without ``force``).
    """
    from coopnav.io.csvio import atomic_write_bytes
    from coopnav.pipeline.run import jsonable, write_json

    t_start = time.perf_counter()
    case = case or default_case(preset)
    spec = CampaignSpec(preset=str(preset), case=case, method=method, config=config or DEFAULT_CONFIG[case],
                        seed0=int(DEFAULT_SEED0 if seed0 is None else seed0),
                        duration_s=None if duration_s is None else float(duration_s), images=bool(images),
                        overrides=_override_items(overrides))
    _check_spec(spec, runs)
    folder = Path(out) if out is not None else _campaign_dir(spec)
    runs_dir = folder / "runs"
    man_path = folder / "campaign.json"
    key = spec.key()
    if man_path.is_file() and not force:
        try:
            old = json.loads(man_path.read_text())
        except ValueError:
            old = None
        if isinstance(old, dict) and isinstance(old.get("spec"), dict):
            old["spec"] = {"overrides": [], **old["spec"]}  # a manifest from before --set had none
        if isinstance(old, dict) and old.get("spec") != jsonable(asdict(spec)):
            diff = {k: (old.get("spec", {}).get(k), v) for k, v in jsonable(asdict(spec)).items()
                    if old.get("spec", {}).get(k) != v}
            raise ValueError(f"{man_path}: the campaign in this folder was made with other parameters "
                             f"(old, new: {diff}); use another --out or --force")
    if force and runs_dir.is_dir():
        shutil.rmtree(runs_dir)
    seeds = [spec.seed0 + i for i in range(int(runs))]
    write_json(man_path, {"spec": asdict(spec), "key": key, "runs": int(runs), "seeds": seeds,
                          "images": "rendered + tracked" if spec.images else
                          "no images: LOS from the labels + 0.5 px noise (seeded with the run's seed)",
                          "updated_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())})
    done: dict[int, dict] = {}
    for s in seeds:
        r = _read_result(runs_dir / f"seed_{s}.json", key)
        if r is not None:
            done[s] = r
    todo = [s for s in seeds if s not in done]
    computed, failed = [], []
    if todo:
        from distributed import as_completed

        client, cluster = _client(workers, scheduler)
        futures = []
        bar = None
        # Ctrl-C reaches the whole process group: the workers die with it, and a
        # KeyboardInterrupt raised while the main thread is inside distributed's own calls can be
        # swallowed there, after which the lost runs would end as "failed" and the campaign as
        # if complete. Remember the signal and re-raise it once the cluster is closed.
        interrupted = threading.Event()
        prev_handler = None
        if threading.current_thread() is threading.main_thread():
            def _on_sigint(signum, frame):
                interrupted.set()
                raise KeyboardInterrupt

            prev_handler = signal.signal(signal.SIGINT, _on_sigint)
        try:
            spec_d = asdict(spec)
            futures = [client.submit(run_one, spec_d, s, key, key=f"coopnav-mc-{key[:12]}-{s}", pure=False)
                       for s in todo]
            if progress:
                from tqdm import tqdm

                bar = tqdm(total=len(seeds), initial=len(done), desc=f"montecarlo {Path(str(preset)).stem}",
                           unit="run", file=sys.stderr, dynamic_ncols=True)
            for fut in as_completed(futures):
                try:
                    res = fut.result()
                except Exception as exc:  # a failed run is reported, not fatal; its seed is retried next time
                    seed = int(str(fut.key).rsplit("-", 1)[-1])
                    failed.append({"seed": seed, "error": f"{type(exc).__name__}: {exc}"})
                else:
                    atomic_write_bytes(runs_dir / f"seed_{res['seed']}.json",
                                       json.dumps(jsonable(res)).encode("utf-8"))
                    done[res["seed"]] = jsonable(res)
                    computed.append(res["seed"])
                if bar is not None:
                    bar.update(1)
        finally:
            if bar is not None:
                bar.close()
            if futures:
                client.cancel(futures)
            try:
                client.close()
                if cluster is not None:
                    cluster.close()
            finally:
                if prev_handler is not None:
                    signal.signal(signal.SIGINT, prev_handler)
        if interrupted.is_set():
            raise KeyboardInterrupt  # the runs finished before it are on disk (atomic writes)
    results = [done[s] for s in seeds if s in done]
    agg = aggregate(spec.case, results) if results else aggregate(spec.case, [])
    out_d = {
        "campaign": str(folder), "spec": asdict(spec), "runs": int(runs), "seeds": seeds,
        "computed": sorted(computed), "reused": sorted(s for s in seeds if s in done and s not in computed),
        "failed": sorted(failed, key=lambda f: f["seed"]), **agg,
        "run_wall_s_mean": float(np.mean([r["wall_s"] for r in results])) if results else float("nan"),
        "wall_s": time.perf_counter() - t_start, "workers": None if scheduler else int(workers),
        "scheduler": scheduler or "LocalCluster", "images": spec.images,
    }
    write_json(folder / "summary.json", out_d)
    return jsonable(out_d)


def print_campaign(res: Mapping) -> None:
    """The aggregate as a table on stderr."""
    from coopnav.report import format_cell

    sp = res["spec"]
    pr = lambda *a: print(*a, file=sys.stderr)  # noqa: E731
    pr(f"montecarlo {sp['preset']} {sp['case']}/{sp['method']} {sp['config']}: {res['runs']} runs "
       f"(seeds {res['seeds'][0]}..{res['seeds'][-1]}), {len(res['computed'])} computed, {len(res['reused'])} reused, "
       f"{len(res['failed'])} failed, {res['wall_s']:.1f} s — {res['campaign']}"
       + ("" if sp["images"] else " [no images: LOS from the labels]"))
    pr(f"  {'figure':<18} {'mean':>10} {'95 % CI':>23} {'std':>10} {'n':>4}")
    for k, st in res["metrics"].items():
        ci = f"[{format_cell(st['ci95_lo'])}, {format_cell(st['ci95_hi'])}]"
        pr(f"  {k:<18} {format_cell(st['mean']):>10} {ci:>23} {format_cell(st['std']):>10} {st['n']:>4}")
    a = res["anees"]
    pr(f"  average NEES over {a['n_runs']} runs: {format_cell(a['mean'])} (95 % band "
       f"[{format_cell(a['lo'])}, {format_cell(a['hi'])}], {format_cell(a['in_band_pct'])} % of {a['epochs']} "
       "epochs inside)")
    for f in res["failed"]:
        pr(f"  failed seed {f['seed']}: {f['error']}")
