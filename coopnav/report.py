"""``coopnav report``: one self-contained HTML report (and ``summary.json``) of processed flights.

:func:`build_report` reads what :func:`coopnav.pipeline.run.run_pipeline` (``coopnav run``)
left in each flight's ``results/`` folder and writes

- ``report.html`` — self-contained: the figures are embedded as base64 PNG, the CSS inline, no
  network access (a short inline script only counts the decoded figures, for the browser test);
- ``summary.json`` — every number of the report's tables;
- ``figures/<flight>_<name>.png`` — the same figures as files.

Content per flight (each part only when its inputs exist):

- the flight's statistics in the form of the paper's Tables 2–4 (:func:`coopnav.flightstats.
  flight_statistics`, the numbers ``coopnav stats`` prints);
- vision: Figure 12 (error of the detection prediction, eqs. 1–2, every frame with the target in
  the FOV), Figure 15 (error of the tracking prediction, eq. 4 from the previous true position),
  Figure 16 (truth − estimate of the front-end's declared positions), Figure 13 (the τ_det
  sweep, from ``results/sweep_tau_det.*``) and Figure 14 (W_v,det) when swept; Tables 5, 7 and 8
  (and Table 6 when a τ_upd sweep exists) — from ``results/track.json``, i.e. exactly the
  numbers of ``coopnav track --json``, when it belongs to the current ``track.csv``, else
  recomputed from ``track.csv`` and the labels with the same functions
  (:func:`vision.metrics.evaluate_arrays`);
- chief/deputy (architecture 1): the table of every (method, configuration) run, heading/roll/
  pitch errors with the filter's ±3σ, the attitude NEES with its single-run 95 % χ²(3) band,
  EKF vs factor graph;
- father/son (architecture 2): the table, the horizontal position error per configuration, the
  N/E/D error with ±3σ, the position NEES with its band, EKF vs factor graph.

The navigation tables are the rows of ``results/<case>_<method>_<config>.summary.json``, which
are the rows ``coopnav compare --json`` prints for the same flight (same functions, see
:mod:`coopnav.pipeline.run`); cells are formatted ``.4g`` like ``coopnav compare``'s table.
The wall-clock keys (``runtime_s``, ``realtime_factor``) are those of the pipeline's run. A
row whose inputs changed after it was computed is flagged *stale*.
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "CHIEF_COLUMNS",
    "SON_COLUMNS",
    "build_report",
    "collect_flight",
    "format_cell",
    "headline_rows",
    "prediction_errors",
    "report_flight",
]

#: (key, header) of the chief table (keys of the ``coopnav compare`` rows)
CHIEF_COLUMNS = (("heading_rmse_deg", "heading RMSE (deg)"), ("roll_rmse_deg", "roll RMSE (deg)"),
                 ("pitch_rmse_deg", "pitch RMSE (deg)"), ("heading_max_deg", "heading max (deg)"),
                 ("pos_rmse_m", "pos. RMSE (m)"), ("nees_mean", "att. NEES mean"),
                 ("nees_in_95_pct", "NEES in 95 % (%)"), ("los_used", "LOS used"),
                 ("los_rejected", "LOS rejected"), ("runtime_s", "runtime (s)"))
#: (key, header) of the son table
SON_COLUMNS = (("pos_rmse_m", "pos. RMSE (m)"), ("horiz_rmse_m", "horiz. RMSE (m)"),
               ("vert_rmse_m", "vert. RMSE (m)"), ("pos_max_m", "pos. max (m)"),
               ("nees_mean", "pos. NEES mean"), ("nees_in_95_pct", "NEES in 95 % (%)"),
               ("los_used", "LOS used"), ("los_rejected", "LOS rejected"), ("pr_used", "PR used"),
               ("runtime_s", "runtime (s)"))
_METHOD_ORDER = ("ekf", "isam2", "batch")
_PRIMARY = {"chief": ("los-cdgps", "los-dgps"), "son": ("ins+los+pr2", "ins+los+pr1", "ins+los+pr0")}
_COLORS = {"ekf": "C0", "isam2": "C1", "batch": "C2"}


def format_cell(v: Any) -> str:
    """A table cell as ``coopnav compare`` prints it: floats ``.4g``, None/NaN ``-``."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


