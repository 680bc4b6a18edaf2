"""Monte Carlo consistency of the chief/deputy EKF (slow: 20 simulated full ft1 flights, ~2 min).

DESIGN §7 / issue 5: over ≥ 20 seeded runs the average attitude NEES must lie inside the two-
sided 95 % χ² band (3 dof, N runs) for ≥ 90 % of the epochs. The seeds are not those the
mount-bias memory was calibrated on (100–119).
"""

from __future__ import annotations

import numpy as np
import pytest

from coopnav.estimation.chief import ChiefConfig, monte_carlo

N_RUNS = 20
SEEDS = range(2000, 2000 + N_RUNS)


@pytest.mark.slow
def test_chief_attitude_nees_inside_95_band(tmp_path):
    mc = monte_carlo("ft1", SEEDS, tmp_path, ChiefConfig.from_name("los-cdgps"))
    rep = mc.report
    assert rep.n_runs == N_RUNS and rep.dof == 3
    assert mc.t.size > 390  # 1-s epochs from the start, initial convergence included
    assert rep.fraction_inside >= 0.90, (rep.fraction_inside, rep.mean)
    assert rep.lo < rep.mean < rep.hi
    # and the filter is accurate, not only honest
    after = mc.t >= 60.0
    heading_rmse = np.sqrt(np.mean(mc.err_deg[:, after, 2] ** 2, axis=1))
    assert np.all(heading_rmse < 0.10)
    assert all(s["recoveries"] == 0 for s in mc.summaries)
