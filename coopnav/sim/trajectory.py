"""Smooth, dynamically consistent multirotor trajectories.

A trajectory is built from quintic splines, so position has continuous derivatives up to the
fourth order; the attitude follows from the thrust direction and a commanded yaw (a multirotor
can only produce specific force along its body −z axis), and the angular rate is the exact
derivative of that attitude. Because every quantity comes from the same analytic functions,
integrating the ideal IMU (:func:`ideal_imu`) with the strapdown mechanization of
``filters.ins`` reproduces the trajectory up to the integration scheme's error.

Frames: ``n`` is the flight's fixed NED tangent frame (rotating with the earth), ``b`` the body
(forward-right-down). ``C_nb`` maps body to NED.

The trajectory generators are deliberately simple building blocks:

- :func:`smooth_random` — a quintic spline through i.i.d. Gaussian knots: a smooth stationary
  random process with a chosen standard deviation and correlation time (the knot spacing).
- :func:`turn_profile` — yaw offsets of commanded 360° turns with a smooth (quintic
  smoothstep) angle profile.
- :class:`Trajectory` — evaluates p, v, a, C_nb, w_nb_b at any time.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import BSpline, make_interp_spline

from filters import so3

__all__ = [
    "smooth_random",
    "constant_spline",
    "turn_profile",
    "TurnSchedule",
    "Trajectory",
    "TrajectorySample",
    "attitude_from_thrust",
    "ideal_imu",
    "SumSpline",
]

#: half-step (s) of the central rotation difference used for the angular rate
_RATE_H = 1e-3


def smooth_random(
    rng: np.random.Generator,
    t0: float,
    t1: float,
    knot_dt: float,
    sigma: float | np.ndarray,
    mean: float | np.ndarray = 0.0,
    dim: int = 1,
    lower: float | None = None,
    upper: float | None = None,
    exact: bool = False,
) -> BSpline:
    """Quintic interpolating spline through Gaussian knots: a smooth random process.

    Parameters
    ----------
    rng : numpy.random.Generator
    t0, t1 : float
        Time span to cover, s (the spline is defined a few knots beyond it).
    knot_dt : float
        Knot spacing, s: roughly the correlation time of the process.
    sigma, mean : float or array of shape (dim,)
        Standard deviation and mean of the knot values.
    dim : int
        Dimension of the process.
    lower, upper : float, optional
        Knot values outside are redrawn (truncated normal), keeping the process in range.
    exact : bool
        Rescale the knots inside ``[t0, t1]`` to have exactly the sample mean ``mean`` and
        standard deviation ``sigma`` (then clip to the bounds): a scenario can prescribe the
        statistics of a flight (e.g. the range statistics of the paper's Table 2) instead of
        only their expectation, which otherwise varies by several percent from seed to seed.

    Returns
    -------
    scipy.interpolate.BSpline
        Callable ``f(t)`` → shape ``(..., dim)`` (or ``(...)`` when ``dim == 1``);
        ``f.derivative(k)`` gives derivatives.
    """
    if not knot_dt > 0:
        raise ValueError(f"knot_dt: {knot_dt} must be > 0")
    if not t1 > t0:
        raise ValueError(f"time span [{t0}, {t1}] is empty")
    n = int(np.ceil((t1 - t0) / knot_dt)) + 7
    tk = t0 - 3 * knot_dt + knot_dt * np.arange(n)
    sigma = np.broadcast_to(np.asarray(sigma, float), (dim,))
    mean = np.broadcast_to(np.asarray(mean, float), (dim,))
    vals = mean + sigma * rng.standard_normal((n, dim))
    if lower is not None or upper is not None:
        lo = -np.inf if lower is None else lower
        hi = np.inf if upper is None else upper
        for _ in range(100):
            bad = (vals < lo) | (vals > hi)
            if not bad.any():
                break
            vals[bad] = (mean + sigma * rng.standard_normal((n, dim)))[bad]
        vals = np.clip(vals, lo, hi)
    if exact:
        inside = (tk >= t0) & (tk <= t1)
        if inside.sum() >= 3:
            m, sd = vals[inside].mean(axis=0), vals[inside].std(axis=0)
            vals = mean + (vals - m) * np.where(sd > 0, sigma / np.where(sd > 0, sd, 1.0), 0.0)
            vals = np.clip(vals, -np.inf if lower is None else lower, np.inf if upper is None else upper)
    if dim == 1:
        vals = vals[:, 0]
    return make_interp_spline(tk, vals, k=5)


def constant_spline(t0: float, t1: float, value: Sequence[float] | float) -> BSpline:
    """A spline equal to ``value`` on ``[t0, t1]`` (zero derivatives), same interface."""
    value = np.asarray(value, float)
    tk = np.linspace(t0 - 10.0, t1 + 10.0, 8)
    vals = np.broadcast_to(value, (8,) + value.shape).copy()
    return make_interp_spline(tk, vals, k=5)


def _smoothstep5(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quintic smoothstep 0→1 on [0, 1] and its first two derivatives (C² at both ends)."""
    x = np.clip(x, 0.0, 1.0)
    s = x**3 * (10 - 15 * x + 6 * x**2)
    ds = 30 * x**2 * (1 - x) ** 2
    dds = 60 * x * (1 - x) * (1 - 2 * x)
    return s, ds, dds


@dataclass(frozen=True)
class TurnSchedule:
    """Commanded 360° yaw turns.

    Parameters
    ----------
    start_s : array, shape (K,)
        Start time of each turn, s.
    duration_s : array, shape (K,)
        Duration of each turn, s.
    direction : array, shape (K,)
        +1 (clockwise seen from above, yaw increasing) or −1.
    """

    start_s: np.ndarray
    duration_s: np.ndarray
    direction: np.ndarray

    def __post_init__(self) -> None:
        s, d, r = (np.atleast_1d(np.asarray(a, float)) for a in (self.start_s, self.duration_s, self.direction))
        if not (s.shape == d.shape == r.shape):
            raise ValueError("turns: start_s, duration_s and direction must have the same length")
        if np.any(d <= 0):
            raise ValueError("turns.duration_s: must be > 0")
        if np.any(np.abs(np.abs(r) - 1) > 0):
            raise ValueError("turns.direction: must be +1 or -1")
        order = np.argsort(s)
        object.__setattr__(self, "start_s", s[order])
        object.__setattr__(self, "duration_s", d[order])
        object.__setattr__(self, "direction", r[order])

    @property
    def count(self) -> int:
        """Number of 360° turns."""
        return int(self.start_s.size)


def turn_profile(turns: TurnSchedule | None, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Yaw offset (rad) of the commanded turns at times ``t`` and its two time derivatives."""
    t = np.asarray(t, float)
    psi = np.zeros_like(t)
    dpsi = np.zeros_like(t)
    ddpsi = np.zeros_like(t)
    if turns is None:
        return psi, dpsi, ddpsi
    for t0, T, sgn in zip(turns.start_s, turns.duration_s, turns.direction):
        s, ds, dds = _smoothstep5((t - t0) / T)
        psi += sgn * 2 * np.pi * s
        dpsi += sgn * 2 * np.pi * ds / T
        ddpsi += sgn * 2 * np.pi * dds / T**2
    return psi, dpsi, ddpsi


def attitude_from_thrust(f_n: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Body attitude of a multirotor whose thrust produces the specific force ``f_n``.

    The body −z axis is aligned with the specific force (the rotors push along −z_b). The yaw
    is imposed as in differential-flatness multirotor control (Mellinger & Kumar 2011): with the
    horizontal heading vector ``x_c = (cos yaw, sin yaw, 0)``, ``y_b = z_b × x_c / |…|`` and
    ``x_b = y_b × z_b``. The body y axis is therefore horizontal, and the 3-2-1 Euler yaw of the
    result equals the commanded yaw only for zero roll (about 1° apart at 14° of tilt).

    Parameters
    ----------
    f_n : array, shape (N, 3)
        Specific force in NED, m/s² (≈ [0, 0, −g] in hover).
    yaw : array, shape (N,)
        Commanded yaw, rad.

    Returns
    -------
    ndarray, shape (N, 3, 3)
        ``C_nb``.
    """
    f_n = np.asarray(f_n, float)
    fn = np.linalg.norm(f_n, axis=-1, keepdims=True)
    if np.any(fn < 1.0):
        raise ValueError("trajectory: specific force below 1 m/s^2 (free fall): not flyable by a multirotor")
    z_b = -f_n / fn
    x_c = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], axis=-1)
    y_b = np.cross(z_b, x_c)
    y_b /= np.linalg.norm(y_b, axis=-1, keepdims=True)
    x_b = np.cross(y_b, z_b)
    return np.stack([x_b, y_b, z_b], axis=-1)


