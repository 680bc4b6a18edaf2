"""Architecture 1 — the chief/deputy EKF: high-accuracy attitude from DGPS/CDGPS baselines + LOS.

The chief fuses its IMU (strapdown error-state EKF of :mod:`filters.errorstate`, 15 states:
δp, δv, δθ in NED, gyro and accelerometer biases), its GNSS fix (antenna position and
velocity with the lever arm), the magnetometer heading (until the first LOS is accepted) and,
per deputy, the camera LOS against the LOS predicted from the differential-GNSS relative
position, the estimated attitude and the calibrated camera mount (:func:`filters.models.los.
chief_los`). ``docs/chief.md`` describes the filter and gives the measured figures.

Configurations (:data:`CONFIGS`): ``gnss-ins-mag`` (no LOS: the magnetometer-limited heading),
``los-dgps`` (LOS with code-DGPS baselines, ``carr_soln`` 0), ``los-cdgps`` (LOS with
carrier-phase baselines, ``carr_soln`` 2, else 1).

How a LOS measurement is built (:func:`build_los`), because every term of it matters at the
0.01° level:

- **Time.** The frame's exposure time is its stamp plus the nominal ``time_offset_s`` of
  ``cam0/sensor.yaml``. The residual stamp error (offset + jitter, 1σ ``time_sigma_s``) moves
  the LOS by ``σ_t·|ω_c × u|`` when the chief rotates: added to ``R`` with the gyro rate of
  that instant.
- **Baseline at the exposure time.** Relative positions come at the GNSS epochs (1 Hz), frames
  between them: ``ρ`` is interpolated with a cubic Hermite spline through the two epochs and
  the relative velocity ``v_deputy − v_chief`` of the two antennas' GNSS fixes (the deputy's
  over the data link). On ft1 this is 0.04 mrad rms against 0.5 mrad for linear
  interpolation. The velocity noise enters ``R_ρ`` through the Hermite weights.
- **Local vertical.** The relative position is in the NED frame at the base antenna; it is
  rotated into ``n`` with the chief's fix latitude/longitude.
- **Visual centre.** ``ρ`` joins the antennas; the camera sees the deputy's body: its antenna
  lever arm is removed assuming the deputy level (its attitude is not broadcast), the
  residual ``|r|·σ_tilt`` goes into ``R_ρ``. The chief's ``lever_arm_b`` is camera −
  antenna.
- **Correlated errors.** Baseline errors are correlated in time (code DGPS over minutes);
  ``R_ρ`` is inflated by :func:`~coopnav.estimation.common.correlation_inflation` with the
  correlation time of the solution type. The camera mount is the calibrated ``T_BS``; its
  residual misalignment (``mount_sigma_deg``, constant, unobservable) is a bias the filter
  cannot average: its variance enters ``R`` multiplied by the number of LOS epochs in the
  filter's memory and by the number of deputies (:func:`mount_inflation`), so the reported
  attitude σ keeps it.
- **LOS noise.** ``--los truth``: the label centroid plus N(0, σ²) pixel noise (σ 0.5 px by
  default, seeded) — the LOS is unprojected through the camera model and its covariance is
  the pixel covariance through the same model (``PinholeCamera.los_covariance``).
  ``--los vision``: the tracker's ``results/track.csv`` (LOS and pixel covariance per frame).

Arrival times: a LOS can be formed only when the baseline epoch after the frame has arrived
over the data link, ~0.55 s after the exposure; the filter applies it at the exposure time by
re-propagating from a snapshot (:meth:`filters.errorstate.ErrorStateEKF.update`).

Large initial heading errors: while the heading σ exceeds ``align_above_deg`` (2°), a LOS first
aligns the heading — the exact rotation about the vertical that brings it onto the baseline,
applied to the nominal state — and the linear updates start from there (one linear update
from 20° leaves ~1° of linearisation error and a wrong gyro bias behind).

Robustness: every update is χ²-gated (``gate_prob``). If ``recover_after`` LOS updates in a
row are rejected with none accepted in between *and they agree among themselves through the
gyro* (one heading offset plus at most a bias drift, :func:`rigid_heading_fit`: a wrong track
wanders over the background, a wrong filter does not) *and the magnetometer does not
contradict the heading they imply* (a tracker on the wrong deputy is consistent too, 24° off),
the
filter is taken to have locked onto a wrong attitude (e.g. a wrong detection accepted while
the heading σ was still tens of degrees, or an over-confident initial heading) and the
attitude covariance is inflated by ``recover_sigma_deg`` and the gyro-bias covariance by the
gyro's turn-on σ — a wrong heading held against the GNSS for a while has been partly
"explained" by a wrong gyro bias (recorded in ``recoveries``).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.stats import chi2

from coopnav.estimation.common import (
    InitConfig,
    MagConfig,
    Stopwatch,
    correlation_inflation,
)

__all__ = [
    "CONFIGS",
    "METHODS",
    "EXTERNAL_METHODS",
    "LosConfig",
    "ChiefConfig",
    "ChiefRun",
    "LosBuild",
    "build_los",
    "mount_inflation",
    "MOUNT_MEMORY_EPOCHS",
    "read_track_csv",
    "vision_tracks",
    "los_observations",
    "run_chief",
    "estimate",
    "compare",
    "monte_carlo",
    "MonteCarlo",
    "add_arguments",
    "estimate_from_args",
    "compare_from_args",
]

#: configuration name → overrides of :class:`ChiefConfig` / :class:`LosConfig`
CONFIGS: dict[str, dict] = {
    "gnss-ins-mag": {"los_source": "none", "use_mag": True},
    "los-dgps": {"relpos": "dgps"},
    "los-cdgps": {"relpos": "cdgps"},
}
#: estimation methods of this case implemented here
METHODS: tuple[str, ...] = ("ekf",)
#: methods implemented elsewhere: name → module with ``estimate(flight, "chief", method, **opts)``
#: and ``compare(flight, "chief", methods=, configs=, **opts)`` (the factor graphs)
EXTERNAL_METHODS: dict[str, str] = {"isam2": "coopnav.estimation.graph", "batch": "coopnav.estimation.graph"}


def _external(method: str):
    import importlib

    modname = EXTERNAL_METHODS[method]
    try:
        return importlib.import_module(modname)
    except ModuleNotFoundError as exc:
        if exc.name != modname:
            raise
        raise ValueError(f"--method {method}: not implemented yet ({modname} does not exist)") from None

_CARR = {"dgps": (0,), "cdgps": (2, 1)}  # accepted carr_soln, best first


@dataclass(frozen=True)
class LosConfig:
    """How LOS measurements are made.

    Attributes
    ----------
    source : {"truth", "vision", "none"}
        ``truth``: label centroid + Gaussian pixel noise; ``vision``: ``results/track.csv``.
    relpos : {"cdgps", "dgps"}
        Relative-position solution used for the baseline.
    pixel_sigma_px : float
        σ of the pixel noise added to the labels (truth source), px.
    seed : int
        Seed of that noise and of the outlier injection.
    min_visible_fraction : float
        Truth source: frames whose target is less visible are skipped (a truncated target's
        centroid is biased).
    outlier_frac, outlier_deg : float
        Share of the LOS replaced by one ``outlier_deg`` off in a random direction (an injected
        wrong detection, for robustness tests), and that angle.
    time_sigma_s : float
        1σ of the frame stamp's error after the nominal offset (offset + jitter), s.
    mount_sigma_deg : float
        1σ per axis of the camera mount's residual misalignment after calibration, deg.
    mount_inflation : float or None
        Factor on the mount variance in ``R``; None → :func:`mount_inflation`.
    deputy_tilt_sigma_deg : float
        1σ of the deputy's tilt, for the residual of its antenna lever arm, deg.
    relpos_tau_s : mapping
        Correlation time of the baseline error per ``carr_soln``, s (0: white). The values are
        those measured on the simulator's baselines (lag-1 autocorrelation 0.99 for code DGPS,
        0.7 for fixed carrier).
    rho_interp_sigma_m : float
        1σ of the Hermite interpolation's own error, m.
    deputy_vel_sigma : float
        1σ of the deputy's broadcast velocity when its fix σ is unknown, m/s.
    max_epoch_gap_s : float
        Longest baseline gap interpolated across, s.
    vision_sigma_floor_px : float
        Vision source: σ added (in quadrature, per axis) to the tracker's pixel covariance, px
        (0: the tracker's covariance as it is).
    """

    source: str = "truth"
    relpos: str = "cdgps"
    pixel_sigma_px: float = 0.5
    seed: int = 0
    min_visible_fraction: float = 0.95
    outlier_frac: float = 0.0
    outlier_deg: float = 2.0
    time_sigma_s: float = 1.2e-3
    mount_sigma_deg: float = 0.02
    mount_inflation: float | None = None
    deputy_tilt_sigma_deg: float = 5.0
    relpos_tau_s: dict = field(default_factory=lambda: {0: 150.0, 1: 10.0, 2: 3.0})
    rho_interp_sigma_m: float = 0.003
    deputy_vel_sigma: float = 0.1
    max_epoch_gap_s: float = 1.5
    vision_sigma_floor_px: float = 0.0

    def __post_init__(self) -> None:
        if self.source not in ("truth", "vision", "none"):
            raise ValueError(f"los: expected 'truth', 'vision' or 'none', got {self.source!r}")
        if self.relpos not in _CARR:
            raise ValueError(f"relpos: expected 'cdgps' or 'dgps', got {self.relpos!r}")
        for name in ("pixel_sigma_px", "time_sigma_s", "mount_sigma_deg", "deputy_tilt_sigma_deg",
                     "rho_interp_sigma_m", "outlier_deg", "vision_sigma_floor_px"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name}: must be a finite number >= 0, got {v!r}")
        if not self.pixel_sigma_px > 0.0:
            raise ValueError("pixel_sigma_px: must be > 0 (the LOS needs a covariance)")
        if not 0.0 <= self.outlier_frac <= 1.0:
            raise ValueError(f"outlier_frac: must be in [0, 1], got {self.outlier_frac!r}")
        if not 0.0 <= self.min_visible_fraction <= 1.0:
            raise ValueError(f"min_visible_fraction: must be in [0, 1], got {self.min_visible_fraction!r}")
        if self.mount_inflation is not None and not self.mount_inflation >= 1.0:
            raise ValueError(f"mount_inflation: must be >= 1 or None, got {self.mount_inflation!r}")
        if not (self.deputy_vel_sigma > 0.0 and self.max_epoch_gap_s > 0.0):
            raise ValueError("deputy_vel_sigma, max_epoch_gap_s: must be > 0")


@dataclass(frozen=True)
class ChiefConfig:
    """One run of the chief filter.

    Attributes
    ----------
    name : str
        Configuration name (reporting).
    los : LosConfig
    use_mag : bool
        Magnetometer heading until the first accepted LOS (throughout with no LOS).
    mag : MagConfig
    init : InitConfig
    gate_prob : float
        χ² gate probability of every update.
    engine : {"filterpy", "joseph"}
        Update engine of the error-state EKF.
    cov_dt : float
        Covariance step, s.
    max_lag : float
        How late a measurement may arrive and still be applied at its time, s.
    output_rate_hz : float
        Rate of the results CSV and of the error statistics.
    converge_s : float
        Errors are counted from this long after the start, s.
    recover_after : int
        Consecutive LOS rejections (none accepted) that trigger the attitude-covariance
        inflation if they agree among themselves through the gyro (:func:`rigid_heading_fit`)
        and with the magnetometer; 0 disables it.
    recover_sigma_deg : float
        Each attitude axis's σ is raised to at least this then, deg.
    align_above_deg : float
        While the heading σ exceeds this, a LOS is first used to align the heading: the exact
        rotation about the vertical that makes it agree with the baseline, applied to the nominal
        state (the covariance kept); the following LOS updates then start from a small residual.
        A single linear update from a 10–30° heading error leaves ~5 % of it (the Jacobian is
        evaluated 20° off) and a wrong gyro bias behind. 0 disables.
    align_sigma_deg : float
        Heading σ after an alignment, deg (the alignment itself is good to ~0.2°: the tilt
        error and the gyro over the LOS latency).
    align_count : int
        An alignment needs this many LOS of one deputy within ``align_window_s`` whose heading
        offsets agree through the gyro (:func:`rigid_heading_fit`); the ones before are held
        back (``los_held_for_alignment``), so neither a single wrong detection nor a wrong track
        wandering over the background can set the heading. With the magnetometer on, the
        heading a LOS implies must also be within 3σ of the magnetometer's (one sample's σ,
        ~5°), else that LOS is not used while the heading is uncertain: a tracker that follows
        the wrong deputy gives consistent LOS 24° off, which only an independent sensor can
        expose (``alignments_vetoed_by_mag``).
    align_window_s : float
        Time span of those LOS, s.
    consistency_floor_deg, consistency_tol : float
        :func:`rigid_heading_fit`'s floor on one LOS's heading σ, deg, and its largest
        normalised residual. A wrong track wanders by a degree or more over a few frames; a
        right one stays within the pixel noise (0.03°) and the morphological fixes' few pixels.
    vehicle : str or None
        The chief's name; None → the flight's vehicle with role ``chief``.
    """

    name: str = "los-cdgps"
    los: LosConfig = field(default_factory=LosConfig)
    use_mag: bool = True
    mag: MagConfig = field(default_factory=MagConfig)
    init: InitConfig = field(default_factory=InitConfig)
    gate_prob: float = 0.999
    engine: str = "filterpy"
    cov_dt: float = 0.05
    max_lag: float = 2.5
    output_rate_hz: float = 10.0
    converge_s: float = 60.0
    recover_after: int = 10
    recover_sigma_deg: float = 2.0
    align_above_deg: float = 2.0
    align_sigma_deg: float = 1.0
    align_count: int = 3
    align_window_s: float = 10.0
    consistency_floor_deg: float = 0.1
    consistency_tol: float = 4.0
    vehicle: str | None = None

    def __post_init__(self) -> None:
        if self.engine not in ("filterpy", "joseph"):
            raise ValueError(f"engine: expected 'filterpy' or 'joseph', got {self.engine!r}")
        if not (math.isfinite(self.converge_s) and self.converge_s >= 0.0):
            raise ValueError(f"converge_s: must be >= 0 s, got {self.converge_s!r}")
        if int(self.recover_after) != self.recover_after or self.recover_after < 0:
            raise ValueError(f"recover_after: must be an integer >= 0, got {self.recover_after!r}")
        if not (math.isfinite(self.align_above_deg) and self.align_above_deg >= 0.0):
            raise ValueError(f"align_above_deg: must be >= 0 deg, got {self.align_above_deg!r}")
        if isinstance(self.align_count, bool) or int(self.align_count) != self.align_count or self.align_count < 3:
            raise ValueError(f"align_count: must be an integer >= 3, got {self.align_count!r}")
        for name in ("align_window_s", "consistency_floor_deg", "consistency_tol"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name}: must be a finite number > 0, got {v!r}")
        if not (math.isfinite(self.align_sigma_deg) and self.align_sigma_deg > 0.0):
            raise ValueError(f"align_sigma_deg: must be > 0 deg, got {self.align_sigma_deg!r}")
        if not (math.isfinite(self.recover_sigma_deg) and self.recover_sigma_deg > 0.0):
            raise ValueError(f"recover_sigma_deg: must be > 0, got {self.recover_sigma_deg!r}")

    @classmethod
    def from_name(cls, name: str, **overrides) -> ChiefConfig:
        """A named configuration of :data:`CONFIGS` with overrides.

        Overrides are :class:`ChiefConfig` fields, or :class:`LosConfig` fields prefixed
        ``los_`` (``los_source``, ``los_seed`` …) plus ``relpos``.
        """
        if name not in CONFIGS:
            raise ValueError(f"config: expected one of {list(CONFIGS)}, got {name!r}")
        kw = {**CONFIGS[name], **overrides}
        los_kw = {}
        for k in list(kw):
            if k == "relpos":
                los_kw["relpos"] = kw.pop(k)
            elif k.startswith("los_"):
                los_kw[k[4:]] = kw.pop(k)
        los = replace(kw.pop("los", LosConfig()), **los_kw)
        return cls(name=name, los=los, **kw)


# ----------------------------------------------------------------------------- LOS inputs


_TRACK_FLOATS = ("u", "v", "los_x", "los_y", "los_z", "cov_uu", "cov_uv", "cov_vv", "score")


def read_track_csv(path) -> dict[str, np.ndarray]:
    """Read the vision front-end's ``results/track.csv``.

    Columns (by name; a ``#`` and ``[unit]`` suffixes in the header are ignored, ``timestamp``
    is read as ``t_ns``): ``t_ns, target, status, method, u, v, los_x, los_y, los_z, cov_uu,
    cov_uv, cov_vv, score, reason``; empty numeric fields read as NaN. Other columns (the
    tracker writes more) are kept as text.

    Returns
    -------
    dict of arrays (``t_ns`` int64, strings as object arrays, floats).

    Raises
    ------
    ValueError
        Missing file or column, or a field that does not parse (file, line, field).
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such file")
    need = ("t_ns", "target", "status", "u", "v", "los_x", "los_y", "los_z", "cov_uu", "cov_uv", "cov_vv")
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        raise ValueError(f"{path}:1: empty file (no header)")
    names = []
    for h in rows[0]:
        h = h.strip().lstrip("#").strip()
        h = h.split("[")[0].strip()
        names.append("t_ns" if h in ("timestamp", "t_ns") else h)
    missing = [n for n in need if n not in names]
    if missing:
        raise ValueError(f"{path}:1: missing column(s) {missing}")
    col = {n: i for i, n in enumerate(names)}
    out: dict[str, list] = {n: [] for n in names}
    for line, r in enumerate(rows[1:], start=2):
        if not r or all(not x.strip() for x in r):
            continue
        if len(r) != len(names):
            raise ValueError(f"{path}:{line}: expected {len(names)} fields, got {len(r)}")
        for n, i in col.items():
            x = r[i].strip()
            if n == "t_ns":
                try:
                    out[n].append(int(x))
                except ValueError:
                    raise ValueError(f"{path}:{line}: field 't_ns': not an integer ({x!r})") from None
            elif n in _TRACK_FLOATS:
                try:
                    out[n].append(float(x) if x else math.nan)
                except ValueError:
                    raise ValueError(f"{path}:{line}: field {n!r}: not a number ({x!r})") from None
            else:  # target, status, method, reason and any other column: kept as text
                out[n].append(x)
    res = {}
    for n, v in out.items():
        if n == "t_ns":
            res[n] = np.array(v, dtype=np.int64)
        elif n in _TRACK_FLOATS:
            res[n] = np.array(v, dtype=float)
        else:
            res[n] = np.array(v, dtype=object)
    return res


