"""The vision front-end on a flight folder: hints, tracking, ``results/track.csv``, metrics.

:func:`run_tracker` is what ``coopnav track FLIGHT`` runs. For every frame of the tracker's
``cam0`` and every target listed for it in ``flight.yaml`` it calls
:meth:`vision.tracker.Tracker.step` with the navigation hints of the paper's Section 4.1, writes
one row per frame and target to ``FLIGHT/results/track.csv`` and scores the results against
``labels/<tracker>/cam0.csv`` with :func:`vision.metrics.evaluate`.

Navigation hints (decisions; the paper's Section 5.2 uses "the difference between the GNSS
position fix available at the two vehicles")
------------------------------------------------------------------------------------------
* **Attitude** ``C_nb``: the tracker's own autopilot attitude ``<tracker>/ahrs0`` (the paper's
  coarse, heading-poor hint), averaged over the samples within ±0.1 s of the frame timestamp
  (:func:`attitude_at`; ``ahrs_smooth_s=0`` gives the plain slerp of
  :func:`filters.so3.interpolate_quaternions`). The AHRS output carries white noise
  (0.35° per 50 Hz sample in the simulator, ~6 px) that the frame-to-frame prediction of
  eq. (4) differences twice; averaging 10 samples removes most of it (measured: the share of
  frames whose target falls in the 50×50 window grows from 92–96 % to 98–100 %). The window
  reaches 0.1 s past the frame: the hint is ready 0.1 s after the exposure, a latency the
  1 Hz processing absorbs. ``attitude="filter"`` (``coopnav track --attitude filter``,
  beyond the paper) takes the tracker's own navigation filter without the camera instead
  (:func:`filter_attitude`): tilt within ~0.1° instead of the autopilot's 0.5–3°, heading
  within 1.5–3° instead of 20–30°. The camera mount ``C_bc`` is the rotation part of
  ``cam0/sensor.yaml``'s ``T_BS``; its lever arm (centimetres) is neglected, as in the paper.
* **Relative position** ``rho_n``: only what the tracker has at the frame time. The last
  data-link message of the target received at or before the frame (``links/<target>__<
  tracker>.csv``, receive time ≤ frame time) gives the target's broadcast position at its
  ``valid_t``; the tracker's own GNSS fix at that same epoch (its last fix at or before
  ``valid_t``, moved to ``valid_t`` with the fix's velocity when the epochs differ) is
  subtracted, so both positions refer to one instant and share most of their GNSS error.
  The difference is then propagated to the frame time with the two broadcast velocities,
  ``rho(t) = rho(t_valid) + (v_target − v_tracker)(t − t_valid)`` (a message without velocity
  is held constant). At the simulator's 1 Hz link this removes a 0.5 s staleness that is worth
  up to ~10 px at the paper's relative speeds. A tracker without any GNSS fix takes its own
  position from :func:`own_navigation` (a son: its own filter without the camera). Messages
  older than ``max_hint_age_s`` (a link outage) give no hint: the detector then reports
  ``no_hint``; a track continues on
  eq. (4), which needs no relative position.
* **Range hint**: ``|rho_n|`` (the tracker does this itself).
* **Templates**: the detector's starting template is the best of the database bin nearest
  to the hinted range (:meth:`coopnav.templates.TemplateDatabase.select`, which clamps to the
  end bins); outside the database's range limits there is no template, and the result says
  ``no_template_for_range``.

Truth for the metrics: a target counts as present in a frame when its label has
``in_fov = 1`` *and* a visible centroid (a target fully hidden by a cloud is not detectable),
as ``coopnav stats`` counts N_IN.

``fps`` is frames per second of the tracker alone (frame decoding, hint computation and file
writing excluded), with OpenCV limited to ``threads`` threads (default one core), from the
process's CPU time: on a machine shared with other jobs wall-clock time would count the time
they take from us (``fps_wall`` reports it too).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from coopnav.io.schema import Column, TableKind

__all__ = [
    "TRACK_KIND",
    "DatabaseSelector",
    "FlightInputs",
    "attitude_at",
    "BACKGROUND_ORDER",
    "background_breakdown",
    "background_groups",
    "broadcast_relative_position",
    "identity_swaps",
    "load_inputs",
    "make_selector",
    "metrics_from_track_csv",
    "read_track_csv",
    "results_columns",
    "run_inputs",
    "run_tracker",
    "summarize",
    "write_track_csv",
]

_NAN = float("nan")

# ------------------------------------------------------------------------------ track.csv
_STATUSES = ("detected", "tracked", "lost", "not_in_fov")
_METHODS = ("DET", "TM_IN", "MF", "TM_OUT", "NONE")


def _fo(key: str, unit: str | None, doc: str, fmt: str = "%.6f") -> Column:
    return Column(key, key, "float", unit, fmt, optional=True, doc=doc)


#: The schema of ``results/track.csv`` (one row per frame and target, frame order, targets
#: in flight.yaml order). Empty fields are "no value" (NaN). Documented in docs/vision.md.
TRACK_KIND = TableKind(
    name="track",
    path="results/track.csv",
    columns=(
        Column("t_ns", "timestamp", "int64", "ns", "%d", lo=-(2**62), hi=2**62,
               doc="frame timestamp (as in <tracker>/cam0/data.csv)"),
        Column("target", "target", "str", None, "%s", doc="target vehicle name"),
        Column("status", "status", "str", None, "%s", choices=_STATUSES,
               doc="detected / tracked (a measurement) or lost / not_in_fov (none)"),
        Column("method", "method", "str", None, "%s", choices=_METHODS,
               doc="DET, TM_IN, MF, TM_OUT; NONE without a measurement"),
        _fo("u", "px", "measured target centre, right (sub-pixel, distorted image)"),
        _fo("v", "px", "measured target centre, down"),
        _fo("los_x", "", "unit LOS in the camera frame (undistorted), x right", "%.9f"),
        _fo("los_y", "", "unit LOS, y down", "%.9f"),
        _fo("los_z", "", "unit LOS, z along the boresight", "%.9f"),
        _fo("cov_uu", "px^2", "pixel covariance, uu", "%.6g"),
        _fo("cov_uv", "px^2", "pixel covariance, uv", "%.6g"),
        _fo("cov_vv", "px^2", "pixel covariance, vv", "%.6g"),
        *(_fo(f"cov_los_{ij}", "", f"LOS covariance (3x3, rank 2), {ij}", "%.6g")
          for ij in ("xx", "xy", "xz", "yy", "yz", "zz")),
        _fo("score", "", "gamma_max of the method (MF: of the TM-inside before it); for "
            "failures the last NCC computed"),
        Column("reason", "reason", "str", None, "%s", optional=True,
               doc="why there is no measurement (empty when there is one)"),
        _fo("u_pr", "px", "predicted pixel that placed the stripe / window, u", "%.3f"),
        _fo("v_pr", "px", "predicted pixel, v", "%.3f"),
        _fo("range", "m", "range hint used (template, structuring element)", "%.3f"),
        Column("template_updated", "template_updated", "int", None, "%d", choices=(0, 1),
               doc="1 if a new template was cut from this frame (counts in N_upd)"),
        _fo("snr", "", "MF only: candidate response above the background, in sigma", "%.3f"),
        Column("detail", "detail", "str", None, "%s", optional=True,
               doc="every step tried with its outcome (';'-separated, '/' inside a step)"),
    ),
    order="nondecreasing",
    unique=("t_ns", "target"),
    doc="Vision front-end output per frame and target (coopnav track).",
)


def results_columns(results: Sequence) -> dict[str, np.ndarray]:
    """Columns of :data:`TRACK_KIND` from TrackResults (times in s are rounded to ns).

    Parameters
    ----------
    results : sequence of vision.tracker.TrackResult
        In file order.
    """
    n = len(results)
    f = {k: np.full(n, np.nan) for k in ("u", "v", "los_x", "los_y", "los_z", "cov_uu",
                                          "cov_uv", "cov_vv", "score", "u_pr", "v_pr",
                                          "range", "snr")}
    cl = {k: np.full(n, np.nan) for k in ("xx", "xy", "xz", "yy", "yz", "zz")}
    idx = {"xx": (0, 0), "xy": (0, 1), "xz": (0, 2), "yy": (1, 1), "yz": (1, 2), "zz": (2, 2)}
    for i, r in enumerate(results):
        f["u"][i], f["v"][i] = r.u, r.v
        f["los_x"][i], f["los_y"][i], f["los_z"][i] = r.los_c
        f["cov_uu"][i], f["cov_uv"][i], f["cov_vv"][i] = r.cov_uv[0, 0], r.cov_uv[0, 1], \
            r.cov_uv[1, 1]
        for k, (a, b) in idx.items():
            cl[k][i] = r.cov_los[a, b]
        f["score"][i], f["u_pr"][i], f["v_pr"][i] = r.score, r.u_pr, r.v_pr
        f["range"][i], f["snr"][i] = r.range_m, r.snr
    cols: dict[str, np.ndarray] = {
        "t_ns": np.array([int(round(r.t * 1e9)) for r in results], dtype=np.int64),
        "target": np.array([r.target for r in results], dtype=str),
        "status": np.array([r.status for r in results], dtype=str),
        "method": np.array([r.method for r in results], dtype=str),
        **{k: f[k] for k in ("u", "v", "los_x", "los_y", "los_z", "cov_uu", "cov_uv", "cov_vv")},
        **{f"cov_los_{k}": cl[k] for k in cl},
        "score": f["score"],
        "reason": np.array([r.reason for r in results], dtype=str),
        "u_pr": f["u_pr"], "v_pr": f["v_pr"], "range": f["range"],
        "template_updated": np.array([int(bool(r.template_updated)) for r in results],
                                     dtype=np.int64),
        "snr": f["snr"],
        "detail": np.array([r.detail.replace(",", "/") for r in results], dtype=str),
    }
    if n == 0:
        cols["target"] = cols["status"] = cols["method"] = np.array([], dtype=str)
        cols["reason"] = cols["detail"] = np.array([], dtype=str)
    return cols


def write_track_csv(path: str | os.PathLike, results: Sequence, t_ns: Sequence[int] | None = None
                    ) -> Path:
    """Write TrackResults to a ``track.csv`` atomically (validated by :data:`TRACK_KIND`).

    Parameters
    ----------
    path : path-like
    results : sequence of TrackResult
        Rows in file order.
    t_ns : sequence of int, optional
        Exact integer frame timestamps, one per result (default: ``round(t · 1e9)``, which
        can be off by a nanosecond for times beyond ~2.5 months).
    """
    from coopnav.io.csvio import write_table

    cols = results_columns(results)
    if t_ns is not None:
        t = np.asarray(t_ns, dtype=np.int64)
        if t.shape != (len(results),):
            raise ValueError(f"t_ns: {t.shape[0]} timestamps for {len(results)} results")
        cols["t_ns"] = t
    return write_table(path, TRACK_KIND, cols, name=str(path))


def read_track_csv(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read and validate a ``track.csv`` (columns of :data:`TRACK_KIND`)."""
    from coopnav.io.csvio import read_table

    return read_table(path, TRACK_KIND, name=str(path))


