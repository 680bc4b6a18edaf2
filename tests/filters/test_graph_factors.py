"""The graph factors (filters.graph): analytic Jacobians against central finite differences
through GTSAM's own retraction, the same predictions as the EKF models, and the IMU
preintegration against filters.ins."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

gtsam = pytest.importorskip("gtsam")

from fltsim import Maneuver, ecef_origin, environment, ideal_imu, satellites, truth_state  # noqa: E402
from gtsam.symbol_shorthand import B, X  # noqa: E402
from gtsam.symbol_shorthand import V as VEL  # noqa: E402

from filters import so3  # noqa: E402
from filters.errorstate import ClockNoise, ImuNoise, StateLayout  # noqa: E402
from filters.graph import factors as fac  # noqa: E402
from filters.graph.builder import GraphOptions, ImuSeries, NavGraph, keyframe_times  # noqa: E402
from filters.graph.solvers import error_covariance  # noqa: E402
from filters.ins import NavState, integrate  # noqa: E402
from filters.measurements import (  # noqa: E402
    BaroAltitude,
    GnssPosition,
    GnssVelocity,
    LosMeasurement,
    LosToFather,
    MagHeading,
    Pseudorange,
)
from filters.models import ModelContext, baro, doppler, gnss, los, mag, pseudorange  # noqa: E402

ENV = environment()
ECEF = ecef_origin()
NOISE = ImuNoise(1.7e-4, 1.9e-5, 2e-3, 3e-3)
LAYOUT = StateLayout.with_clock()


def _unit(v):
    return v / np.linalg.norm(v)


def _mount(rng):
    C0 = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    return so3.exp(rng.normal(0, 0.05, 3)) @ C0


def _state(rng):
    R = so3.euler_to_dcm(*rng.uniform([-0.5, -0.4, -np.pi], [0.5, 0.4, np.pi]))
    return R, rng.normal(0, 50, 3), rng.normal(0, 10, 3)


def _measurements(rng, R, p):
    C_bc = _mount(rng)
    rho = rng.normal(0, 40, 3)
    rho[0] += 80.0
    rho = R @ rho
    los_c = _unit(C_bc.T @ R.T @ rho + rng.normal(0, 0.05, 3))
    pf = p + rho
    los_f = _unit(C_bc.T @ R.T @ (pf - p) + rng.normal(0, 0.05, 3))
    sat = satellites(ECEF, [(rng.uniform(0, 360), rng.uniform(15, 80))])[0]
    rng_geo = np.linalg.norm(sat - ECEF.p_e0)
    yaw = so3.dcm_to_euler(R)[2]
    return {
        "gnss_pos": GnssPosition(0.0, p + rng.normal(0, 2, 3), 4 * np.eye(3), lever_arm_b=rng.normal(0, 0.5, 3)),
        "gnss_vel": GnssVelocity(0.0, rng.normal(0, 10, 3), 0.01 * np.eye(3), lever_arm_b=rng.normal(0, 0.5, 3)),
        "mag": MagHeading(0.0, yaw + 0.1, 0.05),
        "los": LosMeasurement(0.0, los_c, 1e-6 * np.eye(2), rho, np.diag([0.01, 0.02, 0.03]), C_bc, "dep1",
                              lever_arm_b=rng.normal(0, 0.3, 3)),
        "los_father": LosToFather(0.0, los_f, 1e-6 * np.eye(2), pf, 0.5 * np.eye(3), C_bc,
                                  lever_arm_b=rng.normal(0, 0.3, 3)),
        "pr": Pseudorange(0.0, "G05", rng_geo + 30.0, sat, 12.0, 3.0, 2.4, 3.0, lever_arm_b=rng.normal(0, 0.5, 3)),
        "baro": BaroAltitude(0.0, -p[2] + 121.0, 1.0, offset=120.0),
        # a satellite moving at 3.9 km/s across the line of sight, the receiver's rate 0.3 m/s off
        "prr": doppler.PseudorangeRate(0.0, "G05", float((sat - ECEF.p_e0) @ _sat_velocity(sat) / rng_geo) + 0.3,
                                       sat, _sat_velocity(sat), 0.01, 0.05, lever_arm_b=rng.normal(0, 0.5, 3)),
    }


def _sat_velocity(sat):
    """A circular-orbit velocity (m/s) perpendicular to the satellite's radius."""
    t = np.cross(sat, [0.0, 0.0, 1.0])
    return 3.87e3 * t / np.linalg.norm(t)