def vision_tracks(flight_dir: Path) -> dict[str, np.ndarray]:
    """The tracker's ``results/track.csv`` of a flight (running the tracker if it is missing).

    Shared by the chief, son and graph cases, so that all of them read the same LOS stream.
    """
    path = flight_dir / "results" / "track.csv"
    if not path.is_file():
        try:
            from coopnav.pipeline.track import run_tracker
        except ImportError as exc:
            raise ValueError(
                f"--los vision: {path} is missing and the tracker is not available ({exc}); "
                "run `coopnav track FLIGHT` first, or use --los truth") from None
        run_tracker(flight_dir)
        if not path.is_file():
            raise ValueError(f"--los vision: the tracker did not write {path}")
    return read_track_csv(path)


#: LOS epochs over which the filter effectively averages the (constant) mount bias when it
#: treats it as white noise; calibrated by Monte Carlo on ft1 (seeds 100-119, 240 s): with it
#: the heading σ matches the heading error, mount bias included (docs/chief.md).
MOUNT_MEMORY_EPOCHS = 2.0


def mount_inflation(n_deputies: int, memory_epochs: float = MOUNT_MEMORY_EPOCHS) -> float:
    """Factor on the mount variance in each LOS's ``R``.

    A constant misalignment ``b`` passes fully into the attitude the LOS observe; a filter that
    sees it as white noise of variance ``k b²`` averages it over its memory of ``N`` LOS epochs
    and reports ``≈ k b²/N``: ``k = N`` keeps ``b²`` in the reported covariance. The memory is
    set by the gyro noise and the LOS rate — measured, not derived (:data:`MOUNT_MEMORY_EPOCHS`).
    The bias is common to every deputy's LOS of a frame, so ``n`` deputies multiply ``k`` by ``n``.

    Parameters
    ----------
    n_deputies : int
        Deputies the camera tracks (≥ 1).
    memory_epochs : float
        ``N``, LOS epochs.

    Returns
    -------
    float
        ≥ 1.
    """
    if int(n_deputies) != n_deputies or n_deputies < 1:
        raise ValueError(f"n_deputies: must be an integer >= 1, got {n_deputies!r}")
    if not (math.isfinite(memory_epochs) and memory_epochs > 0.0):
        raise ValueError(f"memory_epochs: must be > 0, got {memory_epochs!r}")
    return max(1.0, memory_epochs * int(n_deputies))