# ------------------------------------------------------------------------------ templates
@dataclass(frozen=True)
class DatabaseSelector:
    """The detector's ``select_template`` on a template database.

    ``TemplateDatabase.select`` clamps to the nearest bin; a range outside the database's
    limits ``[range_bins_m[0], range_bins_m[-1]]`` returns None instead, so that the tracker
    reports ``no_template_for_range`` rather than matching a template of a very different size.

    Returns a list of ``(image, range_m, centre_px)`` (the labelled target centre in template
    pixels): the templates of the nearest bin, best first (:meth:`~coopnav.templates.
    TemplateDatabase.in_bin`), or the database's choice for an empty bin
    (:meth:`~coopnav.templates.TemplateDatabase.select`). The detector tries the first
    ``TrackerParams.det_templates`` of them.
    """

    db: Any  # coopnav.templates.TemplateDatabase

    def __call__(self, range_m: float):
        edges = self.db.range_bins_m
        if not (math.isfinite(range_m) and edges[0] <= range_m <= edges[-1]) or not len(self.db):
            return None
        same = list(self.db.in_bin(range_m)) or [self.db.select(range_m)]
        return [(t.image, t.range_m, t.centre_px) for t in same]


def make_selector(templates=None) -> Callable[[float], Any]:
    """A ``select_template`` from a database, its folder, or a callable.

    Parameters
    ----------
    templates : None, path-like, TemplateDatabase or callable
        None: the shipped database ``data/templates`` (:func:`coopnav.templates.
        load_template_database`); a folder (or its ``index.yaml``); a loaded database; or a
        ready ``select_template(range_m)`` callable (returned as is).

    Raises
    ------
    ValueError
        The database cannot be loaded (the message names the file).
    """
    from coopnav.templates import TemplateDatabase, load_template_database

    if templates is None or isinstance(templates, (str, os.PathLike)):
        try:
            db = load_template_database(templates)
        except ValueError as exc:
            hint = "" if templates is not None else (
                " (no default template database yet: build one with "
                "coopnav.templates.build_template_database and pass --templates DB)")
            raise ValueError(f"{exc}{hint}") from None
        return DatabaseSelector(db)
    if isinstance(templates, TemplateDatabase):
        return DatabaseSelector(templates)
    if callable(templates):
        return templates
    raise ValueError(f"templates: expected None, a folder, a TemplateDatabase or a callable, "
                     f"got {type(templates).__name__}")


