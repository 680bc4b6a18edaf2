"""Generic error-state EKF on the strapdown nominal state, shared by the chief and son filters.

Error state (``StateLayout``)
-----------------------------
``δx = [δp_n (3), δv_n (3), δθ_n (3), δb_g (3), δb_a (3), extras…]`` with ``x = x̂ ⊕ δx``:
additive everywhere except the attitude, ``C_nb = exp(δθ_n) Ĉ_nb`` (a small rotation in ``n``,
"global" or left perturbation). Optional extras are ``clock_bias`` (m) and ``clock_drift``
(m/s) for the son's receiver clock, then any number of named **Gauss–Markov blocks**
(:class:`GaussMarkovBlock`: a near-constant error of a sensor or of an input, e.g. the father's
broadcast position bias, a barometer offset, a satellite's range bias), each with its own
steady-state σ and correlation time. Their nominal values live in the filter
(:attr:`ErrorStateEKF.blocks`), decay with ``exp(−T/τ)`` like their expectation, and reach the
measurement models through :attr:`filters.models.ModelContext.blocks`. A layout without
blocks (the chief's, ``with_clock()``) runs exactly the same arithmetic as before they existed.

Continuous-time error dynamics (``n`` fixed to the earth, no transport rate)
----------------------------------------------------------------------------
::

    δṗ = δv
    δv̇ = −2[w_ie×] δv − [f_n×] δθ − C_nb δb_a − C_nb n_a
    δθ̇ = −[w_ie×] δθ − C_nb δb_g − C_nb n_g
    δḃ = −δb/τ + n_b             (τ = ∞: random walk)
    δḃ_clk = δd_clk + n_b,clk,   δḋ_clk = n_d,clk
    δẋ_k = −δx_k/τ_k + n_k       (Gauss–Markov block k: PSD 2σ_k²/τ_k; τ = ∞: a constant)

Gravity is the constant plumb-bob vector of :mod:`filters.ins` (as in the simulator), so there
is no ``δv/δp`` gravity-gradient term. The noise densities are the Kalibr/EuRoC ones
(:class:`ImuNoise`); they are isotropic, so ``G Qc Gᵀ`` is the same in ``b`` and ``n`` and the
continuous noise matrix is constant.

Discretisation and where the time goes
--------------------------------------
The nominal state is integrated at every IMU sample (:mod:`filters.ins`, on floats). The
covariance is propagated once per ``cov_dt`` (default 0.05 s, i.e. every 5 samples at 100 Hz)
and at every measurement time, with ``F`` built from the interval means ``∫C_nb dt/T`` and
``∫f_n dt/T`` (so ``∫F dt`` is exact) and ``Φ = I + A + A²/2 + A³/6``, ``A = F T``, and the
third-order series of Van Loan's integral for ``Q_d`` (:func:`discretize`). The covariance is
updated directly (``P = Φ P Φᵀ + Q_d``, 2.6 µs for 17 states): filterpy's ``predict()`` does
the same product but also predicts ``x`` and stores prior copies (5.5 µs), which brings nothing
for an error state that is always zero. A step per IMU sample instead of per 0.05 s changes the
σ's by < 1 % (tested) and costs ~2× the run time.

Update engine
-------------
filterpy's :class:`~filterpy.kalman.ExtendedKalmanFilter` holds the error state (``x = 0``
after every reset) and ``P``; :meth:`ErrorStateEKF.update` calls its
``update(z, HJacobian, Hx, R)`` with ``z = y``, the model's residual, already wrapped (heading)
or expressed in the 2-D tangent plane of the measured LOS, so the default subtraction is the
right residual function (``Hx(0) = 0``); the wrapping lives in the models because the
tangent basis belongs to the measurement. filterpy's EKF update *is* Joseph form
(``P = (I−KH) P (I−KH)ᵀ + K R Kᵀ``, checked in ``EKF.update``); it does not gate, reset or
inject, so those are done here: χ² gating on the NIS before the update, injection of ``δx``
into the nominal state, and the reset ``P ← G P Gᵀ`` with ``G = J_l(δθ̂)`` on the attitude block
(the exact Jacobian of ``δθ⁺ = log(exp(δθ) exp(−δθ̂))``; to first order ``I + ½[δθ̂×]`` for
this left perturbation — ``I − ½[δθ̂×]`` is the right-perturbation form). :func:`correct` is the
same Joseph update as a pure function (pyins style), available as ``engine="joseph"``:
both take ~21 µs per update (15–17 states, 3-D measurement) and agree to 1e-15, so the update
engine is not the bottleneck — the strapdown loop is (~6 µs per IMU sample).

Gating
------
Every update computes ``NIS = yᵀ S⁻¹ y`` with ``S = H P Hᵀ + R`` and is rejected when
``NIS > chi2.ppf(gate_prob, m)``. The default ``gate_prob = 0.999`` rejects 1 in 1000
consistent measurements (a negligible information loss) while a 20σ outlier, or a 2° LOS
error against a 0.05° σ, is always caught. Used/rejected counts per measurement kind and per
``kind:tag`` and a NIS log are kept.

Measurements at their own time, and late ones
---------------------------------------------
IMU samples are buffered (:meth:`ErrorStateEKF.add_imu`, :meth:`~ErrorStateEKF.add_imu_block`).
``update(meas)`` propagates to ``meas.t`` (splitting the IMU interval with a linearly
interpolated sample) and applies it there. A measurement older than the filter's time is
*late*: the filter restores the newest snapshot (nominal state, ``P``, IMU cursor, counters)
taken at or before ``meas.t``, inserts the measurement into its log and re-applies every logged
measurement from there in time order while re-propagating through the buffered IMU samples, up
to the time it had reached. Snapshots are taken every ``snapshot_dt`` right after a covariance
step and kept for ``max_lag`` (default 2 s); a measurement older than the oldest snapshot is
dropped and counted in ``too_late``. Since the covariance-step rule is deterministic, a late
measurement gives the same result as the same measurement processed on time (bit for bit in
the tests). Measurements with the *same* time are applied in arrival order, a late one after
those already applied; sequential EKF updates depend slightly on their order (1e-9 m for a
GNSS position/velocity pair, 3e-5 m for two deputies' LOS at one instant over a 6-min flight).
Outputs (:meth:`~ErrorStateEKF.estimate_at`) never change the filter's own time grid.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from scipy.stats import chi2

from filters import so3
from filters.ins import Environment, NavState, _dcm_into, _step, _x_from_state
from filters.models import ModelContext, default_models

__all__ = [
    "GaussMarkovBlock",
    "StateLayout",
    "ImuNoise",
    "ClockNoise",
    "error_dynamics",
    "discretize",
    "inject",
    "error_state",
    "reset_jacobian",
    "correct",
    "UpdateResult",
    "NisRecord",
    "Estimates",
    "ErrorStateEKF",
]

_TIME_EPS = 1e-9  # s: times closer than this are the same instant (no exact-float compare)


# ------------------------------------------------------------------------------------ layout


@dataclass(frozen=True)
class GaussMarkovBlock:
    """A named block of first-order Gauss–Markov error states (``δẋ = −δx/τ + n``).

    Parameters
    ----------
    name : str
        Unique within a layout (``"father_bias"``, ``"baro_bias"``, ``"pr_bias:G07"`` …).
    size : int
        Number of states (≥ 1).
    sigma : float or sequence of float
        Steady-state 1σ of each state, in the state's unit (one value for all, or ``size``
        values). The driving PSD is ``2σ²/τ``, so the variance stays at ``σ²`` in steady state.
    tau_s : float or None
        Correlation time, s; None = a random constant (no process noise, no decay).
    unit : str
        The states' unit, for tables and CSV headers (``"m"``, ``"rad"``; ``""`` for a
        dimensionless scale factor).
    """

    name: str
    size: int
    sigma: float | tuple[float, ...]
    tau_s: float | None = None
    unit: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"name: expected a non-empty str, got {self.name!r}")
        if isinstance(self.size, bool) or not isinstance(self.size, int) or self.size < 1:
            raise ValueError(f"size: block {self.name!r}: expected an integer >= 1, got {self.size!r}")
        sig = np.broadcast_to(np.asarray(self.sigma, dtype=float), (self.size,))
        if not np.all(np.isfinite(sig)) or np.any(sig < 0.0):
            raise ValueError(f"sigma: block {self.name!r}: expected finite values >= 0, got {self.sigma!r}")
        object.__setattr__(self, "sigma", tuple(float(x) for x in sig))
        if self.tau_s is not None:
            tau = float(self.tau_s)
            if not (math.isfinite(tau) and tau > 0.0):
                raise ValueError(f"tau_s: block {self.name!r}: must be > 0 s or None, got {self.tau_s!r}")
            object.__setattr__(self, "tau_s", tau)
        if not isinstance(self.unit, str):
            raise ValueError(f"unit: block {self.name!r}: expected a str, got {self.unit!r}")

    @property
    def decay_rate(self) -> float:
        """``1/τ``, 1/s (0 for a constant)."""
        return 0.0 if self.tau_s is None else 1.0 / self.tau_s

    @property
    def psd(self) -> np.ndarray:
        """Driving noise PSD per state, unit²/s, shape (size,)."""
        return 2.0 * np.square(self.sigma) * self.decay_rate


@dataclass(frozen=True)
class StateLayout:
    """Where each block of the error state sits.

    The 15 navigation states come first in a fixed order; ``extras`` follow in the given order,
    then the Gauss–Markov ``blocks`` in theirs.

    Parameters
    ----------
    extras : tuple of str
        Any of ``"clock_bias"`` (m) and ``"clock_drift"`` (m/s); both or neither.
    blocks : tuple of GaussMarkovBlock
        Named Gauss–Markov error blocks (unique names, distinct from the extras).

    Attributes
    ----------
    p, v, att, bg, ba : slice
        Blocks of δp_n, δv_n, δθ_n, δb_g, δb_a.
    dim : int
        Size of the error state.
    """

    extras: tuple[str, ...] = ()
    blocks: tuple[GaussMarkovBlock, ...] = ()

    KNOWN_EXTRAS: ClassVar[tuple[str, ...]] = ("clock_bias", "clock_drift")
    p: ClassVar[slice] = slice(0, 3)
    v: ClassVar[slice] = slice(3, 6)
    att: ClassVar[slice] = slice(6, 9)
    bg: ClassVar[slice] = slice(9, 12)
    ba: ClassVar[slice] = slice(12, 15)
    N_NAV: ClassVar[int] = 15

    def __post_init__(self) -> None:
        extras = tuple(self.extras)
        for name in extras:
            if name not in self.KNOWN_EXTRAS:
                raise ValueError(f"extras: unknown state {name!r} (known: {self.KNOWN_EXTRAS})")
        if len(set(extras)) != len(extras):
            raise ValueError(f"extras: duplicate names in {extras}")
        if ("clock_bias" in extras) != ("clock_drift" in extras):
            raise ValueError("extras: clock_bias and clock_drift go together")
        object.__setattr__(self, "extras", extras)
        blocks = tuple(self.blocks)
        for b in blocks:
            if not isinstance(b, GaussMarkovBlock):
                raise ValueError(f"blocks: expected GaussMarkovBlock items, got {type(b).__name__}")
        names = [b.name for b in blocks]
        if len(set(names)) != len(names) or set(names) & set(extras):
            raise ValueError(f"blocks: duplicate names in {names} (or shared with the extras)")
        object.__setattr__(self, "blocks", blocks)
        start = self.N_NAV + len(extras)
        where = {}
        for b in blocks:
            where[b.name] = slice(start, start + b.size)
            start += b.size
        object.__setattr__(self, "_block_slices", where)

    @classmethod
    def with_clock(cls, blocks: Sequence[GaussMarkovBlock] = ()) -> StateLayout:
        """Layout with the receiver clock (17 states), then the given blocks."""
        return cls(("clock_bias", "clock_drift"), tuple(blocks))

    @property
    def dim(self) -> int:
        return self.N_NAV + len(self.extras) + sum(b.size for b in self.blocks)

    @property
    def blocks_start(self) -> int:
        """Index of the first Gauss–Markov state (= ``dim`` without blocks)."""
        return self.N_NAV + len(self.extras)

    def has_block(self, name: str) -> bool:
        """Whether the layout has the Gauss–Markov block ``name``."""
        return name in self._block_slices

    def block(self, name: str) -> slice:
        """Slice of the Gauss–Markov block ``name`` in the error state.

        Raises
        ------
        ValueError
            If the layout has no such block.
        """
        try:
            return self._block_slices[name]
        except KeyError:
            raise ValueError(f"layout: no block {name!r} (blocks: {list(self._block_slices)})") from None

    @property
    def has_clock(self) -> bool:
        return "clock_bias" in self.extras

    def index(self, name: str) -> int:
        """Index of an extra state.

        Raises
        ------
        ValueError
            If the layout has no such state.
        """
        try:
            return self.N_NAV + self.extras.index(name)
        except ValueError:
            raise ValueError(f"layout: no {name!r} state (extras: {self.extras})") from None

    def labels(self) -> list[str]:
        """Names of the error states, for tables and CSV headers."""
        nav = [f"{b}_{a}" for b in ("dp", "dv", "dtheta") for a in ("n", "e", "d")]
        nav += [f"{b}_{a}" for b in ("dbg", "dba") for a in ("x", "y", "z")]
        blocks = [b.name if b.size == 1 else f"{b.name}_{k}" for b in self.blocks for k in range(b.size)]
        return nav + list(self.extras) + blocks


# ------------------------------------------------------------------------------------- noise


def _nonneg(name: str, value) -> float:
    x = float(value)
    if not (math.isfinite(x) and x >= 0.0):
        raise ValueError(f"{name}: must be a finite number >= 0, got {value!r}")
    return x


@dataclass(frozen=True)
class ImuNoise:
    """IMU noise in Kalibr/EuRoC ``sensor.yaml`` names and units.

    Parameters
    ----------
    gyroscope_noise_density : float
        Angle random walk, rad/s/√Hz.
    gyroscope_random_walk : float
        Gyro bias driving noise, rad/s²/√Hz.
    accelerometer_noise_density : float
        Velocity random walk, m/s²/√Hz.
    accelerometer_random_walk : float
        Accelerometer bias driving noise, m/s³/√Hz.
    gyroscope_bias_tau, accelerometer_bias_tau : float or None
        Gauss–Markov correlation times, s; ``None`` = random walk (Kalibr's model). With a
        time constant the driving density is the same random-walk figure, so the steady-state
        bias σ is ``random_walk·√(τ/2)``.
    """

    gyroscope_noise_density: float
    gyroscope_random_walk: float
    accelerometer_noise_density: float
    accelerometer_random_walk: float
    gyroscope_bias_tau: float | None = None
    accelerometer_bias_tau: float | None = None

    def __post_init__(self) -> None:
        for name in ("gyroscope_noise_density", "gyroscope_random_walk",
                     "accelerometer_noise_density", "accelerometer_random_walk"):
            object.__setattr__(self, name, _nonneg(name, getattr(self, name)))
        for name in ("gyroscope_bias_tau", "accelerometer_bias_tau"):
            tau = getattr(self, name)
            if tau is not None:
                tau = float(tau)
                if not (math.isfinite(tau) and tau > 0.0):
                    raise ValueError(f"{name}: must be > 0 s or None, got {tau!r}")
                object.__setattr__(self, name, tau)
        if self.gyroscope_noise_density > 0.1:
            raise ValueError(
                f"gyroscope_noise_density: {self.gyroscope_noise_density} rad/s/√Hz is "
                "implausible (degrees passed?)")

    @classmethod
    def from_kalibr(cls, mapping: Mapping) -> ImuNoise:
        """Build from a parsed Kalibr/EuRoC ``sensor.yaml`` (other keys are ignored).

        Raises
        ------
        ValueError
            If one of the four noise keys is missing.
        """
        keys = ("gyroscope_noise_density", "gyroscope_random_walk",
                "accelerometer_noise_density", "accelerometer_random_walk")
        missing = [k for k in keys if k not in mapping]
        if missing:
            raise ValueError(f"sensor.yaml: missing {', '.join(missing)}")
        kw = {k: mapping[k] for k in keys}
        for k in ("gyroscope_bias_tau", "accelerometer_bias_tau"):
            if mapping.get(k) is not None:
                kw[k] = mapping[k]
        return cls(**kw)


@dataclass(frozen=True)
class ClockNoise:
    """Receiver clock noise (two-state model), in range units.

    Parameters
    ----------
    q_bias : float
        PSD of the white frequency noise driving the bias, m²/s (``c² h0/2``).
    q_drift : float
        PSD of the random-walk frequency noise driving the drift, m²/s³ (``c² 2π² h₋₂``).
    """

    q_bias: float
    q_drift: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "q_bias", _nonneg("q_bias", self.q_bias))
        object.__setattr__(self, "q_drift", _nonneg("q_drift", self.q_drift))

    @classmethod
    def from_allan(cls, h0: float, h_minus2: float) -> ClockNoise:
        """From the power-law coefficients ``h0`` (s) and ``h₋₂`` (1/s) of the fractional
        frequency (e.g. a TCXO: ``h0 ≈ 2e-19``, ``h₋₂ ≈ 2e-20``)."""
        c2 = 299792458.0**2
        return cls(q_bias=c2 * _nonneg("h0", h0) / 2.0,
                   q_drift=c2 * 2.0 * math.pi**2 * _nonneg("h_minus2", h_minus2))


# ----------------------------------------------------------------------- dynamics & discrete


def error_dynamics(layout: StateLayout, C_nb: np.ndarray, f_n: np.ndarray,
                   w_ie_n: np.ndarray, imu: ImuNoise,
                   clock: ClockNoise | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time error dynamics ``δẋ = F δx + w``, ``E[w wᵀ] = Qc δ(t)``.

    Parameters
    ----------
    layout : StateLayout
    C_nb : array_like, shape (3, 3)
        Attitude (or its mean over the interval).
    f_n : array_like, shape (3,)
        Specific force in ``n``, m/s² (bias-corrected, or its mean).
    w_ie_n : array_like, shape (3,)
        Earth rate in ``n``, rad/s.
    imu : ImuNoise
    clock : ClockNoise, optional
        Required when the layout has clock states.

    Returns
    -------
    F : ndarray, shape (n, n)
    Qc : ndarray, shape (n, n)
        Noise PSD (already mapped through ``G``: isotropic noise makes ``G Qc Gᵀ`` diagonal).
    """
    n = layout.dim
    F = np.zeros((n, n))
    Qc = np.zeros((n, n))
    C = np.asarray(C_nb, dtype=float)
    W = so3.skew(w_ie_n)
    p, v, a, bg, ba = layout.p, layout.v, layout.att, layout.bg, layout.ba
    F[p, v] = np.eye(3)
    F[v, v] = -2.0 * W
    F[v, a] = -so3.skew(f_n)
    F[v, ba] = -C
    F[a, a] = -W
    F[a, bg] = -C
    if imu.gyroscope_bias_tau is not None:
        F[bg, bg] = -np.eye(3) / imu.gyroscope_bias_tau
    if imu.accelerometer_bias_tau is not None:
        F[ba, ba] = -np.eye(3) / imu.accelerometer_bias_tau
    Qc[v, v] = imu.accelerometer_noise_density**2 * np.eye(3)
    Qc[a, a] = imu.gyroscope_noise_density**2 * np.eye(3)
    Qc[bg, bg] = imu.gyroscope_random_walk**2 * np.eye(3)
    Qc[ba, ba] = imu.accelerometer_random_walk**2 * np.eye(3)
    if layout.has_clock:
        if clock is None:
            raise ValueError("clock: the layout has clock states but no ClockNoise was given")
        kb, kd = layout.index("clock_bias"), layout.index("clock_drift")
        F[kb, kd] = 1.0
        Qc[kb, kb] = clock.q_bias
        Qc[kd, kd] = clock.q_drift
    for b in layout.blocks:
        sl = layout.block(b.name)
        F[sl, sl] = -b.decay_rate * np.eye(b.size)
        Qc[sl, sl] = np.diag(b.psd)
    return F, Qc


def discretize(F: np.ndarray, Qc: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Transition matrix and process noise of a constant ``F`` over ``dt``.

    ``Φ = I + A + A²/2 + A³/6`` (``A = F dt``) and the series of Van Loan's
    ``Q_d = ∫₀^dt e^{Fs} Qc e^{Fᵀs} ds = Qc dt + (F Qc + Qc Fᵀ) dt²/2
    + (F² Qc + 2 F Qc Fᵀ + Qc F²ᵀ) dt³/6 + O(dt⁴)``. Against the exact matrices
    (``scipy.linalg.expm``, tested) for a strapdown ``F`` at 1 g: ``Φ`` within 1e-8 at
    0.05 s; ``Q_d`` within 5e-4 (2e-5 at 0.01 s) of its correlation scale
    ``√(Q_ii Q_jj)`` — the missing term is the ``q_g |f|² dt⁵/20`` position noise driven by
    gyro noise, negligible against the modelling errors of any real IMU.

    Parameters
    ----------
    F : ndarray, shape (n, n)
    Qc : ndarray, shape (n, n)
    dt : float
        s.

    Returns
    -------
    Phi : ndarray, shape (n, n)
    Qd : ndarray, shape (n, n)
    """
    A = F * dt
    A2 = A @ A
    Phi = np.eye(F.shape[0]) + A + A2 * 0.5 + (A2 @ A) * (1.0 / 6.0)
    FQ = F @ Qc
    FFQ = F @ FQ
    Qd = (Qc * dt + (FQ + FQ.T) * (0.5 * dt * dt)
          + (FFQ + FFQ.T + 2.0 * (FQ @ F.T)) * (dt**3 / 6.0))
    return Phi, Qd


# ------------------------------------------------------------------- retraction and reset


def _quat_from_rotvec(phi) -> tuple[float, float, float, float]:
    x, y, z = float(phi[0]), float(phi[1]), float(phi[2])
    th2 = x * x + y * y + z * z
    if th2 < 1e-12:
        c, s = 1.0 - th2 / 8.0, 0.5 - th2 / 48.0
    else:
        th = math.sqrt(th2)
        c, s = math.cos(0.5 * th), math.sin(0.5 * th) / th
    return c, s * x, s * y, s * z


def inject(state: NavState, dx: np.ndarray, layout: StateLayout) -> NavState:
    """Retraction ``x̂ ⊕ δx``: ``C_nb = exp(δθ) Ĉ_nb``, everything else additive.

    Parameters
    ----------
    state : NavState
    dx : array_like, shape (n,)
    layout : StateLayout

    Returns
    -------
    NavState
    """
    dx = np.asarray(dx, dtype=float)
    if dx.shape != (layout.dim,):
        raise ValueError(f"dx: expected shape ({layout.dim},), got {dx.shape}")
    dq = np.array(_quat_from_rotvec(dx[layout.att]))
    kw = {}
    if layout.has_clock:
        kw = {"clock_bias_m": state.clock_bias_m + dx[layout.index("clock_bias")],
              "clock_drift_mps": state.clock_drift_mps + dx[layout.index("clock_drift")]}
    return state.replace(
        p_n=state.p_n + dx[layout.p],
        v_n=state.v_n + dx[layout.v],
        q_nb=so3.quat_multiply(dq, state.q_nb),
        b_g=state.b_g + dx[layout.bg],
        b_a=state.b_a + dx[layout.ba],
        **kw,
    )


def error_state(true: NavState, est: NavState, layout: StateLayout) -> np.ndarray:
    """Inverse retraction ``true ⊖ est`` (so that ``inject(est, error_state(true, est)) == true``).

    Parameters
    ----------
    true, est : NavState
    layout : StateLayout

    Returns
    -------
    ndarray, shape (n,)
        ``δθ = log(C_true Ĉᵀ)``.
    """
    dx = np.zeros(layout.dim)
    dx[layout.p] = true.p_n - est.p_n
    dx[layout.v] = true.v_n - est.v_n
    dx[layout.att] = so3.log(true.C_nb @ est.C_nb.T)
    dx[layout.bg] = true.b_g - est.b_g
    dx[layout.ba] = true.b_a - est.b_a
    if layout.has_clock:
        dx[layout.index("clock_bias")] = true.clock_bias_m - est.clock_bias_m
        dx[layout.index("clock_drift")] = true.clock_drift_mps - est.clock_drift_mps
    return dx


def reset_jacobian(dx: np.ndarray, layout: StateLayout) -> np.ndarray:
    """Jacobian ``G`` of the error reset after injecting ``dx``: ``P⁺ = G P Gᵀ``.

    Identity except the attitude block ``J_l(δθ̂) = J_r(−δθ̂) ≈ I + ½[δθ̂×]``.

    Parameters
    ----------
    dx : array_like, shape (n,)
    layout : StateLayout

    Returns
    -------
    ndarray, shape (n, n)
    """
    dx = np.asarray(dx, dtype=float)
    G = np.eye(layout.dim)
    G[layout.att, layout.att] = so3.right_jacobian(-dx[layout.att])
    return G


def correct(x: np.ndarray, P: np.ndarray, z: np.ndarray, H: np.ndarray,
            R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Kalman correction in Joseph form (pure: inputs are not modified).

    Parameters
    ----------
    x : ndarray, shape (n,)
        Prior state.
    P : ndarray, shape (n, n)
        Prior covariance.
    z : ndarray, shape (m,)
        Measurement (here: the residual of an error-state model, for which ``x = 0``).
    H : ndarray, shape (m, n)
    R : ndarray, shape (m, m)

    Returns
    -------
    x : ndarray, shape (n,)
        ``x + K (z − H x)``.
    P : ndarray, shape (n, n)
        ``(I − K H) P (I − K H)ᵀ + K R Kᵀ``, symmetrised.
    """
    PHt = P @ H.T
    S = H @ PHt + R
    K = np.linalg.solve(S, PHt.T).T  # S symmetric: K = P Hᵀ S⁻¹
    x_new = x + K @ (z - H @ x)
    IKH = np.eye(P.shape[0]) - K @ H
    P_new = IKH @ P @ IKH.T + K @ R @ K.T
    return x_new, 0.5 * (P_new + P_new.T)


# -------------------------------------------------------------------------------- the filter


class UpdateResult(NamedTuple):
    """Outcome of one :meth:`ErrorStateEKF.update`."""

    accepted: bool
    nis: float
    dof: int
    kind: str
    tag: str
    late: bool = False


class NisRecord(NamedTuple):
    """One entry of the NIS log."""

    t: float
    kind: str
    tag: str
    nis: float
    dof: int
    accepted: bool


@dataclass(frozen=True, eq=False)
class Estimates:
    """Filter outputs at requested times (arrays with a leading time axis of length M).

    Attributes
    ----------
    t : (M,) s;  p_n, v_n : (M, 3);  q_nb : (M, 4);  b_g, b_a : (M, 3);
    clock : (M, 2) [bias m, drift m/s];  P : (M, n, n) error covariance;
    blocks : (M, n_blocks) or None, the nominal Gauss–Markov states in layout order.
    """

    t: np.ndarray
    p_n: np.ndarray
    v_n: np.ndarray
    q_nb: np.ndarray
    b_g: np.ndarray
    b_a: np.ndarray
    clock: np.ndarray
    P: np.ndarray
    blocks: np.ndarray | None = None  # (M, n_blocks) nominal Gauss–Markov states, when recorded

    @property
    def sigma(self) -> np.ndarray:
        """1σ of every error state, shape (M, n)."""
        return np.sqrt(np.diagonal(self.P, axis1=-2, axis2=-1))


class _Snapshot(NamedTuple):
    t: float
    x: list
    bias: tuple
    clock: tuple
    cur: tuple
    i: int
    P: np.ndarray
    counts: dict
    n_nis: int
    xb: np.ndarray | None = None  # nominal Gauss–Markov blocks (None: the layout has none)


def _check_spd(name: str, P, n: int) -> np.ndarray:
    P = np.array(P, dtype=float)
    if P.shape != (n, n):
        raise ValueError(f"{name}: expected shape ({n}, {n}), got {P.shape}")
    if not np.all(np.isfinite(P)):
        raise ValueError(f"{name}: contains NaN or inf")
    if np.max(np.abs(P - P.T)) > 1e-9 * max(float(np.max(np.abs(P))), 1e-300):
        raise ValueError(f"{name}: not symmetric")
    try:
        np.linalg.cholesky(P)
    except np.linalg.LinAlgError:
        raise ValueError(f"{name}: not positive definite") from None
    return 0.5 * (P + P.T)


def _positive(name: str, value) -> float:
    x = float(value)
    if not (math.isfinite(x) and x > 0.0):
        raise ValueError(f"{name}: must be a positive finite number, got {value!r}")
    return x


class ErrorStateEKF:
    """Error-state EKF: nominal strapdown state + filterpy EKF on the error state.

    Parameters
    ----------
    state0 : NavState
        Initial nominal state at ``t0``.
    P0 : array_like, shape (n, n)
        Initial error covariance (layout order).
    t0 : float
        Time of ``state0``, s.
    env : Environment
    imu_noise : ImuNoise
    layout : StateLayout, optional
        Default: the 15 navigation states.
    clock_noise : ClockNoise, optional
        Required with clock states.
    models : mapping, optional
        ``measurement type -> model function``; default :func:`filters.models.default_models`.
        Pass a subset to switch a sensor off (its measurements then raise).
    ecef : filters.models.pseudorange.EcefOrigin, optional
        Needed by the pseudorange model.
    gate_prob : float
        χ² gate probability in ``(0, 1]``; ``1`` disables gating. Default 0.999.
    cov_dt : float
        Longest covariance step, s (default 0.05).
    max_lag : float
        How late a measurement may arrive and still be applied at its own time, s (default 2).
    snapshot_dt : float
        Spacing of the snapshots used to re-propagate, s (default 0.25).
    engine : {"filterpy", "joseph"}
        Update engine: filterpy's ``ExtendedKalmanFilter.update`` or :func:`correct`.
    blocks0 : mapping of str to array_like, optional
        Initial nominal values of the layout's Gauss–Markov blocks (name → shape (size,));
        missing blocks start at 0.
    """

    def __init__(self, state0: NavState, P0, t0: float, env: Environment, imu_noise: ImuNoise,
                 *, layout: StateLayout | None = None, clock_noise: ClockNoise | None = None,
                 models: Mapping[type, Callable] | None = None, ecef=None,
                 gate_prob: float = 0.999, cov_dt: float = 0.05, max_lag: float = 2.0,
                 snapshot_dt: float = 0.25, engine: str = "filterpy",
                 blocks0: Mapping[str, np.ndarray] | None = None) -> None:
        self.layout = layout if layout is not None else StateLayout()
        n = self.layout.dim
        if not isinstance(state0, NavState):
            raise ValueError("state0: expected a NavState")
        if not isinstance(env, Environment):
            raise ValueError("env: expected an Environment")
        if not isinstance(imu_noise, ImuNoise):
            raise ValueError("imu_noise: expected an ImuNoise")
        t0 = float(t0)
        if not math.isfinite(t0):
            raise ValueError(f"t0: not finite ({t0})")
        gate_prob = float(gate_prob)
        if not 0.0 < gate_prob <= 1.0:
            raise ValueError(f"gate_prob: must be in (0, 1], got {gate_prob}")
        if engine not in ("filterpy", "joseph"):
            raise ValueError(f"engine: expected 'filterpy' or 'joseph', got {engine!r}")
        self.env = env
        self.imu_noise = imu_noise
        self.gate_prob = gate_prob
        self.engine = engine
        self._cov_dt = _positive("cov_dt", cov_dt)
        self._max_lag = float(max_lag)
        if not (math.isfinite(self._max_lag) and self._max_lag >= 0.0):
            raise ValueError(f"max_lag: must be >= 0 s, got {max_lag!r}")
        self._snapshot_dt = _positive("snapshot_dt", snapshot_dt)
        self._models = dict(default_models() if models is None else models)
        self._ecef = ecef
        # constant parts of F and the noise PSD; C_nb and f_n blocks are filled per step
        self._F0, self._Qc = error_dynamics(self.layout, np.eye(3), np.zeros(3), env.w_ie_n,
                                            imu_noise, clock_noise)
        self._kern = env._kernel
        self._w_ie_n = np.array(env.w_ie_n)
        self._ekf = ExtendedKalmanFilter(dim_x=n, dim_z=1)
        self._ekf.x = np.zeros(n)
        self._ekf.P = _check_spd("P0", P0, n)
        self._x = _x_from_state(state0)
        self._bias = (*map(float, state0.b_g), *map(float, state0.b_a))
        self._clock = [state0.clock_bias_m, state0.clock_drift_mps]
        self._t = t0
        self._cur: tuple | None = None  # raw IMU sample at self._t (maybe interpolated)
        self._imu: list = []
        self._imu_base = 0  # absolute index of self._imu[0]
        self._i = 0  # absolute index of the next sample after self._t
        self._acc = [0.0] * 13
        self._counts: dict[str, list[int]] = {}
        self._nis: list[NisRecord] = []
        # applied measurements (None: a propagate_to) since the oldest snapshot, by time
        self._log: list[tuple[float, int, object]] = []
        self._seq = 0
        self._snaps: list[_Snapshot] = []
        self._thresholds: dict[int, float] = {}
        self.late_replayed = 0
        self.too_late: dict[str, int] = {}
        # nominal values of the Gauss–Markov blocks, flat in layout order (None without blocks,
        # so that a layout without them runs exactly the arithmetic it always did)
        self._xb: np.ndarray | None = None
        lay = self.layout
        if lay.blocks:
            self._xb = np.zeros(n - lay.blocks_start)
            self._xb_rate = np.concatenate([np.full(b.size, b.decay_rate) for b in lay.blocks])
            self._xb_var = np.concatenate([np.square(b.sigma) for b in lay.blocks])
            self._gm_cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
            self._Phi_full = np.zeros((n, n))
            k0 = lay.blocks_start
            self._diag_b = np.arange(k0, n) * (n + 1)  # flat indices of the blocks' diagonal
            for name, val in dict(blocks0 or {}).items():
                sl = lay.block(name)
                v = np.asarray(val, dtype=float).reshape(-1)
                if v.shape != (sl.stop - sl.start,) or not np.all(np.isfinite(v)):
                    raise ValueError(f"blocks0: {name!r}: expected {sl.stop - sl.start} finite values, got {val!r}")
                self._xb[sl.start - lay.blocks_start:sl.stop - lay.blocks_start] = v
        elif blocks0:
            raise ValueError(f"blocks0: the layout has no Gauss–Markov blocks (got {list(blocks0)})")

    # ---------------------------------------------------------------------------- IMU input

    def add_imu(self, t: float, w_b, f_b) -> None:
        """Buffer one raw IMU sample.

        Parameters
        ----------
        t : float
            Sample time, s; strictly after the previous sample.
        w_b : array_like, shape (3,)
            Gyroscope, rad/s.
        f_b : array_like, shape (3,)
            Accelerometer, m/s².
        """
        self.add_imu_block(np.array([t], dtype=float), np.reshape(w_b, (1, 3)),
                           np.reshape(f_b, (1, 3)))

    def add_imu_block(self, t, w_b, f_b) -> None:
        """Buffer a block of raw IMU samples.

        Parameters
        ----------
        t : array_like, shape (N,)
            Strictly increasing times, s, after the last buffered sample.
        w_b : array_like, shape (N, 3)
            Gyroscope, rad/s.
        f_b : array_like, shape (N, 3)
            Accelerometer, m/s².
        """
        t = np.asarray(t, dtype=float)
        w_b = np.asarray(w_b, dtype=float)
        f_b = np.asarray(f_b, dtype=float)
        if t.ndim != 1:
            raise ValueError(f"t: expected a 1-D array, got shape {t.shape}")
        if w_b.shape != (t.size, 3):
            raise ValueError(f"w_b: expected shape ({t.size}, 3), got {w_b.shape}")
        if f_b.shape != (t.size, 3):
            raise ValueError(f"f_b: expected shape ({t.size}, 3), got {f_b.shape}")
        if t.size == 0:
            return
        for name, arr in (("t", t), ("w_b", w_b), ("f_b", f_b)):
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"{name}: contains NaN or inf")
        if np.any(np.diff(t) <= 0.0) or (self._imu and t[0] <= self._imu[-1][0]):
            raise ValueError("t: IMU sample times must be strictly increasing")
        if np.max(np.abs(w_b)) > 50.0:
            raise ValueError("w_b: rates above 50 rad/s (degrees passed?)")
        self._imu.extend(np.column_stack([t, w_b, f_b]).tolist())

    # ----------------------------------------------------------------------- propagation

    def _start(self) -> None:
        """Place the IMU cursor at t0 (first call only) and take the first snapshot."""
        buf = self._imu
        if not buf:
            raise ValueError("imu: no IMU samples buffered")
        t0 = self._t
        j = bisect.bisect_right(buf, t0, key=lambda s: s[0])
        if j == 0:  # first sample after t0: hold it back to t0
            self._cur = (t0, *buf[0][1:])
        elif j == len(buf):
            if t0 - buf[-1][0] > _TIME_EPS:
                raise ValueError("t0: after the last buffered IMU sample")
            self._cur = tuple(buf[-1])
        else:
            a, b = buf[j - 1], buf[j]
            r = (t0 - a[0]) / (b[0] - a[0])
            self._cur = (t0, *(a[k] + r * (b[k] - a[k]) for k in range(1, 7)))
        self._i = j
        self._take_snapshot()

    def _advance(self, t_target: float, split: bool) -> None:
        """Integrate the nominal state (and step P every cov_dt) up to ``t_target``.

        With ``split`` the last, partial IMU interval is integrated to exactly ``t_target``
        with an interpolated sample; without it the state stops at the last sample ≤ it.
        """
        if self._cur is None:
            self._start()
        cur = self._cur
        if t_target <= cur[0] + _TIME_EPS:
            return
        buf = self._imu
        base = self._imu_base
        end = base + len(buf)
        if split and (not buf or buf[-1][0] < t_target - _TIME_EPS):
            raise ValueError(
                f"t: {t_target:.6f} s is after the last buffered IMU sample "
                f"({buf[-1][0] if buf else float('nan'):.6f} s)")
        x, acc, bias, kern = self._x, self._acc, self._bias, self._kern
        limit = self._cov_dt - _TIME_EPS
        i = self._i
        while i < end:
            s = buf[i - base]
            if s[0] > t_target + _TIME_EPS:
                break
            _step(x, cur, s, bias, kern, acc)
            cur = s
            i += 1
            if acc[0] >= limit:
                self._cur, self._i, self._t = cur, i, cur[0]
                self._flush()  # may take a snapshot, which may trim the buffer:
                # trimming may have moved the buffer's base
                buf, base = self._imu, self._imu_base
        if split and t_target > cur[0] + _TIME_EPS:
            s = buf[i - base]
            r = (t_target - cur[0]) / (s[0] - cur[0])
            si = (t_target, *(cur[k] + r * (s[k] - cur[k]) for k in range(1, 7)))
            _step(x, cur, si, bias, kern, acc)
            cur = si
        self._cur, self._i, self._t = cur, i, cur[0]

    def _step_matrices(self, acc: list) -> tuple[np.ndarray, np.ndarray]:
        """``Φ, Q_d`` of the navigation (+ clock) states over the accumulated interval (all the
        states when the layout has no Gauss–Markov blocks)."""
        T = acc[0]
        k0 = self.layout.blocks_start
        F = self._F0.copy() if self._xb is None else self._F0[:k0, :k0].copy()
        Cbar = np.array(acc[1:10]).reshape(3, 3) / T
        fx, fy, fz = acc[10] / T, acc[11] / T, acc[12] / T
        F[3:6, 6:9] = ((0.0, fz, -fy), (-fz, 0.0, fx), (fy, -fx, 0.0))  # −[f_n×]
        F[3:6, 12:15] = -Cbar
        F[6:9, 9:12] = -Cbar
        return discretize(F, self._Qc if self._xb is None else self._Qc[:k0, :k0], T)

    def _propagate_P(self, P: np.ndarray, acc: list) -> np.ndarray:
        """``Φ P Φᵀ + Q_d`` over the accumulated interval (not symmetrised).

        The Gauss–Markov blocks are decoupled from the navigation states in ``F``, so with them
        ``Φ = diag(Φ_nav, e^{−T/τ})`` and their exact ``Q_d = σ²(1 − e^{−2T/τ})`` are applied by
        blocks (the series of :func:`discretize` on the full matrix would cost ~(n/17)³ more
        and be less exact for them).
        """
        Phi, Qd = self._step_matrices(acc)
        if self._xb is None:
            return Phi @ P @ Phi.T + Qd
        k0 = self.layout.blocks_start
        d, qb = self._gm_step(acc[0])
        G = self._Phi_full  # block diagonal: [Φ_nav, 0; 0, diag(d)] (few numpy calls: this runs every step)
        G[:k0, :k0] = Phi
        G.flat[self._diag_b] = d
        out = G @ P @ G.T
        out[:k0, :k0] += Qd
        out.flat[self._diag_b] += qb
        return out

    def _gm_step(self, T: float) -> tuple[np.ndarray, np.ndarray]:
        """``e^{−T/τ}`` and ``σ²(1 − e^{−2T/τ})`` of every Gauss–Markov state, cached by ``T``
        (almost every step is one ``cov_dt``)."""
        c = self._gm_cache.get(T)
        if c is None:
            d = np.exp(-self._xb_rate * T)
            c = (d, self._xb_var * (1.0 - d * d))
            if len(self._gm_cache) > 256:
                self._gm_cache.clear()
            self._gm_cache[T] = c
        return c

    def _flush(self) -> None:
        """Covariance step over the accumulated interval; no-op when nothing accumulated."""
        acc = self._acc
        T = acc[0]
        if T <= 0.0:
            return
        P = self._propagate_P(self._ekf.P, acc)
        self._ekf.P = 0.5 * (P + P.T)
        self._clock[0] += self._clock[1] * T
        if self._xb is not None:  # the nominal follows the blocks' expectation
            self._xb = self._xb * self._gm_step(T)[0]
        acc[:] = [0.0] * 13
        self._maybe_snapshot()

    # -------------------------------------------------------------------------- snapshots

    def _take_snapshot(self) -> None:
        self._snaps.append(_Snapshot(
            self._t, self._x[:], self._bias, tuple(self._clock), self._cur, self._i,
            self._ekf.P.copy(), {k: v[:] for k, v in self._counts.items()}, len(self._nis),
            None if self._xb is None else self._xb.copy()))
        horizon = self._t - self._max_lag
        snaps = self._snaps
        while len(snaps) >= 2 and snaps[1].t <= horizon:
            snaps.pop(0)
        t_old = snaps[0].t
        log = self._log
        k = bisect.bisect_left(log, t_old, key=lambda e: e[0])
        if k:
            del log[:k]
        drop = snaps[0].i - 1 - self._imu_base
        if drop > 4096:  # trim rarely: deleting from the list front is O(N)
            del self._imu[:drop]
            self._imu_base += drop

    def _maybe_snapshot(self) -> None:
        if self._t - self._snaps[-1].t >= self._snapshot_dt - _TIME_EPS:
            self._take_snapshot()

    def _restore(self, snap: _Snapshot) -> None:
        self._t = snap.t
        self._x = snap.x[:]
        self._bias = snap.bias
        self._clock = list(snap.clock)
        self._cur = snap.cur
        self._i = snap.i
        self._ekf.P = snap.P.copy()
        self._ekf.x = np.zeros(self.layout.dim)
        self._counts = {k: v[:] for k, v in snap.counts.items()}
        del self._nis[snap.n_nis:]
        self._acc = [0.0] * 13
        if snap.xb is not None:
            self._xb = snap.xb.copy()

    # ---------------------------------------------------------------------------- updates

    def _threshold(self, dof: int) -> float:
        thr = self._thresholds.get(dof)
        if thr is None:
            thr = math.inf if self.gate_prob >= 1.0 else float(chi2.ppf(self.gate_prob, dof))
            self._thresholds[dof] = thr
        return thr

    def _nominal(self) -> NavState:
        return NavState._trusted(self._x, self._bias, self._clock)

    def _count(self, key: str, accepted: bool) -> None:
        c = self._counts.get(key)
        if c is None:
            c = self._counts[key] = [0, 0]
        c[0 if accepted else 1] += 1

    def _apply(self, meas) -> UpdateResult:
        """Gate and apply one measurement at the current time (P already stepped)."""
        model = self._models.get(type(meas))
        if model is None:
            raise ValueError(f"meas: no model registered for {type(meas).__name__}")
        layout = self.layout
        n = layout.dim
        ekf = self._ekf
        P = ekf.P
        P_ro = P.view()
        P_ro.setflags(write=False)
        ctx = ModelContext(np.array(self._cur[1:4]), self._w_ie_n, self._ecef,
                           None if self._xb is None else self._block_values(), P_ro)
        lin = model(self._nominal(), meas, layout, ctx)
        y = np.asarray(lin.y, dtype=float)
        m = y.shape[0]
        if lin.H.shape != (m, n) or lin.R.shape != (m, m):
            raise ValueError(f"model {lin.kind}: inconsistent shapes y {y.shape}, "
                             f"H {lin.H.shape}, R {lin.R.shape}")
        if m == 0:  # the model has nothing to apply at this epoch (not counted)
            return UpdateResult(False, math.nan, 0, lin.kind, lin.tag)
        H, R = lin.H, lin.R
        S = H @ P @ H.T + R
        nis = float(y @ np.linalg.solve(S, y))
        accepted = nis <= self._threshold(m) or not lin.gated
        self._count(lin.kind, accepted)
        if lin.tag:
            self._count(f"{lin.kind}:{lin.tag}", accepted)
        self._nis.append(NisRecord(self._t, lin.kind, lin.tag, nis, m, accepted))
        if accepted:
            if self.engine == "filterpy":
                ekf.x = np.zeros(n)
                ekf.update(y, HJacobian=lambda _x: H, Hx=lambda _x: H @ _x, R=R)
                dx = ekf.x
            elif self.engine == "joseph":
                dx, ekf.P = correct(np.zeros(n), P, y, H, R)
            else:  # guarded in __init__
                raise ValueError(f"engine: {self.engine!r}")
            self._inject(dx)
            ekf.x = np.zeros(n)
        return UpdateResult(bool(accepted), nis, m, lin.kind, lin.tag)

    def _inject(self, dx: np.ndarray) -> None:
        """``x̂ ← x̂ ⊕ δx`` on the float state, then the covariance reset."""
        x = self._x
        for k in range(6):
            x[k] += float(dx[k])
        cw, cx, cy, cz = _quat_from_rotvec(dx[6:9])
        qw, qx, qy, qz = x[6], x[7], x[8], x[9]
        rw = cw * qw - cx * qx - cy * qy - cz * qz
        rx = cw * qx + cx * qw + cy * qz - cz * qy
        ry = cw * qy - cx * qz + cy * qw + cz * qx
        rz = cw * qz + cx * qy - cy * qx + cz * qw
        s = 1.0 / math.sqrt(rw * rw + rx * rx + ry * ry + rz * rz)
        x[6], x[7], x[8], x[9] = rw * s, rx * s, ry * s, rz * s
        _dcm_into(x)
        self._bias = tuple(b + float(d) for b, d in zip(self._bias, dx[9:15]))
        if self.layout.has_clock:
            self._clock[0] += float(dx[self.layout.index("clock_bias")])
            self._clock[1] += float(dx[self.layout.index("clock_drift")])
        if self._xb is not None:
            self._xb = self._xb + np.asarray(dx[self.layout.blocks_start:], dtype=float)
        G = so3.right_jacobian(-np.asarray(dx[6:9], dtype=float))
        P = self._ekf.P
        P[6:9, :] = G @ P[6:9, :]
        P[:, 6:9] = P[:, 6:9] @ G.T
        self._ekf.P = 0.5 * (P + P.T)

    def update(self, meas) -> UpdateResult:
        """Apply a measurement at its own time ``meas.t``.

        Propagates to ``meas.t`` when it is ahead of the filter; re-propagates from a snapshot
        when it is behind (late); drops it (counted in ``too_late``) when it is older than the
        snapshots kept (``max_lag``).

        Parameters
        ----------
        meas : a measurement of :mod:`filters.measurements` with a registered model

        Returns
        -------
        UpdateResult
        """
        t = meas.t
        if self._cur is None:
            self._start()
        if t >= self._t - _TIME_EPS:
            self._advance(t, split=True)
            self._flush()
            result = self._apply(meas)
            self._log.append((t, self._seq, meas))
            self._seq += 1
            return result
        return self._late(meas)

    def _late(self, meas) -> UpdateResult:
        t = meas.t
        snaps = self._snaps
        if t < snaps[0].t - _TIME_EPS:
            name = type(meas).__name__
            self.too_late[name] = self.too_late.get(name, 0) + 1
            return UpdateResult(False, math.nan, 0, name, "", late=True)
        k = bisect.bisect_right(snaps, t + _TIME_EPS, key=lambda s: s.t) - 1
        snap = snaps[k]
        t_end = self._t
        del snaps[k + 1:]
        self._restore(snap)
        seq = self._seq
        self._seq += 1
        log = self._log
        log.insert(bisect.bisect_right(log, t, key=lambda e: e[0]), (t, seq, meas))
        start = bisect.bisect_left(log, snap.t - _TIME_EPS, key=lambda e: e[0])
        result = None
        for tm, sq, m in log[start:]:
            self._advance(tm, split=True)
            self._flush()
            if m is None:  # a propagate_to() call: its split is part of the history
                continue
            r = self._apply(m)
            if sq == seq:
                result = r
        self._advance(t_end, split=True)
        self.late_replayed += 1
        return result._replace(late=True)

    def propagate_to(self, t: float) -> None:
        """Advance the filter (nominal state and covariance) to exactly ``t``.

        Not needed before :meth:`update` (which propagates by itself) nor for outputs
        (:meth:`estimate_at` does not change the filter); measurements older than ``t`` that
        arrive afterwards are late and re-propagated, this call's split included.

        Parameters
        ----------
        t : float
            s, ≥ :attr:`t` and within the buffered IMU samples.
        """
        t = float(t)
        if self._cur is None:
            self._start()
        if t < self._t - _TIME_EPS:
            raise ValueError(f"t: {t} s is before the filter time {self._t} s")
        self._advance(t, split=True)
        self._flush()
        self._log.append((t, self._seq, None))
        self._seq += 1

    # ---------------------------------------------------------------------------- outputs

    @property
    def t(self) -> float:
        """Time the filter has reached, s."""
        return self._t

    def estimate_at(self, t: float) -> tuple[NavState, np.ndarray]:
        """Nominal state and error covariance at ``t`` (≥ the filter time).

        Whole IMU intervals up to ``t`` are committed (exactly as any later update would
        do them); the last partial interval and covariance step are computed on copies, so
        asking for outputs never changes the filter's results.

        Parameters
        ----------
        t : float
            s.

        Returns
        -------
        state : NavState
        P : ndarray, shape (n, n)
        """
        t = float(t)
        if self._cur is None:
            self._start()
        if t < self._t - _TIME_EPS:
            raise ValueError(f"t: {t} s is before the filter time {self._t} s")
        self._advance(t, split=False)
        x, acc, cur = self._x, self._acc, self._cur
        if t > cur[0] + _TIME_EPS:
            if self._imu[-1][0] < t - _TIME_EPS:
                raise ValueError(f"t: {t} s is after the last buffered IMU sample")
            x, acc = x[:], acc[:]
            s = self._imu[self._i - self._imu_base]
            r = (t - cur[0]) / (s[0] - cur[0])
            si = (t, *(cur[k] + r * (s[k] - cur[k]) for k in range(1, 7)))
            _step(x, cur, si, self._bias, self._kern, acc)
        P = self._ekf.P
        clock = list(self._clock)
        if acc[0] > 0.0:
            P = self._propagate_P(P, acc)
            clock[0] += clock[1] * acc[0]
        state = NavState._trusted(x, self._bias, clock)
        return state, 0.5 * (P + P.T)

    @property
    def state(self) -> NavState:
        """Nominal state at :attr:`t`."""
        return self.estimate_at(self._t)[0]

    @property
    def P(self) -> np.ndarray:
        """Error covariance at :attr:`t`, shape (n, n) (a copy)."""
        return self.estimate_at(self._t)[1]

    def _block_values(self) -> dict[str, np.ndarray]:
        lay, xb, k0 = self.layout, self._xb, self.layout.blocks_start
        return {b.name: xb[lay.block(b.name).start - k0:lay.block(b.name).stop - k0] for b in lay.blocks}

    @property
    def blocks(self) -> dict[str, np.ndarray]:
        """Nominal values of the Gauss–Markov blocks at :attr:`t` (name → shape (size,), copies);
        empty without blocks."""
        if self._xb is None:
            return {}
        return {k: v.copy() for k, v in self._block_values().items()}

    @property
    def counts(self) -> dict[str, dict[str, int]]:
        """Used/rejected counts per ``kind`` and per ``kind:tag``."""
        return {k: {"used": v[0], "rejected": v[1]} for k, v in sorted(self._counts.items())}

    @property
    def nis_log(self) -> list[NisRecord]:
        """Every gated update, in processing order (a copy)."""
        return list(self._nis)

    # ------------------------------------------------------------------------ offline run

    def run(self, t_out: Sequence[float], measurements: Sequence,
            arrival_t: Sequence[float] | None = None) -> Estimates:
        """Process measurements (delivered at ``arrival_t``) and report at ``t_out``.

        The IMU must already be buffered. Measurements are fed in arrival order (stable);
        at each output time, every measurement that has arrived by then has been fed, so the
        outputs are what a real-time filter would have known. Measurements after the last
        IMU sample are skipped and counted in ``too_late`` under ``"beyond_imu"``.

        Parameters
        ----------
        t_out : array_like, shape (M,)
            Increasing output times, s, within the IMU span.
        measurements : sequence of measurements
        arrival_t : array_like, shape (len(measurements),), optional
            Arrival times, s; default: each measurement's own ``t`` (on time).

        Returns
        -------
        Estimates
        """
        t_out = np.asarray(t_out, dtype=float)
        if t_out.ndim != 1 or np.any(np.diff(t_out) < 0.0):
            raise ValueError("t_out: expected an increasing 1-D array")
        meas = list(measurements)
        arr = (np.array([m.t for m in meas], dtype=float) if arrival_t is None
               else np.asarray(arrival_t, dtype=float))
        if arr.shape != (len(meas),):
            raise ValueError(f"arrival_t: expected shape ({len(meas)},), got {arr.shape}")
        if not self._imu:
            raise ValueError("imu: no IMU samples buffered")
        t_last = self._imu[-1][0]
        order = np.argsort(arr, kind="stable")
        M, n = t_out.size, self.layout.dim
        out = {k: np.empty((M, d)) for k, d in
               (("p_n", 3), ("v_n", 3), ("q_nb", 4), ("b_g", 3), ("b_a", 3), ("clock", 2))}
        Ps = np.empty((M, n, n))
        j = 0
        for k, to in enumerate(t_out):
            while j < len(order) and arr[order[j]] <= to:
                m = meas[order[j]]
                j += 1
                if m.t > t_last + _TIME_EPS:
                    self.too_late["beyond_imu"] = self.too_late.get("beyond_imu", 0) + 1
                    continue
                self.update(m)
            st, P = self.estimate_at(to)
            out["p_n"][k], out["v_n"][k], out["q_nb"][k] = st.p_n, st.v_n, st.q_nb
            out["b_g"][k], out["b_a"][k] = st.b_g, st.b_a
            out["clock"][k] = (st.clock_bias_m, st.clock_drift_mps)
            Ps[k] = P
        return Estimates(t=t_out.copy(), P=Ps, **out)
