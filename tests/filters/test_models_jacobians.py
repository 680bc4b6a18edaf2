"""Analytic Jacobians of every measurement model and of the error dynamics, against central
finite differences through the same error-state retraction (filters.errorstate.inject)."""

from __future__ import annotations

import numpy as np
import pytest
from fltsim import environment
from scipy.linalg import expm

from filters import so3
from filters.errorstate import (
    ImuNoise,
    StateLayout,
    discretize,
    error_dynamics,
    error_state,
    inject,
    reset_jacobian,
)
from filters.ins import NavState, propagate
from filters.measurements import (
    BaroAltitude,
    GnssPosition,
    GnssVelocity,
    LosMeasurement,
    LosToFather,
    MagHeading,
    Pseudorange,
    tangent_basis,
)
from filters.models import ModelContext, baro, gnss, los, mag, pseudorange
from filters.models.pseudorange import EcefOrigin

LAYOUT = StateLayout.with_clock()
ENV = environment()


def _state(rng) -> NavState:
    return NavState(
        p_n=rng.normal(0, 50, 3), v_n=rng.normal(0, 10, 3),
        q_nb=so3.euler_to_quat(*rng.uniform([-0.5, -0.4, -np.pi], [0.5, 0.4, np.pi])),
        b_g=rng.normal(0, 1e-3, 3), b_a=rng.normal(0, 0.05, 3),
        clock_bias_m=rng.normal(0, 100), clock_drift_mps=rng.normal(0, 1))


def _ctx(rng) -> ModelContext:
    lat, lon = np.radians(40.85), np.radians(14.27)
    sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    C_en = np.array([[-sl * co, -so, -cl * co], [-sl * so, co, -cl * so], [cl, 0.0, -sl]])
    p_e0 = 6.37e6 * np.array([cl * co, cl * so, sl])
    return ModelContext(w_ib_b=rng.normal(0, 0.5, 3), w_ie_n=ENV.w_ie_n,
                        ecef=EcefOrigin(C_en=C_en, p_e0=p_e0))


def _fd_jacobian(model, state, meas, ctx, eps=1e-6):
    n = LAYOUT.dim
    cols = []
    for i in range(n):
        d = np.zeros(n)
        d[i] = eps
        yp = model(inject(state, d, LAYOUT), meas, LAYOUT, ctx).y
        ym = model(inject(state, -d, LAYOUT), meas, LAYOUT, ctx).y
        cols.append(-(yp - ym) / (2 * eps))  # y = z ⊖ h  →  H = −∂y/∂δx
    return np.stack(cols, axis=-1)


def _unit(v):
    return v / np.linalg.norm(v)


def _camera_mount(rng):
    # camera looking forward-ish: z_c ≈ x_b, x_c ≈ y_b, y_c ≈ z_b, plus a small misalignment
    C0 = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    return so3.exp(rng.normal(0, 0.05, 3)) @ C0


def _measurements(rng, state, ctx):
    C_bc = _camera_mount(rng)
    rho = rng.normal(0, 60, 3)
    rho[0] += 80.0
    los_c = _unit(C_bc.T @ state.C_nb.T @ rho + rng.normal(0, 0.3, 3))
    pf = state.p_n + rho
    los_f = _unit(C_bc.T @ state.C_nb.T @ (pf - state.p_n) + rng.normal(0, 0.3, 3))
    sat = 2.6e7 * _unit(ctx.ecef.p_e0 / 6.37e6 + rng.normal(0, 0.4, 3))
    rng_geo = np.linalg.norm(sat - ctx.ecef.p_e0)
    return [
        (gnss.position, GnssPosition(0.0, state.p_n + rng.normal(0, 2, 3), 4 * np.eye(3),
                                     lever_arm_b=rng.normal(0, 0.5, 3))),
        (gnss.velocity, GnssVelocity(0.0, state.v_n + rng.normal(0, 0.2, 3),
                                     0.01 * np.eye(3), lever_arm_b=rng.normal(0, 0.5, 3))),
        (mag.heading, MagHeading(0.0, so3.quat_to_euler(state.q_nb)[2] + 0.1, 0.05)),
        (los.chief_los, LosMeasurement(0.0, los_c, 1e-6 * np.eye(2), rho,
                                       np.diag([0.01, 0.02, 0.03]), C_bc, "dep1",
                                       lever_arm_b=rng.normal(0, 0.3, 3))),
        (los.father_los, LosToFather(0.0, los_f, 1e-6 * np.eye(2), pf, 0.5 * np.eye(3), C_bc,
                                     lever_arm_b=rng.normal(0, 0.3, 3))),
        (pseudorange.pseudorange, Pseudorange(0.0, "G05", rng_geo + 30.0, sat, 12.0, 3.0, 2.4,
                                              3.0, lever_arm_b=rng.normal(0, 0.5, 3))),
        (baro.altitude, BaroAltitude(0.0, -state.p_n[2] + 120.0 + 1.0, 1.0, offset=120.0)),
    ]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_measurement_jacobians_match_finite_differences(seed):
    rng = np.random.default_rng(seed)
    state = _state(rng)
    ctx = _ctx(rng)
    for model, meas in _measurements(rng, state, ctx):
        lin = model(state, meas, LAYOUT, ctx)
        if lin.kind == "pr":
            # a ~2e7 m range leaves ~4e-9 m of rounding in y: position and clock steps of 1 m
            # (the range's curvature is 1/r) resolve the Sagnac gradient (~6e-6) to ~1e-9;
            # attitude needs a small step (exp map), so a looser tolerance there
            H_fd = _fd_jacobian(model, state, meas, ctx, eps=1.0)
            att = np.zeros(LAYOUT.dim, bool)
            att[6:9] = True
            np.testing.assert_allclose(lin.H[:, ~att], H_fd[:, ~att], atol=1e-8)
            H_fd = _fd_jacobian(model, state, meas, ctx, eps=1e-3)
            np.testing.assert_allclose(lin.H[:, att], H_fd[:, att], atol=1e-5)
        else:
            H_fd = _fd_jacobian(model, state, meas, ctx)
            scale = max(1.0, float(np.max(np.abs(lin.H))))
            np.testing.assert_allclose(lin.H, H_fd, atol=2e-6 * scale, err_msg=lin.kind)
        assert lin.R.shape == (lin.y.size, lin.y.size)


