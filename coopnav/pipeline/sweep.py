"""Parameter sweeps of the vision front-end (the paper's Figures 13 and 14).

``coopnav sweep FLIGHT --param tau_det=0.70:0.90:0.01`` runs the front-end once per value of one
:class:`~vision.params.TrackerParams` field on the same decoded frames and hints and tabulates
CD, MD, FA, WD and FA+WD (percent of all frames), as the paper's Figure 13 does for τ_det and
Figure 14 for W_v,det (``--param W_v_det=20:200:10``).

Modes. The paper's Figures 13–14 belong to its Section 5.3, *the detection algorithm*: every
frame is processed by the detector alone (stripe search with the database template), so
``mode='detection'`` (default) runs each frame from a fresh state. ``mode='full'`` runs the
whole Figure 3 state machine instead (as Table 6 does for τ_upd).

Outputs: ``FLIGHT/results/sweep_<param>.csv`` (one row per value) and
``FLIGHT/results/sweep_<param>.png`` (CD, MD and FA+WD against the value, as in the paper's
figures), both written atomically.
"""

from __future__ import annotations

import io
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["parse_sweep", "plot_sweep", "run_sweep", "sweep_inputs"]

_ROW_KEYS = ("CD", "MD", "FA", "WD", "FA_WD", "N_upd", "err_u_mean_px", "err_u_std_px",
             "err_v_mean_px", "err_v_std_px", "fps")


def parse_sweep(spec: str) -> tuple[str, list]:
    """``name=start:stop:step`` (inclusive stop) or ``name=v1,v2,...`` → (name, values).

    Values are converted to the parameter's type (int for ``W_v_det``); each is validated by
    :class:`~vision.params.TrackerParams`.

    Raises
    ------
    ValueError
        Naming the spec: no ``=``, unknown parameter, bad numbers, an empty or huge range.
    """
    from vision.params import TrackerParams

    if not isinstance(spec, str) or "=" not in spec:
        raise ValueError(f"--param {spec!r}: expected name=start:stop:step or name=v1,v2,...")
    name, _, text = spec.partition("=")
    name, text = name.strip(), text.strip()
    kinds = {f: t for f, t in zip(TrackerParams.keys(), _field_types(), strict=True)}
    if name not in kinds:
        raise ValueError(f"--param {spec!r}: unknown parameter {name!r}; valid: "
                         f"{', '.join(TrackerParams.keys())}")
    kind = kinds[name]
    if kind not in ("int", "float"):
        raise ValueError(f"--param {spec!r}: {name} is a {kind}; only numeric parameters sweep")
    try:
        if ":" in text:
            parts = [float(x) for x in text.split(":")]
            if len(parts) != 3:
                raise ValueError
            a, b, step = parts
            if not (math.isfinite(a) and math.isfinite(b) and math.isfinite(step)) or step <= 0:
                raise ValueError
            n = int(math.floor((b - a) / step + 1e-9)) + 1
            if n < 1 or n > 1000:
                raise ValueError(f"--param {spec!r}: {n} values (1 to 1000 allowed)")
            vals = [a + k * step for k in range(n)]
        else:
            vals = [float(x) for x in text.split(",") if x.strip()]
    except ValueError as exc:
        if str(exc):
            raise
        raise ValueError(f"--param {spec!r}: expected numbers as start:stop:step (step > 0) "
                         "or v1,v2,...") from None
    if not vals:
        raise ValueError(f"--param {spec!r}: no values")
    if kind == "int":
        out = []
        for v in vals:
            if abs(v - round(v)) > 1e-9:
                raise ValueError(f"--param {spec!r}: {name} takes integers, got {v}")
            out.append(int(round(v)))
        vals = out
    else:
        vals = [round(v, 10) for v in vals]
    for v in vals:
        TrackerParams().replace(**{name: v})  # validates (ValueError names the field)
    return name, vals


def _field_types() -> list[str]:
    import dataclasses

    from vision.params import TrackerParams

    return [f.type for f in dataclasses.fields(TrackerParams)]


def sweep_inputs(flight_dir: str | os.PathLike, tracker: str | None = None,
                 attitude: str = "ahrs"):
    """(FlightInputs, decoded frames) for repeated runs (unreadable frames are None);
    ``attitude`` as :func:`coopnav.pipeline.track.load_inputs`."""
    from coopnav.pipeline.track import load_inputs

    inputs = load_inputs(flight_dir, tracker, attitude=attitude)
    frames = []
    for i in range(inputs.n_frames):
        try:
            frames.append(inputs.read_frame(i))
        except (ValueError, OSError):
            frames.append(None)
    return inputs, frames


