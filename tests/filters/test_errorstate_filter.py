"""The generic error-state EKF: convergence and NEES, late measurements, gating, engines."""

from __future__ import annotations

import numpy as np
import pytest
from fltsim import (
    Maneuver,
    ecef_origin,
    environment,
    exact_range,
    ideal_imu,
    noisy_imu,
    satellites,
)

from filters import so3
from filters.consistency import nees_report
from filters.errorstate import (
    ClockNoise,
    ErrorStateEKF,
    ImuNoise,
    StateLayout,
    error_state,
    inject,
)
from filters.ins import NavState
from filters.measurements import BaroAltitude, GnssPosition, GnssVelocity, MagHeading, Pseudorange
from filters.models import gnss

ENV = environment()
NOISE = ImuNoise(gyroscope_noise_density=1e-3, gyroscope_random_walk=2e-5,
                 accelerometer_noise_density=2e-2, accelerometer_random_walk=5e-4)
SIG0 = np.r_[[3.0] * 3, [0.3] * 3, np.radians([1.0, 1.0, 5.0]), [2e-3] * 3, [0.05] * 3]
P0 = np.diag(SIG0**2)
R_POS = np.diag([1.0, 1.0, 2.0]) ** 2
RATE = 100


def _flight(man, T, seed, perturb=True):
    """Truth, noisy IMU, and a perturbed initial estimate drawn from P0."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, T + 1e-9, 1.0 / RATE)
    p, v, C, w, f = ideal_imu(man, t, ENV)
    bg0, ba0 = rng.normal(0, SIG0[9:12]), rng.normal(0, SIG0[12:15])
    wm, fm, bg, ba = noisy_imu(w, f, t, NOISE, rng, bg0, ba0)
    truth0 = NavState(p[0], v[0], so3.dcm_to_quat(C[0]), bg0, ba0)
    est0 = inject(truth0, rng.normal(0, SIG0), StateLayout()) if perturb else truth0
    truth = dict(t=t, p=p, v=v, C=C, bg=bg, ba=ba)
    return rng, truth, (t, wm, fm), est0


def _truth_at(truth, tk):
    k = int(round(tk * RATE))
    return NavState(truth["p"][k], truth["v"][k], so3.dcm_to_quat(truth["C"][k]),
                    truth["bg"][k], truth["ba"][k])


def _gnss(rng, truth, times, vel=False):
    out = []
    for tk in times:
        # off the IMU grid on purpose: the filter must split the interval
        p = np.interp(tk, truth["t"], truth["p"][:, 0]), np.interp(tk, truth["t"],
                                                                   truth["p"][:, 1])
        p = np.array([*p, np.interp(tk, truth["t"], truth["p"][:, 2])])
        out.append(GnssPosition(tk, p + rng.multivariate_normal(np.zeros(3), R_POS), R_POS))
        if vel:  # 0.1 s after the position: same-time updates depend on their order
            tv = tk + 0.1013
            v = np.array([np.interp(tv, truth["t"], truth["v"][:, i]) for i in range(3)])
            out.append(GnssVelocity(tv, v + rng.normal(0, 0.05, 3), 0.05**2 * np.eye(3)))
    return out


def _filter(est0, imu, **kw):
    ekf = ErrorStateEKF(est0, P0, 0.0, ENV, NOISE, **kw)
    ekf.add_imu_block(*imu)
    return ekf


def test_stationary_gnss_converges_with_consistent_nees():
    """10-run Monte Carlo, 60 s, GNSS position at 5 Hz: average NEES inside the 95 % band."""
    man = Maneuver(roll0=0.02, pitch0=-0.03, yaw0=0.7)
    t_out = np.arange(1.0, 60.0, 1.0)
    errs, Ps = [], []
    for seed in range(10):
        rng, truth, imu, est0 = _flight(man, 60.0, seed)
        ekf = _filter(est0, imu)
        est = ekf.run(t_out, _gnss(rng, truth, np.arange(0.2, 60.0, 0.2)))
        e = [error_state(_truth_at(truth, tk),
                         NavState(est.p_n[j], est.v_n[j], est.q_nb[j], est.b_g[j], est.b_a[j]),
                         ekf.layout) for j, tk in enumerate(t_out)]
        errs.append(e)
        Ps.append(est.P)
        assert np.all(est.sigma[-1, 0:3] < 0.2 * SIG0[0:3])  # position σ: 3 m → 0.36–0.45 m
        assert np.all(np.abs(e[-1][0:6]) < 4.0 * est.sigma[-1, 0:6])
    rep = nees_report(np.array(errs), np.array(Ps))
    assert rep.n_runs == 10 and rep.dof == 15
    assert rep.fraction_inside >= 0.9, rep.values
    assert rep.lo < rep.mean < rep.hi


def test_late_measurements_equal_on_time_processing():
    man = Maneuver(radius=150.0, omega=0.15, roll0=0.35, pitch0=0.03)
    rng, truth, imu, est0 = _flight(man, 30.0, 11)
    meas = _gnss(rng, truth, np.arange(0.2, 27.0, 0.2) + 0.0037, vel=True)
    meas += [MagHeading(tk, so3.dcm_to_euler(truth["C"][int(tk * RATE)])[2]
                        + rng.normal(0, 0.03), 0.03) for tk in np.arange(0.5, 27.0, 1.0)]
    meas.sort(key=lambda m: m.t)
    late = rng.random(len(meas)) < 0.3
    arrival = np.array([m.t for m in meas]) + np.where(late, rng.uniform(0.05, 1.5, len(meas)),
                                                       0.0)
    t_out = np.arange(0.1, 29.9, 0.1)

    on_time = _filter(est0, imu)
    a = on_time.run(t_out, meas)
    delayed = _filter(est0, imu)
    b = delayed.run(t_out, meas, arrival_t=arrival)
    assert delayed.late_replayed >= 0.8 * late.sum()
    assert on_time.late_replayed == 0
    for k in ("p_n", "v_n", "q_nb", "b_g", "b_a"):
        np.testing.assert_allclose(getattr(b, k)[-1], getattr(a, k)[-1], atol=1e-9, rtol=0)
    np.testing.assert_allclose(b.P[-1], a.P[-1], atol=1e-12, rtol=1e-9)
    assert delayed.counts == on_time.counts
    # before the late ones arrived the outputs did differ: the test is not vacuous
    assert np.max(np.abs(a.p_n - b.p_n)) > 1e-3


def test_late_measurement_after_explicit_propagate_to():
    man = Maneuver(radius=150.0, omega=0.15, roll0=0.35)
    rng, truth, imu, est0 = _flight(man, 10.0, 15)
    m1, m2 = _gnss(rng, truth, [5.303, 5.912])
    on_time = _filter(est0, imu)
    on_time.update(m1)
    on_time.propagate_to(5.555)
    on_time.update(m2)
    late = _filter(est0, imu)
    late.propagate_to(5.555)
    late.update(m2)
    res = late.update(m1)  # arrives after the filter passed 5.555 and 5.912
    assert res.late and res.accepted and late.late_replayed == 1
    np.testing.assert_array_equal(late.state.p_n, on_time.state.p_n)
    np.testing.assert_array_equal(late.P, on_time.P)
    with pytest.raises(ValueError, match="before the filter time"):
        late.propagate_to(5.0)


def test_outputs_do_not_change_results():
    man = Maneuver(radius=150.0, omega=0.15, roll0=0.35)
    rng, truth, imu, est0 = _flight(man, 10.0, 3)
    meas = _gnss(rng, truth, np.arange(0.2, 9.9, 0.2) + 0.011, vel=True)
    sparse = _filter(est0, imu).run([9.95], meas)
    dense = _filter(est0, imu).run(np.arange(0.005, 9.95, 0.0137).tolist() + [9.95], meas)
    np.testing.assert_allclose(dense.p_n[-1], sparse.p_n[-1], atol=1e-10, rtol=0)
    np.testing.assert_allclose(dense.P[-1], sparse.P[-1], atol=1e-14, rtol=1e-10)


def test_too_late_measurement_is_dropped_and_counted():
    man = Maneuver()
    rng, truth, imu, est0 = _flight(man, 10.0, 4)
    meas = _gnss(rng, truth, np.arange(0.2, 8.0, 0.2))
    ref = _filter(est0, imu, max_lag=0.5)
    ref.run([9.0], meas)
    f = _filter(est0, imu, max_lag=0.5)
    extra = _gnss(rng, truth, [5.0])[0]
    f.run([9.0], meas + [extra], arrival_t=[m.t for m in meas] + [7.0])  # 2 s late
    assert f.too_late == {"GnssPosition": 1}
    np.testing.assert_array_equal(f.state.p_n, ref.state.p_n)


def test_gating_rejects_20_sigma_outlier_and_counts_it():
    man = Maneuver(yaw0=0.3)
    rng, truth, imu, est0 = _flight(man, 25.0, 5)
    meas = _gnss(rng, truth, np.arange(0.2, 20.0, 0.2))
    ref = _filter(est0, imu)
    ref.run([24.0], meas)
    f = _filter(est0, imu)
    f.run([20.0], meas)
    p20 = _truth_at(truth, 20.1).p_n
    res = f.update(GnssPosition(20.1, p20 + np.array([20.0, 0.0, 0.0]), R_POS))  # 20σ north
    assert not res.accepted and res.nis > 300.0 and res.kind == "gnss_pos"
    assert f.counts["gnss_pos"] == {"used": ref.counts["gnss_pos"]["used"],
                                    "rejected": ref.counts["gnss_pos"]["rejected"] + 1}
    assert f.nis_log[-1].accepted is False
    np.testing.assert_array_equal(f.estimate_at(24.0)[0].p_n, ref.estimate_at(24.0)[0].p_n)
    ok = f.update(GnssPosition(24.1, _truth_at(truth, 24.1).p_n + [1.0, 0.0, 0.0], R_POS))
    assert ok.accepted


def test_gate_disabled_accepts_everything():
    man = Maneuver()
    rng, truth, imu, est0 = _flight(man, 5.0, 6, perturb=False)
    f = _filter(est0, imu, gate_prob=1.0)
    res = f.update(GnssPosition(1.0, truth["p"][100] + [200.0, 0.0, 0.0], R_POS))
    assert res.accepted


def test_filterpy_and_joseph_engines_agree():
    man = Maneuver(radius=150.0, omega=0.15, roll0=0.35)
    rng, truth, imu, est0 = _flight(man, 10.0, 7)
    meas = _gnss(rng, truth, np.arange(0.2, 9.9, 0.2), vel=True)
    a = _filter(est0, imu).run([9.9], meas)
    b = _filter(est0, imu, engine="joseph").run([9.9], meas)
    np.testing.assert_allclose(a.p_n, b.p_n, atol=1e-9, rtol=0)
    np.testing.assert_allclose(a.P, b.P, atol=1e-12, rtol=1e-8)


def test_coarse_covariance_step_matches_fine():
    """cov_dt = 0.05 s (default) against a step at every IMU sample: σ within 1 %."""
    man = Maneuver(radius=120.0, omega=-0.2, alt_amp=10.0, alt_freq=0.3, roll0=0.3,
                   roll_amp=0.2, roll_freq=1.0)
    rng, truth, imu, est0 = _flight(man, 20.0, 8)
    meas = _gnss(rng, truth, np.arange(0.2, 19.9, 0.2), vel=True)
    fine = _filter(est0, imu, cov_dt=0.01).run([19.95], meas)
    coarse = _filter(est0, imu).run([19.95], meas)
    np.testing.assert_allclose(coarse.sigma, fine.sigma, rtol=0.01)


def test_pseudoranges_with_clock_states():
    origin = ecef_origin()
    man = Maneuver(alt=-50.0)
    rng, truth, imu, _ = _flight(man, 30.0, 9, perturb=False)
    layout = StateLayout.with_clock()
    clock = ClockNoise.from_allan(2e-19, 2e-20)
    sig0 = np.r_[SIG0, 100.0, 5.0]
    truth0 = NavState(truth["p"][0], truth["v"][0], so3.dcm_to_quat(truth["C"][0]),
                      truth["bg"][0], truth["ba"][0], clock_bias_m=3000.0, clock_drift_mps=1.0)
    est0 = inject(truth0, rng.normal(0, sig0), layout)
    P0c = np.diag(sig0**2)
    sats = satellites(origin, [(10, 70), (80, 35), (160, 25), (240, 40), (300, 20), (200, 75)])
    meas = []
    for tk in np.arange(1.0, 30.0, 1.0):
        p_rx = origin.p_e0 + origin.C_en @ _truth_at(truth, tk).p_n
        clk = 3000.0 + 1.0 * tk
        for j, s in enumerate(sats):
            rho = exact_range(s, p_rx) + clk - 25.0 + 4.0 + 2.3 + rng.normal(0, 2.0)
            meas.append(Pseudorange(tk, f"G{j:02d}", rho, s, 25.0, 4.0, 2.3, 2.0))
    f = ErrorStateEKF(est0, P0c, 0.0, ENV, NOISE, layout=layout, clock_noise=clock, ecef=origin)
    f.add_imu_block(*imu)
    f.run([29.5], meas)
    est = f.state
    assert np.linalg.norm(est.p_n - _truth_at(truth, 29.5).p_n) < 3.0
    assert abs(est.clock_bias_m - (3000.0 + 29.5)) < 6.0
    assert f.counts["pr"]["used"] >= 0.98 * len(meas)
    assert "pr:G03" in f.counts


def test_baro_only_constrains_height():
    man = Maneuver()
    rng, truth, imu, est0 = _flight(man, 10.0, 10)
    f = _filter(est0, imu)
    P_before = f.estimate_at(5.0)[1]
    f.update(BaroAltitude(5.0, 100.0 + 120.0, 0.5, offset=120.0))
    P_after = f.P
    assert P_after[2, 2] < 0.2 * P_before[2, 2]
    np.testing.assert_allclose(P_after[0, 0], P_before[0, 0], rtol=1e-3)


def test_errors_are_reported():
    man = Maneuver()
    rng, truth, imu, est0 = _flight(man, 2.0, 12, perturb=False)
    f = _filter(est0, imu)
    with pytest.raises(ValueError, match="after the last buffered IMU sample"):
        f.update(GnssPosition(3.0, np.zeros(3), R_POS))
    f_no_mag = _filter(est0, imu, models={GnssPosition: gnss.position})
    with pytest.raises(ValueError, match="no model registered for MagHeading"):
        f_no_mag.update(MagHeading(1.0, 0.0, 0.1))
    with pytest.raises(ValueError, match="strictly increasing"):
        f.add_imu(1.0, np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="P0"):
        ErrorStateEKF(est0, -P0, 0.0, ENV, NOISE)
    with pytest.raises(ValueError, match="P0"):
        ErrorStateEKF(est0, P0[:3, :3], 0.0, ENV, NOISE)
    with pytest.raises(ValueError, match="gate_prob"):
        ErrorStateEKF(est0, P0, 0.0, ENV, NOISE, gate_prob=0.0)
    with pytest.raises(ValueError, match="engine"):
        ErrorStateEKF(est0, P0, 0.0, ENV, NOISE, engine="ukf")
    with pytest.raises(ValueError, match="clock"):
        ErrorStateEKF(est0, np.eye(17), 0.0, ENV, NOISE, layout=StateLayout.with_clock())
    with pytest.raises(ValueError, match="cov_dt"):
        ErrorStateEKF(est0, P0, 0.0, ENV, NOISE, cov_dt=-1.0)
    with pytest.raises(ValueError, match="imu"):
        ErrorStateEKF(est0, P0, 0.0, ENV, NOISE).update(GnssPosition(0.5, np.zeros(3), R_POS))
    with pytest.raises(ValueError, match="extras"):
        StateLayout(("clock_bias",))
    with pytest.raises(ValueError, match="extras"):
        StateLayout(("wind",))
    with pytest.raises(ValueError, match="missing"):
        ImuNoise.from_kalibr({"gyroscope_noise_density": 1e-3})
    with pytest.raises(ValueError, match="gyroscope_noise_density"):
        ImuNoise(0.5, 0.0, 0.0, 0.0)  # deg/s/√Hz passed
    f.run([1.5], [])
    with pytest.raises(ValueError, match="before the filter time"):
        f.estimate_at(1.0)


def test_kalibr_noise_and_layout_helpers():
    n = ImuNoise.from_kalibr({"gyroscope_noise_density": 1.6968e-4,
                              "gyroscope_random_walk": 1.9393e-5,
                              "accelerometer_noise_density": 2.0e-3,
                              "accelerometer_random_walk": 3.0e-3, "rate_hz": 200})
    assert n.gyroscope_bias_tau is None and n.accelerometer_noise_density == 2.0e-3
    lay = StateLayout.with_clock()
    assert lay.dim == 17 and lay.index("clock_drift") == 16 and len(lay.labels()) == 17
    with pytest.raises(ValueError, match="no 'clock_bias'"):
        StateLayout().index("clock_bias")


C_BC = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # camera looks along x_b


def _los(rng, C_nb, rho_cam_n, sigma):
    from filters.measurements import tangent_basis

    u = C_BC.T @ C_nb.T @ rho_cam_n
    u = u / np.linalg.norm(u)
    u = u + tangent_basis(u) @ rng.normal(0, sigma, 2)
    return u / np.linalg.norm(u), sigma**2 * np.eye(2)


def test_chief_los_makes_heading_observable():
    """Stationary chief: GNSS alone leaves the heading at its prior; one deputy's LOS + CDGPS
    baseline brings it to the camera's angular resolution."""
    from filters.measurements import LosMeasurement

    man = Maneuver(roll0=0.02, pitch0=-0.03, yaw0=0.7)
    rng, truth, imu, est0 = _flight(man, 20.0, 13)
    gnss_meas = _gnss(rng, truth, np.arange(0.2, 20.0, 0.2))
    rho_true = 90.0 * np.array([np.cos(0.75), np.sin(0.75), -0.1])
    los_meas = []
    for tk in np.arange(0.55, 20.0, 1.0):
        C = truth["C"][int(round(tk * RATE))]
        rho = rho_true + rng.normal(0, 0.02, 3)  # CDGPS, 2 cm
        u, R = _los(rng, C, rho_true, 5e-4)
        los_meas.append(LosMeasurement(tk, u, R, rho, 0.02**2 * np.eye(3), C_BC, "dep1"))
    no_los = _filter(est0, imu)
    no_los.run([19.9], gnss_meas)
    with_los = _filter(est0, imu)
    with_los.run([19.9], sorted(gnss_meas + los_meas, key=lambda m: m.t))
    sig_no = np.degrees(np.sqrt(no_los.P[8, 8]))
    sig_los = np.degrees(np.sqrt(with_los.P[8, 8]))
    err = np.degrees(error_state(_truth_at(truth, 19.9), with_los.state, with_los.layout)[8])
    assert sig_no > 3.0
    assert sig_los < 0.1  # (the gyro's angle random walk between 1 Hz LOS sets the floor)
    assert abs(err) < 4.0 * sig_los
    assert with_los.counts["los:dep1"]["used"] == len(los_meas)
    # a wrong detection 2° off is gated out and counted
    C = truth["C"][int(round(19.95 * RATE))]
    u_bad, R = _los(rng, C @ so3.exp([0.0, 0.0, np.radians(2.0)]), rho_true, 5e-4)
    res = with_los.update(LosMeasurement(19.95, u_bad, R, rho_true, 0.02**2 * np.eye(3), C_BC,
                                         "dep1"))
    assert not res.accepted and res.kind == "los" and res.tag == "dep1"
    assert with_los.counts["los:dep1"]["rejected"] == 1


