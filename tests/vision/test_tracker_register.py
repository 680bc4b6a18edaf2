"""``tr_register``: the tracking prediction corrected by the background's motion (beyond the paper).

A world-fixed scene — a textured ridge under a sky gradient, at infinity — is rendered through
the camera with the *true* attitude; the coarse attitude the tracker gets carries a white error
of 0.35° per axis per frame (the simulated autopilot's ``noise_deg`` on ft2/ft3: ≈ 8.6 px per
axis between two frames at f = 1000 px). The eq. (4) prediction is then off by ~13 px, once by
27 px (TM-outside has to find the target); with the background registered it is off by about
a pixel, because the ridge moved in the image by the true rotation.
"""

from __future__ import annotations

import numpy as np
import pytest
from vision_synth import C_BC, camera, compose, euler, ridge_panorama, size_at, template_db, world_renderer

from vision.params import TrackerParams
from vision.tracker import TargetInput, TrackState, track_target

CAM = camera()
SELECT = template_db()
N = 12


def _sequence(seed=5):
    rng = np.random.default_rng(seed)
    view = world_renderer(ridge_panorama(rng), CAM, C_BC)
    out = {k: [] for k in ("frames", "C_nb", "rho", "uv")}
    for k in range(N):
        yaw, pitch = np.deg2rad(3.0 * np.sin(0.3 * k)), np.deg2rad(1.0 * np.sin(0.2 * k))
        C_true = euler(0.0, pitch, yaw)
        bg = view(C_true)
        rho = np.array([90.0, 6.0 * np.sin(0.2 * k), -1.0])
        uv = CAM.project(C_BC.T @ C_true.T @ rho)
        img = compose(bg, [tuple(uv)], rng, size_at(90.0), contrast=-70.0, noise=2.0, as_uint8=True)
        noise = np.deg2rad(0.35) * rng.standard_normal(3)
        out["frames"].append(img)
        out["C_nb"].append(euler(noise[0], pitch + noise[1], yaw + np.deg2rad(6.0) + noise[2]))
        out["rho"].append(rho)
        out["uv"].append(uv)
    return out


@pytest.fixture(scope="module")
def seq():
    return _sequence()


def _run(seq, params):
    s, rows = TrackState(), []
    for k in range(N):
        s, r = track_target(s, float(k), seq["frames"][k], CAM, C_BC, seq["C_nb"][k], "d1",
                            TargetInput(SELECT, seq["rho"][k]), params)
        rows.append(r)
    return rows


def test_the_registered_prediction_is_off_by_about_a_pixel(seq):
    base = TrackerParams(tr_innov_carry=0.0, reg_innov_carry=0.0, tr_register=False)
    plain = _run(seq, base)
    reg = _run(seq, base.replace(tr_register=True, reg_always=True))
    assert plain[0].method == reg[0].method == "DET"
    e_plain = [np.hypot(r.u_pr - uv[0], r.v_pr - uv[1]) for r, uv in zip(plain[1:], seq["uv"][1:])]
    e_reg = [np.hypot(r.u_pr - uv[0], r.v_pr - uv[1]) for r, uv in zip(reg[1:], seq["uv"][1:])]
    assert np.median(e_plain) > 8.0 and max(e_plain) > 25.0
    assert np.median(e_reg) < 1.5 and max(e_reg) < 3.0
    assert [r.method for r in reg[1:]] == ["TM_IN"] * (N - 1)
    assert all("REG:ok" in r.detail for r in reg[1:])
    assert not any("REG:" in r.detail for r in plain)
    # the measurements themselves are the same target, to a fraction of a pixel
    for r, uv in zip(reg, seq["uv"]):
        assert r.declared and np.hypot(r.u - uv[0], r.v - uv[1]) < 0.5


def test_on_failure_only_the_failed_window_is_moved(seq):
    """``reg_always`` off: TM-inside first searches the eq. (4) window (the paper's); only
    when it fails is the background registered and the window moved (frame 1, 27 px off:
    TM-outside measured it without the registration, TM-inside with it)."""
    base = TrackerParams(tr_innov_carry=0.0, reg_innov_carry=0.0, tr_register=False)
    plain = _run(seq, base)
    lazy = _run(seq, base.replace(tr_register=True, reg_always=False))
    assert plain[1].method == "TM_OUT" and lazy[1].method == "TM_IN"
    assert "REG:ok" in lazy[1].detail and "TM_IN:below_threshold" in lazy[1].detail
    assert np.hypot(lazy[1].u_pr - seq["uv"][1][0], lazy[1].v_pr - seq["uv"][1][1]) < 3.0
    for p, q in zip(plain[2:], lazy[2:]):
        if p.method == "TM_IN":  # found in the eq. (4) window: nothing registered
            assert "REG:" not in q.detail and q.method == "TM_IN"
    for r, uv in zip(lazy, seq["uv"]):
        assert r.declared and np.hypot(r.u - uv[0], r.v - uv[1]) < 0.5


def test_no_reference_no_registration(seq):
    """A fresh track has its detection frame as reference; a state without one (a track
    started by hand before this feature) is predicted by eq. (4) alone."""
    params = TrackerParams(tr_register=True)
    s, r = track_target(TrackState(), 0.0, seq["frames"][0], CAM, C_BC, seq["C_nb"][0], "d1",
                        TargetInput(SELECT, seq["rho"][0]), params)
    assert r.method == "DET" and s.ref_uv == (r.u, r.v)
    assert np.array_equal(s.ref_image, seq["frames"][0])
    from dataclasses import replace

    s2, r2 = track_target(replace(s, ref_image=None), 1.0, seq["frames"][1], CAM, C_BC,
                          seq["C_nb"][1], "d1", TargetInput(SELECT, seq["rho"][1]), params)
    assert "REG:" not in r2.detail and r2.declared
