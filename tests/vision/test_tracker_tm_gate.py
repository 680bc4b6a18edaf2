"""Consistency gate of TM-inside (``tm_gate_px``, ``tm_gate_raw``, ``tm_gate_g2``,
``tm_gate_nofail``).

Beyond the paper: TM-inside matches local contrast without a grey-level gate, so a template
cut against sky can fit the dark bumps of a skyline under a saturated sun-glare band. With
the gate, a TM-inside match farther than ``tm_gate_px`` from the tracking prediction that is
not distinct (second score ≥ ``tm_gate_g2``) and unlike the template in grey levels
(grey-level NCC < ``tm_gate_raw``) is refused (``tm_gated``) and the MF and TM-outside follow.
Each test below fails without the gate.

The scene of the second frame: no target at the truth; a copy of the target ``FAR`` px away
sits in a saturated band 7 px left of a dark ground (its template window straddles the
edge, so its grey levels no longer resemble the template cut against the sky, while its local
contrast does), with a flatter dark blob 14 px above it (the second peak of the ridge).
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
from vision_synth import C_BC, background, camera, compose, make_sequence, size_at, start_track, template_db

from vision.matching import MatchResult, grey_ncc_at
from vision.params import TrackerParams
from vision.tracker import TargetInput, _tm_gate, track_target

CAM = camera()
SELECT = template_db()
FAR = (22.0, 8.0)  # ≈ 25 px from the prediction: beyond tm_gate_px = 18
NEAR = (4.0, 0.0)  # ≈ 6 px

# The background registration (tr_register) is off here: vision_synth's backgrounds do not
# move with the camera's rotation, so it would measure a motion the scene does not have
# (tests/vision/test_tracker_register.py renders a world-fixed scene for it).


@pytest.fixture(scope="module")
def seq():
    return make_sequence(np.random.default_rng(7), n=3)


def _scene(seq, offset, edge: bool = True, rival: bool = True) -> np.ndarray:
    """Frame 1: the target copy at truth + ``offset``, optionally the glare edge and the rival."""
    uv = seq["uv"][1, 0]
    rng = np.random.default_rng(3)
    bg = background((480, 752), rng, 170.0, 40.0)
    a = (uv[0] + offset[0], uv[1] + offset[1])
    if edge:
        bg[:, :] = 255.0  # the saturated band ...
        bg[:, int(round(a[0] + 7.0)):] = 60.0  # ... and the dark ground 7 px right of the copy
    wh = size_at(float(seq["range"][1, 0]))
    img = compose(bg, [a], rng, wh, contrast=-100.0, noise=3.0, as_uint8=True)
    if rival:
        blob = compose(np.zeros_like(bg), [(a[0], a[1] - 14.0)], np.random.default_rng(4),
                       (wh[0] * 1.3, wh[1] * 0.7), contrast=-100.0, noise=0.0, kind="ellipse")
        img = np.clip(img.astype(np.float32) + blob, 0, 255).astype(np.uint8)
    return img


def _second_frame(seq, params, img):
    s = start_track(seq, params, SELECT, CAM)
    return track_target(s, seq["t"][1], img, CAM, C_BC, seq["C_nb"][1], "d1",
                        TargetInput(SELECT, seq["rho_n"][1][0]), params)


def _dist(r):
    return float(np.hypot(r.u - r.u_pr, r.v - r.v_pr))


def test_a_far_ridge_match_unlike_the_template_is_refused(seq):
    img = _scene(seq, FAR)
    state, r = _second_frame(seq, TrackerParams(tr_register=False), img)
    assert not r.declared and r.reason != "below_threshold"
    assert r.detail.startswith("TM_IN:tm_gated(")
    assert "TM_GATE:far(" in r.detail and "MF:" in r.detail and "TM_OUT:" in r.detail
    raw = float(r.detail.split("TM_GATE:far(")[1].split("/")[1].split(")")[0])
    assert raw < 0.5  # unlike the template in grey levels
    assert state.mode == "track" and state.n_fail == 1  # an ordinary failure (N_d counts it)
    # The paper's TM-inside (gate off) takes it, and the track moves 25 px onto the glare.
    _, r0 = _second_frame(seq, TrackerParams(tr_register=False, tm_gate_px=0.0), img)
    assert r0.method == "TM_IN" and r0.score > 0.86 and _dist(r0) > 18.0
    assert "TM_GATE" not in r0.detail


def test_only_far_non_distinct_grey_inconsistent_matches_are_refused(seq):
    # Refused by default (previous test); each of the three conditions alone spares it:
    # near the prediction ...
    _, r = _second_frame(seq, TrackerParams(tr_register=False), _scene(seq, NEAR))
    assert r.method == "TM_IN" and _dist(r) < 18.0 and "TM_GATE" not in r.detail
    # ... a distinct peak (no rival: the target in front of a changed background) ...
    _, r = _second_frame(seq, TrackerParams(tr_register=False), _scene(seq, FAR, rival=False))
    assert r.method == "TM_IN" and _dist(r) > 18.0 and "TM_GATE" not in r.detail
    # ... which tm_gate_g2 = 0 refuses too (every far, grey-inconsistent match) ...
    _, r = _second_frame(seq, TrackerParams(tr_register=False, tm_gate_g2=0.0), _scene(seq, FAR, rival=False))
    assert r.detail.startswith("TM_IN:tm_gated(")
    # ... and grey levels that still resemble the template (no glare edge).
    _, r = _second_frame(seq, TrackerParams(tr_register=False), _scene(seq, FAR, edge=False))
    assert r.method == "TM_IN" and _dist(r) > 18.0 and "TM_GATE" not in r.detail
    # A wider gate radius spares the far match as well.
    _, r = _second_frame(seq, TrackerParams(tr_register=False, tm_gate_px=30.0), _scene(seq, FAR))
    assert r.method == "TM_IN" and "TM_GATE" not in r.detail


def test_nofail_keeps_the_failure_count(seq):
    img = _scene(seq, FAR)
    state, r = _second_frame(seq, TrackerParams(tr_register=False, tm_gate_nofail=True), img)
    assert r.reason and r.detail.startswith("TM_IN:tm_gated(")
    assert state.mode == "track" and state.n_fail == 0
    state, r = _second_frame(seq, TrackerParams(tr_register=False, tm_gate_nofail=False), img)
    assert state.n_fail == 1


def _match(uv, score=0.9, score2=0.8):
    return MatchResult(True, score, uv, uv, np.eye(2) * 0.01, -np.eye(2), False, 1, None,
                       score2=score2)


def test_gate_unit_boundaries():
    tpl = np.full((11, 15), 200, np.uint8)
    cv2.circle(tpl, (7, 5), 3, 40, -1)
    img = np.full((120, 160), 200, np.uint8)
    img[40:51, 73:88] = tpl  # a copy at u = 80, v = 45 ...
    img[:, 83:] = 40  # ... whose footprint straddles dark ground: grey-level NCC 0.46
    params = TrackerParams(tr_register=False)
    exp_wh = (8.0, 5.0)
    at = (80.0, 45.0)
    steps: list[str] = []
    assert _tm_gate(_Frame(img), tpl, _match(at), 55.0, 45.0, exp_wh, params, steps)
    assert steps[0] == "TM_IN:tm_gated(0.900)" and steps[1].startswith("TM_GATE:far(25.0px/")
    steps = []
    assert not _tm_gate(_Frame(img), tpl, _match(at), 62.0, 45.0, exp_wh, params, steps)  # 18 px
    assert not _tm_gate(_Frame(img), tpl, _match(at, score2=0.59), 55.0, 45.0, exp_wh, params,
                        steps)  # distinct
    assert not _tm_gate(_Frame(img), tpl, _match(at, score2=float("nan")), 55.0, 45.0, exp_wh,
                        params, steps)  # no rival position at all
    assert not _tm_gate(_Frame(img), tpl, _match(at), float("nan"), 45.0, exp_wh, params, steps)
    assert not _tm_gate(_Frame(img), tpl, _match(at), 55.0, 45.0, exp_wh,
                        TrackerParams(tr_register=False, tm_gate_raw=-1.0), steps)  # every grey level passes
    assert not _tm_gate(_Frame(img), tpl, _match(at), 55.0, 45.0, exp_wh,
                        TrackerParams(tr_register=False, tm_prefilter="none"), steps)  # γ is grey-level already
    assert steps == []
    # The copy in front of a uniform background resembles the template: kept.
    img2 = np.full((120, 160), 200, np.uint8)
    img2[40:51, 73:88] = tpl
    assert not _tm_gate(_Frame(img2), tpl, _match(at), 55.0, 45.0, exp_wh, params, steps)


class _Frame:
    """The only field :func:`vision.tracker._tm_gate` reads."""

    def __init__(self, image):
        self.image = image


def test_grey_ncc_at():
    rng = np.random.default_rng(5)
    img = rng.integers(0, 255, (60, 80)).astype(np.uint8)
    tpl = img[20:31, 30:45].copy()  # centre (37, 25)
    assert grey_ncc_at(img, tpl, (37.0, 25.0)) == pytest.approx(1.0, abs=1e-5)
    ref = cv2.matchTemplate(img[21:32, 32:47].astype(np.float32), tpl.astype(np.float32),
                            cv2.TM_CCOEFF_NORMED)[0, 0]
    assert grey_ncc_at(img, tpl, (39.0, 26.0)) == pytest.approx(float(ref), abs=1e-6)
    even = img[10:20, 10:20].copy()  # even size: half-integer centre (14.5, 14.5)
    assert grey_ncc_at(img, even, (14.5, 14.5)) == pytest.approx(1.0, abs=1e-5)
    assert np.isnan(grey_ncc_at(img, tpl, (3.0, 25.0)))  # footprint off the image
    assert np.isnan(grey_ncc_at(img, tpl, (37.0, 56.0)))


def test_gate_parameters():
    p = TrackerParams(tr_register=False)
    assert (p.tm_gate_px, p.tm_gate_raw, p.tm_gate_g2, p.tm_gate_nofail) == (18.0, 0.5, 0.6,
                                                                              False)
    q = p.replace_from_strings(["tm_gate_px=0", "tm_gate_raw=0.3", "tm_gate_g2=0.7",
                                "tm_gate_nofail=true"])
    assert (q.tm_gate_px, q.tm_gate_raw, q.tm_gate_g2, q.tm_gate_nofail) == (0.0, 0.3, 0.7, True)
    with pytest.raises(ValueError, match="tm_gate_px"):
        TrackerParams(tr_register=False, tm_gate_px=-1.0)
    with pytest.raises(ValueError, match="tm_gate_raw"):
        TrackerParams(tr_register=False, tm_gate_raw=1.5)
    with pytest.raises(ValueError, match="tm_gate_g2"):
        TrackerParams(tr_register=False, tm_gate_g2=-0.1)


def _tie_scene():
    """A target copy on sky at (40, 45) and, 14 px from the prediction's side, a copy of the
    template's dark blob whose lower half is dark ground (a bump of a skyline) at (80, 45)."""
    tpl = np.full((11, 15), 200, np.uint8)
    cv2.circle(tpl, (7, 5), 3, 40, -1)
    img = np.full((120, 160), 200, np.uint8)
    img[40:51, 33:48] = tpl  # the target: grey-level NCC 1
    img[40:51, 73:88] = tpl
    img[46:, 60:110] = 40  # the ground under the bump: grey-level NCC < 0.5
    return img, tpl