def test_father_los_constrains_son_position_across_the_line_of_sight():
    from filters.measurements import LosToFather

    man = Maneuver(roll0=0.02, pitch0=-0.03, yaw0=0.7)
    rng, truth, imu, _ = _flight(man, 20.0, 14, perturb=False)
    t0 = truth["t"]
    est0 = NavState(truth["p"][0] + rng.normal(0, 3.0, 3), truth["v"][0],
                    so3.dcm_to_quat(truth["C"][0]), truth["bg"][0], truth["ba"][0])
    P0s = P0.copy()
    P0s[6:9, 6:9] = np.radians(0.05) ** 2 * np.eye(3)  # a well-known attitude
    P0s[9:12, 9:12] = 1e-6**2 * np.eye(3)
    p_father = truth["p"][0] + 100.0 * np.array([np.cos(0.7), np.sin(0.7), -0.2])
    meas = []
    for tk in np.arange(0.5, 20.0, 0.5):
        C = truth["C"][int(round(tk * RATE))]
        u, R = _los(rng, C, p_father - truth["p"][0], 1e-3)
        meas.append(LosToFather(tk, u, R, p_father + rng.normal(0, 0.3, 3),
                                0.3**2 * np.eye(3), C_BC))
    f = ErrorStateEKF(est0, P0s, t0[0], ENV, NOISE)
    f.add_imu_block(*imu)
    f.run([19.9], meas)
    ell = (p_father - truth["p"][0]) / np.linalg.norm(p_father - truth["p"][0])
    Ppp = f.P[0:3, 0:3]
    along = float(np.sqrt(ell @ Ppp @ ell))
    perp = np.sqrt(np.linalg.eigvalsh((np.eye(3) - np.outer(ell, ell)) @ Ppp
                                      @ (np.eye(3) - np.outer(ell, ell)))[1:])
    assert np.all(perp < 1.0)  # from 3 m (0.3 m father, 0.1 m LOS at 100 m, IMU drift)
    assert along > 2.5  # the LOS says nothing about the range
    assert f.counts["los_father"]["used"] == len(meas)