# ------------------------------------------------------------------------------ data loading
def prediction_errors(flight_dir: str | Path, tracker: str | None = None, target: str | None = None) -> dict:
    """Per-frame errors of the navigation-hint predictions (the paper's Figures 12 and 15).

    The same geometry as :func:`coopnav.flightstats.flight_statistics` (labels, the AHRS
    attitude slerp-interpolated to the frames, the difference of the two GNSS fixes, the
    calibrated camera), so the statistics of these series are the ``det_pred_*`` and
    ``trk_pred_*`` figures of ``coopnav stats``.

    Returns
    -------
    dict
        ``t`` (K,) s from the first frame; ``det`` (K, 2) truth − eqs. (1)–(2) prediction, px,
        NaN where the target is not in the FOV; ``trk`` (K, 2) truth − eq. (4) prediction from
        the previous true position (NaN for the first frame and where either frame lacks the
        target); ``tracker``, ``target``.
    """
    from coopnav.flightstats import _interp_rows, fix_positions_n, pick_pair
    from coopnav.io import Flight
    from filters import so3

    flight = Flight.open(flight_dir)
    tracker, target = pick_pair(flight, tracker, target)
    lab = flight.labels(tracker)
    sel = np.asarray(lab["target"]) == target
    t = np.asarray(lab["t_ns"])[sel] * 1e-9
    in_fov = np.asarray(lab["in_fov"])[sel].astype(bool)
    uv = np.stack([np.asarray(lab["u"], float)[sel], np.asarray(lab["v"], float)[sel]], -1)
    in_fov &= np.all(np.isfinite(uv), axis=1)
    uv = np.where(in_fov[:, None], uv, np.nan)
    ahrs = flight.table(tracker, "ahrs0")
    q = np.stack([ahrs["q_w"], ahrs["q_x"], ahrs["q_y"], ahrs["q_z"]], -1)
    C_nb = so3.quat_to_dcm(so3.interpolate_quaternions(ahrs["t_ns"] * 1e-9, q, t))
    ta, pa = fix_positions_n(flight, tracker)
    tb, pb = fix_positions_n(flight, target)
    rho = _interp_rows(tb, pb, t) - _interp_rows(ta, pa, t)
    C_bc = np.asarray(flight.sensor_yaml(tracker, "cam0")["T_BS"], float)[:3, :3]
    C_cb = C_bc.T
    camera = flight.camera(tracker)
    rho_c = np.einsum("ij,nkj,nk->ni", C_cb, C_nb, rho)
    with np.errstate(invalid="ignore"):
        uv_det = camera.project(np.where(rho_c[:, 2:3] > 0, rho_c, np.nan))
    det = np.where(in_fov[:, None], uv - uv_det, np.nan)
    los_prev = camera.unproject(np.where(np.isfinite(uv[:-1]), uv[:-1], 0.0))
    C_rel = np.einsum("ij,nkj,nkl,lm->nim", C_cb, C_nb[1:], C_nb[:-1], C_bc)
    los_pred = np.einsum("nij,nj->ni", C_rel, los_prev)
    with np.errstate(invalid="ignore"):
        uv_trk = camera.project(np.where(los_pred[:, 2:3] > 0, los_pred, np.nan))
    both = in_fov[1:] & in_fov[:-1]
    trk = np.full_like(uv, np.nan)
    trk[1:] = np.where(both[:, None], uv[1:] - uv_trk, np.nan)
    return {"t": t - t[0] if t.size else t, "det": det, "trk": trk, "tracker": tracker, "target": target}


def _vision_tables(m: Mapping) -> dict:
    """Tables 5, 7 and 8 of one target's metrics (``coopnav track`` keys)."""
    return {
        "table5": {k: m[k] for k in ("MD", "FA", "CD", "WD", "N_upd", "FA_WD")},
        "table7": {k: m[k] for k in ("err_u_mean_px", "err_u_std_px", "err_v_mean_px", "err_v_std_px")},
        "table8": m["table8"],
        "frames": m["frames"], "n_in": m["n_in"], "n_out": m["n_out"],
        **({"by_background": m["by_background"]} if m.get("by_background") else {}),
    }


def _vision_from_csv(flight_dir: Path) -> dict:
    """Per-target metrics and Figure 16 data from ``results/track.csv`` and the labels."""
    from coopnav.pipeline.run import jsonable
    from coopnav.pipeline.track import background_breakdown, load_inputs, metrics_from_track_csv
    from vision.params import TrackerParams

    inputs = load_inputs(flight_dir)
    per = metrics_from_track_csv(inputs, flight_dir / "results" / "track.csv", TrackerParams().tau_pix)
    out = {}
    for name, (m, cols) in per.items():
        d = jsonable(m.to_dict())
        bb = background_breakdown(inputs, name, m.classes)
        if bb is not None:
            d["by_background"] = bb
        u, v = cols["u"], cols["v"]
        out[name] = {
            "metrics": d,
            "fig16": {"t": (inputs.t_ns - inputs.t_ns[0]) * 1e-9, "ok": cols["declared"] & inputs.in_fov[name],
                      "du": inputs.u_true[name] - u, "dv": inputs.v_true[name] - v,
                      "cls": np.asarray(m.classes), "method": cols["method"]},
        }
    return out


def _read_sweep(results: Path, name: str) -> list[dict] | None:
    """Rows of a sweep (``sweep_<name>.json`` of the pipeline, else ``sweep_<name>.csv``)."""
    pj, pc = results / f"sweep_{name}.json", results / f"sweep_{name}.csv"
    if pj.is_file():
        return json.loads(pj.read_text())["rows"]
    if not pc.is_file():
        return None
    lines = [ln for ln in pc.read_text().splitlines() if ln.strip()]
    head = lines[0].lstrip("#").split(",")
    rows = []
    for ln in lines[1:]:
        cells = ln.split(",")
        r = {}
        for k, c in zip(["value", *head[1:]], cells):
            r[k] = float(c) if c else None
        rows.append(r)
    return rows


def _order_rows(rows: list[dict], configs: Sequence[str]) -> list[dict]:
    def key(r):
        m, c = r.get("method", ""), r.get("config", "")
        mi = _METHOD_ORDER.index(m) if m in _METHOD_ORDER else len(_METHOD_ORDER)
        ci = list(configs).index(c) if c in configs else len(configs)
        return (mi, m, ci, c)

    return sorted(rows, key=key)


def _fresh(flight_dir: Path, stem: str, digest: str) -> bool:
    """Whether a stage's manifest matches the current inputs (its own recorded parameters)."""
    from coopnav.pipeline.run import _file_sha, _read_manifest, stage_state

    results = flight_dir / "results"
    m = _read_manifest(results, stem)
    if m is None:
        return False
    params = m.get("params", {})
    track = results / "track.csv"
    inputs = {"flight": digest,
              "track_csv": _file_sha(track) if params.get("los_vision") and track.is_file() else None}
    return stage_state(flight_dir, stem, inputs, params) == "done"