def _residual(kind, meas, R, p, v, b_g, w_ib, clock_s):
    """(e, J9, J_bg | None, J_clk | None) of a residual function."""
    if kind == "los":
        return (*fac.chief_los_residual(R, meas), None, None)
    if kind == "los_father":
        return (*fac.father_los_residual(R, p, meas), None, None)
    if kind == "mag":
        return (*fac.mag_residual(R, meas), None, None)
    if kind == "baro":
        return (*fac.baro_residual(R, p, meas), None, None)
    if kind == "gnss_pos":
        return (*fac.gnss_position_residual(R, p, meas), None, None)
    if kind == "gnss_vel":
        e, J, Jg = fac.gnss_velocity_residual(R, v, b_g, w_ib, ENV.w_ie_n, meas)
        return e, J, Jg, None
    if kind == "pr":
        e, J, Jc = fac.pseudorange_residual(R, p, clock_s, meas, ECEF.C_en, ECEF.p_e0)
        return e, J, None, Jc
    if kind == "prr":  # clock_s is the drift (s/s) here
        e, J, Jd = fac.pseudorange_rate_residual(R, p, v, clock_s, meas, ECEF, w_ib)
        return e, J, None, Jd
    raise AssertionError(kind)


KINDS = ("los", "los_father", "mag", "baro", "gnss_pos", "gnss_vel", "pr", "prr")


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("kind", KINDS)
def test_residual_jacobians_match_finite_differences(seed, kind):
    """J9 against central differences of the NavState retraction R Exp(ω), p + R δp, v + R δv."""
    rng = np.random.default_rng(seed)
    R, p, v = _state(rng)
    b_g, w_ib, clk = rng.normal(0, 1e-3, 3), rng.normal(0, 0.5, 3), 1e-5
    meas = _measurements(rng, R, p)[kind]
    e, J9, Jb, Jc = _residual(kind, meas, R, p, v, b_g, w_ib, clk)
    eps = 1e-6 if kind != "pr" else 1e-3

    def ev(d):
        return _residual(kind, meas, R @ so3.exp(d[0:3]), p + R @ d[3:6], v + R @ d[6:9], b_g, w_ib, clk)[0]

    J_fd = np.stack([(ev(eps * u) - ev(-eps * u)) / (2 * eps) for u in np.eye(9)], axis=1)
    scale = max(1.0, float(np.max(np.abs(J9))))
    np.testing.assert_allclose(J9, J_fd, atol=(2e-6 if kind != "pr" else 2e-5) * scale)
    if Jb is not None:
        Jb_fd = np.stack([(_residual(kind, meas, R, p, v, b_g + dd, w_ib, clk)[0]
                           - _residual(kind, meas, R, p, v, b_g - dd, w_ib, clk)[0]) / 2e-6
                          for dd in np.eye(3) * 1e-6], axis=1)
        np.testing.assert_allclose(Jb, Jb_fd, atol=1e-6)
    if Jc is not None:
        d = (_residual(kind, meas, R, p, v, b_g, w_ib, clk + 1e-7)[0]
             - _residual(kind, meas, R, p, v, b_g, w_ib, clk - 1e-7)[0]) / 2e-7
        np.testing.assert_allclose(Jc, d[0], rtol=1e-5)


