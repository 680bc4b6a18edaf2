"""Chief/deputy EKF on short simulated flights (fast: 120-s geometry-only flights)."""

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
from coopnav.estimation.chief import (
    CONFIGS,
    ChiefConfig,
    LosConfig,
    build_los,
    mount_inflation,
    read_track_csv,
    run_chief,
)
from coopnav.io import Flight
from coopnav.sim.simulate import simulate_flight
from filters import so3
from filters.errorstate import StateLayout
from filters.ins import NavState
from filters.models import ModelContext
from filters.models.los import chief_los

SEED = 4242  # not a preset's seed


@pytest.fixture(scope="module")
def flight120(tmp_path_factory):
    out = tmp_path_factory.mktemp("chief") / "ft1"
    simulate_flight("ft1", out, seed=SEED, duration_s=120.0, images=False, progress=False)
    return out


@pytest.fixture(scope="module")
def flight2dep(tmp_path_factory):
    out = tmp_path_factory.mktemp("chief2") / "ft1-2dep"
    simulate_flight("ft1-2dep", out, seed=SEED + 1, duration_s=90.0, images=False, progress=False)
    return out


@pytest.fixture(scope="module")
def cdgps_run(flight120):
    return run_chief(flight120, ChiefConfig.from_name("los-cdgps", los_seed=7))


def _truth_yaw_deg(flight_dir, t0=0.0):
    tr = cm.load_truth(Flight.open(flight_dir), "chief")
    q = tr.at(np.array([int(round(t0 * 1e9))]))["q_nb"]
    return float(np.degrees(so3.quat_to_euler(q)[0, 2]))


# ------------------------------------------------------------------------------ accuracy


def test_cdgps_los_gives_sub_tenth_degree_heading(cdgps_run):
    s = cdgps_run.summary
    assert s["heading_rmse_deg"] < 0.10
    assert s["pitch_rmse_deg"] < 0.10
    assert s["los_used"] > 80 and s["los_rejected"] <= 2
    assert s["mag_used"] < 15 and s["mag_skipped"] > 100  # switched off at the first accepted LOS
    # every LOS waits for the next baseline; the first one aligned the heading (AHRS: ~20° off)
    assert s["alignments"] == 1 and abs(s["alignment_deg"][0]) > 2.0
    assert s["late_replayed"] == s["los_used"] + s["los_rejected"]
    assert s["los_held_for_alignment"] >= 1  # the alignment waited for a second LOS to agree
    assert s["too_late"] == {}
    for key in cm.summary_keys():
        assert key in s


def test_los_beats_magnetometer_heading(flight120, cdgps_run):
    mag = run_chief(flight120, ChiefConfig.from_name("gnss-ins-mag"))
    assert mag.summary["los_used"] == 0
    assert mag.summary["heading_rmse_deg"] > 5.0 * cdgps_run.summary["heading_rmse_deg"]
    # the filter knows it: heading σ of degrees without LOS, hundredths with it
    assert mag.summary["final_sigma_att_deg"][2] > 0.3
    assert cdgps_run.summary["final_sigma_att_deg"][2] < 0.1


def test_converges_from_20_degree_heading_error_without_magnetometer(flight120):
    cfg = ChiefConfig.from_name("los-cdgps", use_mag=False, los_seed=3,
                                init=cm.InitConfig(yaw_deg=_truth_yaw_deg(flight120) + 20.0, yaw_sigma_deg=25.0))
    run = run_chief(flight120, cfg)
    assert abs(np.degrees(run.metrics["series"]["err_euler"][0, 2])) > 19.0
    assert run.summary["mag_used"] == 0
    assert run.summary["alignments"] == 1 and abs(run.summary["alignment_deg"][0]) > 2.0
    assert run.summary["heading_rmse_deg"] < 0.10
    assert run.summary["recoveries"] == 0


def test_overconfident_start_locks_out_then_recovers(flight120):
    # a 3° heading error claimed to be known to 0.01°: every LOS is rejected until the
    # rejection streak inflates the attitude covariance
    cfg = ChiefConfig.from_name("los-cdgps", use_mag=False,
                                init=cm.InitConfig(yaw_deg=_truth_yaw_deg(flight120) + 3.0, yaw_sigma_deg=0.01))
    run = run_chief(flight120, cfg)
    assert run.summary["recoveries"] >= 1
    assert run.summary["los_rejected"] >= cfg.recover_after
    assert run.summary["heading_rmse_deg"] < 0.10
    # a heading alignment would not fire (σ 0.01° < align_above_deg): the recovery does it
    assert run.summary["alignments"] <= 1
    off = run_chief(flight120, replace(cfg, recover_after=0))
    assert off.summary["recoveries"] == 0
    assert off.summary["heading_rmse_deg"] > 1.0  # locked out for good without the recovery