def collect_flight(flight_dir: str | Path) -> dict:
    """Everything the report shows about one processed flight (numbers and plot data).

    Returns
    -------
    dict
        ``name, dir, scenario, seed, duration_s, images, stats`` (or None), ``pred`` (or None),
        ``vision`` (target → ``{tables, source, fig16}``) , ``sweeps`` (name → rows),
        ``cases`` (case → ``{rows, series, stale}``).
    """
    from coopnav.io import Flight
    from coopnav.pipeline.run import _file_sha, _read_manifest, flight_digest, read_series

    flight_dir = Path(flight_dir)
    flight = Flight.open(flight_dir)
    results = flight_dir / "results"
    meta = flight.meta
    out: dict = {"name": flight_dir.name, "dir": str(flight_dir), "scenario": meta.scenario, "seed": meta.seed,
                 "duration_s": meta.duration_s, "images": bool(meta.images), "stats": None, "pred": None,
                 "vision": {}, "sweeps": {}, "cases": {}}
    has_cam = any(v.targets and "cam0" in v.sensors for v in meta.vehicles)
    if has_cam and (flight_dir / "labels").is_dir():
        from coopnav.flightstats import flight_statistics

        out["stats"] = flight_statistics(flight_dir)
        out["pred"] = prediction_errors(flight_dir)
    track = results / "track.csv"
    if track.is_file() and has_cam:
        per = _vision_from_csv(flight_dir)
        tj = results / "track.json"
        man = _read_manifest(results, "vision")
        from_json = None
        if tj.is_file() and man is not None and man.get("outputs", {}).get("track.csv") == _file_sha(track):
            from_json = json.loads(tj.read_text())
        for name, d in per.items():
            if from_json is not None and name in from_json.get("targets", {}):
                m, src = from_json["targets"][name], "results/track.json (coopnav track)"
            else:
                m, src = d["metrics"], "results/track.csv + labels"
            out["vision"][name] = {"tables": _vision_tables(m), "source": src, "fig16": d["fig16"]}
    for sw in ("tau_det", "W_v_det", "tau_upd"):
        rows = _read_sweep(results, sw)
        if rows:
            out["sweeps"][sw] = rows
    digest = None
    for case in ("chief", "son"):
        files = sorted(results.glob(f"{case}_*.summary.json"))
        if not files:
            continue
        if digest is None:
            digest = flight_digest(flight_dir)
        from coopnav.estimation import load_case

        configs = tuple(load_case(case).CONFIGS)
        rows, series, stale = [], {}, []
        for p in files:
            stem = p.name[: -len(".summary.json")]
            row = json.loads(p.read_text())
            rows.append(row)
            key = (row.get("method"), row.get("config"))
            s = read_series(flight_dir, stem)
            if s is not None:
                series[key] = s
            if not _fresh(flight_dir, stem, digest):
                stale.append(key)
        out["cases"][case] = {"rows": _order_rows(rows, configs), "series": series, "stale": stale}
    return out


# --------------------------------------------------------------------------------- figures
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    _plt().close(fig)
    return buf.getvalue()


def _fig_prediction(pred: dict, which: str, title: str) -> bytes:
    plt = _plt()
    e = pred[which]
    fig, axs = plt.subplots(2, 1, figsize=(8.0, 5.0), sharex=True)
    for ax, i, lab in zip(axs, (0, 1), ("u", "v")):
        m = np.isfinite(e[:, i])
        ax.plot(pred["t"][m], e[m, i], ".", ms=3)
        mu, sd = (float(np.mean(e[m, i])), float(np.std(e[m, i]))) if m.any() else (math.nan, math.nan)
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_ylabel(f"{lab}_tr − {lab}_pr (px)")
        ax.set_title(f"{lab}: mean {mu:.1f} px, std {sd:.1f} px ({int(m.sum())} frames)", fontsize=9)
        ax.grid(True, alpha=0.3)
    axs[-1].set_xlabel("time from the first frame (s)")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return _png(fig)


def _fig16(d: dict, title: str, tau_pix: float) -> bytes:
    plt = _plt()
    ok, cls = d["ok"], d["cls"]
    fig, axs = plt.subplots(2, 1, figsize=(8.0, 5.0), sharex=True)
    for ax, key, lab in zip(axs, ("du", "dv"), ("u", "v")):
        for c, col in (("CD", "C2"), ("WD", "C3")):
            m = ok & (cls == c)
            ax.plot(d["t"][m], np.clip(d[key][m], -3 * tau_pix, 3 * tau_pix), ".", ms=3, color=col,
                    label=f"{c} ({int(m.sum())})")
        for s in (-tau_pix, tau_pix):
            ax.axhline(s, color="k", lw=0.6, ls="--")
        ax.set_ylim(-3.2 * tau_pix, 3.2 * tau_pix)
        ax.set_ylabel(f"{lab}_tr − {lab} (px)")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axs[-1].set_xlabel("time from the first frame (s)")
    fig.suptitle(title + f" (WD clipped at ±{3 * tau_pix:g} px; dashed: τ_pix)", fontsize=10)
    fig.tight_layout()
    return _png(fig)


