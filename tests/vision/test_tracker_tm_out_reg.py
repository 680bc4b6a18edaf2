"""``tm_out_reg_px``: a TM-outside match far from a registered prediction is refused (beyond
the paper).

The world-fixed ridge scene (``vision_synth.ridge_panorama``); the target is started at frame 0
(``Tracker.start``) and then disappears (in front of dark terrain, behind a cloud), while a
look-alike blob, fixed in the world, sits 60 px beside it: inside TM-outside's 3×-window
search, outside TM-inside's window and the MF's. The registration puts the prediction on the
target's hinted position to a few px, so the blob 60 px away is clutter: with the rule
TM-outside refuses it (``tm_gated``), without it the track jumps onto the blob.
"""

from __future__ import annotations

import numpy as np
from vision_synth import C_BC, camera, compose, euler, ridge_panorama, size_at, template_db, world_renderer

from vision.params import TrackerParams
from vision.tracker import TargetInput, Tracker

CAM = camera()
SELECT = template_db()
N = 4


def _sequence(seed=9):
    rng = np.random.default_rng(seed)
    view = world_renderer(ridge_panorama(rng), CAM, C_BC)
    rho = np.array([90.0, 0.0, -1.0])
    blob_n = np.array([90.0, 90.0 * 60.0 / 1000.0, -1.0])  # 60 px to the right at f = 1000
    out = {k: [] for k in ("frames", "C_nb", "uv", "blob")}
    for k in range(N):
        yaw = np.deg2rad(1.5 * np.sin(0.4 * k))
        C_true = euler(0.0, 0.0, yaw)
        bg = view(C_true)
        uv = CAM.project(C_BC.T @ C_true.T @ rho)
        blob = CAM.project(C_BC.T @ C_true.T @ blob_n)
        blobs = [tuple(blob)] + ([tuple(uv)] if k == 0 else [])
        img = compose(bg, blobs, rng, size_at(90.0), contrast=-70.0, noise=2.0, as_uint8=True)
        noise = np.deg2rad(0.2) * rng.standard_normal(3)
        out["frames"].append(img)
        out["C_nb"].append(euler(noise[0], noise[1], yaw + noise[2]))
        out["uv"].append(uv)
        out["blob"].append(blob)
    return out, rho


def _run(params):
    seq, rho = _sequence()
    trk = Tracker(params)
    r0 = trk.start(0.0, seq["frames"][0], CAM, C_BC, seq["C_nb"][0], "d1",
                   TargetInput(SELECT, rho), seq["uv"][0])
    rows = [r0]
    for k in range(1, N):
        rows.append(trk.step(float(k), seq["frames"][k], CAM, C_BC, seq["C_nb"][k],
                             {"d1": TargetInput(SELECT, rho)})["d1"])
    return seq, rows


def _on(r, uv, tol=3.0):
    return r.declared and np.hypot(r.u - uv[0], r.v - uv[1]) < tol


def test_without_the_rule_tm_outside_jumps_onto_the_blob():
    seq, rows = _run(TrackerParams(tm_out_reg_px=0.0))
    assert rows[0].declared
    assert any(r.method == "TM_OUT" and _on(r, b) for r, b in zip(rows[1:], seq["blob"][1:]))


def test_with_the_rule_the_far_match_is_refused():
    seq, rows = _run(TrackerParams())
    assert TrackerParams().tm_out_reg_px == 50.0
    assert rows[0].declared
    assert not any(_on(r, b) for r, b in zip(rows[1:], seq["blob"][1:]))
    refused = [r for r in rows[1:] if "TM_GATE:far_registered(" in r.detail]
    # (the frame's reason is the first failure of the chain, the MF's; the refusal is in detail)
    assert refused and all("TM_OUT:tm_gated(" in r.detail and not r.declared for r in refused)
    assert "REG:ok" in refused[0].detail
