"""``tr_hat_shape``: the hat filter of the tracking-window matches only (beyond the paper).

TM-inside matches local contrast. With the paper's rectangular element a thin dark rim (a
tree line, the edge of a hillside) that runs through the tracking window is local contrast
as strong as the target's and enters the template's footprint next to it; with line
elements (:func:`vision.morphology.line_hat_filter`) a horizontal rim is background and the
target keeps its peak. The wide searches (the detection stripe, TM-outside) and the MF keep
``hat_shape``.
"""

from __future__ import annotations

import numpy as np
import pytest
from vision_synth import C_BC, background, camera, compose, make_sequence, size_at, start_track, template_db

from vision.params import TrackerParams
from vision.tracker import TargetInput, _tm_filter, track_target

CAM = camera()
SELECT = template_db()

# The background registration (tr_register) is off here: vision_synth's backgrounds do not
# move with the camera's rotation, so it would measure a motion the scene does not have
# (tests/vision/test_tracker_register.py renders a world-fixed scene for it).


@pytest.fixture(scope="module")
def seq():
    return make_sequence(np.random.default_rng(7), n=3)


def _rim_frame(seq, rim_dv: float) -> np.ndarray:
    """Frame 1: the target at its truth and a 2-px dark rim ``rim_dv`` px below its centre
    across the whole image (a tree line's top edge seen from afar)."""
    uv = seq["uv"][1, 0]
    rng = np.random.default_rng(3)
    bg = background((480, 752), rng, 170.0, 0.0)
    v_rim = int(round(uv[1] + rim_dv))
    bg[v_rim:v_rim + 2, :] = 70.0
    wh = size_at(float(seq["range"][1, 0]))
    return compose(bg, [tuple(uv)], rng, wh, contrast=-100.0, noise=2.0, as_uint8=True)


def _second(seq, params, img):
    s = start_track(seq, params, SELECT, CAM)
    return track_target(s, seq["t"][1], img, CAM, C_BC, seq["C_nb"][1], "d1",
                        TargetInput(SELECT, seq["rho_n"][1][0]), params)


def test_a_rim_under_the_target_keeps_tm_inside_with_line_elements(seq):
    img = _rim_frame(seq, 5.0)
    uv = seq["uv"][1, 0]
    _, r = _second(seq, TrackerParams(tr_register=False), img)  # tr_hat_shape='lines', the default
    assert r.method == "TM_IN" and r.score > 0.86
    assert np.hypot(r.u - uv[0], r.v - uv[1]) < 0.5
    # the rectangle's filter keeps the rim inside the template's footprint: TM-inside fails
    # (0.54 here) and the MF measures a centroid the rim pulls 2.7 px off
    _, r_rect = _second(seq, TrackerParams(tr_register=False, tr_hat_shape="rect"), img)
    assert r_rect.detail.startswith("TM_IN:below_threshold(") and r_rect.score < 0.7
    assert r_rect.method == "MF" and np.hypot(r_rect.u - uv[0], r_rect.v - uv[1]) > 1.5


def test_only_the_tracking_window_takes_the_window_shape():
    tpl = np.full((11, 15), 200, np.uint8)
    tpl[3:8, 4:11] = 40
    exp_wh = (8.0, 5.0)
    p = TrackerParams(tr_register=False)
    assert (p.hat_shape, p.tr_hat_shape) == ("rect", "lines")
    hat_win, _ = _tm_filter(tpl, exp_wh, p, window=True)
    hat_wide, raw_min = _tm_filter(tpl, exp_wh, p)
    assert hat_win[2:] == ("lines",) and len(hat_wide) == 2 and raw_min == p.tm_raw_min
    # 'same' follows hat_shape in both
    q = TrackerParams(tr_register=False, tr_hat_shape="same")
    assert _tm_filter(tpl, exp_wh, q, window=True) == _tm_filter(tpl, exp_wh, q)
    r = TrackerParams(tr_register=False, hat_shape="lines", tr_hat_shape="rect")
    assert len(_tm_filter(tpl, exp_wh, r, window=True)[0]) == 2
    assert _tm_filter(tpl, exp_wh, r)[0][2:] == ("lines",)
    with pytest.raises(ValueError, match="tr_hat_shape"):
        TrackerParams(tr_register=False, tr_hat_shape="disc")
