"""The factor graphs (iSAM2 online, batch LM) against the EKFs on the same short flights.

Both estimators get the same measurement objects and initialisation; where they differ, the
difference of two consistent estimates of the same state must be explained by their
covariances. The check is on the attitude and position at the output epochs after the
convergence time: ``d² = dᵀ (P_ekf + P_graph)⁻¹ d`` (3-D, χ²(3) or smaller when the two are
correlated, as they are), mean ≤ 3 and ≥ 95 % of the epochs under the 99 % quantile. A 0.3°
heading offset on the chief (six σ) or a 10 m position offset on the son fail it.
"""

from __future__ import annotations

import csv

import numpy as np
import pytest

pytest.importorskip("gtsam")

from scipy.stats import chi2  # noqa: E402

from coopnav.estimation import chief as ch  # noqa: E402
from coopnav.estimation import common as cm  # noqa: E402
from coopnav.estimation import graph as gr  # noqa: E402
from coopnav.estimation import son as sn  # noqa: E402
from coopnav.io import Flight  # noqa: E402
from filters import so3  # noqa: E402

CHIEF_SEED, SON_SEED = 611, 612  # not the presets' seeds


@pytest.fixture(scope="module")
def chief_runs(sim_flight):
    path = sim_flight("ft1", CHIEF_SEED, duration_s=90.0)
    flight = Flight.open(path)
    cfg = ch.config_from_options("los-cdgps", {"los": "truth"}, flight)
    return path, {"ekf": ch.run_chief(flight, cfg), "isam2": gr.run_chief(flight, cfg, "isam2"),
                  "batch": gr.run_chief(flight, cfg, "batch")}


@pytest.fixture(scope="module")
def son_runs(sim_flight):
    path = sim_flight("canyon", SON_SEED, duration_s=90.0)
    flight = Flight.open(path)
    cfg = sn.config_from_options("ins+los+pr2", {"los": "truth"}, flight)
    # the graph solves the son's model without the Gauss–Markov bias states (sn.NO_STATES,
    # nor the shadow matching, built by the same sn.son_inputs, Doppler included); the EKF of that model is its
    # like-for-like peer, the full EKF is kept apart
    legacy = cfg.replace_flat(**sn.NO_STATES, shadow_enabled=False)
    return path, {"ekf": sn.run_son(flight, legacy), "ekf_full": sn.run_son(flight, cfg),
                  "isam2": gr.run_son(flight, cfg, "isam2"), "batch": gr.run_son(flight, cfg, "batch")}


def _d2(a, b, block, t_min):
    """Normalised squared difference of two runs' attitude ('att') or position ('p') blocks."""
    ea, eb, lay = a.estimates, b.estimates, a.layout
    assert np.array_equal(a.t_ns, b.t_ns)
    if block == "att":
        d = so3.log(np.einsum("nij,nkj->nik", so3.quat_to_dcm(ea.q_nb), so3.quat_to_dcm(eb.q_nb)))
        sl = lay.att
    else:
        d = ea.p_n - eb.p_n
        sl = lay.p
    S = ea.P[:, sl, sl] + eb.P[:, sl, sl]
    d2 = np.einsum("ni,ni->n", d, np.linalg.solve(S, d[:, :, None])[:, :, 0])
    t = a.t_ns * 1e-9
    return d2[t >= t[0] + t_min]


def _agree(d2):
    assert np.mean(d2) <= 3.0, f"mean normalised difference {np.mean(d2):.2f} > 3"
    assert np.mean(d2 <= chi2.ppf(0.99, 3)) >= 0.95


@pytest.mark.parametrize("method", ["batch", "isam2"])
def test_chief_graph_agrees_with_ekf_within_covariances(chief_runs, method):
    _, runs = chief_runs
    for block in ("att", "p"):
        _agree(_d2(runs["ekf"], runs[method], block, t_min=60.0))


