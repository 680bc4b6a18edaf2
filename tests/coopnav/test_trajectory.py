"""Trajectory generator: dynamic consistency (ideal IMU ↔ strapdown integration), thrust-aligned
attitude, angular rate = derivative of the attitude, and the random-process building blocks."""

from __future__ import annotations

import numpy as np
import pytest

from coopnav.geodesy import earth_rate_n, gravity_n
from coopnav.sim.motion import build_trajectories
from coopnav.sim.scenario import load_scenario
from coopnav.sim.trajectory import (
    TurnSchedule,
    attitude_from_thrust,
    ideal_imu,
    smooth_random,
    turn_profile,
)
from coopnav.stats import count_turns
from filters import so3
from filters.ins import Environment, NavState, integrate

SEEDS = (11, 12, 13)  # trajectory seeds (any seed must work)


@pytest.fixture(scope="module")
def ft1():
    sc = load_scenario("ft1")
    return sc, gravity_n(sc.origin), earth_rate_n(sc.origin)


@pytest.fixture(scope="module", params=SEEDS)
def motions(request, ft1):
    sc, g_n, _ = ft1
    return build_trajectories(list(sc.vehicle_sections), sc.duration_s, g_n, np.random.default_rng(request.param))


def _integrate(traj, t, g_n, w_ie_n, env=None):
    s = traj.sample(t)
    w_b, f_b = ideal_imu(s, g_n, w_ie_n)
    env = Environment(g_n, w_ie_n) if env is None else env
    x0 = NavState(p_n=s.p_n[0], v_n=s.v_n[0], q_nb=s.q_nb[0])
    _, (p, v, q) = integrate(x0, t, w_b, f_b, env, return_all=True)
    att_err = np.degrees(so3.angle_between(so3.quat_to_dcm(q), s.C_nb))
    return s, np.linalg.norm(p - s.p_n, axis=1), np.linalg.norm(v - s.v_n, axis=1), att_err


# ------------------------------------------------------------------------------ consistency
@pytest.mark.parametrize("vehicle", ["chief", "deputy1"])
def test_ideal_imu_integration_reproduces_trajectory(motions, ft1, vehicle):
    """60 s at 100 Hz, through the first commanded 360° turn of the chief."""
    _, g_n, w_ie_n = ft1
    t = np.arange(6001) * 0.01
    s, e_p, e_v, e_att = _integrate(motions[vehicle].trajectory, t, g_n, w_ie_n)
    assert e_p.max() < 0.5, f"position error {e_p.max():.3f} m"
    assert e_v.max() < 0.05, f"velocity error {e_v.max():.4f} m/s"
    assert e_att.max() < 0.02, f"attitude error {e_att.max():.4f} deg"
    if vehicle == "chief":
        turns = motions["chief"].turns
        t0, T = turns.start_s[0], turns.duration_s[0]
        assert t0 > 0.0 and t0 + T < t[-1], "the first turn must lie inside the integrated window"
        inside = (t >= t0) & (t <= t0 + T)
        yaw = np.unwrap(s.euler[:, 2])
        # the yaw really goes round once (the tracking yaw and its wander move it a little too)
        assert abs(abs(yaw[inside][-1] - yaw[inside][0]) - 2 * np.pi) < np.radians(30)
        assert np.abs(s.w_nb_b[inside, 2]).max() > 1.0  # rad/s: a fast turn, not a slow drift
        assert e_att[inside].max() < 0.02 and e_p[inside].max() < 0.5


def test_ideal_imu_integration_at_400_hz(motions, ft1):
    _, g_n, w_ie_n = ft1
    t = np.arange(8001) * 0.0025  # 20 s
    _, e_p, _, e_att = _integrate(motions["chief"].trajectory, t, g_n, w_ie_n)
    assert e_p.max() < 0.05 and e_att.max() < 0.005


def test_integration_check_is_sensitive_to_the_earth_rate(motions, ft1):
    """The 0.02° bound catches an IMU/mechanization mismatch as small as the earth rate."""
    _, g_n, w_ie_n = ft1
    t = np.arange(6001) * 0.01
    _, _, _, e_att = _integrate(motions["chief"].trajectory, t, g_n, w_ie_n, env=Environment(g_n, np.zeros(3)))
    assert e_att.max() > 0.1


# ------------------------------------------------------------------------------ attitude
def test_body_z_axis_is_along_minus_specific_force(motions, ft1):
    _, g_n, w_ie_n = ft1
    traj = motions["chief"].trajectory
    t = np.linspace(0.0, traj.t_end, 4001)
    s = traj.sample(t)
    f_n = s.a_n - g_n
    z_b = s.C_nb[:, :, 2]
    cosang = np.einsum("ni,ni->n", z_b, -f_n / np.linalg.norm(f_n, axis=1, keepdims=True))
    assert np.all(cosang > 1.0 - 1e-12)
    # The accelerometer sees the thrust only: along -z_b up to the Coriolis term (~1e-4 m/s^2).
    _, f_b = ideal_imu(s, g_n, w_ie_n)
    assert np.all(f_b[:, 2] < -5.0)
    assert np.abs(f_b[:, :2]).max() < 1e-3
    assert np.all(np.abs(np.linalg.det(s.C_nb) - 1.0) < 1e-12)
    np.testing.assert_allclose(np.swapaxes(s.C_nb, 1, 2) @ s.C_nb, np.broadcast_to(np.eye(3), s.C_nb.shape), atol=1e-12)
    # A multirotor hovering: roll and pitch stay small (a few degrees).
    assert np.degrees(np.abs(s.euler[:, :2])).max() < 15.0


