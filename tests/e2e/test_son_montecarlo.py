"""Monte Carlo consistency of the father/son EKF (slow: twice 20 five-minute canyon flights, ~2 min each).

``ins+los+pr2`` with the default start (father + LOS + baro, the canyon's usual case) over 20
seeded flights, position NEES (3 dof) at 1-s epochs after the 60-s convergence time.

Asserted: the chief's criterion — the 20-run average NEES inside the 95 % χ² band for at least
90 % of the epochs —, the grand average NEES within the band's range (neither over- nor
under-confident on average), no epoch whose average exceeds 1.5 × the band's upper bound, and
every run bounded and using its LOS. On these seeds the filter reaches 100 % of the epochs
inside [2.02, 4.16] (grand average 2.7, max 3.2; 2.5 and 3.0 without shadow matching) and
98.8 % on the tuning set 7001–7020 (docs/son.md). The near-constant errors are states of the
filter (father broadcast bias, baro, magnetometer, satellite biases, common iono/tropo):
before, with them as memory-inflated noise, 59–88 % of the epochs were inside. The seeds are
none of those the filter was tuned on (4004, 11–13, 201–208, 6101–6120, 6201–6220, 7001–7020,
9501–9509) nor the acceptance seeds of benchmarks/bench_son.py.

The same seeds with reflections (``nlos_prob`` 0.3 on the son's receiver: a hidden satellite
tracked through a reflection 30 % of the time) must pass the same criteria: the C/N0 test
keeps the reflected signals and the fixes made of them out (grand average 2.7, 100 % inside,
max 3.3; 4.44 and 41 % when the start could still take a reflected fix, 28.0 and 0 % without
the test).
"""

from __future__ import annotations

import pytest

from coopnav.estimation.son import SonConfig, monte_carlo

SEEDS = list(range(6301, 6321))


@pytest.mark.slow
@pytest.mark.parametrize("nlos_prob", [0.0, 0.3], ids=["preset", "reflections"])
def test_son_position_nees_is_consistent(tmp_path, nlos_prob):
    over = {"vehicles": {"son": {"gnss": {"nlos_prob": nlos_prob}}}} if nlos_prob else None
    mc = monte_carlo("canyon", SEEDS, tmp_path, SonConfig.from_name("ins+los+pr2"), t_min=60.0, overrides=over)
    rep = mc.report
    assert rep.n_runs == 20 and rep.dof == 3
    assert mc.t[0] >= 60.0 - 1e-6 and mc.t[-1] > 290.0
    print(f"son ANEES mean {rep.mean:.2f}, {100 * rep.fraction_inside:.1f} % of the epochs inside "
          f"[{rep.lo:.2f}, {rep.hi:.2f}] (chief criterion: >= 90 %), max {rep.values.max():.2f}")
    assert rep.fraction_inside >= 0.90
    assert rep.lo <= rep.mean <= rep.hi
    assert rep.values.max() < 1.5 * rep.hi
    for s in mc.summaries:
        assert s["los_used"] > 200 and s["pos_max_m"] < 60.0
    if nlos_prob:  # the reflections were there and were found
        assert all(s["pr_nlos_excluded"] > 0 for s in mc.summaries)
        assert sum(s["fix_reflected"] for s in mc.summaries) > 0
