"""A detection attached to an extended structure (``det_attach_gamma``, beyond the paper).

A stripe peak just above τ_det on a skyline bump or a ridge's tip starts a track on clutter;
such a peak is the end of a region of the image that goes on
(:func:`vision.morphology.is_attached`), and below ``det_attach_gamma`` it is refused
(``det_attached``). In the synthetic scene the target touches a straight skyline and matches
the database template at γ ≈ 0.30 only, and the stripe's best peak is a point of the skyline
itself (γ ≈ 0.32); τ_det is lowered to 0.3 to reach the rule. The refusal fails without the
rule (``det_attach_gamma=0``), which takes that skyline point.
"""

from __future__ import annotations

import numpy as np
import pytest
from vision_synth import C_BC, background, camera, compose, make_sequence, size_at, template_db

from vision.params import TrackerParams
from vision.tracker import TargetInput, TrackState, track_target

CAM = camera()
SELECT = template_db()


@pytest.fixture(scope="module")
def seq():
    return make_sequence(np.random.default_rng(11), n=1)


def _frame(seq, skyline: bool):
    """The target at its true position; with ``skyline``, dark terrain from its lower edge."""
    uv = seq["uv"][0, 0]
    w, h = size_at(float(np.linalg.norm(seq["rho_n"][0][0])))
    rng = np.random.default_rng(5)
    bg = background((480, 752), rng, 170.0, 40.0)
    if skyline:
        bg[int(round(uv[1] + h / 2)):, :] -= 100.0
    return compose(bg, [tuple(uv)], rng, (w, h), contrast=-100.0, noise=2.0, as_uint8=True)


def _detect(seq, img, params):
    return track_target(TrackState(), seq["t"][0], img, CAM, C_BC, seq["C_nb"][0], "d1",
                        TargetInput(SELECT, seq["rho_n"][0][0]), params)


@pytest.mark.parametrize("gamma", [0.5, 0.0])
def test_a_peak_on_the_skyline_below_the_bar_is_refused(seq, gamma):
    params = TrackerParams(tau_det=0.3, det_attach_gamma=gamma)
    s, r = _detect(seq, _frame(seq, skyline=True), params)
    if gamma > 0:
        assert r.method == "NONE" and r.reason == "det_attached", r.detail
        assert r.detail.startswith("DET:det_attached(0.3")
        assert s.mode == "detect" and s.n_det_fail == 1  # a stripe searched in vain
    else:  # the paper's check: a track starts on the skyline, away from the target
        assert r.method == "DET" and 0.3 < r.score < 0.5 and s.mode == "track", r.detail
        w, h = size_at(float(np.linalg.norm(seq["rho_n"][0][0])))
        assert abs(r.v - (seq["uv"][0, 0][1] + h / 2)) < 4.0  # on the skyline's edge
        assert abs(r.u - seq["uv"][0, 0][0]) > 20.0


def test_a_start_at_a_known_position_is_not_gated(seq):
    """``Tracker.start`` is told where the target is: the stripe rule does not apply."""
    from vision.tracker import Tracker

    trk = Tracker(TrackerParams(tau_det=0.25, det_attach_gamma=0.5))
    r = trk.start(seq["t"][0], _frame(seq, skyline=True), CAM, C_BC, seq["C_nb"][0], "d1",
                  TargetInput(SELECT, seq["rho_n"][0][0]), seq["uv"][0, 0])
    assert r.method == "DET" and r.detail.endswith(":start") and r.score < 0.5, r.detail


def test_an_isolated_peak_is_kept_whatever_its_score(seq):
    # γ ≈ 0.96 against a bar of 0.99: below the bar, but not attached
    s, r = _detect(seq, _frame(seq, skyline=False), TrackerParams(det_attach_gamma=0.99))
    assert r.method == "DET" and 0.9 < r.score < 0.99 and s.mode == "track", r.detail


def test_the_bar_is_validated():
    assert TrackerParams().det_attach_gamma == 0.88
    assert TrackerParams().replace_from_strings(["det_attach_gamma=0"]).det_attach_gamma == 0.0
    with pytest.raises(ValueError, match="det_attach_gamma"):
        TrackerParams(det_attach_gamma=1.5)