def test_chief_graph_accuracy_and_counts(chief_runs):
    _, runs = chief_runs
    ekf, isam, batch = runs["ekf"].summary, runs["isam2"].summary, runs["batch"].summary
    for s in (isam, batch):
        assert set(cm.summary_keys()) <= set(s)
        assert s["los_used"] >= 0.9 * ekf["los_used"] and s["los_rejected"] == 0
        assert s["heading_rmse_deg"] < 0.1  # the CDGPS+LOS level, not the magnetometer's
    assert isam["heading_rmse_deg"] <= 1.1 * ekf["heading_rmse_deg"]
    assert batch["heading_rmse_deg"] <= ekf["heading_rmse_deg"]
    # the chief uses the magnetometer only until the first LOS, as the EKF does
    assert 0 < isam["mag_used"] < isam["mag_available"] and isam["mag_skipped"] > 0


def test_isam2_converges_from_25_degree_heading_error_without_magnetometer(chief_runs):
    """No heading-alignment step: the iterated iSAM2 update takes the first LOS from 25° off."""
    path, _ = chief_runs
    flight = Flight.open(path)
    imu, fixes = cm.load_imu(flight, "chief"), cm.load_gnss_fixes(flight, "chief")
    truth = cm.load_truth(flight, "chief")
    t0 = fixes.t[np.searchsorted(fixes.t, imu.t[0] - 1e-9)]
    yaw0 = np.degrees(so3.quat_to_euler(truth.at(np.array([round(t0 * 1e9)]))["q_nb"][0])[2])
    cfg = ch.ChiefConfig.from_name("los-cdgps", use_mag=False, los_seed=3,
                                   init=cm.InitConfig(yaw_deg=yaw0 + 25.0, yaw_sigma_deg=25.0))
    run = gr.run_chief(flight, cfg, "isam2")
    assert abs(np.degrees(run.metrics["series"]["err_euler"][0, 2])) > 24.0
    assert run.summary["mag_used"] == 0 and run.summary["los_rejected"] == 0
    assert run.summary["graph_stats"]["isam2"]["extra_iterations"] > 0
    assert run.summary["heading_rmse_deg"] < 0.10


def test_graph_tampered_heading_fails_the_agreement(chief_runs):
    """The agreement test has teeth: 0.3° of heading offset is caught."""
    _, runs = chief_runs
    b = runs["batch"]
    R = so3.euler_to_dcm(0.0, 0.0, np.radians(0.3))
    q = so3.dcm_to_quat(np.einsum("ij,njk->nik", R, so3.quat_to_dcm(b.estimates.q_nb)))
    from dataclasses import replace

    bad = replace(b, estimates=replace(b.estimates, q_nb=q))
    with pytest.raises(AssertionError):
        _agree(_d2(runs["ekf"], bad, "att", t_min=60.0))


@pytest.mark.parametrize("method", ["batch", "isam2"])
def test_son_graph_agrees_with_ekf_within_covariances(son_runs, method):
    _, runs = son_runs
    for block in ("att", "p"):
        _agree(_d2(runs["ekf"], runs[method], block, t_min=0.0))


def test_son_graph_counts_and_keys(son_runs):
    _, runs = son_runs
    ekf = runs["ekf"].summary
    for m in ("isam2", "batch"):
        s = runs[m].summary
        assert set(sn.SUMMARY_KEYS) <= set(s)
        assert s["pr_used"] + s["pr_rejected"] == ekf["pr_used"] + ekf["pr_rejected"]
        assert s["los_used"] + s["los_rejected"] == ekf["los_used"] + ekf["los_rejected"]
        prr, prr_ekf = s["counts"]["prr"], ekf["counts"]["prr"]  # the Doppler factors
        assert prr["used"] + prr["rejected"] == prr_ekf["used"] + prr_ekf["rejected"] > 0
        assert s["pos_rmse_m"] < 3.0 * ekf["pos_rmse_m"]
    # issue 7's isam2 ≤ 1.1 × ekf is measured by benchmarks/bench_graph.py on five 5-min flights
    # (0.91–1.06 with the Doppler factor); on this 90-s flight, whose son drifts to 10–14 m while
    # the heading converges, the two filters' drifts differ by 13 %
    assert runs["isam2"].summary["pos_rmse_m"] <= 1.2 * ekf["pos_rmse_m"]
    # what the EKF's bias states add over that model (the graph does not have them)
    assert runs["ekf_full"].summary["pos_rmse_m"] < ekf["pos_rmse_m"]


