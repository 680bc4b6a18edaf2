"""``coopnav track`` / ``coopnav sweep``: hints from a flight, track.csv, metrics, failure paths.

Two short flights are simulated once per module with seeds that are not the presets' (a
20-s ft1 flight to track, a 60-s one to build a template database from). Every failure path
of the issue (no template for the range, target at the border, empty stripe, window outside
the image, NaN hint, unreadable frame) is driven through the pipeline and must end as a
"no measurement" row with its reason in track.csv, never as an exception.
"""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pytest

from coopnav.cli import main
from coopnav.io import Flight
from coopnav.pipeline.sweep import parse_sweep, run_sweep
from coopnav.pipeline.track import (
    TRACK_KIND,
    DatabaseSelector,
    attitude_at,
    broadcast_relative_position,
    load_inputs,
    make_selector,
    read_track_csv,
    run_inputs,
    run_tracker,
    summarize,
    write_track_csv,
)
from coopnav.sim.simulate import simulate_flight
from coopnav.templates import build_template_database, load_template_database
from vision.params import TrackerParams

JSON_KEYS = ("frames", "CD", "MD", "FA", "WD", "FA_WD", "N_upd", "err_u_mean_px",
             "err_u_std_px", "err_v_mean_px", "err_v_std_px", "action", "fps")


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    root = tmp_path_factory.mktemp("track")
    fl = root / "ft1_9101"
    simulate_flight("ft1", fl, seed=9101, duration_s=20.0, progress=False)
    src = root / "ft1_9102"
    simulate_flight("ft1", src, seed=9102, duration_s=60.0, progress=False)
    db = root / "templates"
    build_template_database([src], db, forbid_seeds=(1001, 2002, 3003))
    return fl, db


@pytest.fixture()
def flight_copy(flights, tmp_path):
    fl, db = flights
    dst = tmp_path / "flight"
    shutil.copytree(fl, dst)
    return dst, db


def _rows(path):
    cols = read_track_csv(path)
    return cols, len(cols["t_ns"])


# ------------------------------------------------------------------ the normal run
def test_run_tracker_writes_track_csv_and_the_paper_metrics(flight_copy):
    fl, db = flight_copy
    results, m = run_tracker(fl, templates=db)
    path = fl / "results" / "track.csv"
    assert path.exists() and m["track_csv"] == str(path)
    cols, n = _rows(path)
    inputs = load_inputs(fl)
    assert n == inputs.n_frames * len(inputs.targets) == m["frames"]
    np.testing.assert_array_equal(cols["t_ns"], inputs.t_ns)
    assert set(JSON_KEYS) <= set(m)
    assert m["fps"] > 0 and m["fps_wall"] > 0
    assert abs(m["CD"] + m["MD"] + m["FA"] + m["WD"] - 100.0) < 1e-9
    assert set(m["action"]) == {"DET", "TM_IN", "TM_OUT", "MF"}
    # The table says what the results say: declared rows have a unit LOS and a covariance.
    dec = np.isin(cols["status"], ("detected", "tracked"))
    assert np.all(cols["method"][dec] != "NONE") and np.all(cols["reason"][dec] == "")
    los = np.stack([cols["los_x"], cols["los_y"], cols["los_z"]], -1)[dec]
    np.testing.assert_allclose(np.linalg.norm(los, axis=1), 1.0, atol=1e-6)
    assert np.all(cols["cov_uu"][dec] > 0) and np.all(cols["cov_vv"][dec] > 0)
    assert np.all(cols["reason"][~dec] != "") and np.all(np.isnan(cols["u"][~dec]))
    # Re-scoring the file against the labels gives the reported figures.
    from vision.metrics import evaluate_arrays

    name = inputs.targets[0]
    again = evaluate_arrays(dec, cols["method"], cols["u"], cols["v"], inputs.in_fov[name],
                            inputs.u_true[name], inputs.v_true[name],
                            int(cols["template_updated"].sum()))
    assert pytest.approx(m["CD"]) == again.CD and again.N_upd == m["N_upd"]
    assert len(results[name]) == inputs.n_frames


def test_track_csv_roundtrip_and_schema(tmp_path, flights):
    fl, db = flights
    results, _ = run_tracker(fl, templates=db, write=False)
    rows = results["deputy1"]
    p = write_track_csv(tmp_path / "t.csv", rows)
    cols = read_track_csv(p)
    assert tuple(cols) == TRACK_KIND.keys
    np.testing.assert_allclose(cols["u"], [r.u for r in rows], atol=1e-6, equal_nan=True)
    assert list(cols["status"]) == [r.status for r in rows]
    with pytest.raises(ValueError, match="t_ns"):
        write_track_csv(tmp_path / "bad.csv", rows, [1, 2])