def _tracks_from_labels(flight_dir, shift_px):
    """A ``track.csv`` dict made of the truth labels, pixel ``(u, v) + shift_px(t)``."""
    fl = Flight.open(flight_dir)
    lab = fl.labels("chief")
    m = (lab["in_fov"] == 1) & np.isfinite(lab["u"])
    t_ns = np.array(lab["t_ns"][m], dtype=np.int64)
    uv = np.column_stack([lab["u"][m], lab["v"][m]]) + np.array([shift_px(t * 1e-9) for t in t_ns])
    los = fl.camera("chief").unproject(uv)
    n = t_ns.size
    return {"t_ns": t_ns, "target": np.array(lab["target"][m], dtype=object),
            "status": np.array(["tracked"] * n, dtype=object), "method": np.array(["TM_IN"] * n, dtype=object),
            "u": uv[:, 0], "v": uv[:, 1], "los_x": los[:, 0], "los_y": los[:, 1], "los_z": los[:, 2],
            "cov_uu": np.full(n, 0.25), "cov_uv": np.zeros(n), "cov_vv": np.full(n, 0.25),
            "score": np.full(n, 0.95), "reason": np.array([""] * n, dtype=object)}


def _wander(t):  # a track stuck on the background ~100 px (6°) beside the deputy, moving with the scene
    return (100.0 + 25.0 * math.sin(t / 2.0), 10.0 * math.cos(t / 3.0)) if 70.0 <= t < 90.0 else (0.0, 0.0)


def _slide(t):  # a template that jumped 30 px off the deputy and slides on steadily (0.4°/s, like a bias)
    return (30.0 + 7.0 * (t - 70.0), 0.0) if 70.0 <= t < 90.0 else (0.0, 0.0)


@pytest.mark.parametrize("shift", [_wander, _slide], ids=["wandering", "sliding"])
def test_a_persistent_wrong_track_does_not_reset_the_filter(flight120, shift):
    # 20 s of a wrong track: every one of its LOS is rejected, and it must not be taken for a
    # lock-out (the sliding one drifts like a gyro bias would, but it jumped off the last
    # accepted LOS: a drifting filter does not)
    tracks = _tracks_from_labels(flight120, shift)
    cfg = ChiefConfig.from_name("los-cdgps", los_source="vision")
    run = run_chief(flight120, cfg, tracks=tracks)
    n_wrong = int(np.sum((tracks["t_ns"] >= 70e9) & (tracks["t_ns"] < 90e9)))
    assert n_wrong >= 12  # (the chief's 360° turn at ~75 s hides a few)
    assert run.summary["los_rejected"] >= n_wrong
    assert run.summary["recoveries"] == 0
    assert run.summary["heading_rmse_deg"] < 0.10
    # the consistency test is what holds it: accept any residual and the wrong track resets the
    # filter and then aligns it onto itself
    loose = run_chief(flight120, replace(cfg, consistency_tol=1e6), tracks=tracks)
    assert loose.summary["recoveries"] >= 1
    assert loose.summary["heading_rmse_deg"] > 3.0 * run.summary["heading_rmse_deg"]


def _body_rotation(imu, t0: float, t1: float, b_g) -> np.ndarray:
    """Reference: the bias-corrected gyro multiplied sample by sample from t0 to t1 (trapezoid)."""
    i0, i1 = np.searchsorted(imu.t, [t0, t1])
    ts = np.concatenate([[t0], imu.t[i0:i1], [t1]])
    w = np.vstack([imu.gyro_at(t0), imu.w_b[i0:i1], imu.gyro_at(t1)]) - np.asarray(b_g)
    C = np.eye(3)
    for p in 0.5 * (w[1:] + w[:-1]) * np.diff(ts)[:, None]:
        C = C @ so3.exp(p)
    return C


def test_gyro_attitude_matches_the_sample_by_sample_product(flight120):
    from coopnav.estimation.chief import GyroAttitude

    imu = cm.load_imu(Flight.open(flight120), "chief")
    g = GyroAttitude(imu)
    for t0, t1 in ((3.0, 3.004), (10.02, 17.5), (31.0, 40.0), (40.0, 31.0)):  # a 360° turn at 25–31 s
        ref = _body_rotation(imu, min(t0, t1), max(t0, t1), np.zeros(3))
        ref = ref if t1 >= t0 else ref.T
        assert np.degrees(np.max(np.abs(so3.log(g.between(t0, t1).T @ ref)))) < 0.01  # vs the 0.1° floor
    # a bias of turn-on size removed to first order in the bias, across a 360° turn too
    b_g = np.radians([0.1, -0.1, 0.2])
    for t0, t1 in ((10.02, 17.5), (20.0, 32.0), (32.0, 20.0)):
        ref = _body_rotation(imu, min(t0, t1), max(t0, t1), b_g)
        ref = ref if t1 >= t0 else ref.T
        assert np.degrees(np.max(np.abs(so3.log(g.between(t0, t1, b_g).T @ ref)))) < 0.02