@pytest.mark.parametrize("kind", KINDS)
def test_residuals_agree_with_the_ekf_models(kind):
    """Same prediction as filters.models (error = −EKF residual) and the same Jacobian once the
    tangents are mapped (δθ_n = R ω_b, δp_n = R δp_b, δv_n = R δv_b)."""
    rng = np.random.default_rng(7)
    R, p, v = _state(rng)
    b_g, w_ib = rng.normal(0, 1e-3, 3), rng.normal(0, 0.5, 3)
    meas = _measurements(rng, R, p)[kind]
    st = NavState.from_dcm(p_n=p, v_n=v, C_nb=R, b_g=b_g, clock_bias_m=150.0, clock_drift_mps=0.8)
    model = {"los": los.chief_los, "los_father": los.father_los, "mag": mag.heading, "baro": baro.altitude,
             "gnss_pos": gnss.position, "gnss_vel": gnss.velocity, "pr": pseudorange.pseudorange,
             "prr": doppler.pseudorange_rate}[kind]
    lin = model(st, meas, LAYOUT, ModelContext(w_ib, ENV.w_ie_n, ECEF))
    clk = (0.8 if kind == "prr" else 150.0) / fac.C_LIGHT
    e, J9, Jb, _ = _residual(kind, meas, R, p, v, b_g, w_ib, clk)
    np.testing.assert_allclose(e, -lin.y, atol=1e-9)
    H = lin.H  # the EKF residual is y = z ⊖ h and H = −∂y/∂δx = ∂e/∂δx
    np.testing.assert_allclose(J9[:, 0:3], H[:, LAYOUT.att] @ R, atol=1e-9)
    np.testing.assert_allclose(J9[:, 3:6], H[:, LAYOUT.p] @ R, atol=1e-9)
    np.testing.assert_allclose(J9[:, 6:9], H[:, LAYOUT.v] @ R, atol=1e-9)
    if Jb is not None:
        np.testing.assert_allclose(Jb, H[:, LAYOUT.bg], atol=1e-12)
    if kind == "los":
        np.testing.assert_allclose(fac.chief_los_covariance(R, meas), lin.R, rtol=1e-9)
    if kind == "los_father":
        np.testing.assert_allclose(fac.father_los_covariance(R, p, meas), lin.R, rtol=1e-9)


# ------------------------------------------------------------------- the factors in a graph


def _imu(duration=2.0, rate=100.0):
    man = Maneuver(radius=150.0, omega=0.15, alt=-120.0, alt_amp=3.0, alt_freq=0.2, roll0=0.3,
                   roll_amp=0.05, roll_freq=0.7, pitch0=0.05)
    t = np.arange(0.0, duration + 1e-9, 1.0 / rate)
    p, v, C, w_b, f_b = ideal_imu(man, t, ENV)
    return man, ImuSeries(t, w_b, f_b)


def _values(rng, nav, k, R, p, v):
    vals = gtsam.Values()
    vals.insert(X(k), gtsam.Pose3(gtsam.Rot3(R), p))
    vals.insert(VEL(k), v)
    vals.insert(B(k), gtsam.imuBias.ConstantBias(rng.normal(0, 0.02, 3), rng.normal(0, 1e-3, 3)))
    vals.insert(fac.clock_key(k), 2e-5)
    vals.insert(fac.drift_key(k), 3e-7)
    return vals


def _perturbed_error(factor, vals, key, d):
    vv = vals.zeroVectors()
    one = gtsam.VectorValues()
    one.insert(key, d)
    vv.update(one)
    return np.asarray(factor.unwhitenedError(vals.retract(vv)))


def _numeric(factor, vals, eps):
    """Central differences of the unwhitened error through Values.retract, per key."""
    out = []
    keys = factor.keys()
    for key in keys:
        dim = vals.zeroVectors().at(key).size
        h = eps.get(chr(gtsam.Symbol(key).chr()), 1e-6)
        cols = [(_perturbed_error(factor, vals, key, h * u) - _perturbed_error(factor, vals, key, -h * u)) / (2 * h)
                for u in np.eye(dim)]
        out.append(np.stack(cols, axis=1))
    return out


