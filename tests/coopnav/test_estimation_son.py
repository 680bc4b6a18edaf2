"""Father/son EKF on short simulated canyon flights (fast; Jacobians are tested in tests/filters)."""

from __future__ import annotations

import json
import math
import sys
from dataclasses import replace

import numpy as np
import pytest

from coopnav.cli import main
from coopnav.estimation import common as cm
from coopnav.estimation import load_case
from coopnav.estimation.son import (
    CONFIGS,
    SUMMARY_KEYS,
    BaroConfig,
    FatherBroadcasts,
    FatherLosConfig,
    PrConfig,
    SonConfig,
    SonInitConfig,
    build_baro,
    build_father_los,
    build_pseudoranges,
    compare,
    estimate,
    father_position_at,
    full_sky_flight,
    memory_inflation,
    parse_config,
    read_father_broadcasts,
    run_son,
)
from coopnav.io import Flight
from coopnav.sim.simulate import simulate_flight
from filters.errorstate import StateLayout
from filters.ins import NavState
from filters.models import ModelContext
from filters.models.doppler import pseudorange_rate
from filters.models.pseudorange import C_LIGHT, OMEGA_IE, pseudorange

SEED = 8642  # not the preset's seed
DURATION = 40.0


@pytest.fixture(scope="module")
def canyon(sim_flight):
    return sim_flight("canyon", SEED, duration_s=DURATION)


@pytest.fixture(scope="module")
def fl(canyon):
    return Flight.open(canyon)


@pytest.fixture(scope="module")
def slow_link(tmp_path_factory):
    """The same flight with a 0.4 s link latency (every other stream identical)."""
    out = tmp_path_factory.mktemp("son_link") / "canyon"
    simulate_flight("canyon", out, seed=SEED, duration_s=DURATION, images=False, progress=False,
                    overrides={"link": {"latency_s": 0.4}})
    return Flight.open(out)


# ----------------------------------------------------------------------------- configurations


def test_config_names_parse():
    assert list(CONFIGS) == ["ins", *(f"ins+pr{k}" for k in range(5)), *(f"ins+los+pr{k}" for k in range(5)),
                             "gnss-ins"]
    assert parse_config("ins") == {"los": False, "max_pr": 0, "baro": False, "mag": False, "shadow": False,
                                   "full_sky": False}
    assert not SonConfig.from_name("ins").shadow.enabled and SonConfig.from_name("ins+pr0").shadow.enabled
    assert parse_config("ins+pr3")["max_pr"] == 3 and not parse_config("ins+pr3")["los"]
    assert parse_config("ins+los+pr0") == {"los": True, "max_pr": 0, "baro": True, "mag": True, "shadow": True,
                                           "full_sky": False}
    assert parse_config("ins+los+prall")["max_pr"] is None
    g = parse_config("gnss-ins")
    assert g["full_sky"] and g["max_pr"] is None and not g["los"]
    c = SonConfig.from_name("ins+los+pr2", los_seed=5, pr_memory_s=3.0, init_mode="father")
    assert c.use_los and c.pr.max_pr == 2 and c.los.seed == 5 and c.pr.memory_s == 3.0 and c.init.mode == "father"
    assert SonConfig.from_name("ins+pr1").los.source == "none"
    assert not SonConfig.from_name("ins").use_baro and SonConfig.from_name("gnss-ins").full_sky
    # replace_flat takes the same prefixed names; LEGACY switches off what the graph lacks
    from coopnav.estimation.son import LEGACY

    leg = c.replace_flat(**LEGACY)
    assert (leg.los.bias_state, leg.baro.bias_state, leg.pr.bias_states, leg.pr.doppler, leg.mag_bias_state) == (
        False, False, False, False, False)
    assert not leg.shadow.enabled and c.shadow.enabled
    assert leg.los.seed == 5 and leg.pr.max_pr == 2 and leg.init.mode == "father"  # the rest kept
    with pytest.raises(ValueError, match="pr_no_such_field: no such PrConfig field"):
        c.replace_flat(pr_no_such_field=1)
    with pytest.raises(ValueError, match="nonsense: no such SonConfig field"):
        c.replace_flat(nonsense=1)


@pytest.mark.parametrize("name", ["", "INS", "ins+los", "ins+pr-1", "ins+pr2+los", "gnss", "ins+los+prx"])
def test_bad_config_name(name):
    with pytest.raises(ValueError, match="config"):
        parse_config(name)


