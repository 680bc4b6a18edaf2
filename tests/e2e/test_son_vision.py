"""The son's vision LOS end to end on an imaged canyon flight (slow: rendering, ~10 s).

The son never has a GNSS fix in the canyon, so the front-end's navigation hints take the son's
own position from its filter without the camera (``coopnav.pipeline.track.own_navigation``);
the tracker must then find the father against the sky, and the son filter with that LOS must
do as well as with the truth labels (docs/son.md, docs/vision.md)."""

from __future__ import annotations

import pytest

from coopnav.estimation.son import SonConfig, run_son
from coopnav.pipeline.track import run_tracker
from coopnav.sim.simulate import simulate_flight

SEED = 8677  # none of the tuning or acceptance seeds


@pytest.mark.slow
def test_son_tracks_the_father_without_a_fix_and_uses_the_los(tmp_path):
    flight = tmp_path / "canyon"
    simulate_flight("canyon", flight, seed=SEED, duration_s=90.0, images=True, progress=False)
    _, metrics = run_tracker(flight)
    assert metrics["CD"] >= 90.0 and metrics["FA_WD"] <= 1.0
    vision = run_son(flight, SonConfig.from_name("ins+los+pr2", los_source="vision", los_seed=SEED,
                                                 init_seed=SEED)).summary
    truth = run_son(flight, SonConfig.from_name("ins+los+pr2", los_source="truth", los_seed=SEED,
                                                init_seed=SEED)).summary
    assert vision["los_used"] >= 0.85 * truth["los_used"]
    assert vision["pos_rmse_m"] <= 1.3 * truth["pos_rmse_m"] + 0.5