def test_attitude_from_thrust_is_the_commanded_yaw_and_rejects_free_fall():
    f_n = np.array([[0.0, 0.0, -9.8], [1.0, -0.5, -9.6], [-2.0, 1.0, -9.0]])
    yaw = np.array([0.3, -2.0, 3.0])
    C = attitude_from_thrust(f_n, yaw)
    np.testing.assert_allclose(so3.dcm_to_euler(C[:1])[0], [0.0, 0.0, 0.3], atol=1e-12)
    # Mellinger–Kumar construction: y_b is perpendicular to the heading vector [cos ψ, sin ψ, 0],
    # so the body x axis lies in the plane of z_b and that vector; tilted, the Euler yaw differs
    # from ψ by a second-order amount (here < 1.5° for tilts up to 14°).
    x_c = np.stack([np.cos(yaw), np.sin(yaw), np.zeros(3)], -1)
    np.testing.assert_allclose(np.einsum("ni,ni->n", C[:, :, 1], x_c), 0.0, atol=1e-12)
    np.testing.assert_allclose(C[:, :, 2], -f_n / np.linalg.norm(f_n, axis=1, keepdims=True), atol=1e-12)
    assert np.all(np.einsum("ni,ni->n", C[:, :, 0], x_c) > 0.95)
    dyaw = np.angle(np.exp(1j * (so3.dcm_to_euler(C)[:, 2] - yaw)))
    assert np.degrees(np.abs(dyaw)).max() < 1.5
    with pytest.raises(ValueError, match="free fall"):
        attitude_from_thrust(np.array([[0.0, 0.0, -0.5]]), np.array([0.0]))


def test_tracking_yaw_points_the_camera_at_the_deputy(motions):
    """mode: track — outside the turns the heading follows the deputy's bearing (+ a 2° wander)."""
    chief, dep = motions["chief"], motions["deputy1"]
    t = np.arange(0.0, chief.trajectory.t_end, 0.5)
    s, d = chief.trajectory.sample(t), dep.trajectory.sample(t)
    rho = d.p_n - s.p_n
    bearing = np.arctan2(rho[:, 1], rho[:, 0])
    err = np.degrees(np.angle(np.exp(1j * (s.euler[:, 2] - bearing))))
    turning = np.zeros(t.size, bool)
    for t0, T in zip(chief.turns.start_s, chief.turns.duration_s):
        turning |= (t >= t0 - 1.0) & (t <= t0 + T + 1.0)
    assert np.abs(err[~turning]).max() < 12.0
    assert np.abs(err[turning]).max() > 90.0  # during a turn the camera sweeps away


# ------------------------------------------------------------------------------ rates
def test_angular_rate_is_the_derivative_of_the_attitude(motions):
    traj = motions["chief"].trajectory
    turns = motions["chief"].turns
    # a time grid that includes the fastest part of every turn
    t = np.concatenate([np.linspace(1.0, traj.t_end - 1.0, 1500), turns.start_s + 0.5 * turns.duration_s])
    s = traj.sample(t)
    h = 2e-4
    Cm, Cp = traj.attitude(t - h), traj.attitude(t + h)
    # dC/dt = C [w×]  →  [w×] = C^T dC/dt  (central difference, independent of the generator's)
    W = np.swapaxes(s.C_nb, 1, 2) @ ((Cp - Cm) / (2 * h))
    w_fd = np.stack([W[:, 2, 1] - W[:, 1, 2], W[:, 0, 2] - W[:, 2, 0], W[:, 1, 0] - W[:, 0, 1]], -1) / 2
    np.testing.assert_allclose(s.w_nb_b, w_fd, atol=2e-6)
    assert np.abs(s.w_nb_b[-turns.count :, 2]).min() > 1.0  # the check covered fast turning


def test_velocity_and_acceleration_are_derivatives_of_position(motions):
    for name in ("chief", "deputy1"):
        traj = motions[name].trajectory
        t = np.linspace(1.0, traj.t_end - 1.0, 800)
        h = 1e-3
        v_fd = (traj.position(t + h) - traj.position(t - h)) / (2 * h)
        a_fd = (traj.velocity(t + h) - traj.velocity(t - h)) / (2 * h)
        np.testing.assert_allclose(traj.velocity(t), v_fd, atol=1e-5)
        np.testing.assert_allclose(traj.acceleration(t), a_fd, atol=1e-4)


def test_chief_makes_the_commanded_number_of_turns(motions):
    chief = motions["chief"]
    assert chief.turns.count == 6  # ft1: six 360° turns (paper Table 2)
    t = np.arange(0.0, chief.trajectory.t_end, 0.05)
    assert count_turns(t, chief.trajectory.sample(t).euler[:, 2]) == 6
    assert motions["deputy1"].turns is None