def test_rigid_heading_fit_accepts_a_drift_and_rejects_a_wandering_track():
    from coopnav.estimation.chief import rigid_heading_fit

    t = np.arange(8.0)
    sig = np.full(8, math.radians(0.1))
    rate = math.radians(0.6)  # 3σ of a 0.2°/s turn-on bias
    drift = math.radians(2.0) + math.radians(0.15) * t + math.radians(0.03) * np.sin(3.0 * t)
    ok, last = rigid_heading_fit(t, drift, sig, max_rate=rate, tol=4.0)
    assert ok and abs(last - drift[-1]) < math.radians(0.05)
    wander = math.radians(6.0) + math.radians(1.3) * np.sin(t / 2.0 + 1.0)
    assert not rigid_heading_fit(t, wander, sig, max_rate=rate, tol=4.0)[0]
    too_fast = math.radians(1.0) * t  # 1°/s: not a gyro bias
    assert not rigid_heading_fit(t, too_fast, sig, max_rate=rate, tol=4.0)[0]
    assert not rigid_heading_fit(t[:2], drift[:2], sig[:2], max_rate=rate, tol=4.0)[0]  # 2 always fit
    # offsets across ±180° are one angle
    wrap = np.full(4, math.pi - 1e-3) + np.array([0.0, 2e-3, 0.0, 2e-3])
    assert rigid_heading_fit(np.arange(4.0), np.remainder(wrap + math.pi, 2 * math.pi) - math.pi,
                             np.full(4, 1e-3), max_rate=rate, tol=4.0)[0]


def test_refused_detections_are_attributed_by_the_filter(flight2dep):
    # the tracker refused deputy2's detections after 40 s (they fitted deputy1's hint better:
    # hints carry the autopilot's heading error) and, every 5th frame, a clutter peak 150 px off;
    # the filter, aligned on both deputies before, attributes the former and none of the latter
    tracks = _tracks_from_labels(flight2dep, lambda t: (0.0, 0.0))
    t = tracks["t_ns"] * 1e-9
    refused = (tracks["target"] == "deputy2") & (t > 40.0)
    junk = refused & (np.arange(t.size) % 5 == 0)
    cam = Flight.open(flight2dep).camera("chief")
    uv = np.column_stack([tracks["u"], tracks["v"]])
    uv[junk] += 150.0
    los = cam.unproject(uv)
    tracks["u"], tracks["v"] = uv[:, 0], uv[:, 1]
    tracks["los_x"], tracks["los_y"], tracks["los_z"] = los.T
    tracks["status"] = np.where(refused, "lost", tracks["status"]).astype(object)
    tracks["reason"] = np.where(refused, "assoc_other_target", "").astype(object)
    cfg = ChiefConfig.from_name("los-cdgps", los_source="vision", converge_s=30.0)
    run = run_chief(flight2dep, cfg, tracks=tracks)
    s = run.summary
    n_ref, n_junk = int(refused.sum()), int(junk.sum())
    assert n_ref >= 30 and s["los_offered"] == n_ref
    assert n_ref - n_junk - 3 <= s["los_attributed"] <= n_ref - n_junk  # every good one, no junk
    assert run.counts["los:deputy2"]["used"] >= s["los_attributed"]
    assert s["los_rejected"] <= 2 and s["recoveries"] == 0
    assert s["heading_rmse_deg"] < 0.05
    # without the candidates deputy2 is lost after 40 s
    bare = {k: (v[~refused] if np.ndim(v) == 1 else v) for k, v in tracks.items()}
    used_bare = run_chief(flight2dep, cfg, tracks=bare).counts["los:deputy2"]["used"]
    assert used_bare < run.counts["los:deputy2"]["used"] - 20


def test_refused_detections_align_the_heading_with_the_magnetometer(flight2dep):
    # for the first 45 s the tracker refuses every detection (its hints, 17° off in heading,
    # cannot tell the deputies 24° apart): the magnetometer picks the deputy each one fits, three
    # that agree through the gyro align the heading, long before the tracker gets going
    tracks = _tracks_from_labels(flight2dep, lambda t: (0.0, 0.0))
    refused = tracks["t_ns"] < 45e9
    tracks["status"] = np.where(refused, "lost", tracks["status"]).astype(object)
    tracks["reason"] = np.where(refused, "assoc_other_target", "").astype(object)
    cfg = ChiefConfig.from_name("los-cdgps", los_source="vision", converge_s=30.0)
    run = run_chief(flight2dep, cfg, tracks=tracks)
    ser = run.metrics["series"]
    at = (ser["t"] > 30.0) & (ser["t"] < 45.0)
    assert run.summary["alignments"] == 1 and run.summary["los_attributed"] > 20
    assert np.max(np.abs(np.degrees(ser["err_euler"][at, 2]))) < 0.2
    assert run.summary["heading_rmse_deg"] < 0.05 and run.summary["recoveries"] == 0
    # without the magnetometer nothing can pick: no LOS before 45 s
    nomag = run_chief(flight2dep, replace(cfg, use_mag=False), tracks=tracks)
    assert nomag.summary["los_attributed"] == 0


