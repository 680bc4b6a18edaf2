"""Navigation graph construction: keyframes, IMU preintegration, priors, measurement factors.

Keyframes
---------
:func:`keyframe_times` places keyframes at a sensor's epochs (camera exposures or GNSS epochs,
the caller chooses), starting at the initial time ``t0`` and filling gaps longer than
``max_gap_s`` with evenly spaced keyframes. Measurements at a keyframe time (within 1 µs) are
factors on its variables; the others sit on the keyframe before them through the IMU prediction
(:class:`filters.graph.factors.Anchor`).

IMU preintegration and the rotating NED frame
---------------------------------------------
``PreintegratedCombinedMeasurements`` + ``CombinedImuFactor`` between consecutive keyframes,
``PreintegrationCombinedParams`` with ``n_gravity = g_n`` (the plumb-bob gravity of
:class:`filters.ins.Environment`, NED, down positive) and the continuous noise densities and bias
random walks of ``sensor.yaml`` (Kalibr names; GTSAM's covariances are those densities squared).

Earth rate: the NED frame of :mod:`filters.ins` is fixed to the rotating earth, so the gyros
measure ``w_nb_b + C_bn w_ie_n`` and the velocity sees the Coriolis term ``−2 w_ie × v``. GTSAM
models exactly that when ``omegaCoriolis = w_ie_n`` is set: its prediction rotates the attitude
by ``−w_ie Δt`` in ``n`` and adds ``−2 w_ie × v_i Δt`` / ``−w_ie × v_i Δt²`` to velocity and
position (the velocity at the interval start: < 1e-4 m/s over 1 s for a UAV).
``use2ndOrderCoriolis`` stays false: its centrifugal term ``−w_ie × (w_ie × p)`` is already in
the plumb-bob ``g_n`` at the origin, and :mod:`filters.ins` (and the simulator) neglect its
change over the flight, as we do. Transport rate: none (the frame does not follow the vehicle).

Samples: GTSAM integrates each interval with constant rate and specific force expressed in the
body axes at the interval start, a first-order rule; :mod:`filters.ins` integrates the rotated
specific force with the trapezoid rule and the rotation with a coning term. To give the graph
the same IMU model as the EKF, each interval ``[t_i, t_i+1]`` is fed as
``ω = (ŵ_i + ŵ_i+1)/2 + Δt/12 ŵ_i × ŵ_i+1`` (the rotation vector of :mod:`filters.ins` over Δt)
and ``a = (f_i + Exp(ω̄ Δt) f_i+1)/2`` (the trapezoid of the two samples in the start axes).
Over 1 s of a turning flight GTSAM's prediction then agrees with :func:`filters.ins.integrate`
to < 0.2 mm/s and < 3 µrad (tested; 4 mm/s without the re-expression).

Priors
------
:meth:`NavGraph.priors` turns the EKF's initial state and error covariance (``P0`` of
:func:`coopnav.estimation.common.initial_state`, n-frame, layout order) into GTSAM priors on
``X(0)`` (6×6, attitude–position cross-covariance kept), ``V(0)``, ``B(0)`` and the clock:
the same initialisation as the EKF. Cross-covariances between different keys (none in the
EKF's ``P0`` except the son's position–attitude block, which sits inside ``X``) are refused.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, X
from gtsam.symbol_shorthand import V as VEL

from filters import so3
from filters.graph import factors as fac
from filters.measurements import (
    BaroAltitude,
    GnssPosition,
    GnssVelocity,
    LosMeasurement,
    LosToFather,
    MagHeading,
    Pseudorange,
)
from filters.models.doppler import PseudorangeRate

__all__ = ["keyframe_times", "ImuSeries", "GraphOptions", "NavGraph", "KeyframeEstimate"]

_EPS = 1e-6  # s: a measurement this close to a keyframe is at the keyframe


def keyframe_times(t0: float, epochs, t_end: float, max_gap_s: float = 1.5) -> np.ndarray:
    """Keyframe times: ``t0``, then the sensor epochs after it, gaps filled.

    Parameters
    ----------
    t0 : float
        Initial time (the priors' time), s.
    epochs : array_like, shape (N,)
        Sensor epochs (camera exposures or GNSS epochs), s, any order.
    t_end : float
        Last time covered (the IMU's end), s.
    max_gap_s : float
        Longest interval between keyframes, s; longer gaps (and the stretch after the last
        epoch) get evenly spaced keyframes.

    Returns
    -------
    ndarray, shape (K,)
        Strictly increasing, ``[0] == t0``, all ≤ ``t_end``.
    """
    if not (math.isfinite(max_gap_s) and max_gap_s > 0.0):
        raise ValueError(f"max_gap_s: must be > 0 s, got {max_gap_s!r}")
    if not (math.isfinite(t0) and math.isfinite(t_end) and t_end >= t0):
        raise ValueError(f"t0, t_end: need finite t0 <= t_end, got {t0!r}, {t_end!r}")
    ep = np.unique(np.asarray(epochs, dtype=float))
    ep = ep[(ep > t0 + 1e-3) & (ep <= t_end + 1e-9)]
    pts = [t0, *ep.tolist()]
    if t_end - pts[-1] > max_gap_s:
        pts.append(t_end)
    out = [pts[0]]
    for a, b in zip(pts[:-1], pts[1:]):
        n = int(math.ceil((b - a) / max_gap_s - 1e-9))
        out.extend(a + (b - a) * j / n for j in range(1, n + 1))
    return np.array(out)


@dataclass(frozen=True, eq=False)
class ImuSeries:
    """Raw IMU samples in body axes.

    Attributes
    ----------
    t : ndarray (N,)
        s, strictly increasing.
    w_b : ndarray (N, 3)
        Gyro, rad/s.
    f_b : ndarray (N, 3)
        Accelerometer, m/s².
    """

    t: np.ndarray
    w_b: np.ndarray
    f_b: np.ndarray

    def __post_init__(self) -> None:
        t = np.array(self.t, dtype=float)
        w = np.array(self.w_b, dtype=float)
        f = np.array(self.f_b, dtype=float)
        if t.ndim != 1 or t.size < 2 or w.shape != (t.size, 3) or f.shape != (t.size, 3):
            raise ValueError("imu: expected t (N,), w_b (N, 3), f_b (N, 3) with N >= 2")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(w)) and np.all(np.isfinite(f))):
            raise ValueError("imu: NaN or inf in the samples")
        if np.any(np.diff(t) <= 0.0):
            raise ValueError("imu: sample times must be strictly increasing")
        for name, a in (("t", t), ("w_b", w), ("f_b", f)):
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Linearly interpolated ``(w_b, f_b)`` at ``t`` (clamped to the span)."""
        i = int(np.clip(np.searchsorted(self.t, t), 1, self.t.size - 1))
        r = min(max((t - self.t[i - 1]) / (self.t[i] - self.t[i - 1]), 0.0), 1.0)
        return (self.w_b[i - 1] + r * (self.w_b[i] - self.w_b[i - 1]),
                self.f_b[i - 1] + r * (self.f_b[i] - self.f_b[i - 1]))

    def segment(self, t_a: float, t_b: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Samples from ``t_a`` to ``t_b`` with interpolated end points: ``(t, w_b, f_b)``."""
        if t_a < self.t[0] - 1e-9 or t_b > self.t[-1] + 1e-9:
            raise ValueError(f"t: [{t_a:.6f}, {t_b:.6f}] s is outside the IMU span "
                             f"[{self.t[0]:.6f}, {self.t[-1]:.6f}] s")
        i0 = int(np.searchsorted(self.t, t_a + 1e-9, side="left"))
        i1 = int(np.searchsorted(self.t, t_b - 1e-9, side="right"))
        wa, fa = self.sample(t_a)
        wb, fb = self.sample(t_b)
        t = np.concatenate([[t_a], self.t[i0:i1], [t_b]])
        w = np.vstack([wa, self.w_b[i0:i1], wb])
        f = np.vstack([fa, self.f_b[i0:i1], fb])
        keep = np.concatenate([[True], np.diff(t) > 1e-9])
        return t[keep], w[keep], f[keep]


def _effective_samples(t, w, f, b_g):
    """Per-interval rate and specific force that make GTSAM's first-order rule reproduce the
    trapezoid/coning integration of :mod:`filters.ins` (see the module docstring)."""
    dt = np.diff(t)
    w0, w1 = w[:-1], w[1:]
    wc0, wc1 = w0 - b_g, w1 - b_g
    phi = 0.5 * (wc0 + wc1) * dt[:, None] + (dt * dt / 12.0)[:, None] * np.cross(wc0, wc1)
    # GTSAM subtracts the bias from the rate it is given: give it phi/dt + b_g
    omega = phi / dt[:, None] + b_g
    f1_rot = np.einsum("nij,nj->ni", so3.exp(phi), f[1:])
    acc = 0.5 * (f[:-1] + f1_rot)
    return dt, acc, omega


@dataclass(frozen=True)
class GraphOptions:
    """Choices of the graph (shared by iSAM2 and the batch solver).

    Attributes
    ----------
    robust : {"huber", "cauchy", "none"}
        Kernel of the measurement factors the EKF gates.
    robust_prob : float
        The kernel's threshold is the ``√χ²`` quantile of this probability.
    gate_prob : float
        The EKF's gate: a factor whose final whitened χ² exceeds its quantile is counted as
        rejected (down-weighted by the kernel).
    integration_sigma : float
        GTSAM's integration noise density, m/√s (numerical regularisation; negligible).
    """

    robust: str = "huber"
    robust_prob: float = 0.99
    gate_prob: float = 0.999
    integration_sigma: float = 1e-4

    def __post_init__(self) -> None:
        if self.robust not in ("huber", "cauchy", "none"):
            raise ValueError(f"robust: expected 'huber', 'cauchy' or 'none', got {self.robust!r}")
        for name in ("robust_prob", "gate_prob"):
            v = getattr(self, name)
            if not 0.0 < v < 1.0:
                raise ValueError(f"{name}: must be in (0, 1), got {v!r}")
        if not (math.isfinite(self.integration_sigma) and self.integration_sigma > 0.0):
            raise ValueError(f"integration_sigma: must be > 0, got {self.integration_sigma!r}")


@dataclass(frozen=True, eq=False)
class KeyframeEstimate:
    """A keyframe's estimate.

    Attributes
    ----------
    k : int
    t : float
        s.
    R : ndarray (3, 3)
        ``C_nb``.
    p, v : ndarray (3,)
        ``p_n``, ``v_n``.
    bias : gtsam.imuBias.ConstantBias
    clock : tuple of float
        ``(bias s, drift s/s)``; zeros without clock.
    """

    k: int
    t: float
    R: np.ndarray
    p: np.ndarray
    v: np.ndarray
    bias: object
    clock: tuple = (0.0, 0.0)

    @property
    def as_tuple(self):
        return self.R, self.p, self.v, self.bias


class NavGraph:
    """Factory of the factors and initial values of one vehicle's navigation graph.

    Parameters
    ----------
    imu : ImuSeries
    env : filters.ins.Environment
    imu_noise : filters.errorstate.ImuNoise
    keyframes : array_like, shape (K,)
        Keyframe times (:func:`keyframe_times`), s.
    clock_noise : filters.errorstate.ClockNoise, optional
        Adds the clock variables ``C(k), D(k)`` and their dynamics (the son).
    ecef : filters.models.pseudorange.EcefOrigin, optional
        Needed for pseudoranges.
    options : GraphOptions
    """

    def __init__(self, imu: ImuSeries, env, imu_noise, keyframes, *, clock_noise=None, ecef=None,
                 options: GraphOptions = GraphOptions()) -> None:
        if not isinstance(imu, ImuSeries):
            raise ValueError("imu: expected an ImuSeries")
        kf = np.asarray(keyframes, dtype=float)
        if kf.ndim != 1 or kf.size < 1 or np.any(np.diff(kf) <= 0.0):
            raise ValueError("keyframes: expected a non-empty strictly increasing 1-D array")
        if kf[0] < imu.t[0] - 1e-9 or kf[-1] > imu.t[-1] + 1e-9:
            raise ValueError("keyframes: outside the IMU span")
        self.imu = imu
        self.env = env
        self.imu_noise = imu_noise
        self.keyframes = kf
        self.options = options
        self.clock_noise = clock_noise
        self.ecef = ecef
        self.has_clock = clock_noise is not None
        self.w_ie_n = np.array(env.w_ie_n, dtype=float)
        n = imu_noise
        p = gtsam.PreintegrationCombinedParams(np.array(env.g_n, dtype=float))
        p.setAccelerometerCovariance(np.eye(3) * n.accelerometer_noise_density**2)
        p.setGyroscopeCovariance(np.eye(3) * n.gyroscope_noise_density**2)
        p.setIntegrationCovariance(np.eye(3) * options.integration_sigma**2)
        # CombinedImuFactor models random-walk biases (Kalibr's model); a Gauss–Markov τ in
        # sensor.yaml is not represented (recorded by the caller)
        p.setBiasAccCovariance(np.eye(3) * max(n.accelerometer_random_walk, 1e-12) ** 2)
        p.setBiasOmegaCovariance(np.eye(3) * max(n.gyroscope_random_walk, 1e-12) ** 2)
        p.setOmegaCoriolis(self.w_ie_n)
        self.params = p
        q = gtsam.PreintegrationParams(np.array(env.g_n, dtype=float))
        q.setAccelerometerCovariance(np.eye(3) * n.accelerometer_noise_density**2)
        q.setGyroscopeCovariance(np.eye(3) * n.gyroscope_noise_density**2)
        q.setIntegrationCovariance(np.eye(3) * options.integration_sigma**2)
        q.setOmegaCoriolis(self.w_ie_n)
        self.params_short = q
        if self.has_clock:
            c2 = fac.C_LIGHT**2
            self._q_clock = (clock_noise.q_bias / c2, clock_noise.q_drift / c2)

    # ------------------------------------------------------------------------ preintegration

    def preintegrate(self, t_a: float, t_b: float, bias, combined: bool = True):
        """GTSAM preintegration of the IMU from ``t_a`` to ``t_b`` around ``bias``.

        Parameters
        ----------
        t_a, t_b : float
            s, ``t_a < t_b``, within the IMU span.
        bias : gtsam.imuBias.ConstantBias
            Linearisation point (``biasHat``).
        combined : bool
            ``PreintegratedCombinedMeasurements`` (IMU factors) or
            ``PreintegratedImuMeasurements`` (predictions to a measurement time).

        Returns
        -------
        gtsam.PreintegratedCombinedMeasurements or gtsam.PreintegratedImuMeasurements
        """
        if not t_b > t_a:
            raise ValueError(f"t_b: must be after t_a ({t_a!r}), got {t_b!r}")
        t, w, f = self.imu.segment(t_a, t_b)
        dt, acc, omega = _effective_samples(t, w, f, bias.gyroscope())
        pim = (gtsam.PreintegratedCombinedMeasurements(self.params, bias) if combined
               else gtsam.PreintegratedImuMeasurements(self.params_short, bias))
        integrate = pim.integrateMeasurement
        for a, o, d in zip(acc, omega, dt.tolist()):
            integrate(a, o, d)
        return pim

    def anchor(self, t: float, bias) -> fac.Anchor:
        """Where a measurement at ``t`` sits (keyframe at or before ``t``; preintegration from it
        around ``bias`` when it is not at the keyframe)."""
        kf = self.keyframes
        k = bisect.bisect_right(kf.tolist(), t + _EPS) - 1
        if k < 0:
            raise ValueError(f"t: {t:.6f} s is before the first keyframe {kf[0]:.6f} s")
        tau = t - kf[k]
        if tau <= _EPS:
            return fac.Anchor(k, 0.0, None)
        return fac.Anchor(k, tau, self.preintegrate(kf[k], t, bias, combined=False))

    def keyframe_of(self, t: float) -> int:
        """Index of the keyframe a measurement at ``t`` is attached to."""
        return bisect.bisect_right(self.keyframes.tolist(), t + _EPS) - 1

    # ------------------------------------------------------------------------------ factors

    def priors(self, state0, P0, layout) -> tuple[list, gtsam.Values]:
        """Prior factors and initial values of keyframe 0 from the EKF's initialisation.

        Parameters
        ----------
        state0 : filters.ins.NavState
            At ``keyframes[0]``.
        P0 : array_like, shape (n, n)
            Error covariance in the EKF's layout (n-frame, metres for the clock).
        layout : filters.errorstate.StateLayout

        Returns
        -------
        factors : list of gtsam.NonlinearFactor
        values : gtsam.Values
        """
        P0 = np.asarray(P0, dtype=float)
        if P0.shape != (layout.dim, layout.dim):
            raise ValueError(f"P0: expected shape ({layout.dim}, {layout.dim}), got {P0.shape}")
        if layout.has_clock != self.has_clock:
            raise ValueError("layout: clock states must match the graph's clock_noise")
        R = state0.C_nb
        blocks = {"x": np.r_[layout.att.start:layout.att.stop, layout.p.start:layout.p.stop],
                  "v": np.r_[layout.v.start:layout.v.stop],
                  "b": np.r_[layout.ba.start:layout.ba.stop, layout.bg.start:layout.bg.stop]}
        if self.has_clock:
            blocks["c"] = np.array([layout.index("clock_bias")])
            blocks["d"] = np.array([layout.index("clock_drift")])
        names = list(blocks)
        for i, a in enumerate(names):
            for b in names[i + 1:]:
                cross = P0[np.ix_(blocks[a], blocks[b])]
                scale = math.sqrt(float(np.max(np.diag(P0)[blocks[a]])) * float(np.max(np.diag(P0)[blocks[b]])))
                if np.max(np.abs(cross)) > 1e-9 * scale:
                    raise ValueError(f"P0: cross-covariance between the {a!r} and {b!r} blocks is not "
                                     "representable by separate GTSAM priors")
        T = np.zeros((6, 6))
        T[0:3, 0:3] = R.T  # ω_b = Rᵀ δθ_n
        T[3:6, 3:6] = R.T  # δp_b = Rᵀ δp_n
        Px = T @ P0[np.ix_(blocks["x"], blocks["x"])] @ T.T
        pose0 = gtsam.Pose3(gtsam.Rot3(R), np.asarray(state0.p_n, dtype=float))
        bias0 = gtsam.imuBias.ConstantBias(np.asarray(state0.b_a, dtype=float),
                                           np.asarray(state0.b_g, dtype=float))
        out = [
            gtsam.PriorFactorPose3(X(0), pose0, fac.gaussian(Px)),
            gtsam.PriorFactorVector(VEL(0), np.asarray(state0.v_n, dtype=float),
                                    fac.gaussian(P0[np.ix_(blocks["v"], blocks["v"])])),
            gtsam.PriorFactorConstantBias(B(0), bias0,
                                          fac.gaussian(P0[np.ix_(blocks["b"], blocks["b"])])),
        ]
        values = gtsam.Values()
        values.insert(X(0), pose0)
        values.insert(VEL(0), np.asarray(state0.v_n, dtype=float))
        values.insert(B(0), bias0)
        if self.has_clock:
            c = fac.C_LIGHT
            cb, cd = state0.clock_bias_m / c, state0.clock_drift_mps / c
            sb = math.sqrt(P0[blocks["c"][0], blocks["c"][0]]) / c
            sd = math.sqrt(P0[blocks["d"][0], blocks["d"][0]]) / c
            out.append(gtsam.PriorFactorDouble(fac.clock_key(0), cb, gtsam.noiseModel.Isotropic.Sigma(1, sb)))
            out.append(gtsam.PriorFactorDouble(fac.drift_key(0), cd, gtsam.noiseModel.Isotropic.Sigma(1, sd)))
            values.insert(fac.clock_key(0), cb)
            values.insert(fac.drift_key(0), cd)
        return out, values

    def imu_factor(self, k: int, est_prev: KeyframeEstimate):
        """``CombinedImuFactor`` from keyframe ``k − 1`` to ``k`` (+ the clock dynamics) and the
        initial values of keyframe ``k`` predicted from ``est_prev`` (keyframe ``k − 1``).

        Returns
        -------
        factors : list of gtsam.NonlinearFactor
        values : gtsam.Values
            Initial guesses of ``X(k), V(k), B(k)`` [, ``C(k), D(k)``].
        """
        if not 1 <= k < self.keyframes.size:
            raise ValueError(f"k: expected 1..{self.keyframes.size - 1}, got {k}")
        t0, t1 = self.keyframes[k - 1], self.keyframes[k]
        pim = self.preintegrate(t0, t1, est_prev.bias, combined=True)
        out = [gtsam.CombinedImuFactor(X(k - 1), VEL(k - 1), X(k), VEL(k), B(k - 1), B(k), pim)]
        nav = pim.predict(gtsam.NavState(gtsam.Rot3(est_prev.R), est_prev.p, est_prev.v), est_prev.bias)
        values = gtsam.Values()
        values.insert(X(k), gtsam.Pose3(nav.attitude(), nav.position()))
        values.insert(VEL(k), np.asarray(nav.velocity(), dtype=float))
        values.insert(B(k), est_prev.bias)
        if self.has_clock:
            dt = t1 - t0
            out.append(fac.clock_factor(k - 1, k, dt, *self._q_clock))
            cb, cd = est_prev.clock
            values.insert(fac.clock_key(k), cb + dt * cd)
            values.insert(fac.drift_key(k), cd)
        return out, values

    def measurement_factor(self, meas, est: KeyframeEstimate) -> fac.MeasurementFactor:
        """The factor of one measurement, anchored on its keyframe whose current estimate is
        ``est`` (linearisation point of the noise and of the preintegration to ``meas.t``).

        Raises
        ------
        ValueError
            Unknown measurement type, a pseudorange without clock/ecef, or a time before the
            first keyframe.
        """
        o = self.options
        kw = {"robust": o.robust, "prob": o.robust_prob}
        anchor = self.anchor(meas.t, est.bias)
        if anchor.k != est.k:
            raise ValueError(f"est: keyframe {est.k} given for a measurement on keyframe {anchor.k}")
        e = est.as_tuple
        if isinstance(meas, LosMeasurement):
            return fac.chief_los_factor(meas, anchor, e, **kw)
        if isinstance(meas, LosToFather):
            return fac.father_los_factor(meas, anchor, e, **kw)
        if isinstance(meas, GnssPosition):
            return fac.gnss_position_factor(meas, anchor, e, **kw)
        if isinstance(meas, GnssVelocity):
            w_ib, _ = self.imu.sample(meas.t)
            return fac.gnss_velocity_factor(meas, anchor, e, w_ib, self.w_ie_n, **kw)
        if isinstance(meas, MagHeading):
            return fac.mag_factor(meas, anchor, e, **kw)
        if isinstance(meas, BaroAltitude):
            return fac.baro_factor(meas, anchor, e, **kw)
        if isinstance(meas, Pseudorange):
            if not self.has_clock or self.ecef is None:
                raise ValueError("meas: a pseudorange needs the clock states (clock_noise) and ecef")
            return fac.pseudorange_factor(meas, anchor, e, self.ecef.C_en, self.ecef.p_e0, **kw)
        if isinstance(meas, PseudorangeRate):
            if not self.has_clock or self.ecef is None:
                raise ValueError("meas: a pseudorange rate needs the clock states (clock_noise) and ecef")
            w_ib, _ = self.imu.sample(meas.t)
            return fac.pseudorange_rate_factor(meas, anchor, e, self.ecef, w_ib, **kw)
        raise ValueError(f"meas: no graph factor for {type(meas).__name__}")

    # --------------------------------------------------------------------------- estimates

    def estimate_from(self, values, k: int) -> KeyframeEstimate:
        """The estimate of keyframe ``k`` in ``values``."""
        pose = values.atPose3(X(k))
        clock = ((values.atDouble(fac.clock_key(k)), values.atDouble(fac.drift_key(k)))
                 if self.has_clock else (0.0, 0.0))
        return KeyframeEstimate(k, float(self.keyframes[k]), pose.rotation().matrix(),
                                np.asarray(pose.translation(), dtype=float),
                                np.asarray(values.atVector(VEL(k)), dtype=float),
                                values.atConstantBias(B(k)), clock)

    def keys_of(self, k: int) -> list[int]:
        """The keys of keyframe ``k`` in the order of :func:`filters.graph.solvers.error_covariance`."""
        keys = [X(k), VEL(k), B(k)]
        if self.has_clock:
            keys += [fac.clock_key(k), fac.drift_key(k)]
        return keys
