"""Camera-renderer speed: frames per second at 752x480 on one core, next to an OpenCV peer.

The peer, measured in the same run on the same frames, is the cheapest thing any renderer of a
distorted camera must at least do once per frame: a Gaussian blur and a ``cv2.remap`` through
the undistortion maps of one 752x480 grey frame. Results are reported as ms/frame, frames/s and
the ratio to the peer (machine-independent to first order), printed as a table and written to
``benchmarks/out/bench_render.json``.

Run: ``python benchmarks/bench_render.py [--frames N] [--repeats R]``.
"""

from __future__ import annotations

import os

# One core: set before numpy/OpenCV start their thread pools.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from coopnav.sim.render import FrameInput, Renderer, SceneConfig, TargetPose  # noqa: E402
from filters.so3 import euler_to_dcm  # noqa: E402
from vision.camera import PinholeCamera  # noqa: E402

# The presets' camera (data/scenarios/ft*.yaml).
CAMERA = PinholeCamera(752, 480, 1000.0, 1000.0, 375.5, 239.5, (-0.12, 0.08, 0.0003, -0.0002))
C_BC = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
TARGET_FPS = 50.0


def flight_like_frames(n: int, n_targets: int, seed: int = 0) -> list[FrameInput]:
    """A tracker looking at its targets while wandering and turning (views of every kind)."""
    rng = np.random.default_rng(seed)
    frames = []
    yaw, pitch, roll = 0.0, 0.0, 0.0
    p = np.array([0.0, 0.0, -35.0])
    for k in range(n):
        yaw += rng.normal(0.35, 0.2)  # keeps turning: sun, ground, sky and clouds all appear
        pitch = 0.9 * pitch + rng.normal(0.0, 0.05)
        roll = 0.9 * roll + rng.normal(0.0, 0.06)
        C_nb = euler_to_dcm(roll, pitch, yaw)
        C_nc = C_nb @ C_BC
        targets = []
        for j in range(n_targets):
            los_c = np.array([rng.normal(0, 0.12), rng.normal(0, 0.08), 1.0])
            los_n = C_nc @ (los_c / np.linalg.norm(los_c))
            targets.append(TargetPose(f"deputy{j + 1}", p + rng.uniform(50.0, 155.0) * los_n,
                                      euler_to_dcm(0.0, 0.0, rng.uniform(0, 2 * np.pi))))
        w_c = rng.normal(0.0, 0.4, 3)
        frames.append(FrameInput(float(k), C_nc, p + k * np.array([0.5, 0.2, 0.0]), w_c,
                                 tuple(targets)))
    return frames


def time_renderer(cfg: SceneConfig, frames: list[FrameInput], repeats: int) -> float:
    """Median over repeats of the mean time per frame, s (construction excluded)."""
    r = Renderer(CAMERA, cfg, 120.0, np.random.default_rng(1))
    state = r.initial_exposure_state(frames[0])
    for f in frames[:3]:  # warm caches
        r.render(f, state)
    per_frame = []
    for _ in range(repeats):
        st = state
        t0 = time.perf_counter()
        for f in frames:
            _, _, st = r.render(f, st)
        per_frame.append((time.perf_counter() - t0) / len(frames))
    return float(np.median(per_frame))


def time_peer(n: int, repeats: int) -> float:
    """GaussianBlur + remap through the undistortion maps of one 752x480 grey frame, s."""
    rng = np.random.default_rng(2)
    img = rng.integers(0, 256, (CAMERA.height, CAMERA.width), dtype=np.uint8)
    m1, m2 = cv2.initUndistortRectifyMap(CAMERA.K, np.array(CAMERA.dist), None, CAMERA.K,
                                         CAMERA.size, cv2.CV_32FC1)
    per_frame = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            out = cv2.remap(cv2.GaussianBlur(img, (0, 0), 1.0), m1, m2, cv2.INTER_LINEAR)
        per_frame.append((time.perf_counter() - t0) / n)
    assert out.shape == img.shape
    return float(np.median(per_frame))


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60, help="frames per timed block")
    ap.add_argument("--repeats", type=int, default=5, help="timed blocks (median reported)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "out" / "bench_render.json")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)

    cases = {
        "grey, 1 target": (SceneConfig(), 1),
        "grey, 3 targets": (SceneConfig(), 3),
        "grey, background only": (SceneConfig(), 0),
        "colour, 1 target": (SceneConfig(colour=True), 1),
    }
    peer_s = time_peer(args.frames * 4, args.repeats)
    rows = []
    for name, (cfg, n_t) in cases.items():
        frames = flight_like_frames(args.frames, n_t)
        s = time_renderer(cfg, frames, args.repeats)
        rows.append({"case": name, "ms_per_frame": 1e3 * s, "fps": 1.0 / s,
                     "ratio_to_peer": s / peer_s})
    result = {
        "benchmark": "bench_render",
        "resolution": [CAMERA.width, CAMERA.height],
        "threads": 1,
        "frames_per_block": args.frames,
        "repeats": args.repeats,
        "peer": {"name": "cv2.GaussianBlur + cv2.remap (752x480 grey)", "ms_per_frame": 1e3 * peer_s},
        "cases": rows,
        "target_fps": TARGET_FPS,
        "meets_target": bool(rows[0]["fps"] >= TARGET_FPS),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "opencv": cv2.__version__,
    }
    print(f"{'case':<24} {'ms/frame':>9} {'fps':>7} {'x peer':>7}")
    print(f"{'peer: blur+remap':<24} {1e3 * peer_s:9.2f} {1.0 / peer_s:7.0f} {1.0:7.1f}")
    for r in rows:
        print(f"{r['case']:<24} {r['ms_per_frame']:9.2f} {r['fps']:7.1f} {r['ratio_to_peer']:7.1f}")
    print(f"target >= {TARGET_FPS:.0f} fps (grey, 1 target): "
          f"{'met' if result['meets_target'] else 'NOT met'}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    return result


if __name__ == "__main__":
    main()
