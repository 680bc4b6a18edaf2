"""``coopnav run``: frames → vision → LOS → filters → errors on one flight, resumable.

:func:`run_pipeline` runs, for one estimation case (``chief`` or ``son``), these *stages*:

1. **vision** — the front-end (:func:`coopnav.pipeline.track.run_tracker`) on the flight's
   rendered frames: ``results/track.csv`` (the LOS of every frame) and ``results/track.json``
   (the metrics ``coopnav track --json`` prints). Only for a flight with images whose LOS
   source is ``vision``.
2. **sweep_<param>** (on request) — :func:`coopnav.pipeline.sweep.run_sweep`, e.g. the
   τ_det sweep of the paper's Figure 13: ``results/sweep_<param>.csv|png|json``.
3. **<case>_<method>_<config>** — one per (method, configuration): the filter on the LOS and
   the other measurements, its errors against the ground truth. Outputs
   ``results/<stem>.csv`` (estimates and 1σ, the file ``coopnav compare`` writes),
   ``results/<stem>.summary.json`` (the row ``coopnav compare --json`` prints, computed by the
   same functions) and ``results/<stem>.series.npz`` (error time series for the report).

Every file is written atomically (:func:`coopnav.io.csvio.atomic_write_bytes`: a crash leaves
the old file or none, never half of one).

When a stage is done
--------------------
A stage is *done* when its manifest ``results/manifest/<stage>.json`` exists, its ``key``
equals the key of the current inputs, and every output it lists exists with the SHA-256 the
manifest recorded. The manifest is written last, after all outputs, so an interrupted stage
has no manifest and runs again. The key is the SHA-256 of

- the inputs' hashes: the flight's dataset files (``flight.yaml`` and the vehicle,
  ``relative/``, ``links/`` and ``labels/`` folders; the camera frames only for the vision and
  sweep stages), ``results/track.csv`` for a stage that uses the vision LOS, the template
  database for the vision stages;
- the parameters: case, method, configuration, the options (LOS source, seed, convergence
  time …), the tracker parameters;
- the code: the SHA-256 of the ``vision``, ``filters`` and ``coopnav`` sources that compute
  results (not the CLI, report, demo or Monte Carlo modules), so results re-run after a
  change of the algorithms.

So re-running skips what is done, a changed input (a re-simulated flight, a new
``track.csv``) re-runs exactly the stages that depend on it, and ``force=True`` re-runs all.

A ``results/track.csv`` the pipeline did not write (no manifest, or a hash other than the one
the manifest recorded: ``coopnav track`` with other ``--set`` values, or the output of another
tracker for a real flight) is *external*: it is used as it is and never overwritten (except
with ``force``); the stages that read it re-run when it changes.

Numbers: each estimation row is ``{"method", "config", **run.summary, "results_csv"}`` of the
case's own run function with the configuration built by the case's own option mapping — what
``coopnav compare`` does — so the rows equal ``coopnav compare --json``'s, but for the
wall-clock keys (:data:`TIMING_KEYS`) and the path (:data:`PATH_KEYS`), see
:func:`comparable`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
import re
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "CASES",
    "GRAPH_METHODS",
    "PATH_KEYS",
    "TIMING_KEYS",
    "MANIFEST_VERSION",
    "available_methods",
    "case_configs",
    "code_digest",
    "comparable",
    "flight_digest",
    "jsonable",
    "read_series",
    "read_summary",
    "run_pipeline",
    "stage_state",
    "stage_stem",
    "uses_vision_los",
    "write_json",
]

#: the estimation cases of ``coopnav run``
CASES = ("chief", "son")
#: the factor-graph methods (module :mod:`coopnav.estimation.graph`)
GRAPH_METHODS = ("isam2", "batch")
#: wall-clock figures of a row: they differ from one run to the next
TIMING_KEYS = ("runtime_s", "realtime_factor", "cpu_s", "load_s")
#: keys holding file paths (depend on how the flight folder was named)
PATH_KEYS = ("results_csv",)
#: version of the manifest layout (a change re-runs everything)
MANIFEST_VERSION = 1

_NESTED_TIMING = re.compile(r"^t_.*_s$")
# sources that do not compute results: editing them must not invalidate results
_CODE_EXCLUDE = ("coopnav/cli.py", "coopnav/demo.py", "coopnav/report.py", "coopnav/montecarlo.py",
                 "coopnav/inspect.py", "coopnav/commands/", "coopnav/pipeline/run.py")


# ------------------------------------------------------------------------------ JSON helpers
def jsonable(o: Any) -> Any:
    """A JSON-ready copy: numpy scalars/arrays → Python, Path → str, NaN/inf → None."""
    if isinstance(o, Mapping):
        return {str(k): jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return jsonable(o.tolist())
    if isinstance(o, (np.bool_, bool)):
        return bool(o)
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, (float, np.floating)):
        f = float(o)
        return f if math.isfinite(f) else None
    if isinstance(o, Path):
        return str(o)
    return o


def write_json(path: str | Path, obj: Any) -> Path:
    """Write ``obj`` as indented JSON, atomically (:func:`jsonable` first)."""
    from coopnav.io.csvio import atomic_write_bytes

    return atomic_write_bytes(path, (json.dumps(jsonable(obj), indent=1) + "\n").encode("utf-8"))


def comparable(row: Mapping) -> dict:
    """A row without its wall-clock figures and paths, for equality checks.

    Drops :data:`TIMING_KEYS` and :data:`PATH_KEYS` at the top level and the ``t_*_s`` timers
    of nested dicts (the graph's solver statistics); NaN becomes None (JSON's null), as in
    ``coopnav compare --json``.
    """

    def strip(d, top):
        if isinstance(d, Mapping):
            out = {}
            for k, v in d.items():
                if top and (k in TIMING_KEYS or k in PATH_KEYS):
                    continue
                if not top and isinstance(k, str) and _NESTED_TIMING.match(k):
                    continue
                out[k] = strip(v, False)
            return out
        if isinstance(d, list):
            return [strip(v, False) for v in d]
        return d

    return strip(jsonable(dict(row)), True)


# ---------------------------------------------------------------------------------- hashing
_HASH_CACHE: dict[tuple, str] = {}


def _file_sha(path: Path) -> str:
    st = path.stat()
    key = (str(path.resolve()), st.st_size, st.st_mtime_ns)
    h = _HASH_CACHE.get(key)
    if h is None:
        d = hashlib.sha256()
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                d.update(block)
        h = d.hexdigest()
        _HASH_CACHE[key] = h
    return h


def _is_frame(rel: str) -> bool:
    """A rendered camera frame (``<vehicle>/cam<k>/data/<t_ns>.png``)."""
    parts = rel.split("/")
    return len(parts) == 4 and parts[1].startswith("cam") and parts[2] == "data"


def flight_digest(flight_dir: str | Path, frames: bool = False) -> str:
    """SHA-256 over the flight's dataset files (path and content of each).

    Parameters
    ----------
    flight_dir : path-like
    frames : bool
        Include the rendered camera frames (the vision stages read them; the filters do not).

    Returns
    -------
    str
        Hex digest. Covers ``flight.yaml`` and the folders of the dataset format (each vehicle,
        ``relative/``, ``links/``, ``labels/``); ``results/`` and anything else is not an input.
    """
    from coopnav.io import Flight

    root = Path(flight_dir)
    flight = Flight.open(root)
    tops = [*flight.vehicles, "relative", "links", "labels"]
    d = hashlib.sha256()
    d.update(b"flight.yaml\0" + _file_sha(root / "flight.yaml").encode())
    for top in tops:
        base = root / top
        if not base.is_dir():
            continue
        for p in sorted(base.rglob("*")):
            if not p.is_file() or p.name.startswith("."):
                continue
            rel = p.relative_to(root).as_posix()
            if not frames and _is_frame(rel):
                continue
            d.update(rel.encode() + b"\0" + _file_sha(p).encode() + b"\n")
    return d.hexdigest()


_CODE_DIGEST: str | None = None


def code_digest() -> str:
    """SHA-256 of the sources that compute results (``vision``, ``filters``, ``coopnav`` less
    the CLI, report, demo and Monte Carlo modules), computed once per process."""
    global _CODE_DIGEST
    if _CODE_DIGEST is None:
        import coopnav
        import filters
        import vision

        d = hashlib.sha256()
        for pkg in (vision, filters, coopnav):
            base = Path(pkg.__file__).resolve().parent
            for p in sorted(base.rglob("*.py")):
                rel = f"{base.name}/{p.relative_to(base).as_posix()}"
                if any(rel == x or (x.endswith("/") and rel.startswith(x)) for x in _CODE_EXCLUDE):
                    continue
                d.update(rel.encode() + b"\0" + _file_sha(p).encode() + b"\n")
        _CODE_DIGEST = d.hexdigest()
    return _CODE_DIGEST


def _template_digest(templates) -> str | None:
    if templates is not None and not isinstance(templates, (str, Path)):
        return None  # a database object or callable: not hashable, the stage always runs
    from coopnav.paths import data_path

    folder = Path(templates) if templates is not None else data_path("templates")
    if folder.name == "index.yaml":
        folder = folder.parent
    d = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file() and "__pycache__" not in p.parts:
            d.update(p.relative_to(folder).as_posix().encode() + b"\0" + _file_sha(p).encode() + b"\n")
    return d.hexdigest()


# --------------------------------------------------------------------------------- manifests
def stage_stem(case: str, method: str, config: str) -> str:
    """File stem of an estimation stage: ``<case>_<method>_<config>`` (as ``coopnav compare``)."""
    return f"{case}_{method}_{config}"


def _manifest_path(results: Path, stage: str) -> Path:
    return results / "manifest" / f"{stage}.json"


def _key(inputs: Mapping, params: Mapping) -> str:
    blob = json.dumps({"v": MANIFEST_VERSION, "inputs": jsonable(inputs), "params": jsonable(params),
                       "code": code_digest()}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def _read_manifest(results: Path, stage: str) -> dict | None:
    p = _manifest_path(results, stage)
    try:
        m = json.loads(p.read_text())
    except (OSError, ValueError):
        return None
    return m if isinstance(m, dict) else None


def _outputs_intact(results: Path, manifest: Mapping) -> bool:
    outs = manifest.get("outputs")
    if not isinstance(outs, Mapping) or not outs:
        return False
    for name, sha in outs.items():
        p = results / name
        if not p.is_file() or _file_sha(p) != sha:
            return False
    return True


def _write_manifest(results: Path, stage: str, key: str, inputs: Mapping, params: Mapping,
                    outputs: Iterable[str], wall_s: float) -> Path:
    outs = {name: _file_sha(results / name) for name in outputs}
    return write_json(_manifest_path(results, stage), {
        "stage": stage, "manifest_version": MANIFEST_VERSION, "key": key, "inputs": inputs,
        "params": params, "code": code_digest(), "outputs": outs, "wall_s": wall_s,
        "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    })


# ------------------------------------------------------------------------------- case helpers
def _case_module(case: str):
    from coopnav.estimation import load_case

    if case not in CASES:
        raise ValueError(f"--case: expected one of {list(CASES)}, got {case!r}")
    return load_case(case)


def available_methods(case: str) -> tuple[str, ...]:
    """Methods ``coopnav run`` accepts for a case: the case's own (``METHODS``) and the graph's."""
    mod = _case_module(case)
    out = list(mod.METHODS)
    try:
        from coopnav.estimation import graph

        out += [m for m in graph.METHODS if m not in out]
    except ImportError:  # pragma: no cover - gtsam is a hard dependency
        pass
    return tuple(out)


def case_configs(case: str) -> tuple[str, ...]:
    """The case's configuration names (``CONFIGS`` order, the rows of ``coopnav compare``)."""
    return tuple(_case_module(case).CONFIGS)