def _fig_sweep(rows: list[dict], name: str, title: str) -> bytes:
    plt = _plt()
    x = [r["value"] for r in rows]
    fig, ax = plt.subplots(figsize=(7.0, 4.0))
    ax.plot(x, [r["CD"] for r in rows], "o-", label="CD")
    ax.plot(x, [r["MD"] for r in rows], "s-", label="MD")
    ax.plot(x, [r["FA_WD"] for r in rows], "^-", label="FA+WD")
    ax.set_xlabel({"tau_det": "τ_det", "W_v_det": "W_v,det (px)"}.get(name, name))
    ax.set_ylabel("% of frames")
    ax.set_ylim(-2, 102)
    ax.grid(True, alpha=0.3)
    ax.legend()
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return _png(fig)


def _t_rel(series: Mapping, t0: float) -> np.ndarray:
    return np.asarray(series["t"]) - t0


def _case_t0(series: Mapping) -> float:
    return min(float(np.asarray(s["t"])[0]) for s in series.values()) if series else 0.0


def _primary(case: str, rows: list[dict], series: Mapping) -> tuple[str, str] | None:
    for c in _PRIMARY[case]:
        for m in _METHOD_ORDER:
            if (m, c) in series:
                return m, c
    return next(iter(series), None)


def _fig_attitude(series: Mapping, key, t0: float, ref=None, converge_s: float = 0.0) -> bytes:
    plt = _plt()
    s = series[key]
    t = _t_rel(s, t0)
    fig, axs = plt.subplots(3, 1, figsize=(8.0, 6.5), sharex=True)
    for i, (ax, lab) in enumerate(zip(axs, ("roll", "pitch", "heading"))):
        e = np.degrees(np.asarray(s["err_euler"])[:, i])
        sg = 3.0 * np.degrees(np.asarray(s["sigma_euler"])[:, i])
        ax.fill_between(t, -sg, sg, color="C0", alpha=0.18, lw=0, label="±3σ (filter)")
        ax.plot(t, e, color="C0", lw=0.8, label=f"{key[0]} {key[1]}")
        if ref is not None and i == 2:
            tr = _t_rel(series[ref], t0)
            ax.plot(tr, np.degrees(np.asarray(series[ref]["err_euler"])[:, 2]), color="0.45", lw=0.7,
                    label=f"{ref[0]} {ref[1]}")
        lim = np.nanpercentile(np.abs(np.concatenate([e, sg])), 99.5) if e.size else 1.0
        ax.set_ylim(-1.3 * lim, 1.3 * lim)
        ax.axvspan(t[0], t[0] + converge_s, color="0.9", lw=0)
        ax.set_ylabel(f"{lab} error (deg)")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8, ncol=3)
    axs[-1].set_xlabel("time (s)")
    fig.suptitle(f"Attitude error (estimate − truth) and ±3σ — {key[0]}, {key[1]} "
                 f"(shaded: before convergence, not counted)", fontsize=10)
    fig.tight_layout()
    return _png(fig)


def _fig_nees(series: Mapping, key, t0: float, field: str, title: str) -> bytes:
    from filters.consistency import chi2_bounds

    plt = _plt()
    s = series[key]
    t = _t_rel(s, t0)
    lo, hi = chi2_bounds(3, 1, 0.95)
    fig, ax = plt.subplots(figsize=(8.0, 3.8))
    v = np.asarray(s[field])
    ax.semilogy(t, np.maximum(v, 1e-4), lw=0.7, label=f"{key[0]} {key[1]}")
    ax.axhline(3.0, color="k", lw=0.8, label="E[χ²(3)] = 3")
    ax.axhline(lo, color="C3", lw=0.8, ls="--", label=f"95 % band [{lo:.2f}, {hi:.2f}]")
    ax.axhline(hi, color="C3", lw=0.8, ls="--")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("NEES")
    ax.grid(True, alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return _png(fig)


def _fig_methods(case: str, rows: list[dict], series: Mapping, config: str, t0: float) -> bytes | None:
    plt = _plt()
    keys = [(m, config) for m in _METHOD_ORDER if (m, config) in series]
    keys += [k for k in series if k[1] == config and k not in keys]
    if len(keys) < 2:
        return None
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8.0, 6.0))
    fom = "heading_rmse_deg" if case == "chief" else "pos_rmse_m"
    for k in keys:
        s = series[k]
        t = _t_rel(s, t0)
        if case == "chief":
            y = np.abs(np.degrees(np.asarray(s["err_euler"])[:, 2]))
        else:
            y = np.linalg.norm(np.asarray(s["e_pos"])[:, :2], axis=1)
        a1.semilogy(t, np.maximum(y, 1e-4), lw=0.8, color=_COLORS.get(k[0]), label=k[0])
    a1.set_ylabel("|heading error| (deg)" if case == "chief" else "horizontal error (m)")
    a1.set_xlabel("time (s)")
    a1.grid(True, alpha=0.3, which="both")
    a1.legend(fontsize=8)
    a1.set_title(f"EKF vs factor graph on {config}", fontsize=10)
    by = {(r["method"], r["config"]): r for r in rows}
    cfgs = [c for c in dict.fromkeys(r["config"] for r in rows)
            if sum((m, c) in by for m in dict.fromkeys(r["method"] for r in rows)) >= 2]
    methods = list(dict.fromkeys(r["method"] for r in rows))
    w = 0.8 / max(len(methods), 1)
    for j, m in enumerate(methods):
        vals = [by.get((m, c), {}).get(fom) for c in cfgs]
        vals = [v if isinstance(v, (int, float)) else np.nan for v in vals]
        bars = a2.bar(np.arange(len(cfgs)) + j * w, vals, w, label=m, color=_COLORS.get(m))
        for b, v in zip(bars, vals):
            if math.isfinite(v):
                a2.annotate(format_cell(float(v)), (b.get_x() + b.get_width() / 2, v), ha="center", va="bottom",
                            fontsize=7)
    a2.set_xticks(np.arange(len(cfgs)) + 0.4 - w / 2)
    a2.set_xticklabels(cfgs, fontsize=8)
    a2.set_ylabel(fom)
    a2.set_yscale("log")
    a2.grid(True, alpha=0.3, axis="y")
    a2.legend(fontsize=8)
    fig.tight_layout()
    return _png(fig)


