"""``coopnav demo`` end to end (quick variant): both flights, both architectures, EKF and graph,
report.html and summary.json whose numbers are those of ``coopnav compare`` on the same flights."""

from __future__ import annotations

import json

import pytest

from coopnav.cli import main
from coopnav.demo import DEMO_PLAN, run_demo
from coopnav.pipeline.run import comparable


@pytest.mark.slow
def test_quick_demo_writes_report_and_summary(tmp_path, capsys):
    out = tmp_path / "demo"
    summ = run_demo(out, quick=True)
    assert (out / "report.html").is_file() and (out / "summary.json").is_file()
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["headline"] == summ["headline"]
    assert on_disk["extra"]["quick"] is True and on_disk["extra"]["runtime_s"] > 0
    by = {f["name"]: f for f in summ["flights"]}
    assert set(by) == {"ft1", "canyon"}
    assert by["ft1"]["images"] and "deputy1" in by["ft1"]["vision"] and "tau_det" in by["ft1"]["sweeps"]
    methods = {(h["case"], h["method"]) for h in summ["headline"]}
    assert {("chief", "ekf"), ("chief", "isam2"), ("chief", "batch"), ("son", "ekf"), ("son", "isam2"),
            ("son", "batch")} <= methods
    page = (out / "report.html").read_text()
    assert page.count('<img class="fig"') == len(summ["figures"]) >= 12
    err = capsys.readouterr()[1]
    assert "demo:" in err and "heading_rmse_deg" in err and "pos_rmse_m" in err

    # the report's numbers are those of `coopnav compare`, run separately on the same flights
    for name, case in (("ft1", "chief"), ("canyon", "son")):
        configs = DEMO_PLAN[name]["quick"].get("passes", DEMO_PLAN[name]["passes"])[0][1]
        args = ["compare", str(out / name), "--case", case, "--methods", "ekf", "--json"]
        if configs:
            args += ["--configs", *configs]
        assert main(args) == 0
        ref = json.loads(capsys.readouterr()[0])["rows"]
        ekf = [r for r in by[name][case]["rows"] if r["method"] == "ekf"]
        assert [comparable(r) for r in ekf] == [comparable(r) for r in ref]

    # a second demo re-uses the flights and every done stage
    again = run_demo(out, quick=True)
    statuses = {s["status"] for b in again["extra"]["branches"].values() for s in b["stages"]}
    assert statuses == {"skipped"}
    assert all(b["timings"]["simulate_s"] == 0.0 for b in again["extra"]["branches"].values())
