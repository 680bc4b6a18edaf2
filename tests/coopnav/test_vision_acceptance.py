"""Issue 4's ft1 acceptance on one whole simulated flight, end to end (slow).

A full ft1 flight (398 s, 1 Hz, rendered frames) is simulated with a seed that is not the
preset's and was not used to develop the front-end, and is tracked with the paper's settings
and the shipped database. It is a regression guard of the figures docs/vision.md §8 reports
on 18 ft1 flights: CD ≥ 95.7 %, no FA or WD, and the pixel error of the correct detections
within 0.5 px (|mean| and std, u and v). The frame rate is not asserted here (a shared
machine's timing is not a test); benchmarks/bench_tracker.py measures it.
"""

from __future__ import annotations

import pytest

from coopnav.pipeline.track import run_tracker
from coopnav.sim.simulate import simulate_flight

#: Simulated after the front-end's last change (docs/vision.md §8: CD 98.0 %, FA+WD 0).
SEED = 7795


@pytest.mark.slow
def test_ft1_meets_the_papers_figures(tmp_path):
    out = tmp_path / "ft1"
    simulate_flight("ft1", out, seed=SEED, progress=False)
    _, m = run_tracker(out)
    assert m["CD"] >= 95.7, m
    assert m["FA"] == 0.0 and m["WD"] == 0.0, m
    for key in ("err_u_mean_px", "err_v_mean_px"):
        assert abs(m[key]) <= 0.5, (key, m[key])
    for key in ("err_u_std_px", "err_v_std_px"):
        assert m[key] <= 0.5, (key, m[key])