@dataclass(frozen=True)
class LosBuild:
    """LOS measurements and what happened to every frame.

    Attributes
    ----------
    measurements : list of filters.measurements.LosMeasurement
    arrival : ndarray (K,)
        Time each measurement can reach the filter, s.
    frames : dict
        Counts per deputy: ``observed`` (frames with a LOS), ``no_baseline`` (no relative
        position bracketing the frame), ``outliers`` (injected), ``candidates`` (refused
        detections offered to this deputy, below).
    group : ndarray (K,) int
        −1 for the tracker's measurements. A detection the tracker refused because it fitted
        another deputy's hint better (``assoc_other_target``: its hints come from the
        autopilot's attitude, degrees off) is offered to *every* deputy, as one measurement
        per deputy sharing a group number; the filter, whose attitude is known to hundredths
        of a degree, attributes it to the one deputy it fits, if any (:func:`run_chief`).
    separation : ndarray (K,)
        For a group's measurements: the smallest angle between the deputies' directions, rad
        (the attribution is made only while the filter's gate is well inside half of it).
    """

    measurements: list
    arrival: np.ndarray
    frames: dict
    group: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    separation: np.ndarray = field(default_factory=lambda: np.zeros(0))


def _relative_epochs(flight, chief: str, deputy: str, relpos: str):
    """Baseline epochs: t_ns, rho (base NED), cov, carr_soln — best solution per epoch."""
    names = [(r.base, r.rover) for r in flight.meta.relative]
    if (chief, deputy) in names:
        rel, sign = flight.relative(chief, deputy), 1.0
    elif (deputy, chief) in names:
        rel, sign = flight.relative(deputy, chief), -1.0
    else:
        raise ValueError(f"relative: no relative/{chief}__{deputy}.csv in flight.yaml for the LOS baseline")
    ok = rel["rel_pos_valid"] == 1
    best: dict[int, int] = {}
    rank = {c: i for i, c in enumerate(_CARR[relpos])}
    for i in np.flatnonzero(ok & np.isin(rel["carr_soln"], _CARR[relpos])):
        t = int(rel["t_ns"][i])
        j = best.get(t)
        if j is None or rank[int(rel["carr_soln"][i])] < rank[int(rel["carr_soln"][j])]:
            best[t] = i
    idx = np.array(sorted(best.values(), key=lambda i: rel["t_ns"][i]), dtype=int)
    t_ns = np.array(rel["t_ns"][idx], dtype=np.int64)
    rho = sign * np.column_stack([rel["rel_pos_n"][idx], rel["rel_pos_e"][idx], rel["rel_pos_d"][idx]])
    c = [rel[k][idx] for k in ("cov_nn", "cov_ne", "cov_nd", "cov_ee", "cov_ed", "cov_dd")]
    cov = np.empty((idx.size, 3, 3))
    cov[:, 0, 0], cov[:, 0, 1], cov[:, 0, 2] = c[0], c[1], c[2]
    cov[:, 1, 0], cov[:, 1, 1], cov[:, 1, 2] = c[1], c[3], c[4]
    cov[:, 2, 0], cov[:, 2, 1], cov[:, 2, 2] = c[2], c[4], c[5]
    return t_ns, rho, cov, np.array(rel["carr_soln"][idx], dtype=int)


def _deputy_velocity(flight, chief: str, deputy: str, t_ns: np.ndarray, default_sigma: float):
    """Deputy antenna velocity at the epochs, its σ and its arrival time at the chief.

    From the data link (``links/<deputy>__<chief>.csv``, payload valid at the epoch) when it
    carries velocity, else from the deputy's own fix; arrival = link receive time, else the
    epoch itself.
    """
    M = t_ns.size
    v = np.full((M, 3), np.nan)
    arrival = t_ns * 1e-9
    sigma = np.full(M, default_sigma)
    if "gnss0" in flight.vehicle(deputy).sensors and (flight.root / deputy / "gnss0" / "fix.csv").is_file():
        fx = flight.table(deputy, "gnss0/fix")
        i = np.clip(np.searchsorted(fx["t_ns"], t_ns), 0, fx["t_ns"].size - 1)
        hit = fx["t_ns"][i] == t_ns
        v[hit] = np.column_stack([fx["v_n"][i], fx["v_e"][i], fx["v_d"][i]])[hit]
        sigma[hit] = fx["sigma_vel"][i][hit]
    if any(k.src == deputy and k.dst == chief for k in flight.meta.links):
        ln = flight.link(deputy, chief)
        order = np.argsort(ln["valid_t_ns"], kind="stable")
        vt = ln["valid_t_ns"][order]
        i = np.clip(np.searchsorted(vt, t_ns), 0, max(vt.size - 1, 0))
        if vt.size:
            hit = vt[i] == t_ns
            arrival = np.where(hit, ln["t_ns"][order][i] * 1e-9, arrival)
            lv = np.column_stack([ln["v_n"], ln["v_e"], ln["v_d"]])[order][i]
            use = hit & np.all(np.isfinite(lv), axis=1)
            v[use] = lv[use]
    return v, sigma, arrival


def los_observations(flight, chief: str, deputy: str, cfg: LosConfig, camera, rng, tracks):
    """(t_ns, uv (K, 2), los_c (K, 3), cov3 (K, 3, 3)) of the frames where the deputy is seen.

    Shared with :mod:`coopnav.estimation.son` (keep the signature): ``cfg`` needs ``source``,
    ``pixel_sigma_px``, ``min_visible_fraction`` (and optionally ``vision_sigma_floor_px``).
    """
    if cfg.source == "truth":
        lab = flight.labels(chief)
        m = (lab["target"] == deputy) & (lab["in_fov"] == 1) & np.isfinite(lab["u"]) \
            & (lab["visible_fraction"] >= cfg.min_visible_fraction)
        t_ns = np.array(lab["t_ns"][m], dtype=np.int64)
        uv = np.column_stack([lab["u"][m], lab["v"][m]])
        uv = uv + cfg.pixel_sigma_px * rng.standard_normal(uv.shape)
        cov_uv = np.broadcast_to(np.eye(2) * cfg.pixel_sigma_px**2, (t_ns.size, 2, 2))
        los = camera.unproject(uv) if t_ns.size else np.zeros((0, 3))
    else:  # vision
        tr = tracks
        status = np.array([str(s).strip().lower() for s in tr["status"]], dtype=object)
        los = np.column_stack([tr["los_x"], tr["los_y"], tr["los_z"]])
        cov_uv = np.stack([np.column_stack([tr["cov_uu"], tr["cov_uv"]]),
                           np.column_stack([tr["cov_uv"], tr["cov_vv"]])], axis=1)
        m = (tr["target"] == deputy) & np.isin(status, ("detected", "tracked")) \
            & np.all(np.isfinite(los), axis=1) & np.all(np.isfinite(cov_uv.reshape(-1, 4)), axis=1) \
            & np.isfinite(tr["u"]) & np.isfinite(tr["v"])
        t_ns = np.array(tr["t_ns"][m], dtype=np.int64)
        uv = np.column_stack([tr["u"][m], tr["v"][m]])
        los = los[m] / np.linalg.norm(los[m], axis=1, keepdims=True)
        cov_uv = cov_uv[m]
        floor = float(getattr(cfg, "vision_sigma_floor_px", 0.0))  # (the son's config may lack it)
        if floor > 0.0:  # the tracker's covariance, bounded below
            cov_uv = cov_uv + np.eye(2) * floor**2
        det = cov_uv[:, 0, 0] * cov_uv[:, 1, 1] - cov_uv[:, 0, 1] ** 2
        good = (cov_uv[:, 0, 0] > 0) & (det > 0)
        t_ns, uv, los, cov_uv = t_ns[good], uv[good], los[good], cov_uv[good]
    cov3 = camera.los_covariance(uv, cov_uv) if t_ns.size else np.zeros((0, 3, 3))
    return t_ns, uv, los, np.asarray(cov3)


