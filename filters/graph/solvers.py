"""Solvers of the navigation graphs: iSAM2 online, batch Levenberg–Marquardt, marginals, outputs.

iSAM2, online (:func:`run_isam2`)
---------------------------------
The graph grows as a real-time system would build it. Time advances on a processing grid (the
output times): at each grid time ``g`` the keyframes with ``t_k ≤ g`` are created (their
``CombinedImuFactor`` and an IMU-predicted initial guess) and every measurement that has
*arrived* by ``g`` is added on its own keyframe — a late LOS (it waits for the baseline or the
father's broadcast over the data link) simply lands on an older keyframe, which iSAM2 handles
natively; nothing is re-propagated. Then one ``ISAM2.update`` (Gauss–Newton step with fluid
relinearisation); a step that moves the newest keyframe by more than ``iterate_above_*`` is
repeated (up to ``max_extra_iterations`` times) until it settles — an iterated update: the first
LOS against a 10–30° AHRS heading converges in a few of them, where one linear EKF update would
leave ~1°. After the
update the newest keyframe's estimate and its joint marginal covariance (``X, V, B`` [, ``C, D``])
are *recorded at g*: that is what a filter would have had at that time. Outputs between
keyframes are the IMU prediction from the newest keyframe of the latest record
(:func:`outputs`).

Batch (:func:`run_batch`)
-------------------------
Levenberg–Marquardt over every factor of the flight (the same factor objects iSAM2 received),
started from iSAM2's final (smoothed) estimate, then every keyframe's joint marginal covariance
at the solution: the offline smoother. Both solvers factorise with QR (see
:meth:`Isam2Options.params` for why not Cholesky).

Covariances for NEES and the results CSV
----------------------------------------
:func:`error_covariance` maps a joint marginal of ``[X (ω_b, δp_b), V, B (b_a, b_g), C, D]`` onto
the EKF's error-state covariance (``δp_n, δv_n, δθ_n, δb_g, δb_a`` [, clock m, m/s]) with
``δθ_n = C_nb ω_b`` and ``δp_n = C_nb δp_b``. Between keyframes it is propagated with the
EKF's own error dynamics (:func:`filters.errorstate.error_dynamics`, one step), the nominal
state with :func:`filters.ins.integrate`.

Counts: a measurement factor is *rejected* when its final whitened χ² (Gaussian part of its
noise) exceeds the EKF's gate ``chi2.ppf(gate_prob, m)`` — the robust kernel has then
down-weighted it; ``used`` are the others. iSAM2's counts use its final estimate.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import gtsam
import numpy as np
from scipy.stats import chi2

from filters import so3
from filters.errorstate import Estimates, discretize, error_dynamics
from filters.graph import factors as fac
from filters.graph.builder import KeyframeEstimate, NavGraph
from filters.ins import NavState, integrate
from filters.measurements import LosMeasurement, MagHeading

__all__ = ["Isam2Options", "Record", "GraphRun", "error_covariance", "run_isam2", "run_batch", "outputs",
           "factor_counts"]


@dataclass(frozen=True)
class Isam2Options:
    """iSAM2 settings.

    Attributes
    ----------
    relin_rot, relin_pos, relin_vel : float
        Relinearisation thresholds on the delta of the attitude (rad), position (m) and velocity
        (m/s) of a keyframe. Every relinearisation of a CustomFactor is a Python call, so they
        are as loose as the models allow: the second-order error of a 1 mrad attitude step is
        1e-6 rad, and the factors are linear in position and velocity but for the LOS to a
        father ≥ 50 m away (0.25 m: 0.5 % of its Jacobian).
    relin_ba, relin_bg : float
        On the accelerometer (m/s²) and gyro (rad/s) biases.
    relin_clock_s, relin_drift : float
        On the clock bias (s) and drift (s/s). Every factor is linear in them (pseudorange:
        ``∂ρ/∂δt = c``; the clock dynamics), so they never need relinearising: large values
        (300 m, 30 m/s) — with 0.3 m, the clock chain relinearised most of the son's graph at
        every update (13 ms per update instead of ~3).
    relin_window_s : float
        Keyframes older than this (s, behind the processing time) keep their linearisation
        point (iSAM2's ``noRelinKeys``): their estimates still move, linearly. Without it the
        son's whole past keeps crossing the thresholds as its heading is refined (σ of
        degrees, shared along the chain) and each relinearisation re-eliminates the Bayes tree
        from the oldest moved keyframe on: 1.3 s per step at the end of a 5-min canyon flight.
        The batch solver relinearises everything.
    relinearize_skip : int
        Relinearisation is checked every this many updates (iSAM2's ``relinearizeSkip``; the
        iterated steps force it). Relinearising a variable re-eliminates the Bayes tree from it
        to the root — along a navigation chain, every keyframe after it — so checking at every
        update made the son's graph (whose old positions keep moving by metres as the heading
        is refined) cost O(flight length) per update.
    max_extra_iterations : int
        Extra ``update()`` calls per processing step at most.
    iterate_above_rot, iterate_above_pos : float
        A step that moves the newest keyframe by more than this (rad / m) is iterated: its
        linearisation error (second order in the step) would otherwise stay until the fluid
        relinearisation catches up. A 0.57° (1e-2 rad) step leaves ≤ 5e-5 rad, a 20 m step
        ~2 m × (20 m / range) at a father 100 m away; the first LOS against a 10–30° AHRS
        heading is far above both.
    iterate_tol_rot, iterate_tol_pos : float
        Iterations stop when the last one moved the newest keyframe by less (rad / m).
    mag_until_los : bool
        The chief's rule of the EKF: magnetometer headings are used only until the first LOS
        factor has been added (the heading then comes from the LOS).
    """

    relin_rot: float = 1e-3
    relin_pos: float = 0.25
    relin_vel: float = 0.1
    relin_ba: float = 5e-3
    relin_bg: float = 5e-5
    relin_clock_s: float = 1e-6
    relin_drift: float = 1e-7
    relin_window_s: float = 30.0
    relinearize_skip: int = 10
    max_extra_iterations: int = 5
    iterate_above_rot: float = 1e-2
    iterate_above_pos: float = 20.0
    iterate_tol_rot: float = 2e-4
    iterate_tol_pos: float = 0.02
    mag_until_los: bool = False

    def __post_init__(self) -> None:
        for name in ("relin_rot", "relin_pos", "relin_vel", "relin_ba", "relin_bg", "relin_clock_s",
                     "relin_drift", "iterate_tol_rot", "iterate_tol_pos", "iterate_above_rot", "iterate_above_pos",
                     "relin_window_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name}: must be > 0, got {v!r}")
        if int(self.relinearize_skip) != self.relinearize_skip or self.relinearize_skip < 1:
            raise ValueError(f"relinearize_skip: must be an integer >= 1, got {self.relinearize_skip!r}")
        if int(self.max_extra_iterations) != self.max_extra_iterations or self.max_extra_iterations < 0:
            raise ValueError(f"max_extra_iterations: must be an integer >= 0, got {self.max_extra_iterations!r}")

    def params(self) -> gtsam.ISAM2Params:
        p = gtsam.ISAM2Params()
        thr = gtsam.ISAM2ThresholdMap()
        thr.insert(("x", np.array([self.relin_rot] * 3 + [self.relin_pos] * 3)))
        thr.insert(("v", np.array([self.relin_vel] * 3)))
        thr.insert(("b", np.array([self.relin_ba] * 3 + [self.relin_bg] * 3)))
        thr.insert(("c", np.array([self.relin_clock_s])))
        thr.insert(("d", np.array([self.relin_drift])))
        p.setRelinearizeThreshold(thr)
        p.relinearizeSkip = int(self.relinearize_skip)
        # QR, not Cholesky: a CombinedImuFactor at a MEMS gyro's bias random walk (1e-5 rad/s²/√Hz)
        # gives a keyframe clique a Hessian condition of ~1e11, and GTSAM's dense partial
        # Cholesky reports it "indeterminate" (numpy's Cholesky of the same matrix succeeds)
        p.setFactorization("QR")
        return p


@dataclass(frozen=True, eq=False)
class Record:
    """An estimate as it was available.

    Attributes
    ----------
    t : float
        When it was available (iSAM2: the processing time; batch: the keyframe time), s.
    est : filters.graph.builder.KeyframeEstimate
        The newest keyframe's estimate then.
    P : ndarray (n, n)
        Its error covariance in the EKF layout (:func:`error_covariance`).
    """

    t: float
    est: KeyframeEstimate
    P: np.ndarray


@dataclass(eq=False)
class GraphRun:
    """Result of :func:`run_isam2` / :func:`run_batch`.

    Attributes
    ----------
    method : str
        ``isam2`` or ``batch``.
    records : list of Record
    values : gtsam.Values
        Final estimate of every variable.
    graph : gtsam.NonlinearFactorGraph
        Every factor.
    factors : list of filters.graph.factors.MeasurementFactor
        The measurement factors (bookkeeping for the counts).
    skipped : dict
        Measurements not made into factors, by reason.
    stats : dict
        Timings (s) and counts: ``updates``, ``extra_iterations``, ``t_update_s``,
        ``t_marginals_s``, ``t_factors_s``, ``t_imu_s``, ``lm_iterations`` …
    """

    method: str
    records: list
    values: object
    graph: object
    factors: list
    skipped: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)


def error_covariance(R: np.ndarray, Sigma: np.ndarray, layout) -> np.ndarray:
    """EKF error-state covariance from a GTSAM joint marginal of one keyframe.

    Parameters
    ----------
    R : ndarray (3, 3)
        The keyframe's ``C_nb``.
    Sigma : ndarray (15, 15) or (17, 17)
        Joint marginal over ``[X (ω_b, δp_b), V (δv_n), B (δb_a, δb_g)]`` [+ ``C`` s, ``D`` s/s].
    layout : filters.errorstate.StateLayout

    Returns
    -------
    ndarray (n, n)
        Layout order, n-frame, clock in m and m/s.
    """
    m = Sigma.shape[0]
    if m != (17 if layout.has_clock else 15):
        raise ValueError(f"Sigma: shape {Sigma.shape} does not match the layout ({layout.dim} states)")
    T = np.zeros((layout.dim, m))
    T[layout.att, 0:3] = R
    T[layout.p, 3:6] = R
    T[layout.v, 6:9] = np.eye(3)
    T[layout.ba, 9:12] = np.eye(3)
    T[layout.bg, 12:15] = np.eye(3)
    if layout.has_clock:
        T[layout.index("clock_bias"), 15] = fac.C_LIGHT
        T[layout.index("clock_drift"), 16] = fac.C_LIGHT
    P = T @ Sigma @ T.T
    return 0.5 * (P + P.T)


def _joint(marg, keys) -> np.ndarray:
    """Dense joint covariance of ``keys`` from an object with ``jointMarginalCovariance``."""
    jm = marg.jointMarginalCovariance(gtsam.KeyVector(keys))
    blocks = [[np.atleast_2d(jm.at(a, b)) for b in keys] for a in keys]
    return np.block(blocks)


def _update(isam, graph=None, values=None, frozen=None):
    """One iSAM2 step with new factors, or (``graph`` None) a forced relinearisation step;
    ``frozen`` (a ``gtsam.KeyList``) keeps its keys at their linearisation point."""
    up = gtsam.ISAM2UpdateParams()
    if frozen is not None and frozen.size():
        up.noRelinKeys = frozen
    if graph is None:
        up.force_relinearize = True
        return isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), up)
    return isam.update(graph, values, up)


def _current(nav: NavGraph, isam, k: int) -> KeyframeEstimate:
    from gtsam.symbol_shorthand import B, X
    from gtsam.symbol_shorthand import V as VEL

    pose = isam.calculateEstimatePose3(X(k))
    clock = ((isam.calculateEstimateDouble(fac.clock_key(k)), isam.calculateEstimateDouble(fac.drift_key(k)))
             if nav.has_clock else (0.0, 0.0))
    return KeyframeEstimate(k, float(nav.keyframes[k]), pose.rotation().matrix(), np.asarray(pose.translation()),
                            np.asarray(isam.calculateEstimateVector(VEL(k))), isam.calculateEstimateConstantBias(B(k)),
                            clock)


def run_isam2(nav: NavGraph, state0, P0, layout, measurements: Sequence, arrival: Sequence[float] | None,
              t_grid: Sequence[float], options: Isam2Options = Isam2Options()) -> GraphRun:
    """Online iSAM2 over a flight (see the module docstring).

    Parameters
    ----------
    nav : filters.graph.builder.NavGraph
    state0 : filters.ins.NavState
        Initial state at ``nav.keyframes[0]``.
    P0 : array_like (n, n)
        Its covariance (EKF layout).
    layout : filters.errorstate.StateLayout
    measurements : sequence
        Measurement objects of :mod:`filters.measurements`.
    arrival : sequence of float, optional
        When each reaches the estimator, s (default: its own time).
    t_grid : sequence of float
        Increasing processing/output times, s.
    options : Isam2Options

    Returns
    -------
    GraphRun
    """
    t_grid = np.asarray(t_grid, dtype=float)
    if t_grid.ndim != 1 or t_grid.size == 0 or np.any(np.diff(t_grid) < 0.0):
        raise ValueError("t_grid: expected a non-empty increasing 1-D array")
    meas = list(measurements)
    arr = (np.array([m.t for m in meas], dtype=float) if arrival is None
           else np.asarray(arrival, dtype=float))
    if arr.shape != (len(meas),):
        raise ValueError(f"arrival: expected shape ({len(meas)},), got {arr.shape}")
    kf = nav.keyframes
    t_first, t_last = float(kf[0]), float(nav.imu.t[-1])
    skipped: dict[str, int] = {}

    def skip(reason):
        skipped[reason] = skipped.get(reason, 0) + 1

    # when each item becomes available: grid index of the first grid time ≥ it
    ready = np.maximum(arr, np.array([m.t for m in meas], dtype=float)) if meas else np.zeros(0)
    g_meas = np.searchsorted(t_grid, ready - 1e-9, side="left")
    g_kf = np.searchsorted(t_grid, kf - 1e-9, side="left")
    by_grid: dict[int, list] = {}
    for i, m in enumerate(meas):
        if m.t < t_first - 1e-9:
            skip("before_t0")
            continue
        if m.t > t_last + 1e-9:
            skip("beyond_imu")
            continue
        if g_meas[i] >= t_grid.size:
            skip("after_last_output")
            continue
        by_grid.setdefault(int(g_meas[i]), []).append(i)
    for k in range(1, kf.size):
        if g_kf[k] < t_grid.size:
            by_grid.setdefault(int(g_kf[k]), [])
    isam = gtsam.ISAM2(options.params())
    graph_all = gtsam.NonlinearFactorGraph()
    prior_f, values0 = nav.priors(state0, P0, layout)
    stats = {"updates": 0, "extra_iterations": 0, "t_update_s": 0.0, "t_marginals_s": 0.0, "t_factors_s": 0.0,
             "t_imu_s": 0.0, "keyframes": 0}
    g0 = gtsam.NonlinearFactorGraph()
    for f in prior_f:
        g0.add(f)
        graph_all.add(f)
    w0 = time.perf_counter()
    isam.update(g0, values0)
    stats["t_update_s"] += time.perf_counter() - w0
    n_kf = 1
    est: dict[int, KeyframeEstimate] = {0: nav.estimate_from(values0, 0)}
    mfactors: list[fac.MeasurementFactor] = []
    records: list[Record] = []
    los_seen = False
    keys_cache: dict[int, list] = {}
    frozen = gtsam.KeyList()
    n_frozen = 0

    def record(t):
        k = n_kf - 1
        e = _current(nav, isam, k)
        w = time.perf_counter()
        keys = keys_cache.setdefault(k, nav.keys_of(k))
        P = error_covariance(e.R, _joint(isam, keys), layout)
        stats["t_marginals_s"] += time.perf_counter() - w
        records.append(Record(float(t), e, P))

    if t_grid[0] >= t_first - 1e-9 and 0 not in by_grid:
        by_grid[0] = []
    for g in sorted(by_grid):
        tg = float(t_grid[g])
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        # new keyframes up to tg
        while n_kf < kf.size and kf[n_kf] <= tg + 1e-9:
            k = n_kf
            w = time.perf_counter()
            prev = est.get(k - 1) or _current(nav, isam, k - 1)
            fs, vals = nav.imu_factor(k, prev)
            stats["t_imu_s"] += time.perf_counter() - w
            for f in fs:
                graph.add(f)
                graph_all.add(f)
            values.insert(vals)
            est[k] = nav.estimate_from(vals, k)
            n_kf += 1
        stats["keyframes"] = n_kf
        # measurements that have arrived by tg
        w = time.perf_counter()
        for i in sorted(by_grid[g], key=lambda i: (meas[i].t, i)):
            m = meas[i]
            if options.mag_until_los and isinstance(m, MagHeading) and los_seen:
                skip("mag_after_los")
                continue
            k = nav.keyframe_of(m.t)
            e = est.get(k) or _current(nav, isam, k)
            try:
                mf = nav.measurement_factor(m, e)
            except ValueError as exc:  # e.g. a degenerate geometry: counted, never silent
                skip(f"invalid:{type(m).__name__}:{exc}"[:80])
                continue
            graph.add(mf.factor)
            graph_all.add(mf.factor)
            mfactors.append(mf)
            if isinstance(m, LosMeasurement):
                los_seen = True
        stats["t_factors_s"] += time.perf_counter() - w
        # one update, then more while the newest keyframe still moves
        k_new = n_kf - 1
        before = est.get(k_new) or _current(nav, isam, k_new)
        w = time.perf_counter()
        while n_frozen < n_kf and kf[n_frozen] < tg - options.relin_window_s:
            for key in nav.keys_of(n_frozen):
                frozen.push_back(key)
            n_frozen += 1
        _update(isam, graph, values, frozen)
        stats["updates"] += 1
        after = _current(nav, isam, k_new)
        d_rot = float(np.linalg.norm(so3.log(after.R @ before.R.T)))
        d_pos = float(np.linalg.norm(after.p - before.p))
        if d_rot > options.iterate_above_rot or d_pos > options.iterate_above_pos:
            # a large step: relinearise at once (an iterated update) until the keyframe settles
            for _ in range(options.max_extra_iterations):
                before = after
                _update(isam, frozen=frozen)
                stats["extra_iterations"] += 1
                after = _current(nav, isam, k_new)
                d_rot = float(np.linalg.norm(so3.log(after.R @ before.R.T)))
                d_pos = float(np.linalg.norm(after.p - before.p))
                if d_rot <= options.iterate_tol_rot and d_pos <= options.iterate_tol_pos:
                    break
        stats["t_update_s"] += time.perf_counter() - w
        # the estimates used to anchor later factors: the current ones
        for k in list(est):
            if k >= k_new - 3:
                est[k] = _current(nav, isam, k)
            else:
                del est[k]
        record(tg)
    values = isam.calculateEstimate()
    return GraphRun("isam2", records, values, graph_all, mfactors, skipped, stats)


def run_batch(nav: NavGraph, source: GraphRun, layout, *, max_iterations: int = 100,
              relative_tol: float = 1e-7) -> GraphRun:
    """Batch Levenberg–Marquardt over all the factors of ``source`` (an iSAM2 run), from its
    final estimate, with every keyframe's joint marginal.

    Parameters
    ----------
    nav : filters.graph.builder.NavGraph
    source : GraphRun
        The iSAM2 run whose factors and estimate are used.
    layout : filters.errorstate.StateLayout
    max_iterations : int
    relative_tol : float
        LM's relative error decrease to stop.

    Returns
    -------
    GraphRun
        ``records``: one per keyframe, at its time.
    """
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(int(max_iterations))
    params.setRelativeErrorTol(float(relative_tol))
    params.setAbsoluteErrorTol(1e-9)
    params.setLinearSolverType("MULTIFRONTAL_QR")  # see Isam2Options.params
    w = time.perf_counter()
    opt = gtsam.LevenbergMarquardtOptimizer(source.graph, source.values, params)
    values = opt.optimize()
    t_lm = time.perf_counter() - w
    w = time.perf_counter()
    # gtsam.Marginals eliminates with Cholesky (not selectable from Python): the marginals come
    # from an iSAM2 Bayes tree (QR) linearised at the batch solution instead — the same numbers
    marg = gtsam.ISAM2(Isam2Options().params())
    marg.update(source.graph, values)
    records = []
    n_kf = sum(1 for k in range(nav.keyframes.size) if values.exists(gtsam.symbol("x", k)))
    for k in range(n_kf):
        e = nav.estimate_from(values, k)
        records.append(Record(e.t, e, error_covariance(e.R, _joint(marg, nav.keys_of(k)), layout)))
    t_m = time.perf_counter() - w
    stats = {"lm_iterations": int(opt.iterations()), "t_lm_s": t_lm, "t_marginals_s": t_m,
             "error_initial": float(source.graph.error(source.values)),
             "error_final": float(source.graph.error(values)),
             "keyframes": n_kf}
    return GraphRun("batch", records, values, source.graph, source.factors, dict(source.skipped), stats)


def factor_counts(run: GraphRun, gate_prob: float) -> dict:
    """Used/rejected counts per ``kind`` and ``kind:tag`` (the EKF's keys), from the final
    whitened χ² of each measurement factor against ``chi2.ppf(gate_prob, m)``."""
    thr: dict[int, float] = {}
    counts: dict[str, list[int]] = {}
    for mf in run.factors:
        e = np.asarray(mf.factor.unwhitenedError(run.values), dtype=float)
        d2 = float(e @ np.linalg.solve(mf.cov, e))
        m = mf.dof
        if m not in thr:
            thr[m] = float(chi2.ppf(gate_prob, m))
        ok = d2 <= thr[m]
        for key in (mf.kind, f"{mf.kind}:{mf.tag}" if mf.tag else None):
            if key is None:
                continue
            c = counts.setdefault(key, [0, 0])
            c[0 if ok else 1] += 1
    return {k: {"used": v[0], "rejected": v[1]} for k, v in sorted(counts.items())}


def outputs(nav: NavGraph, records: Sequence[Record], t_out, layout, imu_noise, clock_noise=None) -> Estimates:
    """Estimates at ``t_out`` from the records: the latest record available at each time, its
    keyframe predicted to the output time with :func:`filters.ins.integrate` and its covariance
    propagated with the EKF's error dynamics.

    Parameters
    ----------
    nav : NavGraph
    records : sequence of Record
        Increasing ``t``.
    t_out : array_like (M,)
        Increasing output times, s, at or after the first record.
    layout : filters.errorstate.StateLayout
    imu_noise : filters.errorstate.ImuNoise
    clock_noise : filters.errorstate.ClockNoise, optional

    Returns
    -------
    filters.errorstate.Estimates
    """
    t_out = np.asarray(t_out, dtype=float)
    if not records:
        raise ValueError("records: empty")
    t_rec = np.array([r.t for r in records])
    idx = np.searchsorted(t_rec, t_out + 1e-9, side="right") - 1
    if np.any(idx < 0):
        raise ValueError("t_out: before the first record")
    M, n = t_out.size, layout.dim
    out = {k: np.empty((M, d)) for k, d in (("p_n", 3), ("v_n", 3), ("q_nb", 4), ("b_g", 3), ("b_a", 3),
                                             ("clock", 2))}
    Ps = np.empty((M, n, n))
    env = nav.env
    c = fac.C_LIGHT
    F0, Qc = error_dynamics(layout, np.eye(3), np.zeros(3), env.w_ie_n, imu_noise, clock_noise)
    j = 0
    while j < M:
        r = records[idx[j]]
        jj = j
        while jj + 1 < M and idx[jj + 1] == idx[j]:
            jj += 1
        e = r.est
        b_g, b_a = np.asarray(e.bias.gyroscope()), np.asarray(e.bias.accelerometer())
        st0 = NavState.from_dcm(p_n=e.p, v_n=e.v, C_nb=e.R, b_g=b_g, b_a=b_a, clock_bias_m=e.clock[0] * c,
                                clock_drift_mps=e.clock[1] * c)
        t_end = float(t_out[jj])
        if t_end > e.t + 1e-9:
            ts, w, f = nav.imu.segment(e.t, t_end)
            _, (P_all, V_all, Q_all) = integrate(st0, ts, w, f, env, return_all=True)
            f_n = e.R @ (np.mean(f, axis=0) - b_a)
        else:
            ts = np.array([e.t])
            P_all, V_all, Q_all = st0.p_n[None], st0.v_n[None], st0.q_nb[None]
            f_n = np.zeros(3)
        for q in range(j, jj + 1):
            tq = float(t_out[q])
            i = int(np.clip(np.searchsorted(ts, tq - 1e-7), 0, ts.size - 1))
            if abs(ts[i] - tq) > 1e-6:  # not on the IMU grid: integrate to it
                tt, ww, ff = nav.imu.segment(e.t, tq)
                s = integrate(st0, tt, ww, ff, env)
                p, v, qn = s.p_n, s.v_n, s.q_nb
            else:
                p, v, qn = P_all[i], V_all[i], Q_all[i]
            T = tq - e.t
            P = r.P
            if T > 1e-9:
                F = F0.copy()
                F[layout.v, layout.att] = -so3.skew(f_n)
                F[layout.v, layout.ba] = -e.R
                F[layout.att, layout.bg] = -e.R
                Phi, Qd = discretize(F, Qc, T)
                P = Phi @ P @ Phi.T + Qd
            out["p_n"][q], out["v_n"][q], out["q_nb"][q] = p, v, qn
            out["b_g"][q], out["b_a"][q] = b_g, b_a
            out["clock"][q] = (e.clock[0] * c + T * e.clock[1] * c, e.clock[1] * c)
            Ps[q] = 0.5 * (P + P.T)
        j = jj + 1
    return Estimates(t=t_out.copy(), P=Ps, **out)