def test_tie_gate_refuses_a_near_bump_whose_rival_looks_like_the_template():
    img, tpl = _tie_scene()
    bump, target = (80.0, 45.0), (40.0, 45.0)
    exp_wh = (8.0, 5.0)
    params = TrackerParams(tr_register=False)
    assert params.tm_tie_g2 == 0.8
    m = MatchResult(True, 0.91, bump, bump, np.eye(2) * 0.01, -np.eye(2), False, 1, None,
                    score2=0.85, uv2=target)
    steps: list[str] = []
    # 10 px from the prediction: inside tm_gate_px, where the far gate never looks.
    assert not _tm_gate(_Frame(img), tpl, m, 70.0, 45.0, exp_wh, TrackerParams(tr_register=False, tm_tie_g2=0.0),
                        steps)
    assert _tm_gate(_Frame(img), tpl, m, 70.0, 45.0, exp_wh, params, steps)
    assert steps[0] == "TM_IN:tm_gated(0.910)" and steps[1].startswith("TM_GATE:tie(")
    raw, raw2 = (float(x) for x in steps[1][len("TM_GATE:tie("):-1].split("/"))
    assert raw < 0.5 <= raw2
    steps = []
    # The rival not a near tie, or the target itself the match (its rival the bump): kept.
    m_far_rival = MatchResult(True, 0.91, bump, bump, np.eye(2) * 0.01, -np.eye(2), False, 1,
                              None, score2=0.79, uv2=target)
    assert not _tm_gate(_Frame(img), tpl, m_far_rival, 70.0, 45.0, exp_wh, params, steps)
    m_target = MatchResult(True, 0.91, target, target, np.eye(2) * 0.01, -np.eye(2), False, 1,
                           None, score2=0.85, uv2=bump)
    assert not _tm_gate(_Frame(img), tpl, m_target, 45.0, 45.0, exp_wh, params, steps)
    # A rival that does not look like the template either (both on the ground): kept.
    img2 = img.copy()
    img2[46:, 20:60] = 40
    assert not _tm_gate(_Frame(img2), tpl, m, 70.0, 45.0, exp_wh, params, steps)
    assert steps == []
    with pytest.raises(ValueError, match="tm_tie_g2"):
        TrackerParams(tr_register=False, tm_tie_g2=-0.1)