def build_los(flight, chief: str, imu, fixes, cfg: LosConfig, *, tracks=None) -> LosBuild:
    """Every LOS measurement of the flight (all deputies), with its arrival time.

    Parameters
    ----------
    flight : coopnav.io.Flight
    chief : str
    imu : coopnav.estimation.common.ImuData
        The chief's gyro gives the rotation rate for the timing term.
    fixes : coopnav.estimation.common.GnssFixes
        The chief's fixes: velocity for the baseline rate, position for the local vertical.
    cfg : LosConfig
    tracks : dict, optional
        Parsed ``track.csv`` (vision source; read when not given).

    Returns
    -------
    LosBuild
    """
    from coopnav.geodesy import C_en_at
    from filters import so3
    from filters.measurements import LosMeasurement, tangent_basis

    if cfg.source == "none":
        return LosBuild([], np.zeros(0), {})
    v_chief = flight.vehicle(chief)
    if "cam0" not in v_chief.sensors:
        raise ValueError(f"vehicle {chief!r}: no cam0, no LOS")
    deputies = list(v_chief.targets)
    if not deputies:
        raise ValueError(f"vehicle {chief!r}: no targets in flight.yaml, no LOS")
    if cfg.source == "vision" and tracks is None:
        tracks = vision_tracks(flight.root)
    camera = flight.camera(chief)
    cam_yaml = flight.sensor_yaml(chief, "cam0")
    T = np.asarray(cam_yaml["T_BS"], dtype=float)
    C_bc, r_cam_b = T[:3, :3], T[:3, 3]
    lever_b = r_cam_b - fixes.lever_arm_b
    t_off = float(cam_yaml.get("time_offset_s", 0.0))
    rate = float(cam_yaml["rate_hz"])
    C_ne = flight.meta.origin.C_en.T
    rng = np.random.default_rng(cfg.seed)
    k_m = cfg.mount_inflation if cfg.mount_inflation is not None else mount_inflation(len(deputies))
    R_mount = math.radians(cfg.mount_sigma_deg) ** 2 * k_m * np.eye(2)
    tilt = math.radians(cfg.deputy_tilt_sigma_deg)
    meas, arrival, frames, group = [], [], {}, []
    cand = _refused_candidates(tracks) if cfg.source == "vision" and len(deputies) > 1 else None
    for dep in deputies:
        t_e, rho_b, cov_b, carr = _relative_epochs(flight, chief, dep, cfg.relpos)
        # local vertical: base-antenna NED → n, with the chief's fix position at the epoch
        j = np.clip(np.searchsorted(fixes.t_ns, t_e), 0, fixes.t_ns.size - 1)
        C_nnb = C_ne @ C_en_at(np.radians(fixes.lat_deg[j]), np.radians(fixes.lon_deg[j]))
        rho = np.einsum("nij,nj->ni", C_nnb, rho_b)
        cov = np.einsum("nij,njk,nlk->nil", C_nnb, cov_b, C_nnb)
        dt_frames = 1.0 / rate
        k_rho = np.array([correlation_inflation(dt_frames, cfg.relpos_tau_s.get(int(c), 0.0)) for c in carr])
        cov = cov * k_rho[:, None, None]
        v_c, found_c = fixes.velocity_at_epochs(t_e)
        ic = np.clip(np.searchsorted(fixes.t_ns, t_e), 0, fixes.t_ns.size - 1)
        sig_vc = np.where(found_c, fixes.sigma_v[ic], np.nan)
        v_d, sig_vd, arr_e = _deputy_velocity(flight, chief, dep, t_e, cfg.deputy_vel_sigma)
        rho_dot = v_d - v_c
        var_rd = sig_vc**2 + sig_vd**2
        # the deputy's visual centre: its antenna lever arm, deputy assumed level
        r_d = np.asarray(flight.sensor_yaml(dep, "gnss0")["antenna_lever_arm_b"], dtype=float) \
            if "gnss0" in flight.vehicle(dep).sensors else np.zeros(3)
        off_n = np.array([0.0, 0.0, r_d[2]])
        rxy = float(np.hypot(r_d[0], r_d[1]))
        var_off = np.diag([rxy**2 / 2 + (r_d[2] * tilt) ** 2] * 2 + [(rxy * tilt) ** 2])
        t_ns, _uv, los, cov3 = los_observations(flight, chief, dep, cfg, camera, rng, tracks)
        n_real = t_ns.size
        gid = np.full(n_real, -1)
        if cand is not None and cand["t_ns"].size:  # the refused detections, offered to this deputy too
            c_ns, _c_uv, c_los, c_cov3 = los_observations(flight, chief, dep, cfg, camera, rng,
                                                           {**cand, "target": np.full(cand["t_ns"].size, dep, object)})
            t_ns, los = np.concatenate([t_ns, c_ns]), np.concatenate([los, c_los])
            cov3 = np.concatenate([cov3, c_cov3])
            assert c_ns.size == cand["t_ns"].size  # (_refused_candidates keeps only valid rows)
            gid = np.concatenate([gid, cand["group"]])
        t_f = t_ns * 1e-9 + t_off
        te = t_e * 1e-9
        k = np.searchsorted(te, t_f, side="right") - 1
        n_obs, n_nobase, n_out, n_cand = 0, 0, 0, 0
        for f in range(t_f.size):
            kk = k[f]
            if kk < 0 or kk + 1 >= te.size:
                n_nobase += 1
                continue
            h = te[kk + 1] - te[kk]
            if h > cfg.max_epoch_gap_s or not np.all(np.isfinite(rho_dot[kk:kk + 2])):
                n_nobase += 1
                continue
            s = (t_f[f] - te[kk]) / h
            h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
            h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
            rho_f = h00 * rho[kk] + h10 * h * rho_dot[kk] + h01 * rho[kk + 1] + h11 * h * rho_dot[kk + 1]
            # baseline errors of neighbouring epochs are positively correlated: the weighted
            # sum of covariances bounds the interpolated one
            R_rho = h00 * cov[kk] + h01 * cov[kk + 1]
            R_rho = R_rho + np.eye(3) * ((h10 * h) ** 2 * var_rd[kk] + (h11 * h) ** 2 * var_rd[kk + 1]
                                         + cfg.rho_interp_sigma_m**2) + var_off
            rho_f = rho_f - off_n
            u = los[f]
            B = tangent_basis(u)
            R2 = B.T @ cov3[f] @ B
            if cfg.time_sigma_s > 0.0:
                w_c = C_bc.T @ imu.gyro_at(t_f[f])
                g = B.T @ np.cross(u, w_c)
                R2 = R2 + cfg.time_sigma_s**2 * np.outer(g, g)
            R2 = R2 + R_mount
            if f < n_real and cfg.outlier_frac > 0.0 and rng.random() < cfg.outlier_frac:
                phi = rng.uniform(0.0, 2.0 * math.pi)
                axis = B @ np.array([math.cos(phi), math.sin(phi)])
                u = so3.exp(math.radians(cfg.outlier_deg) * axis) @ u
                u = u / np.linalg.norm(u)
                B2 = tangent_basis(u)
                R2 = B2.T @ (B @ R2 @ B.T) @ B2  # the same (nominal) covariance, new basis
                n_out += 1
            meas.append(LosMeasurement(t=float(t_f[f]), los_c=u, R_los=R2, rho_n=rho_f, R_rho=R_rho,
                                       C_bc=C_bc, source=dep, lever_arm_b=lever_b))
            arrival.append(max(float(t_ns[f] * 1e-9), float(arr_e[kk + 1])))
            group.append(int(gid[f]))
            n_obs += f < n_real
            n_cand += f >= n_real
        frames[dep] = {"observed": n_obs, "no_baseline": n_nobase, "outliers": n_out, "candidates": n_cand}
    group = np.array(group, dtype=int)
    separation = np.full(group.size, np.nan)
    for g in np.unique(group[group >= 0]):
        idx = np.flatnonzero(group == g)
        d = [meas[i].rho_n / np.linalg.norm(meas[i].rho_n) for i in idx]
        sep = min((math.acos(float(np.clip(a @ b, -1.0, 1.0))) for i, a in enumerate(d) for b in d[i + 1:]),
                  default=0.0)  # one deputy with a baseline only: no attribution
        separation[idx] = sep
    return LosBuild(meas, np.array(arrival, dtype=float), frames, group, separation)


def _refused_candidates(tracks) -> dict:
    """The rows of ``track.csv`` the tracker refused as another target's (``assoc_other_target``
    with a position), as ``detected`` rows, plus ``group`` (their row number)."""
    reason = np.array([str(x).strip() for x in tracks.get("reason", np.zeros(0, object))], dtype=object)
    if reason.size == 0:
        return {"t_ns": np.zeros(0, np.int64), "group": np.zeros(0, int)}
    num = np.column_stack([tracks[k] for k in ("u", "v", "los_x", "los_y", "los_z", "cov_uu", "cov_uv", "cov_vv")])
    ok = np.all(np.isfinite(num), axis=1) & (tracks["cov_uu"] > 0) \
        & (tracks["cov_uu"] * tracks["cov_vv"] - tracks["cov_uv"] ** 2 > 0)
    keep = np.flatnonzero((reason == "assoc_other_target") & ok)  # what los_observations keeps
    out = {k: np.asarray(v)[keep] for k, v in tracks.items() if np.ndim(v) == 1 and len(v) == len(reason)}
    out["status"] = np.full(keep.size, "detected", dtype=object)
    out["group"] = keep
    return out


