"""Flight statistics in the form of the seed paper's Tables 2–4.

From a flight's truth labels, the tracker's coarse attitude (``ahrs0``) and the GNSS fixes, as
the paper computed them:

- Table 2: frames N, N_IN, N_OUT, range mean/std, number of 360° turns, mean frame-to-frame
  target displacement Δu, Δv (over consecutive frames with the target in the FOV);
- Table 3: detection-prediction error ``label − eq.(1)–(2)`` with the AHRS attitude and the
  relative position from the difference of the two GNSS fixes;
- Table 4: tracking-prediction error ``label − eq.(4)`` with the AHRS attitudes at k−1 and k and
  the *true* LOS at k−1 (the paper's Section 5.4 does exactly this).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vision.camera import PinholeCamera

__all__ = ["count_turns", "FrameGeometry", "table_statistics"]


def count_turns(t: np.ndarray, yaw: np.ndarray, rate_threshold_deg_s: float = 10.0, merge_gap_s: float = 2.0) -> int:
    """Number of full 360° yaw turns in a yaw history.

    A turn is a stretch where the yaw rate exceeds ``rate_threshold_deg_s`` (stretches closer
    than ``merge_gap_s`` are merged); each stretch counts ``round(|net rotation| / 360°)``.

    Parameters
    ----------
    t : array (N,), s
    yaw : array (N,), rad (wrapped or not)
    """
    t = np.asarray(t, float)
    psi = np.unwrap(np.asarray(yaw, float))
    if t.size < 3:
        return 0
    rate = np.gradient(psi, t)
    fast = np.abs(rate) > np.radians(rate_threshold_deg_s)
    if not fast.any():
        return 0
    idx = np.flatnonzero(fast)
    # Split into stretches, merging short gaps.
    breaks = np.flatnonzero(np.diff(t[idx]) > merge_gap_s)
    starts = np.r_[idx[0], idx[breaks + 1]]
    ends = np.r_[idx[breaks], idx[-1]]
    turns = 0
    for a, b in zip(starts, ends):
        turns += int(np.round(abs(psi[b] - psi[a]) / (2 * np.pi)))
    return turns


@dataclass(frozen=True)
class FrameGeometry:
    """Per-frame inputs of :func:`table_statistics` (arrays of length K frames).

    Attributes
    ----------
    in_fov : bool (K,)
    uv : (K, 2) px — labelled centroid (NaN when not in the FOV)
    range_m : (K,) m
    C_nb_ahrs : (K, 3, 3) — the tracker's coarse attitude at the frame times
    rho_n_fix : (K, 3) m — target − tracker from the two GNSS fixes (NaN where unavailable)
    """

    in_fov: np.ndarray
    uv: np.ndarray
    range_m: np.ndarray
    C_nb_ahrs: np.ndarray
    rho_n_fix: np.ndarray


#: Half of the paper's W_v,det = 100 px detection stripe (Section 5.3's probabilities).
STRIPE_HALF_PX = 50.0


def _stats(x: np.ndarray) -> tuple[float, float]:
    x = x[np.isfinite(x)]
    if x.size == 0:
        return float("nan"), float("nan")
    return float(np.mean(x)), float(np.std(x))


def table_statistics(geo: FrameGeometry, camera: PinholeCamera, C_bc: np.ndarray, turns: int) -> dict:
    """The figures of the paper's Tables 2–4 for one tracker/target pair.

    Parameters
    ----------
    geo : FrameGeometry
    camera : PinholeCamera — the calibrated camera (as the paper used its calibration)
    C_bc : (3, 3) — calibrated camera mount
    turns : int — number of 360° turns of the tracker (see :func:`count_turns`)

    Returns
    -------
    dict with keys N, N_IN, N_OUT, range_mean_m, range_std_m, turns, du_mean_px, dv_mean_px,
    det_pred_{u,v}_{mean,std}_px, trk_pred_{u,v}_{mean,std}_px, det_out_stripe100_frac
        ``det_out_stripe100_frac``: share of the in-FOV frames whose detection-prediction v
        error exceeds 50 px, i.e. with the target outside a ``W_v,det`` = 100 px stripe (the
        paper's Section 5.3: 9 %, 23 % and 3 % for its three flights); frames without a
        prediction count as outside.
    """
    in_fov = np.asarray(geo.in_fov, bool)
    K = in_fov.size
    uv = np.asarray(geo.uv, float)
    C_cb = C_bc.T
    # Table 2: displacement between consecutive frames that both see the target.
    both = in_fov[1:] & in_fov[:-1]
    duv = np.abs(uv[1:] - uv[:-1])[both]
    # Table 3: eqs. (1)-(2) with the AHRS attitude and the fix-difference relative position.
    rho_c = np.einsum("ij,nkj,nk->ni", C_cb, geo.C_nb_ahrs, geo.rho_n_fix)
    with np.errstate(invalid="ignore"):
        uv_det = camera.project(np.where(rho_c[:, 2:3] > 0, rho_c, np.nan))
    e_det = (uv - uv_det)[in_fov]
    # Table 4: eq. (4) from the true LOS at k-1 and the AHRS attitude change.
    los_prev = camera.unproject(np.where(np.isfinite(uv[:-1]), uv[:-1], 0.0))
    C_rel = np.einsum("ij,nkj,nkl,lm->nim", C_cb, geo.C_nb_ahrs[1:], geo.C_nb_ahrs[:-1], C_bc)
    los_pred = np.einsum("nij,nj->ni", C_rel, los_prev)
    with np.errstate(invalid="ignore"):
        uv_trk = camera.project(np.where(los_pred[:, 2:3] > 0, los_pred, np.nan))
    e_trk = (uv[1:] - uv_trk)[both]
    # Range statistics over the whole flight (the paper's Figure 10 / Table 2), not only in FOV.
    r = np.asarray(geo.range_m, float)
    out = {
        "N": int(K),
        "N_IN": int(in_fov.sum()),
        "N_OUT": int(K - in_fov.sum()),
        "range_mean_m": float(np.mean(r)) if r.size else float("nan"),
        "range_std_m": float(np.std(r)) if r.size else float("nan"),
        "turns": int(turns),
        "du_mean_px": float(np.mean(duv[:, 0])) if duv.size else float("nan"),
        "dv_mean_px": float(np.mean(duv[:, 1])) if duv.size else float("nan"),
    }
    for name, e in (("det_pred", e_det), ("trk_pred", e_trk)):
        for i, ax in enumerate("uv"):
            m, s = _stats(e[:, i]) if e.size else (float("nan"), float("nan"))
            out[f"{name}_{ax}_mean_px"] = m
            out[f"{name}_{ax}_std_px"] = s
    ev = e_det[:, 1] if e_det.size else np.zeros(0)
    out["det_out_stripe100_frac"] = (float(np.mean(~(np.abs(ev) <= STRIPE_HALF_PX)))
                                     if ev.size else float("nan"))
    return out