def test_outliers_are_rejected_counted_and_harmless(flight120, cdgps_run):
    run = run_chief(flight120, ChiefConfig.from_name("los-cdgps", los_seed=7, los_outlier_frac=0.1))
    n_out = run.summary["los_frames"]["deputy1"]["outliers"]
    assert n_out >= 5
    # the gate rejects them all but those that fall in the alignment phase: those are held back
    # (they break the alignment's consistency test), at most align_count - 1 of them
    assert run.summary["los_rejected"] >= n_out - (ChiefConfig().align_count - 1)

    def applied(s):  # every LOS is held for an alignment, consumed by it, or an update
        return s["los_used"] + s["los_rejected"] + s["los_held_for_alignment"] + s["alignments"]

    assert applied(run.summary) == applied(cdgps_run.summary)
    assert run.summary["heading_rmse_deg"] < 1.2 * cdgps_run.summary["heading_rmse_deg"]


def test_two_deputies_are_both_used(flight2dep):
    run = run_chief(flight2dep, ChiefConfig.from_name("los-cdgps", converge_s=30.0))
    c = run.counts
    assert c["los:deputy1"]["used"] > 50 and c["los:deputy2"]["used"] > 50
    assert run.summary["heading_rmse_deg"] < 0.05
    assert run.summary["roll_rmse_deg"] < 0.10  # the LOS pair observes roll too


def test_engines_agree(flight120):
    a = run_chief(flight120, ChiefConfig.from_name("los-cdgps", output_rate_hz=1.0))
    b = run_chief(flight120, ChiefConfig.from_name("los-cdgps", output_rate_hz=1.0, engine="joseph"))
    np.testing.assert_allclose(a.estimates.q_nb, b.estimates.q_nb, atol=1e-9)
    np.testing.assert_allclose(a.estimates.P, b.estimates.P, rtol=1e-6, atol=1e-14)


# ----------------------------------------------------------------------- LOS construction


def test_los_geometry_matches_truth_with_true_mount(flight120):
    """Noise-free labels, the true mount and the true exposure time: the LOS model residual is
    only the CDGPS baseline error and the interpolation (checks frames, lever arms, the
    deputy's antenna offset, the local vertical and the Hermite baseline)."""
    fl = Flight.open(flight120)
    imu = cm.load_imu(fl, "chief")
    fixes = cm.load_gnss_fixes(fl, "chief")
    # no correlation inflation: the single-epoch baseline covariance is checked as it is
    b = build_los(fl, "chief", imu, fixes, LosConfig(pixel_sigma_px=1e-4, time_sigma_s=0.0, mount_sigma_deg=0.0,
                                                     relpos_tau_s={}))
    assert len(b.measurements) > 80
    assert np.all(b.arrival >= np.array([m.t for m in b.measurements]))
    C_bc_true = np.asarray(fl.groundtruth_camera("chief")["T_BS_true"])[:3, :3]
    gtc = fl.table("chief", "groundtruth/cam0")
    truth = cm.load_truth(fl, "chief")
    layout = StateLayout()
    ctx = ModelContext(np.zeros(3), np.zeros(3))
    res_true, res_cal, nis = [], [], []
    for m in b.measurements:
        i = int(np.argmin(np.abs(gtc["t_ns"] * 1e-9 - m.t)))
        tr = truth.at(np.array([gtc["t_true_ns"][i]]))
        st = NavState(p_n=tr["p_n"][0], v_n=tr["v_n"][0], q_nb=tr["q_nb"][0])
        res_cal.append(np.linalg.norm(chief_los(st, m, layout, ctx).y))
        lin = chief_los(st, replace(m, C_bc=C_bc_true), layout, ctx)
        res_true.append(np.linalg.norm(lin.y))
        nis.append(lin.y @ np.linalg.solve(lin.R, lin.y))
    res_true, res_cal = np.array(res_true), np.array(res_cal)
    assert np.percentile(res_true, 95) < 6e-4  # rad: CDGPS cm-level over ~80 m, interpolation
    # the residual is what R_rho says it is (2 dof): the baseline noise model is honest
    assert 0.8 < np.mean(nis) < 3.0
    # the calibrated mount is off by ~0.02°/axis: a bias the true mount removes
    assert np.median(res_cal) > np.median(res_true)


def test_los_covariance_terms(flight120):
    fl = Flight.open(flight120)
    imu = cm.load_imu(fl, "chief")
    fixes = cm.load_gnss_fixes(fl, "chief")
    base = LosConfig(seed=1, time_sigma_s=0.0, mount_sigma_deg=0.0)
    b0 = build_los(fl, "chief", imu, fixes, base)
    b1 = build_los(fl, "chief", imu, fixes, replace(base, mount_sigma_deg=0.02, mount_inflation=4.0))
    b2 = build_los(fl, "chief", imu, fixes, replace(base, time_sigma_s=2e-3))
    m0, m1, m2 = b0.measurements[10], b1.measurements[10], b2.measurements[10]
    f = fl.camera("chief").fu
    # pixel noise through the camera model: ≈ σ_px / f in each tangent direction
    assert np.sqrt(np.diag(m0.R_los)) == pytest.approx([0.5 / f] * 2, rel=0.1)
    np.testing.assert_allclose(m1.R_los - m0.R_los, np.eye(2) * 4.0 * math.radians(0.02) ** 2, atol=1e-15)
    d = m2.R_los - m0.R_los
    assert np.all(np.linalg.eigvalsh(d) > -1e-18) and np.trace(d) > 0.0  # rank-1 timing term
    np.testing.assert_allclose(m0.rho_n, m1.rho_n)
    # DGPS baselines: larger and inflated for their correlation
    bd = build_los(fl, "chief", imu, fixes, replace(base, relpos="dgps"))
    assert np.trace(bd.measurements[10].R_rho) > 100.0 * np.trace(m0.R_rho)