# -------------------------------------------------------------------------------- the run


@dataclass(frozen=True, eq=False)
class ChiefRun:
    """Result of :func:`run_chief`.

    Attributes
    ----------
    t_ns : ndarray (M,) int64
        Output stamps.
    estimates : filters.errorstate.Estimates
    layout : filters.errorstate.StateLayout
    metrics : dict
        :func:`coopnav.estimation.common.error_metrics` (with ``series``).
    summary : dict
        The figures of merit (JSON-ready, no arrays).
    counts : dict
        Used/rejected per measurement kind and ``kind:tag``.
    nis_log : list of filters.errorstate.NisRecord
    """

    t_ns: np.ndarray
    estimates: object
    layout: object
    metrics: dict
    summary: dict
    counts: dict
    nis_log: list


def chief_name(flight, name: str | None) -> str:
    """``name`` if the flight has it, else its one vehicle with role ``chief`` (ValueError otherwise)."""
    if name is not None:
        flight.vehicle(name)
        return name
    chiefs = [v.name for v in flight.meta.vehicles if v.role == "chief"]
    if len(chiefs) != 1:
        raise ValueError(f"flight.yaml: expected exactly one vehicle with role 'chief', found {chiefs}; "
                         "name it with vehicle=")
    return chiefs[0]


class GyroAttitude:
    """The body attitude from the raw gyro alone, for comparing LOS taken seconds apart.

    ``G(t) = C_{b(t_0) b(t)}`` is the product of the sample-to-sample rotations (trapezoid
    rates), computed once for the whole flight by a parallel prefix product of quaternions
    (``⌈log₂ N⌉`` vectorised passes instead of an N-step Python loop), with its running
    integral ``S(t) = ∫ G dτ`` so that a bias estimate can be removed afterwards
    (:meth:`between`). What is left of the bias, and the earth rate, make a heading drift that
    is linear in time over the ≤ 10–20 s windows this is used for, which
    :func:`rigid_heading_fit` absorbs.

    Parameters
    ----------
    imu : coopnav.estimation.common.ImuData
        ``t`` (N,) s, ``w_b`` (N, 3) rad/s.
    """

    def __init__(self, imu) -> None:
        from filters import so3

        self._so3 = so3
        self.t = np.asarray(imu.t, dtype=float)
        self.w_b = np.asarray(imu.w_b, dtype=float)
        phi = 0.5 * (self.w_b[1:] + self.w_b[:-1]) * np.diff(self.t)[:, None]
        ang = np.linalg.norm(phi, axis=1)
        # sin(a/2)/a without the 0/0: its series below 1e-8 rad
        k = np.where(ang > 1e-8, np.sin(0.5 * ang) / np.maximum(ang, 1e-300), 0.5)
        q = np.empty((self.t.size, 4))
        q[0] = (1.0, 0.0, 0.0, 0.0)
        q[1:, 0] = np.cos(0.5 * ang)
        q[1:, 1:] = phi * k[:, None]
        d = 1
        while d < q.shape[0]:  # Hillis–Steele inclusive scan: Q_i = Q_{i-d} ⊗ Q_i (earlier on the left)
            q[d:] = so3.quat_multiply(q[:-d], q[d:])
            d *= 2
        self.G = so3.quat_to_dcm(q)
        self.S = np.zeros_like(self.G)
        self.S[1:] = np.cumsum(0.5 * (self.G[1:] + self.G[:-1]) * np.diff(self.t)[:, None, None], axis=0)

    def _index(self, t: float) -> int:
        return int(np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, self.t.size - 1))

    def at(self, t: float) -> np.ndarray:
        """``G(t)`` (3, 3), the last sample's rotation advanced by its rate to ``t``."""
        i = self._index(t)
        return self.G[i] @ self._so3.exp(self.w_b[i] * (t - self.t[i]))

    def integral(self, t: float) -> np.ndarray:
        """``S(t) = ∫₀ᵗ G dτ`` (3, 3), s."""
        i = self._index(t)
        return self.S[i] + self.G[i] * (t - self.t[i])

    def between(self, t0: float, t1: float, b_g=None) -> np.ndarray:
        """``ΔC`` with ``C_nb(t1) ≈ C_nb(t0) ΔC``, shape (3, 3).

        ``b_g`` (3,) rad/s, optional: a gyro bias removed to first order in ``b_g`` but for
        any rotation in between (360° turns included): the body-frame bias integrated in the
        frame of ``t1``, ``ΔC_raw exp(−G(t1)ᵀ (S(t1) − S(t0)) b_g)``."""
        G1 = self.at(t1)
        C = self.at(t0).T @ G1
        if b_g is not None:
            C = C @ self._so3.exp(-G1.T @ (self.integral(t1) - self.integral(t0)) @ np.asarray(b_g, dtype=float))
        return C


def rigid_heading_fit(t: np.ndarray, dpsi: np.ndarray, sigma: np.ndarray, *, max_rate: float,
                      tol: float) -> tuple[bool, float]:
    """Whether heading offsets are those of one heading error drifting with a gyro bias.

    A filter whose heading is wrong sees every correct LOS off by the same angle, which the
    gyro carries from frame to frame — at most a linear drift over a few seconds (a bias
    error). A wrong track (terrain, cloud edge, the other deputy's neighbourhood) gives
    offsets that wander as the scene moves against the deputy. Fit ``δψ = a + b (t − t̄)``
    (weighted least squares) and accept if ``|b| ≤ max_rate`` and every normalised residual
    is within ``tol`` (in units of each offset's σ, floored so that a sub-pixel σ does not make
    the test brittle).

    Parameters
    ----------
    t : (K,) s;  dpsi : (K,) rad;  sigma : (K,) rad, 1σ of each offset.
    max_rate : float
        Largest believable drift, rad/s (a few gyro turn-on σ).
    tol : float
        Largest normalised residual.

    Returns
    -------
    ok : bool
        False with fewer than 3 offsets (two always fit a line).
    dpsi_last : float
        The fitted offset at the last time, rad (the correction to apply then).
    """
    t = np.asarray(t, dtype=float)
    y = np.unwrap(np.asarray(dpsi, dtype=float))
    if t.size < 3:
        return False, float(y[-1]) if y.size else 0.0
    w = 1.0 / np.asarray(sigma, dtype=float)
    A = np.column_stack([np.ones_like(t), t - t.mean()])
    coef, *_ = np.linalg.lstsq(A * w[:, None], y * w, rcond=None)
    res = (y - A @ coef) * w
    last = float(coef[0] + coef[1] * (t[-1] - t.mean()))
    return bool(abs(coef[1]) <= max_rate and np.max(np.abs(res)) <= tol), math.remainder(last, 2.0 * math.pi)


def _los_heading_sigma(m, floor: float) -> float:
    """1σ of the heading offset one LOS gives, rad: camera LOS and baseline direction, floored."""
    var_los = float(np.max(np.linalg.eigvalsh(np.asarray(m.R_los, dtype=float)[:2, :2])))
    var_rho = float(np.trace(np.asarray(m.R_rho, dtype=float))) / float(m.rho_n @ m.rho_n)
    return max(floor, math.sqrt(max(var_los, 0.0) + var_rho))


def _los_angle(C_nb: np.ndarray, m) -> float:
    """Angle between the measured LOS (through ``C_nb``) and the baseline direction, rad."""
    u_n = C_nb @ (m.C_bc @ m.los_c)
    rho = m.rho_n - C_nb @ m.lever_arm_b
    return math.acos(float(np.clip(u_n @ rho / (np.linalg.norm(u_n) * np.linalg.norm(rho)), -1.0, 1.0)))


def _los_heading_offset(C_nb: np.ndarray, m) -> float:
    """Rotation about the vertical (rad) that brings the measured LOS onto the baseline.

    ``ψ(ρ') − ψ(C_nb C_bc u)`` with ``ρ' = ρ − C_nb r`` (camera → deputy) and ``ψ`` the azimuth;
    exact for a pure heading error, whatever its size, but for the camera lever arm ``r`` that
    turns with it (< 0.01° for 30° at 80 m).
    """
    u_n = C_nb @ (m.C_bc @ m.los_c)
    rho = m.rho_n - C_nb @ m.lever_arm_b
    d = math.atan2(rho[1], rho[0]) - math.atan2(u_n[1], u_n[0])
    return math.remainder(d, 2.0 * math.pi)


def _mag_agrees(mag_check, t: float, yaw: float, n_sigma: float = 3.0) -> bool:
    """Whether a heading is within ``n_sigma`` of the magnetometer's at ``t`` (True without one)."""
    if mag_check is None:
        return True
    t_m, yaw_m, sig_m = mag_check
    i = int(np.argmin(np.abs(t_m - t)))
    if abs(t_m[i] - t) > 2.0:
        return True
    return abs(math.remainder(yaw - yaw_m[i], 2.0 * math.pi)) <= n_sigma * sig_m[i]


def _merge_counts(total: dict, counts: dict) -> None:
    for k, v in counts.items():
        t = total.setdefault(k, {"used": 0, "rejected": 0})
        t["used"] += v["used"]
        t["rejected"] += v["rejected"]