def _los_source(flight, opts: Mapping) -> str:
    los = opts.get("los")
    if los in (None, "auto"):
        return "vision" if flight.meta.images else "truth"
    return str(los)


def uses_vision_los(case: str, config: str, flight, opts: Mapping) -> bool:
    """Whether a (case, config) reads ``results/track.csv``."""
    if _los_source(flight, opts) != "vision":
        return False
    if case == "chief":
        from coopnav.estimation import chief as ch

        return ch.CONFIGS[config].get("los_source") != "none"
    from coopnav.estimation import son as sn

    return bool(sn.parse_config(config)["los"])


def _run_estimation(case: str, flight, method: str, config: str, opts: Mapping, twin_dir: Path):
    """The run of one (method, config), built exactly as ``coopnav compare`` builds it."""
    from coopnav.estimation import graph as gr

    o = dict(opts)
    if case == "chief":
        from coopnav.estimation import chief as ch

        o.pop("relpos", None)
        cfg = ch.config_from_options(config, o, flight)
        if method in GRAPH_METHODS:
            return gr.run_chief(flight, cfg, method, gr._graph_config(o))
        return ch.run_chief(flight, cfg)
    from coopnav.estimation import son as sn

    if method in GRAPH_METHODS:
        return gr._son_named(flight, config, o, method, gr._graph_config(o), twin_dir=twin_dir)
    return sn._run_named(flight, config, o, tracks=None, twin_dir=twin_dir)


