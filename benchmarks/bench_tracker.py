"""Vision front-end vs OpenCV's single-object trackers (MIL, KCF, CSRT), same frames, same start.

For every sequence, in one run:

* **ours** — the navigation-aided front-end (``coopnav.pipeline.track.run_tracker`` on a
  simulated flight, ``coopnav.pipeline.realseq.run_sequence`` on real footage, with hints
  simulated from the truth there); on a simulated flight also **ours_noreg**, the same
  without the background registration (``tr_register=false``, ``vision.registration``), so
  that its cost and gain are measured in the same run;
* **MIL** — ``cv2.TrackerMIL`` (in opencv-python-headless);
* **KCF**, **CSRT** — in opencv-contrib-python-headless, which conflicts with the plain package,
  so they run in a separate virtual environment, ``benchmarks/.venv-contrib`` (created on
  first use with ``pip install opencv-contrib-python-headless numpy``; never a runtime
  dependency of coopnav). MIL runs there too, so the three peers share one process and one
  OpenCV build.

All trackers see the same decoded grey frames (converted to BGR for the peers), start from the
same box (the first frame's ground truth on a real sequence; on a simulated flight the label
box of the first frame where the target is visible) and are scored on the frames after the
start with the paper's metrics (``vision.metrics``: CD / MD / FA / WD with τ_pix = 10 px on the
box centre; a peer that reports no box declares "absent"). Pixel error: truth − estimate over
the correct detections (mean, std per axis, and the RMS of the 2-D error). ms/frame: tracker
time only (decoding excluded), OpenCV on one thread for everyone, as process CPU time
(``time.process_time``), so that other jobs on a shared machine stay out of the comparison.

Sequences: simulated flights (``--flights DIR ...``; by default ft1/ft2/ft3 simulated here
with seeds 7001/7002/7003, not the presets', 200 s each, into ``benchmarks/out/flights``) and
the real thermal-infrared sequences of ``../shared/data/antiuav-ir`` (skipped with a note when
the folder is absent; read in place, never copied). Templates: ``--templates DB``, else the
shipped ``data/templates``, else a development database built from flights simulated with
seeds 7101–7103 into ``benchmarks/out/templates``.

On a real sequence ours and the peers run in ``--rounds`` alternating rounds (default 3: ours,
peers, ours, peers, ...) and each tracker's ms/frame is the median of its rounds (every run is
kept in the JSON): the machine's load then weighs on both sides alike, and one slow run on a
shared machine moves neither side.
``--seeds N`` also runs ours with hint seeds 1…N−1 (the hint errors are random: CD range).

Usage::

    python benchmarks/bench_tracker.py [--flights DIR ...] [--templates DB] [--no-sim]
        [--no-real] [--duration S] [--rounds R] [--seeds N]

Prints a table and writes ``benchmarks/out/bench_tracker.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
OUT = HERE / "out"
VENV = HERE / ".venv-contrib"
REAL = ROOT.parent / "shared" / "data" / "antiuav-ir"
PEERS = ("MIL", "KCF", "CSRT")


# ------------------------------------------------------------------ peer side (contrib venv)
def _peer_main(job_path: str) -> int:
    """Run the OpenCV trackers on a job (this runs inside .venv-contrib: cv2 + numpy only)."""
    import cv2

    cv2.setNumThreads(1)
    job = json.loads(Path(job_path).read_text())
    factories = {
        "MIL": lambda: cv2.TrackerMIL.create(),
        "KCF": lambda: cv2.TrackerKCF.create(),
        "CSRT": lambda: cv2.TrackerCSRT.create(),
    }

    def frames():
        if job.get("video"):
            cap = cv2.VideoCapture(job["video"])
            while True:
                ok, img = cap.read()
                if not ok:
                    break
                g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img
                yield g
            cap.release()
        else:
            for f in job["files"]:
                yield cv2.imread(f, cv2.IMREAD_GRAYSCALE)

    decoded = [cv2.cvtColor(g, cv2.COLOR_GRAY2BGR) if g is not None else None for g in frames()]
    start = int(job["start"])
    box0 = tuple(int(round(v)) for v in job["box"])
    out = {}
    for name in job["peers"]:
        trk = factories[name]()
        trk.init(decoded[start], box0)
        boxes, secs = [], 0.0
        for img in decoded[start + 1:]:
            if img is None:
                boxes.append(None)
                continue
            t0 = time.process_time()
            ok, b = trk.update(img)
            secs += time.process_time() - t0
            boxes.append([float(x) for x in b] if ok else None)
        n = max(len(decoded) - start - 1, 1)
        out[name] = {"boxes": boxes, "ms_per_frame": 1e3 * secs / n}
    Path(job["out"]).write_text(json.dumps({"opencv": cv2.__version__, "peers": out}))
    return 0


# ------------------------------------------------------------------ our side
def _ensure_venv() -> Path:
    py = VENV / "bin" / "python"
    if py.exists():
        chk = subprocess.run([str(py), "-c", "import cv2, numpy; cv2.TrackerCSRT.create()"],
                             capture_output=True)
        if chk.returncode == 0:
            return py
    print(f"creating {VENV} (opencv-contrib-python-headless, numpy) ...", file=sys.stderr)
    subprocess.run([sys.executable, "-m", "venv", str(VENV)], check=True)
    subprocess.run([str(py), "-m", "pip", "install", "--quiet", "opencv-contrib-python-headless",
                    "numpy"], check=True)
    return py


def _run_peers(py: Path, job: dict, tag: str) -> dict:
    OUT.mkdir(exist_ok=True)
    jp = OUT / f"peer_job_{tag}.json"
    op = OUT / f"peer_out_{tag}.json"
    job = dict(job, out=str(op), peers=list(PEERS))
    jp.write_text(json.dumps(job))
    subprocess.run([str(py), str(Path(__file__).resolve()), "--peer", str(jp)], check=True)
    res = json.loads(op.read_text())
    jp.unlink()
    op.unlink()
    return res


def _score(declared, u, v, in_fov, ut, vt, ms: float) -> dict:
    import numpy as np

    from vision.metrics import evaluate_arrays

    declared = np.asarray(declared, bool)
    meth = np.where(declared, "TM_IN", "NONE")
    m = evaluate_arrays(declared, meth, np.asarray(u, float), np.asarray(v, float),
                        np.asarray(in_fov, bool), np.asarray(ut, float), np.asarray(vt, float))
    cls = np.array(m.classes)
    ok = (cls == "CD") & np.asarray(in_fov, bool) & declared
    e = np.hypot(np.asarray(ut) - np.asarray(u), np.asarray(vt) - np.asarray(v))[ok]
    return {"CD": m.CD, "MD": m.MD, "FA": m.FA, "WD": m.WD, "FA_WD": m.FA_WD,
            "err_u_mean_px": m.err_u_mean_px, "err_u_std_px": m.err_u_std_px,
            "err_v_mean_px": m.err_v_mean_px, "err_v_std_px": m.err_v_std_px,
            "err_rms_px": float(np.sqrt(np.mean(e**2))) if e.size else float("nan"),
            "ms_per_frame": ms, "frames": m.frames}


def _peer_scores(peer_res: dict, in_fov, ut, vt) -> dict:
    import numpy as np

    out = {}
    for name, r in peer_res["peers"].items():
        boxes = r["boxes"]
        dec = np.array([b is not None for b in boxes])
        u = np.array([b[0] + b[2] / 2 - 0.5 if b is not None else np.nan for b in boxes])
        v = np.array([b[1] + b[3] / 2 - 0.5 if b is not None else np.nan for b in boxes])
        n = len(boxes)
        out[name] = _score(dec, u, v, in_fov[:n], ut[:n], vt[:n], r["ms_per_frame"])
    return out


def _templates(arg: str | None) -> str:
    from coopnav.paths import data_path

    if arg:
        return arg
    if (data_path("templates") / "index.yaml").exists():
        return str(data_path("templates"))
    db = OUT / "templates"
    if (db / "index.yaml").exists():
        return str(db)
    from coopnav.templates import build_template_database

    dirs = [_cached_flight(OUT / "flights" / f"tpl_{preset}_{seed}", preset, seed)
            for preset, seed in (("ft1", 7101), ("ft2", 7102), ("ft3", 7103))]
    build_template_database(dirs, db, forbid_seeds=(1001, 2002, 3003))
    return str(db)


def _sim_key(preset: str, seed: int, duration_s: float | None) -> str:
    """What a cached benchmark flight was simulated from: the preset file, the simulator's
    code, the seed and the duration (a flight simulated before a change of either is stale)."""
    import hashlib

    from coopnav.paths import data_path

    h = hashlib.sha256(f"{preset}|{seed}|{duration_s}".encode())
    h.update((data_path("scenarios") / f"{preset}.yaml").read_bytes())
    for f in sorted((HERE.parent / "coopnav" / "sim").rglob("*.py")):  # renderer, GNSS too
        h.update(f.read_bytes())
    return h.hexdigest()


def _cached_flight(d: Path, preset: str, seed: int, duration_s: float | None = None) -> Path:
    """``d``, simulated again unless it holds this preset/seed/duration from today's code."""
    from coopnav.sim.simulate import simulate_flight

    key, stamp = _sim_key(preset, seed, duration_s), d / "bench_key.txt"
    if not ((d / "flight.yaml").exists() and stamp.exists() and stamp.read_text() == key):
        print(f"simulating {d.name} ...", file=sys.stderr)
        simulate_flight(preset, d, seed=seed, duration_s=duration_s, progress=False,
                        overwrite=True)
        stamp.write_text(key)
    return d


