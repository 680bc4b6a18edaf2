"""How visible the target is in the frames a tracker got right and in those it missed.

The paper's classes say *that* a frame was missed; this tool says whether the target could be
seen in it at all. For every frame with the target present it measures, in the tracker's own
local-contrast image (the bottom-hat of a dark target, top-hat of a bright one, with the
morphological filter's range-scaled element, :func:`vision.matching.hat_response`) over the
``W_u,tr × W_v,tr`` window centred on the *true* position:

``snr``
    the target's contrast: the largest response within ``PEAK_PX`` px of the true centroid,
    minus the window's median, in units of its robust σ (1.4826 × MAD) — the same units as
    the MF's ``snr`` in ``track.csv``;
``clutter``
    the strongest response of the rest of the window (outside a box of the expected target
    size plus ``PEAK_PX`` around the centroid), in the same units: what a single-frame
    detector must tell the target from;
``strongest``
    whether the target beats every clutter response of its window.

Frames are grouped by the background of the labels and by the tracker's class in
``results/track.csv`` (CD, MD, WD; :func:`vision.metrics.classify`); the table gives each
group's frames, the medians of ``snr`` and ``clutter`` and the share of frames where the
target is the strongest. Frames whose window leaves the image are skipped.

Usage::

    python tools/target_visibility.py FLIGHT [FLIGHT ...] [--track-csv PATH_IN_FLIGHT]
                                         [--polarity dark|bright] [--json]

``--track-csv`` is relative to each flight (default ``results/track.csv``, what ``coopnav
track`` writes); ``{name}`` in it stands for the flight folder's name (results kept
elsewhere: ``--track-csv /runs/{name}.csv``). The figures quoted in docs/vision.md §9 come from this tool.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from coopnav.pipeline.track import (  # noqa: E402
    BACKGROUND_ORDER,
    background_groups,
    load_inputs,
    metrics_from_track_csv,
)
from vision.hints import expected_target_size_px  # noqa: E402
from vision.matching import hat_response  # noqa: E402
from vision.morphology import structuring_element_size  # noqa: E402
from vision.params import TrackerParams  # noqa: E402

#: radius around the true centroid in which the target's response is taken, px
PEAK_PX = 2


def window_visibility(image: np.ndarray, u: float, v: float, exp_wh: tuple[float, float],
                      polarity: str, params: TrackerParams) -> tuple[float, float] | None:
    """``(snr, clutter)`` of a target at ``(u, v)`` (module docstring), or None when the
    tracking window around it leaves the image.

    Parameters
    ----------
    image : ndarray, shape (H, W)
        Grey frame.
    u, v : float
        True centroid, px.
    exp_wh : (float, float)
        Expected target size at its range, px.
    polarity : {"dark", "bright"}
    params : TrackerParams
        ``W_u_tr``, ``W_v_tr`` and ``se_scale``.
    """
    H, W = image.shape
    hw, hh = params.W_u_tr // 2, params.W_v_tr // 2
    x, y = int(round(u)), int(round(v))
    if not (hw <= x < W - hw and hh <= y < H - hh):
        return None
    win = image[y - hh:y + hh, x - hw:x + hw].astype(np.float32)
    resp = hat_response(win, structuring_element_size(exp_wh, params.se_scale), polarity)
    med = float(np.median(resp))
    sigma = 1.4826 * float(np.median(np.abs(resp - med)))
    sigma = max(sigma, params.bh_sigma_floor)
    peak = resp[hh - PEAK_PX:hh + PEAK_PX + 1, hw - PEAK_PX:hw + PEAK_PX + 1].max()
    rest = resp.copy()
    ex_u = int(np.ceil(0.5 * exp_wh[0])) + PEAK_PX
    ex_v = int(np.ceil(0.5 * exp_wh[1])) + PEAK_PX
    rest[max(0, hh - ex_v):hh + ex_v + 1, max(0, hw - ex_u):hw + ex_u + 1] = -np.inf
    return (float(peak) - med) / sigma, (float(rest.max()) - med) / sigma


def flight_visibility(flight: Path, track_csv: str = "results/track.csv",
                      polarity: str = "dark", params: TrackerParams | None = None) -> list[dict]:
    """One row per frame with the target present: ``background, cls, snr, clutter``.

    ``track_csv``: the tracker's results relative to the flight (``{name}``: the flight
    folder's name; an absolute path is taken as it is).

    Raises
    ------
    ValueError
        A flight or track.csv that cannot be read (named), or one whose rows do not match
        the flight's frames.
    """
    params = params if params is not None else TrackerParams()
    inputs = load_inputs(flight)
    path = Path(flight) / track_csv.format(name=Path(flight).name)
    per = metrics_from_track_csv(inputs, path, params.tau_pix)
    span_wh = (params.target_span_m, params.target_span_m * params.target_aspect)
    rows = []
    for name, (m, _) in per.items():
        groups = background_groups(inputs, name)
        if groups is None:
            raise ValueError(f"{flight}: the labels have no background column")
        for i in np.flatnonzero(inputs.in_fov[name]):
            exp_wh = expected_target_size_px(float(inputs.range_true[name][i]), span_wh,
                                             inputs.camera)
            vis = window_visibility(inputs.read_frame(int(i)), float(inputs.u_true[name][i]),
                                    float(inputs.v_true[name][i]),
                                    (float(exp_wh[0]), float(exp_wh[1])), polarity, params)
            if vis is not None:
                rows.append({"flight": str(flight), "target": name, "frame": int(i),
                             "background": str(groups[i]), "cls": str(m.classes[i]),
                             "snr": vis[0], "clutter": vis[1]})
    return rows


def summarize(rows: list[dict]) -> dict[str, dict]:
    """``{"<background> <cls>": {frames, snr_median, clutter_median, strongest_pct}}``."""
    by = defaultdict(list)
    for r in rows:
        by[(r["background"], r["cls"])].append((r["snr"], r["clutter"]))
    order = {b: k for k, b in enumerate(BACKGROUND_ORDER)}
    out = {}
    for (bg, c), vals in sorted(by.items(), key=lambda kv: (order.get(kv[0][0], 99), kv[0][1])):
        a = np.array(vals)
        out[f"{bg} {c}"] = {"frames": int(a.shape[0]), "snr_median": float(np.median(a[:, 0])),
                            "clutter_median": float(np.median(a[:, 1])),
                            "strongest_pct": 100.0 * float(np.mean(a[:, 0] > a[:, 1]))}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("flights", nargs="+", type=Path)
    ap.add_argument("--track-csv", default="results/track.csv",
                    help="the tracker's results, relative to each flight")
    ap.add_argument("--polarity", choices=("dark", "bright"), default="dark")
    ap.add_argument("--json", action="store_true", help="print the summary as JSON")
    a = ap.parse_args(argv)
    rows = []
    try:
        for f in a.flights:
            rows += flight_visibility(f, a.track_csv, a.polarity)
    except (OSError, ValueError) as exc:
        print(f"target_visibility: {exc}", file=sys.stderr)
        return 2
    summ = summarize(rows)
    if a.json:
        print(json.dumps(summ, indent=1))
        return 0
    print(f"{'background class':24s} {'frames':>7s} {'snr':>6s} {'clutter':>8s} {'strongest':>10s}")
    for k, r in summ.items():
        print(f"{k:24s} {r['frames']:7d} {r['snr_median']:6.1f} {r['clutter_median']:8.1f} "
              f"{r['strongest_pct']:9.0f}%")
    return 0


if __name__ == "__main__":
    sys.exit(main())
