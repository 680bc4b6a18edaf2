"""Shadow matching (filters.models.shadow): the likelihood of a tracked / not-tracked pattern
across a street, the moment-matched pseudo-measurement, its Jacobian, and its guards."""

from __future__ import annotations

import math

import numpy as np
import pytest

from filters import so3
from filters.errorstate import StateLayout, inject
from filters.ins import NavState
from filters.models import ModelContext
from filters.models.shadow import StreetShadow, cross_track_offset, likelihood, shadow_match

LAYOUT = StateLayout.with_clock()
HALF = 10.0
WALL_D = -53.0  # wall tops 53 m above the origin


def _state(p_n) -> NavState:
    return NavState(p_n=np.asarray(p_n, float), v_n=np.zeros(3), q_nb=so3.euler_to_quat(0.0, 0.0, 0.3),
                    b_g=np.zeros(3), b_a=np.zeros(3), clock_bias_m=0.0, clock_drift_mps=0.0)


def _ctx(P) -> ModelContext:
    return ModelContext(w_ib_b=np.zeros(3), w_ie_n=np.zeros(3), P=P)


def _P(sig_e: float, sig_other: float = 1.0) -> np.ndarray:
    P = 1e-4 * np.eye(LAYOUT.dim)
    P[0:3, 0:3] = np.diag([sig_other**2, sig_e**2, 0.25])
    return P


def _meas(el_deg, az_deg, visible, axis_deg=0.0, **kw) -> StreetShadow:
    return StreetShadow(t=0.0, axis_azimuth=math.radians(axis_deg), center_ne=(0.0, 0.0), half_width_m=HALF,
                        wall_top_d_m=WALL_D, elevation=np.radians(el_deg), azimuth=np.radians(az_deg),
                        visible=np.array(visible, dtype=bool), **kw)


def _threshold(el_deg, az_deg, A, axis_deg=0.0):
    """Cross-track offset where a satellite crosses the wall top (+ right wall, − left)."""
    rel = math.radians(az_deg - axis_deg)
    k = abs(math.sin(rel)) / math.tan(math.radians(el_deg))
    return math.copysign(HALF - A * k, math.sin(rel))


def test_tracked_and_hidden_satellites_bound_the_offset_on_their_side():
    A = 38.0  # antenna 15 m above the ground
    s = np.linspace(-12.0, 12.0, 481)
    b = _threshold(80.0, 90.0, A)  # east (right) wall
    assert 0.0 < b < HALF
    L_vis = likelihood(_meas([80.0], [90.0], [True]), s, A, 0.0)
    L_hid = likelihood(_meas([80.0], [90.0], [False]), s, A, 0.0)
    below, above = (s < b - 2.0) & (s > -HALF + 2.0), (s > b + 2.0) & (s < HALF - 2.0)
    # tracked: the antenna is far enough from the east wall, i.e. west of b
    assert L_vis[below].min() > 0.9 * L_vis.max() and L_vis[above].max() < 0.1 * L_vis.max()
    assert L_hid[above].min() > 0.9 * L_hid.max() and L_hid[below].max() < 0.1 * L_hid.max()
    # a satellite to the west bounds from the other side
    bw = _threshold(80.0, 270.0, A)
    L_w = likelihood(_meas([80.0], [270.0], [True]), s, A, 0.0)
    assert bw < 0.0 and L_w[(s > bw + 2.0) & (s < HALF - 2)].min() > 0.9 * L_w.max()
    assert L_w[(s < bw - 2.0) & (s > -HALF)].max() < 0.1 * L_w.max()


def test_axis_satellites_and_antenna_above_walls_carry_no_information():
    s = np.linspace(-9.0, 9.0, 181)
    L = likelihood(_meas([30.0, 50.0], [0.0, 180.0], [True, False]), s, 38.0, 0.0)
    assert np.ptp(L[np.abs(s) < 7.0]) < 1e-6  # only the street's own bound shapes it
    assert np.all(likelihood(_meas([70.0], [90.0], [False]), s, -2.0, 0.0) == 1.0)