def test_hints_are_causal_and_close_to_the_truth(flights):
    fl, _ = flights
    f = Flight.open(fl)
    inputs = load_inputs(fl)
    t = inputs.t_ns
    rho, rate = broadcast_relative_position(f, "chief", "deputy1", t)
    gt_c = f.table("chief", "groundtruth")
    gt_d = f.table("deputy1", "groundtruth")
    p_c = np.stack([np.interp(t, gt_c["t_ns"], gt_c[k]) for k in ("p_x", "p_y", "p_z")], -1)
    p_d = np.stack([np.interp(t, gt_d["t_ns"], gt_d[k]) for k in ("p_x", "p_y", "p_z")], -1)
    err = np.linalg.norm(rho - (p_d - p_c), axis=1)
    ok = np.isfinite(err)
    assert ok.mean() > 0.9 and np.median(err[ok]) < 6.0  # GNSS-level, not the 80 m range
    # Only messages received by the frame time are used: a frame before the first message
    # has no hint.
    link = f.link("deputy1", "chief")
    early = np.array([int(link["t_ns"][0]) - 1], dtype=np.int64)
    r0, _ = broadcast_relative_position(f, "chief", "deputy1", early)
    assert np.all(np.isnan(r0))
    # Without propagation, frames between two messages share the older message's epoch.
    r_hold, _ = broadcast_relative_position(f, "chief", "deputy1", t, propagate=False)
    assert np.nanmax(np.linalg.norm(r_hold - rho, axis=1)) < 5.0
    assert np.isfinite(rate[ok]).all()


def test_filter_attitude_hint_is_closer_to_the_truth_than_the_autopilot(flights, capsys):
    """--attitude filter: the chief's own GNSS/INS/magnetometer filter without the camera."""
    from filters import so3

    fl, db = flights
    f = Flight.open(fl)
    ahrs = load_inputs(fl)
    filt = load_inputs(fl, attitude="filter")
    assert ahrs.attitude == "ahrs" and filt.attitude == "chief_filter"
    gt = f.table("chief", "groundtruth")
    q = np.stack([gt[k] for k in ("q_w", "q_x", "q_y", "q_z")], -1)
    C_true = so3.quat_to_dcm(attitude_at(gt["t_ns"], q, ahrs.t_ns, 0.0))

    def tilt_deg(C):  # RMS of the N, E components of the attitude error after 5 s
        err = np.array([so3.log(a @ b.T) for a, b in zip(C[5:], C_true[5:])])
        return np.degrees(np.sqrt(np.mean(err[:, :2] ** 2)))

    # on this 20-s flight the filter's tilt error is 0.3-0.5 deg while it converges (0.1 deg
    # over a whole flight), the autopilot's 0.4-1.2 deg
    assert tilt_deg(filt.C_nb) < 0.7 * tilt_deg(ahrs.C_nb)
    rc = main(["track", str(fl), "--templates", str(db), "--json", "--attitude", "filter"])
    assert rc == 0 and json.loads(capsys.readouterr().out)["attitude"] == "chief_filter"
    with pytest.raises(ValueError, match="attitude"):
        load_inputs(fl, attitude="gyro")


def test_filter_attitude_needs_fixes_or_a_son(flight_copy):
    fl, _ = flight_copy
    fix = fl / "chief" / "gnss0" / "fix.csv"
    header = fix.read_text().splitlines()[0]
    fix.write_text(header + "\n")  # no fix at all
    with pytest.raises(ValueError, match=r"fix\.csv.*attitude filter"):
        load_inputs(fl, attitude="filter")


# ------------------------------------------------------------------ failure paths
def _fail_rows(inputs, selector, params=None, frames=None):
    res, _ = run_inputs(inputs, params or TrackerParams(), selector, frames=frames)
    return res["deputy1"]


def test_unreadable_frame_becomes_a_row(flight_copy):
    fl, db = flight_copy
    inputs = load_inputs(fl)
    f = Flight.open(fl)
    bad = f.frame_path("chief", int(inputs.t_ns[3]))
    bad.write_bytes(b"not a png")
    f.frame_path("chief", int(inputs.t_ns[5])).unlink()
    _, m = run_tracker(fl, templates=db)
    cols, _ = _rows(fl / "results" / "track.csv")
    assert cols["reason"][3] == "unreadable_frame" and cols["method"][3] == "NONE"
    assert cols["reason"][5] == "unreadable_frame"
    assert m["frames"] == inputs.n_frames