def _sim_flights(args) -> list[Path]:
    if args.flights:
        return [Path(f) for f in args.flights]
    return [_cached_flight(OUT / "flights" / f"{preset}_{seed}_{int(args.duration)}s", preset,
                           seed, args.duration)
            for preset, seed in (("ft1", 7001), ("ft2", 7002), ("ft3", 7003))]


def bench_flight(py: Path, flight: Path, templates: str) -> dict:
    import numpy as np

    from coopnav.io import Flight
    from coopnav.pipeline.track import load_inputs, run_tracker

    inputs = load_inputs(flight)
    name = inputs.targets[0]
    fov, ut, vt = inputs.in_fov[name], inputs.u_true[name], inputs.v_true[name]
    fl = Flight.open(flight)
    lab = fl.labels(inputs.tracker)
    sel = np.asarray(lab["target"]) == name
    box = np.stack([lab["box_u0"], lab["box_v0"], lab["box_u1"], lab["box_v1"]], -1)[sel]
    start = int(np.flatnonzero(fov & np.all(np.isfinite(box), axis=1))[0])
    u0, v0, u1, v1 = box[start]
    # Label boxes are pixel edges; OpenCV boxes are (x, y, w, h) of whole pixels.
    start_box = (u0 + 0.5, v0 + 0.5, u1 - u0, v1 - v0)
    files = [str(fl.frame_path(inputs.tracker, int(t))) for t in inputs.t_ns]
    from vision.params import TrackerParams

    sl = slice(start + 1, None)

    def ours_with(params):
        results, metrics = run_tracker(flight, params=params, templates=templates, write=False)
        res = results[name][start + 1:]
        return _score([r.declared for r in res], [r.u for r in res], [r.v for r in res],
                      fov[sl], ut[sl], vt[sl], metrics["ms_per_frame"])

    ours = ours_with(None)
    # Side by side in the same run: the front-end without the background registration
    # (vision.registration), what it costs and what it buys.
    noreg = ours_with(TrackerParams(tr_register=False))
    peers = _run_peers(py, {"files": files, "start": start, "box": start_box}, flight.name)
    return {"sequence": str(flight), "kind": "simulated", "start_frame": start,
            "ours": ours, "ours_noreg": noreg, **_peer_scores(peers, fov[sl], ut[sl], vt[sl]),
            "opencv_peers": peers["opencv"]}