def _fig_son_configs(series: Mapping, t0: float, method: str = "ekf") -> bytes | None:
    plt = _plt()
    keys = [k for k in series if k[0] == method]
    if not keys:
        return None
    from coopnav.estimation.son import CONFIGS

    order = list(CONFIGS)
    keys.sort(key=lambda k: order.index(k[1]) if k[1] in order else len(order))
    fig, ax = plt.subplots(figsize=(8.0, 4.8))
    cmap = _plt().get_cmap("tab20")
    for i, k in enumerate(keys):
        s = series[k]
        y = np.linalg.norm(np.asarray(s["e_pos"])[:, :2], axis=1)
        ax.semilogy(_t_rel(s, t0), np.maximum(y, 1e-3), lw=0.9, color=cmap(i % 20), label=k[1])
    ax.set_xlabel("time (s)")
    ax.set_ylabel("horizontal position error (m)")
    ax.grid(True, alpha=0.3, which="both")
    ax.legend(fontsize=7, ncol=3, loc="upper left")
    ax.set_title(f"Son: horizontal position error per configuration ({method})", fontsize=10)
    fig.tight_layout()
    return _png(fig)


def _fig_son_ned(series: Mapping, key, t0: float, converge_s: float) -> bytes:
    plt = _plt()
    s = series[key]
    t = _t_rel(s, t0)
    fig, axs = plt.subplots(3, 1, figsize=(8.0, 6.5), sharex=True)
    for i, (ax, lab) in enumerate(zip(axs, ("north", "east", "down"))):
        e = -np.asarray(s["e_pos"])[:, i]  # estimate − truth, as the attitude figure
        sg = 3.0 * np.asarray(s["sigma_pos"])[:, i]
        ax.fill_between(t, -sg, sg, color="C0", alpha=0.18, lw=0, label="±3σ (filter)")
        ax.plot(t, e, lw=0.8, color="C0", label=f"{key[0]} {key[1]}")
        lim = np.nanpercentile(np.abs(np.concatenate([e, sg])), 99.5) if e.size else 1.0
        ax.set_ylim(-1.3 * lim, 1.3 * lim)
        ax.axvspan(t[0], t[0] + converge_s, color="0.9", lw=0)
        ax.set_ylabel(f"{lab} error (m)")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axs[-1].set_xlabel("time (s)")
    fig.suptitle(f"Son position error (estimate − truth) and ±3σ — {key[0]}, {key[1]}", fontsize=10)
    fig.tight_layout()
    return _png(fig)


