"""Flight statistics in the form of the paper's Tables 2-4: ``count_turns`` and
``table_statistics`` on hand-made inputs with known answers, and ``flight_statistics`` of the
ft1/ft2/ft3 presets against the paper, on seeds that are not the presets' own."""

from __future__ import annotations

import numpy as np
import pytest

from coopnav.flightstats import flight_statistics, pick_pair
from coopnav.io import Flight
from coopnav.sim.scenario import load_scenario
from coopnav.sim.trajectory import TurnSchedule, turn_profile
from coopnav.stats import FrameGeometry, count_turns, table_statistics
from filters import so3
from vision.camera import PinholeCamera

#: the seed paper's Table 2 (also DESIGN.md §6)
_T2_KEYS = ("N", "N_IN", "N_OUT", "range_mean_m", "range_std_m", "turns", "du_mean_px", "dv_mean_px")
TABLE2 = {
    "ft1": dict(zip(_T2_KEYS, (398, 376, 22, 84.2, 17.1, 6, 38.3, 24.5))),
    "ft2": dict(zip(_T2_KEYS, (361, 319, 42, 105.9, 19.5, 7, 29.6, 25.8))),
    "ft3": dict(zip(_T2_KEYS, (381, 323, 58, 120.2, 19.5, 3, 33.0, 21.2))),
}
#: Table 3: std of the detection-prediction error in v; Table 4: std of the tracking-prediction error (u, v)
TABLE3_V_STD = {"ft1": 29.2, "ft2": 67.1, "ft3": 20.6}
TABLE4_STD = {"ft1": (28.3, 11.7), "ft2": (14.3, 10.5), "ft3": (13.5, 11.1)}

KEYS = [
    "N", "N_IN", "N_OUT", "range_mean_m", "range_std_m", "turns", "du_mean_px", "dv_mean_px",
    "det_pred_u_mean_px", "det_pred_u_std_px", "det_pred_v_mean_px", "det_pred_v_std_px",
    "trk_pred_u_mean_px", "trk_pred_u_std_px", "trk_pred_v_mean_px", "trk_pred_v_std_px",
]


def acceptance_failures(preset: str, st: dict) -> list[str]:
    """The issue's acceptance bands; returns the violated ones (empty when all hold)."""
    t2, bad = TABLE2[preset], []

    def band(key, lo, hi):
        if not lo <= st[key] <= hi:
            bad.append(f"{preset} {key} = {st[key]:.4g} outside [{lo:.4g}, {hi:.4g}]")

    for k in ("N", "N_IN", "range_mean_m", "du_mean_px", "dv_mean_px"):
        band(k, 0.85 * t2[k], 1.15 * t2[k])
    tol = max(0.15 * t2["N_OUT"], 6)
    band("N_OUT", t2["N_OUT"] - tol, t2["N_OUT"] + tol)
    band("turns", t2["turns"], t2["turns"])
    band("range_std_m", 0.7 * t2["range_std_m"], 1.3 * t2["range_std_m"])
    band("det_pred_u_std_px", 100.0, np.inf)
    band("det_pred_v_std_px", 0.5 * TABLE3_V_STD[preset], 2.0 * TABLE3_V_STD[preset])
    su, sv = TABLE4_STD[preset]
    band("trk_pred_u_std_px", 0.5 * su, 2.0 * su)
    band("trk_pred_v_std_px", 0.5 * sv, 2.0 * sv)
    return bad


# ------------------------------------------------------------------------------ count_turns
def _yaw_with_turns(t, starts, durations, directions, base=None):
    psi = turn_profile(TurnSchedule(np.array(starts), np.array(durations), np.array(directions)), t)[0]
    return psi + (0.0 if base is None else base)


def test_count_turns_on_synthetic_yaw_histories():
    t = np.arange(0.0, 300.0, 0.05)
    assert count_turns(t, np.zeros_like(t)) == 0
    assert count_turns(t, _yaw_with_turns(t, [50.0], [6.0], [1.0])) == 1
    six = _yaw_with_turns(t, [20, 60, 100, 140, 180, 220], [5.6] * 6, [1, -1, 1, -1, 1, -1])
    assert count_turns(t, six) == 6
    # wrapped to (-pi, pi] as read from a file, with a slow heading change and a little noise on top
    rng = np.random.default_rng(0)
    noisy = six + 0.3 * np.sin(2 * np.pi * t / 120.0) + np.radians(0.05) * rng.standard_normal(t.size)
    assert count_turns(t, np.angle(np.exp(1j * noisy))) == 6
    # a 720 deg turn counts two, long slow ones (3 of 30.5 s, ft3) count too
    assert count_turns(t, 2 * _yaw_with_turns(t, [100.0], [12.0], [1.0])) == 2
    assert count_turns(t, _yaw_with_turns(t, [20, 120, 220], [30.5] * 3, [1, -1, 1])) == 3


