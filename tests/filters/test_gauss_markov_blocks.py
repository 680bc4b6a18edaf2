"""Gauss–Markov error blocks of the generic layout (father bias, baro and magnetometer biases,
satellite range biases, common atmosphere scales) and the pseudorange-rate model: layout
bookkeeping, finite-difference Jacobians of every model that reads a block, the filter's
propagation of the blocks (exact Gauss–Markov discretisation, nominal decay) and the guarantee
that a layout without blocks is unchanged."""

from __future__ import annotations

import numpy as np
import pytest
from fltsim import environment

from filters import so3
from filters.errorstate import ErrorStateEKF, GaussMarkovBlock, ImuNoise, StateLayout, error_dynamics, inject
from filters.ins import NavState
from filters.measurements import BaroAltitude, LosToFather, MagHeading, Pseudorange
from filters.models import ModelContext, baro, doppler, los, mag, pseudorange
from filters.models.pseudorange import IONO_SCALE, TROPO_SCALE, EcefOrigin, pr_bias_block

ENV = environment()
BLOCKS = (
    GaussMarkovBlock(los.FATHER_BIAS, 3, (1.0, 0.9, 2.0), 600.0),
    GaussMarkovBlock(baro.BARO_BIAS, 1, 1.5, 300.0),
    GaussMarkovBlock(mag.MAG_BIAS, 1, 0.1, 60.0),
    GaussMarkovBlock(IONO_SCALE, 1, 0.7, 1800.0),
    GaussMarkovBlock(TROPO_SCALE, 1, 0.1, None),
    GaussMarkovBlock(pr_bias_block("G05"), 1, 0.8, 1800.0),
)
LAYOUT = StateLayout.with_clock(BLOCKS)


def _state(rng) -> NavState:
    return NavState(
        p_n=rng.normal(0, 50, 3), v_n=rng.normal(0, 10, 3),
        q_nb=so3.euler_to_quat(*rng.uniform([-0.5, -0.4, -np.pi], [0.5, 0.4, np.pi])),
        b_g=rng.normal(0, 1e-3, 3), b_a=rng.normal(0, 0.05, 3),
        clock_bias_m=rng.normal(0, 100), clock_drift_mps=rng.normal(0, 1))


def _ctx(rng, blocks=None) -> ModelContext:
    lat, lon = np.radians(40.85), np.radians(14.27)
    sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    C_en = np.array([[-sl * co, -so, -cl * co], [-sl * so, co, -cl * so], [cl, 0.0, -sl]])
    p_e0 = 6.37e6 * np.array([cl * co, cl * so, sl])
    if blocks is None:
        blocks = {b.name: rng.normal(0, 1, b.size) * np.array(b.sigma) for b in BLOCKS}
    return ModelContext(w_ib_b=rng.normal(0, 0.5, 3), w_ie_n=ENV.w_ie_n,
                        ecef=EcefOrigin(C_en=C_en, p_e0=p_e0), blocks=blocks)


def _fd_jacobian(model, state, meas, ctx, eps=1e-3):
    """−∂y/∂δx: navigation states through the retraction, block states through ctx.blocks
    (``eps`` 1e-3: a 2e7 m range has float resolution 4e-9 m; central differences are exact
    to O(eps²) for these smooth models)."""
    n = LAYOUT.dim
    k0 = LAYOUT.blocks_start
    cols = []
    for i in range(n):
        if i < k0:
            d = np.zeros(n)
            d[i] = eps
            yp = model(inject(state, d, LAYOUT), meas, LAYOUT, ctx).y
            ym = model(inject(state, -d, LAYOUT), meas, LAYOUT, ctx).y
        else:
            name = next(b.name for b in BLOCKS if LAYOUT.block(b.name).start <= i < LAYOUT.block(b.name).stop)
            j = i - LAYOUT.block(name).start
            ys = []
            for sgn in (1.0, -1.0):
                bl = {k: v.copy() for k, v in ctx.blocks.items()}
                bl[name][j] += sgn * eps
                ys.append(model(state, meas, LAYOUT, ctx._replace(blocks=bl)).y)
            yp, ym = ys
        cols.append(-(yp - ym) / (2 * eps))
    return np.stack(cols, axis=-1)