def test_street_axis_rotation_is_consistent():
    # the same geometry rotated by 40 deg: the same likelihood over the cross-track offset
    s = np.linspace(-12.0, 12.0, 241)
    L0 = likelihood(_meas([65.0, 72.0], [100.0, 250.0], [False, True]), s, 38.0, 0.5)
    L1 = likelihood(_meas([65.0, 72.0], [140.0, 290.0], [False, True], axis_deg=40.0), s, 38.0, 0.5)
    np.testing.assert_allclose(L0, L1, rtol=1e-9, atol=1e-12)


def test_cross_track_jacobian_matches_finite_differences():
    # the antenna's offset: position and, through the lever arm, attitude
    lever = np.array([0.4, -0.3, -0.2])
    meas = _meas([70.0, 72.0], [90.0, 250.0], [False, True], axis_deg=25.0, lever_arm_b=lever)
    st = _state([30.0, 2.0, -15.0])
    P = _P(4.0, 4.0)
    P[6:9, 6:9] = 0.01 * np.eye(3)
    lin = shadow_match(st, meas, LAYOUT, _ctx(P))
    assert lin.y.shape == (1,) and not lin.gated
    eps = 1e-6

    def s_ant(x):
        return cross_track_offset(x.p_n + x.C_nb @ lever, meas)

    fd = np.zeros(LAYOUT.dim)
    for i in range(LAYOUT.dim):
        d = np.zeros(LAYOUT.dim)
        d[i] = eps
        fd[i] = (s_ant(inject(st, d, LAYOUT)) - s_ant(inject(st, -d, LAYOUT))) / (2 * eps)
    np.testing.assert_allclose(lin.H[0], fd, atol=1e-8)
    assert np.any(lin.H[0, LAYOUT.att] != 0.0)


def test_update_reproduces_the_posterior_moments_with_the_variance_floor():
    # a wide prior against a two-sided bound: the Kalman update of the pseudo-measurement gives
    # the posterior mean computed independently on a fine grid, and the larger of the posterior
    # variance and the constraint's own (the floor against repeated epochs)
    A = 38.0
    meas = _meas([80.0, 82.0], [90.0, 270.0], [True, True], shrink_floor=0.999, min_gain=0.999, apply_above=0.05)
    s0, P0 = 1.5, 9.0
    st = _state([0.0, s0, -15.0])
    P = _P(3.0)
    lin = shadow_match(st, meas, LAYOUT, _ctx(P))
    H, R, y = lin.H[0], float(lin.R[0, 0]), float(lin.y[0])
    S = H @ P @ H + R
    m1 = s0 + P0 / S * y
    V1 = P0 - P0**2 / S
    g = np.linspace(-14.0, 14.0, 20001)
    L = likelihood(meas, g, A, P[2, 2])
    post = np.exp(-0.5 * (g - s0) ** 2 / P0) * L
    post /= post.sum()
    mean = float(post @ g)
    var = float(post @ (g - mean) ** 2)
    VL = float(L @ (g - L @ g / L.sum()) ** 2 / L.sum())
    assert abs(m1 - mean) < 0.02
    assert abs(V1 - max(var, VL)) < 0.02 * V1
    # the constraint alone: both satellites tracked → between the two thresholds
    lo, hi = _threshold(82.0, 270.0, A), _threshold(80.0, 90.0, A)
    assert lo < m1 < hi and V1 < P0
    # a tight prior 2σ beyond the (soft) bound moves towards it, its variance shrinks by at most
    # 1 − shrink_floor
    lin = shadow_match(_state([0.0, hi + 1.0, -15.0]), meas, LAYOUT, _ctx(_P(0.5)))
    R = float(lin.R[0, 0])
    K = 0.25 / (0.25 + R)
    assert hi - 1.0 < hi + 1.0 + K * float(lin.y[0]) < hi + 0.7
    assert pytest.approx(0.999 * 0.25, rel=1e-6) == 0.25 * (1.0 - K)


def _kalman(s_mean, P0, lin):
    R, y = float(lin.R[0, 0]), float(lin.y[0])
    K = P0 / (P0 + R)
    return s_mean + K * y, (1.0 - K) * P0