def test_same_rng_same_trajectory_other_rng_other(ft1):
    sc, g_n, _ = ft1
    t = np.linspace(0.0, 100.0, 50)

    def pos(seed):
        m = build_trajectories(list(sc.vehicle_sections), sc.duration_s, g_n, np.random.default_rng(seed))
        return m["chief"].trajectory.position(t), m["deputy1"].trajectory.position(t)

    a, b, c = pos(5), pos(5), pos(6)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.allclose(a[0], c[0])


# ------------------------------------------------------------------------------ building blocks
def _knots(t0, t1, knot_dt):
    n = int(np.ceil((t1 - t0) / knot_dt)) + 7
    tk = t0 - 3 * knot_dt + knot_dt * np.arange(n)
    return tk[(tk >= t0) & (tk <= t1)]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_smooth_random_exact_gives_the_prescribed_knot_statistics(seed):
    rng = np.random.default_rng(seed)
    tk = _knots(0.0, 400.0, 25.0)
    f = smooth_random(rng, 0.0, 400.0, 25.0, 18.0, 84.2, exact=True)
    vals = f(tk)
    assert vals.mean() == pytest.approx(84.2, abs=1e-9)
    assert vals.std() == pytest.approx(18.0, abs=1e-9)
    # vector process, one sigma per axis
    g = smooth_random(rng, 0.0, 400.0, 25.0, np.array([1.0, 2.0, 3.0]), np.array([0.0, -5.0, 5.0]), dim=3, exact=True)
    v3 = g(tk)
    np.testing.assert_allclose(v3.mean(axis=0), [0.0, -5.0, 5.0], atol=1e-9)
    np.testing.assert_allclose(v3.std(axis=0), [1.0, 2.0, 3.0], atol=1e-9)
    # without `exact` the sample statistics only match in expectation
    h = smooth_random(rng, 0.0, 400.0, 25.0, 18.0, 84.2)
    assert abs(h(tk).std() - 18.0) > 1e-6 and abs(h(tk).mean() - 84.2) > 1e-6


def test_smooth_random_statistics_and_smoothness():
    """Many knots: mean/std of the process ≈ the knot distribution; C⁴ smooth; bounds respected."""
    rng = np.random.default_rng(3)
    f = smooth_random(rng, 0.0, 20000.0, 10.0, 2.0, 1.0)
    x = f(_knots(0.0, 20000.0, 10.0))
    assert x.mean() == pytest.approx(1.0, abs=0.1) and x.std() == pytest.approx(2.0, rel=0.05)
    t = np.linspace(100.0, 200.0, 5001)
    d4 = f.derivative(4)(t)
    assert np.all(np.isfinite(d4)) and np.abs(np.diff(d4)).max() < 1e-2 * max(1.0, np.abs(d4).max())
    b = smooth_random(rng, 0.0, 500.0, 5.0, 10.0, 0.0, lower=-5.0, upper=8.0)
    kv = b(_knots(0.0, 500.0, 5.0))
    assert kv.min() >= -5.0 and kv.max() <= 8.0
    for bad in (dict(knot_dt=0.0), dict(knot_dt=-1.0)):
        with pytest.raises(ValueError, match="knot_dt"):
            smooth_random(rng, 0.0, 10.0, sigma=1.0, **bad)
    with pytest.raises(ValueError, match="empty"):
        smooth_random(rng, 5.0, 5.0, 1.0, 1.0)


def test_turn_profile_adds_exactly_one_revolution_per_turn():
    turns = TurnSchedule(np.array([30.0, 10.0]), np.array([5.0, 8.0]), np.array([-1.0, 1.0]))
    assert turns.count == 2 and turns.start_s.tolist() == [10.0, 30.0]  # sorted
    t = np.linspace(0.0, 50.0, 50001)
    psi, dpsi, ddpsi = turn_profile(turns, t)
    assert psi[t < 10.0].max() == 0.0
    assert psi[(t > 18.0) & (t < 30.0)] == pytest.approx(2 * np.pi)
    assert psi[t > 35.0] == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(np.gradient(psi, t), dpsi, atol=1e-5)
    np.testing.assert_allclose(np.gradient(dpsi, t), ddpsi, atol=1e-3)
    # smooth start and stop: rate and acceleration vanish at both ends
    for t_edge in (10.0, 18.0, 30.0, 35.0):
        _, d1, d2 = turn_profile(turns, np.array([t_edge]))
        assert abs(d1[0]) < 1e-12 and abs(d2[0]) < 1e-12
    assert np.all(turn_profile(None, t)[0] == 0.0)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(start_s=[1.0], duration_s=[0.0], direction=[1.0]), "duration"),
        (dict(start_s=[1.0], duration_s=[5.0], direction=[0.5]), "direction"),
        (dict(start_s=[1.0, 2.0], duration_s=[5.0], direction=[1.0]), "same length"),
    ],
)
def test_turn_schedule_rejects_bad_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        TurnSchedule(**{k: np.array(v) for k, v in kwargs.items()})
