"""``reg_lock_px``: a track on background clutter is deleted (beyond the paper).

The world-fixed scene of ``vision_synth.ridge_panorama`` (a textured ridge under a sky, at infinity)
holds a dark blob the size of the target — clutter, fixed in the world. At frame 0 the target
is in front of it; then the target turns invisible (behind a cloud, in front of dark terrain)
and the hinted relative position moves it 1.2 m a frame across the line of sight (~13 px at
90 m, f = 1000 px). TM-inside keeps finding the blob, which now sits exactly where the
background under the last measurement went: the clutter hypothesis fits, the target's (that
point plus the hinted relative motion) does not, and after two such frames the track is
deleted (``background_lock``) instead of following the blob. A target that does move as its
hints say is never taken for clutter.
"""

from __future__ import annotations

import numpy as np
import pytest
from vision_synth import C_BC, camera, compose, euler, ridge_panorama, size_at, template_db, world_renderer

from vision.params import TrackerParams
from vision.tracker import TargetInput, TrackState, track_target

CAM = camera()
SELECT = template_db()
N = 8


def _sequence(target_visible: bool, seed=7):
    rng = np.random.default_rng(seed)
    view = world_renderer(ridge_panorama(rng), CAM, C_BC)
    rho0 = np.array([90.0, 0.0, -1.0])
    out = {k: [] for k in ("frames", "C_nb", "rho", "uv", "clutter")}
    for k in range(N):
        yaw, pitch = np.deg2rad(2.0 * np.sin(0.3 * k)), np.deg2rad(0.8 * np.sin(0.2 * k))
        C_true = euler(0.0, pitch, yaw)
        bg = view(C_true)
        rho = rho0 + np.array([0.0, 1.2 * k, 0.0])
        uv = CAM.project(C_BC.T @ C_true.T @ rho)
        clutter = CAM.project(C_BC.T @ C_true.T @ rho0)  # world-fixed, where the target began
        blobs = [tuple(clutter)] + ([tuple(uv)] if target_visible and k > 0 else [])
        img = compose(bg, blobs, rng, size_at(90.0), contrast=-70.0, noise=2.0, as_uint8=True)
        noise = np.deg2rad(0.2) * rng.standard_normal(3)
        out["frames"].append(img)
        # the autopilot: 6° of heading error, 0.2° of white noise
        out["C_nb"].append(euler(noise[0], pitch + noise[1], yaw + np.deg2rad(6.0) + noise[2]))
        out["rho"].append(rho)
        out["uv"].append(uv)
        out["clutter"].append(clutter)
    return out


def _run(seq, params):
    s, rows = TrackState(), []
    for k in range(N):
        s, r = track_target(s, float(k), seq["frames"][k], CAM, C_BC, seq["C_nb"][k], "d1",
                            TargetInput(SELECT, seq["rho"][k], rho_n_rate=np.array([0.0, 1.2, 0.0])),
                            params)
        rows.append(r)
    return rows


def _on(r, uv, tol=3.0):
    return r.declared and np.hypot(r.u - uv[0], r.v - uv[1]) < tol


@pytest.fixture(scope="module")
def hidden():
    return _sequence(target_visible=False)


def test_without_the_test_the_track_follows_the_clutter(hidden):
    rows = _run(hidden, TrackerParams(reg_lock_px=0.0))
    assert rows[0].method == "DET"
    on_clutter = [k for k in range(1, N) if _on(rows[k], hidden["clutter"][k])]
    assert len(on_clutter) >= N - 2  # wrong detections, 13 px a frame farther from the target
    assert np.hypot(*(np.array(hidden["clutter"][-1]) - hidden["uv"][-1])) > 60.0


def test_the_clutter_track_is_deleted_after_two_frames(hidden):
    rows = _run(hidden, TrackerParams(reg_lock_px=3.0))
    assert rows[0].method == "DET"
    assert _on(rows[1], hidden["clutter"][1]) and "REG_LOCK(1:" in rows[1].detail
    assert rows[2].reason == "background_lock" and not rows[2].declared
    assert "REG_LOCK(2:" in rows[2].detail and "TRACK_DELETED(lock)" in rows[2].detail
    # the blob is re-detected (it looks like the target) and the new track is deleted again
    # at its second tracked frame: never three declared frames on the clutter in a row
    assert sum("TRACK_DELETED(lock)" in r.detail for r in rows) >= 2
    on = [_on(r, c) for r, c in zip(rows, hidden["clutter"])]
    assert not any(on[k] and on[k + 1] and on[k + 2] for k in range(1, N - 2))


def test_a_target_moving_as_its_hints_say_is_kept():
    """The target leaves the blob as its hints say: the same frames with and without the test
    (frame 2, both in the window, is ambiguous either way), every measurement on the target."""
    seq = _sequence(target_visible=True)
    off = _run(seq, TrackerParams(reg_lock_px=0.0))
    on = _run(seq, TrackerParams(reg_lock_px=3.0))
    assert [r.detail for r in on] == [r.detail for r in off]
    assert not any("REG_LOCK" in r.detail for r in on)
    assert sum(_on(r, uv, 1.0) for r, uv in zip(on, seq["uv"])) == N - 1