def _analytic(factor, vals, cov):
    """Unwhitened Jacobians from the linearised (whitened) factor: A = L J."""
    jf = factor.linearize(vals)
    A, _ = jf.jacobian()
    L = np.linalg.cholesky(np.linalg.inv(cov)).T  # Lᵀ L = cov⁻¹
    J = np.linalg.solve(L, A)
    keys = factor.keys()
    dims = [vals.zeroVectors().at(k).size for k in keys]
    return np.split(J, np.cumsum(dims)[:-1], axis=1)


@pytest.mark.parametrize("offset", [False, True])
@pytest.mark.parametrize("kind", KINDS)
def test_factor_jacobians_through_gtsam(kind, offset):
    """Every factor, at a keyframe and between keyframes (through pim.predict), linearised by
    GTSAM against finite differences of its error through GTSAM's retraction."""
    rng = np.random.default_rng(11)
    man, imu = _imu()
    nav = NavGraph(imu, ENV, NOISE, [0.0, 1.0], clock_noise=ClockNoise(1e-2, 1e-4), ecef=ECEF,
                   options=GraphOptions(robust="none"))
    st = truth_state(man, 0.0)
    R, p, v = st.C_nb, st.p_n + rng.normal(0, 1, 3), st.v_n
    vals = _values(rng, nav, 0, R, p, v)
    t_m = 0.43 if offset else 0.0
    st_m = truth_state(man, t_m)
    meas = _measurements(rng, st_m.C_nb, st_m.p_n)[kind]
    meas = dataclasses.replace(meas, t=t_m)
    est = nav.estimate_from(vals, 0)
    mf = nav.measurement_factor(meas, est)
    assert mf.kind == kind and mf.k == 0
    n_keys = ({"gnss_vel": 3, "pr": 2, "prr": 3}.get(kind, 1) if not offset
              else {"pr": 5, "prr": 4}.get(kind, 3))
    assert len(mf.factor.keys()) == n_keys
    eps = {"x": 1e-6, "v": 1e-6, "b": 1e-6, "c": 1e-12, "d": 1e-11}
    if kind == "pr":  # a 2e7 m range: steps large enough to beat its rounding (4e-9 m)
        eps.update({"x": 1e-4, "v": 1e-3, "b": 1e-4, "c": 1e-9, "d": 1e-9})
    J_num = _numeric(mf.factor, vals, eps)
    J_an = _analytic(mf.factor, vals, mf.cov)
    keys = mf.factor.keys()
    for key, a, n in zip(keys, J_an, J_num):
        scale = max(1.0, float(np.max(np.abs(a))))
        tol = 5e-6 if kind != "pr" else 2e-4
        np.testing.assert_allclose(a, n, atol=tol * scale, err_msg=f"{kind} key {gtsam.Symbol(key).string()}")


def test_pseudorange_gtsam_factor_matches_custom_model():
    """GTSAM's PseudorangeFactorArm (at a keyframe) and our CustomFactor model (between
    keyframes, τ → 0) give the same error: the same Sagnac convention and clock units."""
    rng = np.random.default_rng(3)
    man, imu = _imu()
    nav = NavGraph(imu, ENV, NOISE, [0.0, 1.0], clock_noise=ClockNoise(1e-2, 1e-4), ecef=ECEF,
                   options=GraphOptions(robust="none"))
    st = truth_state(man, 0.0)
    vals = _values(rng, nav, 0, st.C_nb, st.p_n, st.v_n)
    meas = _measurements(rng, st.C_nb, st.p_n)["pr"]
    f = nav.measurement_factor(meas, nav.estimate_from(vals, 0))
    assert isinstance(f.factor, gtsam.PseudorangeFactorArm)
    e_gtsam = np.asarray(f.factor.unwhitenedError(vals))
    e_ours, _, _ = fac.pseudorange_residual(st.C_nb, st.p_n, vals.atDouble(fac.clock_key(0)), meas,
                                            ECEF.C_en, ECEF.p_e0)
    np.testing.assert_allclose(e_gtsam, e_ours, atol=1e-6)


