"""Factor-graph methods ``isam2`` and ``batch`` for both estimation cases (issue 7).

The graphs of :mod:`filters.graph` run on exactly the measurement streams of the EKFs: the same
builders (:func:`coopnav.estimation.chief.build_los`,
:func:`coopnav.estimation.son.build_pseudoranges`, :func:`~coopnav.estimation.son.build_father_los`,
:func:`~coopnav.estimation.son.build_baro`, :func:`coopnav.estimation.common.gnss_measurements`,
:func:`~coopnav.estimation.common.mag_headings`), the same arrival times, the same initial state
and covariance (:func:`coopnav.estimation.common.initial_state`,
:func:`coopnav.estimation.son.initial_son_state`), the same output grid and the same figures of
merit (:func:`coopnav.estimation.common.error_metrics`, the son's position metrics). A run
returns the case's own result type (:class:`~coopnav.estimation.chief.ChiefRun`,
:class:`~coopnav.estimation.son.SonRun`) with the same summary keys, so that ``coopnav compare``
rows of ``ekf``, ``isam2`` and ``batch`` line up, and writes ``results/<case>_<method>.csv`` in
the EKF's layout.

- ``isam2``: online; the estimate at every output time is what iSAM2 had then (the newest
  keyframe, IMU-predicted), :func:`filters.graph.solvers.run_isam2`.
- ``batch``: Levenberg–Marquardt over the whole flight from iSAM2's final estimate
  (:func:`filters.graph.solvers.run_batch`); its ``runtime_s`` includes that iSAM2 pass.

Keyframes (:class:`GraphConfig`): at the camera exposures (default: the LOS sits exactly on a
keyframe; GNSS, pseudoranges, magnetometer and barometer between them, through the IMU
prediction with its bias Jacobians), at the GNSS epochs, or at both (``union``, ~2 Hz on the
presets whose frames are 0.5 s off the GNSS epochs).

Differences from the EKF runs, on purpose: no χ² gate (a Cauchy kernel instead; "rejected" =
final whitened χ² beyond the EKF's gate), no heading alignment or covariance "recovery" (the
graph relinearises: iSAM2 iterates while the newest keyframe moves), and a random-walk bias
model (``CombinedImuFactor``; a Gauss–Markov τ in ``sensor.yaml`` is reported in the summary as
``bias_model``). The chief uses the magnetometer until its first LOS factor, as the EKF does.

``gtsam`` is imported only by :mod:`filters.graph` (DESIGN §2), on first use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from coopnav.estimation.common import Stopwatch

__all__ = ["METHODS", "GraphConfig", "keyframe_epochs", "run_chief", "run_son", "graph_config", "runner", "estimate",
           "compare"]

#: the factor-graph methods of both cases
METHODS: tuple[str, ...] = ("isam2", "batch")

_POLICIES = ("camera", "gnss", "union")


@dataclass(frozen=True)
class GraphConfig:
    """How the graph is built and solved.

    Attributes
    ----------
    keyframes : {"camera", "gnss", "union"}
        Keyframe epochs: camera exposures, GNSS epochs (fixes and raw epochs), or both.
    max_gap_s : float
        Longest interval between keyframes, s (gaps are filled evenly).
    robust : {"huber", "cauchy", "none"}
        Kernel of the measurement factors.
    robust_prob : float
        Its threshold (χ² quantile of this probability).
    max_extra_iterations : int
        iSAM2 iterations per step while the newest keyframe moves.
    batch_max_iterations : int
        Levenberg–Marquardt iterations at most.
    """

    keyframes: str = "camera"
    max_gap_s: float = 1.5
    robust: str = "cauchy"
    robust_prob: float = 0.99
    max_extra_iterations: int = 5
    batch_max_iterations: int = 100

    def __post_init__(self) -> None:
        if self.keyframes not in _POLICIES:
            raise ValueError(f"keyframes: expected one of {_POLICIES}, got {self.keyframes!r}")
        if not (math.isfinite(self.max_gap_s) and self.max_gap_s > 0.0):
            raise ValueError(f"max_gap_s: must be > 0 s, got {self.max_gap_s!r}")
        if self.robust not in ("huber", "cauchy", "none"):
            raise ValueError(f"robust: expected 'huber', 'cauchy' or 'none', got {self.robust!r}")
        if not 0.0 < self.robust_prob < 1.0:
            raise ValueError(f"robust_prob: must be in (0, 1), got {self.robust_prob!r}")
        for name in ("max_extra_iterations", "batch_max_iterations"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < 0:
                raise ValueError(f"{name}: must be an integer >= 0, got {v!r}")


def keyframe_epochs(flight, vehicle: str, policy: str) -> np.ndarray:
    """Candidate keyframe epochs of a vehicle, s.

    Parameters
    ----------
    flight : coopnav.io.Flight
    vehicle : str
    policy : {"camera", "gnss", "union"}
        ``camera``: every frame's exposure (stamp + ``time_offset_s`` of ``cam0/sensor.yaml``),
        whether or not a target is seen; ``gnss``: the epochs of ``gnss0/fix.csv`` and
        ``gnss0/raw.csv``.

    Returns
    -------
    ndarray (N,)
    """
    if policy not in _POLICIES:
        raise ValueError(f"keyframes: expected one of {_POLICIES}, got {policy!r}")
    sensors = flight.vehicle(vehicle).sensors
    out = []
    if policy in ("camera", "union"):
        if "cam0" not in sensors:
            raise ValueError(f"keyframes camera: vehicle {vehicle!r} has no cam0")
        t_off = float(flight.sensor_yaml(vehicle, "cam0").get("time_offset_s", 0.0))
        out.append(np.asarray(flight.frame_times(vehicle), dtype=np.int64) * 1e-9 + t_off)
    if policy in ("gnss", "union"):
        if "gnss0" not in sensors:
            raise ValueError(f"keyframes gnss: vehicle {vehicle!r} has no gnss0")
        for stream in ("gnss0/fix", "gnss0/raw"):
            name = stream.split("/")[1] + ".csv"
            if (flight.root / vehicle / "gnss0" / name).is_file():
                out.append(np.unique(np.asarray(flight.table(vehicle, stream)["t_ns"], dtype=np.int64)) * 1e-9)
    return np.unique(np.concatenate(out)) if out else np.zeros(0)


def _graph_parts(imu, env, keyframes, graph: GraphConfig, *, clock_noise=None, ecef=None):
    from filters.graph.builder import GraphOptions, ImuSeries, NavGraph

    opts = GraphOptions(robust=graph.robust, robust_prob=graph.robust_prob)
    return NavGraph(ImuSeries(imu.t, imu.w_b, imu.f_b), env, imu.noise, keyframes, clock_noise=clock_noise,
                    ecef=ecef, options=opts)


def _solve(nav, state0, P0, layout, meas, arrival, t_out, method: str, graph: GraphConfig, gate_prob: float,
           mag_until_los: bool, clock_noise=None):
    """iSAM2 (and LM for ``batch``), outputs at ``t_out`` and the counts."""
    from filters.graph.solvers import Isam2Options, factor_counts, outputs, run_batch, run_isam2

    if method not in METHODS:
        raise ValueError(f"--method: the graph methods are {list(METHODS)}, got {method!r}")
    run = run_isam2(nav, state0, P0, layout, meas, arrival, t_out,
                    Isam2Options(max_extra_iterations=graph.max_extra_iterations, mag_until_los=mag_until_los))
    stats = {"isam2": dict(run.stats)}
    if method == "batch":
        run = run_batch(nav, run, layout, max_iterations=graph.batch_max_iterations)
        stats["batch"] = dict(run.stats)
    est = outputs(nav, run.records, t_out, layout, nav.imu_noise, clock_noise)
    return run, est, factor_counts(run, gate_prob), stats


def _bias_model(imu) -> str:
    n = imu.noise
    if n.gyroscope_bias_tau is not None or n.accelerometer_bias_tau is not None:
        return "random-walk (sensor.yaml Gauss-Markov tau not modelled by CombinedImuFactor)"
    return "random-walk"


# ------------------------------------------------------------------------------------- chief


def run_chief(flight_dir, config=None, method: str = "isam2", graph: GraphConfig = GraphConfig(), *,
              tracks=None):
    """The chief/deputy problem as a factor graph.

    Parameters
    ----------
    flight_dir : path-like or coopnav.io.Flight
    config : coopnav.estimation.chief.ChiefConfig, optional
        The EKF's configuration (the measurements, noise, initialisation, outputs and gate are
        taken from it; EKF-only fields — engine, cov_dt, alignment, recovery — are ignored).
    method : {"isam2", "batch"}
    graph : GraphConfig
    tracks : dict, optional
        Parsed ``track.csv`` for ``--los vision``.

    Returns
    -------
    coopnav.estimation.chief.ChiefRun
    """
    from coopnav.estimation import chief as ch
    from coopnav.estimation import common as cm
    from filters.errorstate import StateLayout
    from filters.graph.builder import keyframe_times

    config = config if config is not None else ch.ChiefConfig()
    layout = StateLayout()
    # the measurement streams and initialisation of the EKF (coopnav.estimation.chief.run_chief)
    inp = ch.chief_inputs(flight_dir, config, layout, tracks=tracks)
    imu, t_out_ns = inp.imu, inp.t_out_ns
    with Stopwatch() as sw_run:
        t_out = t_out_ns * 1e-9
        kf = keyframe_times(inp.t0, keyframe_epochs(inp.flight, inp.chief, graph.keyframes), float(imu.t[-1]),
                            graph.max_gap_s)
        nav = _graph_parts(imu, inp.env, kf, graph, ecef=inp.ecef)
        # the detections the tracker refused for identity are offered to every deputy
        # (LosBuild.group): the EKF attributes them, the graph has no such step and leaves them
        offered = {id(x) for x, g in zip(inp.los.measurements, inp.los.group) if g >= 0}
        keep = np.array([id(x) not in offered for x in inp.meas], dtype=bool)
        meas = [x for x, k in zip(inp.meas, keep) if k]
        run, est, counts, stats = _solve(nav, inp.state0, inp.P0, layout, meas, inp.arrival[keep], t_out, method, graph,
                                         config.gate_prob,
                                         mag_until_los=bool(config.use_mag and inp.los.measurements))
    metrics = cm.error_metrics(t_out_ns, est, inp.truth, layout, config.converge_s)
    mag_used = counts.get("mag", {"used": 0, "rejected": 0})
    summary = ch.chief_summary(
        inp, config, metrics, counts, est, layout, sw_run,
        mag_used=mag_used["used"] + mag_used["rejected"],
        mag_skipped=run.skipped.get("mag_after_los", 0),
        late_replayed=0,
        too_late={k: v for k, v in run.skipped.items() if k != "mag_after_los"},
        recoveries=0,
        alignments=0,
        engine=f"gtsam-{method}",
        method=method,
        keyframes=int(nav.keyframes.size),
        keyframe_policy=graph.keyframes,
        robust=graph.robust,
        bias_model=_bias_model(imu),
        graph_stats=stats)
    return ch.ChiefRun(t_out_ns, est, layout, metrics, summary, counts, [])


# --------------------------------------------------------------------------------------- son


def run_son(flight_dir, config=None, method: str = "isam2", graph: GraphConfig = GraphConfig(), *, tracks=None):
    """The father/son problem as a factor graph.

    Parameters
    ----------
    flight_dir : path-like or coopnav.io.Flight
        For ``gnss-ins`` the full-sky twin (:func:`coopnav.estimation.son.full_sky_flight`).
    config : coopnav.estimation.son.SonConfig, optional
    method : {"isam2", "batch"}
    graph : GraphConfig
    tracks : dict, optional

    Returns
    -------
    coopnav.estimation.son.SonRun
    """
    from coopnav.estimation import common as cm
    from coopnav.estimation import son as sn
    from coopnav.io import Flight
    from filters.errorstate import ClockNoise
    from filters.graph.builder import keyframe_times
    from filters.measurements import GnssPosition, GnssVelocity

    config = config if config is not None else sn.SonConfig()
    with Stopwatch() as sw_load:
        flight = flight_dir if isinstance(flight_dir, Flight) else Flight.open(flight_dir)
    with Stopwatch() as sw_run:
        # the same streams as the EKF, without the Gauss–Markov states the graph does not model
        # (docs/graph.md)
        # nor the shadow matching (a pseudo-measurement made from the filter's prior, no factor)
        d = sn.son_inputs(flight, config.replace_flat(**sn.NO_STATES, shadow_enabled=False), tracks=tracks)
        imu, layout, t0 = d.imu, d.layout, d.t0
        clock = ClockNoise.from_allan(config.clock_h0, config.clock_h_minus2)
        t_out_ns = cm.output_times(imu, t0, config.output_rate_hz)
        t_out = t_out_ns * 1e-9
        kf = keyframe_times(t0, keyframe_epochs(flight, d.son, graph.keyframes), float(imu.t[-1]),
                            graph.max_gap_s)
        nav = _graph_parts(imu, d.env, kf, graph, clock_noise=clock, ecef=d.ecef)
        run, est, counts, stats = _solve(nav, d.state0, d.P0, layout, d.meas, d.arrival, t_out, method,
                                         graph, config.gate_prob, mag_until_los=False, clock_noise=clock)
    wall = sw_run.wall - d.load.wall  # as the EKF: reading the flight's files is load_s
    t_start = float(imu.t[0]) + config.converge_s
    metrics, series = sn._position_metrics(t_out_ns, est, d.truth, layout, t_start)
    duration = float(t_out[-1] - t_out[0]) if t_out.size else 0.0

    def c(kind, k):
        return int(counts.get(kind, {}).get(k, 0))

    meas = d.meas
    summary = {
        **metrics,
        "los_used": c("los_father", "used"),
        "los_rejected": c("los_father", "rejected"),
        "pr_used": c("pr", "used"),
        "pr_rejected": c("pr", "rejected"),
        "pr_available": d.prb.available,
        "pr_per_epoch": {str(k): v for k, v in d.prb.per_epoch.items()},
        "pr_cn0_test": d.prb.cn0_test,
        "pr_nlos_excluded": d.prb.nlos_excluded,
        "baro_used": c("baro", "used"),
        "baro_rejected": c("baro", "rejected"),
        "mag_used": c("mag", "used"),
        "mag_available": d.n_mag,
        "fix_used": c("gnss_pos", "used"),
        "fix_measurements": sum(isinstance(m, GnssPosition | GnssVelocity) for m in meas),
        "fix_reflected": d.fixes_reflected,
        "shadow": "off",  # the graph has no shadow-matching factor (docs/graph.md)
        "shadow_epochs": 0,
        "shadow_used": 0,
        "los_frames": d.los.frames if config.use_los else {},
        "counts": counts,
        "late_replayed": 0,
        "too_late": dict(run.skipped),
        "init": d.init,
        "t0_s": t0,
        "converge_s": config.converge_s,
        "runtime_s": wall,
        "realtime_factor": duration / wall if wall > 0 else float("inf"),
        "cpu_s": sw_run.cpu - d.load.cpu,
        "load_s": sw_load.wall + d.load.wall,
        "duration_s": duration,
        "config": config.name,
        "los": config.los.source if config.use_los else "none",
        "max_pseudoranges": config.pr.max_pr,
        "engine": f"gtsam-{method}",
        "seed": config.los.seed,
        "method": method,
        "keyframes": int(nav.keyframes.size),
        "keyframe_policy": graph.keyframes,
        "robust": graph.robust,
        "bias_model": _bias_model(imu),
        "graph_stats": stats,
    }
    return sn.SonRun(t_out_ns, est, layout, summary, series, counts, [])


# ------------------------------------------------------------------------------- CLI glue


def graph_config(opts: dict | None = None) -> GraphConfig:
    """:class:`GraphConfig` from CLI options (``keyframes``, ``max_gap_s``, ``robust``; absent or
    None → defaults)."""
    opts = opts or {}
    kw = {k: opts[k] for k in ("keyframes", "max_gap_s", "robust") if opts.get(k) is not None}
    return GraphConfig(**kw)


_graph_config = graph_config


def runner(case: str, method: str, opts: dict | None = None):
    """A drop-in for the case's EKF run at its call sites: ``f(flight, config, *, tracks=None)``
    returning the case's run type, for ``method`` in :data:`METHODS`.

    Parameters
    ----------
    case : {"chief", "son"}
    method : {"isam2", "batch"}
    opts : dict, optional
        CLI options (:func:`graph_config`).
    """
    if method not in METHODS:
        raise ValueError(f"--method: the graph methods are {list(METHODS)}, got {method!r}")
    graph = graph_config(opts)
    fn = {"chief": run_chief, "son": run_son}.get(case)
    if fn is None:
        raise ValueError(f"--case: expected 'chief' or 'son', got {case!r}")

    def run(flight, config, *, tracks=None):
        return fn(flight, config, method, graph, tracks=tracks)

    return run


def _son_named(flight, name: str, opts: dict, method: str, graph: GraphConfig, tracks=None, twin_dir=None):
    from coopnav.estimation import son as sn

    cfg = sn.config_from_options(name, opts, flight)
    if not cfg.full_sky:
        return run_son(flight, cfg, method, graph, tracks=tracks)
    import shutil
    import tempfile

    from coopnav.io import Flight

    tmp = tempfile.mkdtemp(prefix="coopnav-son-fullsky-") if twin_dir is None else None
    try:
        out = Path(tmp if tmp else twin_dir) / "full_sky"
        if not (out / "flight.yaml").is_file():
            sn.full_sky_flight(flight, out)
        return run_son(Flight.open(out), cfg, method, graph)
    finally:
        if tmp:
            shutil.rmtree(tmp, ignore_errors=True)


def estimate(flight_dir, case: str, method: str = "isam2", **opts) -> dict:
    """``coopnav estimate FLIGHT --case chief|son --method isam2|batch``.

    Parameters
    ----------
    flight_dir : path-like
    case : {"chief", "son"}
    method : {"isam2", "batch"}
    **opts
        The case's CLI options (those of :func:`coopnav.estimation.chief.estimate` /
        :func:`coopnav.estimation.son.estimate`) plus ``keyframes``, ``max_gap_s``, ``robust``
        (:class:`GraphConfig`).

    Returns
    -------
    dict
        The summary (the EKF's keys) with ``case``, ``method`` and ``results_csv``
        (``FLIGHT/results/<case>_<method>.csv`` unless ``out``).
    """
    from coopnav.estimation.common import write_results_csv
    from coopnav.io import Flight

    if method not in METHODS:
        raise ValueError(f"--method: the graph methods are {list(METHODS)}, got {method!r}")
    flight_dir = Path(flight_dir)
    flight = Flight.open(flight_dir)
    graph = _graph_config(opts)
    if case == "chief":
        from coopnav.estimation import chief as ch

        name = opts.get("config")
        if name is None:
            name = "los-dgps" if opts.get("relpos") == "dgps" else "los-cdgps"
        elif (opts.get("relpos") is not None
              and ch.CONFIGS.get(name, {}).get("relpos", opts["relpos"]) != opts["relpos"]):
            raise ValueError(f"--relpos {opts['relpos']} contradicts --config {name}")
        run = run_chief(flight, ch.config_from_options(name, opts, flight), method, graph)
    elif case == "son":
        from coopnav.estimation import son as sn

        run = _son_named(flight, sn._estimate_config_name(opts), opts, method, graph)
    else:
        raise ValueError(f"--case: expected 'chief' or 'son', got {case!r}")
    out = opts.get("out")
    path = write_results_csv(out if out is not None else flight_dir / "results" / f"{case}_{method}.csv",
                             run.t_ns, run.estimates, run.layout)
    return {"case": case, "method": method, **run.summary, "results_csv": str(path)}


def compare(flight_dir, case: str, methods=None, configs=None, **opts) -> list[dict]:
    """Rows ``(method, config)`` of the graph methods, as ``coopnav compare`` prints them; each run
    writes ``results/<case>_<method>_<config>.csv``.

    Parameters
    ----------
    flight_dir : path-like
    case : {"chief", "son"}
    methods : sequence of str, optional
        Default both graph methods.
    configs : sequence of str, optional
        Default every configuration of the case.
    **opts
        As :func:`estimate`.

    Returns
    -------
    list of dict
    """
    import shutil
    import tempfile

    from coopnav.estimation.common import write_results_csv
    from coopnav.io import Flight

    flight_dir = Path(flight_dir)
    flight = Flight.open(flight_dir)
    methods = list(methods or METHODS)
    for m in methods:
        if m not in METHODS:
            raise ValueError(f"--methods: the graph methods are {list(METHODS)}, got {m!r}")
    graph = _graph_config(opts)
    rows = []
    if case == "chief":
        from coopnav.estimation import chief as ch

        for c in configs or ch.CONFIGS:
            if c not in ch.CONFIGS:
                raise ValueError(f"--configs: expected names from {list(ch.CONFIGS)}, got {c!r}")
        for method in methods:
            for name in configs or ch.CONFIGS:
                o = dict(opts)
                o.pop("relpos", None)
                run = run_chief(flight, ch.config_from_options(name, o, flight), method, graph)
                path = write_results_csv(flight_dir / "results" / f"chief_{method}_{name}.csv", run.t_ns,
                                         run.estimates, run.layout)
                rows.append({"method": method, "config": name, **run.summary, "results_csv": str(path)})
        return rows
    if case != "son":
        raise ValueError(f"--case: expected 'chief' or 'son', got {case!r}")
    from coopnav.estimation import son as sn

    names = list(configs or sn.CONFIGS)
    for c in names:
        sn.parse_config(c)
    tmp = tempfile.mkdtemp(prefix="coopnav-son-graph-")
    try:
        for method in methods:
            for name in names:
                run = _son_named(flight, name, opts, method, graph, twin_dir=tmp)
                path = write_results_csv(flight_dir / "results" / f"son_{method}_{name}.csv", run.t_ns,
                                         run.estimates, run.layout)
                rows.append({"method": method, "config": name, **run.summary, "results_csv": str(path)})
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return rows
