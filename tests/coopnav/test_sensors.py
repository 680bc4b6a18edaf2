"""Sensor models: noise statistics against their parameters (unit level, many samples) and the
sensor files of simulated flights against their sensor.yaml (flight level)."""

from __future__ import annotations

import numpy as np
import pytest

from coopnav.sim.sensors import (
    AhrsParams,
    BaroParams,
    CameraTiming,
    ImuParams,
    LinkParams,
    MagParams,
    camera_times,
    gauss_markov,
    isa_pressure,
    mount_misalignment,
    simulate_ahrs,
    simulate_baro,
    simulate_imu,
    simulate_link,
    simulate_mag,
)
from coopnav.sim.trajectory import TrajectorySample
from filters import so3


def _static(n: int, dt: float, rpy=(0.05, -0.03, 0.3)) -> TrajectorySample:
    t = np.arange(n) * dt
    C = np.broadcast_to(so3.euler_to_dcm(*rpy), (n, 3, 3)).copy()
    z = np.zeros((n, 3))
    return TrajectorySample(t=t, p_n=z, v_n=z, a_n=z, C_nb=C, w_nb_b=z)


def _wrap(a):
    return np.angle(np.exp(1j * np.asarray(a)))


# ------------------------------------------------------------------------------------- IMU
@pytest.mark.parametrize("rate", [100.0, 400.0])
def test_imu_white_noise_matches_the_densities(rate):
    p = ImuParams(rate_hz=rate)
    rng = np.random.default_rng(1)
    n = 20000
    t = np.arange(n) / rate
    w_true = np.tile([0.1, -0.2, 0.3], (n, 1))
    f_true = np.tile([0.0, 0.0, -9.8], (n, 1))
    out = simulate_imu(p, t, w_true, f_true, rng)
    # Noise = output - truth - (true) bias: std = density * sqrt(rate) (discrete white noise).
    ng = out.w_b - w_true - out.b_g
    na = out.f_b - f_true - out.b_a
    np.testing.assert_allclose(ng.std(axis=0), p.gyroscope_noise_density * np.sqrt(rate), rtol=0.10)
    np.testing.assert_allclose(na.std(axis=0), p.accelerometer_noise_density * np.sqrt(rate), rtol=0.10)
    assert np.abs(ng.mean(axis=0)).max() < 5 * p.gyroscope_noise_density * np.sqrt(rate) / np.sqrt(n)
    # white: no correlation between consecutive samples
    r1 = np.mean(ng[1:] * ng[:-1]) / np.mean(ng * ng)
    assert abs(r1) < 0.03
    # The same figure without the truth biases (first differences cancel the slow bias).
    np.testing.assert_allclose(
        np.diff(out.w_b - w_true, axis=0).std(axis=0) / np.sqrt(2), p.gyroscope_noise_density * np.sqrt(rate), rtol=0.10
    )


