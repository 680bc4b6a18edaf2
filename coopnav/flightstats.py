"""``coopnav stats``: a flight's statistics in the form of the paper's Tables 2–4.

Reads a flight folder and computes, as the paper did (see :mod:`coopnav.stats`): the labels'
centroids, the tracker's ``ahrs0`` attitude (slerp-interpolated to the frame timestamps), the
relative position from the difference of the two GNSS fixes (linearly interpolated to the
frame timestamps) and the calibrated camera model and mount of ``cam0/sensor.yaml``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from filters import so3

from .geodesy import geodetic_to_ned
from .io import Flight
from .stats import FrameGeometry, count_turns, table_statistics

__all__ = ["flight_statistics", "pick_pair", "fix_positions_n"]


def pick_pair(flight: Flight, tracker: str | None, target: str | None) -> tuple[str, str]:
    """The tracker (a vehicle with a camera and targets) and one of its targets."""
    meta = flight.meta
    if tracker is None:
        cands = [v.name for v in meta.vehicles if v.targets and "cam0" in v.sensors]
        if not cands:
            raise ValueError(f"{flight.root}/flight.yaml: no vehicle has a cam0 sensor and targets")
        tracker = cands[0]
    vm = meta.vehicle(tracker)
    if not vm.targets:
        raise ValueError(f"--tracker {tracker}: this vehicle has no targets in flight.yaml")
    if target is None:
        target = vm.targets[0]
    elif target not in vm.targets:
        raise ValueError(f"--target {target}: not a target of {tracker} (targets: {list(vm.targets)})")
    return tracker, target


def fix_positions_n(flight: Flight, vehicle: str) -> tuple[np.ndarray, np.ndarray]:
    """GNSS fix times (s) and NED positions (m) of a vehicle's antenna."""
    fix = flight.table(vehicle, "gnss0/fix")
    p_n = geodetic_to_ned(fix["lat_deg"], fix["lon_deg"], fix["h"], flight.meta.origin)
    return fix["t_ns"] * 1e-9, p_n


def _interp_rows(t_src: np.ndarray, x: np.ndarray, t: np.ndarray, max_gap_s: float = 2.5) -> np.ndarray:
    """Linear interpolation of (N, 3) rows; NaN where the bracketing samples are too far apart
    (everywhere when there are fewer than two samples, e.g. a son without any fix)."""
    if t_src.size < 2:
        return np.full((np.size(t), x.shape[1] if x.ndim == 2 else 3), np.nan)
    out = np.stack([np.interp(t, t_src, x[:, k]) for k in range(x.shape[1])], -1)
    i1 = np.clip(np.searchsorted(t_src, t), 1, t_src.size - 1)
    gap = t_src[i1] - t_src[i1 - 1]
    bad = (gap > max_gap_s) | (t < t_src[0] - 1.0) | (t > t_src[-1] + 1.0)
    out[bad] = np.nan
    return out


def flight_statistics(root: str | Path, tracker: str | None = None, target: str | None = None) -> dict:
    """Tables 2–4 statistics of a flight (see :func:`coopnav.stats.table_statistics`).

    Returns
    -------
    dict
        ``N, N_IN, N_OUT, range_mean_m, range_std_m, turns, du_mean_px, dv_mean_px,
        det_pred_u_mean_px, det_pred_u_std_px, det_pred_v_mean_px, det_pred_v_std_px,
        trk_pred_u_mean_px, trk_pred_u_std_px, trk_pred_v_mean_px, trk_pred_v_std_px,
        det_out_stripe100_frac``
    """
    flight = Flight.open(root)
    tracker, target = pick_pair(flight, tracker, target)
    lab = flight.labels(tracker)
    sel = np.asarray(lab["target"]) == target
    t_ns = np.asarray(lab["t_ns"])[sel]
    t = t_ns * 1e-9
    in_fov = np.asarray(lab["in_fov"])[sel].astype(bool)
    uv = np.stack([np.asarray(lab["u"], float)[sel], np.asarray(lab["v"], float)[sel]], -1)
    # A frame counts as "target inside" when the label has a visible centroid.
    in_fov &= np.all(np.isfinite(uv), axis=1)
    ahrs = flight.table(tracker, "ahrs0")
    q = np.stack([ahrs["q_w"], ahrs["q_x"], ahrs["q_y"], ahrs["q_z"]], -1)
    C_nb = so3.quat_to_dcm(so3.interpolate_quaternions(ahrs["t_ns"] * 1e-9, q, t))
    ta, pa = fix_positions_n(flight, tracker)
    tb, pb = fix_positions_n(flight, target)
    rho = _interp_rows(tb, pb, t) - _interp_rows(ta, pa, t)
    cam_yaml = flight.sensor_yaml(tracker, "cam0")
    C_bc = np.asarray(cam_yaml["T_BS"], float)[:3, :3]
    camera = flight.camera(tracker)
    geo = FrameGeometry(in_fov, np.where(in_fov[:, None], uv, np.nan), np.asarray(lab["range"], float)[sel], C_nb, rho)
    # Turns from the true attitude where the flight has it, else from the autopilot's.
    try:
        gt = flight.table(tracker, "groundtruth")
        tq, qq = gt["t_ns"] * 1e-9, np.stack([gt["q_w"], gt["q_x"], gt["q_y"], gt["q_z"]], -1)
    except (ValueError, OSError):
        tq, qq = ahrs["t_ns"] * 1e-9, q
    step = max(1, int(round(0.05 / max(np.median(np.diff(tq)), 1e-6))))
    yaw = so3.quat_to_euler(qq[::step])[:, 2]
    turns = count_turns(tq[::step], yaw)
    return table_statistics(geo, camera, C_bc, turns)
