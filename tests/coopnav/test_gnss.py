"""Tests of the GNSS simulator: orbits, masks, observables, single-point and relative solvers."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from coopnav.geodesy import C_LIGHT, OMEGA_IE, Origin, ecef_to_ned, ned_to_ecef
from coopnav.paths import data_path
from coopnav.sim.gnss import (
    CARR_FIXED,
    CARR_NONE,
    LAMBDA_L1,
    CanyonMask,
    ConstellationErrorParams,
    ElevationMask,
    RawObservations,
    ReceiverErrorParams,
    ReceiverInput,
    RelativeParams,
    SolverParams,
    cdgps_baseline,
    dgps_baseline,
    draw_common_errors,
    gps_seconds,
    load_almanac,
    rotate_earth,
    satellite_states,
    simulate_gnss,
    simulate_receiver,
    solve_single_point,
)
from coopnav.sim.gnss.atmosphere import (
    iono_obliquity,
    klobuchar_delay,
    tropo_mapping,
    tropo_zenith_delay,
)

ORIGIN = Origin(40.85, 14.27, 50.0)  # Naples: the seed paper's test area
DAY4_S = 4 * 86400.0  # Thursday of almanac week 2300 (toa 405504 s = day 4 + 16.6 h)
K = 300  # 300 s at 1 Hz
START_HOURS = (1.0, 5.0, 9.0, 13.0, 17.0, 21.0)  # one flight per seed, spread over the day


@pytest.fixture(scope="module")
def alm():
    return load_almanac()


def t0_at(hour: float) -> float:
    return gps_seconds(2300, DAY4_S + hour * 3600.0)


def static_base(t):
    p_n = np.zeros((t.size, 3))
    p_n[:, 2] = -1.5
    return p_n, np.zeros_like(p_n)


def circling_rover(t, radius=100.0, speed=10.0, height=30.0):
    """Rover on a circle of ``radius`` around the base: the baseline stays ~100 m."""
    w = speed / radius
    p_n = np.stack([radius * np.cos(w * t), radius * np.sin(w * t), -height + 0 * t], -1)
    v_n = np.stack([-speed * np.sin(w * t), speed * np.cos(w * t), 0 * t], -1)
    return p_n, v_n


def receiver(name, t, p_n, v_n, **kw):
    return ReceiverInput(name, t, ned_to_ecef(p_n, ORIGIN), v_n @ ORIGIN.C_en.T, **kw)


@pytest.fixture(scope="module")
def pair_flights(alm):
    """Six 300 s flights (one per seed and start hour) of a static base and a moving rover."""
    t = np.arange(float(K))
    pb, vb = static_base(t)
    pr, vr = circling_rover(t)
    recs = [receiver("base", t, pb, vb), receiver("rover", t, pr, vr)]
    flights = []
    for seed, hour in enumerate(START_HOURS):
        out = simulate_gnss(alm, recs, t0_at(hour), ORIGIN, np.random.default_rng(seed))
        flights.append(dict(out=out, recs=recs, p_n=(pb, pr), v_n=(vb, vr)))
    return flights


def rms(x, axis=None):
    return float(np.sqrt(np.nanmean(np.square(x), axis=axis))) if axis is None else \
        np.sqrt(np.nanmean(np.square(x), axis=axis))


# ------------------------------------------------------------------------------------------
# Almanac and orbits
# ------------------------------------------------------------------------------------------


def test_shipped_almanac_is_a_realistic_constellation(alm):
    assert data_path("gnss", "gps_almanac.yaml").is_file()
    assert alm.n_sat == 31 and np.all(alm.health == 0)
    assert np.all(np.abs(alm.sqrt_a - 5153.6) < 1.0)
    assert np.all((alm.e >= 0.001) & (alm.e <= 0.02))
    assert np.all(np.abs(np.degrees(alm.i0) - 55.0) <= 3.0)
    assert np.all(np.abs(alm.af0) < 1e-3) and np.all(np.abs(alm.af1) < 1e-10)
    # Six planes 60 deg apart: node longitudes at toa cluster in 6 groups.
    node = np.degrees(alm.omega0 - OMEGA_IE * alm.toa_s) % 60.0
    spread = np.degrees(np.angle(np.mean(np.exp(1j * np.radians(node * 6.0))))) / 6.0
    assert np.all(np.abs(((node - spread + 30.0) % 60.0) - 30.0) < 3.0)


def test_orbit_radius_period_velocity_and_clock(alm):
    t = alm.toa_gps_s[0] + np.arange(0.0, 86400.0, 900.0)
    p, v, clk, drift = satellite_states(alm, t)
    assert p.shape == (31, t.size, 3) and clk.shape == (31, t.size)
    r = np.linalg.norm(p, axis=-1)
    a = alm.sqrt_a[:, None] ** 2
    assert np.all(r > a * (1 - alm.e[:, None]) - 1.0) and np.all(r < a * (1 + alm.e[:, None]) + 1.0)
    assert r.min() > 25.9e6 and r.max() < 27.2e6
    # Period: with the node regression switched off, the inertial position repeats.
    frozen = dataclasses.replace(alm, omega_dot=np.zeros(31))
    period = 2 * np.pi * np.sqrt(alm.sqrt_a**6 / 3.986005e14)
    assert np.all(np.abs(period - 43082.0) < 30.0)  # 11 h 58 min
    t_a = np.full((31, 1), alm.toa_gps_s[0])
    pa, *_ = satellite_states(frozen, t_a)
    pb, *_ = satellite_states(frozen, t_a + period[:, None])
    pb_inertial = rotate_earth(pb, -OMEGA_IE * period[:, None])  # back to the frame at t_a
    assert np.max(np.linalg.norm(pb_inertial - pa, axis=-1)) < 1e-3
    # Velocity and clock drift are the derivatives of position and clock.
    h = 0.5
    pp, _, cp, _ = satellite_states(alm, t + h)
    pm, _, cm, _ = satellite_states(alm, t - h)
    assert np.max(np.abs((pp - pm) / (2 * h) - v)) < 1e-3
    assert np.max(np.abs((cp - cm) / (2 * h) - drift)) < 1e-15
    assert np.all(np.abs(np.linalg.norm(v, axis=-1) - 3000.0) < 1000.0)  # ECEF ~ 2.6-3.9 km/s
    # Per-satellite transmit times (S, M) give the same as a shared (M,) grid.
    p2, *_ = satellite_states(alm, np.broadcast_to(t, (31, t.size)))
    np.testing.assert_array_equal(p2, p)


def _visible_counts(alm, lat, lon, t):
    o = Origin(lat, lon, 0.0)
    p, *_ = satellite_states(alm, t)
    los_n = (p - o.p_e) @ o.C_en
    el = np.arcsin(-los_n[..., 2] / np.linalg.norm(los_n, axis=-1))
    return (el > np.radians(10.0)).sum(axis=0)


def test_at_least_six_satellites_above_10deg_at_mid_latitudes(alm):
    t = t0_at(0.0) + np.arange(0.0, 86400.0, 120.0)
    for lat, lon in ((40.85, 14.27), (45.0, -90.0), (50.0, 0.0), (-35.0, 150.0)):
        n = _visible_counts(alm, lat, lon, t)
        assert n.min() >= 6, (lat, lon, n.min())
        assert 7.5 < n.mean() < 11.0  # real GPS: ~8-10 above 10 deg
    # Over a grid of mid-latitude sites, 6+ satellites at least 99.5 % of the time.
    t = t0_at(0.0) + np.arange(0.0, 86400.0, 300.0)
    frac = [np.mean(_visible_counts(alm, la, lo, t) >= 6)
            for la in (-55, -40, 35, 50) for lo in range(-180, 180, 30)]
    assert np.mean(frac) > 0.995


# ------------------------------------------------------------------------------------------
# Atmosphere and masks
# ------------------------------------------------------------------------------------------


def test_atmosphere_models_have_textbook_values():
    # Klobuchar at night (local 02:00), zenith: 5 ns times F(90 deg) = 1.000432.
    night = klobuchar_delay(0.7, 0.0, np.pi / 2, 0.0, 2 * 3600.0, (1e-8, 0, 0, 0),
                            (1e5, 0, 0, 0))
    assert night == pytest.approx(C_LIGHT * 5e-9 * (1 + 16 * 0.03**3), rel=1e-9)
    day = klobuchar_delay(0.7, 0.0, np.pi / 2, 0.0, 14 * 3600.0, (1e-8, 0, 0, 0),
                          (1e5, 0, 0, 0))
    assert day == pytest.approx(C_LIGHT * 1.5e-8 * (1 + 16 * 0.03**3), rel=1e-9)
    assert 2.6 < float(iono_obliquity(np.radians(10.0))) < 2.9
    assert float(iono_obliquity(np.pi / 2)) == pytest.approx(1.0)
    z0, z1000 = tropo_zenith_delay(np.array([0.0, 1000.0]), 0.7)
    assert 2.3 < z0 < 2.5 and z1000 < z0 - 0.2
    assert float(tropo_mapping(np.pi / 2)) == pytest.approx(1.0, abs=2e-3)
    assert 5.0 < float(tropo_mapping(np.radians(10.0))) < 6.0


def test_canyon_mask_geometry():
    m = CanyonMask(width_m=20.0, wall_height_m=60.0, axis_azimuth_deg=30.0)
    axis = np.radians(30.0)
    centre = np.array([0.0, 0.0, -20.0])
    az = np.array([axis + np.pi / 2, axis - np.pi / 2, axis, axis + np.pi, axis + np.pi / 6])
    el = m.obstruction_elevation(az, centre)
    np.testing.assert_allclose(el[:2], np.arctan(40.0 / 10.0))
    np.testing.assert_allclose(el[2:4], 0.0, atol=1e-12)
    np.testing.assert_allclose(el[4], np.arctan(40.0 / (10.0 / 0.5)))
    # 5 m right of the centreline: right wall 5 m away, left wall 15 m.
    right = np.array([-5.0 * np.sin(axis), 5.0 * np.cos(axis), -20.0])
    np.testing.assert_allclose(m.obstruction_elevation(az[:2], right),
                               np.arctan([40.0 / 5.0, 40.0 / 15.0]))
    # Above the walls: only the cut-off.
    above = np.array([0.0, 0.0, -61.0])
    np.testing.assert_allclose(m.blocking_elevation(az, above), np.radians(10.0))
    # Vectorised over epochs: p_n (K, 3) with azimuth (K, S).
    p = np.stack([centre, above])
    b = m.blocking_elevation(np.stack([az, az]), p)
    assert b.shape == (2, 5)
    np.testing.assert_allclose(b[1], np.radians(10.0))
    assert ElevationMask(15.0).visible(np.radians([14.0, 16.0]), az[:2], centre).tolist() \
        == [False, True]


def test_canyon_cuts_the_sky_below_the_walls_only(alm):
    t = np.arange(float(K))
    mask = CanyonMask(width_m=20.0, wall_height_m=60.0, axis_azimuth_deg=30.0)
    axis = np.radians(30.0)
    along = np.stack([np.cos(axis) * 2 * t, np.sin(axis) * 2 * t, 0 * t], -1)
    v = np.tile([2 * np.cos(axis), 2 * np.sin(axis), 0.0], (K, 1))
    son = along + [0.0, 0.0, -20.0]
    father = along + [0.0, 0.0, -80.0]
    counts_son, counts_father = [], []
    for hour in START_HOURS:
        out = simulate_gnss(alm, [receiver("son", t, son, v, mask=mask,
                                           params=ReceiverErrorParams(multipath_scale=4.0)),
                                  receiver("father", t, father, v, mask=mask)],
                            t0_at(hour), ORIGIN, np.random.default_rng(7))
        counts_son.append(out[0].truth.num_visible)
        counts_father.append(out[1].truth.num_visible)
    frac_le3 = np.mean(np.concatenate(counts_son) <= 3)
    assert frac_le3 > 0.8  # measured: 1.00 over six start hours
    assert np.concatenate(counts_father).min() >= 6


# ------------------------------------------------------------------------------------------
# Observables
# ------------------------------------------------------------------------------------------


def _rows_epoch(raw, t):
    return np.searchsorted(t, raw.t_s)


def test_observation_equations_and_sagnac(pair_flights):
    f = pair_flights[0]
    for s, rec in zip(f["out"], f["recs"]):
        raw, tr = s.raw, s.truth
        k = _rows_epoch(raw, rec.t_s)
        p_rx = rec.p_e[k]
        geo = np.linalg.norm(raw.sv_p_e - p_rx, axis=1)  # the docstring's recipe
        assert np.all(raw.elevation > np.radians(10.0))
        # sv_p_e is the broadcast position at the transmit time t - tau, rotated into the
        # ECEF frame of the reception time (independent re-computation from the almanac).
        tau = tr.geometric_range_m / C_LIGHT
        alm = load_almanac()
        j = np.searchsorted(alm.prn, raw.sv_id)
        t_tx = raw.t0_gps_s + raw.t_s - tau
        t_grid = np.full((alm.n_sat, raw.t_s.size), t_tx[0])
        t_grid[j, np.arange(raw.t_s.size)] = t_tx
        p_all, v_all, clk_all, _ = satellite_states(alm, t_grid)
        p_tx = p_all[j, np.arange(raw.t_s.size)]
        np.testing.assert_allclose(rotate_earth(p_tx, OMEGA_IE * tau), raw.sv_p_e, atol=1e-3)
        np.testing.assert_allclose(
            rotate_earth(v_all[j, np.arange(raw.t_s.size)], OMEGA_IE * tau), raw.sv_v_e,
            atol=1e-6)
        np.testing.assert_allclose(C_LIGHT * clk_all[j, np.arange(raw.t_s.size)],
                                   raw.sv_clock_m, atol=1e-6)
        np.testing.assert_allclose(geo + tr.ephemeris_range_m, tr.geometric_range_m, atol=1e-6)
        assert np.all(np.abs(tr.ephemeris_range_m) < 3.0)
        # Pseudorange minus clocks and delays is the geometric range to within the noise.
        res = (raw.pseudorange_m - tr.clock_bias_m[k] + raw.sv_clock_m + tr.sv_clock_error_m
               - tr.iono_m - tr.tropo_m - tr.ephemeris_range_m - tr.code_multipath_m - geo)
        np.testing.assert_allclose(res, tr.code_noise_m, atol=1e-6)
        assert 0.05 < np.std(tr.code_noise_m) < 1.0
        # The earth rotation is in sv_p_e: ignoring it costs tens of metres...
        tau = geo / C_LIGHT
        p_tx_frame = rotate_earth(raw.sv_p_e, -OMEGA_IE * tau)
        no_sagnac = np.linalg.norm(p_tx_frame - p_rx, axis=1)
        assert np.max(np.abs(no_sagnac - geo)) > 10.0
        # ...and RTKLIB's geodist (transmit-frame position + Sagnac term) gives it back.
        sagnac = OMEGA_IE * (p_tx_frame[:, 0] * p_rx[:, 1] - p_tx_frame[:, 1] * p_rx[:, 0])
        np.testing.assert_allclose(no_sagnac + sagnac / C_LIGHT, geo, atol=1e-3)


def test_carrier_phase_and_doppler_signs(pair_flights):
    s, rec = pair_flights[1]["out"][1], pair_flights[1]["recs"][1]
    raw, tr = s.raw, s.truth
    # Phase minus code: -2 I (iono advances phase, delays code) plus receiver errors.
    diff = LAMBDA_L1 * (raw.carrier_phase_cycles - tr.ambiguity_cycles) - raw.pseudorange_m
    rest = diff + 2.0 * tr.iono_m + tr.code_multipath_m + tr.code_noise_m - tr.phase_multipath_m
    assert np.max(np.abs(rest)) < 0.05
    # Integrated Doppler follows the phase (Doppler positive when the range shrinks). The
    # receiver clock is removed from both: its white-frequency noise (TCXO, ~10 cm in 1 s)
    # moves the phase between epochs but not the instantaneous Doppler.
    k = _rows_epoch(raw, rec.t_s)
    for sv in np.unique(raw.sv_id)[:4]:
        r = raw.sv_id == sv
        dphi = np.diff(LAMBDA_L1 * raw.carrier_phase_cycles[r] - tr.clock_bias_m[k[r]])
        dopp = (-LAMBDA_L1 * 0.5 * (raw.doppler_hz[r][1:] + raw.doppler_hz[r][:-1])
                - 0.5 * (tr.clock_drift_m_s[k[r]][1:] + tr.clock_drift_m_s[k[r]][:-1]))
        assert np.min(np.abs(dphi)) > 1.0  # satellites move: metres per second
        assert rms(dphi - dopp) < 0.05
    # Pseudorange rate model of the docstring, against the truth clock drift.
    u = raw.sv_p_e - rec.p_e[k]
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    prr = -LAMBDA_L1 * raw.doppler_hz + raw.sv_clock_drift_m_s
    pred = np.einsum("ij,ij->i", u, raw.sv_v_e - rec.v_e[k]) + tr.clock_drift_m_s[k]
    assert rms(prr - pred) < 0.06


def test_common_errors_are_common_and_receiver_errors_are_not(pair_flights):
    b, r = pair_flights[2]["out"]
    key_b = {(t, sv): i for i, (t, sv) in enumerate(zip(b.raw.t_s, b.raw.sv_id))}
    pairs = np.array([(key_b[(t, sv)], j) for j, (t, sv) in enumerate(zip(r.raw.t_s, r.raw.sv_id))
                      if (t, sv) in key_b])
    ib, ir = pairs[:, 0], pairs[:, 1]
    assert np.max(np.abs(b.truth.iono_m[ib] - r.truth.iono_m[ir])) < 0.01
    assert np.max(np.abs(b.truth.sv_clock_error_m[ib] - r.truth.sv_clock_error_m[ir])) < 1e-4
    assert np.max(np.abs(b.truth.ephemeris_range_m[ib] - r.truth.ephemeris_range_m[ir])) < 0.01
    assert np.std(b.truth.iono_m[ib] - b.raw.iono_model_m[ib]) > 0.3  # a real model error
    mp_b, mp_r = b.truth.code_multipath_m[ib], r.truth.code_multipath_m[ir]
    assert abs(np.corrcoef(mp_b, mp_r)[0, 1]) < 0.2


def test_broadcast_iono_removes_about_half_of_the_delay(pair_flights):
    true = np.concatenate([f["out"][0].truth.iono_m for f in pair_flights])
    model = np.concatenate([f["out"][0].raw.iono_model_m for f in pair_flights])
    residual = rms(true - model) / rms(true)
    assert 0.3 < residual < 0.6


def test_same_seed_same_tables_other_seed_different(alm):
    t = np.arange(60.0)
    pb, vb = static_base(t)
    pr, vr = circling_rover(t)
    recs = [receiver("base", t, pb, vb), receiver("rover", t, pr, vr)]

    def run(seed):
        return simulate_gnss(alm, recs, t0_at(9.0), ORIGIN, np.random.default_rng(seed))

    a, b, c = run(3), run(3), run(4)
    for x, y, z in zip(a, b, c):
        ca, cb, cc = x.raw.columns(), y.raw.columns(), z.raw.columns()
        for name in ca:
            np.testing.assert_array_equal(ca[name], cb[name])
        np.testing.assert_array_equal(x.truth.clock_bias_m, y.truth.clock_bias_m)
        assert not np.array_equal(ca["pseudorange_m"], cc["pseudorange_m"])
        assert not np.array_equal(ca["carrier_phase_cycles"], cc["carrier_phase_cycles"])


def test_raw_columns_round_trip(pair_flights):
    raw = pair_flights[0]["out"][0].raw
    back = RawObservations.from_columns(raw.columns(), raw.name, raw.t0_gps_s)
    for f in dataclasses.fields(raw):
        np.testing.assert_array_equal(getattr(back, f.name), getattr(raw, f.name))


def test_new_ambiguity_and_lock_time_after_reacquisition(alm):
    """Up above the walls, down into the canyon, up again: blocked satellites restart."""
    t = np.arange(180.0)
    h = np.where((t >= 60) & (t < 120), 20.0, 80.0)
    p_n = np.stack([0 * t, 0 * t, -h], -1)
    mask = CanyonMask(width_m=20.0, wall_height_m=60.0)
    raw, tr = simulate_receiver(alm, draw_common_errors(alm, np.random.default_rng(0)),
                                receiver("r", t, p_n, np.zeros_like(p_n), mask=mask),
                                t0_at(9.0), ORIGIN, np.random.default_rng(1))
    restarted = 0
    for sv in np.unique(raw.sv_id):
        r = raw.sv_id == sv
        ts, lock, amb = raw.t_s[r], raw.lock_time_s[r], tr.ambiguity_cycles[r]
        gap = np.flatnonzero(np.diff(ts) > 1.5)
        assert np.all(np.diff(lock)[np.diff(ts) <= 1.5] == pytest.approx(1.0))
        for g in gap:
            restarted += 1
            assert lock[g + 1] == 0.0
            assert amb[g + 1] != amb[g]
        # constant within a pass
        segments = np.split(amb, gap + 1)
        assert all(np.all(seg == seg[0]) for seg in segments)
    assert restarted >= 3


# ------------------------------------------------------------------------------------------
# Single-point solution
# ------------------------------------------------------------------------------------------


def _fix_errors(pair_flights):
    err, sig, verr, vsig, clk = [], [], [], [], []
    for f in pair_flights:
        for s, rec, p_n in zip(f["out"], f["recs"], f["p_n"]):
            fix = solve_single_point(s.raw)
            assert np.all(fix.valid)
            err.append(ecef_to_ned(fix.p_e, ORIGIN) - p_n)
            sig.append(np.stack([fix.sigma_n, fix.sigma_e, fix.sigma_d], -1))
            v_true_local = np.einsum("kji,kj->ki", _C_en_fix(fix), rec.v_e)
            verr.append(fix.v_n - v_true_local)
            vsig.append(fix.sigma_vel)
            clk.append((fix.clock_bias_m - s.truth.clock_bias_m,
                        fix.clock_drift_m_s - s.truth.clock_drift_m_s))
            assert np.all(fix.pdop > 1.0) and np.all(fix.pdop < 6.0)
            assert np.all(fix.num_sv == s.truth.num_visible)
    return (np.concatenate(err), np.concatenate(sig), np.concatenate(verr),
            np.concatenate(vsig), clk)


def _C_en_fix(fix):
    from coopnav.geodesy import C_en_at

    return C_en_at(np.radians(fix.lat_deg), np.radians(fix.lon_deg))


def test_single_point_fix_has_low_cost_receiver_accuracy(pair_flights):
    err, sig, verr, vsig, clk = _fix_errors(pair_flights)
    h_rms = rms(np.hypot(err[:, 0], err[:, 1]))
    v_rms = rms(err[:, 2])
    assert 1.0 <= h_rms <= 3.0  # measured 1.8 m
    assert 2.0 <= v_rms <= 5.0  # measured 3.4 m
    ratio = rms(err, axis=0) / rms(sig, axis=0)
    assert np.all((ratio > 0.5) & (ratio < 2.0)), ratio
    # Velocity: LEA-6 class 0.1 m/s; sigma consistent.
    v_axis = rms(verr, axis=0)
    assert np.all(v_axis < 0.1)
    assert 0.5 < rms(verr) / rms(vsig) < 2.0
    # Clock estimates: bias absorbs the common errors (metres), drift to cm/s.
    bias_err = np.concatenate([c[0] for c in clk])
    drift_err = np.concatenate([c[1] for c in clk])
    assert np.max(np.abs(bias_err)) < 20.0 and rms(drift_err) < 0.1


def test_fix_needs_four_satellites(pair_flights):
    raw = pair_flights[0]["out"][0].raw
    keep = ~((raw.t_s == 10.0) & (raw.sv_id >= np.sort(raw.sv_id[raw.t_s == 10.0])[3]))
    cut = RawObservations.from_columns({k: v[keep] for k, v in raw.columns().items()},
                                       raw.name, raw.t0_gps_s)
    fix = solve_single_point(cut)
    i = int(np.flatnonzero(fix.t_s == 10.0)[0])
    assert fix.num_sv[i] == 3 and not fix.valid[i] and np.isnan(fix.lat_deg[i])
    assert np.all(fix.valid[np.arange(fix.t_s.size) != i])
    # Epochs asked for but absent from the table come out invalid.
    fix2 = solve_single_point(raw, t_s=np.array([0.0, 0.5, 1.0]))
    assert fix2.valid.tolist() == [True, False, True] and fix2.num_sv[1] == 0


# ------------------------------------------------------------------------------------------
# Relative solutions
# ------------------------------------------------------------------------------------------


def _relative_errors(pair_flights, fn):
    err, sig, sols = [], [], []
    for f in pair_flights:
        b, r = f["out"]
        if fn is dgps_baseline:
            sol = fn(b.raw, r.raw, ORIGIN)
        else:
            sol = fn(b.raw, r.raw, ORIGIN, b.truth, r.truth)
        true_rel = f["p_n"][1] - f["p_n"][0]
        e = sol.rel_pos_ned - true_rel
        err.append(e)
        sig.append(np.stack([sol.acc_n, sol.acc_e, sol.acc_d], -1))
        sols.append(sol)
    return err, sig, sols


def test_dgps_baseline_accuracy_and_sigma(pair_flights):
    err, sig, sols = _relative_errors(pair_flights, dgps_baseline)
    e, s = np.concatenate(err), np.concatenate(sig)
    assert all(np.all(sol.rel_pos_valid) and np.all(sol.carr_soln == CARR_NONE)
               for sol in sols)
    rms3 = rms(np.linalg.norm(e, axis=1))
    assert 0.3 <= rms3 <= 1.0  # measured 0.55 m
    ratio = rms(e, axis=0) / rms(s, axis=0)
    assert np.all((ratio > 0.5) & (ratio < 2.0)), ratio
    sol = sols[0]
    np.testing.assert_allclose(sol.rel_pos_length, np.linalg.norm(sol.rel_pos_ned, axis=1))
    np.testing.assert_allclose(sol.cov_ned[:, 0, 0], sol.acc_n**2)
    assert np.all(np.linalg.eigvalsh(sol.cov_ned) > 0)


def test_cdgps_baseline_is_centimetre_level(pair_flights):
    err, sig, sols = _relative_errors(pair_flights, cdgps_baseline)
    fixed = np.concatenate([sol.carr_soln == CARR_FIXED for sol in sols])
    e, s = np.concatenate(err)[fixed], np.concatenate(sig)[fixed]
    assert fixed.mean() > 0.95
    # The first epochs (lock < 5 s) are not fixed: DGPS fallback.
    assert all(np.all(sol.carr_soln[:5] == CARR_NONE) for sol in sols)
    rms3 = rms(np.linalg.norm(e, axis=1))
    assert 0.01 <= rms3 <= 0.03  # measured 1.3 cm
    ratio = rms(e, axis=0) / rms(s, axis=0)
    assert np.all((ratio > 0.5) & (ratio < 2.0)), ratio
    # Heading of a 100 m baseline to ~1e-4 rad, and its sigma is consistent.
    sol, f = sols[0], pair_flights[0]
    true_rel = f["p_n"][1] - f["p_n"][0]
    ok = sol.carr_soln == CARR_FIXED
    true_head = np.mod(np.arctan2(true_rel[:, 1], true_rel[:, 0]), 2 * np.pi)
    dh = np.angle(np.exp(1j * (sol.rel_pos_heading - true_head)))[ok]
    assert rms(dh) < 5e-4 and 0.5 < rms(dh) / rms(sol.acc_heading[ok]) < 2.0


def test_cdgps_excludes_satellites_until_fixed(alm):
    """A son climbing out of the canyon acquires satellites; each waits min_lock_s."""
    t = np.arange(200.0)
    h = np.clip(20.0 + (t - 60.0), 20.0, 80.0)  # climbs 20 -> 80 m between t = 60 and 120
    son = np.stack([0 * t, 0 * t, -h], -1)
    v_son = np.stack([0 * t, 0 * t, -np.gradient(h)], -1)
    father = np.stack([0 * t + 50.0, 0 * t, -100 + 0 * t], -1)
    mask = CanyonMask(width_m=20.0, wall_height_m=60.0, axis_azimuth_deg=0.0)
    out = simulate_gnss(alm, [receiver("father", t, father, np.zeros_like(father)),
                              receiver("son", t, son, v_son, mask=mask)],
                        t0_at(9.0), ORIGIN, np.random.default_rng(5))
    fa, so = out
    params = RelativeParams(min_lock_s=5.0)
    sol = cdgps_baseline(fa.raw, so.raw, ORIGIN, fa.truth, so.truth, params)
    for i, tk in enumerate(sol.t_s):
        rs, rb = so.raw.t_s == tk, fa.raw.t_s == tk
        common = np.intersect1d(so.raw.sv_id[rs & (so.raw.lock_time_s >= 5.0)],
                                fa.raw.sv_id[rb & (fa.raw.lock_time_s >= 5.0)])
        if sol.carr_soln[i] == CARR_FIXED:
            assert sol.num_sv[i] == common.size
        else:
            assert common.size < 4
    ok = sol.carr_soln == CARR_FIXED
    assert ok[150:].all() and not ok[:60].any()
    e = sol.rel_pos_ned - (son - father)
    assert np.max(np.linalg.norm(e[ok], axis=1)) < 0.1


# ------------------------------------------------------------------------------------------
# Bad parameters
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "make, name",
    [
        (lambda: CanyonMask(width_m=0.0, wall_height_m=60.0), "width_m"),
        (lambda: CanyonMask(width_m=20.0, wall_height_m=-1.0), "wall_height_m"),
        (lambda: CanyonMask(20.0, 60.0, axis_azimuth_deg=np.nan), "axis_azimuth_deg"),
        (lambda: ElevationMask(95.0), "elevation_mask_deg"),
        (lambda: ReceiverErrorParams(cn0_noise_db=-1.0), "cn0_noise_db"),
        (lambda: ReceiverErrorParams(correlator_spacing_chips=2.0), "correlator_spacing_chips"),
        (lambda: ReceiverErrorParams(cn0_horizon_dbhz=50.0), "cn0_horizon_dbhz"),
        (lambda: ReceiverErrorParams(multipath_tau_s=0.0), "multipath_tau_s"),
        (lambda: ConstellationErrorParams(iono_variation=0.7), "iono_variation"),
        (lambda: ConstellationErrorParams(sv_clock_sigma_m=-0.1), "sv_clock_sigma_m"),
        (lambda: SolverParams(min_sv=3), "min_sv"),
        (lambda: SolverParams(iono_correlation=1.5), "iono_correlation"),
        (lambda: RelativeParams(min_lock_s=-1.0), "min_lock_s"),
        (lambda: RelativeParams(phase_sigma_45_m=0.0), "phase_sigma_45_m"),
        (lambda: gps_seconds(2300, 700000.0), "tow_s"),
        (lambda: load_almanac("/nonexistent/alm.yaml"), "path"),
    ],
)
def test_bad_parameters_raise(make, name):
    with pytest.raises(ValueError, match=name):
        make()


def test_bad_inputs_raise(alm, pair_flights, tmp_path):
    t = np.arange(5.0)
    p_n = np.zeros((5, 3))
    with pytest.raises(ValueError, match="p_e"):
        ReceiverInput("x", t, p_n, p_n)  # NED passed as ECEF
    good = ned_to_ecef(p_n, ORIGIN)
    with pytest.raises(ValueError, match="t_s"):
        ReceiverInput("x", t[::-1], good, p_n)
    with pytest.raises(ValueError, match="v_e"):
        ReceiverInput("x", t, good, p_n[:, :2])
    with pytest.raises(ValueError, match="t_gps_s"):
        satellite_states(alm, np.zeros((3, 4)))
    rec = ReceiverInput("x", t, good, p_n)
    common = draw_common_errors(alm, np.random.default_rng(0))
    with pytest.raises(ValueError, match="t0_gps_s"):
        simulate_receiver(alm, common, rec, gps_seconds(2400, 0.0), ORIGIN,
                          np.random.default_rng(0))
    with pytest.raises(ValueError, match="receivers"):
        simulate_gnss(alm, [rec, rec], t0_at(9.0), ORIGIN, np.random.default_rng(0))
    b, r = pair_flights[0]["out"]
    short = dataclasses.replace(b.truth, ambiguity_cycles=b.truth.ambiguity_cycles[:-1])
    with pytest.raises(ValueError, match="base_truth"):
        cdgps_baseline(b.raw, r.raw, ORIGIN, short, r.truth)
    bad = tmp_path / "alm.yaml"
    text = data_path("gnss", "gps_almanac.yaml").read_text().replace("    sqrt_a_m05:", "    x:", 1)
    bad.write_text(text)
    with pytest.raises(ValueError, match=r"alm\.yaml.*sqrt_a_m05"):
        load_almanac(bad)
