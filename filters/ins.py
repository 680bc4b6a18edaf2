"""Strapdown inertial mechanization in a fixed, earth-fixed local NED tangent frame.

The navigation frame ``n`` is the North-East-Down tangent frame anchored at the flight's origin.
It is *fixed to the earth* (it rotates with the earth at ``w_ie_n``) and it does *not* follow the
vehicle, so there is no transport rate: ``w_en_n = 0`` and ``w_in_n = w_ie_n`` (constant, given
the origin's latitude). Gravity is the constant plumb-bob vector ``g_n`` at the origin
(gravitation plus centrifugal). The sensor model, which the simulator uses too, is

- gyroscope: ``w_ib_b = w_nb_b + C_bn @ w_ie_n`` (+ bias + noise),
- accelerometer: ``f_b = C_bn @ (a_n + 2 w_ie_n × v_n - g_n)`` (+ bias + noise),

with ``a_n = dv_n/dt`` the acceleration relative to ``n``. The kinematics are
``dC_nb/dt = C_nb [w_ib_b×] - [w_ie_n×] C_nb`` and
``dv_n/dt = C_nb f_b - 2 w_ie_n × v_n + g_n``. Over a flight of a few km this fixed frame is
exact; the constant gravity neglects the change of gravity with height and with the horizontal
distance from the origin (mGal-level over a UAV flight, matched by the simulator).

Integration scheme (second order, for 100–400 Hz samples taken at instants ``t_k``):

- attitude: ``C_{k+1} = exp(-[w_ie_n×] dt) C_k exp([φ×])`` with the rotation vector
  ``φ = (ŵ_k + ŵ_{k+1})/2 dt + dt²/12 ŵ_k × ŵ_{k+1}`` of the bias-corrected rates (the cross
  term is the coning correction for a linearly varying rate; it vanishes for one sample);
  the left and right factors commute, so a constant body rate is integrated exactly;
- velocity: trapezoid rule on the rotated specific force ``(C_k f̂_k + C_{k+1} f̂_{k+1})/2``,
  the Coriolis term evaluated at the predicted mid-interval velocity;
- position: trapezoid rule on the velocity.

The hot loop works on plain Python floats (a 19-float list: ``p, v, q, C``): for 3-vectors this
is several times faster than small numpy arrays, and the filter calls it ~36 000 times for a
6-min flight at 100 Hz. The public functions wrap it with validated :class:`NavState` objects.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from filters import so3

__all__ = ["Environment", "NavState", "propagate", "integrate"]


def _as_vec(name: str, value, n: int) -> np.ndarray:
    arr = np.array(value, dtype=float)  # a copy: never alias the caller's array
    if arr.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: contains NaN or inf")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)  # arrays: compare fields explicitly
class Environment:
    """Constant earth model of the fixed NED frame.

    Parameters
    ----------
    g_n : array_like, shape (3,)
        Plumb-bob gravity at the origin (gravitation + centrifugal), NED, m/s²
        (``[0, 0, +9.8]`` roughly: down is positive).
    w_ie_n : array_like, shape (3,)
        Earth rotation rate in ``n``, rad/s: ``Ω [cos φ, 0, -sin φ]`` at latitude φ.
        Zero for a non-rotating (flat, inertial) earth.
    """

    g_n: np.ndarray
    w_ie_n: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "g_n", _as_vec("g_n", self.g_n, 3))
        object.__setattr__(self, "w_ie_n", _as_vec("w_ie_n", self.w_ie_n, 3))
        if np.linalg.norm(self.w_ie_n) > 1e-3:
            raise ValueError(
                f"w_ie_n: |w_ie_n| = {np.linalg.norm(self.w_ie_n):.3g} rad/s is not an earth "
                "rate (7.29e-5 rad/s); degrees or rad/h passed?"
            )

    @cached_property
    def _kernel(self) -> tuple[float, ...]:
        """``(gx, gy, gz, wx, wy, wz, |w|, ux, uy, uz)`` floats for the hot loop."""
        w = self.w_ie_n
        om = float(np.linalg.norm(w))
        u = w / om if om > 0.0 else np.zeros(3)
        return (*map(float, self.g_n), *map(float, w), om, *map(float, u))


@dataclass(frozen=True, eq=False)  # arrays: compare fields explicitly
class NavState:
    """Nominal navigation state (immutable).

    Parameters
    ----------
    p_n : array_like, shape (3,)
        Position of the body (IMU) origin in ``n``, m.
    v_n : array_like, shape (3,)
        Velocity relative to the earth, in ``n``, m/s.
    q_nb : array_like, shape (4,)
        Attitude, Hamilton quaternion (w, x, y, z) of ``C_nb``; normalised on construction.
    b_g : array_like, shape (3,), optional
        Gyroscope bias, rad/s (measured = true + bias).
    b_a : array_like, shape (3,), optional
        Accelerometer bias, m/s².
    clock_bias_m : float, optional
        Receiver clock bias times c, m (used only by layouts with clock states).
    clock_drift_mps : float, optional
        Receiver clock drift times c, m/s.
    """

    p_n: np.ndarray
    v_n: np.ndarray
    q_nb: np.ndarray
    b_g: np.ndarray = field(default_factory=lambda: np.zeros(3))
    b_a: np.ndarray = field(default_factory=lambda: np.zeros(3))
    clock_bias_m: float = 0.0
    clock_drift_mps: float = 0.0

    def __post_init__(self) -> None:
        for name in ("p_n", "v_n", "b_g", "b_a"):
            object.__setattr__(self, name, _as_vec(name, getattr(self, name), 3))
        q = np.array(self.q_nb, dtype=float)
        if q.shape != (4,):
            raise ValueError(f"q_nb: expected shape (4,), got {q.shape}")
        n = np.linalg.norm(q)
        if not np.isfinite(n) or n < 1e-9:
            raise ValueError("q_nb: zero or non-finite quaternion")
        q = q / n
        q.setflags(write=False)
        object.__setattr__(self, "q_nb", q)
        for name in ("clock_bias_m", "clock_drift_mps"):
            value = float(getattr(self, name))
            if not math.isfinite(value):
                raise ValueError(f"{name}: not a finite number")
            object.__setattr__(self, name, value)

    @classmethod
    def _trusted(cls, x: list, bias, clock) -> NavState:
        """Build from the hot loop's float list without re-validating (internal, ~10× faster).

        ``x[0:10]`` = p, v, q (unit), ``x[10:19]`` = its DCM; ``bias`` = 6 floats.
        """
        self = object.__new__(cls)
        arrays = {"p_n": x[0:3], "v_n": x[3:6], "q_nb": x[6:10], "b_g": bias[0:3],
                  "b_a": bias[3:6]}
        for name, value in arrays.items():
            arr = np.array(value, dtype=float)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "clock_bias_m", float(clock[0]))
        object.__setattr__(self, "clock_drift_mps", float(clock[1]))
        if len(x) >= 19:
            C = np.array(x[10:19], dtype=float).reshape(3, 3)
            C.setflags(write=False)
            self.__dict__["C_nb"] = C  # seeds the cached_property
        return self

    @cached_property
    def C_nb(self) -> np.ndarray:
        """DCM body→NED, shape (3, 3)."""
        C = so3.quat_to_dcm(self.q_nb)
        C.setflags(write=False)
        return C

    @property
    def euler(self) -> np.ndarray:
        """``(roll, pitch, yaw)``, rad, shape (3,)."""
        return so3.quat_to_euler(self.q_nb)

    @classmethod
    def from_dcm(cls, p_n, v_n, C_nb, **kwargs) -> NavState:
        """Build from a DCM ``C_nb`` instead of a quaternion (other fields as keywords)."""
        return cls(p_n=p_n, v_n=v_n, q_nb=so3.dcm_to_quat(so3.normalize_dcm(C_nb)), **kwargs)

    def replace(self, **changes) -> NavState:
        """Copy with some fields changed (validated again)."""
        kw = {k: getattr(self, k) for k in (
            "p_n", "v_n", "q_nb", "b_g", "b_a", "clock_bias_m", "clock_drift_mps")}
        kw.update(changes)
        return NavState(**kw)


# ---------------------------------------------------------------------------------------------
# Hot loop on floats.  x = [px, py, pz, vx, vy, vz, qw, qx, qy, qz, C00, C01, ..., C22]
# (C is the DCM of q, cached because step k+1 needs C_k again).  A sample is a tuple
# (t, wx, wy, wz, fx, fy, fz) of raw IMU values.


def _dcm_into(x: list) -> None:
    w, a, b, c = x[6], x[7], x[8], x[9]
    x[10] = 1.0 - 2.0 * (b * b + c * c)
    x[11] = 2.0 * (a * b - w * c)
    x[12] = 2.0 * (a * c + w * b)
    x[13] = 2.0 * (a * b + w * c)
    x[14] = 1.0 - 2.0 * (a * a + c * c)
    x[15] = 2.0 * (b * c - w * a)
    x[16] = 2.0 * (a * c - w * b)
    x[17] = 2.0 * (b * c + w * a)
    x[18] = 1.0 - 2.0 * (a * a + b * b)


def _x_from_state(state: NavState) -> list:
    x = [*map(float, state.p_n), *map(float, state.v_n), *map(float, state.q_nb)] + [0.0] * 9
    _dcm_into(x)
    return x


def _state_from_x(x: list, b_g, b_a, clock=(0.0, 0.0)) -> NavState:
    return NavState(p_n=x[0:3], v_n=x[3:6], q_nb=x[6:10], b_g=b_g, b_a=b_a,
                    clock_bias_m=clock[0], clock_drift_mps=clock[1])


def _step(x: list, s0: tuple, s1: tuple, bias: tuple, env: tuple, acc: list | None) -> None:
    """Advance ``x`` (in place) from sample ``s0`` to ``s1``; optionally accumulate ``acc``.

    ``bias = (bgx, bgy, bgz, bax, bay, baz)``; ``env`` is ``Environment._kernel``;
    ``acc = [T, ∫C_nb dt (9 values, row-major), ∫f_n dt (3)]`` feeds the covariance step.
    """
    dt = s1[0] - s0[0]
    # bias-corrected rates at both ends
    a0x, a0y, a0z = s0[1] - bias[0], s0[2] - bias[1], s0[3] - bias[2]
    a1x, a1y, a1z = s1[1] - bias[0], s1[2] - bias[1], s1[3] - bias[2]
    h = 0.5 * dt
    k = dt * dt / 12.0
    px = h * (a0x + a1x) + k * (a0y * a1z - a0z * a1y)
    py = h * (a0y + a1y) + k * (a0z * a1x - a0x * a1z)
    pz = h * (a0z + a1z) + k * (a0x * a1y - a0y * a1x)
    th2 = px * px + py * py + pz * pz
    if th2 < 1e-12:  # series to θ², error O(θ⁴) < 1e-24
        cw = 1.0 - th2 / 8.0
        sk = 0.5 - th2 / 48.0
    else:
        th = math.sqrt(th2)
        cw = math.cos(0.5 * th)
        sk = math.sin(0.5 * th) / th
    dx, dy, dz = sk * px, sk * py, sk * pz
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    # body increment on the right: q ⊗ dq
    rw = qw * cw - qx * dx - qy * dy - qz * dz
    rx = qw * dx + qx * cw + qy * dz - qz * dy
    ry = qw * dy - qx * dz + qy * cw + qz * dx
    rz = qw * dz + qx * dy - qy * dx + qz * cw
    # earth rotation on the left: exp(-w_ie dt) ⊗ r
    half = 0.5 * env[6] * dt
    if half != 0.0:
        ew = math.cos(half)
        es = -math.sin(half)
        ex, ey, ez = es * env[7], es * env[8], es * env[9]
        qw = ew * rw - ex * rx - ey * ry - ez * rz
        qx = ew * rx + ex * rw + ey * rz - ez * ry
        qy = ew * ry - ex * rz + ey * rw + ez * rx
        qz = ew * rz + ex * ry - ey * rx + ez * rw
    else:
        qw, qx, qy, qz = rw, rx, ry, rz
    n = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    # specific force in n at the start, with the old DCM
    f0x, f0y, f0z = s0[4] - bias[3], s0[5] - bias[4], s0[6] - bias[5]
    c00, c01, c02, c10, c11, c12, c20, c21, c22 = x[10:19]
    g0x = c00 * f0x + c01 * f0y + c02 * f0z
    g0y = c10 * f0x + c11 * f0y + c12 * f0z
    g0z = c20 * f0x + c21 * f0y + c22 * f0z
    x[6], x[7], x[8], x[9] = qw * n, qx * n, qy * n, qz * n
    _dcm_into(x)
    d00, d01, d02, d10, d11, d12, d20, d21, d22 = x[10:19]
    f1x, f1y, f1z = s1[4] - bias[3], s1[5] - bias[4], s1[6] - bias[5]
    fx = 0.5 * (g0x + d00 * f1x + d01 * f1y + d02 * f1z)
    fy = 0.5 * (g0y + d10 * f1x + d11 * f1y + d12 * f1z)
    fz = 0.5 * (g0z + d20 * f1x + d21 * f1y + d22 * f1z)
    wx, wy, wz = env[3], env[4], env[5]
    vx, vy, vz = x[3], x[4], x[5]
    ax, ay, az = fx + env[0], fy + env[1], fz + env[2]
    # Coriolis at the predicted mid-interval velocity (second order)
    mx = vx + h * (ax - 2.0 * (wy * vz - wz * vy))
    my = vy + h * (ay - 2.0 * (wz * vx - wx * vz))
    mz = vz + h * (az - 2.0 * (wx * vy - wy * vx))
    nvx = vx + dt * (ax - 2.0 * (wy * mz - wz * my))
    nvy = vy + dt * (ay - 2.0 * (wz * mx - wx * mz))
    nvz = vz + dt * (az - 2.0 * (wx * my - wy * mx))
    x[0] += h * (vx + nvx)
    x[1] += h * (vy + nvy)
    x[2] += h * (vz + nvz)
    x[3], x[4], x[5] = nvx, nvy, nvz
    if acc is not None:
        acc[0] += dt
        acc[1] += h * (c00 + d00)
        acc[2] += h * (c01 + d01)
        acc[3] += h * (c02 + d02)
        acc[4] += h * (c10 + d10)
        acc[5] += h * (c11 + d11)
        acc[6] += h * (c12 + d12)
        acc[7] += h * (c20 + d20)
        acc[8] += h * (c21 + d21)
        acc[9] += h * (c22 + d22)
        acc[10] += dt * fx
        acc[11] += dt * fy
        acc[12] += dt * fz


def _sample(t: float, w_b, f_b) -> tuple:
    return (float(t), float(w_b[0]), float(w_b[1]), float(w_b[2]),
            float(f_b[0]), float(f_b[1]), float(f_b[2]))


def propagate(state: NavState, w_b, f_b, dt: float, env: Environment,
              w_b_next=None, f_b_next=None) -> NavState:
    """Propagate the nominal state over one IMU interval.

    Parameters
    ----------
    state : NavState
        State at the start of the interval (its biases correct the samples).
    w_b, f_b : array_like, shape (3,)
        Raw gyroscope (rad/s) and accelerometer (m/s²) sample at the start of the interval.
    dt : float
        Interval, s (> 0).
    env : Environment
    w_b_next, f_b_next : array_like, shape (3,), optional
        Samples at the end of the interval; when given, the rates and forces are treated as
        varying linearly over it (trapezoid + coning term), otherwise as constant.

    Returns
    -------
    NavState
        State at the end of the interval (biases unchanged, clock bias advanced by its drift).
    """
    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt: must be a positive finite number, got {dt}")
    w0 = _as_vec("w_b", w_b, 3)
    f0 = _as_vec("f_b", f_b, 3)
    w1 = w0 if w_b_next is None else _as_vec("w_b_next", w_b_next, 3)
    f1 = f0 if f_b_next is None else _as_vec("f_b_next", f_b_next, 3)
    x = _x_from_state(state)
    bias = (*map(float, state.b_g), *map(float, state.b_a))
    _step(x, _sample(0.0, w0, f0), _sample(dt, w1, f1), bias, env._kernel, None)
    clock = (state.clock_bias_m + state.clock_drift_mps * dt, state.clock_drift_mps)
    return _state_from_x(x, state.b_g, state.b_a, clock)


def integrate(state: NavState, t, w_b, f_b, env: Environment, return_all: bool = False):
    """Integrate a block of IMU samples (pure inertial navigation, biases held constant,
    clock bias advanced by its drift).

    Parameters
    ----------
    state : NavState
        State at ``t[0]``.
    t : array_like, shape (N,)
        Sample times, s, strictly increasing.
    w_b, f_b : array_like, shape (N, 3)
        Raw gyroscope (rad/s) and accelerometer (m/s²) samples.
    env : Environment
    return_all : bool
        Also return the states at every sample.

    Returns
    -------
    NavState
        State at ``t[-1]``.
    tuple of ndarray, only if ``return_all``
        ``(p_n (N, 3), v_n (N, 3), q_nb (N, 4))``.
    """
    t = np.asarray(t, dtype=float)
    w_b = np.asarray(w_b, dtype=float)
    f_b = np.asarray(f_b, dtype=float)
    if t.ndim != 1 or t.size < 1:
        raise ValueError("t: expected a non-empty 1-D array")
    if w_b.shape != (t.size, 3):
        raise ValueError(f"w_b: expected shape ({t.size}, 3), got {w_b.shape}")
    if f_b.shape != (t.size, 3):
        raise ValueError(f"f_b: expected shape ({t.size}, 3), got {f_b.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(w_b)) and np.all(np.isfinite(f_b))):
        raise ValueError("t, w_b, f_b: contain NaN or inf")
    if np.any(np.diff(t) <= 0.0):
        raise ValueError("t: sample times must be strictly increasing")
    samples = np.column_stack([t, w_b, f_b]).tolist()
    x = _x_from_state(state)
    bias = (*map(float, state.b_g), *map(float, state.b_a))
    kern = env._kernel
    out = np.empty((t.size, 10)) if return_all else None
    if return_all:
        out[0] = x[:10]
    for i in range(1, t.size):
        _step(x, samples[i - 1], samples[i], bias, kern, None)
        if return_all:
            out[i] = x[:10]
    span = float(t[-1] - t[0])
    clock = (state.clock_bias_m + state.clock_drift_mps * span, state.clock_drift_mps)
    final = _state_from_x(x, state.b_g, state.b_a, clock)
    if return_all:
        return final, (out[:, 0:3], out[:, 3:6], out[:, 6:10])
    return final