# ------------------------------------------------------------------------------ inputs
@dataclass(frozen=True)
class FlightInputs:
    """Everything the front-end needs from a flight, aligned to the tracker's frames.

    Attributes
    ----------
    root : Path
        Flight folder.
    tracker : str
        Vehicle carrying the camera.
    targets : tuple of str
        Its targets (flight.yaml order).
    t_ns : ndarray, shape (N,), int64
        Frame timestamps.
    camera : vision.camera.PinholeCamera
    C_bc : ndarray, shape (3, 3)
        Camera → body (``T_BS`` rotation).
    C_nb : ndarray, shape (N, 3, 3)
        Autopilot attitude (body → NED) at each frame.
    rho_n : dict name → ndarray, shape (N, 3)
        Broadcast relative position tracker → target at each frame, m; NaN rows where the
        tracker has no (recent enough) message.
    rho_n_rate : dict name → ndarray, shape (N, 3)
        Relative velocity target − tracker, m/s (NaN where unknown).
    in_fov, u_true, v_true : dict name → ndarray, shape (N,)
        Truth from the labels (present = in_fov and a visible centroid).
    range_true : dict name → ndarray, shape (N,)
        True range from the labels, m.
    read_frame : callable
        ``read_frame(i) -> ndarray`` (raises on an unreadable image).
    rate_hz : float
        Camera rate from its sensor.yaml.
    attitude : str
        Where ``C_nb`` comes from (:data:`ATTITUDE_SOURCES`; ``filter`` records the filter:
        ``chief_filter`` or ``son_filter``).
    background : dict name → ndarray of str, shape (N,), or None
        What lies behind the target in each frame, from the labels (sky, cloud, terrain,
        saturated; ``none`` when it is not visible); None when the truth has no such column.
    """

    root: Path
    tracker: str
    targets: tuple[str, ...]
    t_ns: np.ndarray
    camera: Any
    C_bc: np.ndarray
    C_nb: np.ndarray
    rho_n: Mapping[str, np.ndarray]
    rho_n_rate: Mapping[str, np.ndarray]
    in_fov: Mapping[str, np.ndarray]
    u_true: Mapping[str, np.ndarray]
    v_true: Mapping[str, np.ndarray]
    range_true: Mapping[str, np.ndarray]
    read_frame: Callable[[int], np.ndarray] = field(repr=False)
    rate_hz: float = 1.0
    attitude: str = "ahrs"
    background: Mapping[str, np.ndarray] | None = None

    @property
    def n_frames(self) -> int:
        return int(self.t_ns.shape[0])


def _pick_tracker(flight, tracker: str | None) -> str:
    if tracker is not None:
        vm = flight.vehicle(tracker)
        if "cam0" not in vm.sensors or not vm.targets:
            raise ValueError(f"--tracker {tracker}: needs a cam0 sensor and targets in "
                             f"{flight.root}/flight.yaml")
        return tracker
    for v in flight.meta.vehicles:
        if v.targets and "cam0" in v.sensors:
            return v.name
    raise ValueError(f"{flight.root}/flight.yaml: no vehicle has a cam0 sensor and targets")


def _has_fix(flight, tracker: str) -> bool:
    if "gnss0" not in flight.vehicle(tracker).sensors:
        return False
    return bool(np.asarray(flight.table(tracker, "gnss0/fix")["t_ns"]).size)


def son_own_filter(flight, output_rate_hz: float | None = None):
    """A son's own navigation without the camera: the son EKF's ``ins+prall`` estimates.

    IMU, barometer, magnetometer, every pseudorange, shadow matching
    (:func:`coopnav.estimation.son.run_son`), started from the father as that filter starts —
    with the first frame's LOS to the father, which the front-end has not produced yet: that
    one LOS comes from the labels (simulation), standing for a first detection. Seeded with
    the flight's seed. ``load_inputs(attitude="filter")`` runs it once for both
    :func:`filter_attitude` and :func:`own_navigation`.

    Parameters
    ----------
    flight : coopnav.io.Flight
    output_rate_hz : float, optional
        Output rate, Hz (default: the son configuration's, 10 Hz).

    Returns
    -------
    estimates
        ``run_son(...).estimates``: ``t`` (M,) s, ``p_n``, ``v_n`` (M, 3), ``q_nb`` (M, 4), ...
    """
    from coopnav.estimation.son import SonConfig, run_son

    seed = flight.meta.seed if flight.meta.seed is not None else 0
    extra = {} if output_rate_hz is None else {"output_rate_hz": output_rate_hz}
    return run_son(flight, SonConfig.from_name("ins+prall", los_seed=seed, init_seed=seed,
                                               **extra)).estimates


