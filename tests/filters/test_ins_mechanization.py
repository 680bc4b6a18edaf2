"""Strapdown mechanization in the fixed NED frame against analytic trajectories."""

from __future__ import annotations

import numpy as np
import pytest
from fltsim import Maneuver, environment, ideal_imu, truth_state

from filters import so3
from filters.ins import Environment, NavState, integrate, propagate

ENV = environment()

CASES = {
    "stationary": Maneuver(roll0=0.03, pitch0=-0.05, yaw0=0.8),
    "turn": Maneuver(radius=150.0, omega=0.15, roll0=0.35, pitch0=0.03),
    "maneuver": Maneuver(radius=120.0, omega=-0.2, alt_amp=10.0, alt_freq=0.3, roll0=0.3,
                         roll_amp=0.2, roll_freq=1.0, pitch0=0.05),
}


def _errors(man, rate, T=60.0):
    t = np.arange(0.0, T + 1e-9, 1.0 / rate)
    p, v, C, w, f = ideal_imu(man, t, ENV)
    _, (P, V, Q) = integrate(truth_state(man, 0.0), t, w, f, ENV, return_all=True)
    return (np.abs(P - p).max(), np.abs(V - v).max(),
            np.degrees(so3.angle_between(so3.quat_to_dcm(Q), C).max()))


@pytest.mark.parametrize("name", list(CASES))
def test_ideal_imu_reproduces_trajectory(name):
    dp, dv, dth = _errors(CASES[name], 100)
    assert dp < 0.5  # m over 60 s at 100 Hz (measured: < 2e-3)
    assert dth < 0.01  # deg (measured: < 2e-4)
    assert dv < 0.01


def test_scheme_is_second_order():
    e100 = _errors(CASES["maneuver"], 100, T=20.0)
    e200 = _errors(CASES["maneuver"], 200, T=20.0)
    assert e100[0] / e200[0] > 3.0  # ≈ 4 for a second-order scheme
    assert e100[2] / e200[2] > 3.0


def test_earth_rate_matters():
    """Ignoring the earth rate in the mechanization gives a visibly wrong stationary solution:
    the test above would pass vacuously if w_ie did nothing."""
    man = CASES["stationary"]
    t = np.arange(0.0, 60.0 + 1e-9, 0.01)
    p, _, C, w, f = ideal_imu(man, t, ENV)
    flat = Environment(g_n=ENV.g_n, w_ie_n=np.zeros(3))
    end = integrate(truth_state(man, 0.0), t, w, f, flat)
    assert np.linalg.norm(end.p_n - p[-1]) > 1.0


def test_constant_body_rate_is_exact():
    s = NavState(np.zeros(3), np.zeros(3), so3.euler_to_quat(0.1, 0.2, 0.3))
    w = np.array([0.4, -0.3, 0.2])
    env = Environment(g_n=np.zeros(3), w_ie_n=np.zeros(3))
    end = propagate(s, w, np.zeros(3), 0.5, env)
    np.testing.assert_allclose(end.C_nb, s.C_nb @ so3.exp(w * 0.5), atol=1e-14)


def test_bias_is_removed_and_clock_advances():
    man = CASES["stationary"]
    t = np.array([0.0, 0.01])
    _, _, _, w, f = ideal_imu(man, t, ENV)
    b_g, b_a = np.array([1e-3, -2e-3, 5e-4]), np.array([0.05, -0.02, 0.1])
    s = truth_state(man, 0.0, b_g, b_a).replace(clock_bias_m=10.0, clock_drift_mps=2.0)
    a = propagate(s, w[0] + b_g, f[0] + b_a, 0.01, ENV, w[1] + b_g, f[1] + b_a)
    b = propagate(truth_state(man, 0.0), w[0], f[0], 0.01, ENV, w[1], f[1])
    np.testing.assert_allclose(a.p_n, b.p_n, atol=1e-12)
    np.testing.assert_allclose(a.q_nb, b.q_nb, atol=1e-12)
    assert a.clock_bias_m == pytest.approx(10.02)


def test_inputs_not_mutated():
    w = np.array([0.1, 0.2, 0.3])
    f = np.array([0.0, 0.0, -9.8])
    s = NavState(np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]))
    propagate(s, w, f, 0.01, ENV)
    assert w.tolist() == [0.1, 0.2, 0.3] and f.tolist() == [0.0, 0.0, -9.8]
    with pytest.raises(ValueError):
        s.p_n[0] = 1.0  # read-only arrays


def test_validation_errors():
    with pytest.raises(ValueError, match="w_ie_n"):
        Environment(g_n=[0, 0, 9.8], w_ie_n=np.degrees(ENV.w_ie_n) * 3600)  # deg/h
    with pytest.raises(ValueError, match="g_n"):
        Environment(g_n=[0, 9.8], w_ie_n=np.zeros(3))
    with pytest.raises(ValueError, match="q_nb"):
        NavState(np.zeros(3), np.zeros(3), np.zeros(4))
    with pytest.raises(ValueError, match="p_n"):
        NavState([0, np.nan, 0], np.zeros(3), [1, 0, 0, 0])
    with pytest.raises(ValueError, match="clock_bias_m"):
        NavState(np.zeros(3), np.zeros(3), [1, 0, 0, 0], clock_bias_m=np.inf)
    s = NavState(np.zeros(3), np.zeros(3), [1, 0, 0, 0])
    with pytest.raises(ValueError, match="dt"):
        propagate(s, np.zeros(3), np.zeros(3), 0.0, ENV)
    with pytest.raises(ValueError, match="strictly increasing"):
        integrate(s, [0.0, 0.0], np.zeros((2, 3)), np.zeros((2, 3)), ENV)
    with pytest.raises(ValueError, match="w_b"):
        integrate(s, [0.0, 0.1], np.zeros((3, 3)), np.zeros((2, 3)), ENV)