def test_grey_rival_points_at_the_rival_only_when_the_grey_levels_do():
    # tm_rival_px: the refused match is the bump (ground below it), its rival the target on sky
    from vision.tracker import _grey_rival

    img, tpl = _tie_scene()
    bump, target = (80.0, 45.0), (40.0, 45.0)
    exp_wh = (8.0, 5.0)
    params = TrackerParams(tr_register=False, tm_rival_px=3.0)
    m = MatchResult(True, 0.91, bump, bump, np.eye(2) * 0.01, -np.eye(2), False, 1, None,
                    score2=0.90, uv2=target)
    steps: list[str] = []
    assert _grey_rival(_Frame(img), tpl, m, 52.0, 45.0, exp_wh, params, steps) == target
    raw, raw2 = (float(x) for x in steps[0][len("TM_RIVAL:("):-1].split("/"))
    assert raw < 0.5 <= raw2
    steps = []
    # the rival farther than tm_gate_px from the prediction ...
    assert _grey_rival(_Frame(img), tpl, m, 70.0, 45.0, exp_wh, params, steps) is None
    # ... the match itself like the template (the target is the match, the bump the rival) ...
    m_target = MatchResult(True, 0.91, target, target, np.eye(2) * 0.01, -np.eye(2), False, 1,
                           None, score2=0.90, uv2=bump)
    assert _grey_rival(_Frame(img), tpl, m_target, 52.0, 45.0, exp_wh, params, steps) is None
    # ... a rival unlike the template too (both on the ground) ...
    img2 = img.copy()
    img2[46:, 20:60] = 40
    assert _grey_rival(_Frame(img2), tpl, m, 52.0, 45.0, exp_wh, params, steps) is None
    # ... no rival position, no prediction, or grey-level matching: no pick
    m_none = MatchResult(True, 0.91, bump, bump, np.eye(2) * 0.01, -np.eye(2), False, 1, None,
                         score2=float("nan"))
    assert _grey_rival(_Frame(img), tpl, m_none, 52.0, 45.0, exp_wh, params, steps) is None
    assert _grey_rival(_Frame(img), tpl, m, float("nan"), 45.0, exp_wh, params, steps) is None
    assert _grey_rival(_Frame(img), tpl, m, 52.0, 45.0, exp_wh,
                       TrackerParams(tr_register=False, tm_rival_px=3.0, tm_prefilter="none"), steps) is None
    assert steps == []
    with pytest.raises(ValueError, match="tm_rival_px"):
        TrackerParams(tr_register=False, tm_rival_px=-1.0)