def test_models_touch_only_their_blocks():
    rng = np.random.default_rng(5)
    state, ctx = _state(rng), _ctx(rng)
    lins = {m.__name__: m(state, meas, LAYOUT, ctx) for m, meas in _measurements(rng, state, ctx)}
    nz = {k: set(np.flatnonzero(np.any(v.H != 0, axis=0))) for k, v in lins.items()}
    assert nz["chief_los"] == {6, 7, 8}  # attitude only: rho comes from DGPS
    assert {0, 1, 2} <= nz["father_los"]  # the position block that makes the son observable
    assert nz["pseudorange"] >= {0, 1, 2, 15} and 16 not in nz["pseudorange"]
    assert nz["altitude"] == {2}


def test_los_noise_includes_baseline_uncertainty():
    """R = R_los + J_ρ R_ρ J_ρᵀ with J_ρ = −∂y/∂ρ checked by finite differences."""
    rng = np.random.default_rng(3)
    state, ctx = _state(rng), _ctx(rng)
    for model, meas, field, cov in [
        (los.chief_los, None, "rho_n", "R_rho"),
        (los.father_los, None, "p_father_n", "R_father"),
    ]:
        meas = next(m for f, m in _measurements(rng, state, ctx) if f is model)
        base = model(state, meas, LAYOUT, ctx)
        J = np.zeros((2, 3))
        for i in range(3):
            d = np.zeros(3)
            d[i] = 1e-5
            kw = dict(meas.__dict__)
            kw[field] = getattr(meas, field) + d
            yp = model(state, type(meas)(**kw), LAYOUT, ctx).y
            kw[field] = getattr(meas, field) - d
            ym = model(state, type(meas)(**kw), LAYOUT, ctx).y
            J[:, i] = -(yp - ym) / 2e-5
        expected = J @ getattr(meas, cov) @ J.T
        np.testing.assert_allclose(base.R - meas.R_los, expected,
                                   atol=1e-6 * float(np.max(np.abs(expected))))


def test_los_residual_is_small_angle_in_tangent_plane():
    rng = np.random.default_rng(4)
    state, ctx = _state(rng), _ctx(rng)
    C_bc = _camera_mount(rng)
    rho = np.array([90.0, 20.0, -10.0])
    u_true = _unit(C_bc.T @ state.C_nb.T @ rho)
    B = tangent_basis(u_true)
    delta = np.array([1e-3, -2e-3])  # rad, along e1, e2
    u_meas = _unit(u_true + B @ delta)
    meas = LosMeasurement(0.0, u_meas, 1e-6 * np.eye(2), rho, 1e-4 * np.eye(3), C_bc)
    y = los.chief_los(state, meas, LAYOUT, ctx).y
    np.testing.assert_allclose(y, delta, atol=1e-6)  # second order in the 2 mrad error


def test_heading_residual_wraps():
    state = NavState(np.zeros(3), np.zeros(3), so3.euler_to_quat(0.0, 0.0, np.pi - 0.01))
    meas = MagHeading(0.0, -np.pi + 0.01, 0.1)
    y = mag.heading(state, meas, LAYOUT, None).y
    np.testing.assert_allclose(y, [0.02], atol=1e-12)


def test_error_state_is_inverse_of_inject():
    rng = np.random.default_rng(6)
    s = _state(rng)
    dx = rng.normal(0, 0.1, LAYOUT.dim)
    np.testing.assert_allclose(error_state(inject(s, dx, LAYOUT), s, LAYOUT), dx, atol=1e-12)


