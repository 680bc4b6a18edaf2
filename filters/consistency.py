"""Filter consistency: NEES and NIS with their χ² acceptance bands.

For a consistent filter the NEES ``εᵀ P⁻¹ ε`` of an ``n``-dimensional error is χ²(n); averaged
over ``N`` independent Monte Carlo runs at one epoch, ``N·ANEES`` is χ²(N·n), so the two-sided
95 % band of the average is ``chi2.ppf([0.025, 0.975], N·n) / N`` (Bar-Shalom, Li & Kirubarajan,
*Estimation with Applications to Tracking and Navigation*, §5.4). The same holds for the NIS
of the innovations with ``n`` = the measurement dimension.

The quadratic forms are computed here vectorised (``numpy.linalg.solve`` over stacked
matrices); they equal ``filterpy.stats.NEES`` (tested), which loops in Python with explicit
inverses and is ~50× slower for the ~10⁵ epochs of a Monte Carlo campaign. The χ² quantiles
are scipy's. Errors must already be in the error-state coordinates
(:func:`filters.errorstate.error_state`), so attitude errors are rotation vectors, not
differences of Euler angles.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

__all__ = [
    "nees",
    "nis",
    "chi2_bounds",
    "ConsistencyReport",
    "nees_report",
    "nis_summary",
]


def nees(err: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Normalised estimation error squared ``εᵀ P⁻¹ ε``.

    Parameters
    ----------
    err : array_like, shape (..., n)
        Estimation errors (truth ⊖ estimate).
    P : array_like, shape (..., n, n)
        Covariances the filter reported for them.

    Returns
    -------
    ndarray, shape (...)
    """
    err = np.asarray(err, dtype=float)
    P = np.asarray(P, dtype=float)
    if P.shape != err.shape + err.shape[-1:]:
        raise ValueError(f"P: shape {P.shape} does not match err {err.shape}")
    x = np.linalg.solve(P, err[..., None])[..., 0]
    return np.einsum("...i,...i->...", err, x)


def nis(y: np.ndarray, S: np.ndarray) -> np.ndarray:
    """Normalised innovation squared ``yᵀ S⁻¹ y`` (same algebra as :func:`nees`).

    Parameters
    ----------
    y : array_like, shape (..., m)
        Innovations.
    S : array_like, shape (..., m, m)
        Innovation covariances.

    Returns
    -------
    ndarray, shape (...)
    """
    return nees(y, S)


def chi2_bounds(dof: int, n_runs: int = 1, prob: float = 0.95) -> tuple[float, float]:
    """Two-sided band of the average of ``n_runs`` independent χ²(dof) values.

    Parameters
    ----------
    dof : int
        Degrees of freedom of one value (state or measurement dimension).
    n_runs : int
        Number of runs averaged (1 for a single run).
    prob : float
        Probability inside the band (0.95 → quantiles 0.025 and 0.975).

    Returns
    -------
    (lo, hi) : tuple of float
        ``chi2.ppf([(1−prob)/2, (1+prob)/2], n_runs·dof) / n_runs``.
    """
    if int(dof) != dof or dof < 1:
        raise ValueError(f"dof: must be a positive integer, got {dof!r}")
    if int(n_runs) != n_runs or n_runs < 1:
        raise ValueError(f"n_runs: must be a positive integer, got {n_runs!r}")
    if not 0.0 < prob < 1.0:
        raise ValueError(f"prob: must be in (0, 1), got {prob!r}")
    k = int(dof) * int(n_runs)
    lo, hi = chi2.ppf([(1.0 - prob) / 2.0, (1.0 + prob) / 2.0], k) / int(n_runs)
    return float(lo), float(hi)


@dataclass(frozen=True, eq=False)
class ConsistencyReport:
    """NEES (or NIS) statistics of a run or a Monte Carlo campaign.

    Attributes
    ----------
    values : ndarray, shape (M,)
        Per-epoch NEES, averaged over the runs.
    lo, hi : float
        Band for those values.
    mean : float
        Time average of ``values`` (the dimension, for a consistent filter).
    fraction_inside : float
        Share of epochs with ``lo <= value <= hi``.
    dof, n_runs : int
    """

    values: np.ndarray
    lo: float
    hi: float
    mean: float
    fraction_inside: float
    dof: int
    n_runs: int


def nees_report(err: np.ndarray, P: np.ndarray, prob: float = 0.95) -> ConsistencyReport:
    """NEES of one run (``err`` (M, n)) or of a Monte Carlo campaign (``err`` (N, M, n)).

    Parameters
    ----------
    err : array_like, shape (M, n) or (N, M, n)
        Errors per epoch (and run).
    P : array_like, shape (M, n, n) or (N, M, n, n)
        Reported covariances.
    prob : float
        Band probability.

    Returns
    -------
    ConsistencyReport
    """
    err = np.asarray(err, dtype=float)
    if err.ndim == 2:
        err = err[None]
        P = np.asarray(P, dtype=float)[None]
    if err.ndim != 3:
        raise ValueError(f"err: expected shape (M, n) or (N, M, n), got {err.shape}")
    values = nees(err, P).mean(axis=0)
    n_runs, _, dof = err.shape
    lo, hi = chi2_bounds(dof, n_runs, prob)
    inside = float(np.mean((values >= lo) & (values <= hi)))
    return ConsistencyReport(values, lo, hi, float(values.mean()), inside, dof, n_runs)


def nis_summary(records: Iterable, prob: float = 0.95) -> dict[str, dict[str, float]]:
    """NIS statistics per measurement kind from a filter's NIS log.

    Parameters
    ----------
    records : iterable of filters.errorstate.NisRecord
    prob : float
        Band probability (single-measurement band of each record's dof).

    Returns
    -------
    dict
        ``kind -> {"n", "used", "rejected", "mean_nis_per_dof", "fraction_inside"}``;
        the band statistics use the accepted updates only (gating truncates the rest).
    """
    by_kind: dict[str, list] = {}
    for r in records:
        by_kind.setdefault(r.kind, []).append(r)
    out = {}
    for kind, rs in sorted(by_kind.items()):
        acc = [r for r in rs if r.accepted]
        if acc:
            vals = np.array([r.nis for r in acc])
            dofs = np.array([r.dof for r in acc])
            bounds = {d: chi2_bounds(int(d), 1, prob) for d in set(dofs.tolist())}
            lo = np.array([bounds[d][0] for d in dofs])
            hi = np.array([bounds[d][1] for d in dofs])
            mean_per_dof = float(np.mean(vals / dofs))
            inside = float(np.mean((vals >= lo) & (vals <= hi)))
        else:
            mean_per_dof, inside = float("nan"), float("nan")
        out[kind] = {"n": len(rs), "used": len(acc), "rejected": len(rs) - len(acc),
                     "mean_nis_per_dof": mean_per_dof, "fraction_inside": inside}
    return out
