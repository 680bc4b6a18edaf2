"""NEES/NIS helpers and χ² bands."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.stats import NEES as filterpy_nees
from scipy.stats import chi2

from filters.consistency import chi2_bounds, nees, nees_report, nis, nis_summary
from filters.errorstate import NisRecord


def _random_cov(rng, n, k):
    A = rng.normal(size=(k, n, n))
    return A @ np.swapaxes(A, -1, -2) + n * np.eye(n)


def test_nees_matches_filterpy():
    rng = np.random.default_rng(0)
    P = _random_cov(rng, 5, 40)
    err = rng.normal(size=(40, 5))
    np.testing.assert_allclose(nees(err, P), filterpy_nees(err, np.zeros_like(err), P),
                               rtol=1e-10)
    np.testing.assert_allclose(nis(err, P), nees(err, P))


def test_chi2_bounds():
    lo, hi = chi2_bounds(3)
    assert lo == pytest.approx(0.2158, abs=1e-4) and hi == pytest.approx(9.348, abs=1e-3)
    lo, hi = chi2_bounds(15, 10)
    assert (lo, hi) == pytest.approx(tuple(chi2.ppf([0.025, 0.975], 150) / 10))
    assert lo < 15 < hi
    for bad in [dict(dof=0), dict(dof=2.5), dict(dof=3, n_runs=0), dict(dof=3, prob=1.0)]:
        with pytest.raises(ValueError):
            chi2_bounds(**bad)


def test_report_separates_consistent_from_overconfident():
    rng = np.random.default_rng(1)
    N, M, n = 20, 200, 6
    P = np.broadcast_to(np.diag(np.arange(1.0, n + 1)), (N, M, n, n))
    L = np.sqrt(np.arange(1.0, n + 1))
    err = rng.normal(size=(N, M, n)) * L
    good = nees_report(err, P)
    assert good.n_runs == N and good.dof == n
    assert abs(good.mean - n) < 0.3
    assert good.fraction_inside > 0.9
    bad = nees_report(2.0 * err, P)  # errors twice what the filter claims
    assert bad.fraction_inside < 0.05
    single = nees_report(err[0], P[0])
    assert single.n_runs == 1 and single.lo == pytest.approx(chi2.ppf(0.025, n))
    with pytest.raises(ValueError, match="P"):
        nees(err[0], P[0, :, :3, :3])
    with pytest.raises(ValueError, match="err"):
        nees_report(err[0, 0], P[0, 0])


def test_nis_summary():
    rng = np.random.default_rng(2)
    recs = [NisRecord(float(i), "gnss_pos", "", float(v), 3, True)
            for i, v in enumerate(chi2.rvs(3, size=500, random_state=rng))]
    recs.append(NisRecord(501.0, "gnss_pos", "", 400.0, 3, False))
    recs.append(NisRecord(502.0, "los", "dep1", 50.0, 2, False))
    s = nis_summary(recs)
    assert s["gnss_pos"]["used"] == 500 and s["gnss_pos"]["rejected"] == 1
    assert abs(s["gnss_pos"]["mean_nis_per_dof"] - 1.0) < 0.1
    assert 0.9 < s["gnss_pos"]["fraction_inside"] < 0.99
    assert s["los"]["used"] == 0 and np.isnan(s["los"]["mean_nis_per_dof"])