@dataclass(frozen=True, eq=False)
class ChiefInputs:
    """Everything a chief estimator reads from a flight, and the measurement streams built from it.

    Shared by the EKF (:func:`run_chief`) and the factor graph
    (:func:`coopnav.estimation.graph.run_chief`), so that both see the same measurements.

    Attributes
    ----------
    flight : coopnav.io.Flight
    chief : str
    imu, fixes, ahrs, truth
        :mod:`coopnav.estimation.common` readers' outputs.
    env, ecef
        :func:`coopnav.estimation.common.environment`.
    meas : list
        GNSS, magnetometer (if used) and LOS measurements, unsorted.
    arrival : ndarray (len(meas),)
        When each becomes available, s (a LOS waits for the baseline after its frame).
    mags : list of filters.measurements.MagHeading
    los : LosBuild
    state0, P0, t0
        :func:`coopnav.estimation.common.initial_state`.
    t_out_ns : ndarray int64
        Output stamps.
    load_s : float
        Wall time of reading the flight, s.
    build : Stopwatch
        Time of building the streams (part of an estimator's ``runtime_s``).
    """

    flight: object
    chief: str
    imu: object
    fixes: object
    ahrs: object
    truth: object
    env: object
    ecef: object
    meas: list
    arrival: np.ndarray
    mags: list
    los: LosBuild
    state0: object
    P0: np.ndarray
    t0: float
    t_out_ns: np.ndarray
    load_s: float
    build: Stopwatch


def chief_inputs(flight_dir, config: ChiefConfig, layout, *, tracks=None) -> ChiefInputs:
    """Read a flight and build the chief's measurement streams and initial state (see :class:`ChiefInputs`).

    The reading is timed into ``load_s``, the stream building into ``build`` (which
    :func:`chief_summary` counts in ``runtime_s``).
    """
    from coopnav.estimation import common as cm
    from coopnav.io import Flight

    with Stopwatch() as sw_load:
        flight = flight_dir if isinstance(flight_dir, Flight) else Flight.open(flight_dir)
        chief = chief_name(flight, config.vehicle)
        imu = cm.load_imu(flight, chief)
        fixes = cm.load_gnss_fixes(flight, chief)
        ahrs = cm.ahrs_attitude(flight, chief)
        truth = cm.load_truth(flight, chief)
        env, ecef = cm.environment(flight)
        if config.los.source == "vision" and tracks is None:
            tracks = vision_tracks(flight.root)
    with Stopwatch() as sw_build:
        meas = cm.gnss_measurements(fixes)
        mags = []
        if config.use_mag and "mag0" in flight.vehicle(chief).sensors:
            mags = cm.mag_headings(flight, chief, config.mag, ahrs=ahrs)
        meas += mags
        los = build_los(flight, chief, imu, fixes, config.los, tracks=tracks)
        arrival = np.concatenate([np.array([m.t for m in meas], dtype=float), los.arrival])
        meas += los.measurements
        state0, P0, t0 = cm.initial_state(imu, fixes, ahrs, config.init, layout)
        t_out_ns = cm.output_times(imu, t0, config.output_rate_hz)
    return ChiefInputs(flight, chief, imu, fixes, ahrs, truth, env, ecef, meas, arrival, mags, los, state0, P0, t0,
                       t_out_ns, sw_load.wall, sw_build)


def chief_summary(inp: ChiefInputs, config: ChiefConfig, metrics: dict, counts: dict, est, layout, sw_run,
                  **extra) -> dict:
    """The summary keys every chief estimator reports, then ``extra`` (estimator-specific).

    ``runtime_s`` and ``cpu_s`` are ``sw_run``'s plus the stream building's (``inp.build``).
    """
    t_out = inp.t_out_ns * 1e-9
    duration = float(t_out[-1] - t_out[0]) if t_out.size else 0.0
    wall, cpu = sw_run.wall + inp.build.wall, sw_run.cpu + inp.build.cpu
    los_c = counts.get("los", {"used": 0, "rejected": 0})
    summary = {k: v for k, v in metrics.items() if k != "series"}
    summary.update({
        "los_used": los_c["used"],
        "los_rejected": los_c["rejected"],
        "converge_s": config.converge_s,
        "runtime_s": wall,
        "realtime_factor": duration / wall if wall > 0 else float("inf"),
        "cpu_s": cpu,
        "load_s": inp.load_s,
        "duration_s": duration,
        "config": config.name,
        "los": config.los.source,
        "relpos": config.los.relpos if config.los.source != "none" else None,
        "mag": config.use_mag,
        "mag_available": len(inp.mags),
        "los_frames": inp.los.frames,
        "counts": counts,
        "seed": config.los.seed,
    })
    summary.update(extra)
    M = t_out.size
    final_sig = np.degrees(np.sqrt(np.diag(est.P[-1][layout.att, layout.att]))) if M else np.full(3, np.nan)
    summary["final_sigma_att_deg"] = final_sig.tolist()
    return summary