def test_estimate_writes_the_ekf_results_layout(chief_runs, tmp_path):
    """``estimate`` (the CLI's entry point) writes results/<case>_<method>.csv with the EKF's
    columns and returns the same JSON keys."""
    import shutil

    path, _ = chief_runs
    flight = tmp_path / "f"
    shutil.copytree(path, flight)
    s = gr.estimate(flight, "chief", "isam2", los="truth")
    assert s["case"] == "chief" and s["method"] == "isam2"
    out = flight / "results" / "chief_isam2.csv"
    assert s["results_csv"] == str(out)
    with out.open() as f:
        header = next(csv.reader(f))
    from filters.errorstate import StateLayout

    assert header == [h for _, h, _ in cm.results_columns(StateLayout())]
    with pytest.raises(ValueError, match="--method"):
        gr.estimate(flight, "chief", "ekf")
    with pytest.raises(ValueError, match="--case"):
        gr.estimate(flight, "deputy", "isam2")


def test_graph_config_errors():
    with pytest.raises(ValueError, match="keyframes"):
        gr.GraphConfig(keyframes="imu")
    with pytest.raises(ValueError, match="max_gap_s"):
        gr.GraphConfig(max_gap_s=0.0)
    with pytest.raises(ValueError, match="robust"):
        gr.GraphConfig(robust="l2")


def test_graph_leaves_out_the_detections_offered_to_every_deputy(sim_flight):
    # a track.csv of the truth labels where deputy2's rows after 30 s are refused for identity:
    # the EKF offers each to both deputies and attributes it; the graph must use none of them
    path = sim_flight("ft1-2dep", 613, duration_s=60.0)
    fl = Flight.open(path)
    lab = fl.labels("chief")
    m = (lab["in_fov"] == 1) & np.isfinite(lab["u"])
    t_ns = np.array(lab["t_ns"][m], dtype=np.int64)
    uv = np.column_stack([lab["u"][m], lab["v"][m]])
    los = fl.camera("chief").unproject(uv)
    n = t_ns.size
    refused = (np.array(lab["target"][m]) == "deputy2") & (t_ns > 30e9)
    tracks = {"t_ns": t_ns, "target": np.array(lab["target"][m], dtype=object),
              "status": np.where(refused, "lost", "tracked").astype(object),
              "method": np.array(["TM_IN"] * n, dtype=object), "u": uv[:, 0], "v": uv[:, 1],
              "los_x": los[:, 0], "los_y": los[:, 1], "los_z": los[:, 2], "cov_uu": np.full(n, 0.25),
              "cov_uv": np.zeros(n), "cov_vv": np.full(n, 0.25), "score": np.full(n, 0.95),
              "reason": np.where(refused, "assoc_other_target", "").astype(object)}
    cfg = ch.ChiefConfig.from_name("los-cdgps", los_source="vision", converge_s=20.0)
    from filters.errorstate import StateLayout

    inp = ch.chief_inputs(fl, cfg, StateLayout(), tracks=tracks)
    n_offered = int(np.sum(inp.los.group >= 0))
    assert n_offered == 2 * int(refused.sum()) > 20  # one per deputy
    g = gr.run_chief(fl, cfg, "isam2", tracks=tracks).summary
    n_regular = len(inp.los.measurements) - n_offered
    # (the graph may skip a LOS at the edges of its keyframes; the offered ones would add > 20)
    assert n_regular - 2 <= g["los_used"] + g["los_rejected"] <= n_regular
    assert ch.run_chief(fl, cfg, tracks=tracks).summary["los_attributed"] > 0.8 * refused.sum()
