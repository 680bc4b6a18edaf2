"""``coopnav run`` (coopnav.pipeline.run): rows equal ``coopnav compare``'s, resumable stages, atomic
outputs, manifests that notice changed inputs, external track.csv, errors."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from coopnav.cli import main
from coopnav.estimation import load_case
from coopnav.pipeline import run as rp
from coopnav.pipeline.run import comparable, run_pipeline

CHIEF_SEED, SON_SEED, IMG_SEED = 821, 822, 823  # not the presets' seeds


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    shutil.rmtree(dst / "results", ignore_errors=True)
    return dst


@pytest.fixture
def chief_flight(sim_flight, tmp_path) -> Path:
    return _copy(sim_flight("ft1", CHIEF_SEED, duration_s=90.0), tmp_path / "ft1")


@pytest.fixture
def son_flight(sim_flight, tmp_path) -> Path:
    return _copy(sim_flight("canyon", SON_SEED, duration_s=90.0), tmp_path / "canyon")


def _compare_cli(capsys, flight: Path, case: str, *extra) -> list[dict]:
    capsys.readouterr()
    rc = main(["compare", str(flight), "--case", case, "--json", *map(str, extra)])
    out, _ = capsys.readouterr()
    assert rc == 0
    return json.loads(out)["rows"]


def _mtimes(results: Path) -> dict[str, int]:
    return {p.name: p.stat().st_mtime_ns for p in results.rglob("*") if p.is_file()}


def test_chief_rows_equal_compare_cli(chief_flight, capsys):
    res = run_pipeline(chief_flight, "chief", progress=False)
    mod = load_case("chief")
    assert [(r["method"], r["config"]) for r in res["rows"]] == [(m, c) for m in mod.METHODS for c in mod.CONFIGS]
    cli = _compare_cli(capsys, chief_flight, "chief")
    assert [comparable(r) for r in res["rows"]] == [comparable(r) for r in cli]
    # the summaries on disk are the same rows, and the CSVs are the ones compare writes
    for r in res["rows"]:
        stem = rp.stage_stem("chief", r["method"], r["config"])
        assert comparable(rp.read_summary(chief_flight, stem)) == comparable(r)
        assert Path(r["results_csv"]).name == f"{stem}.csv"
    # wall-clock keys are the only ones dropped (and they differ between the two runs)
    assert set(res["rows"][0]) - set(comparable(res["rows"][0])) == {*rp.TIMING_KEYS, *rp.PATH_KEYS} & set(
        res["rows"][0])


def test_son_rows_equal_compare_cli_with_full_sky_twin(son_flight, capsys):
    configs = ["ins+pr2", "ins+los+pr2", "gnss-ins"]
    res = run_pipeline(son_flight, "son", configs=configs, progress=False)
    cli = _compare_cli(capsys, son_flight, "son", "--configs", *configs)
    assert [comparable(r) for r in res["rows"]] == [comparable(r) for r in cli]
    s = rp.read_series(son_flight, "son_ekf_ins+los+pr2")
    assert s is not None and s["e_pos"].shape == s["sigma_pos"].shape and s["nees_pos"].ndim == 1


def test_graph_rows_equal_compare(chief_flight, capsys):
    pytest.importorskip("gtsam")
    from coopnav.estimation import graph as gr

    res = run_pipeline(chief_flight, "chief", methods=["isam2"], configs=["los-cdgps"], progress=False)
    if "isam2" in load_case("chief").METHODS:  # once compare dispatches the graph methods itself
        ref = _compare_cli(capsys, chief_flight, "chief", "--methods", "isam2", "--configs", "los-cdgps")
    else:
        ref = gr.compare(chief_flight, "chief", methods=["isam2"], configs=["los-cdgps"])
    assert [comparable(r) for r in res["rows"]] == [comparable(r) for r in ref]
    assert res["rows"][0]["engine"] == "gtsam-isam2"


def test_rerun_skips_done_stages_and_reruns_changed_inputs(chief_flight):
    configs = ["gnss-ins-mag", "los-cdgps"]
    first = run_pipeline(chief_flight, "chief", configs=configs, progress=False)
    assert [s["status"] for s in first["stages"]] == ["ran", "ran"]
    results = chief_flight / "results"
    before = _mtimes(results)
    again = run_pipeline(chief_flight, "chief", configs=configs, progress=False)
    assert [s["status"] for s in again["stages"]] == ["skipped", "skipped"]
    assert _mtimes(results) == before  # nothing rewritten
    assert [comparable(r) for r in again["rows"]] == [comparable(r) for r in first["rows"]]

    # a changed input (any dataset file) re-runs the stages that read it
    sy = chief_flight / "chief" / "imu0" / "sensor.yaml"
    sy.write_text(sy.read_text() + "# edited\n")
    changed = run_pipeline(chief_flight, "chief", configs=configs, progress=False)
    assert [s["status"] for s in changed["stages"]] == ["ran", "ran"]
    assert all(s["reason"] == "inputs or code changed" for s in changed["stages"])

    # a missing manifest (interrupted stage) or a damaged output re-runs that stage only
    (results / "manifest" / "chief_ekf_gnss-ins-mag.json").unlink()
    (results / "chief_ekf_los-cdgps.summary.json").write_text("{")
    assert [s["status"] for s in run_pipeline(chief_flight, "chief", configs=configs, progress=False)["stages"]] \
        == ["ran", "ran"]
    (results / "chief_ekf_los-cdgps.series.npz").unlink()
    assert [s["status"] for s in run_pipeline(chief_flight, "chief", configs=configs, progress=False)["stages"]] \
        == ["skipped", "ran"]
    forced = run_pipeline(chief_flight, "chief", configs=configs, force=True, progress=False)
    assert [s["status"] for s in forced["stages"]] == ["ran", "ran"]
    assert all(s["reason"] == "forced" for s in forced["stages"])


def test_crash_leaves_no_done_stage_and_resume_runs_only_the_rest(chief_flight, monkeypatch):
    real = rp._run_estimation
    calls = []

    def flaky(case, flight, method, config, opts, twin):
        calls.append(config)
        if config == "los-dgps":
            raise RuntimeError("simulated crash")
        return real(case, flight, method, config, opts, twin)

    monkeypatch.setattr(rp, "_run_estimation", flaky)
    with pytest.raises(RuntimeError, match="simulated crash"):
        run_pipeline(chief_flight, "chief", progress=False)
    results = chief_flight / "results"
    assert (results / "manifest" / "chief_ekf_gnss-ins-mag.json").is_file()
    assert not (results / "manifest" / "chief_ekf_los-dgps.json").exists()
    assert not (results / "chief_ekf_los-dgps.summary.json").exists()
    assert not list(results.rglob(".*.tmp"))  # atomic writes leave no temporary files
    monkeypatch.setattr(rp, "_run_estimation", real)
    res = run_pipeline(chief_flight, "chief", progress=False)
    assert [s["status"] for s in res["stages"]] == ["skipped", "ran", "ran"]


def test_vision_stage_and_external_track_csv(tmp_path):
    from coopnav.sim.simulate import simulate_flight

    flight = tmp_path / "img"
    simulate_flight("ft1", flight, seed=IMG_SEED, duration_s=40.0, images=True, progress=False)
    configs = ["gnss-ins-mag", "los-cdgps"]
    res = run_pipeline(flight, "chief", configs=configs, progress=False)
    assert [(s["name"], s["status"]) for s in res["stages"]] == [
        ("vision", "ran"), ("chief_ekf_gnss-ins-mag", "ran"), ("chief_ekf_los-cdgps", "ran")]
    results = flight / "results"
    tj = json.loads((results / "track.json").read_text())
    assert tj["frames"] == res["vision"]["frames"] and "CD" in tj
    man = json.loads((results / "manifest" / "chief_ekf_los-cdgps.json").read_text())
    assert man["inputs"]["track_csv"] == rp._file_sha(results / "track.csv")
    assert json.loads((results / "manifest" / "chief_ekf_gnss-ins-mag.json").read_text())["inputs"]["track_csv"] \
        is None
    again = run_pipeline(flight, "chief", configs=configs, progress=False)
    assert [s["status"] for s in again["stages"]] == ["skipped"] * 3

    # someone else's track.csv (another tracker, other --set values): used as is, never overwritten,
    # and only the stage that reads it re-runs
    text = (results / "track.csv").read_text().splitlines()
    col = text[0].split(",").index("score []")
    i = next(k for k, ln in enumerate(text) if k and ln.split(",")[col])
    cells = text[i].split(",")
    cells[col] = f"{float(cells[col]) * 0.999:.6f}"  # a different score: a different file, still valid
    text[i] = ",".join(cells)
    external = "\n".join(text) + "\n"
    (results / "track.csv").write_text(external)
    ext = run_pipeline(flight, "chief", configs=configs, progress=False)
    assert [s["status"] for s in ext["stages"]] == ["external", "skipped", "ran"]
    assert (results / "track.csv").read_text() == external
    forced = run_pipeline(flight, "chief", configs=["los-cdgps"], force=True, progress=False)
    assert forced["stages"][0]["status"] == "ran"
    assert (results / "track.csv").read_text() != external


def test_cli_run_json_and_table(chief_flight, capsys):
    rc = main(["run", str(chief_flight), "--case", "chief", "--configs", "gnss-ins-mag", "--json"])
    out, err = capsys.readouterr()
    assert rc == 0
    d = json.loads(out)
    assert set(d) >= {"flight", "case", "stages", "rows", "vision", "wall_s"}
    assert d["rows"][0]["config"] == "gnss-ins-mag" and d["stages"][0]["status"] == "ran"
    rc = main(["run", str(chief_flight), "--case", "chief", "--configs", "gnss-ins-mag", "--methods", "ekf"])
    out, err = capsys.readouterr()
    assert rc == 0 and out == ""
    assert "0 stage(s) run" in err and "gnss-ins-mag" in err
    # the lead's spelling: comma-separated methods; --report writes the flight's report
    rc = main(["run", str(chief_flight), "--case", "chief", "--configs", "gnss-ins-mag", "--methods", "ekf,isam2",
               "--report", "--quiet"])
    out, err = capsys.readouterr()
    assert rc == 0 and "1 stage(s) run" in err and "isam2" in err
    assert (chief_flight / "results" / "report.html").is_file()
    assert (chief_flight / "results" / "chief_isam2_gnss-ins-mag.summary.json").is_file()


@pytest.mark.parametrize("kw, match", [
    ({"case": "deputy"}, "--case"),
    ({"case": "chief", "methods": ["ukf"]}, "--methods"),
    ({"case": "chief", "configs": ["los-rtk"]}, "--configs"),
    ({"case": "chief", "sweeps": ["tau_det=0.8,0.9"]}, "--sweep"),
    ({"case": "chief", "options": {"los": "vision"}}, "track.csv"),
])
def test_bad_arguments_raise_value_error(chief_flight, kw, match):
    case = kw.pop("case")
    with pytest.raises(ValueError, match=match):
        run_pipeline(chief_flight, case, progress=False, **kw)


def test_euler_sigma_matches_sampling():
    from filters import so3

    rng = np.random.default_rng(5)
    q = so3.euler_to_quat(0.3, -0.2, 2.5)[None]
    A = rng.normal(size=(3, 3)) * np.radians(0.5)
    P = (A @ A.T + np.eye(3) * np.radians(0.05) ** 2)[None]
    sig = rp._euler_sigma(q, P)[0]
    d = rng.multivariate_normal(np.zeros(3), P[0], size=40000)
    C = so3.quat_to_dcm(q)[0]
    e = so3.dcm_to_euler(so3.exp(d) @ C) - so3.dcm_to_euler(C)[None]
    e = (e + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(sig, e.std(axis=0), rtol=0.03)


def test_comparable_drops_only_wall_clock_and_paths():
    row = {"runtime_s": 1.0, "realtime_factor": 2.0, "cpu_s": 0.5, "load_s": 0.1, "results_csv": "/x.csv",
           "t0_s": 3.0, "nees_mean": float("nan"), "graph_stats": {"isam2": {"t_update_s": 1.0, "updates": 4}}}
    assert comparable(row) == {"t0_s": 3.0, "nees_mean": None, "graph_stats": {"isam2": {"updates": 4}}}