def _sat(rng, p_e0):
    up = p_e0 / np.linalg.norm(p_e0)
    d = up + rng.normal(0, 0.6, 3)
    return p_e0 + 2.2e7 * d / np.linalg.norm(d)


def _measurements(rng, state, ctx):
    C_bc = so3.exp(rng.normal(0, 0.05, 3)) @ np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    rho = np.array([80.0, 10.0, -60.0]) + rng.normal(0, 5, 3)
    u = C_bc.T @ state.C_nb.T @ rho
    u = u / np.linalg.norm(u)
    sat = _sat(rng, ctx.ecef.p_e0)
    lever = rng.normal(0, 0.2, 3)
    return [
        (los.father_los, LosToFather(t=0.0, los_c=u, R_los=1e-6 * np.eye(2), p_father_n=state.p_n + rho,
                                     R_father=0.1 * np.eye(3), C_bc=C_bc, lever_arm_b=rng.normal(0, 0.1, 3))),
        (pseudorange.pseudorange, Pseudorange(t=0.0, sv_id="G05", rho_m=2.2e7, sat_p_e=sat, sat_clock_m=30.0,
                                              iono_m=3.0, tropo_m=4.0, sigma_m=1.0, lever_arm_b=lever)),
        (doppler.pseudorange_rate, doppler.PseudorangeRate(
            t=0.0, sv_id="G05", rate_mps=-300.0, sat_p_e=sat, sat_v_e=rng.normal(0, 2500, 3),
            sat_clock_rate_mps=0.01, sigma_mps=0.05, lever_arm_b=lever)),
        (baro.altitude, BaroAltitude(t=0.0, h=40.0, sigma=0.3, offset=35.0)),
        (mag.heading, MagHeading(t=0.0, yaw=0.3, sigma=0.05)),
    ]


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_block_model_jacobians_match_finite_differences(seed):
    rng = np.random.default_rng(seed)
    state = _state(rng)
    ctx = _ctx(rng)
    for model, meas in _measurements(rng, state, ctx):
        lin = model(state, meas, LAYOUT, ctx)
        H_fd = _fd_jacobian(model, state, meas, ctx)
        scale = max(1.0, float(np.max(np.abs(H_fd))))
        # the pseudorange-rate's position and attitude columns are ~1e-4 (m/s)/m: compare
        # them relative to their own size
        np.testing.assert_allclose(lin.H, H_fd, atol=1e-5 * scale, rtol=1e-4, err_msg=lin.kind)


def test_blocks_enter_the_prediction_with_their_sign():
    rng = np.random.default_rng(7)
    state = _state(rng)
    zero = {b.name: np.zeros(b.size) for b in BLOCKS}
    ctx0 = _ctx(rng, zero)
    for model, meas in _measurements(rng, state, ctx0):
        if model is doppler.pseudorange_rate:
            continue
        lin0 = model(state, meas, LAYOUT, ctx0)
        bl = {k: v.copy() for k, v in zero.items()}
        for b in BLOCKS:
            bl[b.name] = 0.01 * np.arange(1, b.size + 1)
        lin1 = model(state, meas, LAYOUT, ctx0._replace(blocks=bl))
        dx = np.zeros(LAYOUT.dim)
        for b in BLOCKS:
            dx[LAYOUT.block(b.name)] = bl[b.name]
        # y = z − h(x̂ ⊕ δb) ≈ y0 − H δb
        np.testing.assert_allclose(lin1.y, lin0.y - lin0.H @ dx, atol=1e-6, err_msg=lin0.kind)


def test_models_ignore_blocks_they_do_not_have():
    rng = np.random.default_rng(3)
    state = _state(rng)
    ctx = _ctx(rng)
    plain = StateLayout.with_clock()
    for model, meas in _measurements(rng, state, ctx):
        a = model(state, meas, plain, ctx._replace(blocks=None))
        assert a.H.shape == (a.y.size, plain.dim)
    # a satellite without a block gets no bias term
    meas = _measurements(rng, state, ctx)[1][1]
    other = Pseudorange(t=0.0, sv_id="G07", rho_m=meas.rho_m, sat_p_e=meas.sat_p_e, sat_clock_m=meas.sat_clock_m,
                        iono_m=meas.iono_m, tropo_m=meas.tropo_m, sigma_m=1.0)
    lin = pseudorange.pseudorange(state, other, LAYOUT, ctx)
    assert lin.H[0, LAYOUT.block(pr_bias_block("G05"))] == 0.0
    assert lin.H[0, LAYOUT.block(IONO_SCALE)] == pytest.approx(meas.iono_m)


