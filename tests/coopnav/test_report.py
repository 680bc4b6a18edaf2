"""``coopnav report`` (coopnav.report): self-contained HTML, summary.json, and numbers that are exactly
those of ``coopnav compare`` / ``coopnav stats`` / ``coopnav track``."""

from __future__ import annotations

import base64
import html
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from coopnav.cli import main
from coopnav.estimation import load_case
from coopnav.flightstats import flight_statistics
from coopnav.pipeline.run import comparable, jsonable, run_pipeline
from coopnav.report import build_report, format_cell, prediction_errors, report_flight

CHIEF_SEED, SON_SEED, IMG_SEED = 831, 832, 833  # not the presets' seeds
CHIEF_CONFIGS = ["gnss-ins-mag", "los-cdgps"]
SON_CONFIGS = ["ins+pr2", "ins+los+pr2"]


@pytest.fixture(scope="module")
def processed(sim_flight, tmp_path_factory):
    base = tmp_path_factory.mktemp("report")
    chief = base / "ft1"
    son = base / "canyon"
    shutil.copytree(sim_flight("ft1", CHIEF_SEED, duration_s=90.0), chief)
    shutil.copytree(sim_flight("canyon", SON_SEED, duration_s=90.0), son)
    run_pipeline(chief, "chief", ["ekf"], CHIEF_CONFIGS, progress=False)
    run_pipeline(son, "son", ["ekf"], SON_CONFIGS, progress=False)
    run_pipeline(chief, "chief", ["isam2"], ["los-cdgps"], progress=False)
    run_pipeline(son, "son", ["isam2"], ["ins+los+pr2"], progress=False)
    out = base / "report"
    summ = build_report([chief, son], out, title="test report")
    return {"chief": chief, "son": son, "out": out, "summary": summ}


def _compare(capsys, flight, case, configs, methods=("ekf",)) -> list[dict]:
    rows = []
    for m in methods:
        if m in load_case(case).METHODS:
            capsys.readouterr()
            assert main(["compare", str(flight), "--case", case, "--methods", m, "--configs", *configs,
                         "--json"]) == 0
            rows += json.loads(capsys.readouterr()[0])["rows"]
        else:
            from coopnav.estimation import graph as gr

            rows += gr.compare(flight, case, methods=[m], configs=list(configs))
    return rows


def test_report_numbers_equal_compare_run_separately(processed, capsys):
    summ = processed["summary"]
    f_chief, f_son = summ["flights"]
    ref_chief = _compare(capsys, processed["chief"], "chief", CHIEF_CONFIGS)
    ref_son = _compare(capsys, processed["son"], "son", SON_CONFIGS)
    ref_chief += _compare(capsys, processed["chief"], "chief", ["los-cdgps"], ("isam2",))
    ref_son += _compare(capsys, processed["son"], "son", ["ins+los+pr2"], ("isam2",))
    assert [comparable(r) for r in f_chief["chief"]["rows"]] == [comparable(r) for r in ref_chief]
    assert [comparable(r) for r in f_son["son"]["rows"]] == [comparable(r) for r in ref_son]
    # the HTML shows those numbers, formatted as compare's table formats them
    page = (processed["out"] / "report.html").read_text()
    for r in ref_chief:
        cells = "".join(f"<td>{html.escape(format_cell(r[k]))}</td>" for k in
                        ("heading_rmse_deg", "roll_rmse_deg", "pitch_rmse_deg", "heading_max_deg", "pos_rmse_m",
                         "nees_mean", "nees_in_95_pct", "los_used", "los_rejected"))
        assert cells in page, r["config"]
    for r in ref_son:
        cells = "".join(f"<td>{html.escape(format_cell(r[k]))}</td>" for k in
                        ("pos_rmse_m", "horiz_rmse_m", "vert_rmse_m", "pos_max_m", "nees_mean", "nees_in_95_pct",
                         "los_used", "los_rejected", "pr_used"))
        assert cells in page, r["config"]
    # summary.json on disk is what build_report returned
    assert json.loads((processed["out"] / "summary.json").read_text())["flights"] == summ["flights"]
    assert not f_chief["chief"]["stale"] and not f_son["son"]["stale"]


def test_html_is_self_contained_with_every_figure_embedded(processed):
    page = (processed["out"] / "report.html").read_text()
    summ = processed["summary"]
    imgs = re.findall(r'<img class="fig"[^>]*src="([^"]+)"', page)
    assert len(imgs) == len(summ["figures"]) >= 8
    names = {f["name"] for f in summ["figures"]}
    assert {"fig12_detection_prediction", "fig15_tracking_prediction", "chief_attitude_error", "chief_nees",
            "son_configs", "son_position_error", "son_nees"} <= names
    for src, fig in zip(imgs, summ["figures"]):
        assert src.startswith("data:image/png;base64,")
        png = base64.b64decode(src.split(",", 1)[1])
        assert png[:8] == b"\x89PNG\r\n\x1a\n"
        assert (processed["out"] / fig["file"]).read_bytes() == png
    # nothing fetched from elsewhere
    assert not re.search(r'(src|href)="(?!data:|#)', page)
    assert "http://" not in page and "https://" not in page