def test_no_template_for_the_range(flights, tmp_path):
    fl, db = flights
    # A database whose range limits exclude every range of the flight.
    dbo = load_template_database(db)
    far = dataclasses.replace(dbo, range_bins_m=(200.0, 210.0))
    out = tmp_path / "t.csv"
    results, m = run_tracker(fl, templates=far, out=out)
    cols, _ = _rows(out)
    assert m["CD"] + m["MD"] == 100.0 and m["N_upd"] == 0
    det = np.char.startswith(cols["detail"], "DET:no_template")
    assert det.any() and np.all(cols["reason"][det] == "no_template_for_range")
    assert DatabaseSelector(dbo)(1e4) is None and DatabaseSelector(dbo)(float("nan")) is None


def test_nan_hint_empty_stripe_and_window_outside(flights, tmp_path):
    fl, db = flights
    inputs = load_inputs(fl)
    sel = make_selector(db)
    name = "deputy1"
    rho = np.array(inputs.rho_n[name], copy=True)
    C_nb = np.array(inputs.C_nb, copy=True)
    rho[0, 1] = np.nan  # a corrupt hint component while detecting: nan_hint
    C_nb[2] = np.nan  # an attitude hint lost: nan_hint
    # Target hinted 60 m above: its row is far above the image, the stripe misses it.
    rho[1] = rho[1] + np.array([0.0, 0.0, -300.0])  # (frames 0-2 detect: no track has started)
    mod = dataclasses.replace(inputs, rho_n={name: rho}, C_nb=C_nb)
    rows = _fail_rows(mod, sel)
    assert rows[0].reason == "nan_hint" and rows[0].method == "NONE"
    assert rows[2].reason == "nan_hint"
    assert rows[1].reason == "empty_stripe" and rows[1].status == "not_in_fov"
    # While tracking, a 60° attitude jump puts the prediction out of the image.
    res, _ = run_inputs(inputs, TrackerParams(), sel)
    k = next((i for i, r in enumerate(res[name][:-1]) if r.declared), None)
    assert k is not None, [r.detail for r in res[name]]
    from filters.so3 import euler_to_dcm

    C2 = np.array(inputs.C_nb, copy=True)
    C2[k + 1] = C2[k + 1] @ euler_to_dcm(0.0, 0.0, np.deg2rad(60.0))
    rows = _fail_rows(dataclasses.replace(inputs, C_nb=C2), sel)
    assert rows[k + 1].reason == "window_outside_image", rows[k + 1].detail
    assert rows[k + 1].method == "NONE"
    # All of it written to track.csv without an exception.
    write_track_csv(tmp_path / "t.csv", rows)
    assert read_track_csv(tmp_path / "t.csv")["reason"][k + 1] == "window_outside_image"