def own_navigation(flight, tracker: str, son_estimates=None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """The tracker's own antenna position and velocity for the hints.

    Its GNSS fixes (``gnss0/fix.csv``). A son that has none (the canyon: ≤ 3 satellites)
    navigates with its own filter without the camera, as it would in flight
    (:func:`son_own_filter`).

    Parameters
    ----------
    flight : coopnav.io.Flight
    tracker : str
    son_estimates : optional
        A son's :func:`son_own_filter` estimates already computed (any output rate); the
        filter is run at 10 Hz when they are not given.

    Returns
    -------
    t_s : (M,) s
    p_n, v_n : (M, 3) m, m/s
        NED, at the antenna.
    source : {"fix", "son_filter", "none"}
    """
    from coopnav.flightstats import fix_positions_n

    if _has_fix(flight, tracker):
        fix = flight.table(tracker, "gnss0/fix")
        t_fix, p_fix = fix_positions_n(flight, tracker)
        v_fix = np.stack([fix["v_n"], fix["v_e"], fix["v_d"]], -1).astype(float)
        return np.asarray(t_fix, dtype=float), np.asarray(p_fix, dtype=float).reshape(-1, 3), v_fix, "fix"
    if flight.vehicle(tracker).role == "son":
        from filters import so3

        est = son_estimates if son_estimates is not None else son_own_filter(flight)
        lever = np.asarray(flight.sensor_yaml(tracker, "gnss0")["antenna_lever_arm_b"], dtype=float)
        p_ant = est.p_n + np.einsum("nij,j->ni", so3.quat_to_dcm(est.q_nb), lever)
        return np.asarray(est.t, dtype=float), p_ant, np.asarray(est.v_n, dtype=float), "son_filter"
    return np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)), "none"


def broadcast_relative_position(flight, tracker: str, target: str, t_ns: np.ndarray,
                                max_age_s: float = 5.0, propagate: bool = True, own=None
                                ) -> tuple[np.ndarray, np.ndarray]:
    """Relative position tracker → target at each frame from the data link (module docstring).

    Parameters
    ----------
    flight : coopnav.io.Flight
    tracker, target : str
    t_ns : ndarray, shape (N,), int64
        Frame timestamps.
    max_age_s : float
        Messages whose payload is older than this at the frame time give no hint, s.
    propagate : bool
        Propagate to the frame time with the broadcast velocities.
    own : tuple, optional
        The tracker's navigation ``(t_s, p_n, v_n, source)`` (:func:`own_navigation`, computed
        when not given).

    Returns
    -------
    rho_n : ndarray, shape (N, 3)
        Relative position, m; NaN rows where there is no hint.
    rho_n_rate : ndarray, shape (N, 3)
        Relative velocity target − tracker (broadcast velocity minus the tracker's own GNSS
        velocity at the same epoch), m/s; NaN where either is missing.
    """
    from coopnav.geodesy import geodetic_to_ned

    link = flight.link(target, tracker)
    t_rx = np.asarray(link["t_ns"], dtype=np.int64)
    t_valid = np.asarray(link["valid_t_ns"], dtype=np.int64) * 1e-9
    p_tgt = geodetic_to_ned(link["lat_deg"], link["lon_deg"], link["h"], flight.meta.origin)
    p_tgt = np.asarray(p_tgt, dtype=float).reshape(-1, 3)
    v_tgt = np.stack([link["v_n"], link["v_e"], link["v_d"]], -1).astype(float)
    t_fix, p_fix, v_fix, _ = own if own is not None else own_navigation(flight, tracker)

    n = t_ns.shape[0]
    out = np.full((n, 3), np.nan)
    out_rate = np.full((n, 3), np.nan)
    if t_fix.size == 0:
        # no own navigation at all: no relative position, hence no navigation hint; every frame
        # becomes "no measurement" with its reason in track.csv
        return out, out_rate
    i = np.searchsorted(t_rx, t_ns, side="right") - 1  # last message received by the frame
    t = np.asarray(t_ns, dtype=np.int64) * 1e-9
    ok = i >= 0
    if not ok.any():
        return out, out_rate
    ii = np.where(ok, i, 0)
    tv = t_valid[ii]
    j = np.searchsorted(t_fix, tv + 1e-9, side="right") - 1  # own fix at or before the epoch
    ok &= j >= 0
    jj = np.where(j >= 0, j, 0)
    ok &= (t - tv) <= max_age_s
    dt_fix = tv - t_fix[jj]
    v_own = np.where(np.isfinite(v_fix[jj]), v_fix[jj], 0.0)
    p_own = p_fix[jj] + v_own * dt_fix[:, None]
    rho = p_tgt[ii] - p_own
    vt = v_tgt[ii]
    rate = vt - v_fix[jj]  # NaN where the message or the fix has no velocity
    if propagate:
        has_v = np.all(np.isfinite(vt), axis=1)
        dv = np.where(has_v[:, None], vt - v_own, 0.0)
        rho = rho + dv * (t - tv)[:, None]
    out[ok] = rho[ok]
    out_rate[ok] = rate[ok]
    return out, out_rate


#: ``load_inputs(attitude=...)`` / ``coopnav track --attitude``
ATTITUDE_SOURCES = ("ahrs", "filter")
#: output rate of the navigation filter whose attitude the hints take, Hz: the slerp between
#: two outputs reads at most 1/50 s of IMU after the frame, less than any pipeline's latency
FILTER_ATTITUDE_RATE_HZ = 50.0