@dataclass(frozen=True)
class TrajectorySample:
    """Truth of one vehicle at a set of times (all arrays share the leading dimension N).

    Attributes
    ----------
    t : (N,) s
    p_n, v_n, a_n : (N, 3) m, m/s, m/s² — position, velocity, acceleration w.r.t. the earth
    C_nb : (N, 3, 3)
    w_nb_b : (N, 3) rad/s — body rate relative to the NED frame, in body axes
    """

    t: np.ndarray
    p_n: np.ndarray
    v_n: np.ndarray
    a_n: np.ndarray
    C_nb: np.ndarray
    w_nb_b: np.ndarray

    @property
    def q_nb(self) -> np.ndarray:
        """Attitude quaternions (w, x, y, z), shape (N, 4)."""
        return so3.dcm_to_quat(self.C_nb)

    @property
    def euler(self) -> np.ndarray:
        """(roll, pitch, yaw) in rad, shape (N, 3)."""
        return so3.dcm_to_euler(self.C_nb)


class Trajectory:
    """Analytic trajectory of one multirotor.

    Parameters
    ----------
    position : callable
        ``position(t)`` → (N, 3) NED position, m; must offer ``.derivative(k)`` for k = 1, 2
        (a scipy BSpline or :class:`SumSpline`).
    yaw : callable
        ``yaw(t)`` → (N,) commanded yaw, rad (smooth; the commanded turns are included).
    g_n : array, shape (3,)
        Gravity in NED, m/s².
    t_end : float
        End of the valid time span, s (the start is 0).
    """

    def __init__(self, position, yaw: Callable[[np.ndarray], np.ndarray], g_n: np.ndarray, t_end: float):
        self._pos = position
        self._vel = position.derivative(1)
        self._acc = position.derivative(2)
        self._yaw = yaw
        self.g_n = np.asarray(g_n, float)
        self.t_end = float(t_end)

    def position(self, t: np.ndarray) -> np.ndarray:
        """NED position, m, shape (N, 3)."""
        return np.asarray(self._pos(np.asarray(t, float)), float)

    def velocity(self, t: np.ndarray) -> np.ndarray:
        """NED velocity, m/s, shape (N, 3)."""
        return np.asarray(self._vel(np.asarray(t, float)), float)

    def acceleration(self, t: np.ndarray) -> np.ndarray:
        """NED acceleration w.r.t. the earth, m/s², shape (N, 3)."""
        return np.asarray(self._acc(np.asarray(t, float)), float)

    def attitude(self, t: np.ndarray) -> np.ndarray:
        """``C_nb`` at times ``t``, shape (N, 3, 3)."""
        t = np.asarray(t, float)
        return attitude_from_thrust(self.acceleration(t) - self.g_n, self._yaw(t))

    def sample(self, t: np.ndarray) -> TrajectorySample:
        """Evaluate every truth quantity at times ``t`` (s), shape (N,)."""
        t = np.atleast_1d(np.asarray(t, float))
        C = self.attitude(t)
        # Central difference of the rotation on SO(3): O(h²) accurate, h = 1 ms, so the rate is
        # exact to ~1e-9 rad/s for the smooth splines used here.
        Cm = self.attitude(t - _RATE_H)
        Cp = self.attitude(t + _RATE_H)
        w_b = so3.log(np.swapaxes(Cm, -1, -2) @ Cp) / (2 * _RATE_H)
        # log(Cm^T Cp) is expressed in the body frame at t - h; rotate to t (second order).
        w_b = np.einsum("nji,njk,nk->ni", C, Cm, w_b)
        return TrajectorySample(
            t=t, p_n=self.position(t), v_n=self.velocity(t), a_n=self.acceleration(t), C_nb=C, w_nb_b=w_b
        )