def test_target_at_the_border(flights):
    fl, db = flights
    inputs = load_inputs(fl)
    sel = make_selector(db)
    name = "deputy1"
    # A frame whose only target-like object is the database template pasted at the left
    # edge, in the hinted stripe: the best match touches the border.
    res, _ = run_inputs(inputs, TrackerParams(), sel, detection_only=True)
    r0 = res[name][0]
    tpl = sel(r0.range_m)[0][0]
    frames = [inputs.read_frame(i) for i in range(inputs.n_frames)]
    img = np.full_like(frames[0], int(np.median(tpl)))
    h, w = tpl.shape
    v = int(np.clip(round(r0.v_pr), h, img.shape[0] - h))
    img[v - h // 2: v - h // 2 + h, 0:w] = tpl
    frames[0] = img
    rows = _fail_rows(inputs, sel, TrackerParams(), frames)
    assert rows[0].reason == "target_at_border", rows[0].detail
    assert rows[0].method == "NONE" and rows[0].status == "lost"


# ------------------------------------------------------------------ metrics with a selector
def test_summarize_with_a_callable_selector_and_detection_only(flights):
    fl, db = flights
    inputs = load_inputs(fl)
    res, secs = run_inputs(inputs, TrackerParams(), make_selector(db), detection_only=True)
    m = summarize(inputs, res, secs)
    assert m["N_upd"] >= 0 and set(JSON_KEYS) <= set(m)
    assert all(r.method in ("DET", "NONE") for r in res["deputy1"])
    with pytest.raises(ValueError, match="templates"):
        make_selector(42)


# ------------------------------------------------------------------ sweeps
def test_parse_sweep():
    assert parse_sweep("tau_det=0.70:0.72:0.01") == ("tau_det", [0.7, 0.71, 0.72])
    assert parse_sweep("W_v_det=20:60:20") == ("W_v_det", [20, 40, 60])
    assert parse_sweep("tau_det=0.8,0.9") == ("tau_det", [0.8, 0.9])
    for bad, msg in (("tau_det", "expected"), ("nope=1:2:1", "unknown"),
                     ("tau_det=0.9:0.7:-0.1", "numbers"), ("W_v_det=10:20:2.5", "integers"),
                     ("polarity=1,2", "numeric"), ("tau_det=1.5", "tau_det"),
                     ("tau_det=0:1:0.0001", "values")):
        with pytest.raises(ValueError, match=msg):
            parse_sweep(bad)


def test_run_sweep_writes_table_and_plot(flights, tmp_path):
    fl, db = flights
    res = run_sweep(fl, "tau_det=0.80,0.86,0.95", templates=db, out_dir=tmp_path)
    assert [r["value"] for r in res["rows"]] == [0.8, 0.86, 0.95]
    # Detection only: a higher threshold declares a subset of the frames, so MD can only
    # grow and FA only shrink.
    md = [r["MD"] for r in res["rows"]]
    fa = [r["FA"] for r in res["rows"]]
    assert md == sorted(md) and fa == sorted(fa, reverse=True)
    text = (tmp_path / "sweep_tau_det.csv").read_text().splitlines()
    assert text[0].startswith("#tau_det,CD,MD,FA,WD,FA_WD") and len(text) == 4
    png = (tmp_path / "sweep_tau_det.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert res["best"] in (0.8, 0.86, 0.95)


# ------------------------------------------------------------------ CLI
def test_cli_track_json_and_errors(flight_copy, capsys):
    fl, db = flight_copy
    rc = main(["track", str(fl), "--templates", str(db), "--json", "--set", "tau_det=0.9"])
    out = capsys.readouterr().out
    assert rc == 0
    m = json.loads(out)
    assert set(JSON_KEYS) <= set(m) and m["frames"] == 20
    assert (fl / "results" / "track.csv").exists()
    rc = main(["track", str(fl), "--templates", str(db), "--set", "tau_det=oops"])
    err = capsys.readouterr().err
    assert rc == 1 and "tau_det" in err
    rc = main(["track", str(fl / "nope"), "--templates", str(db)])
    assert rc == 1 and "error" in capsys.readouterr().err


def test_cli_sweep_json(flights, tmp_path, capsys):
    fl, db = flights
    rc = main(["sweep", str(fl), "--param", "W_v_det=60,100", "--templates", str(db),
               "--out", str(tmp_path), "--json", "--no-plot"])
    res = json.loads(capsys.readouterr().out)
    assert rc == 0 and res["param"] == "W_v_det" and len(res["rows"]) == 2
    assert res["png"] is None and (tmp_path / "sweep_W_v_det.csv").exists()
    assert res["attitude"] == "ahrs"
    rc = main(["sweep", str(fl), "--param", "W_v_det=100", "--templates", str(db),
               "--out", str(tmp_path), "--json", "--no-plot", "--attitude", "filter"])
    assert rc == 0 and json.loads(capsys.readouterr().out)["attitude"] == "chief_filter"


def test_identity_swaps_are_counted_and_scored_wd(tmp_path):
    """A measurement of one deputy on the other deputy is a swap, and a WD in the metrics."""
    from pathlib import Path

    from coopnav.pipeline.track import FlightInputs, identity_swaps
    from vision.tracker import TrackResult

    n = 4
    t_ns = np.arange(n, dtype=np.int64) * 10**9
    truth = {"a": (np.array([100.0] * n), np.array([200.0] * n)),
             "b": (np.array([500.0] * n), np.array([210.0] * n))}
    inputs = FlightInputs(
        Path(tmp_path), "chief", ("a", "b"), t_ns, None, np.eye(3), np.tile(np.eye(3), (n, 1, 1)),
        {k: np.zeros((n, 3)) for k in truth}, {k: np.zeros((n, 3)) for k in truth},
        {k: np.array([True, True, True, False]) for k in truth},
        {k: truth[k][0] for k in truth}, {k: truth[k][1] for k in truth},
        {k: np.full(n, 80.0) for k in truth}, lambda i: None)

    def res(u, v):
        if u is None:
            return TrackResult(t=0.0, target="a", status="lost", method="NONE")
        return TrackResult(t=0.0, target="a", status="tracked", method="TM_IN", u=u, v=v)

    # a: right, on b (swap), lost, on b's position while b is out of view (no swap: FA).
    out_a = [res(100.5, 200.2), res(501.0, 211.0), res(None, None), res(500.0, 210.0)]
    out_b = [res(500.0, 210.0)] * 3 + [res(None, None)]
    sw = identity_swaps(out_a, "a", inputs)
    assert sw.tolist() == [False, True, False, False]
    assert not identity_swaps(out_b, "b", inputs).any()
    m = summarize(inputs, {"a": out_a, "b": out_b}, 1.0)
    assert m["targets"]["a"]["swaps"] == 1 and m["targets"]["a"]["WD"] == 25.0
    assert m["swaps"] == 1 and m["swap_pct"] == pytest.approx(100.0 / 8)


def test_metrics_by_background_add_up_and_pool_over_targets(tmp_path):
    """``by_background``: the paper's classes within the frames of each background of the
    labels (absent targets apart), per target and pooled over the targets."""
    from pathlib import Path

    from coopnav.pipeline.track import FlightInputs, background_groups
    from vision.tracker import TrackResult

    n = 4
    t_ns = np.arange(n, dtype=np.int64) * 10**9
    truth = {"a": (np.array([100.0] * n), np.array([200.0] * n)),
             "b": (np.array([500.0] * n), np.array([210.0] * n))}
    in_fov = {"a": np.array([True, True, True, False]), "b": np.array([True, True, False, False])}
    bg = {"a": np.array(["sky", "terrain", "terrain", "none"]),
          "b": np.array(["cloud", "terrain", "none", "none"])}
    args = (Path(tmp_path), "chief", ("a", "b"), t_ns, None, np.eye(3),
            np.tile(np.eye(3), (n, 1, 1)), {k: np.zeros((n, 3)) for k in truth},
            {k: np.zeros((n, 3)) for k in truth}, in_fov, {k: truth[k][0] for k in truth},
            {k: truth[k][1] for k in truth}, {k: np.full(n, 80.0) for k in truth}, lambda i: None)

    def res(u, v):
        if u is None:
            return TrackResult(t=0.0, target="a", status="lost", method="NONE")
        return TrackResult(t=0.0, target="a", status="tracked", method="TM_IN", u=u, v=v)

    # a: CD on sky, WD and MD on terrain, FA while absent; b: CD on cloud, MD on terrain, absent
    out = {"a": [res(100.5, 200.2), res(140.0, 200.0), res(None, None), res(300.0, 300.0)],
           "b": [res(500.0, 210.0), res(None, None), res(None, None), res(None, None)]}
    inputs = FlightInputs(*args, 1.0, "ahrs", bg)
    assert background_groups(inputs, "a").tolist() == ["sky", "terrain", "terrain", "absent"]
    m = summarize(inputs, out, 1.0)
    a = m["targets"]["a"]["by_background"]
    assert list(a) == ["sky", "terrain", "absent"]
    assert a["sky"] == {"frames": 1, "CD": 100.0, "MD": 0.0, "FA": 0.0, "WD": 0.0}
    assert a["terrain"] == {"frames": 2, "CD": 0.0, "MD": 50.0, "FA": 0.0, "WD": 50.0}
    assert a["absent"] == {"frames": 1, "CD": 0.0, "MD": 0.0, "FA": 100.0, "WD": 0.0}
    pooled = m["by_background"]
    assert list(pooled) == ["sky", "cloud", "terrain", "absent"]
    assert pooled["terrain"]["frames"] == 3 and pooled["terrain"]["MD"] == pytest.approx(200 / 3)
    assert pooled["absent"] == {"frames": 3, "CD": pytest.approx(200 / 3), "MD": 0.0,
                                "FA": pytest.approx(100 / 3), "WD": 0.0}
    assert sum(r["frames"] for r in pooled.values()) == 2 * n
    # truth without backgrounds (e.g. a converted log): no breakdown, the rest unchanged
    plain = summarize(FlightInputs(*args), out, 1.0)
    assert "by_background" not in plain and "by_background" not in plain["targets"]["a"]
    assert plain["CD"] == m["CD"] and plain["targets"]["a"]["WD"] == m["targets"]["a"]["WD"]