def test_truth_los_is_seeded(flight120):
    fl = Flight.open(flight120)
    imu = cm.load_imu(fl, "chief")
    fixes = cm.load_gnss_fixes(fl, "chief")
    a = build_los(fl, "chief", imu, fixes, LosConfig(seed=5)).measurements
    b = build_los(fl, "chief", imu, fixes, LosConfig(seed=5)).measurements
    c = build_los(fl, "chief", imu, fixes, LosConfig(seed=6)).measurements
    assert np.array_equal(a[3].los_c, b[3].los_c)
    assert not np.array_equal(a[3].los_c, c[3].los_c)


def test_mount_inflation_scales_with_deputies():
    assert mount_inflation(2) == pytest.approx(2.0 * mount_inflation(1))
    assert mount_inflation(1, memory_epochs=0.5) == 1.0
    with pytest.raises(ValueError, match="n_deputies"):
        mount_inflation(0)
    with pytest.raises(ValueError, match="memory_epochs"):
        mount_inflation(1, memory_epochs=0.0)


# --------------------------------------------------------------------------- vision input


def _write_track(path, fl, sigma=0.4, rng=None, status="tracked"):
    rng = rng or np.random.default_rng(0)
    lab = fl.labels("chief")
    cam = fl.camera("chief")
    lines = ["#timestamp [ns],target,status,method,u [px],v [px],los_x [],los_y [],los_z [],cov_uu [px^2],"
             "cov_uv [px^2],cov_vv [px^2],score [],reason"]
    for k in range(lab["t_ns"].size):
        if lab["in_fov"][k] != 1 or not np.isfinite(lab["u"][k]):
            lines.append(f"{lab['t_ns'][k]},{lab['target'][k]},not_in_fov,,,,,,,,,,,outside")
            continue
        uv = np.array([lab["u"][k], lab["v"][k]]) + sigma * rng.standard_normal(2)
        los = cam.unproject(uv)
        lines.append(f"{lab['t_ns'][k]},{lab['target'][k]},{status},TM_IN,{uv[0]:.4f},{uv[1]:.4f},"
                     f"{los[0]:.9f},{los[1]:.9f},{los[2]:.9f},{sigma**2},0,{sigma**2},0.95,")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")


def test_vision_source_reads_track_csv(flight120, tmp_path):
    import shutil

    dst = tmp_path / "ft1"
    shutil.copytree(flight120, dst)
    fl = Flight.open(dst)
    _write_track(dst / "results" / "track.csv", fl)
    run = run_chief(dst, ChiefConfig.from_name("los-cdgps", los_source="vision"))
    assert run.summary["los"] == "vision"
    assert run.summary["los_used"] > 80
    assert run.summary["heading_rmse_deg"] < 0.10
    tr = read_track_csv(dst / "results" / "track.csv")
    assert tr["t_ns"].dtype == np.int64 and np.isnan(tr["u"]).any()


def test_vision_without_tracker_is_a_clear_error(flight120, tmp_path, monkeypatch):
    import shutil

    dst = tmp_path / "ft1"
    shutil.copytree(flight120, dst)
    monkeypatch.setitem(sys.modules, "coopnav.pipeline.track", None)  # import → ImportError
    with pytest.raises(ValueError, match="tracker is not available"):
        run_chief(dst, ChiefConfig.from_name("los-cdgps", los_source="vision"))


def test_track_csv_errors_name_line_and_field(tmp_path):
    p = tmp_path / "track.csv"
    p.write_text("#timestamp [ns],target,status,u,v\n1,d,tracked,1,2\n")
    with pytest.raises(ValueError, match=r"track.csv:1: missing column"):
        read_track_csv(p)
    head = "t_ns,target,status,method,u,v,los_x,los_y,los_z,cov_uu,cov_uv,cov_vv,score,reason\n"
    p.write_text(head + "1,d,tracked,TM,1,2,0,0,1,1,0,1,0.9,\n2,d,tracked,TM,abc,2,0,0,1,1,0,1,0.9,\n")
    with pytest.raises(ValueError, match=r"track.csv:3: field 'u'"):
        read_track_csv(p)
    p.write_text(head + "x,d,tracked,TM,1,2,0,0,1,1,0,1,0.9,\n")
    with pytest.raises(ValueError, match=r"track.csv:2: field 't_ns'"):
        read_track_csv(p)
    with pytest.raises(ValueError, match="no such file"):
        read_track_csv(tmp_path / "none.csv")


# ------------------------------------------------------------------------------------ CLI