def test_prediction_series_match_flight_statistics(processed):
    for key in ("chief", "son"):
        p = prediction_errors(processed[key])
        st = flight_statistics(processed[key])
        for name, e in (("det_pred", p["det"]), ("trk_pred", p["trk"])):
            for i, ax in enumerate("uv"):
                x = e[:, i][np.isfinite(e[:, i])]
                mean, std = (float(np.mean(x)), float(np.std(x))) if x.size else (np.nan, np.nan)
                assert mean == pytest.approx(st[f"{name}_{ax}_mean_px"], rel=1e-12, abs=1e-12, nan_ok=True)
                assert std == pytest.approx(st[f"{name}_{ax}_std_px"], rel=1e-12, abs=1e-12, nan_ok=True)
        assert np.isfinite(p["trk"]).any()  # the son sees the father in this flight
        f = next(f for f in processed["summary"]["flights"] if f["dir"] == str(processed[key]))
        assert f["stats"] == jsonable(st)  # NaN → null in summary.json


def test_stale_rows_are_flagged(processed, tmp_path):
    flight = tmp_path / "ft1"
    shutil.copytree(processed["chief"], flight)
    sy = flight / "chief" / "mag0" / "sensor.yaml"
    sy.write_text(sy.read_text() + "# edited\n")
    summ = report_flight(flight, tmp_path / "rep")
    rows = summ["flights"][0]["chief"]["rows"]
    assert sorted(map(tuple, summ["flights"][0]["chief"]["stale"])) == sorted((r["method"], r["config"]) for r in rows)
    assert '<tr class="stale">' in (tmp_path / "rep" / "report.html").read_text()


def test_vision_tables_are_those_of_coopnav_track(tmp_path, capsys):
    from coopnav.report import _vision_from_csv
    from coopnav.sim.simulate import simulate_flight

    flight = tmp_path / "img"
    simulate_flight("ft1", flight, seed=IMG_SEED, duration_s=40.0, images=True, progress=False)
    run_pipeline(flight, "chief", ["ekf"], ["los-cdgps"], sweeps=["tau_det=0.80,0.86"], progress=False)
    capsys.readouterr()
    assert main(["report", str(flight), "--json"]) == 0
    summ = json.loads(capsys.readouterr()[0])
    assert Path(summ["html"]) == flight / "results" / "report.html"
    v = summ["flights"][0]["vision"]["deputy1"]
    assert v["source"].startswith("results/track.json")
    track = json.loads((flight / "results" / "track.json").read_text())["targets"]["deputy1"]
    for k in ("MD", "FA", "CD", "WD", "N_upd", "FA_WD"):
        assert v["table5"][k] == track[k]
    assert v["table8"] == track["table8"]
    # recomputed from track.csv + labels (an external track.csv): the same classes, errors to the
    # 1e-6 px of the file's format
    m = _vision_from_csv(flight)["deputy1"]["metrics"]
    for k in ("MD", "FA", "CD", "WD", "N_upd", "FA_WD"):
        assert m[k] == track[k]
    for k in ("err_u_mean_px", "err_u_std_px", "err_v_mean_px", "err_v_std_px"):
        assert m[k] == pytest.approx(track[k], abs=1e-5)
    # the by-background rows: those of coopnav track, in the JSON and in the page
    assert v["by_background"] == track["by_background"] == m["by_background"]
    assert sum(r["frames"] for r in v["by_background"].values()) == track["frames"]
    assert "By background" in (flight / "results" / "report.html").read_text()
    assert [r["value"] for r in summ["flights"][0]["sweeps"]["tau_det"]] == [0.8, 0.86]
    names = {f["name"] for f in summ["figures"]}
    assert {"fig13_tau_det", "fig16_accuracy_deputy1"} <= names


def test_nothing_to_report_is_an_error(sim_flight, tmp_path, capsys):
    flight = tmp_path / "raw"
    shutil.copytree(sim_flight("ft1", CHIEF_SEED, duration_s=90.0), flight)
    shutil.rmtree(flight / "labels")
    shutil.rmtree(flight / "results", ignore_errors=True)
    with pytest.raises(ValueError, match="nothing to report"):
        report_flight(flight)
    assert main(["report", str(flight), str(flight)]) == 1  # several flights need --out
    assert "--out" in capsys.readouterr()[1]