def test_layout_blocks_bookkeeping_and_errors():
    assert LAYOUT.dim == 17 + 8
    assert LAYOUT.blocks_start == 17
    assert LAYOUT.block(los.FATHER_BIAS) == slice(17, 20)
    assert LAYOUT.labels()[17:21] == ["father_bias_0", "father_bias_1", "father_bias_2", "baro_bias"]
    assert LAYOUT.has_block(mag.MAG_BIAS) and not StateLayout.with_clock().has_block(mag.MAG_BIAS)
    with pytest.raises(ValueError, match="no block"):
        LAYOUT.block("nope")
    with pytest.raises(ValueError, match="duplicate"):
        StateLayout.with_clock([BLOCKS[0], BLOCKS[0]])
    with pytest.raises(ValueError, match="duplicate"):
        StateLayout(("clock_bias", "clock_drift"), (GaussMarkovBlock("clock_bias", 1, 1.0),))
    with pytest.raises(ValueError, match="GaussMarkovBlock"):
        StateLayout((), ("father_bias",))
    with pytest.raises(ValueError, match="size"):
        GaussMarkovBlock("x", 0, 1.0)
    with pytest.raises(ValueError, match="sigma"):
        GaussMarkovBlock("x", 2, (1.0, -1.0))
    with pytest.raises(ValueError, match="tau_s"):
        GaussMarkovBlock("x", 1, 1.0, 0.0)
    assert GaussMarkovBlock("x", 3, 2.0).sigma == (2.0, 2.0, 2.0)
    with pytest.raises(ValueError, match="unit: block 'x'"):
        GaussMarkovBlock("x", 1, 1.0, unit=3)
    assert GaussMarkovBlock("x", 1, 1.0).unit == "" and GaussMarkovBlock("x", 1, 1.0, unit="m").unit == "m"


def test_error_dynamics_of_blocks():
    imu = ImuNoise(1e-4, 1e-5, 1e-3, 1e-4)
    F, Qc = error_dynamics(LAYOUT, np.eye(3), np.array([0, 0, -9.8]), ENV.w_ie_n, imu,
                           clock=__import__("filters.errorstate", fromlist=["ClockNoise"]).ClockNoise(1e-2, 1e-2))
    sl = LAYOUT.block(los.FATHER_BIAS)
    np.testing.assert_allclose(np.diag(F[sl, sl]), -1.0 / 600.0)
    np.testing.assert_allclose(np.diag(Qc[sl, sl]), 2.0 * np.square([1.0, 0.9, 2.0]) / 600.0)
    k = LAYOUT.block(TROPO_SCALE)
    assert F[k, k] == 0.0 and Qc[k, k] == 0.0  # a random constant
    k0 = LAYOUT.blocks_start
    assert not np.any(F[:k0, k0:]) and not np.any(F[k0:, :k0])  # decoupled from the navigation


def _filter(layout, P0, blocks0=None):
    from filters.errorstate import ClockNoise

    imu = ImuNoise(1e-4, 1e-5, 1e-3, 1e-4)
    st = NavState(p_n=np.zeros(3), v_n=np.zeros(3), q_nb=np.array([1.0, 0, 0, 0]))
    f = ErrorStateEKF(st, P0, 0.0, ENV, imu, layout=layout, clock_noise=ClockNoise(1e-2, 1e-2),
                      blocks0=blocks0)
    t = np.arange(0, 20001) * 0.01
    f.add_imu_block(t, np.zeros((t.size, 3)), np.tile([0.0, 0.0, -ENV.g_n[2]], (t.size, 1)))
    return f