def test_count_turns_ignores_slow_drift_and_partial_swings():
    t = np.arange(0.0, 400.0, 0.05)
    assert count_turns(t, 2 * np.pi * t / 400.0) == 0  # 360 deg in 400 s: 0.9 deg/s, not a turn
    swing = 0.25 * _yaw_with_turns(t, [100.0], [3.0], [1.0])  # a fast 90 deg heading change
    assert count_turns(t, swing) == 0
    assert count_turns(t[:2], np.zeros(2)) == 0


# ------------------------------------------------------------------------------ table_statistics
CAM = PinholeCamera(752, 480, 1000.0, 1000.0, 375.5, 239.5)
C_BC = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # camera looking along body x


def _project(C_nb, rho_n):
    d_c = np.einsum("ij,nkj,nk->ni", C_BC.T, C_nb, rho_n)
    return CAM.project(d_c)


def _hand_made(K=40, yaw_bias_deg=10.0, moving=True):
    """A tracker yawing a little each frame, a target ~100 m ahead (moving relative to the
    tracker, or not); the AHRS has a constant heading bias (perfect frame-to-frame attitude) and
    the 'fixes' are exact. Returns k, rho_n, true uv, C_nb_true, C_nb_ahrs."""
    k = np.arange(K)
    yaw = np.radians(2.0 * np.sin(0.3 * k))
    C_true = so3.euler_to_dcm(np.zeros(K), np.zeros(K), yaw)
    a = 1.0 if moving else 0.0
    rho = np.stack([100.0 + a * 5.0 * np.cos(0.2 * k), a * 3.0 * np.sin(0.25 * k), -2.0 + a * np.cos(0.4 * k)], -1)
    uv = _project(C_true, rho)
    C_ahrs = so3.euler_to_dcm(np.zeros(K), np.zeros(K), yaw + np.radians(yaw_bias_deg))
    return k, rho, uv, C_true, C_ahrs


def test_table_statistics_on_a_hand_made_geometry():
    K = 40
    k, rho, uv, C_true, C_ahrs = _hand_made(K)
    in_fov = np.ones(K, bool)
    in_fov[[5, 6, 20]] = False  # three frames without the target
    uv_l = np.where(in_fov[:, None], uv, np.nan)
    rng_m = np.linalg.norm(rho, axis=1)
    st = table_statistics(FrameGeometry(in_fov, uv_l, rng_m, C_ahrs, rho), CAM, C_BC, turns=2)
    assert set(KEYS) <= set(st)
    assert (st["N"], st["N_IN"], st["N_OUT"], st["turns"]) == (40, 37, 3, 2)
    assert st["range_mean_m"] == pytest.approx(rng_m.mean()) and st["range_std_m"] == pytest.approx(rng_m.std())
    both = in_fov[1:] & in_fov[:-1]
    duv = np.abs(np.diff(uv, axis=0))[both]
    assert st["du_mean_px"] == pytest.approx(duv[:, 0].mean()) and st["dv_mean_px"] == pytest.approx(duv[:, 1].mean())
    # Table 3: the heading bias shifts the prediction sideways by ~ f tan(10 deg) = 176 px
    e_det = (uv - _project(C_ahrs, rho))[in_fov]
    assert st["det_pred_u_mean_px"] == pytest.approx(e_det[:, 0].mean(), abs=1e-6)
    assert st["det_pred_u_std_px"] == pytest.approx(e_det[:, 0].std(), abs=1e-6)
    assert st["det_pred_v_mean_px"] == pytest.approx(e_det[:, 1].mean(), abs=1e-6)
    assert 150.0 < st["det_pred_u_mean_px"] < 200.0
    assert st["det_out_stripe100_frac"] == pytest.approx(np.mean(np.abs(e_det[:, 1]) > 50.0))
    # Table 4: a constant heading bias cancels in the attitude change, so eq. (4) predicts where
    # the previous relative position appears with the current attitude: the error is the
    # target's own motion relative to the tracker
    e_trk = (uv[1:] - _project(C_true[1:], rho[:-1]))[both]
    assert st["trk_pred_u_mean_px"] == pytest.approx(e_trk[:, 0].mean(), abs=1e-6)
    assert st["trk_pred_u_std_px"] == pytest.approx(e_trk[:, 0].std(), abs=1e-6)
    assert st["trk_pred_v_std_px"] == pytest.approx(e_trk[:, 1].std(), abs=1e-6)
    # ... and vanishes when the target does not move relative to the tracker
    _, rho0, uv0, _, C0 = _hand_made(K, moving=False)
    st0 = table_statistics(FrameGeometry(in_fov, np.where(in_fov[:, None], uv0, np.nan), rng_m, C0, rho0), CAM, C_BC, 0)
    for key in ("trk_pred_u_mean_px", "trk_pred_u_std_px", "trk_pred_v_mean_px", "trk_pred_v_std_px"):
        assert abs(st0[key]) < 1e-6, key