def filter_attitude(flight, tracker: str, son_estimates=None
                    ) -> tuple[np.ndarray, np.ndarray, str]:
    """The tracker's attitude from its own navigation filter without the camera (beyond the
    paper's autopilot hint).

    A vehicle with GNSS fixes runs the chief EKF's ``gnss-ins-mag`` configuration (IMU, GNSS,
    magnetometer: :func:`coopnav.estimation.chief.run_chief`); a son without fixes its own
    ``ins+prall`` filter (:func:`son_own_filter`; ``son_estimates``, when given, are that
    filter's output at :data:`FILTER_ATTITUDE_RATE_HZ`, already computed). Both are causal:
    the estimate at an output time uses the measurements received by then. The camera is
    not used, so the front-end does not feed on its own output; an online system would use
    the full filter's attitude (with the LOS), which is at least as good.

    Returns
    -------
    t_ns : ndarray, shape (M,), int64
        Output stamps (every 1/:data:`FILTER_ATTITUDE_RATE_HZ` s from the filter's start).
    q_nb : ndarray, shape (M, 4)
    source : {"chief_filter", "son_filter"}

    Raises
    ------
    ValueError
        The vehicle lacks what the filter needs (named by the filter's own checks).
    """
    vm = flight.vehicle(tracker)
    has_fix = _has_fix(flight, tracker)
    if not has_fix and vm.role == "son":
        est = son_estimates if son_estimates is not None else \
            son_own_filter(flight, FILTER_ATTITUDE_RATE_HZ)
        t_ns = np.round(np.asarray(est.t, dtype=float) * 1e9).astype(np.int64)
        return t_ns, np.asarray(est.q_nb, dtype=float), "son_filter"
    if not has_fix:
        raise ValueError(f"{flight.root}/{tracker}/gnss0/fix.csv: --attitude filter needs the "
                         f"tracker's GNSS fixes (or a son's own filter); {tracker!r} has none")
    from coopnav.estimation.chief import ChiefConfig, run_chief

    run = run_chief(flight, ChiefConfig.from_name("gnss-ins-mag", vehicle=tracker,
                                                  output_rate_hz=FILTER_ATTITUDE_RATE_HZ))
    return (np.asarray(run.t_ns, dtype=np.int64), np.asarray(run.estimates.q_nb, dtype=float),
            "chief_filter")


def attitude_at(t_src_ns: np.ndarray, q_src: np.ndarray, t_ns: np.ndarray,
                smooth_s: float = 0.1) -> np.ndarray:
    """Autopilot attitude at frame times: slerp, or the mean over ``±smooth_s``.

    Parameters
    ----------
    t_src_ns : ndarray, shape (M,), int64
        AHRS sample times.
    q_src : ndarray, shape (M, 4)
        ``q_nb`` samples (Hamilton, scalar first).
    t_ns : ndarray, shape (N,), int64
        Frame times.
    smooth_s : float
        Half-width of the averaging window, s; 0: slerp between the bracketing samples
        (:func:`filters.so3.interpolate_quaternions`). With a window, the sign-aligned
        quaternions of the samples within ``±smooth_s`` are averaged and normalised (the
        chordal mean, exact to second order for the small spread of 0.2 s of attitude);
        frames with fewer than two samples in the window fall back to slerp.

    Returns
    -------
    ndarray, shape (N, 4)
    """
    from filters import so3

    t_src = np.asarray(t_src_ns, dtype=np.int64)
    t = np.asarray(t_ns, dtype=np.int64)
    q_src = np.asarray(q_src, dtype=float)
    out = so3.interpolate_quaternions(t_src * 1e-9, q_src, t * 1e-9)
    if not smooth_s > 0:
        return out
    h = int(round(smooth_s * 1e9))
    lo = np.searchsorted(t_src, t - h, side="left")
    hi = np.searchsorted(t_src, t + h, side="right")
    for i in range(t.size):
        if hi[i] - lo[i] < 2:
            continue
        qq = q_src[lo[i]:hi[i]]
        qq = qq * np.where(qq @ out[i] < 0, -1.0, 1.0)[:, None]
        m = qq.mean(axis=0)
        out[i] = m / np.linalg.norm(m)
    return out


