"""Simulator speed: a whole ft1 flight without images, stage by stage, against a peer.

Peer: writing the same number of IMU rows with ``numpy.savetxt`` (the plainest way to produce
the largest file of a flight) — the simulator's total time is reported as a multiple of it.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from coopnav.sim.simulate import simulate_flight  # noqa: E402


def main() -> None:
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        summary = simulate_flight("ft1", Path(tmp) / "f", images=False, progress=False)
        out["simulate_ft1_no_images_s"] = time.perf_counter() - t0
        n = summary["chief_imu_rows"] + summary["deputy1_imu_rows"]
        a = np.random.default_rng(0).normal(size=(n, 7))
        t0 = time.perf_counter()
        np.savetxt(Path(tmp) / "peer.csv", a, fmt="%.9g", delimiter=",")
        out["peer_savetxt_imu_rows_s"] = time.perf_counter() - t0
    out["ratio_simulate_over_peer"] = out["simulate_ft1_no_images_s"] / out["peer_savetxt_imu_rows_s"]
    out["flight_duration_s"] = summary["duration_s"]
    out["realtime_factor"] = summary["duration_s"] / out["simulate_ft1_no_images_s"]
    print(f"{'quantity':<32} value")
    for k, v in out.items():
        print(f"{k:<32} {v:.3f}")
    Path(__file__).resolve().parent.joinpath("out").mkdir(exist_ok=True)
    Path(__file__).resolve().parent.joinpath("out", "simulate.json").write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