# -------------------------------------------------------------------------------------- HTML
_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:0 auto;max-width:1100px;padding:1em 2em;
color:#1b1b1b;line-height:1.4}
h1{font-size:1.6em;border-bottom:2px solid #2b6cb0;padding-bottom:.2em}h2{font-size:1.3em;margin-top:2em;
border-bottom:1px solid #ccc}h3{font-size:1.08em;margin-top:1.4em}
table{border-collapse:collapse;margin:.6em 0 1.2em;font-size:.86em}th,td{border:1px solid #ccc;padding:.25em .5em;
text-align:right}th{background:#edf2f7}td.l,th.l{text-align:left}tr.stale td{color:#a00}
figure{margin:1em 0 1.6em}figure img{max-width:100%;border:1px solid #ddd}figcaption{font-size:.85em;color:#444}
.note{font-size:.85em;color:#555}code{background:#f3f3f3;padding:0 .2em}
"""


def _table(headers: Sequence[str], rows: Sequence[Sequence[Any]], left: int = 0, classes=None) -> str:
    h = "".join(f'<th class="l">{html.escape(x)}</th>' if i < left else f"<th>{html.escape(x)}</th>"
                for i, x in enumerate(headers))
    body = []
    for j, r in enumerate(rows):
        cells = "".join(f'<td class="l">{html.escape(format_cell(v))}</td>' if i < left
                        else f"<td>{html.escape(format_cell(v))}</td>" for i, v in enumerate(r))
        cls = f' class="{classes[j]}"' if classes and classes[j] else ""
        body.append(f"<tr{cls}>{cells}</tr>")
    return f"<table><thead><tr>{h}</tr></thead><tbody>{''.join(body)}</tbody></table>"


class _Doc:
    def __init__(self, out_dir: Path):
        self.parts: list[str] = []
        self.figures: list[dict] = []
        self.out_dir = out_dir

    def add(self, s: str) -> None:
        self.parts.append(s)

    def figure(self, flight: str, name: str, png: bytes | None, caption: str) -> None:
        if png is None:
            return
        from coopnav.io.csvio import atomic_write_bytes

        rel = f"figures/{flight}_{name}.png"
        atomic_write_bytes(self.out_dir / rel, png)
        self.figures.append({"flight": flight, "name": name, "file": rel, "caption": caption})
        b64 = base64.b64encode(png).decode("ascii")
        self.add(f'<figure><img class="fig" alt="{html.escape(caption)}" src="data:image/png;base64,{b64}">'
                 f"<figcaption>{html.escape(caption)}</figcaption></figure>")


def _section_vision(doc: _Doc, f: dict, js: dict) -> None:
    from vision.params import TrackerParams

    name = f["name"]
    if f["stats"] is not None:
        st = f["stats"]
        js["stats"] = st
        doc.add("<h3>Flight statistics (paper Tables 2–4, <code>coopnav stats</code>)</h3>")
        doc.add(_table(["N", "N_IN", "N_OUT", "ρ mean (m)", "ρ std (m)", "360° turns", "Δu mean (px)",
                        "Δv mean (px)"],
                       [[st["N"], st["N_IN"], st["N_OUT"], st["range_mean_m"], st["range_std_m"], st["turns"],
                         st["du_mean_px"], st["dv_mean_px"]]]))
        doc.add(_table(["prediction", "u mean (px)", "u std (px)", "v mean (px)", "v std (px)"],
                       [["detection, eqs. (1)–(2) (Table 3)", st["det_pred_u_mean_px"], st["det_pred_u_std_px"],
                         st["det_pred_v_mean_px"], st["det_pred_v_std_px"]],
                        ["tracking, eq. (4) (Table 4)", st["trk_pred_u_mean_px"], st["trk_pred_u_std_px"],
                         st["trk_pred_v_mean_px"], st["trk_pred_v_std_px"]]], left=1))
    if f["pred"] is not None:
        p = f["pred"]
        if np.isfinite(p["det"]).any():
            doc.figure(name, "fig12_detection_prediction", _fig_prediction(
                p, "det", f"Fig. 12 — error of the detection prediction (eqs. 1–2), {p['tracker']} → {p['target']}"),
                "Figure 12 counterpart: truth − prediction of the target's pixel from the navigation hints "
                "(AHRS attitude, GNSS fix difference), every frame with the target in the FOV.")
        else:
            doc.add(f'<p class="note">No Figure 12: {html.escape(p["tracker"])} has no GNSS fix at the frames '
                    "(the detection prediction of eqs. 1–2 needs the fix difference).</p>")
        if np.isfinite(p["trk"]).any():
            doc.figure(name, "fig15_tracking_prediction", _fig_prediction(
                p, "trk", f"Fig. 15 — error of the tracking prediction (eq. 4), {p['tracker']} → {p['target']}"),
                "Figure 15 counterpart: truth − prediction from the previous true position rotated by the AHRS "
                "attitude change, frames where both see the target.")
    if f["vision"]:
        js["vision"] = {}
        doc.add("<h3>Detection and tracking (paper Tables 5, 7, 8)</h3>")
        for tgt, v in f["vision"].items():
            t = v["tables"]
            js["vision"][tgt] = {"source": v["source"], **t}
            t5, t7, t8 = t["table5"], t["table7"], t["table8"]
            doc.add(f'<p class="note">Target <b>{html.escape(tgt)}</b>; {t["frames"]} frames '
                    f'({t["n_in"]} with the target in the FOV). Source: {html.escape(v["source"])}.</p>')
            doc.add("<p>Table 5 — performance parameters of the whole detection and tracking process</p>")
            doc.add(_table(["MD (%)", "FA (%)", "CD (%)", "WD (%)", "N_upd", "FA + WD (%)"],
                           [[t5[k] for k in ("MD", "FA", "CD", "WD", "N_upd", "FA_WD")]]))
            doc.add("<p>Table 7 — error in the estimated target position (truth − estimate, correct detections)</p>")
            doc.add(_table(["u mean (px)", "u std (px)", "v mean (px)", "v std (px)"],
                           [[t7[k] for k in ("err_u_mean_px", "err_u_std_px", "err_v_mean_px", "err_v_std_px")]]))
            i8, o8, a8, d8 = t8["inside_fov"], t8["outside_fov"], t8["all_frames"], t8["declared_out"]
            doc.add("<p>Table 8 — distribution of action (DET: the detector, reported apart from TM outside)</p>")
            doc.add(_table(
                ["target inside the FOV", "MD", "CD DET", "CD TM IN", "CD TM OUT", "CD MF", "WD DET", "WD TM IN",
                 "WD TM OUT", "WD MF"],
                [[f"{i8['n']} frames", i8["MD"], i8["CD_DET"], i8["CD_TM_IN"], i8["CD_TM_OUT"], i8["CD_MF"],
                  i8["WD_DET"], i8["WD_TM_IN"], i8["WD_TM_OUT"], i8["WD_MF"]]], left=1))
            doc.add(_table(["target outside the FOV", "CD", "FA DET", "FA TM IN", "FA TM OUT", "FA MF"],
                           [[f"{o8['n']} frames", o8["CD"], o8["FA_DET"], o8["FA_TM_IN"], o8["FA_TM_OUT"],
                             o8["FA_MF"]]], left=1))
            doc.add(_table(["declared frames", "DET", "TM IN", "TM OUT", "MF"],
                           [[f"{a8['n']} frames", a8["DET"], a8["TM_IN"], a8["TM_OUT"], a8["MF"]]], left=1))
            doc.add(_table(["target declared out", "MD", "CD"], [[f"{d8['n']} frames", d8["MD"], d8["CD"]]], left=1))
            if t.get("by_background"):
                doc.add("<p>By background (what lies behind the target in the labels; <i>absent</i>: the target "
                        "out of view or hidden) — percent of that row's frames</p>")
                doc.add(_table(["background", "frames", "CD (%)", "MD (%)", "FA (%)", "WD (%)"],
                               [[g, r["frames"], r["CD"], r["MD"], r["FA"], r["WD"]]
                                for g, r in t["by_background"].items()], left=1))
            doc.figure(name, f"fig16_accuracy_{tgt}", _fig16(v["fig16"], f"Fig. 16 — target detection accuracy, {tgt}",
                                                             TrackerParams().tau_pix),
                       "Figure 16 counterpart: truth − estimate of the declared target positions (CD green, "
                       "WD red).")
    sw = f["sweeps"]
    if sw:
        js["sweeps"] = sw
    if "tau_det" in sw:
        doc.figure(name, "fig13_tau_det", _fig_sweep(sw["tau_det"], "tau_det",
                                                     "Fig. 13 — CD, MD, FA+WD against τ_det (detection only)"),
                   "Figure 13 counterpart: every frame processed by the detector alone, W_v,det = 100 px, "
                   "τ_pix = 10 px.")
        doc.add(_table(["τ_det", "CD (%)", "MD (%)", "FA (%)", "WD (%)", "FA + WD (%)"],
                       [[r["value"], r["CD"], r["MD"], r["FA"], r["WD"], r["FA_WD"]] for r in sw["tau_det"]]))
    if "W_v_det" in sw:
        doc.figure(name, "fig14_W_v_det", _fig_sweep(sw["W_v_det"], "W_v_det",
                                                     "Fig. 14 — CD, MD, FA+WD against W_v,det"),
                   "Figure 14 counterpart.")
    if "tau_upd" in sw:
        doc.add("<p>Table 6 — effect of τ_upd</p>")
        doc.add(_table(["τ_upd", "MD (%)", "FA (%)", "CD (%)", "WD (%)", "N_upd", "FA + WD (%)"],
                       [[r["value"], r["MD"], r["FA"], r["CD"], r["WD"], r["N_upd"], r["FA_WD"]]
                        for r in sw["tau_upd"]]))


def _section_case(doc: _Doc, f: dict, case: str, js: dict) -> None:
    d = f["cases"][case]
    rows, series, stale = d["rows"], d["series"], set(map(tuple, d["stale"]))
    name = f["name"]
    cols = CHIEF_COLUMNS if case == "chief" else SON_COLUMNS
    js[case] = {"rows": rows, "stale": [list(k) for k in sorted(stale)]}
    if case == "chief":
        doc.add("<h3>Architecture 1 — chief/deputy attitude</h3>")
    else:
        doc.add("<h3>Architecture 2 — father/son position</h3>")
    doc.add('<p class="note">One row per (method, configuration): the numbers <code>coopnav compare --case '
            f'{case} --json</code> prints for this flight (errors counted from <code>converge_s</code> after the '
            'start). Red rows: inputs changed since they were computed (re-run <code>coopnav run</code>).</p>')
    doc.add(_table(["method", "config", *[h for _, h in cols]],
                   [[r.get("method"), r.get("config"), *[r.get(k) for k, _ in cols]] for r in rows], left=2,
                   classes=["stale" if (r.get("method"), r.get("config")) in stale else "" for r in rows]))
    if not series:
        return
    t0 = _case_t0(series)
    key = _primary(case, rows, series)
    conv = next((float(r.get("converge_s") or 0.0) for r in rows
                 if (r.get("method"), r.get("config")) == key), 0.0)
    if case == "chief":
        ref = ("ekf", "gnss-ins-mag") if ("ekf", "gnss-ins-mag") in series and key != ("ekf", "gnss-ins-mag") else None
        doc.figure(name, "chief_attitude_error", _fig_attitude(series, key, t0, ref, conv),
                   f"Heading, roll and pitch error with the filter's ±3σ ({key[0]}, {key[1]}); grey: the heading "
                   "of the GNSS/INS/magnetometer filter without LOS.")
        doc.figure(name, "chief_nees", _fig_nees(series, key, t0, "nees_att",
                                                 f"Attitude NEES ({key[0]}, {key[1]}) with the single-run 95 % "
                                                 "χ²(3) band"),
                   "Attitude NEES of one run; consistent when it stays mostly inside the band (mean ≈ 3).")
    else:
        doc.figure(name, "son_configs", _fig_son_configs(series, t0),
                   "The son's horizontal position error for every configuration (pure INS, pseudoranges only, "
                   "with the father LOS, full sky).")
        doc.figure(name, "son_position_error", _fig_son_ned(series, key, t0, conv),
                   f"North/east/down error with the filter's ±3σ ({key[0]}, {key[1]}).")
        doc.figure(name, "son_nees", _fig_nees(series, key, t0, "nees_pos",
                                               f"Position NEES ({key[0]}, {key[1]}) with the single-run 95 % "
                                               "χ²(3) band"),
                   "Position NEES of one run with its 95 % band.")
    doc.figure(name, f"{case}_ekf_vs_graph", _fig_methods(case, rows, series, key[1], t0),
               f"EKF vs factor graph (iSAM2 online, batch Levenberg–Marquardt) on {key[1]}: error over time and "
               "the RMSE of each method on the configurations run by more than one.")


def headline_rows(summary: Mapping) -> list[dict]:
    """The demo's headline: one row per (flight, case, method, config) with the case's figure of merit
    (chief: heading RMSE, son: position RMSE) and the NEES figures, from the report summary."""
    out = []
    for f in summary["flights"]:
        for case, fom in (("chief", "heading_rmse_deg"), ("son", "pos_rmse_m")):
            for r in f.get(case, {}).get("rows", []):
                out.append({"flight": f["name"], "case": case, "method": r.get("method"), "config": r.get("config"),
                            "figure": fom, "value": r.get(fom), "nees_mean": r.get("nees_mean"),
                            "nees_in_95_pct": r.get("nees_in_95_pct")})
    return out


def build_report(flights: Sequence[str | Path], out_dir: str | Path, *, title: str | None = None,
                 extra: Mapping | None = None) -> dict:
    """Write ``out_dir/report.html``, ``out_dir/summary.json`` and ``out_dir/figures/*.png``.

    Parameters
    ----------
    flights : sequence of path-like
        Processed flight folders (``coopnav run``).
    out_dir : path-like
    title : str, optional
    extra : mapping, optional
        Added to ``summary.json`` under ``"extra"`` (the demo's timings).

    Returns
    -------
    dict
        The content of ``summary.json``: ``title, generated_utc, coopnav_version, flights`` (one
        dict per flight: ``name, dir, scenario, seed, duration_s, images, stats, vision, sweeps,
        chief, son``), ``figures`` (``flight, name, file, caption``), ``headline``, ``html``.
    """
    import coopnav
    from coopnav.io.csvio import atomic_write_bytes
    from coopnav.pipeline.run import jsonable, write_json

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    flights = [Path(f) for f in flights]
    if not flights:
        raise ValueError("flights: at least one flight folder")
    title = title or ("coopnav report — " + ", ".join(f.name for f in flights))
    doc = _Doc(out_dir)
    summ: dict = {"title": title, "generated_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                  "coopnav_version": coopnav.__version__, "flights": []}
    names: set[str] = set()
    body = _Doc(out_dir)
    toc = []
    for fd in flights:
        f = collect_flight(fd)
        base, k = f["name"], 2
        while f["name"] in names:
            f["name"] = f"{base}-{k}"
            k += 1
        names.add(f["name"])
        if not f["cases"] and not f["vision"] and f["stats"] is None:
            raise ValueError(f"{fd}: nothing to report (run `coopnav run {fd} --case chief|son` first)")
        js = {"name": f["name"], "dir": f["dir"], "scenario": f["scenario"], "seed": f["seed"],
              "duration_s": f["duration_s"], "images": f["images"]}
        anchor = html.escape(f["name"])
        toc.append(f'<li><a href="#{anchor}">{anchor}</a> — scenario {html.escape(str(f["scenario"]))}, '
                   f'seed {f["seed"]}, {format_cell(f["duration_s"])} s</li>')
        body.add(f'<h2 id="{anchor}">Flight {anchor}</h2>')
        body.add(f'<p class="note">Folder <code>{html.escape(f["dir"])}</code>; scenario '
                 f'{html.escape(str(f["scenario"]))}, seed {f["seed"]}, {format_cell(f["duration_s"])} s, '
                 f'{"rendered frames" if f["images"] else "geometry only (no frames: LOS from the labels)"}.</p>')
        _section_vision(body, f, js)
        for case in ("chief", "son"):
            if case in f["cases"]:
                _section_case(body, f, case, js)
        summ["flights"].append(js)
    doc.figures = body.figures
    summ["figures"] = body.figures
    summ["headline"] = headline_rows(summ)
    if extra:
        summ["extra"] = dict(extra)
    head_rows = [[h["flight"], h["case"], h["method"], h["config"], h["figure"], h["value"], h["nees_mean"],
                  h["nees_in_95_pct"]] for h in summ["headline"]]
    doc.add("<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
            f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>")
    doc.add(f"<h1>{html.escape(title)}</h1>")
    doc.add(f'<p class="note">Generated {summ["generated_utc"]} by coopnav {coopnav.__version__}. '
            f'{len(body.figures)} figures. Every number is also in <code>summary.json</code>.</p>')
    doc.add("<ul>" + "".join(toc) + "</ul>")
    if head_rows:
        doc.add("<h2>Headline</h2>")
        doc.add(_table(["flight", "case", "method", "config", "figure", "value", "NEES mean", "NEES in 95 % (%)"],
                       head_rows, left=5))
    doc.parts += body.parts
    # counts the decoded figures (for a headless browser check); the report needs no script to show
    doc.add("<script>window.addEventListener('load',function(){var im=document.querySelectorAll('img.fig'),n=0;"
            "for(var i=0;i<im.length;i++){if(im[i].complete&&im[i].naturalWidth>0)n++;}"
            "document.body.setAttribute('data-figures',im.length);"
            "document.body.setAttribute('data-figures-loaded',n);});</script>")
    doc.add("</body></html>")
    html_path = atomic_write_bytes(out_dir / "report.html", "\n".join(doc.parts).encode("utf-8"))
    summ["html"] = str(html_path)
    summ = jsonable(summ)
    write_json(out_dir / "summary.json", summ)
    return summ


def report_flight(flight_dir: str | Path, out_dir: str | Path | None = None) -> dict:
    """``coopnav report FLIGHT``: :func:`build_report` of one flight into ``FLIGHT/results``
    (or ``out_dir``)."""
    flight_dir = Path(flight_dir)
    return build_report([flight_dir], out_dir if out_dir is not None else flight_dir / "results")