@pytest.mark.parametrize(("make", "field"), [
    (lambda: PrConfig(max_pr=-1), "max_pseudoranges"),
    (lambda: PrConfig(max_pr=1.5), "max_pseudoranges"),
    (lambda: PrConfig(sisre_m=-1.0), "sisre_m"),
    (lambda: PrConfig(select="random"), "select"),
    (lambda: PrConfig(select_axes="ne"), "select_axes"),
    (lambda: FatherLosConfig(source="radar"), "los"),
    (lambda: FatherLosConfig(pixel_sigma_px=0.0), "pixel_sigma_px"),
    (lambda: FatherLosConfig(max_interp_gap_s=float("nan")), "max_interp_gap_s"),
    (lambda: BaroConfig(rate_hz=0.0), "rate_hz"),
    (lambda: SonInitConfig(mode="gps"), "init"),
    (lambda: SonInitConfig(aligned_sigma={"pos_m": 1.0}), "aligned_sigma"),
    (lambda: SonConfig(engine="ukf"), "engine"),
    (lambda: SonConfig(gate_prob=0.0), "gate_prob"),
    (lambda: SonConfig(use_los="yes"), "use_los"),
    (lambda: SonConfig(max_lag=-1.0), "max_lag"),
    (lambda: memory_inflation(0.0, None, 10.0), "dt"),
    (lambda: memory_inflation(1.0, None, -1.0), "memory_s"),
])
def test_bad_values_raise_naming_the_field(make, field):
    with pytest.raises(ValueError, match=field):
        make()


def test_memory_inflation():
    assert memory_inflation(1.0, None, 10.0) == 10.0  # a bias: capped at the memory
    assert memory_inflation(1.0, 0.0, 10.0) == 1.0  # white
    assert memory_inflation(1.0, 2.0, 100.0) == pytest.approx((1 + math.exp(-0.5)) / (1 - math.exp(-0.5)))
    assert memory_inflation(1.0, 1e6, 10.0) == 10.0
    assert memory_inflation(1.0, None, 0.0) == 1.0


# ------------------------------------------------------------------------------- pseudoranges


def _truth_state(fl, t_ns):
    tr = cm.load_truth(fl, "son").at(np.array([t_ns], dtype=np.int64))
    clk = fl.table("son", "groundtruth/clock")
    k = int(np.searchsorted(clk["t_ns"], t_ns))
    assert clk["t_ns"][k] == t_ns
    return NavState(p_n=tr["p_n"][0], v_n=tr["v_n"][0], q_nb=tr["q_nb"][0], clock_bias_m=float(clk["clock_bias"][k]),
                    clock_drift_mps=float(clk["clock_drift"][k]))


def test_doppler_residuals_at_truth_are_at_the_noise_level(fl):
    """The pseudorange-rate model against the simulator: at the true velocity, attitude and clock
    drift the residuals are within their σ (a few cm/s), while a receiver velocity error of 1 m/s
    along the street or the opposite sign of the satellite motion would be far outside."""
    env, ecef = cm.environment(fl)
    lay = StateLayout.with_clock()
    imu = cm.load_imu(fl, "son")
    prb = build_pseudoranges(fl, "son", PrConfig())
    assert len(prb.rates) == len(prb.measurements) > DURATION
    ys, sig, ys_v, ys_s = [], [], [], []
    for m in prb.rates:
        st = _truth_state(fl, int(round(m.t * 1e9)))
        ctx = ModelContext(imu.gyro_at(m.t), env.w_ie_n, ecef)
        ys.append(pseudorange_rate(st, m, lay, ctx).y[0])
        sig.append(m.sigma_mps)
        ys_v.append(pseudorange_rate(st.replace(v_n=st.v_n + np.array([1.0, 0.0, 0.0])), m, lay, ctx).y[0])
        ys_s.append(pseudorange_rate(st, replace(m, sat_v_e=-np.asarray(m.sat_v_e)), lay, ctx).y[0])
    ys, sig = np.array(ys), np.array(sig)
    assert np.sqrt(np.mean((ys / sig) ** 2)) < 2.0
    assert np.max(np.abs(ys)) < 0.3
    assert np.sqrt(np.mean(np.square(ys_v))) > 5.0 * np.sqrt(np.mean(ys**2))
    assert np.min(np.abs(ys_s)) > 10.0