class SumSpline:
    """Sum of spline-like callables (each with ``.derivative``), itself spline-like."""

    def __init__(self, *parts):
        self.parts = parts

    def __call__(self, t):
        return sum(np.asarray(p(t), float) for p in self.parts)

    def derivative(self, k: int = 1) -> SumSpline:
        return SumSpline(*(p.derivative(k) for p in self.parts))


def ideal_imu(sample: TrajectorySample, g_n: np.ndarray, w_ie_n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Error-free gyro and accelerometer outputs for a trajectory sample.

    The NED frame is earth-fixed, so the inertial rate adds the earth rate and the specific force
    adds the Coriolis term (the centrifugal term is inside the plumb-bob gravity ``g_n``):

    - ``w_ib_b = w_nb_b + C_bn w_ie_n``
    - ``f_b = C_bn (a_n + 2 w_ie_n × v_n − g_n)``

    This is exactly the model of ``filters.ins``; integrating these outputs reproduces the
    trajectory.

    Parameters
    ----------
    sample : TrajectorySample
    g_n : array, shape (3,), m/s²
    w_ie_n : array, shape (3,), rad/s

    Returns
    -------
    w_ib_b : ndarray, shape (N, 3), rad/s
    f_b : ndarray, shape (N, 3), m/s²
    """
    C_bn = np.swapaxes(sample.C_nb, -1, -2)
    w_ie_n = np.asarray(w_ie_n, float)
    w_ib_b = sample.w_nb_b + C_bn @ w_ie_n
    f_n = sample.a_n + 2.0 * np.cross(w_ie_n, sample.v_n) - np.asarray(g_n, float)
    f_b = np.einsum("nij,nj->ni", C_bn, f_n)
    if not (np.all(np.isfinite(w_ib_b)) and np.all(np.isfinite(f_b))):
        raise ValueError("ideal IMU: non-finite values (unflyable trajectory)")
    return w_ib_b, f_b