def bench_real(py: Path, video: Path, gt: Path, seeds: int = 1, rounds: int = 3) -> dict:
    """One real sequence: ``rounds`` alternating rounds of ours (hint seed 0) and the peers, each
    tracker's ms/frame the median over its rounds (every run is kept in the JSON), so that the
    machine's load weighs on both sides alike and one slow run moves neither; then ours on
    further hint seeds."""
    import statistics

    import numpy as np

    from coopnav.pipeline.realseq import read_ground_truth, run_sequence, truth_centres

    boxes = read_ground_truth(gt)
    ours_runs, peer_runs, metrics, peers = [], [], None, None
    for _ in range(max(1, int(rounds))):
        results, m = run_sequence(video, gt)
        ours_runs.append(m["ms_per_frame"])
        if metrics is None:  # the tracks are deterministic: the first round's are scored
            metrics, res0 = m, results
        p = _run_peers(py, {"video": str(video), "start": 0, "box": list(boxes[0])},
                       video.stem)
        peer_runs.append({k: r["ms_per_frame"] for k, r in p["peers"].items()})
        peers = peers or p
    for name, r in peers["peers"].items():
        r["ms_per_frame_runs"] = [pr[name] for pr in peer_runs]
        r["ms_per_frame"] = statistics.median(r["ms_per_frame_runs"])
    n = len(res0)
    tc = truth_centres(boxes[:n])
    fov = np.all(np.isfinite(boxes[:n]), axis=1)
    res = res0[1:]
    ours = _score([r.declared for r in res], [r.u for r in res], [r.v for r in res], fov[1:],
                  tc[1:, 0], tc[1:, 1], statistics.median(ours_runs))
    ours["ms_per_frame_runs"] = ours_runs
    ours["params"] = metrics.get("params", {})
    per_seed = [{"seed": 0, "CD": metrics["CD"], "FA_WD": metrics["FA_WD"]}]
    for sd in range(1, max(1, int(seeds))):
        _, m = run_sequence(video, gt, seed=sd)
        per_seed.append({"seed": sd, "CD": m["CD"], "FA_WD": m["FA_WD"]})
    ours["seeds"] = per_seed
    scores = _peer_scores(peers, fov[1:], tc[1:, 0], tc[1:, 1])
    for name in scores:
        scores[name]["ms_per_frame_runs"] = peers["peers"][name]["ms_per_frame_runs"]
    return {"sequence": str(video), "kind": "real", "rounds": len(ours_runs), "ours": ours,
            **scores, "opencv_peers": peers["opencv"]}