def run_sweep(flight_dir: str | os.PathLike, spec: str, params=None, templates=None,
              mode: str = "detection", out_dir: str | os.PathLike | None = None, *,
              tracker: str | None = None, plot: bool = True, progress: bool = False,
              attitude: str = "ahrs", _prepared=None) -> dict[str, Any]:
    """Run the sweep and write its table (and plot).

    Parameters
    ----------
    flight_dir : path-like
    spec : str
        ``name=start:stop:step`` or ``name=v1,v2,...`` (:func:`parse_sweep`).
    params : TrackerParams, optional
        The other parameters (default: the paper's settings).
    templates : see :func:`coopnav.pipeline.track.make_selector`
    mode : {'detection', 'full'}
    out_dir : path-like, optional
        Default ``FLIGHT/results``.
    tracker : str, optional
    plot : bool
        Also write the PNG.
    progress : bool
    attitude : {"ahrs", "filter"}
        The attitude hint (:func:`coopnav.pipeline.track.load_inputs`).

    Returns
    -------
    dict
        ``param, mode, values, rows`` (one dict per value with ``value`` and the figures of
        merit ``CD, MD, FA, WD, FA_WD, N_upd, err_*, fps``), ``csv``, ``png``, ``best``
        (the value with the most CD among those with the least FA+WD).
    """
    from coopnav.pipeline.track import make_selector, run_inputs, summarize
    from vision.params import TrackerParams

    if mode not in ("detection", "full"):
        raise ValueError(f"mode: {mode!r} must be 'detection' or 'full'")
    name, values = parse_sweep(spec)
    base = params if params is not None else TrackerParams()
    selector = make_selector(templates)
    inputs, frames = (_prepared if _prepared is not None
                      else sweep_inputs(flight_dir, tracker, attitude))
    rows = []
    it = values
    if progress:
        from tqdm import tqdm

        it = tqdm(values, desc=f"sweep {name}", unit="value", leave=False)
    for val in it:
        p = base.replace(**{name: val})
        results, seconds = run_inputs(inputs, p, selector, frames=frames,
                                      detection_only=(mode == "detection"))
        m = summarize(inputs, results, seconds, p)
        rows.append({"value": val, **{k: m[k] for k in _ROW_KEYS}})
    out = Path(out_dir) if out_dir is not None else Path(flight_dir) / "results"
    csv_path = _write_csv(out / f"sweep_{name}.csv", name, rows)
    png_path = None
    if plot:
        png_path = out / f"sweep_{name}.png"
        plot_sweep(rows, name, mode, png_path, title=f"{Path(flight_dir).name}")
    fa_min = min(r["FA_WD"] for r in rows)
    best = max((r for r in rows if r["FA_WD"] <= fa_min + 1e-12), key=lambda r: r["CD"])
    return {"param": name, "mode": mode, "attitude": inputs.attitude, "values": values,
            "rows": rows, "best": best["value"],
            "csv": str(csv_path), "png": None if png_path is None else str(png_path),
            "flight": str(flight_dir)}


def _fmt(v) -> str:
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    v = float(v)
    return "" if not math.isfinite(v) else f"{v:.6g}"


def _write_csv(path: Path, name: str, rows: Sequence[dict]) -> Path:
    from coopnav.io.csvio import atomic_write_bytes

    keys = ("value",) + _ROW_KEYS
    lines = ["#" + ",".join((name,) + _ROW_KEYS)]
    lines += [",".join(_fmt(r[k]) for k in keys) for r in rows]
    return atomic_write_bytes(path, ("\n".join(lines) + "\n").encode())


def plot_sweep(rows: Sequence[dict], name: str, mode: str, path: str | os.PathLike,
               title: str = "") -> Path:
    """CD, MD and FA+WD (%) against the swept value, like the paper's Figures 13–14."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from coopnav.io.csvio import atomic_write_bytes

    x = [r["value"] for r in rows]
    fig, ax = plt.subplots(figsize=(6.0, 3.6), dpi=110)
    ax.plot(x, [r["CD"] for r in rows], "o-", label="CD")
    ax.plot(x, [r["MD"] for r in rows], "s-", label="MD")
    ax.plot(x, [r["FA_WD"] for r in rows], "^-", label="FA+WD")
    label = {"tau_det": "τ_det", "W_v_det": "W_v,det (px)"}.get(name, name)
    ax.set_xlabel(label)
    ax.set_ylabel("% of frames")
    ax.set_ylim(-2, 102)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="center right")
    fig_no = {"tau_det": "Fig. 13", "W_v_det": "Fig. 14"}.get(name, "sweep")
    ax.set_title(f"{title} — {mode} ({fig_no})")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())