def test_imu_turn_on_bias_and_random_walk():
    p = ImuParams()
    rate = p.rate_hz
    rng = np.random.default_rng(2)
    # turn-on bias: N(0, sigma) per axis, drawn per run
    b0g, b0a = [], []
    for _ in range(1500):
        o = simulate_imu(p, np.arange(2) / rate, np.zeros((2, 3)), np.zeros((2, 3)), rng)
        b0g.append(o.b_g[0])
        b0a.append(o.b_a[0])
    np.testing.assert_allclose(np.std(b0g, axis=0), p.gyroscope_turn_on_bias_sigma, rtol=0.10)
    np.testing.assert_allclose(np.std(b0a, axis=0), p.accelerometer_turn_on_bias_sigma, rtol=0.10)
    # random walk: increments of std rw * sqrt(dt)
    n = 20000
    o = simulate_imu(p, np.arange(n) / rate, np.zeros((n, 3)), np.zeros((n, 3)), rng)
    dt = 1.0 / rate
    np.testing.assert_allclose(np.diff(o.b_g, axis=0).std(axis=0), p.gyroscope_random_walk * np.sqrt(dt), rtol=0.10)
    np.testing.assert_allclose(np.diff(o.b_a, axis=0).std(axis=0), p.accelerometer_random_walk * np.sqrt(dt), rtol=0.10)
    # the bias is in the measurements: 1 s means of the output follow it
    m = (o.w_b[: n // 100 * 100].reshape(-1, 100, 3).mean(axis=1)) - o.b_g[: n // 100 * 100].reshape(-1, 100, 3).mean(1)
    assert np.abs(m).max() < 5 * p.gyroscope_noise_density * np.sqrt(rate) / 10
    assert np.abs(o.b_g).max() > 1e-4  # present (turn-on bias 3.5e-3 rad/s)


def test_imu_params_reject_bad_values():
    with pytest.raises(ValueError, match="rate_hz"):
        ImuParams(rate_hz=5.0)
    with pytest.raises(ValueError, match="gyroscope_noise_density"):
        ImuParams(gyroscope_noise_density=-1.0)


def test_imu_files_match_their_sensor_yaml(ft1_dir, open_flight):
    """In a simulated flight the IMU noise and bias random walk are those its sensor.yaml states."""
    fl = open_flight(ft1_dir)
    for v in fl.vehicles:
        y = fl.sensor_yaml(v, "imu0")
        imu, gt = fl.table(v, "imu0"), fl.table(v, "groundtruth")
        assert np.array_equal(imu["t_ns"], gt["t_ns"])
        rate = y["rate_hz"]
        assert np.median(np.diff(imu["t_ns"])) == round(1e9 / rate)
        w = np.stack([imu["w_x"], imu["w_y"], imu["w_z"]], -1)
        a = np.stack([imu["a_x"], imu["a_y"], imu["a_z"]], -1)
        # Second differences remove the bias and (to < 1 %) the smooth true motion; for white
        # noise of std s, std(Δ² x) = s √6.
        sg = np.diff(w, 2, axis=0).std(axis=0) / np.sqrt(6)
        sa = np.diff(a, 2, axis=0).std(axis=0) / np.sqrt(6)
        np.testing.assert_allclose(sg, y["gyroscope_noise_density"] * np.sqrt(rate), rtol=0.10)
        np.testing.assert_allclose(sa, y["accelerometer_noise_density"] * np.sqrt(rate), rtol=0.10)
        bw = np.stack([gt["bw_x"], gt["bw_y"], gt["bw_z"]], -1)
        ba = np.stack([gt["ba_x"], gt["ba_y"], gt["ba_z"]], -1)
        np.testing.assert_allclose(
            np.diff(bw, axis=0).std(axis=0), y["gyroscope_random_walk"] / np.sqrt(rate), rtol=0.10
        )
        np.testing.assert_allclose(
            np.diff(ba, axis=0).std(axis=0), y["accelerometer_random_walk"] / np.sqrt(rate), rtol=0.10
        )
        # turn-on bias present and plausible (|b0| < 5 sigma on every axis)
        assert np.all(np.abs(bw[0]) < 5 * y["gyroscope_turn_on_bias_sigma"]) and np.any(bw[0] != 0)
        assert np.all(np.abs(ba[0]) < 5 * y["accelerometer_turn_on_bias_sigma"]) and np.any(ba[0] != 0)


# ------------------------------------------------------------------------------ magnetometer
def test_magnetometer_heading_error_is_the_configured_one():
    p = MagParams(heading_error_deg=4.0, noise_T=0.0)
    rng = np.random.default_rng(3)
    err, ref = [], []
    for _ in range(60):
        tr = _static(600, 1.0, rpy=(0.05, -0.03, rng.uniform(-np.pi, np.pi)))
        m_b, he = simulate_mag(p, tr, rng)
        # level the measurement with the true attitude, compare its heading with the earth field's
        m_n = np.einsum("nij,nj->ni", tr.C_nb, m_b)
        err.append(_wrap(np.arctan2(m_n[:, 1], m_n[:, 0]) - np.arctan2(p.m_n[1], p.m_n[0])))
        ref.append(he)
        # the field keeps its inclination: the disturbance is horizontal
        np.testing.assert_allclose(m_n[:, 2], p.m_n[2], rtol=1e-9)
    e = np.degrees(np.concatenate(err))
    assert np.sqrt(np.mean(e**2)) == pytest.approx(4.0, rel=0.12)
    np.testing.assert_allclose(np.radians(e), _wrap(np.concatenate(ref)), atol=1e-9)
    # slowly varying (Gauss–Markov, tau 60 s): one-second changes are ~0.18 of the error
    d1 = np.degrees(np.concatenate([np.diff(x) for x in err]))
    assert d1.std() < 0.3 * e.std()


def test_magnetometer_field_and_noise():
    p = MagParams()
    assert np.linalg.norm(p.m_n) == pytest.approx(46e-6)
    assert np.degrees(np.arctan2(p.m_n[2], np.hypot(*p.m_n[:2]))) == pytest.approx(56.0)
    rng = np.random.default_rng(4)
    tr = _static(20000, 0.02)
    m_b, _ = simulate_mag(p, tr, rng)
    assert np.diff(m_b, axis=0).std(axis=0) / np.sqrt(2) == pytest.approx(np.full(3, p.noise_T), rel=0.1)
    with pytest.raises(ValueError, match="field_total_T"):
        MagParams(field_total_T=46.0)  # µT given as T
    with pytest.raises(ValueError, match="heading_error_deg"):
        MagParams(heading_error_deg=90.0)


# ------------------------------------------------------------------------------------ AHRS
def test_ahrs_heading_is_poor_and_tilt_as_configured():
    p = AhrsParams()  # heading bias N(18, 4) deg + 10 deg smooth error; tilt 1 deg; noise 0.1 deg
    rng = np.random.default_rng(5)
    dh, dt_, dd = [], [], []
    for _ in range(60):
        tr = _static(600, 1.0, rpy=(0.02, 0.04, rng.uniform(-np.pi, np.pi)))
        C = simulate_ahrs(p, tr, rng)
        d = _wrap(so3.dcm_to_euler(C) - tr.euler)
        dh.append(d[:, 2])
        dt_.append(d[:, :2])
        dd.append(np.diff(d[:, 2]))
    dh, dt_, dd = (np.degrees(np.concatenate(x)) for x in (dh, dt_, dd))
    # many degrees of heading error: mean = heading_bias_deg, spread from bias sigma and the slow error
    assert dh.mean() == pytest.approx(p.heading_bias_deg, abs=2.0)
    assert dh.std() == pytest.approx(np.hypot(p.heading_bias_sigma_deg, p.heading_sigma_deg), rel=0.2)
    assert np.sqrt(np.mean(dh**2)) > 10.0
    # tilt ≈ configured (slow part and white noise)
    assert np.sqrt(np.mean(dt_**2)) == pytest.approx(np.hypot(p.tilt_sigma_deg, p.noise_deg), rel=0.10)
    # frame-to-frame (1 s) changes are good: a fraction of a degree
    assert dd.std() < 0.1 * dh.std() and dd.std() < 1.0


def test_ahrs_of_a_flight_has_many_degrees_of_heading_error(ft1_dir, open_flight):
    fl = open_flight(ft1_dir)
    ah, gt = fl.table("chief", "ahrs0"), fl.table("chief", "groundtruth")
    i = np.searchsorted(gt["t_ns"], ah["t_ns"])
    assert np.array_equal(gt["t_ns"][i], ah["t_ns"])
    q_a = np.stack([ah["q_w"], ah["q_x"], ah["q_y"], ah["q_z"]], -1)
    q_t = np.stack([gt["q_w"], gt["q_x"], gt["q_y"], gt["q_z"]], -1)[i]
    d = np.degrees(_wrap(so3.quat_to_euler(q_a) - so3.quat_to_euler(q_t)))
    assert np.sqrt(np.mean(d[:, 2] ** 2)) > 5.0  # ft1: bias 17 ± 3 deg + 9 deg slow error
    tilt = np.sqrt(np.mean(d[:, :2] ** 2))
    assert 0.4 < tilt < 2.0  # ft1: sqrt(0.9² + 0.35²) = 0.97 deg


# ------------------------------------------------------------------------------- barometer
def test_barometer_noise_bias_and_pressure():
    p = BaroParams()
    rng = np.random.default_rng(6)
    err, noise = [], []
    for _ in range(40):
        h = np.full(3000, 100.0)
        alt, pr = simulate_baro(p, h, rng)
        err.append(alt - h)
        noise.append(np.diff(alt) / np.sqrt(2))
        np.testing.assert_allclose(pr, isa_pressure(alt))
    assert np.std(np.concatenate(noise)) == pytest.approx(p.noise_m, rel=0.10)
    assert np.sqrt(np.mean(np.concatenate(err) ** 2)) == pytest.approx(np.hypot(p.noise_m, p.bias_sigma_m), rel=0.15)
    assert isa_pressure(np.array([0.0]))[0] == pytest.approx(101325.0)
    assert isa_pressure(np.array([0.0]))[0] - isa_pressure(np.array([1.0]))[0] == pytest.approx(12.0, rel=0.05)
    with pytest.raises(ValueError, match="rate_hz"):
        BaroParams(rate_hz=0.0)


def test_gauss_markov_stationary_statistics():
    rng = np.random.default_rng(7)
    x = gauss_markov(rng, 200000, 0.1, 2.0, 5.0)[:, 0]
    assert x.std() == pytest.approx(2.0, rel=0.1)
    lag = 50  # 5 s = tau: correlation exp(-1)
    assert np.corrcoef(x[:-lag], x[lag:])[0, 1] == pytest.approx(np.exp(-1.0), abs=0.05)
    with pytest.raises(ValueError, match="tau"):
        gauss_markov(rng, 10, 0.1, 1.0, 0.0)


# ------------------------------------------------------------------------------------ camera
def test_camera_times_offset_and_jitter():
    tm = CameraTiming(rate_hz=30.0, time_offset_s=1e-3, jitter_s=0.5e-3, start_s=0.5)
    rng = np.random.default_rng(8)
    t_true, t_stamp = camera_times(tm, 120.0, rng)
    np.testing.assert_allclose(np.diff(t_true), 1 / 30.0, rtol=1e-9)
    assert t_true[0] == 0.5 and t_true[-1] < 120.0 and t_true.size == int(np.ceil((120.0 - 0.5) * 30))
    d = t_stamp - t_true
    assert d.mean() == pytest.approx(1e-3, abs=4 * 0.5e-3 / np.sqrt(d.size))
    assert d.std() == pytest.approx(0.5e-3, rel=0.10)
    assert np.all(np.diff(t_stamp) > 0)


def test_camera_stamps_stay_strictly_increasing_with_a_large_jitter():
    rng = np.random.default_rng(8)
    _, ts = camera_times(CameraTiming(rate_hz=60.0, jitter_s=0.05), 10.0, rng)
    assert np.all(np.diff(ts) > 0)


def test_mount_misalignment_sigma():
    tm = CameraTiming(misalignment_sigma_deg=0.02, mount_rpy_deg=(0.0, 30.0, 0.0))
    rng = np.random.default_rng(9)
    C_true = np.array([mount_misalignment(tm, rng) for _ in range(1500)])
    d = so3.log(tm.C_bc.T @ C_true)
    np.testing.assert_allclose(np.degrees(d.std(axis=0)), 0.02, rtol=0.10)
    assert np.abs(np.degrees(d.mean(axis=0))).max() < 0.002
    # the calibrated mount: pitched up 30 deg, boresight (camera z) along body x rotated up
    z_b = tm.C_bc @ np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(z_b, [np.cos(np.radians(30)), 0.0, -np.sin(np.radians(30))], atol=1e-12)


def test_camera_truth_files(ft1_dir, open_flight):
    fl = open_flight(ft1_dir)
    gt = fl.table("chief", "groundtruth/cam0")
    gy = fl.groundtruth_camera("chief")
    cam_yaml = fl.sensor_yaml("chief", "cam0")
    assert np.array_equal(gt["t_ns"], fl.frame_times("chief"))
    err = (gt["t_ns"] - gt["t_true_ns"]) * 1e-9  # stamp - true exposure: offset + jitter
    assert err.mean() == pytest.approx(-gy["time_offset_true_s"], abs=4 * gy["jitter_std_s"] / np.sqrt(err.size))
    assert err.std() == pytest.approx(gy["jitter_std_s"], rel=0.2)
    np.testing.assert_allclose(np.diff(gt["t_true_ns"]) * 1e-9, 1.0 / cam_yaml["rate_hz"], atol=1e-9)
    # true mount = calibrated mount rotated by a small misalignment (0.02 deg sigma per axis)
    C_cal, C_true = np.asarray(cam_yaml["T_BS"])[:3, :3], np.asarray(gy["T_BS_true"])[:3, :3]
    ang = np.degrees(np.linalg.norm(so3.log(C_cal.T @ C_true)))
    assert 0.0 < ang < 0.02 * 5


# -------------------------------------------------------------------------------------- link
@pytest.mark.parametrize("drop", [0.0, 0.3])
def test_link_drop_outs_and_latency(drop):
    p = LinkParams(rate_hz=1.0, processing_s=0.02, latency_s=0.05, latency_jitter_s=0.03, drop_prob=drop)
    rng = np.random.default_rng(10)
    valid = np.arange(5000.0)
    m = simulate_link(p, valid, rng)
    frac = m.recv_t.size / valid.size
    assert frac == pytest.approx(1.0 - drop, abs=0.03)
    assert np.all(m.valid_t <= m.send_t) and np.all(m.send_t <= m.recv_t)
    np.testing.assert_allclose(m.send_t - m.valid_t, 0.02)
    lat = m.recv_t - m.send_t
    assert lat.min() >= 0.0 and lat.mean() == pytest.approx(0.05, abs=0.005)
    assert np.all(np.diff(m.recv_t) >= 0)
    np.testing.assert_array_equal(valid[m.index], m.valid_t)
    # a large jitter is truncated at zero latency, never negative
    m2 = simulate_link(LinkParams(latency_s=0.0, latency_jitter_s=0.1), valid[:500], rng)
    assert (m2.recv_t - m2.send_t).min() == 0.0


def test_link_broadcast_rate_below_the_solution_rate():
    rng = np.random.default_rng(11)
    m = simulate_link(LinkParams(rate_hz=0.5), np.arange(0.0, 100.0, 0.2), rng)
    assert m.recv_t.size == 50  # every 2 s, the latest solution
    np.testing.assert_allclose(np.diff(m.valid_t), 2.0, atol=1e-9)
    with pytest.raises(ValueError, match="drop_prob"):
        LinkParams(drop_prob=1.0)
    assert simulate_link(LinkParams(), np.zeros(0), rng).recv_t.size == 0


def test_link_file_carries_the_deputy_fix(ft1_dir, open_flight):
    fl = open_flight(ft1_dir)
    link, fix = fl.link("deputy1", "chief"), fl.table("deputy1", "gnss0/fix")
    i = np.searchsorted(fix["t_ns"], link["valid_t_ns"])
    assert np.array_equal(fix["t_ns"][i], link["valid_t_ns"])
    for k in ("lat_deg", "lon_deg", "h", "v_n", "v_e", "v_d"):
        np.testing.assert_array_equal(link[k], fix[k][i])
    for c, s in (("cov_nn", "sigma_n"), ("cov_ee", "sigma_e"), ("cov_dd", "sigma_d")):
        # fix.csv rounds the sigmas to 0.1 mm: |d(sigma^2)| <= 2 sigma 5e-5
        np.testing.assert_allclose(link[c], fix[s][i] ** 2, atol=0, rtol=0.0 + 1.2e-4 / fix[s][i].min())
    assert np.all(link["valid_t_ns"] <= link["send_t_ns"]) and np.all(link["send_t_ns"] <= link["t_ns"])
    # ft1: drop_prob 0, 1 Hz: every fix arrives, 50 ± 10 ms after it was sent
    assert link["t_ns"].size == fix["t_ns"].size
    lat = (link["t_ns"] - link["send_t_ns"]) * 1e-9
    assert lat.mean() == pytest.approx(0.05, abs=0.003) and lat.min() >= 0.0