def _clean(o):
    """JSON-ready: NaN/inf → null, numpy scalars → Python numbers."""
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if hasattr(o, "item") and not isinstance(o, (str, bytes)):
        o = o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o


def _print(rows: list[dict]) -> None:
    print(f"{'sequence':<26} {'tracker':<10} {'CD %':>6} {'MD %':>6} {'FA+WD %':>8} "
          f"{'err rms px':>10} {'ms/frame':>9}")
    for r in rows:
        for k in ("ours", "ours_noreg") + PEERS:
            if k not in r:
                continue
            s = r[k]
            print(f"{Path(r['sequence']).name:<26} {k:<10} {s['CD']:6.1f} {s['MD']:6.1f} "
                  f"{s['FA_WD']:8.2f} {s['err_rms_px']:10.2f} {s['ms_per_frame']:9.2f}")
        best = max(r[k]["CD"] for k in PEERS)
        speed = r["CSRT"]["ms_per_frame"] / r["ours"]["ms_per_frame"]
        print(f"{'':<26} -> ours - best peer CD: {r['ours']['CD'] - best:+.1f} points; "
              f"{speed:.1f}x CSRT's speed")
        if "ours_noreg" in r:
            cost = r["ours"]["ms_per_frame"] / r["ours_noreg"]["ms_per_frame"]
            print(f"{'':<26} -> registration: CD {r['ours']['CD'] - r['ours_noreg']['CD']:+.1f} "
                  f"points, {cost:.2f}x the time per frame without it")
        seeds = r["ours"].get("seeds", [])
        if len(seeds) > 1:
            cd = [x["CD"] for x in seeds]
            fw = [x["FA_WD"] for x in seeds]
            print(f"{'':<26} -> ours over hint seeds 0-{len(seeds) - 1}: CD {min(cd):.1f}-"
                  f"{max(cd):.1f} %, FA+WD {min(fw):.2f}-{max(fw):.2f} %")


def main(argv: list[str]) -> int:
    if argv[:1] == ["--peer"]:
        return _peer_main(argv[1])
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--flights", nargs="*", default=None, help="simulated flight folders")
    ap.add_argument("--templates", default=None, help="template database folder")
    ap.add_argument("--duration", type=float, default=200.0,
                    help="duration of the flights simulated here, s")
    ap.add_argument("--no-sim", action="store_true", help="skip the simulated flights")
    ap.add_argument("--no-real", action="store_true", help="skip the real sequences")
    ap.add_argument("--rounds", type=int, default=3,
                    help="real sequences: alternating rounds of ours and the peers (median "
                         "ms/frame of each)")
    ap.add_argument("--seeds", type=int, default=1,
                    help="real sequences: also run ours on hint seeds 1..N-1 (CD range)")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    import cv2

    cv2.setNumThreads(1)
    py = _ensure_venv()
    OUT.mkdir(exist_ok=True)
    rows, notes = [], []
    if not args.no_sim:
        tpl = _templates(args.templates)
        for f in _sim_flights(args):
            rows.append(bench_flight(py, f, tpl))
    if not args.no_real:
        if REAL.is_dir():
            for video in sorted(REAL.glob("seq*.avi")):
                gt = video.with_name(f"{video.stem}_gt.txt")
                if gt.exists():
                    rows.append(bench_real(py, video, gt, args.seeds, args.rounds))
        else:
            notes.append(f"real sequences skipped: {REAL} is absent")
    _print(rows)
    for n in notes:
        print(f"note: {n}")
    (OUT / "bench_tracker.json").write_text(json.dumps(_clean({"rows": rows, "notes": notes}),
                                                       indent=1))
    return 0


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    sys.exit(main(sys.argv[1:]))