def _run_epochs(meas, rule, pull, g, L, n=300):
    s_mean, P0, applied = 0.0, 16.0, 0
    for _ in range(n):
        if rule == "model":
            lin = shadow_match(_state([0.0, s_mean, -15.0]), meas, LAYOUT, _ctx(_P(math.sqrt(P0))))
            if lin.y.size:
                applied += 1
                s_mean, P0 = _kalman(s_mean, P0, lin)
        else:  # the exact posterior, its Gaussian approximation applied at every epoch
            post = np.exp(-0.5 * (g - s_mean) ** 2 / P0) * L
            post /= post.sum()
            s_mean = float(post @ g)
            P0 = float(post @ (g - s_mean) ** 2)
        P0 += 0.01  # process noise between epochs
        s_mean += pull  # another sensor pulling the estimate east
    return s_mean, P0, applied


def test_repeated_epochs_do_not_collapse_the_variance():
    # the same pattern 300 times: the variance stays at what the constraint allows, whereas the
    # exact posterior applied at every epoch (the Gaussian forgetting that it was) collapses
    meas = _meas([80.0, 82.0], [90.0, 270.0], [True, True])
    hi = _threshold(80.0, 90.0, 38.0)
    g = np.linspace(-14.0, 14.0, 4001)
    L = likelihood(meas, g, 38.0, 0.25)
    VL = float(L @ (g - L @ g / L.sum()) ** 2 / L.sum())
    _, P_m, applied = _run_epochs(meas, "model", 0.0, g, L)
    _, P_n, _ = _run_epochs(meas, "naive", 0.0, g, L)
    assert P_m > 0.9 * VL and applied <= 2
    assert P_n < 0.2 * VL  # the scenario is one where repetition matters
    # with another sensor pulling the estimate towards a bound every epoch (a tug of war the
    # Gaussian cannot represent) the estimate is held at the bound and its variance shrinks,
    # but far less than with the exact posterior applied every epoch
    s_m, P_m, applied = _run_epochs(meas, "model", 0.1, g, L)
    _, P_n, _ = _run_epochs(meas, "naive", 0.1, g, L)
    assert s_m < hi + 3.0 * math.sqrt(P_m) and P_m > 3.0 * P_n and applied < 100


def test_a_persistent_single_contradiction_does_not_walk_the_estimate():
    # one high satellite the geometry says is clear but that the receiver never tracks (a
    # persistent fade or reflection), against a tight prior: the estimate stays
    meas = _meas([80.0], [90.0], [False])  # hidden: says "east of b", b ≈ 3.3 m
    s_mean, P0 = 0.0, 0.25
    for _ in range(100):
        lin = shadow_match(_state([0.0, s_mean, -15.0]), meas, LAYOUT, _ctx(_P(math.sqrt(P0))))
        if lin.y.size:
            s_mean, P0 = _kalman(s_mean, P0, lin)
        P0 += 0.001
    assert abs(s_mean) < 0.5 and P0 > 0.2


def test_a_prior_outside_the_street_is_brought_back():
    meas = _meas([80.0, 82.0], [90.0, 270.0], [True, True])
    for s0, sig in ((12.0, 0.3), (12.0, 1.0), (15.0, 1.0), (15.0, 3.0), (25.0, 1.0), (40.0, 3.0)):
        lin = shadow_match(_state([0.0, s0, -15.0]), meas, LAYOUT, _ctx(_P(sig)))
        s1, _ = _kalman(s0, sig**2, lin)
        assert s1 < HALF + 2.0, (s0, sig)
    # a tight prior far inside the building is a conflict the Gaussian cannot resolve: no update
    assert shadow_match(_state([0.0, 25.0, -15.0]), meas, LAYOUT, _ctx(_P(0.3))).y.size == 0


def test_no_update_when_the_prior_already_agrees():
    meas = _meas([80.0, 82.0], [90.0, 270.0], [True, True])
    lin = shadow_match(_state([0.0, 0.0, -15.0]), meas, LAYOUT, _ctx(_P(0.3)))
    assert lin.y.shape == (0,) and lin.H.shape == (0, LAYOUT.dim)
    # nor when it disagrees by less than apply_above of its mass; more, and it is applied
    st = _state([0.0, 3.0, -15.0])  # 0.3 m inside the east bound: a third of its mass ruled out
    half = _meas([80.0, 82.0], [90.0, 270.0], [True, True], apply_above=0.5)
    assert shadow_match(st, half, LAYOUT, _ctx(_P(0.5))).y.shape == (0,)
    assert shadow_match(st, _meas([80.0, 82.0], [90.0, 270.0], [True, True], apply_above=0.05), LAYOUT,
                        _ctx(_P(0.5))).y.shape == (1,)