def test_ungated_and_empty_linearisations():
    """A model may exempt its update from the χ² gate (``gated=False``: a pseudo-measurement made
    from the prior, filters.models.shadow) or have nothing to apply (0 rows: not counted)."""
    from dataclasses import dataclass

    from filters.models import Linearization, default_models

    @dataclass(frozen=True)
    class Offset:  # a position "measurement" whose model decides the gating
        t: float
        dy: float
        gated: bool

    def model(state, meas, layout, ctx):
        assert ctx.P is not None and ctx.P.shape == (layout.dim, layout.dim) and not ctx.P.flags.writeable
        if meas.dy == 0.0:
            return Linearization(np.zeros(0), np.zeros((0, layout.dim)), np.zeros((0, 0)), "offset")
        H = np.zeros((1, layout.dim))
        H[0, 0] = 1.0
        return Linearization(np.array([meas.dy]), H, np.array([[1.0]]), "offset", gated=meas.gated)

    man = Maneuver()
    _, _, imu, est0 = _flight(man, 5.0, 7, perturb=False)
    f = ErrorStateEKF(est0, P0, 0.0, ENV, NOISE, models={**default_models(), Offset: model})
    f.add_imu_block(*imu)
    assert not f.update(Offset(1.0, 200.0, True)).accepted  # 200σ: gated out
    p_before = f.estimate_at(1.5)[0].p_n[0]
    r = f.update(Offset(1.5, 200.0, False))
    assert r.accepted and r.nis > 1e3  # logged with its NIS, applied anyway
    assert f.estimate_at(1.5)[0].p_n[0] > p_before + 50.0
    r0 = f.update(Offset(2.0, 0.0, True))
    assert not r0.accepted and r0.dof == 0
    assert f.counts["offset"] == {"used": 1, "rejected": 1}  # the empty one is not counted