def load_inputs(flight_dir: str | os.PathLike, tracker: str | None = None,
                max_hint_age_s: float = 5.0, propagate: bool = True,
                ahrs_smooth_s: float = 0.1, attitude: str = "ahrs") -> FlightInputs:
    """Read a flight's frames list, hints and truth for the front-end (module docstring).

    Parameters
    ----------
    flight_dir : path-like
    tracker : str, optional
        Camera vehicle (default: the first vehicle with a cam0 and targets).
    max_hint_age_s, propagate
        See :func:`broadcast_relative_position`.
    ahrs_smooth_s : float
        Half-width of the AHRS averaging window around each frame, s (:func:`attitude_at`).
    attitude : {"ahrs", "filter"}
        The attitude hint: the autopilot's (the paper's) or the tracker's own navigation
        filter without the camera (:func:`filter_attitude`; frames before the filter's first
        output keep the autopilot's).

    Raises
    ------
    ValueError
        A missing or invalid file (named), no camera vehicle, no labels.
    """
    from coopnav.io import Flight
    from filters import so3

    if attitude not in ATTITUDE_SOURCES:
        raise ValueError(f"attitude: expected one of {ATTITUDE_SOURCES}, got {attitude!r}")
    flight = Flight.open(flight_dir)
    tracker = _pick_tracker(flight, tracker)
    targets = tuple(flight.vehicle(tracker).targets)
    t_ns = np.asarray(flight.frame_times(tracker), dtype=np.int64)
    if t_ns.size == 0:
        raise ValueError(f"{flight.root}/{tracker}/cam0/data.csv: no frames")
    cam_yaml = flight.sensor_yaml(tracker, "cam0")
    C_bc = np.array(np.asarray(cam_yaml["T_BS"], dtype=float)[:3, :3])
    camera = flight.camera(tracker)
    ahrs = flight.table(tracker, "ahrs0")
    q = np.stack([ahrs["q_w"], ahrs["q_x"], ahrs["q_y"], ahrs["q_z"]], -1)
    q_frames = attitude_at(ahrs["t_ns"], q, t_ns, ahrs_smooth_s)
    source = "ahrs"
    son_est = None
    if attitude == "filter":
        if not _has_fix(flight, tracker) and flight.vehicle(tracker).role == "son":
            # one son filter run for the attitude and the own position; the hints then
            # read the own position at 50 Hz instead of 10 Hz (the same filter: its 10-Hz
            # estimates are every fifth 50-Hz one), propagated over ≤ 0.02 s instead of 0.1 s
            son_est = son_own_filter(flight, FILTER_ATTITUDE_RATE_HZ)
        t_f, q_f, source = filter_attitude(flight, tracker, son_estimates=son_est)
        ok = t_ns >= t_f[0]  # before the filter starts: the autopilot's
        if ok.any():
            q_frames[ok] = attitude_at(t_f, q_f, t_ns[ok], 0.0)
    C_nb = so3.quat_to_dcm(q_frames)
    lab = flight.labels(tracker)
    rho, rate, in_fov, u_true, v_true, r_true, bg = {}, {}, {}, {}, {}, {}, {}
    own = own_navigation(flight, tracker, son_estimates=son_est)
    for name in targets:
        rho[name], rate[name] = broadcast_relative_position(flight, tracker, name, t_ns,
                                                            max_hint_age_s, propagate, own)
        sel = np.asarray(lab["target"]) == name
        lt = np.asarray(lab["t_ns"])[sel]
        k = np.searchsorted(lt, t_ns)
        found = (k < lt.size) & (lt[np.minimum(k, lt.size - 1)] == t_ns) if lt.size else \
            np.zeros(t_ns.size, bool)
        if not found.all():
            missing = int(t_ns[np.flatnonzero(~found)[0]])
            raise ValueError(f"{flight.root}/labels/{tracker}/cam0.csv: no label for target "
                             f"{name!r} at frame {missing} ns")
        kk = np.minimum(k, max(lt.size - 1, 0))
        u = np.asarray(lab["u"], float)[sel][kk]
        v = np.asarray(lab["v"], float)[sel][kk]
        fov = np.asarray(lab["in_fov"])[sel][kk].astype(bool) & np.isfinite(u) & np.isfinite(v)
        in_fov[name], u_true[name], v_true[name] = fov, u, v
        r_true[name] = np.asarray(lab["range"], float)[sel][kk]
        bg[name] = np.asarray(lab["background"]).astype(str)[sel][kk]

    def read(i: int) -> np.ndarray:
        return flight.read_frame(tracker, int(t_ns[i]))

    return FlightInputs(Path(flight_dir), tracker, targets, t_ns, camera, C_bc, C_nb, rho,
                        rate, in_fov, u_true, v_true, r_true, read,
                        float(cam_yaml.get("rate_hz", 1.0) or 1.0), source, bg)


# ------------------------------------------------------------------------------ running
class _Threads:
    """Limit OpenCV's threads within a block (the one-core fps figure), then restore."""

    def __init__(self, n: int | None):
        self.n = n
        self.old = None

    def __enter__(self):
        if self.n is not None:
            import cv2

            self.old = cv2.getNumThreads()
            cv2.setNumThreads(int(self.n))
        return self

    def __exit__(self, *exc):
        if self.old is not None:
            import cv2

            cv2.setNumThreads(self.old)
        return False


def run_inputs(inputs: FlightInputs, params=None, selector=None, frames: Sequence | None = None,
               threads: int | None = 1, detection_only: bool = False,
               progress: bool = False, timing: dict | None = None
               ) -> tuple[dict[str, list], float]:
    """Run the front-end over prepared inputs.

    Parameters
    ----------
    inputs : FlightInputs
    params : vision.params.TrackerParams, optional
    selector : callable
        ``select_template(range_m)`` (see :func:`make_selector`).
    frames : sequence of ndarray or None, optional
        Pre-decoded frames (None entries = unreadable); default: read each with
        ``inputs.read_frame`` (an unreadable image becomes ``unreadable_frame``).
    threads : int or None
        OpenCV threads during the run (None: leave as is).
    detection_only : bool
        Every frame processed by the detector alone, from a fresh state (the paper's
        Section 5.3 analysis, Figures 13–14); default the full Figure 3 state machine.
    progress : bool
        tqdm bar on stderr.
    timing : dict, optional
        Filled with ``wall_s`` and ``cpu_s``.

    Returns
    -------
    results : dict name → list of TrackResult
        One per frame, per target.
    seconds : float
        CPU time of this process spent in the tracker, s (decoding and hint look-up
        excluded). With one OpenCV thread this is the one-core cost, unaffected by other
        jobs sharing the machine (wall-clock time is in ``timing``).
    """
    from vision.params import TrackerParams
    from vision.tracker import TargetInput, Tracker, TrackState, track_target

    params = params if params is not None else TrackerParams()
    if selector is None:
        raise ValueError("selector: a select_template callable is required (make_selector)")
    trk = Tracker(params)
    out: dict[str, list] = {name: [] for name in inputs.targets}
    elapsed = cpu = 0.0
    it = range(inputs.n_frames)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc=f"track {inputs.root.name}", unit="frame", leave=False)
    with _Threads(threads):
        for i in it:
            if frames is not None:
                img = frames[i]
            else:
                try:
                    img = inputs.read_frame(i)
                except (ValueError, OSError):
                    img = None  # the tracker reports unreadable_frame
            tgt = {}
            for name in inputs.targets:
                r = inputs.rho_n[name][i]
                q = inputs.rho_n_rate[name][i]
                tgt[name] = TargetInput(selector, rho_n=None if np.all(np.isnan(r)) else r,
                                        rho_n_rate=None if np.any(np.isnan(q)) else q)
            t = float(inputs.t_ns[i]) * 1e-9
            t0, c0 = time.perf_counter(), time.process_time()
            if detection_only:
                res = {name: track_target(TrackState(), t, img, inputs.camera, inputs.C_bc,
                                          inputs.C_nb[i], name, tgt[name], params)[1]
                       for name in inputs.targets}
            else:
                res = trk.step(t, img, inputs.camera, inputs.C_bc, inputs.C_nb[i], tgt)
            cpu += time.process_time() - c0
            elapsed += time.perf_counter() - t0
            for name in inputs.targets:
                out[name].append(res[name])
    if timing is not None:
        timing["wall_s"] = elapsed
        timing["cpu_s"] = cpu
    return out, cpu