def test_near_constant_errors_are_states(fl):
    """The default son layout carries the father's broadcast bias, the baro, magnetometer and
    satellite biases and the common atmosphere as Gauss–Markov states; the LOS and baro noise
    then leave them out; the previous design (memory inflation) is still available."""
    run = run_son(fl, SonConfig.from_name("ins+los+pr2", los_seed=1, init_seed=1))
    lay = run.layout
    for name in ("father_bias", "baro_bias", "mag_bias", "pr_iono_scale", "pr_tropo_scale"):
        assert lay.has_block(name), name
    svs = {m.split(":", 1)[1] for m in run.counts if m.startswith("pr:")}
    assert svs and all(lay.has_block(f"pr_bias:{sv}") for sv in svs)
    assert run.estimates.blocks.shape == (run.t_ns.size, lay.dim - lay.blocks_start)
    # every block starts with its prior σ, also after the father start (not the start's 1e-12 floor)
    sig0 = np.sqrt(np.diag(run.estimates.P[0]))
    assert sig0[lay.block("pr_tropo_scale")][0] == pytest.approx(PrConfig().tropo_frac, rel=1e-3)
    for name in ("baro_bias", "mag_bias", "pr_iono_scale", *(f"pr_bias:{sv}" for sv in svs)):
        assert sig0[lay.block(name)][0] > 0.05, name
    # the father's fix shares the son's iono residual: a positive one lifts a full-sky fix
    g = run.summary["init"]["father_iono_gain_m"]
    assert g is not None and g[2] < -1.0 and abs(g[0]) < 1.0 and abs(g[1]) < 1.0
    P0 = run.estimates.P[0]
    assert np.all(P0[lay.block("father_bias"), lay.block("pr_iono_scale")][2] < 0.0)
    assert run.summary["counts"]["prr"]["used"] > 0
    # the father's bias σ: the broadcast's (scaled); the LOS keeps only the fast part
    imu = cm.load_imu(fl, "son")
    cfg = FatherLosConfig(seed=1)
    fb = read_father_broadcasts(fl, "father", "son", cfg)
    slow = build_father_los(fl, "son", "father", imu, cfg, broadcasts=fb)
    fast = build_father_los(fl, "son", "father", imu, cfg, broadcasts=fb, bias_state=True)
    ratio = [np.trace(b.R_father) / np.trace(a.R_father) for a, b in zip(slow.measurements, fast.measurements)]
    k = memory_inflation(1.0, None, cfg.memory_s)
    np.testing.assert_allclose(ratio, cfg.fast_fraction**2 * cfg.fast_inflation / k, rtol=0.05)
    b_white = build_baro(fl, "son", BaroConfig(), bias_state=True)
    b_infl = build_baro(fl, "son", BaroConfig())
    assert max(b.sigma for b in b_white) < 0.5 < min(b.sigma for b in b_infl)
    legacy = run_son(fl, SonConfig.from_name("ins+los+pr2", los_seed=1, init_seed=1, los_bias_state=False,
                                             baro_bias_state=False, pr_bias_states=False, pr_doppler=False,
                                             mag_bias_state=False))
    assert legacy.layout.dim == 17 and legacy.estimates.blocks is None
    assert "prr" not in legacy.summary["counts"]


def test_pseudorange_residuals_at_truth_are_at_the_noise_level(fl):
    """Sagnac right: at the true position and clock the residuals are within the modelled σ
    (white + multipath + SISRE + atmosphere residuals, no memory inflation), and the Earth-rotation
    term they depend on is tens of metres, so a missing or sign-flipped correction would fail."""
    env, ecef = cm.environment(fl)
    lay = StateLayout.with_clock()
    prb = build_pseudoranges(fl, "son", PrConfig(memory_s=0.0))
    assert prb.available > 2 * DURATION
    ys, sig, sag = [], [], []
    for m in prb.measurements:
        st = _truth_state(fl, int(round(m.t * 1e9)))
        lin = pseudorange(st, m, lay, ModelContext(np.zeros(3), env.w_ie_n, ecef))
        ys.append(lin.y[0])
        sig.append(m.sigma_m)
        p_rx = ecef.p_e0 + ecef.C_en @ (st.p_n + st.C_nb @ m.lever_arm_b)
        sag.append(OMEGA_IE / C_LIGHT * (m.sat_p_e[0] * p_rx[1] - m.sat_p_e[1] * p_rx[0]))
    ys, sig, sag = np.array(ys), np.array(sig), np.array(sag)
    t = np.array([m.t for m in prb.measurements])
    assert np.sqrt(np.mean((ys / sig) ** 2)) < 2.0
    assert np.max(np.abs(ys)) < 8.0

    def spread(y):
        # per-epoch deviations from the epoch mean: a common error (clock, the broadcast iono
        # model's bias) drops out, a satellite-dependent one (Sagnac) does not
        out = []
        for tk in np.unique(t):
            v = y[t == tk]
            if v.size >= 2:
                out.extend(v - v.mean())
        return float(np.sqrt(np.mean(np.square(out))))

    assert spread(ys) < 1.5
    # the correction under test is several metres and differs between satellites: without it, or
    # with the wrong sign, the residuals would not be at the noise level
    assert np.sqrt(np.mean(sag**2)) > 3.0
    assert spread(ys + sag) > 2.0 * spread(ys)
    assert spread(ys + 2.0 * sag) > 4.0 * spread(ys)