def _euler_sigma(q_nb: np.ndarray, P_att: np.ndarray) -> np.ndarray:
    """1σ of roll, pitch, yaw (M, 3), rad, from the covariance of ``δθ_n`` (``C_true =
    exp(δθ_n) Ĉ``) through the Jacobian of the 3-2-1 angles (central differences)."""
    from filters import so3

    C = so3.quat_to_dcm(q_nb)
    h = 1e-6
    J = np.empty((C.shape[0], 3, 3))
    for k in range(3):
        d = np.zeros(3)
        d[k] = h
        ep = so3.dcm_to_euler(so3.exp(d) @ C)
        em = so3.dcm_to_euler(so3.exp(-d) @ C)
        J[:, :, k] = (np.remainder(ep - em + np.pi, 2 * np.pi) - np.pi) / (2 * h)
    S = np.einsum("nij,njk,nlk->nil", J, P_att, J)
    return np.sqrt(np.maximum(np.diagonal(S, axis1=1, axis2=2), 0.0))


def _series(case: str, run) -> dict[str, np.ndarray] | None:
    """Error time series of a run for the report (None without ground truth)."""
    est, lay = run.estimates, run.layout
    P_pos = est.P[:, lay.p, lay.p]
    sig_pos = np.sqrt(np.diagonal(P_pos, axis1=1, axis2=2))
    if case == "chief":
        s = run.metrics.get("series")
        if s is None:
            return None
        sig_eul = _euler_sigma(est.q_nb, est.P[:, lay.att, lay.att])
        return {"t": s["t"], "err_euler": s["err_euler"], "sigma_euler": sig_eul,
                "sigma_att": s["sigma_att"], "nees_att": s["nees_att"], "nees_pos": s["nees_pos"],
                "e_pos": s["e_pos"], "sigma_pos": sig_pos}
    s = run.series
    if s is None:
        return None
    return {"t": s["t"], "e_pos": s["e_pos"], "sigma_pos": s["sigma_pos"], "nees_pos": s["nees_pos"]}