def test_filter_propagates_blocks_exactly_and_decays_their_nominal():
    layout = StateLayout.with_clock([GaussMarkovBlock("b", 2, (2.0, 0.5), 50.0), GaussMarkovBlock("c", 1, 1.0)])
    P0 = np.eye(layout.dim) * 1e-2
    sb = layout.block("b")
    P0[sb, sb] = np.diag([0.1, 3.0])
    P0[0, sb.start] = P0[sb.start, 0] = 0.02  # a cross-covariance with the position
    f = _filter(layout, P0, {"b": [1.0, -2.0], "c": [0.5]})
    t = 120.0
    f.propagate_to(t)
    d = np.exp(-t / 50.0)
    P = f.P
    np.testing.assert_allclose(np.diag(P[sb, sb]), np.array([0.1, 3.0]) * d * d + np.array([4.0, 0.25]) * (1 - d * d),
                               rtol=1e-9)
    kc = layout.block("c")
    assert P[kc, kc][0, 0] == pytest.approx(1e-2)  # a constant keeps its variance
    np.testing.assert_allclose(f.blocks["b"], np.array([1.0, -2.0]) * d, rtol=1e-9)
    assert f.blocks["c"][0] == pytest.approx(0.5)
    assert abs(P[0, sb.start]) < 0.02 * d + 1e-12  # the cross-covariance decays with the block
    with pytest.raises(ValueError, match="blocks0"):
        _filter(layout, P0, {"b": [1.0]})
    with pytest.raises(ValueError, match="blocks0"):
        _filter(StateLayout.with_clock(), np.eye(17) * 1e-2, {"b": [1.0, 2.0]})


def test_layout_without_blocks_runs_the_same_arithmetic():
    """The 17-state filter and the same filter with a block that no measurement touches agree on
    the navigation covariance (the block only adds decoupled rows and columns)."""
    plain = StateLayout.with_clock()
    withb = StateLayout.with_clock([GaussMarkovBlock("b", 1, 1.0, 100.0)])
    rng = np.random.default_rng(0)
    A = rng.normal(0, 0.1, (17, 17))
    P0 = A @ A.T + 1e-3 * np.eye(17)
    P0b = np.eye(18)
    P0b[:17, :17] = P0
    f1, f2 = _filter(plain, P0), _filter(withb, P0b)
    for f in (f1, f2):
        f.propagate_to(30.0)
    np.testing.assert_allclose(f2.P[:17, :17], f1.P, rtol=1e-12, atol=1e-15)
    assert f1.blocks == {}


def test_pseudorange_rate_small_columns_match_finite_differences():
    """The rate's position (∂e/∂p·w, ~1e-4 (m/s)/m) and lever-arm attitude columns are small
    against its velocity column: check them against the differences on their own scale."""
    rng = np.random.default_rng(11)
    state = _state(rng)
    ctx = _ctx(rng)
    _, meas = _measurements(rng, state, ctx)[2]
    lin = doppler.pseudorange_rate(state, meas, LAYOUT, ctx)
    for sl, eps in ((LAYOUT.p, 1.0), (LAYOUT.att, 1e-4)):  # 1 m: the column is 1e-4 (m/s)/m
        H_fd = _fd_jacobian(doppler.pseudorange_rate, state, meas, ctx, eps=eps)
        np.testing.assert_allclose(lin.H[0, sl], H_fd[0, sl], rtol=2e-2,
                                   atol=2e-2 * float(np.max(np.abs(H_fd[0, sl]))))
    assert float(np.max(np.abs(lin.H[0, LAYOUT.p]))) > 1e-6  # not trivially zero


def test_pseudorange_rate_validation():
    rng = np.random.default_rng(0)
    sat = _sat(rng, _ctx(rng).ecef.p_e0)
    kw = dict(t=0.0, sv_id="G01", rate_mps=1.0, sat_p_e=sat, sat_v_e=np.zeros(3), sat_clock_rate_mps=0.0,
              sigma_mps=0.05)
    doppler.PseudorangeRate(**kw)
    for k, v, msg in (("sigma_mps", 0.0, "sigma_mps"), ("sat_p_e", np.ones(3), "inside the earth"),
                      ("rate_mps", np.nan, "rate_mps"), ("sv_id", "", "sv_id"), ("sat_v_e", np.ones(2), "sat_v_e")):
        with pytest.raises(ValueError, match=msg):
            doppler.PseudorangeRate(**{**kw, k: v})
    with pytest.raises(ValueError, match="EcefOrigin"):
        doppler.pseudorange_rate(_state(rng), doppler.PseudorangeRate(**kw), LAYOUT,
                                 _ctx(rng)._replace(ecef=None))
