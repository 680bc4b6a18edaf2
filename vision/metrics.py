"""Vision metrics exactly as the paper defines them (its Section 5.3, Tables 3–5, 7 and 8).

Every frame falls in exactly one of four classes, in percent of *all* analysed frames:

======  ==========================================================================
CD      correct decision: the target is present and declared inside with an error below
        τ_pix in u **and** in v, *or* the target is absent and declared outside
MD      the target is present but declared outside (missed detection)
FA      the target is absent but declared inside (false alarm)
WD      the target is present and declared inside, but the error is τ_pix or more in u **or**
        in v (wrong detection)
======  ==========================================================================

Two readings the paper leaves implicit, settled here:

* CD includes the frames where an absent target is correctly declared absent. The paper's
  Table 5 rows add up to 100 % (FT 1: 4.27 + 0 + 95.73 + 0) and its Table 8 lists
  "CD 100 %" for the 22 frames with the target outside the FOV, and "MD 43.6 %, CD 56.4 %"
  for the 39 frames declared out (17 misses + the 22 absent frames): only this reading gives
  those numbers.
* The WD text says "larger than τ_pix both horizontally and vertically" while CD requires
  the error to be "lower than τ_pix both horizontally and vertically". Read literally, a
  frame with a 30 px error in u and 2 px in v would be neither CD nor WD and the four classes
  would not add up to 100 %. WD is therefore the complement of CD among the present-and-
  declared frames: an error of at least τ_pix on *either* axis.

Errors follow the paper's tables' headers ``u_tr − u_pr``: **truth minus estimate** (or
minus prediction), px. Standard deviations are sample standard deviations (ddof = 1).

"Declared inside" means a measurement was output (status ``detected`` or ``tracked``).
The distribution of action (Table 8) splits the declared frames by the method that produced
them; the paper's table has no detection column (its detections are template matching
outside any tracking window), so ``DET`` is reported separately here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

__all__ = [
    "CLASSES",
    "DECLARING_METHODS",
    "PredictionErrorStats",
    "VisionMetrics",
    "class_breakdown",
    "classify",
    "error_stats",
    "evaluate",
    "evaluate_arrays",
    "prediction_error_stats",
]

CLASSES = ("CD", "MD", "FA", "WD")
DECLARING_METHODS = ("DET", "TM_IN", "TM_OUT", "MF")


def _as_bool(name: str, x, n: int | None = None) -> np.ndarray:
    a = np.asarray(x)
    if a.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D array, got shape {a.shape}")
    if n is not None and a.shape[0] != n:
        raise ValueError(f"{name}: {a.shape[0]} frames, expected {n}")
    if a.dtype != bool:
        if not np.issubdtype(a.dtype, np.number) or not np.all(np.isin(a, (0, 1))):
            raise ValueError(f"{name}: expected booleans (or 0/1)")
        a = a.astype(bool)
    return a


def _as_float(name: str, x, n: int) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), got {a.shape}")
    return a


def _pct(k: int | float, n: int) -> float:
    return 100.0 * float(k) / n if n > 0 else float("nan")


def _mean_std(x: np.ndarray) -> tuple[float, float]:
    if x.size == 0:
        return float("nan"), float("nan")
    return float(x.mean()), (float(x.std(ddof=1)) if x.size > 1 else float("nan"))


def classify(
    declared, u, v, in_fov, u_true, v_true, tau_pix: float = 10.0
) -> np.ndarray:
    """Class of every frame: ``'CD'``, ``'MD'``, ``'FA'`` or ``'WD'`` (module docstring).

    Parameters
    ----------
    declared : array_like of bool, shape (N,)
        A measurement was output.
    u, v : array_like, shape (N,)
        Measured pixel, px (ignored where not declared).
    in_fov : array_like of bool, shape (N,)
        Truth: the target is in the image.
    u_true, v_true : array_like, shape (N,)
        Truth pixel, px (ignored where not in the FOV, must be finite where it is).
    tau_pix : float
        Error threshold, px.

    Returns
    -------
    ndarray of str, shape (N,)
    """
    if not np.isfinite(tau_pix) or tau_pix <= 0:
        raise ValueError(f"tau_pix: {tau_pix} must be > 0")
    declared = _as_bool("declared", declared)
    n = declared.shape[0]
    in_fov = _as_bool("in_fov", in_fov, n)
    u, v = _as_float("u", u, n), _as_float("v", v, n)
    ut, vt = _as_float("u_true", u_true, n), _as_float("v_true", v_true, n)
    bad = in_fov & ~(np.isfinite(ut) & np.isfinite(vt))
    if bad.any():
        raise ValueError(f"u_true/v_true: not finite at frame {int(np.flatnonzero(bad)[0])} "
                         "where in_fov is true")
    badm = declared & ~(np.isfinite(u) & np.isfinite(v))
    if badm.any():
        raise ValueError(f"u/v: not finite at frame {int(np.flatnonzero(badm)[0])} where a "
                         "measurement is declared")
    with np.errstate(invalid="ignore"):
        close = (np.abs(ut - u) < tau_pix) & (np.abs(vt - v) < tau_pix)
    out = np.empty(n, dtype="<U2")
    out[in_fov & declared & close] = "CD"
    out[in_fov & declared & ~close] = "WD"
    out[in_fov & ~declared] = "MD"
    out[~in_fov & declared] = "FA"
    out[~in_fov & ~declared] = "CD"
    return out


def error_stats(u, v, u_ref, v_ref, mask=None) -> dict[str, float]:
    """Mean and sample std of ``u_ref − u`` and ``v_ref − v`` over ``mask`` (truth − estimate).

    Returns
    -------
    dict with ``n, err_u_mean_px, err_u_std_px, err_v_mean_px, err_v_std_px``
    """
    u = np.asarray(u, dtype=float)
    n = u.shape[0]
    v, ur, vr = _as_float("v", v, n), _as_float("u_ref", u_ref, n), _as_float("v_ref", v_ref, n)
    m = np.ones(n, bool) if mask is None else _as_bool("mask", mask, n)
    du, dv = (ur - u)[m], (vr - v)[m]
    ok = np.isfinite(du) & np.isfinite(dv)
    du, dv = du[ok], dv[ok]
    mu_u, sd_u = _mean_std(du)
    mu_v, sd_v = _mean_std(dv)
    return {"n": int(du.size), "err_u_mean_px": mu_u, "err_u_std_px": sd_u,
            "err_v_mean_px": mu_v, "err_v_std_px": sd_v}


def class_breakdown(classes, groups, order: Sequence[str] = ()) -> dict[str, dict]:
    """The four classes within each group of frames (e.g. by what lies behind the target).

    The paper reports CD, MD, FA and WD over a whole sequence; where the frames fall apart by
    some property — the background behind the target in ``labels/`` (sky, cloud, terrain,
    saturated; ``none`` when it is not visible) — the same classes *within each group* show
    where a tracker's failures come from.

    Parameters
    ----------
    classes : array_like of str, shape (N,)
        Class of every frame (:func:`classify`, :attr:`VisionMetrics.classes`).
    groups : array_like, shape (N,)
        Group of every frame (converted to str).
    order : sequence of str
        Groups to list first, in this order (those that occur); the others follow in order of
        first appearance.

    Returns
    -------
    dict
        ``{group: {"frames": n, "CD": %, "MD": %, "FA": %, "WD": %}}``, percentages of that
        group's ``n`` frames; only groups that occur.
    """
    cls = np.asarray(classes).astype(str)
    grp = np.asarray(groups).astype(str)
    if cls.ndim != 1:
        raise ValueError(f"classes: expected a 1-D array, got shape {cls.shape}")
    if grp.shape != cls.shape:
        raise ValueError(f"groups: expected shape {cls.shape}, got {grp.shape}")
    unknown = set(cls.tolist()) - set(CLASSES)
    if unknown:
        raise ValueError(f"classes: {sorted(unknown)} not in {CLASSES}")
    out: dict[str, dict] = {}
    seen = dict.fromkeys(grp.tolist())  # first-appearance order
    for g in [o for o in order if o in seen] + [g for g in seen if g not in order]:
        sel = cls[grp == g]
        n = int(sel.size)
        out[g] = {"frames": n, **{c: _pct(int((sel == c).sum()), n) for c in CLASSES}}
    return out


@dataclass(frozen=True)
class VisionMetrics:
    """The paper's figures of merit for one target over one sequence.

    Attributes
    ----------
    frames, n_in, n_out : int
        Frames analysed, with the target inside / outside the FOV (Table 2's N, N_IN, N_OUT).
    CD, MD, FA, WD, FA_WD : float
        Percent of all frames (Table 5).
    N_upd : int
        Template updates (Table 5).
    err_u_mean_px, err_u_std_px, err_v_mean_px, err_v_std_px : float
        Truth minus estimate over the correct detections of a present target (Table 7), px.
    n_err : int
        Frames in those statistics.
    action : dict
        Share of each method among the frames declared inside, % (Table 8, third row).
    table8 : dict
        All four rows of Table 8 (module docstring), each with its frame count ``n``.
    classes : tuple of str
        The class of every frame (for plots such as the paper's Figure 16).
    """

    frames: int
    n_in: int
    n_out: int
    CD: float
    MD: float
    FA: float
    WD: float
    FA_WD: float
    N_upd: int
    err_u_mean_px: float
    err_u_std_px: float
    err_v_mean_px: float
    err_v_std_px: float
    n_err: int
    action: dict = field(default_factory=dict)
    table8: dict = field(default_factory=dict)
    classes: tuple = ()

    def to_dict(self, with_classes: bool = False) -> dict:
        """JSON-ready dict (NaN stays NaN; the CLI decides how to print it)."""
        d = asdict(self)
        if not with_classes:
            d.pop("classes")
        else:
            d["classes"] = list(self.classes)
        return d


def evaluate_arrays(
    declared, method, u, v, in_fov, u_true, v_true, n_upd: int = 0, tau_pix: float = 10.0
) -> VisionMetrics:
    """:class:`VisionMetrics` from per-frame arrays.

    Parameters
    ----------
    declared : array_like of bool, shape (N,)
    method : array_like of str, shape (N,)
        ``DET``, ``TM_IN``, ``TM_OUT``, ``MF`` where declared (anything where not).
    u, v : array_like, shape (N,)
        Measurement, px.
    in_fov, u_true, v_true : array_like, shape (N,)
        Truth labels.
    n_upd : int
        Template updates (N_upd).
    tau_pix : float
    """
    cls = classify(declared, u, v, in_fov, u_true, v_true, tau_pix)
    declared = _as_bool("declared", declared)
    n = cls.shape[0]
    if n == 0:
        raise ValueError("declared: no frames to evaluate")
    in_fov = _as_bool("in_fov", in_fov, n)
    meth = np.asarray(method).astype(str)
    if meth.shape != (n,):
        raise ValueError(f"method: expected shape ({n},), got {meth.shape}")
    unknown = set(meth[declared]) - set(DECLARING_METHODS)
    if unknown:
        raise ValueError(f"method: {sorted(unknown)} not in {DECLARING_METHODS} for a declared "
                         "frame")
    n_in, n_out = int(in_fov.sum()), int((~in_fov).sum())
    counts = {c: int((cls == c).sum()) for c in CLASSES}
    pct = {c: _pct(counts[c], n) for c in CLASSES}
    acc = error_stats(u, v, u_true, v_true, in_fov & declared & (cls == "CD"))

    inside = {"n": n_in, "MD": _pct(int((in_fov & ~declared).sum()), n_in)}
    for kind in ("CD", "WD"):
        for mth in DECLARING_METHODS:
            k = int((in_fov & declared & (cls == kind) & (meth == mth)).sum())
            inside[f"{kind}_{mth}"] = _pct(k, n_in)
    outside = {"n": n_out, "CD": _pct(int((~in_fov & ~declared).sum()), n_out)}
    for mth in DECLARING_METHODS:
        outside[f"FA_{mth}"] = _pct(int((~in_fov & declared & (meth == mth)).sum()), n_out)
    n_decl = int(declared.sum())
    action = {mth: _pct(int((declared & (meth == mth)).sum()), n_decl)
              for mth in DECLARING_METHODS}
    n_dout = n - n_decl
    declared_out = {"n": n_dout, "MD": _pct(int((in_fov & ~declared).sum()), n_dout),
                    "CD": _pct(int((~in_fov & ~declared).sum()), n_dout)}
    table8 = {"inside_fov": inside, "outside_fov": outside,
              "all_frames": {"n": n_decl, **action}, "declared_out": declared_out}
    if not (isinstance(n_upd, (int, np.integer)) and n_upd >= 0):
        raise ValueError(f"n_upd: {n_upd!r} must be a non-negative integer")
    return VisionMetrics(
        frames=n, n_in=n_in, n_out=n_out, CD=pct["CD"], MD=pct["MD"], FA=pct["FA"],
        WD=pct["WD"], FA_WD=_pct(counts["FA"] + counts["WD"], n), N_upd=int(n_upd),
        err_u_mean_px=acc["err_u_mean_px"], err_u_std_px=acc["err_u_std_px"],
        err_v_mean_px=acc["err_v_mean_px"], err_v_std_px=acc["err_v_std_px"], n_err=acc["n"],
        action=action, table8=table8, classes=tuple(cls.tolist()),
    )


def evaluate(results: Sequence, in_fov, u_true, v_true, tau_pix: float = 10.0) -> VisionMetrics:
    """:class:`VisionMetrics` from one target's track results, in frame order.

    Parameters
    ----------
    results : sequence of TrackResult
        Anything with ``status``, ``method``, ``u``, ``v`` and ``template_updated``.
    in_fov, u_true, v_true : array_like, shape (N,)
        Truth per frame (from ``labels/``).
    tau_pix : float
    """
    n = len(results)
    if n == 0:
        raise ValueError("results: no frames to evaluate")
    declared = np.array([r.status in ("detected", "tracked") for r in results])
    method = np.array([r.method for r in results])
    u = np.array([r.u for r in results], dtype=float)
    v = np.array([r.v for r in results], dtype=float)
    n_upd = int(sum(bool(r.template_updated) for r in results))
    return evaluate_arrays(declared, method, u, v, in_fov, u_true, v_true, n_upd, tau_pix)


@dataclass(frozen=True)
class PredictionErrorStats:
    """Error of a predicted target position (the paper's Tables 3 and 4), truth − prediction.

    Attributes
    ----------
    n : int
        Frames with the target in the FOV and a finite prediction.
    err_u_mean_px, err_u_std_px, err_v_mean_px, err_v_std_px : float
    frac_outside_stripe : float
        Share of those frames with ``|v_err| > W_v_det/2``, % (Section 5.3: 9/23/3 % at
        100 px); NaN if ``W_v_det`` was not given.
    frac_inside_window : float
        Share with ``|u_err| <= W_u_tr/2`` and ``|v_err| <= W_v_tr/2``, % (Section 5.4: 90 %
        at 50×50 px); NaN if the window was not given.
    """

    n: int
    err_u_mean_px: float
    err_u_std_px: float
    err_v_mean_px: float
    err_v_std_px: float
    frac_outside_stripe: float = float("nan")
    frac_inside_window: float = float("nan")

    def to_dict(self) -> dict:
        """Plain dict."""
        return asdict(self)


def prediction_error_stats(
    u_pr, v_pr, u_true, v_true, in_fov, W_v_det: float | None = None,
    W_u_tr: float | None = None, W_v_tr: float | None = None,
) -> PredictionErrorStats:
    """Statistics of ``truth − prediction`` over the frames with the target in the FOV.

    Parameters
    ----------
    u_pr, v_pr : array_like, shape (N,)
        Predictions (eqs. 1–2 for Table 3, eqs. 2 and 4 from the previous *true* position for
        Table 4), px; NaN where none.
    u_true, v_true : array_like, shape (N,)
    in_fov : array_like of bool, shape (N,)
    W_v_det, W_u_tr, W_v_tr : float, optional
        Stripe height and window size, px, for the coverage percentages.
    """
    u_pr = np.asarray(u_pr, dtype=float)
    n = u_pr.shape[0]
    v_pr = _as_float("v_pr", v_pr, n)
    ut, vt = _as_float("u_true", u_true, n), _as_float("v_true", v_true, n)
    m = _as_bool("in_fov", in_fov, n) & np.isfinite(u_pr) & np.isfinite(v_pr)
    m &= np.isfinite(ut) & np.isfinite(vt)
    du, dv = (ut - u_pr)[m], (vt - v_pr)[m]
    mu_u, sd_u = _mean_std(du)
    mu_v, sd_v = _mean_std(dv)
    k = int(m.sum())
    out_stripe = float("nan")
    if W_v_det is not None:
        out_stripe = _pct(int((np.abs(dv) > 0.5 * W_v_det).sum()), k)
    in_win = float("nan")
    if W_u_tr is not None and W_v_tr is not None:
        in_win = _pct(int(((np.abs(du) <= 0.5 * W_u_tr) & (np.abs(dv) <= 0.5 * W_v_tr)).sum()), k)
    return PredictionErrorStats(k, mu_u, sd_u, mu_v, sd_v, out_stripe, in_win)