def run_chief(flight_dir, config: ChiefConfig = ChiefConfig(), *, tracks=None) -> ChiefRun:
    """Run the chief filter over a flight.

    Parameters
    ----------
    flight_dir : path-like or coopnav.io.Flight
    config : ChiefConfig
    tracks : dict, optional
        Parsed ``track.csv`` for ``los.source == "vision"``.

    Returns
    -------
    ChiefRun
    """
    from coopnav.estimation import common as cm
    from filters import so3
    from filters.errorstate import ErrorStateEKF, Estimates, StateLayout
    from filters.measurements import LosMeasurement, MagHeading

    layout = StateLayout()
    inp = chief_inputs(flight_dir, config, layout, tracks=tracks)
    imu, env, ecef, meas, arrival = inp.imu, inp.env, inp.ecef, inp.meas, inp.arrival
    state0, P0, t0, t_out_ns = inp.state0, inp.P0, inp.t0, inp.t_out_ns
    with Stopwatch() as sw_run:
        mag_check = None  # (t, yaw, σ of one sample) for the integrity check of alignments
        if inp.mags:
            k = correlation_inflation(1.0 / config.mag.rate_hz, config.mag.disturbance_tau_s)
            var_d = math.radians(config.mag.disturbance_sigma_deg) ** 2
            sig = np.sqrt(np.maximum(np.array([m.sigma for m in inp.mags]) ** 2 - var_d * (k - 1.0), var_d))
            mag_check = (np.array([m.t for m in inp.mags]), np.array([m.yaw for m in inp.mags]), sig)

        def new_filter(state, P, t):
            f = ErrorStateEKF(state, P, t, env, imu.noise, layout=layout, ecef=ecef, gate_prob=config.gate_prob,
                              cov_dt=config.cov_dt, max_lag=config.max_lag, engine=config.engine)
            i0 = max(0, int(np.searchsorted(imu.t, t, side="right")) - 1)
            f.add_imu_block(imu.t[i0:], imu.w_b[i0:], imu.f_b[i0:])
            return f

        ekf = new_filter(state0, P0, t0)
        order = np.argsort(arrival, kind="stable")
        t_last = float(imu.t[-1])
        M, n = t_out_ns.size, layout.dim
        out = {k: np.empty((M, d)) for k, d in (("p_n", 3), ("v_n", 3), ("q_nb", 4), ("b_g", 3), ("b_a", 3),
                                                 ("clock", 2))}
        Ps = np.empty((M, n, n))
        counts: dict = {}
        nis_log: list = []
        too_late: dict = {}
        late_replayed = 0
        recoveries: list[float] = []
        alignments: list[tuple[float, float]] = []

        def flush():  # keep the books of a filter instance that is being replaced
            nonlocal late_replayed
            _merge_counts(counts, ekf.counts)
            nis_log.extend(ekf.nis_log)
            late_replayed += ekf.late_replayed
            for key, c in ekf.too_late.items():
                too_late[key] = too_late.get(key, 0) + c

        i_yaw = layout.att.start + 2  # δθ_D: the heading error
        gyro = GyroAttitude(imu)
        sig_floor = math.radians(config.consistency_floor_deg)
        max_rate = 3.0 * imu.gyro_bias_sigma

        def rigid(ms, C_now, t_now, b_g):
            """:func:`rigid_heading_fit` of LOS against the filter's attitude now carried by the gyro.

            The last accepted LOS, if recent, joins them: a filter that drifted away from the
            truth did so continuously from it, whereas a track that slid off the deputy jumps
            away from it (its offsets may drift linearly too, like a bias would)."""
            if last_accepted is not None and ms[0].t - last_accepted.t <= config.align_window_s:
                ms = [last_accepted, *ms]
            dpsi = [_los_heading_offset(C_now @ gyro.between(t_now, x.t, b_g), x) for x in ms]
            return rigid_heading_fit(np.array([x.t for x in ms]), np.array(dpsi),
                                     np.array([_los_heading_sigma(x, sig_floor) for x in ms]),
                                     max_rate=max_rate, tol=config.consistency_tol)

        candidates: dict[str, list] = {}  # per deputy: LOS waiting for an alignment
        # refused detections offered to every deputy (LosBuild.group): id → (group, separation)
        offered = {id(x): (int(g), float(sp)) for x, g, sp in zip(inp.los.measurements, inp.los.group,
                                                                  inp.los.separation) if g >= 0}
        attributed: set[int] = set()
        gate_k = math.sqrt(float(chi2.ppf(config.gate_prob, 2)))
        members: dict[int, list] = {}
        for x, gx in zip(inp.los.measurements, inp.los.group):
            if gx >= 0:
                members.setdefault(int(gx), []).append(x)
        group_left = {gx: len(v) for gx, v in members.items()}

        def _mag_pick(g, C_m):
            """The one member of group ``g`` whose implied heading the magnetometer agrees with
            (2σ) while it refutes every other's (3σ); None if there is no such member."""
            if mag_check is None:
                return None
            yaw = float(so3.dcm_to_euler(C_m)[2])
            near = [x for x in members[g] if _mag_agrees(mag_check, x.t, yaw + _los_heading_offset(C_m, x), 2.0)]
            far = [x for x in members[g] if not _mag_agrees(mag_check, x.t, yaw + _los_heading_offset(C_m, x), 3.0)]
            return near[0] if len(near) == 1 and len(far) == len(members[g]) - 1 else None
        last_accepted = None  # the last LOS the filter accepted
        mag_vetoed = held = 0
        rejected: list = []  # the LOS of the current rejection streak
        los_on = False
        mag_used = mag_skipped = 0
        streak = 0
        j = 0
        t_out = t_out_ns * 1e-9
        for k_out, to in enumerate(t_out):
            while j < order.size and arrival[order[j]] <= to:
                m = meas[order[j]]
                j += 1
                if m.t > t_last + 1e-9:
                    too_late["beyond_imu"] = too_late.get("beyond_imu", 0) + 1
                    continue
                if isinstance(m, MagHeading):
                    if los_on:
                        mag_skipped += 1
                        continue
                    mag_used += 1
                if isinstance(m, LosMeasurement) and id(m) in offered:
                    g, sep = offered[id(m)]
                    if g in attributed:
                        continue
                    st, P = ekf.estimate_at(ekf.t)
                    C_m = st.C_nb @ gyro.between(ekf.t, m.t, st.b_g)
                    sig_att = math.sqrt(float(np.max(np.linalg.eigvalsh(P[layout.att, layout.att]))))
                    radius = gate_k * math.hypot(sig_att, _los_heading_sigma(m, 0.0))
                    # attributed only if it fits this deputy and the gate cannot reach another;
                    # from here it is an ordinary LOS of this deputy (alignment or update)
                    group_left[g] -= 1
                    if radius < 0.5 * sep:
                        if _los_angle(C_m, m) > radius:
                            continue
                    else:
                        # the heading is too uncertain for the gate (the alignment phase): when
                        # the group is complete, the magnetometer may pick the one deputy whose
                        # implied heading it agrees with (2σ) while it refutes the others' (3σ);
                        # the alignment still needs align_count such LOS agreeing through the gyro
                        pick = _mag_pick(g, C_m) if group_left[g] == 0 else None
                        if pick is None:
                            continue
                        m = pick
                    attributed.add(g)
                if isinstance(m, LosMeasurement) and config.align_above_deg > 0.0:
                    st, P = ekf.estimate_at(ekf.t)
                    sig_yaw = math.sqrt(P[i_yaw, i_yaw])
                    if sig_yaw > math.radians(config.align_above_deg):
                        # the attitude at the exposure: the current one rotated back by the gyro
                        C_m = st.C_nb @ gyro.between(ekf.t, m.t, st.b_g)
                        dpsi = _los_heading_offset(C_m, m)
                        if abs(dpsi) <= 5.0 * sig_yaw:
                            if not _mag_agrees(mag_check, m.t, float(so3.dcm_to_euler(C_m)[2]) + dpsi):
                                # the heading this LOS implies contradicts the magnetometer by
                                # > 3σ (e.g. a tracker on the wrong deputy: 24° off): not used
                                mag_vetoed += 1
                                continue
                            # the heading is set only by align_count LOS of one deputy that agree
                            # through the gyro (rigid_heading_fit): one wrong detection, or a wrong
                            # track wandering over the terrain, cannot set it
                            c = [x for x in candidates.get(m.source, []) if m.t - x.t <= config.align_window_s]
                            c.append(m)
                            candidates[m.source] = c[-config.align_count:]
                            ok, dpsi = rigid(candidates[m.source], st.C_nb, ekf.t, st.b_g) \
                                if len(candidates[m.source]) >= config.align_count else (False, 0.0)
                            if not ok:
                                held += 1
                                continue
                            candidates.clear()
                            # heading alignment: the exact rotation about the vertical, then
                            # linear updates from a small residual; the heading variance is
                            # scaled down to align_sigma_deg (congruence: P stays SPD)
                            flush()
                            alignments.append((ekf.t, math.degrees(dpsi)))
                            C = so3.euler_to_dcm(0.0, 0.0, dpsi) @ st.C_nb
                            D = np.ones(layout.dim)
                            D[i_yaw] = min(1.0, math.radians(config.align_sigma_deg) / sig_yaw)
                            ekf = new_filter(st.replace(q_nb=so3.dcm_to_quat(C)), P * np.outer(D, D), ekf.t)
                            streak, los_on = 0, True
                            rejected.clear()
                            continue
                r = ekf.update(m)
                if isinstance(m, LosMeasurement) and r.dof:
                    if r.accepted:
                        streak, los_on, last_accepted = 0, True, m
                        rejected.clear()
                    else:
                        streak += 1
                        # the whole streak (bounded), so that it is judged from where it began
                        rejected = (rejected + [m])[-6 * config.recover_after:] if config.recover_after else []
                        if not (config.recover_after and streak >= config.recover_after):
                            continue
                        # a lock-out shows as rejected LOS that agree among themselves through the
                        # gyro (the filter is off); LOS that wander are a wrong track (the tracker
                        # is off) and must not reset the filter
                        st, P = ekf.estimate_at(ekf.t)
                        ok, dpsi = rigid(rejected, st.C_nb, ekf.t, st.b_g)
                        C_m = st.C_nb @ gyro.between(ekf.t, m.t, st.b_g)
                        if ok and _mag_agrees(mag_check, m.t, float(so3.dcm_to_euler(C_m)[2]) + dpsi):
                            # (and the magnetometer does not contradict the heading they imply)
                            P = P.copy()
                            # topped up to recover_sigma_deg, not added: repeated recoveries must
                            # not open the gate to a consistently wrong track
                            ia = np.arange(layout.att.start, layout.att.stop)
                            P[ia, ia] = np.maximum(P[ia, ia], math.radians(config.recover_sigma_deg) ** 2)
                            # a wrong attitude has been "explained" by a wrong gyro bias too
                            P[layout.bg, layout.bg] += imu.gyro_bias_sigma**2 * np.eye(3)
                            flush()
                            recoveries.append(ekf.t)
                            ekf = new_filter(st, P, ekf.t)
                            streak = 0
                            rejected.clear()
            st, P = ekf.estimate_at(to)
            out["p_n"][k_out], out["v_n"][k_out], out["q_nb"][k_out] = st.p_n, st.v_n, st.q_nb
            out["b_g"][k_out], out["b_a"][k_out] = st.b_g, st.b_a
            out["clock"][k_out] = (st.clock_bias_m, st.clock_drift_mps)
            Ps[k_out] = P
        flush()
        est = Estimates(t=t_out.copy(), P=Ps, **out)
    metrics = cm.error_metrics(t_out_ns, est, inp.truth, layout, config.converge_s)
    summary = chief_summary(
        inp, config, metrics, counts, est, layout, sw_run,
        mag_used=mag_used, mag_skipped=mag_skipped, late_replayed=late_replayed, too_late=too_late,
        recoveries=len(recoveries), alignments=len(alignments), los_held_for_alignment=held,
        alignments_vetoed_by_mag=mag_vetoed, alignment_deg=[a for _, a in alignments],
        los_offered=int(np.unique(inp.los.group[inp.los.group >= 0]).size), los_attributed=len(attributed),
        recovery_times_s=recoveries, engine=config.engine)
    return ChiefRun(t_out_ns, est, layout, metrics, summary, counts, nis_log)


@dataclass(frozen=True, eq=False)
class MonteCarlo:
    """Result of :func:`monte_carlo`.

    Attributes
    ----------
    t : ndarray (M,)
        Common epochs, s from the start.
    nees : ndarray (N, M)
        Attitude NEES of every run at every epoch (χ²(3) when consistent).
    err_deg : ndarray (N, M, 3)
        Roll, pitch, heading errors, deg.
    sigma_deg : ndarray (N, M, 3)
        Filter 1σ of δθ_n (N, E tilt; D heading), deg.
    report : filters.consistency.ConsistencyReport
        Average NEES per epoch with its 95 % band for N runs.
    summaries : list of dict
        Each run's summary.
    seeds : list of int
    """

    t: np.ndarray
    nees: np.ndarray
    err_deg: np.ndarray
    sigma_deg: np.ndarray
    report: object
    summaries: list
    seeds: list