def _metrics_dict(m) -> dict[str, Any]:
    d = m.to_dict()
    keys = ("frames", "CD", "MD", "FA", "WD", "FA_WD", "N_upd", "err_u_mean_px",
            "err_u_std_px", "err_v_mean_px", "err_v_std_px", "action")
    out = {k: d[k] for k in keys}
    out.update({"n_in": d["n_in"], "n_out": d["n_out"], "n_err": d["n_err"],
                "table8": d["table8"]})
    return out


def identity_swaps(results: Sequence, name: str, inputs: FlightInputs,
                   tau_pix: float = 10.0) -> np.ndarray:
    """Frames where ``name``'s measurement lies on *another* target (an identity swap).

    A measurement of target ``name`` within ``tau_pix`` px on both axes of another target's
    true pixel (that target in the image) has taken the other's identity. The paper's metrics
    already score it as a wrong detection (WD, or FA when ``name`` itself is out of view);
    this count tells swaps apart from other WDs (several targets only; all False with one).

    Parameters
    ----------
    results : sequence of vision.tracker.TrackResult, length N
        ``name``'s results, one per frame.
    name : str
    inputs : FlightInputs
        Truth of every target (``in_fov``, ``u_true``, ``v_true``).
    tau_pix : float
        Pixel threshold, px.

    Returns
    -------
    ndarray of bool, shape (N,)
    """
    u = np.array([r.u if r.declared else np.nan for r in results], dtype=float)
    v = np.array([r.v if r.declared else np.nan for r in results], dtype=float)
    out = np.zeros(u.shape, bool)
    for other in inputs.targets:
        if other == name:
            continue
        ut, vt = inputs.u_true[other], inputs.v_true[other]
        with np.errstate(invalid="ignore"):
            out |= inputs.in_fov[other] & (np.abs(u - ut) < tau_pix) & (np.abs(v - vt) < tau_pix)
    return out


#: Row order of ``by_background``: the labels' backgrounds (coopnav.io.schema.BACKGROUNDS),
#: then the frames where the target counts as absent.
BACKGROUND_ORDER = ("sky", "cloud", "terrain", "saturated", "none", "absent")


def background_groups(inputs: FlightInputs, name: str) -> np.ndarray | None:
    """The group of every frame for ``by_background``: the label's background where the
    target counts as present (``in_fov``), ``absent`` where it does not (scored CD when
    declared out, FA otherwise); None without backgrounds in the truth.

    Returns
    -------
    ndarray of str, shape (N,), or None
    """
    if inputs.background is None or name not in inputs.background:
        return None
    bg = np.asarray(inputs.background[name]).astype(str)
    return np.where(np.asarray(inputs.in_fov[name], bool), bg, "absent")


def background_breakdown(inputs: FlightInputs, name: str, classes) -> dict | None:
    """``by_background`` of one target: :func:`vision.metrics.class_breakdown` of its frame
    ``classes`` (shape (N,)) over :func:`background_groups`; None without backgrounds."""
    from vision.metrics import class_breakdown

    group = background_groups(inputs, name)
    return None if group is None else class_breakdown(classes, group, BACKGROUND_ORDER)


def metrics_from_track_csv(inputs: FlightInputs, path: str | os.PathLike,
                           tau_pix: float = 10.0) -> dict[str, tuple[Any, dict]]:
    """The paper's metrics of a written ``track.csv`` against the flight's labels.

    Parameters
    ----------
    inputs : FlightInputs
        The flight's frames and truth (:func:`load_inputs`).
    path : path-like
        A ``track.csv`` (:data:`TRACK_KIND`) of that flight.
    tau_pix : float
        Pixel threshold, px.

    Returns
    -------
    dict target → (vision.metrics.VisionMetrics, columns)
        ``columns``: ``declared`` (bool), ``method`` (str), ``u``, ``v`` (px), shape (N,) each.

    Raises
    ------
    ValueError
        An unreadable or invalid file (named), or a target whose rows are not the frames of
        ``cam0/data.csv``.
    """
    from vision.metrics import evaluate_arrays

    tab = read_track_csv(path)
    out = {}
    for name in inputs.targets:
        sel = np.asarray(tab["target"]) == name
        if not np.array_equal(np.asarray(tab["t_ns"])[sel], inputs.t_ns):
            raise ValueError(f"{path}: the rows of target {name!r} do not match the frames of "
                             f"{inputs.tracker}/cam0/data.csv (re-run coopnav track or coopnav "
                             "run --force)")
        cols = {"declared": np.isin(np.asarray(tab["status"])[sel], ("detected", "tracked")),
                "method": np.asarray(tab["method"])[sel],
                "u": np.asarray(tab["u"], float)[sel], "v": np.asarray(tab["v"], float)[sel]}
        n_upd = int(np.asarray(tab["template_updated"])[sel].sum())
        m = evaluate_arrays(cols["declared"], cols["method"], cols["u"], cols["v"],
                            inputs.in_fov[name], inputs.u_true[name], inputs.v_true[name],
                            n_upd, tau_pix)
        out[name] = (m, cols)
    return out