def test_gps_factor_arm_matches_model():
    rng = np.random.default_rng(4)
    man, imu = _imu()
    nav = NavGraph(imu, ENV, NOISE, [0.0, 1.0], options=GraphOptions(robust="none"))
    st = truth_state(man, 0.0)
    vals = _values(rng, nav, 0, st.C_nb, st.p_n, st.v_n)
    meas = _measurements(rng, st.C_nb, st.p_n)["gnss_pos"]
    f = nav.measurement_factor(meas, nav.estimate_from(vals, 0))
    assert isinstance(f.factor, gtsam.GPSFactorArm)
    np.testing.assert_allclose(f.factor.unwhitenedError(vals), fac.gnss_position_residual(st.C_nb, st.p_n, meas)[0],
                               atol=1e-9)


def test_robust_kernel_bounds_an_outlier():
    """Huber and Cauchy down-weight a 20σ residual; a 1σ one is untouched by Huber (below the
    kernel's √χ²₀.₉₉ threshold) and barely touched by Cauchy (which shades every residual)."""
    cov = np.diag([1e-6, 4e-6])
    for kind in ("huber", "cauchy"):
        robust = fac.noise_model(cov, kind)
        gauss = fac.noise_model(cov, "none")
        big = np.array([20e-3, 0.0])
        small = np.array([1e-3, 0.0])
        assert robust.loss(robust.squaredMahalanobisDistance(big)) < 0.5 * gauss.squaredMahalanobisDistance(big)
        np.testing.assert_allclose(robust.loss(robust.squaredMahalanobisDistance(small)),
                                   0.5 * gauss.squaredMahalanobisDistance(small),
                                   rtol=1e-9 if kind == "huber" else 0.06)


def test_clock_factor_jacobians():
    f = fac.clock_factor(0, 1, 0.7, 1e-20, 1e-22)
    vals = gtsam.Values()
    for k, x in ((fac.clock_key(0), 1e-5), (fac.drift_key(0), 2e-7), (fac.clock_key(1), 1.1e-5),
                 (fac.drift_key(1), 1e-7)):
        vals.insert(k, x)
    np.testing.assert_allclose(f.unwhitenedError(vals), [1.1e-5 - 1e-5 - 0.7 * 2e-7, 1e-7 - 2e-7], atol=1e-18)
    J_num = _numeric(f, vals, {"c": 1e-9, "d": 1e-9})
    Q = np.array([[1e-20 * 0.7 + 1e-22 * 0.7**3 / 3, 1e-22 * 0.7**2 / 2], [1e-22 * 0.7**2 / 2, 1e-22 * 0.7]])
    for a, n in zip(_analytic(f, vals, Q), J_num):
        np.testing.assert_allclose(a, n, atol=1e-6)
    with pytest.raises(ValueError, match="dt"):
        fac.clock_factor(0, 1, 0.0, 1e-20, 1e-22)
    with pytest.raises(ValueError, match="clock noise"):
        fac.clock_factor(0, 1, 1.0, 0.0, 0.0)


# ------------------------------------------------------------------------ preintegration