def test_at_most_k_pseudoranges_per_epoch(fl):
    raw = fl.table("son", "gnss0/raw")
    _, n_vis = np.unique(raw["t_ns"], return_counts=True)
    for k in (1, 2, 3):
        prb = build_pseudoranges(fl, "son", PrConfig(max_pr=k))
        t = np.array([m.t for m in prb.measurements])
        _, per = np.unique(t, return_counts=True)
        assert per.max() <= k
        assert sum(prb.per_epoch.values()) == n_vis.size
        assert len(prb.measurements) == int(np.sum(np.minimum(n_vis, k)))
    assert build_pseudoranges(fl, "son", PrConfig(max_pr=0)).measurements == []
    # K = 1 and the elevation rule take the highest satellite of the epoch
    prb = build_pseudoranges(fl, "son", PrConfig(max_pr=1))
    t0 = raw["t_ns"][0]
    rows = raw["t_ns"] == t0
    best = raw["sv_id"][rows][np.argmax(raw["elevation"][rows])]
    assert prb.measurements[0].sv_id == best


def test_geometry_selection_prefers_cross_street_information(fl):
    """Two of the highest satellites on the same side of the street give no cross-street (east)
    difference; the geometry rule picks a pair that does."""
    raw = fl.table("son", "gnss0/raw")
    el, az = raw["elevation"], raw["azimuth"]
    east = np.cos(el) * np.sin(az)
    sv_e = dict(zip(raw["sv_id"], east))

    def spread(cfg):
        prb = build_pseudoranges(fl, "son", cfg)
        by_t: dict = {}
        for m in prb.measurements:
            by_t.setdefault(m.t, []).append(sv_e[m.sv_id])
        d = [abs(v[0] - v[1]) for v in by_t.values() if len(v) == 2]
        return float(np.mean(d))

    assert spread(PrConfig(max_pr=2)) > spread(PrConfig(max_pr=2, select="elevation")) + 0.05
    assert spread(PrConfig(max_pr=2, select_axes="horizontal")) > spread(PrConfig(max_pr=2, select="elevation")) + 0.05


def test_geometry_selection_minimises_the_chosen_variance():
    """Against a brute force written out independently: the 3-D criterion picks the pair with
    the smallest trace of the N, E, D covariance, the horizontal one that of N, E; on a
    geometry where the two differ (a low pair best for N, E, a high one for D)."""
    from itertools import combinations

    from coopnav.estimation.son import _best_geometry

    el = np.radians([80.0, 20.0, 25.0, 60.0])
    az = np.radians([0.0, 90.0, 270.0, 180.0])
    sig = np.array([1.0, 1.0, 1.0, 1.0])
    rows = [0, 1, 2, 3]

    def cov(sub, cfg):
        A = np.array([[np.cos(el[i]) * np.cos(az[i]), np.cos(el[i]) * np.sin(az[i]), -np.sin(el[i]), 1.0] / sig[i]
                      for i in sub])
        lam = np.diag([cfg.select_prior_pos_m**-2] * 3 + [cfg.select_prior_clock_m**-2])
        return np.linalg.inv(A.T @ A + lam)

    picks = {}
    for axes, n in (("3d", 3), ("horizontal", 2)):
        cfg = PrConfig(max_pr=2, select_axes=axes)
        want = min(combinations(rows, 2), key=lambda sub: np.trace(cov(sub, cfg)[:n, :n]))
        picks[axes] = _best_geometry(rows, 2, el, az, sig, cfg)
        assert picks[axes] == list(want)
    assert picks["3d"] != picks["horizontal"]