def test_reset_jacobian_matches_finite_differences():
    """δθ⁺ = log(exp(δθ̂ + e) exp(−δθ̂)): ∂δθ⁺/∂e at e = 0 is G's attitude block."""
    rng = np.random.default_rng(7)
    dth = rng.normal(0, 0.2, 3)
    dx = np.zeros(LAYOUT.dim)
    dx[6:9] = dth
    G = reset_jacobian(dx, LAYOUT)[6:9, 6:9]
    J = np.zeros((3, 3))
    for i in range(3):
        e = np.zeros(3)
        e[i] = 1e-6
        fp = so3.log(so3.exp(dth + e) @ so3.exp(-dth))
        fm = so3.log(so3.exp(dth - e) @ so3.exp(-dth))
        J[:, i] = (fp - fm) / 2e-6
    np.testing.assert_allclose(G, J, atol=1e-8)
    np.testing.assert_allclose(G, np.eye(3) + 0.5 * so3.skew(dth), atol=0.02)


def test_error_dynamics_match_mechanization():
    """Φ of (F, dt) against finite differences of one strapdown step through the retraction."""
    rng = np.random.default_rng(8)
    layout = StateLayout()
    s = NavState(rng.normal(0, 10, 3), rng.normal(0, 15, 3),
                 so3.euler_to_quat(0.3, -0.2, 1.0), rng.normal(0, 1e-3, 3), rng.normal(0, 0.1, 3))
    w_b = np.array([0.3, -0.2, 0.5])
    f_b = np.array([1.0, -0.5, -9.5])
    dt = 0.01
    base = propagate(s, w_b, f_b, dt, ENV)
    n = layout.dim
    Phi_fd = np.zeros((n, n))
    for i in range(n):
        d = np.zeros(n)
        d[i] = 1e-6
        ep = error_state(propagate(inject(s, d, layout), w_b, f_b, dt, ENV), base, layout)
        em = error_state(propagate(inject(s, -d, layout), w_b, f_b, dt, ENV), base, layout)
        Phi_fd[:, i] = (ep - em) / 2e-6
    # F at the interval mean: C_nb and f_n = C_nb (f_b − b_a) averaged over the step
    C_mean = 0.5 * (s.C_nb + base.C_nb)
    f_n = 0.5 * (s.C_nb + base.C_nb) @ (f_b - s.b_a)
    noise = ImuNoise(1e-3, 1e-5, 1e-2, 1e-4)
    F, _ = error_dynamics(layout, C_mean, f_n, ENV.w_ie_n, noise)
    Phi, _ = discretize(F, np.zeros((n, n)), dt)
    np.testing.assert_allclose(Phi, Phi_fd, atol=1e-6)


def test_discretize_matches_van_loan():
    rng = np.random.default_rng(9)
    layout = StateLayout.with_clock()
    from filters.errorstate import ClockNoise

    F, Qc = error_dynamics(layout, so3.exp(rng.normal(0, 1, 3)), np.array([1.0, -2.0, -9.8]),
                           ENV.w_ie_n, ImuNoise(2e-3, 3e-5, 2e-2, 5e-4, 300.0, 600.0),
                           ClockNoise.from_allan(2e-19, 2e-20))
    dt = 0.05
    n = layout.dim
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -F
    M[:n, n:] = Qc
    M[n:, n:] = F.T
    E = expm(M * dt)
    Phi_ex = E[n:, n:].T
    Qd_ex = Phi_ex @ E[:n, n:]
    Phi, Qd = discretize(F, Qc, dt)
    np.testing.assert_allclose(Phi, Phi_ex, atol=1e-7)
    d = np.sqrt(np.diag(Qd_ex))
    rel = np.abs(Qd - Qd_ex) / np.outer(d, d)  # error relative to the correlation scale
    assert rel.max() < 1e-3, rel.max()


def test_sagnac_term_matches_rotating_earth_range():
    from fltsim import ecef_origin, exact_range, satellites

    origin = ecef_origin()
    ctx = ModelContext(np.zeros(3), ENV.w_ie_n, origin)
    state = NavState(np.array([30.0, -20.0, -100.0]), np.zeros(3), [1.0, 0, 0, 0])
    p_rx = origin.p_e0 + origin.C_en @ state.p_n
    sagnac = []
    for sat in satellites(origin, [(0, 30), (90, 15), (200, 60), (300, 10)]):
        r = exact_range(sat, p_rx)
        meas = Pseudorange(0.0, "G01", r, sat, 0.0, 0.0, 0.0, 1.0)
        y = pseudorange.pseudorange(state, meas, StateLayout.with_clock(), ctx).y[0]
        assert abs(y) < 2e-3  # first-order Sagnac form vs exact rotation
        sagnac.append(abs(r - np.linalg.norm(sat - p_rx)))
    assert max(sagnac) > 10.0  # the term is not negligible (east/west satellites)