def test_preintegration_matches_filters_ins():
    """GTSAM's prediction (Coriolis/earth rate, re-expressed trapezoid samples) against the
    EKF's strapdown integration over 1 s of a banked turn with the earth rate."""
    man, imu = _imu(duration=1.0)
    nav = NavGraph(imu, ENV, NOISE, [0.0, 1.0])
    st0 = truth_state(man, 0.0, b_g=(1e-3, -2e-3, 5e-4), b_a=(0.02, -0.01, 0.03))
    w = imu.w_b + st0.b_g
    f = imu.f_b + st0.b_a
    imu_b = ImuSeries(imu.t, w, f)
    nav = NavGraph(imu_b, ENV, NOISE, [0.0, 1.0])
    bias = gtsam.imuBias.ConstantBias(st0.b_a, st0.b_g)
    pim = nav.preintegrate(0.0, 1.0, bias, combined=True)
    out = pim.predict(gtsam.NavState(gtsam.Rot3(st0.C_nb), st0.p_n, st0.v_n), bias)
    ref = integrate(st0, imu.t, w, f, ENV)
    assert np.linalg.norm(out.position() - ref.p_n) < 2e-4
    assert np.linalg.norm(out.velocity() - ref.v_n) < 2e-4
    assert np.linalg.norm(so3.log(out.attitude().matrix() @ ref.C_nb.T)) < 3e-6
    # the earth rate matters and both model it: without it GTSAM is off by Ω·1 s
    true1 = truth_state(man, 1.0)
    assert np.linalg.norm(so3.log(ref.C_nb @ true1.C_nb.T)) < 1e-6


def test_keyframe_times_and_errors():
    kf = keyframe_times(0.2, [0.5, 1.5, 2.5, 6.5], 9.0, max_gap_s=1.5)
    assert kf[0] == 0.2 and np.all(np.diff(kf) <= 1.5 + 1e-12) and kf[-1] == 9.0
    assert {0.5, 1.5, 2.5, 6.5} <= set(np.round(kf, 9))
    with pytest.raises(ValueError, match="max_gap_s"):
        keyframe_times(0.0, [], 1.0, max_gap_s=0.0)
    with pytest.raises(ValueError, match="t0, t_end"):
        keyframe_times(2.0, [], 1.0)
    _, imu = _imu()
    with pytest.raises(ValueError, match="keyframes"):
        NavGraph(imu, ENV, NOISE, [0.0, 0.0])
    with pytest.raises(ValueError, match="outside the IMU span"):
        imu.segment(-1.0, 0.5)
    with pytest.raises(ValueError, match="robust"):
        GraphOptions(robust="tukey")
    with pytest.raises(ValueError, match="robust"):
        fac.noise_model(np.eye(2), robust="l1")


def test_priors_and_error_covariance_round_trip():
    """The priors' marginal, mapped back by error_covariance, is the EKF's P0."""
    rng = np.random.default_rng(9)
    _, imu = _imu()
    nav = NavGraph(imu, ENV, NOISE, [0.0, 1.0], clock_noise=ClockNoise(1e-2, 1e-4), ecef=ECEF)
    R = so3.euler_to_dcm(0.1, -0.05, 2.0)
    st = NavState.from_dcm(p_n=[1, 2, -100], v_n=[10, 0, 0], C_nb=R, clock_bias_m=300.0, clock_drift_mps=2.0)
    A = rng.normal(size=(6, 6))
    Pxp = A @ A.T + np.eye(6)  # position–attitude block with cross terms
    P0 = np.diag(rng.uniform(0.1, 1.0, LAYOUT.dim))
    idx = np.r_[0:3, 6:9]
    P0[np.ix_(idx, idx)] = Pxp
    fs, vals = nav.priors(st, P0, LAYOUT)
    g = gtsam.NonlinearFactorGraph()
    for f in fs:
        g.add(f)
    marg = gtsam.Marginals(g, vals)
    from filters.graph.solvers import _joint

    P = error_covariance(R, _joint(marg, nav.keys_of(0)), LAYOUT)
    np.testing.assert_allclose(P, P0, rtol=1e-6, atol=1e-9)
    bad = P0.copy()
    bad[0, 3] = bad[3, 0] = 0.05
    with pytest.raises(ValueError, match="cross-covariance"):
        nav.priors(st, bad, LAYOUT)
    with pytest.raises(ValueError, match="layout"):
        nav.priors(st, np.eye(15), StateLayout())
