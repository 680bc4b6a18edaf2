"""AHRS tilt transients (coopnav.sim.sensors.tilt_transients and AhrsParams' tilt_transient_*):
off by default without touching the random stream, the episode rate and size as configured,
stationary from the first sample, and a heavy-tailed tilt error."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from coopnav.sim.sensors import TRANSIENT_GAMMA_SHAPE, AhrsParams, simulate_ahrs, tilt_transients
from coopnav.sim.trajectory import TrajectorySample
from filters import so3


def _static(n: int, dt: float) -> TrajectorySample:
    t = np.arange(n) * dt
    z = np.zeros((n, 3))
    C = np.broadcast_to(so3.euler_to_dcm(0.05, -0.03, 0.3), (n, 3, 3)).copy()
    return TrajectorySample(t=t, p_n=z, v_n=z, a_n=z, C_nb=C, w_nb_b=z)


def test_off_by_default_and_the_stream_is_unchanged():
    assert AhrsParams().tilt_transient_rate_hz == 0.0
    tr = _static(3000, 0.02)
    base = simulate_ahrs(AhrsParams(), tr, np.random.default_rng(3))
    # sizes or a time constant without a rate change nothing, not even the random stream
    other = simulate_ahrs(replace(AhrsParams(), tilt_transient_sigma_deg=8.0,
                                  tilt_transient_tau_s=3.0), tr, np.random.default_rng(3))
    assert np.array_equal(base, other)
    on = simulate_ahrs(replace(AhrsParams(), tilt_transient_rate_hz=0.05,
                               tilt_transient_sigma_deg=8.0), tr, np.random.default_rng(3))
    assert not np.array_equal(base, on)
    # the heading (drawn before the transients) is the same sample path
    assert np.allclose(so3.dcm_to_euler(on)[:, 2], so3.dcm_to_euler(base)[:, 2], atol=1e-9)


def test_shape_peaks_at_tau_with_the_drawn_size():
    t = np.arange(0.0, 40000.0, 0.5)
    rng = np.random.default_rng(0)
    x = tilt_transients(rng, t, 1.0 / 2000.0, np.radians(6.0), 12.0)
    # episodes ~2000 s apart (gamma intervals, hardly ever within 20 tau = 240 s), each over
    # after 20 tau: isolated bumps, bounded at 2 sigma
    assert np.all(np.isfinite(x)) and np.abs(x).max() <= 2.0 * np.radians(6.0) * 1.05
    # each bump: ~0 at its first sample (zero slope at the start), its peak tau later, ~0 10 tau on
    norm = np.hypot(*x.T)
    on = np.flatnonzero(norm > 1e-12)
    starts = on[np.r_[True, np.diff(on) > 1]]
    assert 12 <= starts.size <= 30  # ~20 episodes of 1/rate = 2000 s in 40000 s
    for j in starts[1:-1]:
        seg = norm[j: j + int(10 * 12.0 / 0.5)]
        k_peak = int(np.argmax(seg))
        assert k_peak * 0.5 == pytest.approx(12.0, abs=0.6)
        assert seg[0] < 0.02 * seg[k_peak] and seg[-1] < 1e-3 * seg[k_peak]


def test_rate_and_rms_as_configured():
    # The mean square per axis is rate * E[a_x^2] * integral of the shape squared
    # (tau e^4 4!/4^5); E[a_x^2] of the 2-sigma-clipped 2-D Gaussian is sigma^2 (1 - e^-2).
    rate, sigma, tau = 0.01, np.radians(7.0), 10.0
    t = np.arange(0.0, 200000.0, 1.0)
    x = tilt_transients(np.random.default_rng(7), t, rate, sigma, tau)
    shape_sq = tau * np.exp(4.0) * 24.0 / 4.0**5
    expect = rate * sigma**2 * (1.0 - np.exp(-2.0)) * shape_sq
    assert np.mean(x**2, axis=0) == pytest.approx([expect, expect], rel=0.1)
    # heavy-tailed: the kurtosis of each axis is far above a Gaussian's 3
    k = np.mean(x**4, axis=0) / np.mean(x**2, axis=0) ** 2
    assert np.all(k > 6.0)


def test_stationary_from_the_first_sample_and_regular_counts():
    rate, sigma, tau, T = 0.009, np.radians(10.5), 12.0, 361.0
    t = np.arange(0.0, T, 1.0)
    first, last, n_active = [], [], []
    for seed in range(400):
        x = np.hypot(*tilt_transients(np.random.default_rng(seed), t, rate, sigma, tau).T)
        first.append(np.mean(x[:30] ** 2))
        last.append(np.mean(x[-30:] ** 2))
        n_active.append(np.mean(x > np.radians(3.0)))
    assert np.mean(first) == pytest.approx(np.mean(last), rel=0.2)
    # gamma intervals (shape TRANSIENT_GAMMA_SHAPE): hardly a flight without an episode,
    # where a Poisson process would leave exp(-rate T) ~ 4 % of them
    assert TRANSIENT_GAMMA_SHAPE > 1.0
    assert np.mean(np.asarray(n_active) == 0.0) < 0.02


@pytest.mark.parametrize("key, value", [("tilt_transient_rate_hz", -0.1),
                                        ("tilt_transient_sigma_deg", -1.0),
                                        ("tilt_transient_tau_s", 0.0)])
def test_bad_parameters_are_named(key, value):
    with pytest.raises(ValueError, match=f"ahrs.{key}"):
        replace(AhrsParams(), **{key: value})