def monte_carlo(preset: str, seeds, workdir, config: ChiefConfig = ChiefConfig(), *, duration_s: float | None = None,
                epoch_dt: float = 1.0, t_min: float = 0.0, keep: bool = False) -> MonteCarlo:
    """Attitude NEES of the chief filter over simulated flights, one per seed.

    Each seed simulates a geometry-only flight of ``preset`` into ``workdir`` (deleted after
    its run unless ``keep``), runs ``config`` with ``los.seed`` = the flight seed, and samples
    the attitude error and covariance every ``epoch_dt`` from ``t_min``.

    Parameters
    ----------
    preset : str
        Scenario preset (``ft1`` …) or file.
    seeds : iterable of int
    workdir : path-like
    config : ChiefConfig
    duration_s : float, optional
        Flight duration override, s.
    epoch_dt, t_min : float
        Epoch spacing and first epoch, s.
    keep : bool
        Keep the simulated flights.

    Returns
    -------
    MonteCarlo
    """
    import shutil

    from coopnav.sim.simulate import simulate_flight
    from filters.consistency import nees_report

    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("seeds: at least one")
    workdir = Path(workdir)
    nees_l, err_l, sig_l, P_l, dth_l, sums, t_ref = [], [], [], [], [], [], None
    for seed in seeds:
        out = workdir / f"{Path(str(preset)).stem}_s{seed}"
        simulate_flight(preset, out, seed=seed, duration_s=duration_s, images=False, progress=False, overwrite=True)
        cfg = replace(config, los=replace(config.los, seed=seed))
        run = run_chief(out, cfg)
        if not keep:
            shutil.rmtree(out, ignore_errors=True)
        s = run.metrics["series"]
        t = s["t"] - s["t"][0]
        grid = np.arange(t_min, t[-1] + 1e-9, epoch_dt)
        idx = np.clip(np.searchsorted(t, grid - 1e-6), 0, t.size - 1)
        if t_ref is None:
            t_ref = t[idx]
        n = min(len(t_ref), idx.size)
        t_ref, idx = t_ref[:n], idx[:n]
        nees_l = [a[:n] for a in nees_l] + [s["nees_att"][idx]]
        err_l = [a[:n] for a in err_l] + [np.degrees(s["err_euler"][idx])]
        sig_l = [a[:n] for a in sig_l] + [np.degrees(s["sigma_att"][idx])]
        P_l = [a[:n] for a in P_l] + [run.estimates.P[idx][:, run.layout.att, run.layout.att]]
        dth_l = [a[:n] for a in dth_l] + [s["dtheta"][idx]]
        sums.append(run.summary)
    report = nees_report(np.stack(dth_l), np.stack(P_l))
    return MonteCarlo(t=t_ref, nees=np.stack(nees_l), err_deg=np.stack(err_l), sigma_deg=np.stack(sig_l),
                      report=report, summaries=sums, seeds=seeds)


# ------------------------------------------------------------------------------ CLI glue


def config_from_options(config_name: str, opts: dict, flight) -> ChiefConfig:
    """The :class:`ChiefConfig` of a named configuration and the CLI options (``estimate``,
    ``compare``, ``run`` and the graph case share it).

    Parameters
    ----------
    config_name : str
        A key of :data:`CONFIGS`.
    opts : dict
        CLI options: ``los`` (None/"auto": vision for a flight with images, else truth),
        ``seed``, ``no_mag``, ``init_yaw_deg`` and the other ``estimate`` options.
    flight : coopnav.io.Flight
    """
    los_source = opts.get("los")
    if los_source in (None, "auto"):
        los_source = "vision" if flight.meta.images else "truth"
    overrides: dict = {}
    if config_name != "gnss-ins-mag":
        overrides["los_source"] = los_source
    seed = opts.get("seed")
    if seed is None:
        seed = flight.meta.seed if flight.meta.seed is not None else 0
    overrides["los_seed"] = int(seed)
    for opt, key in (("pixel_sigma", "los_pixel_sigma_px"), ("outlier_frac", "los_outlier_frac"),
                     ("outlier_deg", "los_outlier_deg")):
        if opts.get(opt) is not None:
            overrides[key] = float(opts[opt])
    for opt, key in (("engine", "engine"), ("gate_prob", "gate_prob"), ("output_rate", "output_rate_hz"),
                     ("converge_s", "converge_s")):
        if opts.get(opt) is not None:
            overrides[key] = opts[opt]
    if opts.get("no_mag"):
        overrides["use_mag"] = False
    if opts.get("init_yaw_deg") is not None:
        overrides["init"] = InitConfig(yaw_deg=float(opts["init_yaw_deg"]))
    return ChiefConfig.from_name(config_name, **overrides)


def _write_outputs(flight_dir: Path, run: ChiefRun, method: str, stem: str) -> dict:
    from coopnav.estimation.common import write_results_csv

    path = write_results_csv(flight_dir / "results" / f"{stem}.csv", run.t_ns, run.estimates, run.layout)
    return {"results_csv": str(path)}


def estimate(flight_dir, method: str = "ekf", **opts) -> dict:
    """``coopnav estimate FLIGHT --case chief``: run one configuration, write the results CSV.

    Parameters
    ----------
    flight_dir : path-like
    method : str
        One of :data:`METHODS`, or of :data:`EXTERNAL_METHODS` (delegated).
    **opts
        CLI options: ``config`` (default from ``relpos``: ``los-cdgps``/``los-dgps``, or
        ``gnss-ins-mag``), ``los``, ``relpos``, ``no_mag``, ``seed``, ``pixel_sigma``,
        ``outlier_frac``, ``outlier_deg``, ``engine``, ``gate_prob``, ``output_rate``,
        ``converge_s``, ``init_yaw_deg``, ``out`` (CSV path).

    Returns
    -------
    dict
        The summary (keys of :func:`coopnav.estimation.common.summary_keys` and more).
    """
    from coopnav.io import Flight

    if method in EXTERNAL_METHODS:
        return _external(method).estimate(flight_dir, "chief", method, **opts)
    if method not in METHODS:
        raise ValueError(f"--method: case 'chief' has methods {list(METHODS) + list(EXTERNAL_METHODS)}, "
                         f"got {method!r}")
    flight_dir = Path(flight_dir)
    flight = Flight.open(flight_dir)
    name = opts.get("config")
    if name is None:
        name = "los-dgps" if opts.get("relpos") == "dgps" else "los-cdgps"
    elif opts.get("relpos") is not None and CONFIGS.get(name, {}).get("relpos", opts["relpos"]) != opts["relpos"]:
        raise ValueError(f"--relpos {opts['relpos']} contradicts --config {name}")
    cfg = config_from_options(name, opts, flight)
    run = run_chief(flight, cfg)
    out = opts.get("out")
    if out is not None:
        from coopnav.estimation.common import write_results_csv

        paths = {"results_csv": str(write_results_csv(out, run.t_ns, run.estimates, run.layout))}
    else:
        paths = _write_outputs(flight_dir, run, method, f"chief_{method}")
    return {"case": "chief", "method": method, **run.summary, **paths}


def compare(flight_dir, methods=None, configs=None, **opts) -> list[dict]:
    """``coopnav compare FLIGHT --case chief``: one row per (method, config).

    Each row has the summary keys plus ``method`` and ``config``; each run also writes
    ``results/chief_<method>_<config>.csv``. Methods of :data:`EXTERNAL_METHODS` (the factor
    graphs) are delegated to their module; the default is :data:`METHODS`.
    """
    from coopnav.io import Flight

    flight_dir = Path(flight_dir)
    flight = Flight.open(flight_dir)
    methods = list(methods or METHODS)
    configs = list(configs or CONFIGS)
    for m in methods:
        if m not in METHODS and m not in EXTERNAL_METHODS:
            raise ValueError(f"--methods: case 'chief' has methods {list(METHODS) + list(EXTERNAL_METHODS)}, "
                             f"got {m!r}")
    for c in configs:
        if c not in CONFIGS:
            raise ValueError(f"--configs: expected names from {list(CONFIGS)}, got {c!r}")
    rows = []
    for method in methods:
        if method in EXTERNAL_METHODS:
            rows += _external(method).compare(flight_dir, "chief", methods=[method], configs=configs, **opts)
            continue
        for name in configs:
            o = dict(opts)
            o.pop("relpos", None)
            cfg = config_from_options(name, o, flight)
            run = run_chief(flight, cfg)
            paths = _write_outputs(flight_dir, run, method, f"chief_{method}_{name}")
            rows.append({"method": method, "config": name, **run.summary, **paths})
    return rows


def add_arguments(estimate_parser, compare_parser) -> None:
    """Flags of ``--case chief`` (the common ones are defined by :mod:`coopnav.commands.estimate`)."""
    ge = estimate_parser.add_argument_group("--case chief")
    ge.add_argument("--relpos", choices=("cdgps", "dgps"), default=None,
                    help="relative-position solution for the LOS baseline (default cdgps)")
    ge.add_argument("--config", choices=tuple(CONFIGS), default=None,
                    help="named configuration instead of --relpos (gnss-ins-mag: no LOS)")
    gc = compare_parser.add_argument_group("--case chief")
    gc.add_argument("--configs", nargs="+", default=None, choices=tuple(CONFIGS),
                    help="configurations to compare (default all)")
    for g in (ge, gc):
        g.add_argument("--no-mag", action="store_true", help="never use the magnetometer heading")
        g.add_argument("--pixel-sigma", type=float, default=None,
                       help="--los truth: pixel noise added to the labels, px (default 0.5)")
        g.add_argument("--outlier-frac", type=float, default=None,
                       help="share of LOS replaced by a wrong one (robustness test; default 0)")
        g.add_argument("--outlier-deg", type=float, default=None, help="error of those LOS, deg (default 2)")
        g.add_argument("--init-yaw-deg", type=float, default=None, help="initial heading override, deg")
        g.add_argument("--gate-prob", type=float, default=None, help="chi-square gate probability (default 0.999)")


def estimate_from_args(args) -> dict:
    """Dispatch target of ``coopnav estimate --case chief``."""
    return estimate(args.flight, method=args.method, **_opts(args))


def compare_from_args(args) -> list[dict]:
    """Dispatch target of ``coopnav compare --case chief``."""
    opts = _opts(args)
    return compare(args.flight, methods=args.methods, configs=opts.pop("configs", None), **opts)


def _opts(args) -> dict:
    keys = ("config", "los", "relpos", "no_mag", "seed", "pixel_sigma", "outlier_frac", "outlier_deg", "engine",
            "gate_prob", "output_rate", "converge_s", "init_yaw_deg", "out", "configs")
    return {k: getattr(args, k) for k in keys if hasattr(args, k)}
