"""Contact sheets of a flight's camera frames, to judge the realism of the rendering at a glance.

:func:`make_contact_sheet` writes, for one camera vehicle of a flight:

- ``contact_sheet.png``: a grid of zoomed crops around the target (like the seed paper's
  Figure 11), chosen across the flight and across background classes (sky, cloud, terrain,
  saturated, and partly occluded targets), each with the red truth box and a caption
  (time, range, background, visible fraction);
- ``frame_<t_ns>.png``: a few full frames with the truth box drawn;
- ``inspect.json``: the camera statistics of :func:`camera_statistics`.

:func:`camera_statistics` gives the numbers behind the issue's acceptance checks: background
class fractions of in-FOV frames, the fraction over non-sky background or partly occluded,
truth-box sizes near 53 m and beyond 140 m, and how much the frame mean intensity varies.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

__all__ = ["make_contact_sheet", "camera_statistics"]

_CLASSES = ("sky", "cloud", "terrain", "saturated")
_RED = (0, 0, 255)
_INK = (0, 230, 255)


def _camera_vehicle(flight, vehicle: str | None) -> str:
    if vehicle is not None:
        if "cam0" not in flight.vehicle(vehicle).sensors:
            raise ValueError(f"vehicle {vehicle!r}: has no cam0")
        return vehicle
    for v in flight.vehicles:
        if "cam0" in flight.vehicle(v).sensors and (
            flight.root / "labels" / v / "cam0.csv"
        ).is_file():
            return v
    raise ValueError(f"{flight.root}: no vehicle with cam0 frames and labels")


def camera_statistics(flight_dir: str | os.PathLike, vehicle: str | None = None) -> dict:
    """Statistics of one camera's frames and labels.

    Parameters
    ----------
    flight_dir : path-like
    vehicle : str, optional
        Camera vehicle (default: the first with ``cam0`` and labels).

    Returns
    -------
    dict
        ``frames``, ``rows_in_fov``, ``background_fraction`` (per class, of in-FOV rows),
        ``occluded_fraction`` (visible fraction < 0.99), ``non_sky_or_occluded_fraction``,
        ``box_px_53m`` / ``box_px_beyond_140m`` (median width and height, px, or None),
        ``frame_mean_dn`` (min, median, max) and ``frame_mean_variation``
        ((max − min) / median).
    """
    from coopnav.io import Flight

    flight = Flight.open(flight_dir)
    veh = _camera_vehicle(flight, vehicle)
    lab = flight.labels(veh)
    t_frames = flight.frame_times(veh)
    means = np.array([flight.read_frame(veh, int(t)).mean() for t in t_frames])
    inf = lab["in_fov"] == 1
    n_in = int(inf.sum())
    bg = lab["background"][inf]
    occl = lab["visible_fraction"][inf] < 0.99
    w = (lab["box_u1"] - lab["box_u0"])[inf]
    h = (lab["box_v1"] - lab["box_v0"])[inf]
    r = lab["range"][inf]

    def box_stat(sel):
        if not np.any(sel):
            return None
        return [float(np.median(w[sel])), float(np.median(h[sel]))]

    med = float(np.median(means)) if means.size else float("nan")
    return {
        "flight": flight.meta.scenario,
        "vehicle": veh,
        "frames": int(t_frames.size),
        "rows_in_fov": n_in,
        "background_fraction": {c: float(np.mean(bg == c)) if n_in else 0.0 for c in _CLASSES},
        "occluded_fraction": float(np.mean(occl)) if n_in else 0.0,
        "non_sky_or_occluded_fraction": float(np.mean((bg != "sky") | occl)) if n_in else 0.0,
        "box_px_53m": box_stat((r >= 50.0) & (r <= 56.0)),
        "box_px_beyond_140m": box_stat(r > 140.0),
        "max_box_width_beyond_140m": float(w[r > 140.0].max()) if np.any(r > 140.0) else None,
        "frame_mean_dn": [float(means.min()), med, float(means.max())] if means.size else [],
        "frame_mean_variation": float((means.max() - means.min()) / med) if means.size else 0.0,
    }


def _spread(idx: np.ndarray, k: int) -> list[int]:
    """``k`` entries of ``idx`` evenly spread over it (all when there are fewer)."""
    if idx.size <= k:
        return [int(i) for i in idx]
    pos = np.round(np.linspace(0, idx.size - 1, k)).astype(int)
    return [int(idx[p]) for p in pos]


def _select_rows(lab: dict, n: int) -> list[int]:
    inf = np.flatnonzero(lab["in_fov"] == 1)
    if inf.size == 0:
        return []
    groups = [inf[lab["visible_fraction"][inf] < 0.9]]
    groups += [inf[lab["background"][inf] == c] for c in ("saturated", "terrain", "cloud", "sky")]
    groups = [g for g in groups if g.size]
    quota = max(n // len(groups), 1)
    chosen: list[int] = []
    for g in groups:
        for i in _spread(g, quota):
            if i not in chosen:
                chosen.append(i)
    rest = np.setdiff1d(inf, chosen)
    chosen += _spread(rest, max(n - len(chosen), 0))
    return sorted(chosen[:n], key=lambda i: (int(lab["t_ns"][i]), str(lab["target"][i])))


def _caption(img: np.ndarray, text: str) -> np.ndarray:
    import cv2

    bar = np.zeros((14, img.shape[1], 3), np.uint8)
    cv2.putText(bar, text, (3, 10), cv2.FONT_HERSHEY_SIMPLEX, 0.32, _INK, 1, cv2.LINE_AA)
    return np.vstack([bar, img])


def _crop_tile(frame: np.ndarray, lab: dict, i: int, crop_px, zoom: int) -> np.ndarray:
    import cv2

    H, W = frame.shape
    cw, ch = crop_px
    u, v = float(lab["u"][i]), float(lab["v"][i])
    c0 = int(np.clip(round(u) - cw // 2, 0, max(W - cw, 0)))
    r0 = int(np.clip(round(v) - ch // 2, 0, max(H - ch, 0)))
    crop = frame[r0 : r0 + ch, c0 : c0 + cw]
    z = cv2.resize(crop, None, fx=zoom, fy=zoom, interpolation=cv2.INTER_NEAREST)
    z = cv2.cvtColor(z, cv2.COLOR_GRAY2BGR)
    # Box edges are pixel edges; pixel c0's left edge is c0 - 0.5 → zoomed x = 0.
    x0 = int(round((lab["box_u0"][i] - (c0 - 0.5)) * zoom)) - 1
    y0 = int(round((lab["box_v0"][i] - (r0 - 0.5)) * zoom)) - 1
    x1 = int(round((lab["box_u1"][i] - (c0 - 0.5)) * zoom))
    y1 = int(round((lab["box_v1"][i] - (r0 - 0.5)) * zoom))
    cv2.rectangle(z, (x0, y0), (x1, y1), _RED, 1)
    t = int(lab["t_ns"][i]) * 1e-9
    text = (f"t={t:.0f}s {lab['range'][i]:.0f}m {lab['background'][i]}"
            f" vis={lab['visible_fraction'][i]:.2f}")
    return _caption(z, text)


def make_contact_sheet(
    flight_dir: str | os.PathLike,
    out_dir: str | os.PathLike,
    vehicle: str | None = None,
    n_crops: int = 24,
    columns: int = 6,
    crop_px: tuple[int, int] = (64, 44),
    zoom: int = 4,
    n_full: int = 3,
) -> dict:
    """Write a contact sheet of zoomed target crops, a few full frames and the statistics.

    Parameters
    ----------
    flight_dir : path-like
        A flight folder with camera frames and labels.
    out_dir : path-like
        Output folder (created).
    vehicle : str, optional
        Camera vehicle (default: the first with ``cam0`` and labels).
    n_crops, columns : int
        Number of crops and grid columns.
    crop_px : (width, height)
        Crop size around the target in image pixels.
    zoom : int
        Integer magnification (nearest neighbour: pixels stay pixels).
    n_full : int
        Full frames written with the truth box.

    Returns
    -------
    dict
        ``contact_sheet`` (path), ``frames`` (paths), ``statistics`` (:func:`camera_statistics`).

    Raises
    ------
    ValueError
        Bad parameter, or no vehicle with frames and labels, or no target in view.
    """
    import cv2

    from coopnav.io import Flight

    for name, val in (("n_crops", n_crops), ("columns", columns), ("zoom", zoom)):
        if int(val) != val or val < 1:
            raise ValueError(f"{name}: {val!r} must be a positive integer")
    if int(n_full) != n_full or n_full < 0:
        raise ValueError(f"n_full: {n_full!r} must be a non-negative integer")
    if len(crop_px) != 2 or min(crop_px) < 8:
        raise ValueError(f"crop_px: {crop_px!r} must be (width, height) of at least 8 px")
    flight = Flight.open(flight_dir)
    veh = _camera_vehicle(flight, vehicle)
    lab = flight.labels(veh)
    rows = _select_rows(lab, int(n_crops))
    if not rows:
        raise ValueError(f"{flight_dir}: the target is never in the field of view of {veh}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    cache: dict[int, np.ndarray] = {}

    def frame(t_ns: int) -> np.ndarray:
        if t_ns not in cache:
            cache[t_ns] = flight.read_frame(veh, t_ns)
        return cache[t_ns]

    tiles = [_crop_tile(frame(int(lab["t_ns"][i])), lab, i, crop_px, int(zoom)) for i in rows]
    th, tw = tiles[0].shape[:2]
    ncol = min(int(columns), len(tiles))
    nrow = -(-len(tiles) // ncol)
    gap = 4
    sheet = np.full((nrow * (th + gap) + gap, ncol * (tw + gap) + gap, 3), 40, np.uint8)
    for k, tile in enumerate(tiles):
        r, c = divmod(k, ncol)
        y, x = gap + r * (th + gap), gap + c * (tw + gap)
        sheet[y : y + th, x : x + tw] = tile
    title = (f"{flight.meta.scenario} (seed {flight.meta.seed}) {veh}/cam0: "
             f"zoom x{zoom}, red = truth box")
    sheet = _caption(sheet, title)
    sheet_path = out / "contact_sheet.png"
    cv2.imwrite(str(sheet_path), sheet)

    # Full frames: one per background class where possible, spread over the flight.
    full_rows: list[int] = []
    for c in ("saturated", "terrain", "cloud", "sky"):
        cand = [i for i in rows if lab["background"][i] == c]
        if cand and len(full_rows) < n_full:
            full_rows.append(cand[len(cand) // 2])
    for i in _spread(np.asarray(rows), n_full):
        if len(full_rows) < n_full and i not in full_rows:
            full_rows.append(i)
    frame_paths = []
    for i in sorted(full_rows, key=lambda i: int(lab["t_ns"][i])):
        t_ns = int(lab["t_ns"][i])
        img = cv2.cvtColor(frame(t_ns), cv2.COLOR_GRAY2BGR)
        m = 3
        p0 = (int(np.floor(lab["box_u0"][i])) - m, int(np.floor(lab["box_v0"][i])) - m)
        p1 = (int(np.ceil(lab["box_u1"][i])) + m, int(np.ceil(lab["box_v1"][i])) + m)
        cv2.rectangle(img, p0, p1, _RED, 1)
        text = (f"{flight.meta.scenario} t={t_ns * 1e-9:.1f}s {lab['target'][i]} "
                f"{lab['range'][i]:.0f}m {lab['background'][i]}")
        img = _caption(img, text)
        path = out / f"frame_{t_ns}.png"
        cv2.imwrite(str(path), img)
        frame_paths.append(path)

    stats = camera_statistics(flight_dir, veh)
    (out / "inspect.json").write_text(json.dumps(stats, indent=2) + "\n")
    return {"contact_sheet": sheet_path, "frames": frame_paths, "statistics": stats}