def test_no_raw_file_is_an_error(tmp_path, canyon):
    import shutil

    out = tmp_path / "f"
    shutil.copytree(canyon, out)
    (out / "son" / "gnss0" / "raw.csv").unlink()
    with pytest.raises(ValueError, match="raw.csv"):
        build_pseudoranges(Flight.open(out), "son", PrConfig(max_pr=2))


# ---------------------------------------------------------------------------------- father LOS


def _synthetic_broadcasts(t_valid, v=(2.0, -1.0, 0.5), t_arrival=None):
    t_valid = np.asarray(t_valid, float)
    p = np.array([10.0, 20.0, -60.0]) + t_valid[:, None] * np.asarray(v)
    return FatherBroadcasts(t_valid=t_valid, t_arrival=t_valid + 0.3 if t_arrival is None else t_arrival, p_n=p,
                            cov=np.broadcast_to(np.eye(3), (t_valid.size, 3, 3)).copy(),
                            v_n=np.broadcast_to(np.asarray(v, float), (t_valid.size, 3)).copy())


def test_father_position_interpolates_by_validity_time():
    fb = _synthetic_broadcasts([0.0, 1.0, 2.0, 5.0])
    cfg = FatherLosConfig(max_interp_gap_s=1.5, max_extrap_s=1.0)
    p, R, arr, mode = father_position_at(fb, 0.5, cfg)
    assert mode == "interp" and np.allclose(p, [11.0, 19.5, -59.75]) and arr == pytest.approx(1.3)
    assert np.all(np.linalg.eigvalsh(R) >= 0.99)
    # a 3 s gap is not interpolated: extrapolation from the nearest broadcast, within 1 s
    p, _, arr, mode = father_position_at(fb, 2.6, cfg)
    assert mode == "extrap" and np.allclose(p, [15.2, 17.4, -58.7]) and arr == pytest.approx(2.3)
    assert father_position_at(fb, 3.5, cfg) is None  # 1.5 s from either broadcast
    assert father_position_at(fb, 6.5, cfg) is None
    assert father_position_at(_synthetic_broadcasts([]), 1.0, cfg) is None


def test_los_uses_the_broadcast_validity_time_not_its_arrival(fl, slow_link):
    """The same flight with a 0.4 s link latency: the LOS measurements (times, father positions,
    noise) are identical, only their arrival is later; and the father's position at the frame
    time matches the father's truth there, while its position at the arrival time would not."""
    imu = cm.load_imu(fl, "son")
    cfg = FatherLosConfig(seed=3)
    a = build_father_los(fl, "son", "father", imu, cfg)
    b = build_father_los(slow_link, "son", "father", imu, cfg)
    assert a.frames["observed"] > 0.9 * DURATION and a.frames == b.frames
    assert len(a.measurements) == len(b.measurements)
    for ma, mb in zip(a.measurements, b.measurements):
        assert ma.t == mb.t
        assert np.array_equal(ma.p_father_n, mb.p_father_n) and np.array_equal(ma.R_father, mb.R_father)
        assert np.array_equal(ma.los_c, mb.los_c)
    lag = b.arrival - a.arrival
    assert np.median(lag) == pytest.approx(0.35, abs=0.03)
    assert np.all(a.arrival >= np.array([m.t for m in a.measurements]) - 1e-3)
    # against the father's truth (visual centre) at the exposure time
    trf = cm.load_truth(fl, "father")
    t_ns = np.array([round(m.t * 1e9) for m in a.measurements], dtype=np.int64)
    p_true = trf.at(t_ns)["p_n"]
    p_meas = np.array([m.p_father_n for m in a.measurements])
    e = p_meas - p_true
    e_detrended = e - e.mean(axis=0)  # the father's own GNSS error is nearly constant
    assert np.sqrt(np.mean(np.sum(e_detrended[:, :2] ** 2, axis=1))) < 1.5
    t_late = np.minimum(np.array([round(t * 1e9) for t in b.arrival], dtype=np.int64), trf.t_ns[-1])
    e_late = p_meas - trf.at(t_late)["p_n"]
    speed = np.linalg.norm(trf.at(t_ns)["v_n"][:, :2], axis=1)
    assert np.median(speed) > 0.5  # the test needs a moving father
    assert np.sqrt(np.mean(np.sum((e_late - e_late.mean(0))[:, :2] ** 2, axis=1))) > \
        np.sqrt(np.mean(np.sum(e_detrended[:, :2] ** 2, axis=1)))


