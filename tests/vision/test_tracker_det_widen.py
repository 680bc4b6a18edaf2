"""The widened detection stripe after failed searches (``det_widen``, beyond the paper).

After a turn, the autopilot's tilt error can put the target 50–270 px off the hinted row, out of
the paper's stripe (``W_v_det``); once a search of the stripe has failed, the next detection
searches ``det_widen × W_v_det`` rows instead, and a success (a track) returns to the paper's
stripe.
"""

from __future__ import annotations

import numpy as np
import pytest
from vision_synth import C_BC, camera, euler, make_sequence, template_db

from vision.hints import predict_detection
from vision.params import TrackerParams
from vision.tracker import TargetInput, TrackState, track_target

CAM = camera()
SELECT = template_db()


@pytest.fixture(scope="module")
def seq():
    return make_sequence(np.random.default_rng(11), n=4)


def _tilted(seq, k, deg):
    """The frame's coarse attitude with an extra pitch error of ``deg`` degrees, and the
    hinted row's offset from the target's true row that it gives (px)."""
    C = seq["C_nb"][k] @ euler(0.0, np.deg2rad(deg), 0.0)
    hint = predict_detection(seq["rho_n"][k][0], C, C_BC, CAM)
    return C, float(hint.v_pr - seq["uv"][k, 0, 1])


def _detect(seq, k, C, state, params):
    return track_target(state, seq["t"][k], seq["frames"][k], CAM, C_BC, C, "d1",
                        TargetInput(SELECT, seq["rho_n"][k][0]), params)


@pytest.mark.parametrize("widen", [1.0, 3.0])
def test_a_failed_search_widens_the_next_stripe(seq, widen):
    params = TrackerParams(W_v_det=100, det_widen=widen)
    C0, off0 = _tilted(seq, 0, 6.0)
    C1, off1 = _tilted(seq, 1, 6.0)
    # The target is outside the paper's ±50 px but inside the widened ±150 px.
    assert 70.0 < abs(off0) < 130.0 and 70.0 < abs(off1) < 130.0, (off0, off1)
    s, r = _detect(seq, 0, C0, TrackState(), params)
    assert r.method == "NONE" and s.mode == "detect" and s.n_det_fail == 1, r.detail
    s, r = _detect(seq, 1, C1, s, params)
    if widen == 1.0:  # the paper's stripe only: it misses again
        assert r.method == "NONE" and s.n_det_fail == 2, r.detail
    else:
        assert r.method == "DET" and s.mode == "track", r.detail
        assert np.hypot(*(np.array([r.u, r.v]) - seq["uv"][1, 0])) < 2.0
        assert s.n_det_fail == 0  # back to the paper's stripe on the next detection


def test_the_first_search_uses_the_papers_stripe(seq):
    # No failure yet: the widened stripe is not used even though it would find the target.
    C0, off0 = _tilted(seq, 0, 6.0)
    assert 70.0 < abs(off0) < 130.0
    params = TrackerParams(W_v_det=100, det_widen=3.0, det_widen_after=1)
    _, r = _detect(seq, 0, C0, TrackState(), params)
    assert r.method == "NONE"
    _, r = _detect(seq, 0, C0, TrackState(n_det_fail=1), params)
    assert r.method == "DET"
    # det_widen_after=2: one failure is not enough
    late = TrackerParams(W_v_det=100, det_widen=3.0, det_widen_after=2)
    _, r = _detect(seq, 0, C0, TrackState(n_det_fail=1), late)
    assert r.method == "NONE"


def test_stripe_outside_the_image_does_not_count_as_a_search(seq):
    # 60 m above at 80 m: the stripe is off the image; nothing was searched.
    s, r = track_target(TrackState(), 0.0, seq["frames"][0], CAM, C_BC, seq["C_nb"][0], "d1",
                        TargetInput(SELECT, np.array([80.0, 0.0, -60.0])), TrackerParams())
    assert r.reason == "empty_stripe" and s.n_det_fail == 0


@pytest.mark.parametrize("kv", [{"det_widen": 0.5}, {"det_widen_after": 0}])
def test_det_widen_validation(kv):
    with pytest.raises(ValueError, match=next(iter(kv))):
        TrackerParams(**kv)


@pytest.mark.parametrize("deg", [12.0, 25.0])
def test_after_two_failed_searches_every_row_is_searched(seq, deg):
    """``det_full_after`` (2): the hinted row 210 px off the target (out of the 300-px stripe)
    or 470 px (off the image: the stripe would be empty) — the third search finds it."""
    C0, off0 = _tilted(seq, 0, deg)
    assert abs(off0) > 200.0, off0
    params = TrackerParams(W_v_det=100, det_widen=3.0)
    assert params.det_full_after == 2
    _, r = _detect(seq, 0, C0, TrackState(n_det_fail=1), params)
    assert r.method == "NONE" and r.reason in ("below_threshold", "empty_stripe"), r.detail
    s, r = _detect(seq, 0, C0, TrackState(n_det_fail=2), params)
    assert r.method == "DET" and s.mode == "track", r.detail
    assert np.hypot(*(np.array([r.u, r.v]) - seq["uv"][0, 0])) < 2.0
    _, r = _detect(seq, 0, C0, TrackState(n_det_fail=2), params.replace(det_full_after=0))
    assert r.method == "NONE"


def test_a_deletion_leaves_the_failed_searches_that_widen_the_stripe():
    """``det_widen_deleted``: the state after a deletion (by N_d failures or by the lock
    test) already counts ``det_widen_after`` failed searches."""
    from vision.tracker import _deleted

    st = TrackState(n_upd=7, n_det_fail=0, mode="track")
    on = _deleted(st, TrackerParams(det_widen_after=1), None, float("nan"))
    assert on.mode == "detect" and on.n_det_fail == 1 and on.n_upd == 7
    assert _deleted(st, TrackerParams(det_widen_deleted=False), None, float("nan")).n_det_fail == 0
    assert _deleted(st, TrackerParams(det_widen_after=2), None, float("nan")).n_det_fail == 2


@pytest.mark.parametrize("n_targets", [1, 2])
def test_with_several_targets_a_deletion_leaves_no_failed_search(n_targets):
    """``det_widen_deleted`` is for one target: with several, the joint detection in the taller
    stripe also finds the other deputies' candidates and is ambiguous more often (ft1-2dep
    8931: CD 74.3 → 69.4 % with it). A track lost on blank frames is deleted after ``N_d``
    failures; the next detection then searches the taller stripe only with one target."""
    from vision.tracker import Tracker

    s = make_sequence(np.random.default_rng(12), n=5, n_targets=n_targets)
    trk = Tracker(TrackerParams())
    tg = {f"d{j + 1}": TargetInput(SELECT, s["rho_n"][0][j]) for j in range(n_targets)}
    r0 = trk.step(s["t"][0], s["frames"][0], CAM, C_BC, s["C_nb"][0], tg)
    assert r0["d1"].method == "DET", r0["d1"].detail
    blank = np.full_like(s["frames"][0], 170)
    for k in range(1, 4):
        tg = {f"d{j + 1}": TargetInput(SELECT, s["rho_n"][k][j]) for j in range(n_targets)}
        out = trk.step(s["t"][k], blank, CAM, C_BC, s["C_nb"][k], tg)
    assert "TRACK_DELETED(3)" in out["d1"].detail
    assert trk.states["d1"].n_det_fail == (1 if n_targets == 1 else 0)