def test_guards_name_the_field():
    with pytest.raises(ValueError, match="ModelContext.P"):
        shadow_match(_state([0.0, 0.0, -15.0]), _meas([70.0], [90.0], [True]), LAYOUT, _ctx(None))
    with pytest.raises(ValueError, match="half_width_m"):
        StreetShadow(0.0, 0.0, (0.0, 0.0), -1.0, WALL_D, np.radians([70.0]), np.radians([90.0]), np.array([True]))
    with pytest.raises(ValueError, match="elevation"):
        _meas([95.0], [90.0], [True])
    with pytest.raises(ValueError, match="visible"):
        StreetShadow(0.0, 0.0, (0.0, 0.0), HALF, WALL_D, np.radians([70.0]), np.radians([90.0]), np.array([1]))
    with pytest.raises(ValueError, match="azimuth"):
        _meas([70.0, 60.0], [90.0], [True, False])
    with pytest.raises(ValueError, match="shrink_floor"):
        _meas([70.0], [90.0], [True], shrink_floor=1.0)
    with pytest.raises(ValueError, match="min_gain"):
        _meas([70.0], [90.0], [True], shrink_floor=0.9, min_gain=0.8)
    with pytest.raises(ValueError, match="outlier_prob"):
        _meas([70.0], [90.0], [True], outlier_prob=0.6)
    with pytest.raises(ValueError, match="center_ne"):
        StreetShadow(0.0, 0.0, (0.0, np.nan), HALF, WALL_D, np.radians([70.0]), np.radians([90.0]),
                     np.array([True]))


def test_mapped_pseudorange_inflates_the_noise_of_a_satellite_the_walls_hide():
    from filters.measurements import Pseudorange
    from filters.models import pseudorange as prm
    from filters.models.pseudorange import EcefOrigin
    from filters.models.shadow import MappedPseudorange, mapped_pseudorange, visible_probability

    layout = StateLayout.with_clock()
    lat, lon = np.radians(40.83), np.radians(14.24)
    sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    C_en = np.array([[-sl * co, -so, -cl * co], [-sl * so, co, -cl * so], [cl, 0.0, -sl]])
    origin = EcefOrigin(C_en=C_en, p_e0=6.37e6 * np.array([cl * co, cl * so, sl]))
    sat = origin.p_e0 + 2.0e7 * (C_en @ np.array([0.1, 0.3, -0.95]))
    pr = Pseudorange(0.0, "G05", float(np.linalg.norm(sat - origin.p_e0)) + 12.0, sat, 0.0, 0.0, 0.0, 2.0)
    ctx = ModelContext(np.zeros(3), np.zeros(3), origin, P=_P(1.0))
    base = prm.pseudorange(_state([0.0, 0.0, -15.0]), pr, layout, ctx)
    b = _threshold(80.0, 90.0, 38.0)  # east satellite clears the east wall west of b ≈ 3.3 m
    street = _meas([80.0], [90.0], [True])
    for s0, hidden in ((b - 3.0, False), (b + 3.0, True)):
        st = _state([0.0, s0, -15.0])
        lin = mapped_pseudorange(st, MappedPseudorange(pr, street, 15.0), layout, ctx)
        ref = prm.pseudorange(st, pr, layout, ctx)
        np.testing.assert_array_equal(lin.H, ref.H)  # the Jacobian is the pseudorange's
        np.testing.assert_array_equal(lin.y, ref.y)
        p_vis = visible_probability(st, street, ctx.P, layout)
        assert float(lin.R[0, 0]) == pytest.approx(float(base.R[0, 0]) + (1.0 - p_vis) * 225.0)
        assert (p_vis < 0.05) if hidden else (p_vis > 0.95)
    with pytest.raises(ValueError, match="sigma_nlos_m"):
        MappedPseudorange(pr, street, 0.0)
    with pytest.raises(ValueError, match="one satellite"):
        MappedPseudorange(pr, _meas([80.0, 70.0], [90.0, 270.0], [True, True]), 15.0)