def test_table_statistics_tracking_error_from_an_attitude_change_error():
    """A 1 deg yaw error in the attitude change at every frame moves the eq. (4) prediction by f tan(1 deg)."""
    K = 30
    k, rho, uv, _, C_ahrs = _hand_made(K, yaw_bias_deg=0.0, moving=False)
    err = np.radians(1.0) * (k % 2)  # the change k-1 -> k is off by +-1 deg, alternately
    C_bad = so3.euler_to_dcm(np.zeros(K), np.zeros(K), so3.dcm_to_euler(C_ahrs)[:, 2] + err)
    rho_nan = rho.copy()
    rho_nan[3] = np.nan  # a missing fix: no detection prediction for that frame
    geo = FrameGeometry(np.ones(K, bool), uv, np.linalg.norm(rho, axis=1), C_bad, rho_nan)
    st = table_statistics(geo, CAM, C_BC, turns=0)
    assert st["trk_pred_u_std_px"] == pytest.approx(1000.0 * np.tan(np.radians(1.0)), rel=0.05)
    assert abs(st["trk_pred_u_mean_px"]) < 2.0 and st["trk_pred_v_std_px"] < 1.0
    e_det = (uv - _project(C_bad, rho))[np.arange(K) != 3]
    assert st["det_pred_u_std_px"] == pytest.approx(e_det[:, 0].std(), abs=1e-6)
    # the paper's Section 5.3 probability: a frame without a prediction is outside the stripe
    assert np.all(np.abs(e_det[:, 1]) < 50.0)
    assert st["det_out_stripe100_frac"] == pytest.approx(1.0 / K)
    # a v error beyond 50 px (a pitch error of 3 deg ~ 52 px) puts the frame outside
    C_pitch = so3.euler_to_dcm(np.zeros(K), np.radians(3.0) * (k % 3 == 0), so3.dcm_to_euler(C_ahrs)[:, 2])
    st_p = table_statistics(FrameGeometry(np.ones(K, bool), uv, np.linalg.norm(rho, axis=1), C_pitch, rho),
                            CAM, C_BC, turns=0)
    assert st_p["det_out_stripe100_frac"] == pytest.approx(np.mean(k % 3 == 0))


def test_table_statistics_without_any_target_in_view():
    K = 5
    _, rho, _, _, C = _hand_made(K)
    geo = FrameGeometry(np.zeros(K, bool), np.full((K, 2), np.nan), np.linalg.norm(rho, axis=1), C, rho)
    st = table_statistics(geo, CAM, C_BC, turns=0)
    assert (st["N"], st["N_IN"], st["N_OUT"]) == (5, 0, 5)
    assert np.isnan(st["du_mean_px"]) and np.isnan(st["det_pred_u_std_px"]) and np.isnan(st["trk_pred_v_std_px"])
    assert np.isnan(st["det_out_stripe100_frac"])


# ------------------------------------------------------------------------------ presets
@pytest.mark.parametrize("preset", ["ft1", "ft2", "ft3"])
def test_preset_statistics_reproduce_the_paper(preset, request):
    """Acceptance (Tables 2-4) on a seed that is not the preset's own."""
    root = request.getfixturevalue(f"{preset}_dir")
    assert Flight.open(root).meta.seed != load_scenario(preset).seed  # not the seed it was tuned on
    st = flight_statistics(root)
    assert set(KEYS) <= set(st)
    assert all(np.isfinite(st[k]) for k in KEYS)
    assert st["N"] == st["N_IN"] + st["N_OUT"]
    assert acceptance_failures(preset, st) == []
    # the turns counted from the attitude are those the scenario commanded
    assert st["turns"] == Flight.open(root).meta.truth["turns"]["chief"]


def test_pick_pair_and_its_errors(ft1_dir, canyon_dir):
    fl = Flight.open(ft1_dir)
    assert pick_pair(fl, None, None) == ("chief", "deputy1")
    with pytest.raises(ValueError, match="--tracker deputy1"):
        pick_pair(fl, "deputy1", None)
    with pytest.raises(ValueError, match="--target chief"):
        pick_pair(fl, "chief", "chief")
    assert pick_pair(Flight.open(canyon_dir), None, None) == ("son", "father")
    st = flight_statistics(canyon_dir)  # works on any tracker/target pair, e.g. son -> father
    assert st["N"] == 300 and st["turns"] == 0 and st["N_IN"] > 250


#: a priori seeds of the multi-seed check (the acceptance is "for any seed")
MULTI_SEEDS = tuple(range(200, 206))


@pytest.mark.slow
@pytest.mark.parametrize(
    "preset",
    [
        "ft1",
        "ft2",
        "ft3",
    ],
)
def test_preset_statistics_hold_for_several_seeds(preset, sim_flight):
    bad = []
    for seed in MULTI_SEEDS:
        bad += [f"seed {seed}: {b}" for b in acceptance_failures(preset, flight_statistics(sim_flight(preset, seed)))]
    assert bad == []
