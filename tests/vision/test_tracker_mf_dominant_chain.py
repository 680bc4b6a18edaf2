"""``mf_dominant`` and ``mf_chain_gamma``: two rules of the morphological step (beyond the paper).

``mf_dominant``: with several MF candidates and the previous frame measured, the candidate
whose peak outshines every other one by the factor, near the prediction, is the target (a
target in front of a bright, saturated sky beside faint skyline bumps). ``mf_chain_gamma``:
a second MF fix in a row, with the template fitting nowhere in the window (TM-inside's best
γ below the bar), is refused — the track has no appearance evidence left.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from vision_synth import C_BC, background, camera, compose, make_sequence, size_at, start_track, template_db

from vision.morphology import BlobResult, morphological_detect
from vision.params import TrackerParams
from vision.tracker import TargetInput, _mf_dominant_pick, track_target

CAM = camera()
SELECT = template_db()


@pytest.fixture(scope="module")
def seq():
    return make_sequence(np.random.default_rng(7), n=4)


def _scene(seq, k: int, faint=((-15.0, 2.0), (6.0, 13.0)), faint_contrast: float = -40.0):
    """Frame k: the target at its truth (contrast −100 on a flat bright sky) and faint dark
    blobs at the given offsets (the bumps of a skyline in the same window)."""
    uv = seq["uv"][k, 0]
    rng = np.random.default_rng(11 + k)
    bg = background((480, 752), rng, 200.0, 0.0)
    wh = size_at(float(seq["range"][k, 0]))
    img = compose(bg, [tuple(uv)], rng, wh, contrast=-100.0, noise=2.0, as_uint8=True)
    for du, dv in faint:
        blob = compose(np.zeros_like(bg), [(uv[0] + du, uv[1] + dv)], np.random.default_rng(5),
                       wh, contrast=faint_contrast, noise=0.0, kind="ellipse")
        img = np.clip(img.astype(np.float32) + blob, 0, 255).astype(np.uint8)
    return img


def _tm_inside_fails(monkeypatch, gamma: float):
    """TM-inside (the window match, no grey-level gate) scores ``gamma`` at its best peak, as
    a template that no longer fits; the wide searches are left alone."""
    import vision.tracker as trk

    real = trk._match

    def patched(frame, tpl, bounds, params, exclude=(), exp_wh=None, gate=True, window=None):
        m = real(frame, tpl, bounds, params, exclude, exp_wh, gate, window)
        if gate or not m.ok:
            return m
        return dataclasses.replace(m, score=gamma)

    monkeypatch.setattr(trk, "_match", patched)


def _step(seq, state, k, img, params):
    return track_target(state, seq["t"][k], img, CAM, C_BC, seq["C_nb"][k], "d1",
                        TargetInput(SELECT, seq["rho_n"][k][0]), params)


def test_ambiguous_mf_reports_each_candidates_peak():
    rng = np.random.default_rng(2)
    bg = background((120, 160), rng, 200.0, 0.0)
    img = compose(bg, [(60.0, 60.0)], rng, (12.0, 8.0), contrast=-100.0, noise=2.0)
    blob = compose(np.zeros_like(bg), [(90.0, 62.0)], rng, (12.0, 8.0), contrast=-30.0,
                   noise=0.0, kind="ellipse")
    img = np.clip(img + blob, 0, 255)
    b = morphological_detect(img, (40.0, 110.0, 40.0, 80.0), (12.0, 8.0), polarity="dark",
                             min_snr=12.0)
    assert b.reason == "mf_ambiguous" and len(b.candidates_snr) == len(b.candidates_uv) == 2
    strong = int(np.argmin([abs(u - 60.0) for u, _ in b.candidates_uv]))
    assert b.candidates_snr[strong] > 2.5 * b.candidates_snr[1 - strong] >= 2.5 * 12.0
    # a single candidate: its peak is the result's snr (in its own window's μ and σ, so
    # close to but not exactly the same), and no candidate lists
    one = morphological_detect(img, (40.0, 75.0, 40.0, 80.0), (12.0, 8.0), polarity="dark",
                               min_snr=12.0)
    assert one.ok and one.candidates_snr == () and one.snr == pytest.approx(
        b.candidates_snr[strong], rel=0.1)


def test_dominant_pick_rules():
    b = BlobResult(False, (np.nan, np.nan), np.eye(2), 3, "dark", 0, np.nan, 0.0, "mf_ambiguous",
                   candidates_uv=((100.0, 50.0), (120.0, 60.0), (90.0, 40.0)),
                   candidates_snr=(20.0, 90.0, 30.0))
    p = TrackerParams(mf_dominant=2.0)
    steps: list[str] = []
    assert _mf_dominant_pick(b, 115.0, 58.0, p, steps) == (120.0, 60.0)
    assert steps == ["MF_PICK:dominant(90.0/30.0)"]
    steps = []
    assert _mf_dominant_pick(b, 115.0, 58.0, TrackerParams(mf_dominant=3.5), steps) is None
    # the strongest one farther than mf_gate_px (18) from the prediction
    assert _mf_dominant_pick(b, 90.0, 58.0, p, steps) is None
    assert _mf_dominant_pick(b, np.nan, 58.0, p, steps) is None
    one = dataclasses.replace(b, candidates_uv=((120.0, 60.0),), candidates_snr=(90.0,))
    assert _mf_dominant_pick(one, 115.0, 58.0, p, steps) is None
    assert steps == []
    with pytest.raises(ValueError, match="mf_dominant"):
        TrackerParams(mf_dominant=-1.0)


def test_a_dominant_candidate_is_measured_and_faint_rivals_are_not(seq, monkeypatch):
    _tm_inside_fails(monkeypatch, 0.80)
    uv = seq["uv"][1, 0]
    img = _scene(seq, 1)
    s0 = start_track(seq, TrackerParams(), SELECT, CAM)
    _, r_off = _step(seq, s0, 1, img, TrackerParams(mf_dominant=0.0))
    assert r_off.method != "MF" and "MF:mf_ambiguous(3)" in r_off.detail  # (TM-outside next)
    _, r = _step(seq, s0, 1, img, TrackerParams(mf_dominant=2.0))
    assert r.method == "MF" and "MF_PICK:dominant(" in r.detail
    assert np.hypot(r.u - uv[0], r.v - uv[1]) < 0.5
    # rivals as dark as the target: no candidate dominates, the frame stays ambiguous
    _, r_tie = _step(seq, s0, 1, _scene(seq, 1, faint_contrast=-100.0), TrackerParams(mf_dominant=2.0))
    assert "MF:mf_ambiguous(3)" in r_tie.detail and "MF_PICK" not in r_tie.detail
    # only on a fresh prediction: after a failed frame the window may hold clutter alone
    stale = dataclasses.replace(s0, n_fail=1)
    _, r_stale = _step(seq, stale, 1, img, TrackerParams(mf_dominant=2.0))
    assert "MF_PICK" not in r_stale.detail


def test_a_second_mf_fix_without_the_template_is_refused(seq, monkeypatch):
    params = TrackerParams(mf_chain_gamma=0.6, W_out_scale=1.0)
    _tm_inside_fails(monkeypatch, 0.50)
    s0 = start_track(seq, params, SELECT, CAM)
    assert s0.n_mf == 0
    # frame 1: the first MF fix is taken (one template miss is common)
    s1, r1 = _step(seq, s0, 1, _scene(seq, 1, faint=()), params)
    assert r1.method == "MF" and s1.n_mf == 1
    # frame 2: a second one while the template fits nowhere in the window (γ 0.50 < 0.6)
    s2, r2 = _step(seq, s1, 2, _scene(seq, 2, faint=()), params)
    assert r2.method != "MF" and "MF_CHAIN:unconfirmed(1,0.500)@(" in r2.detail
    assert "MF:mf_unconfirmed" in r2.detail
    # TM-outside follows, and its match (the wide search's grey-level gate passes on this
    # sky) is a template match again: the chain is over
    assert r2.method == "TM_OUT" and s2.n_mf == 0
    # the same frame with the bar off, or with the template fitting loosely, is measured
    _, r_off = _step(seq, s1, 2, _scene(seq, 2, faint=()), dataclasses.replace(params, mf_chain_gamma=0.0))
    assert r_off.method == "MF"
    _tm_inside_fails(monkeypatch, 0.65)
    s2b, r_loose = _step(seq, s1, 2, _scene(seq, 2, faint=()), params)
    assert r_loose.method == "MF" and s2b.n_mf == 2
    with pytest.raises(ValueError, match="mf_chain_gamma"):
        TrackerParams(mf_chain_gamma=-0.1)


def test_a_template_match_resets_the_mf_chain(seq, monkeypatch):
    params = TrackerParams(mf_chain_gamma=0.6)
    s0 = start_track(seq, params, SELECT, CAM)
    s1 = dataclasses.replace(s0, n_mf=3)
    s2, r2 = _step(seq, s1, 1, seq["frames"][1], params)
    assert r2.method == "TM_IN" and s2.n_mf == 0
