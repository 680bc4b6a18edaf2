"""``coopnav montecarlo`` on dask.distributed: a local cluster of 2 workers, an existing scheduler,
interruption (Ctrl-C) and resumption that computes only the missing runs, aggregation."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("distributed")

from coopnav import montecarlo as mc  # noqa: E402
from coopnav.montecarlo import aggregate, run_campaign  # noqa: E402
from coopnav.pipeline.run import comparable  # noqa: E402

DURATION = 75.0  # s: short flights (errors are counted after 60 s) keep a run at ~2 s
SEED0 = 31000


def _files(folder: Path) -> dict[int, bytes]:
    return {int(p.stem.split("_")[1]): p.read_bytes() for p in (folder / "runs").glob("seed_*.json")}


def test_local_cluster_campaign_resumes_only_missing_runs(tmp_path):
    out = tmp_path / "c"
    kw = dict(duration_s=DURATION, seed0=SEED0, workers=2, progress=False)
    first = run_campaign("ft1", 4, out, **kw)
    seeds = [SEED0 + i for i in range(4)]
    assert first["seeds"] == seeds and first["computed"] == seeds and first["reused"] == [] and not first["failed"]
    assert first["spec"]["case"] == "chief" and first["spec"]["config"] == "los-cdgps" and not first["images"]
    assert first["metrics"]["heading_rmse_deg"]["n"] == 4
    man = json.loads((out / "campaign.json").read_text())
    assert man["seeds"] == seeds and man["spec"]["preset"] == "ft1" and "no images" in man["images"]
    assert json.loads((out / "summary.json").read_text())["metrics"] == first["metrics"]

    files = _files(out)
    assert sorted(files) == seeds
    for s in (seeds[1], seeds[3]):
        (out / "runs" / f"seed_{s}.json").unlink()
    (out / "runs" / f"seed_{seeds[2]}.json").write_text("{")  # a damaged file counts as missing
    again = run_campaign("ft1", 5, out, **kw)  # and one more run
    assert again["computed"] == [seeds[1], seeds[2], seeds[3], SEED0 + 4]
    assert again["reused"] == [seeds[0]]
    assert _files(out)[seeds[0]] == files[seeds[0]]  # untouched
    # the same seed gives the same numbers, on any worker
    for s in seeds[1:]:
        assert comparable(json.loads(files[s])["row"]) == comparable(json.loads(_files(out)[s])["row"])
    assert again["metrics"]["heading_rmse_deg"]["n"] == 5

    nothing = run_campaign("ft1", 5, out, **kw)
    assert nothing["computed"] == [] and nothing["reused"] == [SEED0 + i for i in range(5)]
    assert nothing["metrics"] == again["metrics"]


def test_existing_scheduler_and_failed_runs(tmp_path, monkeypatch):
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        res = run_campaign("ft1", 2, tmp_path / "s", duration_s=DURATION, seed0=SEED0,
                           scheduler=cluster.scheduler_address, progress=False)
        assert res["computed"] == [SEED0, SEED0 + 1] and res["scheduler"] == cluster.scheduler_address
        assert res["workers"] is None
    # a run that fails is reported (and retried next time), the others are kept
    real = mc.run_one

    def flaky(spec, seed, key):
        if seed == SEED0 + 1:
            raise RuntimeError("worker lost its disk")
        return real(spec, seed, key)

    monkeypatch.setattr(mc, "run_one", flaky)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        res = run_campaign("ft1", 2, tmp_path / "f", duration_s=DURATION, seed0=SEED0,
                           scheduler=cluster.scheduler_address, progress=False)
    assert res["computed"] == [SEED0]
    assert res["failed"] == [{"seed": SEED0 + 1, "error": "RuntimeError: worker lost its disk"}]
    assert sorted(_files(tmp_path / "f")) == [SEED0]


def test_ctrl_c_swallowed_inside_distributed_still_interrupts(tmp_path, monkeypatch):
    """A KeyboardInterrupt that a library call eats (distributed's waits may) must not turn
    the interrupted campaign into a complete one: it is re-raised once the cluster is closed,
    and every run that finished is on disk."""
    import distributed
    from distributed import LocalCluster

    real_as_completed = distributed.as_completed

    def swallowing(futures):
        it = real_as_completed(futures)
        while True:
            try:
                yield next(it)
            except StopIteration:
                return
            except KeyboardInterrupt:  # the library eats Ctrl-C and goes on
                continue

    monkeypatch.setattr(distributed, "as_completed", swallowing)
    real_run = mc.run_one

    def run(spec, seed, key):
        if seed == SEED0:
            os.kill(os.getpid(), signal.SIGINT)
        return real_run(spec, seed, key)

    monkeypatch.setattr(mc, "run_one", run)
    before = signal.getsignal(signal.SIGINT)
    with (LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster,
          pytest.raises(KeyboardInterrupt)):
        run_campaign("ft1", 2, tmp_path / "k", duration_s=DURATION, seed0=SEED0,
                     scheduler=cluster.scheduler_address, progress=False)
    assert sorted(_files(tmp_path / "k")) == [SEED0, SEED0 + 1]
    assert signal.getsignal(signal.SIGINT) is before  # the campaign's handler is gone


def test_interrupted_cli_campaign_computes_only_missing_runs(tmp_path):
    out = tmp_path / "int"
    n = 12
    cmd = [sys.executable, "-m", "coopnav.cli", "montecarlo", "--preset", "ft1", "--runs", str(n), "--duration",
           str(DURATION), "--seed0", str(SEED0), "--workers", "2", "--out", str(out), "--json"]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 180 and proc.poll() is None:
            if (out / "runs").is_dir() and _files(out):
                break
            time.sleep(0.02)
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C: the whole foreground process group
        _, err = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    assert proc.returncode == 130, err[-2000:]
    done = _files(out)
    assert 0 < len(done) < n, sorted(done)
    assert not list((out / "runs").glob(".*.tmp"))  # no half-written result
    res = run_campaign("ft1", n, out, duration_s=DURATION, seed0=SEED0, workers=2, progress=False)
    missing = sorted(set(range(SEED0, SEED0 + n)) - set(done))
    assert res["computed"] == missing
    assert res["reused"] == sorted(done)
    after = _files(out)
    assert all(after[s] == b for s, b in done.items())
    assert sorted(after) == list(range(SEED0, SEED0 + n))


def test_campaign_folder_of_other_parameters_is_refused(tmp_path):
    out = tmp_path / "c"
    run_campaign("ft1", 1, out, duration_s=DURATION, seed0=SEED0, workers=1, progress=False)
    with pytest.raises(ValueError, match="other parameters"):
        run_campaign("ft1", 1, out, duration_s=DURATION, seed0=SEED0, config="los-dgps", workers=1, progress=False)
    res = run_campaign("ft1", 1, out, duration_s=DURATION, seed0=SEED0, config="los-dgps", workers=1, force=True,
                       progress=False)
    assert res["computed"] == [SEED0] and res["spec"]["config"] == "los-dgps"


@pytest.mark.parametrize("kw, match", [
    ({"runs": 0}, "--runs"), ({"method": "ukf"}, "--method"), ({"config": "ins+pr2"}, "--config"),
    ({"duration_s": -1.0}, "--duration"), ({"workers": 0}, "--workers"),
    ({"overrides": ["chief.gnss"]}, "--set 'chief.gnss'"),
    ({"overrides": ["nobody.gnss.nlos_prob=0.1"]}, "vehicles.nobody: no such vehicle"),
    ({"overrides": ["chief.gnss.nlos_prob=2"]}, r"nlos_prob.*with the overrides chief.gnss.nlos_prob=2"),
])
def test_bad_parameters(tmp_path, kw, match):
    args = {"runs": 1, **kw}
    runs = args.pop("runs")
    with pytest.raises(ValueError, match=match):
        run_campaign("ft1", runs, tmp_path / "x", progress=False, **args)


def test_a_manifest_from_before_set_options_is_the_same_campaign(tmp_path):
    out = tmp_path / "c"
    kw = dict(duration_s=DURATION, seed0=SEED0, workers=1, progress=False)
    run_campaign("ft1", 1, out, **kw)
    man = json.loads((out / "campaign.json").read_text())
    del man["spec"]["overrides"]
    (out / "campaign.json").write_text(json.dumps(man))
    again = run_campaign("ft1", 1, out, **kw)
    assert again["reused"] == [SEED0] and again["computed"] == []


def test_campaign_with_scenario_overrides_has_its_own_folder_and_applies_them(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the default folders are under results/
    kw = dict(duration_s=DURATION, seed0=SEED0, workers=1, progress=False)
    plain = run_campaign("canyon", 1, **kw)
    nlos = run_campaign("canyon", 1, overrides=["son.gnss.nlos_prob=0.3"], **kw)
    assert plain["campaign"] != nlos["campaign"] and not nlos["failed"]
    assert nlos["spec"]["overrides"] == ["son.gnss.nlos_prob=0.3"] and plain["spec"]["overrides"] == []
    rows = [json.loads(next((Path(r["campaign"]) / "runs").glob("seed_*.json")).read_text())["row"]
            for r in (plain, nlos)]
    # the same flight, but with reflections, which the son's C/N0 test finds
    assert rows[0]["pr_nlos_excluded"] == 0 and rows[1]["pr_nlos_excluded"] > 0


def test_aggregate_confidence_intervals_and_nees_band():
    from scipy.stats import chi2

    vals = [1.0, 2.0, 3.0, 4.0]
    rng = np.random.default_rng(1)
    results = []
    for v in vals:
        nees = rng.chisquare(3, size=50)
        results.append({"row": {"heading_rmse_deg": v, "nees_mean": float(nees.mean()), "converge_s": 10.0},
                        "series": {"t": list(np.arange(50.0)), "nees": list(nees), "err": []}})
    agg = aggregate("chief", results)
    m = agg["metrics"]["heading_rmse_deg"]
    half = 3.182446305284263 * np.std(vals, ddof=1) / 2.0  # t(0.975, 3) s / sqrt(4)
    assert m["mean"] == pytest.approx(2.5) and m["std"] == pytest.approx(np.std(vals, ddof=1))
    assert (m["ci95_lo"], m["ci95_hi"]) == pytest.approx((2.5 - half, 2.5 + half))
    assert agg["rmse"]["heading_rmse_deg"]["value"] == pytest.approx(math.sqrt(np.mean(np.square(vals))))
    a = agg["anees"]
    assert (a["lo"], a["hi"]) == pytest.approx((chi2.ppf(0.025, 12) / 4, chi2.ppf(0.975, 12) / 4))
    assert a["n_runs"] == 4 and a["epochs"] == 40  # t >= converge_s
    avg = np.mean([r["series"]["nees"] for r in results], axis=0)[10:]
    assert a["mean"] == pytest.approx(avg.mean())
    assert a["in_band_pct"] == pytest.approx(100 * np.mean((avg >= a["lo"]) & (avg <= a["hi"])))