def _npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez_compressed(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    return buf.getvalue()


def read_series(flight_dir: str | Path, stem: str) -> dict[str, np.ndarray] | None:
    """``results/<stem>.series.npz`` as a dict of arrays (None if absent)."""
    p = Path(flight_dir) / "results" / f"{stem}.series.npz"
    if not p.is_file():
        return None
    with np.load(p) as z:
        return {k: z[k] for k in z.files}


def read_summary(flight_dir: str | Path, stem: str) -> dict | None:
    """``results/<stem>.summary.json`` (the ``coopnav compare`` row), or None if absent."""
    p = Path(flight_dir) / "results" / f"{stem}.summary.json"
    if not p.is_file():
        return None
    return json.loads(p.read_text())


# ------------------------------------------------------------------------------- stage specs
@dataclasses.dataclass
class _Stage:
    name: str
    kind: str  # "vision" | "sweep" | "estimate"
    inputs: dict
    params: dict
    run: Callable[[_Stage], list[str]]  # returns the output file names (relative to results/)
    status: str = "pending"
    reason: str = ""
    wall_s: float = 0.0
    row: dict | None = None
    extra: dict = dataclasses.field(default_factory=dict)


def _has_frames(flight) -> bool:
    if not flight.meta.images:
        return False
    for v in flight.meta.vehicles:
        if v.targets and "cam0" in v.sensors:
            t = flight.frame_times(v.name)
            return len(t) > 0 and flight.frame_path(v.name, int(t[0])).is_file()
    return False


def stage_state(flight_dir: str | Path, stage: str, inputs: Mapping, params: Mapping) -> str:
    """``"done"``, ``"stale"`` (outputs from other inputs, or tampered) or ``"missing"``."""
    results = Path(flight_dir) / "results"
    m = _read_manifest(results, stage)
    if m is None:
        return "missing"
    if m.get("key") != _key(inputs, params) or not _outputs_intact(results, m):
        return "stale"
    return "done"


def run_pipeline(flight_dir: str | Path, case: str, methods: Sequence[str] | None = None,
                 configs: Sequence[str] | None = None, *, options: Mapping[str, Any] | None = None,
                 force: bool = False, sweeps: Sequence[str] = (), tracker_params=None, templates=None,
                 progress: bool = True, log: Callable[[str], None] | None = None) -> dict:
    """Run the stages of one case on a flight, skipping those that are done.

    Parameters
    ----------
    flight_dir : path-like
        A flight folder (simulated or converted from real logs).
    case : {"chief", "son"}
    methods : sequence of str, optional
        Default: the case's ``METHODS`` (as ``coopnav compare``); the graph methods ``isam2``
        and ``batch`` are accepted too.
    configs : sequence of str, optional
        Default: every configuration of the case.
    options : mapping, optional
        The case's options as ``coopnav compare`` takes them (``los``, ``seed``,
        ``converge_s``, ``output_rate``, ``engine`` and the case's own, e.g. ``no_mag``;
        the graph's ``keyframes``, ``max_gap_s``, ``robust``).
    force : bool
        Re-run every stage.
    sweeps : sequence of str
        Vision sweeps to run (``"tau_det=0.70:0.90:0.02"``, :func:`coopnav.pipeline.sweep.
        parse_sweep`), detection mode; need a flight with frames.
    tracker_params : vision.params.TrackerParams, optional
        Front-end parameters (default: the paper's).
    templates : path-like, optional
        Template database (default: the shipped one).
    progress : bool
        One tqdm bar on stderr over the stages.
    log : callable, optional
        Receives one line per stage (``"chief_ekf_los-cdgps: ran in 1.6 s"``).

    Returns
    -------
    dict
        ``flight`` (str), ``case``, ``stages`` (list of ``{name, kind, status, reason,
        wall_s}`` with status ``ran``, ``skipped`` (done before), ``external`` (a track.csv the
        pipeline did not write) or ``not_needed``), ``rows`` (the ``coopnav compare`` rows of
        the estimation stages, in methods × configs order), ``vision`` (the front-end metrics
        or None), ``wall_s``.

    Raises
    ------
    ValueError
        Unknown case, method or configuration; a sweep on a flight without frames; the errors
        of the flight readers (naming file, line and field).
    """
    from coopnav.io import Flight

    t_start = time.perf_counter()
    flight_dir = Path(flight_dir)
    flight = Flight.open(flight_dir)
    results = flight_dir / "results"
    opts = dict(options or {})
    mod = _case_module(case)
    avail = available_methods(case)
    methods = list(methods) if methods else list(mod.METHODS)
    for m in methods:
        if m not in avail:
            raise ValueError(f"--methods: case {case!r} has methods {list(avail)}, got {m!r}")
    configs = list(configs) if configs else list(mod.CONFIGS)
    for c in configs:
        if c not in mod.CONFIGS:
            raise ValueError(f"--configs: case {case!r} has configurations {list(mod.CONFIGS)}, got {c!r}")
    from vision.params import TrackerParams

    tparams = tracker_params if tracker_params is not None else TrackerParams()
    frames_here = _has_frames(flight)
    los_vision = _los_source(flight, opts) == "vision"
    need_vision = los_vision and any(uses_vision_los(case, c, flight, opts) for c in configs)
    if sweeps and not frames_here:
        raise ValueError(f"--sweep: {flight_dir} has no rendered frames")
    say = log or (lambda s: None)

    digest_data = flight_digest(flight_dir, frames=False)
    digest_frames = flight_digest(flight_dir, frames=True) if frames_here else None
    track_csv = results / "track.csv"
    stages: list[_Stage] = []
    vision_metrics: dict | None = None
    tdig = _template_digest(templates) if frames_here else None

    # ---- vision
    vis_inputs = {"flight": digest_frames, "templates": tdig}
    vis_params = {"tracker": tparams.to_dict()}

    def do_vision(st: _Stage) -> list[str]:
        nonlocal vision_metrics
        from coopnav.pipeline.track import run_tracker

        _, metrics = run_tracker(flight_dir, tparams, templates=templates, out=track_csv, progress=False)
        metrics = {k: v for k, v in metrics.items() if k != "track_csv"}
        write_json(results / "track.json", metrics)
        vision_metrics = jsonable(metrics)
        return ["track.csv", "track.json"]

    if need_vision:
        st = _Stage("vision", "vision", vis_inputs, vis_params, do_vision)
        if not frames_here:
            if not track_csv.is_file():
                raise ValueError(f"{flight_dir}: LOS source 'vision' needs results/track.csv or rendered frames")
            st.status, st.reason = "external", "no frames: results/track.csv is an input"
        stages.append(st)
    for spec in sweeps:
        from coopnav.pipeline.sweep import parse_sweep

        pname, values = parse_sweep(spec)

        def do_sweep(st: _Stage, spec=spec, pname=pname) -> list[str]:
            from coopnav.pipeline.sweep import run_sweep

            res = run_sweep(flight_dir, spec, tparams, templates=templates, mode="detection", out_dir=results)
            write_json(results / f"sweep_{pname}.json", res)
            return [f"sweep_{pname}.csv", f"sweep_{pname}.png", f"sweep_{pname}.json"]

        stages.append(_Stage(f"sweep_{pname}", "sweep", vis_inputs,
                             {"tracker": tparams.to_dict(), "param": pname, "values": values, "mode": "detection"},
                             do_sweep))

    # ---- estimation
    twin: dict[str, Path] = {}

    def twin_dir() -> Path:
        if "dir" not in twin:
            twin["dir"] = Path(tempfile.mkdtemp(prefix="coopnav-run-"))
        return twin["dir"]

    est_stages: list[_Stage] = []
    for method in methods:
        for config in configs:
            stem = stage_stem(case, method, config)
            vis = uses_vision_los(case, config, flight, opts)
            inputs = {"flight": digest_data, "track_csv": None}  # track.csv hashed when the stage runs
            params = {"case": case, "method": method, "config": config, "options": opts, "los_vision": vis}

            def do_est(st: _Stage, method=method, config=config, stem=stem) -> list[str]:
                from coopnav.estimation.common import write_results_csv

                run = _run_estimation(case, flight, method, config, opts, twin_dir())
                path = write_results_csv(results / f"{stem}.csv", run.t_ns, run.estimates, run.layout)
                row = {"method": method, "config": config, **run.summary, "results_csv": str(path)}
                st.row = jsonable(row)
                write_json(results / f"{stem}.summary.json", row)
                outs = [f"{stem}.csv", f"{stem}.summary.json"]
                ser = _series(case, run)
                if ser is not None:
                    from coopnav.io.csvio import atomic_write_bytes

                    atomic_write_bytes(results / f"{stem}.series.npz", _npz_bytes(ser))
                    outs.append(f"{stem}.series.npz")
                return outs

            st = _Stage(stem, "estimate", inputs, params, do_est)
            st.extra["vision"] = vis
            est_stages.append(st)
    stages += est_stages

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(stages), desc=f"run {flight_dir.name} ({case})", unit="stage", file=sys.stderr,
                   leave=True, dynamic_ncols=True)
    try:
        for st in stages:
            if bar is not None:
                bar.set_postfix_str(st.name)
            if st.kind == "estimate" and st.extra.get("vision"):
                if not track_csv.is_file():
                    raise ValueError(f"{track_csv}: missing (the vision stage did not produce it)")
                st.inputs["track_csv"] = _file_sha(track_csv)
            if st.status == "external":
                pass
            elif st.kind == "vision" and not force and track_csv.is_file():
                m = _read_manifest(results, "vision")
                recorded = (m or {}).get("outputs", {}).get("track.csv")
                if m is None or recorded != _file_sha(track_csv):
                    st.status, st.reason = "external", "results/track.csv not written by coopnav run: used as is"
                elif m.get("key") == _key(st.inputs, st.params) and _outputs_intact(results, m):
                    st.status, st.reason = "skipped", "done"
            elif not force:
                state = stage_state(flight_dir, st.name, st.inputs, st.params)
                if state == "done":
                    st.status, st.reason = "skipped", "done"
                else:
                    st.reason = "inputs or code changed" if state == "stale" else "not run yet"
            if st.status == "pending":
                st.reason = st.reason or ("forced" if force else "not run yet")
                t0 = time.perf_counter()
                outs = st.run(st)
                st.wall_s = time.perf_counter() - t0
                _write_manifest(results, st.name, _key(st.inputs, st.params), st.inputs, st.params, outs, st.wall_s)
                st.status = "ran"
            if st.kind == "estimate" and st.row is None:
                st.row = read_summary(flight_dir, st.name)
            say(f"{st.name}: {st.status}" + (f" in {st.wall_s:.1f} s" if st.status == "ran" else f" ({st.reason})"))
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
        if "dir" in twin:
            shutil.rmtree(twin["dir"], ignore_errors=True)
    if vision_metrics is None and (results / "track.json").is_file():
        vision_metrics = json.loads((results / "track.json").read_text())
    return {
        "flight": str(flight_dir),
        "case": case,
        "stages": [{"name": s.name, "kind": s.kind, "status": s.status, "reason": s.reason,
                    "wall_s": s.wall_s} for s in stages],
        "rows": [s.row for s in est_stages],
        "vision": vision_metrics,
        "wall_s": time.perf_counter() - t_start,
    }