def test_cli_estimate_writes_results_and_json(flight120, capsys):
    rc = main(["estimate", str(flight120), "--case", "chief", "--method", "ekf", "--los", "truth",
               "--relpos", "cdgps", "--json", "--output-rate", "2"])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    for key in cm.summary_keys():
        assert key in d
    assert d["config"] == "los-cdgps" and d["method"] == "ekf" and d["case"] == "chief"
    path = flight120 / "results" / "chief_ekf.csv"
    assert d["results_csv"] == str(path)
    with path.open() as f:
        header = f.readline().strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    assert header[0] == "#timestamp [ns]" and len(header) == data.shape[1]
    assert data.shape[0] == pytest.approx(120 * 2, abs=2)
    sig = data[:, [i for i, h in enumerate(header) if h.startswith("sigma_")]]
    assert np.all(sig > 0.0)
    q = data[:, 7:11]
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-8)


def test_cli_no_mag_and_dgps(flight120, capsys):
    rc = main(["estimate", str(flight120), "--case", "chief", "--relpos", "dgps", "--no-mag", "--json",
               "--output-rate", "1", "--out", str(flight120 / "results" / "x.csv")])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert d["config"] == "los-dgps" and d["mag_used"] == 0 and d["relpos"] == "dgps"
    assert (flight120 / "results" / "x.csv").is_file()


def test_cli_compare_rows(flight120, capsys):
    rc = main(["compare", str(flight120), "--case", "chief", "--los", "truth", "--json"])
    assert rc == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    assert [(r["method"], r["config"]) for r in rows] == [("ekf", c) for c in CONFIGS]
    for r in rows:
        for key in cm.summary_keys():
            assert key in r
    by = {r["config"]: r for r in rows}
    assert by["los-cdgps"]["heading_rmse_deg"] < by["los-dgps"]["heading_rmse_deg"] < \
        by["gnss-ins-mag"]["heading_rmse_deg"]


def test_cli_case_not_implemented(flight120, capsys, monkeypatch):
    from coopnav import estimation

    monkeypatch.setitem(estimation.CASES, "ghost", "coopnav.estimation.ghost")
    with pytest.raises(ValueError, match="not implemented yet"):
        load_case("ghost")
    assert main(["estimate", str(flight120), "--case", "ghost"]) == 1
    assert "not implemented yet" in capsys.readouterr().err
    with pytest.raises(ValueError, match="expected one of"):
        load_case("nope")


def test_cli_bad_method_and_contradictions(flight120, capsys):
    assert main(["estimate", str(flight120), "--case", "chief", "--method", "ukf"]) == 1
    assert "--method" in capsys.readouterr().err
    assert main(["estimate", str(flight120), "--case", "chief", "--config", "los-dgps", "--relpos", "cdgps"]) == 1
    assert "contradicts" in capsys.readouterr().err


# ---------------------------------------------------------------------------- common parts


def test_bad_configuration_values():
    with pytest.raises(ValueError, match="engine"):
        ChiefConfig(engine="kalman")
    with pytest.raises(ValueError, match="los"):
        LosConfig(source="camera")
    with pytest.raises(ValueError, match="relpos"):
        LosConfig(relpos="rtk")
    with pytest.raises(ValueError, match="outlier_frac"):
        LosConfig(outlier_frac=1.5)
    with pytest.raises(ValueError, match="pixel_sigma_px"):
        LosConfig(pixel_sigma_px=0.0)
    with pytest.raises(ValueError, match="config"):
        ChiefConfig.from_name("los-rtk")
    with pytest.raises(ValueError, match="converge_s"):
        ChiefConfig(converge_s=-1.0)
    with pytest.raises(ValueError, match="recover_after"):
        ChiefConfig(recover_after=-1)
    with pytest.raises(ValueError, match="align_count"):
        ChiefConfig(align_count=2)  # two offsets always fit a line
    with pytest.raises(ValueError, match="align_count"):
        ChiefConfig(align_count=3.5)
    for name in ("align_window_s", "consistency_floor_deg", "consistency_tol"):
        with pytest.raises(ValueError, match=name):
            ChiefConfig(**{name: 0.0})
        with pytest.raises(ValueError, match=name):
            ChiefConfig(**{name: float("nan")})
    with pytest.raises(ValueError, match="rate_hz"):
        cm.MagConfig(rate_hz=0.0)
    with pytest.raises(ValueError, match="dt"):
        cm.correlation_inflation(0.0, 10.0)
    with pytest.raises(ValueError, match="tau"):
        cm.correlation_inflation(1.0, -1.0)


def test_correlation_inflation():
    assert cm.correlation_inflation(1.0, None) == 1.0
    assert cm.correlation_inflation(1.0, 0.0) == 1.0
    assert cm.correlation_inflation(1.0, 100.0) == pytest.approx(200.0, rel=0.01)  # ≈ 2τ/Δt
    assert cm.correlation_inflation(1.0, 1e-3) == pytest.approx(1.0)


def test_mag_headings_track_the_truth(flight120):
    fl = Flight.open(flight120)
    mags = cm.mag_headings(fl, "chief")
    assert len(mags) == pytest.approx(120, abs=2)
    tr = cm.load_truth(fl, "chief")
    yaw = so3.quat_to_euler(tr.at(np.array([int(round(m.t * 1e9)) for m in mags]))["q_nb"])[:, 2]
    err = np.degrees(cm.wrap_pi(np.array([m.yaw for m in mags]) - yaw))
    assert np.sqrt(np.mean(err**2)) < 12.0  # a disturbed magnetometer: degrees
    # the 60-s disturbance makes each 1-Hz heading worth far less than its white noise
    assert mags[0].sigma > math.radians(4.0) * 10.0