def test_missing_link_is_an_error(fl):
    with pytest.raises(ValueError, match="links"):
        read_father_broadcasts(fl, "son", "father")


def test_father_not_a_target_is_an_error(fl):
    imu = cm.load_imu(fl, "son")
    with pytest.raises(ValueError, match="targets"):
        build_father_los(fl, "son", "son", imu, FatherLosConfig())


def test_baro_measurements(fl):
    b = build_baro(fl, "son", BaroConfig(memory_s=0.0))
    assert len(b) == pytest.approx(DURATION, abs=2)
    tr = cm.load_truth(fl, "son").at(np.array([round(m.t * 1e9) for m in b], dtype=np.int64))
    e = np.array([m.h - (-p + m.offset) for m, p in zip(b, tr["p_n"][:, 2])])
    sig = b[0].sigma
    assert sig == pytest.approx(math.sqrt(0.3**2 / 10 + 1.5**2), rel=0.05)
    assert np.all(np.abs(e) < 4 * sig)
    with pytest.raises(ValueError, match="baro0"):
        build_baro(fl, "father", BaroConfig())


# ------------------------------------------------------------------------------------ the runs


@pytest.fixture(scope="module")
def runs(fl):
    return {n: run_son(fl, SonConfig.from_name(n, los_seed=1, init_seed=1))
            for n in ("ins", "ins+pr2", "ins+los+pr0", "ins+los+pr2")}


def test_summary_keys_and_counts(runs):
    for n, r in runs.items():
        for k in SUMMARY_KEYS:
            assert k in r.summary, (n, k)
        assert r.summary["config"] == n
    s = runs["ins+los+pr2"].summary
    assert s["los_used"] >= 0.9 * DURATION and s["los_rejected"] <= 2
    assert 0 < s["pr_used"] <= 2 * (DURATION + 1)
    assert s["late_replayed"] > 0  # the LOS waits for the broadcast after the frame
    assert runs["ins"].summary["pr_used"] == 0 and runs["ins"].summary["los_used"] == 0
    assert runs["ins"].summary["baro_used"] == 0
    assert runs["ins+los+pr0"].summary["pr_used"] == 0
    assert s["realtime_factor"] > 0 and s["runtime_s"] > 0


def test_aiding_bounds_the_error(runs):
    ins, pr0, pr2 = (runs[n].summary for n in ("ins", "ins+los+pr0", "ins+los+pr2"))
    assert pr0["pos_max_m"] < 40.0 and pr2["pos_max_m"] < 40.0
    assert ins["final_pos_err_m"] > 2 * max(pr0["final_pos_err_m"], pr2["final_pos_err_m"])
    assert 0.2 < pr2["nees_mean"] < 12.0


def test_father_initialisation_is_consistent(runs, fl):
    r = runs["ins+los+pr2"]
    assert r.summary["init"]["mode"] == "father"  # this flight has no fix at its start
    e0 = r.series["e_pos"][0]
    P0 = r.estimates.P[0][:3, :3]
    assert float(e0 @ np.linalg.solve(P0, e0)) < 16.0  # χ²(3) 0.999 quantile
    assert r.summary["t0_s"] < 1.5


def test_fix_init_without_a_fix_at_the_start(fl):
    if cm.load_gnss_fixes(fl, "son").t.size:
        first = cm.load_gnss_fixes(fl, "son").t[0]
        cfg = SonConfig.from_name("ins+pr2", init_mode="fix")
        assert run_son(fl, cfg).summary["t0_s"] == pytest.approx(first)
    else:
        with pytest.raises(ValueError, match="fix"):
            run_son(fl, SonConfig.from_name("ins+pr2", init_mode="fix"))


def test_aligned_init_draws_its_error_from_p0(fl):
    r = run_son(fl, SonConfig.from_name("ins+los+pr2", init_mode="aligned", init_seed=4))
    assert r.summary["init"]["mode"] == "aligned" and r.summary["t0_s"] == pytest.approx(0.0, abs=0.02)
    e0 = r.series["e_pos"][0]
    assert np.all(np.abs(e0) < 4 * 2.0)
    assert r.summary["pos_rmse_m"] < 10.0
    r2 = run_son(fl, SonConfig.from_name("ins+los+pr2", init_mode="aligned", init_seed=4))
    assert np.array_equal(r.estimates.p_n, r2.estimates.p_n)  # seeded, deterministic