def summarize(inputs: FlightInputs, results: Mapping[str, list], seconds: float,
              params=None, wall_seconds: float | None = None) -> dict[str, Any]:
    """The metrics JSON of ``coopnav track`` (keys documented in docs/vision.md).

    With one target the top-level figures are that target's; with several they are pooled
    over all (frame, target) pairs and ``targets`` holds each one's.
    """
    from vision.metrics import class_breakdown, evaluate, evaluate_arrays, prediction_error_stats
    from vision.params import TrackerParams

    params = params if params is not None else TrackerParams()
    per: dict[str, Any] = {}
    pooled = {k: [] for k in ("declared", "method", "u", "v", "in_fov", "ut", "vt")}
    groups = []
    n_upd = 0
    for name in inputs.targets:
        res = results[name]
        m = evaluate(res, inputs.in_fov[name], inputs.u_true[name], inputs.v_true[name],
                     params.tau_pix)
        d = _metrics_dict(m)
        # The predictions the detector actually used (frames where it ran), truth − prediction.
        det = np.array([r.method in ("DET", "NONE") and np.isfinite(r.u_pr) and
                        (r.method == "DET" or r.detail.startswith("DET")) for r in res])
        upr = np.where(det, [r.u_pr for r in res], np.nan)
        vpr = np.where(det, [r.v_pr for r in res], np.nan)
        d["prediction_detection"] = prediction_error_stats(
            upr, vpr, inputs.u_true[name], inputs.v_true[name], inputs.in_fov[name],
            W_v_det=params.W_v_det).to_dict()
        group = background_groups(inputs, name)
        if group is not None:
            d["by_background"] = class_breakdown(m.classes, group, BACKGROUND_ORDER)
        sw = identity_swaps(res, name, inputs, params.tau_pix)
        d["swaps"] = int(sw.sum())
        d["swap_pct"] = 100.0 * float(sw.mean()) if sw.size else 0.0
        per[name] = d
        n_upd += m.N_upd
        pooled["declared"].append([r.declared for r in res])
        pooled["method"].append([r.method for r in res])
        pooled["u"].append([r.u for r in res])
        pooled["v"].append([r.v for r in res])
        pooled["in_fov"].append(inputs.in_fov[name])
        pooled["ut"].append(inputs.u_true[name])
        pooled["vt"].append(inputs.v_true[name])
        groups.append(group)
    if len(inputs.targets) == 1:
        top = dict(per[inputs.targets[0]])
    else:
        cat = {k: np.concatenate([np.asarray(x) for x in v]) for k, v in pooled.items()}
        m = evaluate_arrays(cat["declared"].astype(bool), cat["method"], cat["u"], cat["v"],
                            cat["in_fov"].astype(bool), cat["ut"], cat["vt"], n_upd,
                            params.tau_pix)
        top = _metrics_dict(m)
        if all(g is not None for g in groups):
            top["by_background"] = class_breakdown(m.classes, np.concatenate(groups),
                                                   BACKGROUND_ORDER)
    n = inputs.n_frames
    n_pairs = sum(len(results[name]) for name in inputs.targets)
    top["swaps"] = int(sum(per[name]["swaps"] for name in inputs.targets))
    top["swap_pct"] = 100.0 * top["swaps"] / n_pairs if n_pairs else 0.0
    top["fps"] = n / seconds if seconds > 0 else _NAN
    top["ms_per_frame"] = 1e3 * seconds / n if n else _NAN
    if wall_seconds is not None:
        top["fps_wall"] = n / wall_seconds if wall_seconds > 0 else _NAN
    top["camera_frames"] = n
    top["flight"] = str(inputs.root)
    top["tracker"] = inputs.tracker
    top["attitude"] = inputs.attitude
    top["targets"] = per
    return top


def run_tracker(flight_dir: str | os.PathLike, params=None, templates=None,
                out: str | os.PathLike | None = None, *, tracker: str | None = None,
                threads: int | None = 1, progress: bool = False, write: bool = True,
                attitude: str = "ahrs") -> tuple[dict[str, list], dict[str, Any]]:
    """Run the vision front-end on a flight and score it (``coopnav track``).

    Parameters
    ----------
    flight_dir : path-like
        Flight folder with rendered frames and labels.
    params : vision.params.TrackerParams, optional
        Default: the paper's settings.
    templates : None, path-like, TemplateDatabase or callable
        See :func:`make_selector` (default: the shipped database).
    out : path-like, optional
        Where to write the results table (default ``FLIGHT/results/track.csv``).
    tracker : str, optional
        Camera vehicle (default: the first with a cam0 and targets).
    threads : int or None
        OpenCV threads while tracking (1: the one-core fps figure).
    progress : bool
    write : bool
        Write the table (False: only return the results).
    attitude : {"ahrs", "filter"}
        The attitude hint (:func:`load_inputs`).

    Returns
    -------
    results : dict target → list of TrackResult
        One per frame.
    metrics : dict
        :func:`summarize`'s figures (``frames, CD, MD, FA, WD, FA_WD, N_upd, err_*, action,
        fps`` …).

    Raises
    ------
    ValueError
        Invalid flight files (named), no template database. Nothing in a frame's content
        raises: a bad frame or hint becomes a row with a ``reason``.
    """
    from vision.params import TrackerParams

    params = params if params is not None else TrackerParams()
    selector = make_selector(templates)
    inputs = load_inputs(flight_dir, tracker, attitude=attitude)
    timing: dict = {}
    results, seconds = run_inputs(inputs, params, selector, threads=threads, progress=progress,
                                  timing=timing)
    if write:
        path = Path(out) if out is not None else Path(flight_dir) / "results" / "track.csv"
        rows, stamps = [], []
        for i in range(inputs.n_frames):
            for name in inputs.targets:
                rows.append(results[name][i])
                stamps.append(int(inputs.t_ns[i]))
        write_track_csv(path, rows, stamps)
    metrics = summarize(inputs, results, seconds, params, timing.get("wall_s"))
    if write:
        metrics["track_csv"] = str(path)
    return results, metrics