def test_the_mf_measures_the_grey_consistent_rival_of_an_ambiguous_match(seq, monkeypatch):
    # A target on sky and, 12 px below it, a bump of a skyline (the same blob with dark ground
    # under its lower half). TM-inside is made ambiguous with the bump as its best peak (as on
    # ft1 7824 at 250: 0.931 on the bump, 0.926 on the target); the MF then finds both blobs.
    # With tm_rival_px (3 px, the default) the grey levels (sky around the target, as in the
    # template) pick the target's blob; without it (0) the frame has no measurement.
    import vision.tracker as trk

    uv = seq["uv"][1, 0]
    tgt = (float(uv[0]), float(uv[1]))
    bump = (tgt[0] + 2.0, tgt[1] + 12.0)
    rng = np.random.default_rng(3)
    bg = background((480, 752), rng, 170.0, 0.0)
    bg[int(round(bump[1])):, int(bump[0]) - 30:int(bump[0]) + 30] = 60.0  # the ground
    wh = size_at(float(seq["range"][1, 0]))
    img = compose(bg, [tgt, bump], rng, wh, contrast=-100.0, noise=2.0, as_uint8=True)
    real = trk._match

    def ambiguous(frame, tpl, bounds, params, exclude=(), exp_wh=None, gate=True):
        m = real(frame, tpl, bounds, params, exclude, exp_wh, gate)
        if gate or not m.ok:
            return m
        return dataclasses.replace(m, score=0.93, uv=bump, uv_int=(round(bump[0]), round(bump[1])),
                                   score2=0.92, uv2=tgt)

    monkeypatch.setattr(trk, "_match", ambiguous)
    _, r0 = _second_frame(seq, TrackerParams(tr_register=False, tm_rival_px=0.0), img)
    assert not r0.declared and "TM_IN:tm_ambiguous" in r0.detail and "MF:mf_ambiguous(2)" in r0.detail
    assert TrackerParams(tr_register=False).tm_rival_px == 3.0
    _, r = _second_frame(seq, TrackerParams(tr_register=False), img)
    assert r.method == "MF" and "TM_RIVAL:(" in r.detail
    assert np.hypot(r.u - tgt[0], r.v - tgt[1]) < 0.5