def test_engines_agree(fl, runs):
    r = run_son(fl, SonConfig.from_name("ins+los+pr2", los_seed=1, init_seed=1, engine="joseph"))
    assert np.max(np.abs(r.estimates.p_n - runs["ins+los+pr2"].estimates.p_n)) < 1e-6


# ---------------------------------------------------------------------------- full sky, CLI


def test_full_sky_twin_reproduces_the_imu_and_sees_more_satellites(fl, tmp_path):
    out = full_sky_flight(fl, tmp_path / "full")
    twin = Flight.open(out)
    a, b = fl.table("son", "imu0"), twin.table("son", "imu0")
    assert all(np.array_equal(a[k], b[k]) for k in a)
    n_c = np.unique(fl.table("son", "gnss0/raw")["t_ns"], return_counts=True)[1].mean()
    n_f = np.unique(twin.table("son", "gnss0/raw")["t_ns"], return_counts=True)[1].mean()
    assert n_c < 4.0 < 6.0 < n_f
    assert "CanyonMask" in fl.sensor_yaml("son", "gnss0")["comment"]
    assert "ElevationMask" in twin.sensor_yaml("son", "gnss0")["comment"]


def test_full_sky_twin_of_a_flight_from_a_scenario_file_that_is_gone(tmp_path):
    """A study's own scenario file (here: the canyon with another magnetometer): flight.yaml
    records the scenario, so the twin is re-simulated from it after the file has been moved,
    not from the preset of the same name (whose IMU differs)."""
    from coopnav.sim.scenario import resolve_scenario

    text = resolve_scenario("canyon").read_text()
    assert "mag: {heading_error_deg: 6.0}" in text and "imu: {rate_hz: 100}" in text
    study = tmp_path / "my_canyon.yaml"
    study.write_text(text.replace("mag: {heading_error_deg: 6.0}", "mag: {heading_error_deg: 1.0}")
                     .replace("imu: {rate_hz: 100}", "imu: {rate_hz: 100, accelerometer_random_walk: 3.5e-4}"))
    out = tmp_path / "f"
    simulate_flight(study, out, seed=SEED, duration_s=DURATION, images=False, progress=False)
    study.unlink()
    f = Flight.open(out)
    assert f.meta.truth["scenario_file"] == "my_canyon.yaml"
    twin = Flight.open(full_sky_flight(f, tmp_path / "full"))
    a, b = f.table("son", "imu0"), twin.table("son", "imu0")
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert "ElevationMask" in twin.sensor_yaml("son", "gnss0")["comment"]
    # a flight.yaml of before the record falls back to the preset and says why it fails
    old = Flight(f.root, replace(f.meta, truth={k: v for k, v in f.meta.truth.items() if k != "scenario_doc"}))
    with pytest.raises(ValueError, match="does not reproduce its IMU"):
        full_sky_flight(old, tmp_path / "full_old")


def test_full_sky_needs_a_simulated_flight(fl):
    meta = replace(fl.meta, seed=None)
    fake = Flight(fl.root, meta)
    with pytest.raises(ValueError, match="seed"):
        full_sky_flight(fake, "/nonexistent/never-written")


def test_results_csv_carries_the_gauss_markov_states(runs, tmp_path):
    """Every Gauss–Markov state (father, baro, magnetometer, iono/tropo, per-satellite biases)
    is written with its unit and 1σ, equal to the run's own estimates."""
    from coopnav.estimation.common import write_results_csv

    r = runs["ins+los+pr2"]
    lay = r.layout
    assert lay.has_block("father_bias") and lay.has_block("baro_bias") and lay.has_block("mag_bias")
    path = write_results_csv(tmp_path / "son.csv", r.t_ns, r.estimates, lay)
    header = path.read_text().splitlines()[0].split(",")
    data = np.genfromtxt(path, delimiter=",", skip_header=1)
    col = {h.split(" [")[0].lstrip("#"): i for i, h in enumerate(header)}
    for h in ("father_bias_0 [m]", "sigma_father_bias_2 [m]", "baro_bias [m]", "mag_bias [rad]",
              "pr_iono_scale []"):
        assert h in header
    names = lay.labels()[lay.blocks_start:]
    assert names and all(n in col and f"sigma_{n}" in col for n in names)
    for j, n in enumerate(names):
        np.testing.assert_allclose(data[:, col[n]], r.estimates.blocks[:, j], rtol=1e-5, atol=1e-9)
        np.testing.assert_allclose(data[:, col[f"sigma_{n}"]], r.estimates.sigma[:, lay.blocks_start + j],
                                   rtol=1e-5, atol=1e-12)