def test_mag_heading_needs_a_declination(flight120, tmp_path):
    import shutil

    dst = tmp_path / "ft1"
    shutil.copytree(flight120, dst)
    y = dst / "chief" / "mag0" / "sensor.yaml"
    y.write_text("".join(line for line in y.read_text().splitlines(keepends=True) if "earth_field_n" not in line))
    fl = Flight.open(dst)
    with pytest.raises(ValueError, match="earth_field_n"):
        cm.mag_headings(fl, "chief")
    mags = cm.mag_headings(fl, "chief", cm.MagConfig(declination_deg=3.0))
    assert len(mags) > 100


def test_initial_state_from_first_fix(flight120):
    fl = Flight.open(flight120)
    imu = cm.load_imu(fl, "chief")
    fixes = cm.load_gnss_fixes(fl, "chief")
    ahrs = cm.ahrs_attitude(fl, "chief")
    st, P, t0 = cm.initial_state(imu, fixes, ahrs, cm.InitConfig(yaw_deg=30.0, yaw_sigma_deg=20.0))
    assert t0 == fixes.t[0]
    np.testing.assert_allclose(st.p_n + st.C_nb @ fixes.lever_arm_b, fixes.p_n[0], atol=1e-9)
    assert math.degrees(st.euler[2]) == pytest.approx(30.0)
    assert math.degrees(math.sqrt(P[8, 8])) == pytest.approx(20.0)
    assert np.all(np.diag(P) > 0) and np.count_nonzero(P - np.diag(np.diag(P))) == 0
    with pytest.raises(ValueError, match="extra_sigma"):
        cm.initial_state(imu, fixes, ahrs, layout=StateLayout.with_clock())


def test_truth_interpolation_and_results_roundtrip(flight120, cdgps_run, tmp_path):
    fl = Flight.open(flight120)
    tr = cm.load_truth(fl, "chief")
    a = tr.at(tr.t_ns[[10, 11]])
    mid = tr.at(np.array([(tr.t_ns[10] + tr.t_ns[11]) // 2]))
    np.testing.assert_allclose(mid["p_n"][0], a["p_n"].mean(axis=0), atol=1e-9)
    with pytest.raises(ValueError, match="outside"):
        tr.at(np.array([tr.t_ns[-1] + 10**9]))
    p = cm.write_results_csv(tmp_path / "r.csv", cdgps_run.t_ns, cdgps_run.estimates, cdgps_run.layout)
    data = np.loadtxt(p, delimiter=",", skiprows=1)
    np.testing.assert_array_equal(data[:, 0].astype(np.int64), cdgps_run.t_ns)
    np.testing.assert_allclose(data[:, 1:4], cdgps_run.estimates.p_n, atol=1e-4)
    with pytest.raises(ValueError, match="t_ns"):
        cm.write_results_csv(tmp_path / "r.csv", cdgps_run.t_ns[:-1], cdgps_run.estimates, cdgps_run.layout)
    with pytest.raises(ValueError, match="converge_s"):
        cm.error_metrics(cdgps_run.t_ns, cdgps_run.estimates, tr, cdgps_run.layout, -1.0)
    nan = cm.error_metrics(cdgps_run.t_ns, cdgps_run.estimates, None, cdgps_run.layout, 60.0)
    assert math.isnan(nan["heading_rmse_deg"]) and nan["series"] is None


# ------------------------------------------------------------------- alignment and integrity


def test_heading_offset_is_exact_for_any_heading_error(flight120):
    from coopnav.estimation.chief import _los_heading_offset

    fl = Flight.open(flight120)
    imu = cm.load_imu(fl, "chief")
    fixes = cm.load_gnss_fixes(fl, "chief")
    m = build_los(fl, "chief", imu, fixes, LosConfig(pixel_sigma_px=1e-4, time_sigma_s=0.0)).measurements[5]
    gtc = fl.table("chief", "groundtruth/cam0")
    i = int(np.argmin(np.abs(gtc["t_ns"] * 1e-9 - m.t)))
    C_true = so3.quat_to_dcm(cm.load_truth(fl, "chief").at(np.array([gtc["t_true_ns"][i]]))["q_nb"][0])
    base = _los_heading_offset(C_true, m)  # mount + baseline: hundredths of a degree
    assert abs(math.degrees(base)) < 0.1
    for err_deg in (-30.0, -5.0, 12.0, 25.0):
        C = so3.euler_to_dcm(0.0, 0.0, math.radians(err_deg)) @ C_true
        # exact but for the camera lever arm, which turns with the attitude: < 0.01°
        assert math.degrees(_los_heading_offset(C, m) - base) == pytest.approx(-err_deg, abs=0.01)


def test_gyro_rotation_between_frames_and_magnetometer_check():
    from coopnav.estimation.chief import GyroAttitude, _mag_agrees

    t = np.arange(0.0, 2.0, 0.01)
    w = np.tile([0.0, 0.0, 0.5], (t.size, 1))
    imu = cm.ImuData(t_ns=(t * 1e9).astype(np.int64), t=t, w_b=w, f_b=np.zeros_like(w), noise=None,
                     gyro_bias_sigma=0.0, accel_bias_sigma=0.0, rate_hz=100.0)
    g = GyroAttitude(imu)
    np.testing.assert_allclose(g.between(0.205, 0.755), so3.exp(np.array([0, 0, 0.5 * 0.55])), atol=1e-12)
    np.testing.assert_allclose(g.between(1.0, 0.5), so3.exp(np.array([0, 0, -0.25])), atol=1e-12)  # backwards
    # a bias equal to the rate leaves no rotation
    np.testing.assert_allclose(g.between(0.205, 0.755, [0.0, 0.0, 0.5]), np.eye(3), atol=1e-12)
    check = (np.array([0.0, 1.0]), np.array([0.0, 0.0]), np.array([0.1, 0.1]))
    assert _mag_agrees(check, 1.0, 0.25) and not _mag_agrees(check, 1.0, 0.35)
    assert _mag_agrees(check, 10.0, 3.0)  # no magnetometer sample near that time: no veto
    assert _mag_agrees(None, 1.0, 3.0)


def test_tracker_on_the_wrong_deputy_is_vetoed_by_the_magnetometer(flight2dep, tmp_path):
    """For the first 25 s the tracker reports deputy2's pixel as deputy1 (consistent LOS ~24°
    off) and loses deputy2: without the magnetometer check the heading would align onto it."""
    import shutil

    dst = tmp_path / "ft1-2dep"
    shutil.copytree(flight2dep, dst)
    fl = Flight.open(dst)
    lab = fl.labels("chief")
    cam = fl.camera("chief")
    rows = {}
    for k in range(lab["t_ns"].size):
        rows.setdefault(int(lab["t_ns"][k]), {})[str(lab["target"][k])] = k
    lines = ["#timestamp [ns],target,status,method,u [px],v [px],los_x [],los_y [],los_z [],cov_uu [px^2],"
             "cov_uv [px^2],cov_vv [px^2],score [],reason"]
    rng = np.random.default_rng(1)
    for t_ns, by in rows.items():
        for tgt, k in sorted(by.items()):
            src = by["deputy2"] if (tgt == "deputy1" and t_ns < 25e9) else k
            lost = (tgt == "deputy2" and t_ns < 25e9) or lab["in_fov"][src] != 1 or not np.isfinite(lab["u"][src])
            if lost:
                lines.append(f"{t_ns},{tgt},lost,NONE,,,,,,,,,,below_threshold")
                continue
            uv = np.array([lab["u"][src], lab["v"][src]]) + 0.3 * rng.standard_normal(2)
            los = cam.unproject(uv)
            lines.append(f"{t_ns},{tgt},tracked,TM_IN,{uv[0]},{uv[1]},{los[0]},{los[1]},{los[2]},0.09,0,0.09,0.9,")
    (dst / "results").mkdir(exist_ok=True)
    (dst / "results" / "track.csv").write_text("\n".join(lines) + "\n")
    run = run_chief(dst, ChiefConfig.from_name("los-cdgps", los_source="vision", converge_s=40.0))
    assert run.summary["alignments_vetoed_by_mag"] >= 3
    assert run.summary["heading_rmse_deg"] < 0.05
    blind = run_chief(dst, ChiefConfig.from_name("los-cdgps", los_source="vision", converge_s=40.0, use_mag=False))
    # without the magnetometer the first alignment is onto the wrong deputy, ~24° away
    assert blind.summary["alignments_vetoed_by_mag"] == 0
    assert abs(blind.summary["alignment_deg"][0] - run.summary["alignment_deg"][0]) > 15.0


def test_external_methods_are_delegated(flight120, monkeypatch):
    import types

    from coopnav.estimation import chief

    fake = types.ModuleType("fake_graph")
    fake.estimate = lambda flight, case, method, **opts: {"case": case, "method": method, "los": opts.get("los")}
    fake.compare = lambda flight, case, methods=None, configs=None, **opts: [
        {"method": m, "config": c} for m in methods for c in configs]
    monkeypatch.setitem(sys.modules, "fake_graph", fake)
    monkeypatch.setitem(chief.EXTERNAL_METHODS, "fakegraph", "fake_graph")
    assert chief.estimate(flight120, method="fakegraph", los="truth") == {"case": "chief", "method": "fakegraph",
                                                                          "los": "truth"}
    rows = chief.compare(flight120, methods=["fakegraph"], configs=["los-dgps"])
    assert rows == [{"method": "fakegraph", "config": "los-dgps"}]
    monkeypatch.setitem(chief.EXTERNAL_METHODS, "ghost", "coopnav.estimation.ghost_graph")
    with pytest.raises(ValueError, match="not implemented yet"):
        chief.estimate(flight120, method="ghost")