def test_estimate_writes_results_and_rejects_bad_options(canyon):
    s = estimate(canyon, max_pseudoranges=2, los="truth")
    assert s["config"] == "ins+los+pr2" and s["case"] == "son"
    with open(s["results_csv"]) as fh:
        head = fh.readline()
    assert head.startswith("#timestamp [ns]") and "clock_bias [m]" in head and "sigma_clock_drift" in head
    assert s["results_csv"].endswith("results/son_ekf.csv")
    with pytest.raises(ValueError, match="max-pseudoranges"):
        estimate(canyon, max_pseudoranges=-1)
    with pytest.raises(ValueError, match="contradicts"):
        estimate(canyon, config="ins+los+pr2", max_pseudoranges=3)
    with pytest.raises(ValueError, match="no-los"):
        estimate(canyon, config="ins+los+pr2", no_los=True)
    with pytest.raises(ValueError, match="method"):
        estimate(canyon, method="ukf")
    with pytest.raises(ValueError, match="config"):
        compare(canyon, configs=["ins+radar"])


def test_cli_estimate_and_compare_json(canyon, capsys, monkeypatch):
    assert load_case("son").METHODS == ("ekf",)
    monkeypatch.setattr(sys, "argv", ["coopnav"])
    rc = main(["estimate", str(canyon), "--case", "son", "--max-pseudoranges", "1", "--los", "truth", "--json"])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert d["config"] == "ins+los+pr1" and all(k in d for k in SUMMARY_KEYS)
    rc = main(["compare", str(canyon), "--case", "son", "--configs", "ins", "ins+pr1", "ins+los+pr1", "--json"])
    assert rc == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    assert [(r["method"], r["config"]) for r in rows] == [("ekf", "ins"), ("ekf", "ins+pr1"), ("ekf", "ins+los+pr1")]
    assert rows[2]["los_used"] > 0 and rows[0]["los_used"] == 0
    assert rows[2]["pos_rmse_m"] < rows[0]["pos_rmse_m"]


def test_position_from_los_recovers_the_son_on_the_ray():
    from coopnav.estimation.son import _position_from_los
    from filters import so3
    from filters.measurements import LosToFather

    C_nb = so3.euler_to_dcm(0.02, -0.01, 0.4)
    C_bc = so3.euler_to_dcm(0.0, math.radians(37.0), 0.0) @ np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0],
                                                                      [0.0, 1.0, 0.0]])
    r_cam = np.array([0.1, 0.0, 0.05])
    p_son = np.array([3.0, -2.0, -15.0])
    p_f = p_son + C_nb @ r_cam + np.array([70.0, 20.0, -60.0])
    u = C_bc.T @ C_nb.T @ (p_f - p_son - C_nb @ r_cam)
    m = LosToFather(t=1.0, los_c=u / np.linalg.norm(u), R_los=np.eye(2) * 1e-6, p_father_n=p_f,
                    R_father=np.eye(3), C_bc=C_bc, lever_arm_b=r_cam)
    assert np.allclose(_position_from_los(m, C_nb, p_son[2]), p_son, atol=1e-9)
    # a LOS that does not rise gives no range
    m_flat = replace(m, p_father_n=p_son + C_nb @ r_cam + np.array([70.0, 20.0, 0.0]))
    u2 = C_bc.T @ C_nb.T @ (m_flat.p_father_n - p_son - C_nb @ r_cam)
    m_flat = replace(m_flat, los_c=u2 / np.linalg.norm(u2))
    assert _position_from_los(m_flat, C_nb, p_son[2]) is None


def test_bad_recovery_settings():
    with pytest.raises(ValueError, match="recover_after"):
        SonConfig(recover_after=-1)
    with pytest.raises(ValueError, match="recover_pos_sigma_m"):
        SonConfig(recover_pos_sigma_m=0.0)
