"""Peak uniqueness (``tm_unique``), distinct template updates and target identities.

Beyond the paper: a template-matching success must be the only peak above the threshold in
its window (as the MF must have exactly one candidate), an eq. (7) update must give a template
that is distinctive in its own frame, and with several targets a measurement must fit its own
target's navigation hint better than another target's.
"""

from __future__ import annotations

import numpy as np
import pytest
from vision_synth import C_BC, background, camera, compose, make_sequence, template_db

from vision.matching import match_template, second_peak
from vision.params import TrackerParams
from vision.tracker import TargetInput, Tracker, TrackState, track_target

CAM = camera()
SELECT = template_db()

# The background registration (tr_register) is off here: vision_synth's backgrounds do not
# move with the camera's rotation, so it would measure a motion the scene does not have
# (tests/vision/test_tracker_register.py renders a world-fixed scene for it).


# ------------------------------------------------------------------ second_peak / score2
def test_second_peak_ignores_the_main_lobe_and_nan():
    s = np.full((20, 30), 0.1)
    s[5, 5], s[5, 6], s[15, 25] = 0.95, 0.9, 0.7
    s[0, 0] = np.nan
    assert second_peak(s, (5, 5), 3.0) == pytest.approx(0.7)  # (5, 6) is in the main lobe
    assert second_peak(s, (5, 5), 0.5) == pytest.approx(0.9)
    assert np.isnan(second_peak(s, (5, 5), 100.0))  # nothing outside
    with pytest.raises(ValueError, match="radius_px"):
        second_peak(s, (5, 5), -1.0)


def test_second_peak_reports_its_position():
    s = np.full((20, 30), 0.1)
    s[5, 5], s[5, 6], s[15, 25] = 0.95, 0.9, 0.7
    v, rc = second_peak(s, (5, 5), 3.0, return_position=True)
    assert v == pytest.approx(0.7) and rc == (15, 25)
    v, rc = second_peak(s, (5, 5), 100.0, return_position=True)
    assert np.isnan(v) and rc is None


def test_match_reports_the_second_target_as_score2():
    rng = np.random.default_rng(2)
    img = compose(background((120, 160), rng, gradient=0.0), [(50.0, 60.0), (110.0, 60.0)],
                  rng, (15.0, 10.0), contrast=-100.0, noise=1.0)
    tpl = img[55:66, 42:59].copy()
    one = match_template(img, tpl)
    assert np.isnan(one.score2)  # not asked for
    m = match_template(img, tpl, unique_radius_px=15.0)
    assert m.score > 0.95 and m.score2 > 0.9  # the twin 60 px away
    # uv2: the other twin's centre (integer position), whichever of the two won
    assert {round(m.uv[0] / 10), round(m.uv2[0] / 10)} == {5, 11}
    assert abs(m.uv2[1] - 60.0) <= 1.0 and abs(abs(m.uv2[0] - m.uv[0]) - 60.0) <= 1.0
    assert np.isnan(one.uv2[0])
    lone = match_template(img[:, :85], tpl, unique_radius_px=15.0)
    assert lone.score > 0.95 and lone.score2 < 0.6


# ------------------------------------------------------------------ TM-inside uniqueness
@pytest.fixture(scope="module")
def seq():
    return make_sequence(np.random.default_rng(7), n=3)


def _track_state(seq, params):
    s, r = track_target(TrackState(), seq["t"][0], seq["frames"][0], CAM, C_BC, seq["C_nb"][0],
                        "d1", TargetInput(SELECT, seq["rho_n"][0][0]), params)
    assert s.mode == "track" and r.method == "DET"
    return s


@pytest.mark.parametrize("unique", [True, False])
def test_a_twin_in_the_window_makes_tm_inside_ambiguous(seq, unique):
    params = TrackerParams(tr_register=False, tm_unique=unique)
    s = _track_state(seq, params)
    uv = seq["uv"][1, 0]
    rng = np.random.default_rng(3)
    # The target and an identical object 20 px to its right, both inside the 50x50 window.
    img = compose(background((480, 752), rng, 170.0, 40.0), [tuple(uv), (uv[0] + 20, uv[1])],
                  rng, (10.0, 6.7), contrast=-100.0, noise=3.0, as_uint8=True)
    _, r = track_target(s, seq["t"][1], img, CAM, C_BC, seq["C_nb"][1], "d1",
                        TargetInput(SELECT, seq["rho_n"][1][0]), params)
    if unique:
        assert "TM_IN:tm_ambiguous(" in r.detail
        assert r.method != "TM_IN"
        if not r.declared:
            assert r.reason in ("mf_ambiguous", "tm_ambiguous", "mf_none")
    else:
        assert r.method == "TM_IN" and r.detail.startswith("TM_IN:ok")


def _twin_frame(seq, at_target, beside, size_beside):
    """The frame-1 image with an object of the template's size at ``at_target`` and a
    look-alike of another size ``beside`` (both inside the 50x50 window)."""
    rng = np.random.default_rng(3)
    img = compose(background((480, 752), rng, 170.0, 40.0), [at_target], rng, (10.0, 6.7),
                  contrast=-100.0, noise=3.0)
    return compose(img, [beside], rng, size_beside, contrast=-100.0, noise=0.0, as_uint8=True)


@pytest.mark.parametrize("margin", [0.02, 0.0])
def test_a_clear_best_peak_at_the_prediction_resolves_the_ambiguity(seq, margin):
    """tm_resolve_margin: the template's best fit is also where the motion predicts it."""
    params = TrackerParams(tr_register=False, tm_resolve_margin=margin)
    s = _track_state(seq, params)
    uv = seq["uv"][1, 0]
    img = _twin_frame(seq, tuple(uv), (uv[0] + 20, uv[1]), (13.0, 9.0))
    _, r = track_target(s, seq["t"][1], img, CAM, C_BC, seq["C_nb"][1], "d1",
                        TargetInput(SELECT, seq["rho_n"][1][0]), params)
    if margin > 0:
        assert "TM_IN:resolved(" in r.detail and r.method == "TM_IN"
        assert np.hypot(*(np.asarray(r.uv) - uv)) < 1.0
    else:
        assert "TM_IN:tm_ambiguous(" in r.detail and r.method != "TM_IN"


def test_the_ambiguity_stays_when_the_prediction_favours_the_rival_or_has_coasted(seq):
    import dataclasses

    params = TrackerParams(tr_register=False, tm_resolve_margin=0.02)
    s = _track_state(seq, params)
    uv = seq["uv"][1, 0]
    args = (seq["t"][1],)
    rest = (CAM, C_BC, seq["C_nb"][1], "d1", TargetInput(SELECT, seq["rho_n"][1][0]), params)
    # the better fit 20 px from the prediction, the look-alike on it: not resolved
    img = _twin_frame(seq, (uv[0] + 20, uv[1]), tuple(uv), (13.0, 9.0))
    _, r = track_target(s, *args, img, *rest)
    assert "TM_IN:tm_ambiguous(" in r.detail and "resolved" not in r.detail
    # the resolvable frame, but the previous frame failed (the prediction has coasted)
    img = _twin_frame(seq, tuple(uv), (uv[0] + 20, uv[1]), (13.0, 9.0))
    _, r = track_target(dataclasses.replace(s, n_fail=1), *args, img, *rest)
    assert "TM_IN:tm_ambiguous(" in r.detail and "resolved" not in r.detail


@pytest.mark.parametrize("shape", ["rect", "lines"])
def test_an_update_on_a_ridge_is_refused(shape):
    """A template dominated by a dark line (a horizon, a wire) matches all along it.

    In the rectangle's local contrast the line is as strong as the target; the line
    elements of ``tr_hat_shape='lines'`` (the default) make a horizontal line background,
    so the cut is the faint target alone, distinct, and TM-inside cannot slide along the
    line either (both use the window's shape)."""
    from vision.template import update_template
    from vision.tracker import _distinct_update, _make_frame

    rng = np.random.default_rng(4)
    params = TrackerParams(tr_register=False, tr_hat_shape=shape)
    bounds = (300.0, 349.0, 215.0, 264.0)
    exp_wh = (10.0, 6.7)
    bg = background((480, 752), rng, 170.0, 0.0)
    bg[238:241, :] -= 60.0  # the line through the window
    # A faint target on the line: the cut is mostly line.
    ridge = compose(bg, [(325.0, 239.0)], rng, exp_wh, contrast=-15.0, noise=1.0)
    # A strong target off the line: the cut is the target.
    clean = compose(background((480, 752), rng, 170.0, 0.0), [(325.0, 239.0)], rng, exp_wh,
                    contrast=-100.0, noise=1.0)
    for img, distinct in ((ridge, shape == "lines"), (clean, True)):
        frame = _make_frame(1.0, img, CAM, C_BC, np.eye(3), None)
        upd = update_template(frame.image, (325.0, 239.0), (17, 13), exp_wh, "none")
        assert upd.ok
        out = _distinct_update(frame, upd, bounds, params, (), exp_wh)
        assert out.ok is distinct, out
        if not distinct:
            assert out.reason == "not_distinct" and out.template is None


# ------------------------------------------------------------------ identities
def _two(seq, k, frame=None, select_b=SELECT):
    return (seq["t"][k], seq["frames"][k] if frame is None else frame, CAM, C_BC,
            seq["C_nb"][k], {"a": TargetInput(SELECT, seq["rho_n"][k][0]),
                             "b": TargetInput(select_b, seq["rho_n"][k][1])})


def _frame_with(seq, k, which):
    rng = np.random.default_rng(100 + k)
    uvs = [tuple(seq["uv"][k, j]) for j in which]
    return compose(background((480, 752), rng, gradient=40.0, clutter=6.0), uvs, rng,
                   (10.0, 6.7), contrast=-100.0, noise=3.0, as_uint8=True)


def _no_template(range_m):
    return None


@pytest.fixture(scope="module")
def seq2():
    seq = make_sequence(np.random.default_rng(6), n=6, n_targets=2)
    assert seq["in_fov"].all()
    return seq


def test_a_lone_detection_of_the_other_target_is_refused(seq2):
    trk = Tracker(TrackerParams(tr_register=False))
    for k in range(3):  # both tracked; their common offset measured − hint is remembered
        out = trk.step(*_two(seq2, k, _frame_with(seq2, k, [0, 1])))
        assert out["a"].declared and out["b"].declared
    # From now on b has a hint but no template (it cannot be detected), and a is detected
    # alone; only b is visible: a's detection would find b's blob.
    trk.reset()
    out = trk.step(*_two(seq2, 3, _frame_with(seq2, 3, [1]), _no_template))
    assert not out["a"].declared and out["a"].reason == "assoc_other_target"
    assert "ASSOC:closer_to(b)" in out["a"].detail
    assert trk.states["a"].mode == "detect"
    # a visible again: detected (its own hint fits).
    out = trk.step(*_two(seq2, 4, _frame_with(seq2, 4, [0, 1]), _no_template))
    assert out["a"].declared
    uv = seq2["uv"][4, 0]
    assert np.hypot(out["a"].u - uv[0], out["a"].v - uv[1]) < 1.0


def test_a_lone_detection_without_a_known_offset_is_not_trusted(seq2):
    # First frame, no offset measured yet, another target hinted in view: one peak fits
    # either hint, so no identity can be given to it.
    out = Tracker().step(*_two(seq2, 0, _frame_with(seq2, 0, [0]), _no_template))
    assert not out["a"].declared and out["a"].reason == "assoc_other_target"
    assert "ASSOC:no_offset(b)@(" in out["a"].detail
    # Alone (no other hint), the paper's detection.
    out = Tracker().step(seq2["t"][0], _frame_with(seq2, 0, [0]), CAM, C_BC, seq2["C_nb"][0],
                         {"a": TargetInput(SELECT, seq2["rho_n"][0][0])})
    assert out["a"].declared


def test_a_track_that_jumps_to_the_other_target_is_refused(seq2):
    trk = Tracker(TrackerParams(tr_register=False, W_out_scale=0.0, tm_out_outside_fov=True))
    for k in range(2):
        out = trk.step(*_two(seq2, k, _frame_with(seq2, k, [0, 1])))
        assert out["a"].declared and out["b"].declared
    # a's blob vanishes; a is served first, and its whole-image TM-outside (W_out_scale=0,
    # the paper's) finds b's blob before b claims it.
    out = trk.step(*_two(seq2, 2, _frame_with(seq2, 2, [1])))
    assert not out["a"].declared and out["b"].declared
    assert out["a"].reason in ("assoc_other_target", "mf_none"), out["a"].detail
    if "TM_OUT:ok" in out["a"].detail:
        assert out["a"].reason == "assoc_other_target"
    assert trk.states["a"].n_fail == 1


def test_assoc_memory_is_a_validated_parameter():
    assert TrackerParams(tr_register=False).assoc_memory_s == 10.0
    with pytest.raises(ValueError, match="assoc_memory_s"):
        TrackerParams(tr_register=False, assoc_memory_s=-1.0)
    assert TrackerParams(tr_register=False).replace_from_strings(["tm_unique=false"]).tm_unique is False


# ------------------------------------------------------------------ det_mf_confirm
def _on_a_step(seq, twin=False):
    """The target just above a sky/terrain step: its grey-level NCC fails the gate."""
    uv = seq["uv"][0, 0]
    rng = np.random.default_rng(5)
    bg = background((480, 752), rng, 170.0, 0.0)
    bg[int(uv[1]) + 2:, :] -= 80.0
    centres = [tuple(uv)] + ([(uv[0] + 200.0, uv[1])] if twin else [])
    return compose(bg, centres, rng, (10.0, 6.7), contrast=-50.0, noise=2.0, as_uint8=True)


def _detect(seq, img, params):
    return track_target(TrackState(), 0.0, img, CAM, C_BC, seq["C_nb"][0], "d1",
                        TargetInput(SELECT, seq["rho_n"][0][0]), params)


def test_det_mf_confirm_accepts_a_gated_peak_the_mf_confirms(seq):
    img = _on_a_step(seq)
    _, off = _detect(seq, img, TrackerParams(tr_register=False))
    assert off.reason == "below_threshold" and off.score < 0.5  # the grey-level gate
    s, on = _detect(seq, img, TrackerParams(tr_register=False, det_mf_confirm=True))
    assert on.method == "DET" and on.detail.endswith(":mf_confirmed"), on.detail
    uv = seq["uv"][0, 0]
    assert np.hypot(on.u - uv[0], on.v - uv[1]) < 0.5 and s.mode == "track"


def test_det_mf_confirm_needs_a_unique_peak(seq):
    # A look-alike in the same stripe: the ungated peak is not unique, nothing is declared.
    _, r = _detect(seq, _on_a_step(seq, twin=True), TrackerParams(tr_register=False, det_mf_confirm=True))
    assert not r.declared and r.reason == "below_threshold"


def test_det_mf_confirm_needs_the_mf_to_agree(seq):
    # MF unable to confirm (its SNR requirement out of reach): nothing is declared.
    _, r = _detect(seq, _on_a_step(seq), TrackerParams(tr_register=False, det_mf_confirm=True, mf_min_snr=1e4))
    assert not r.declared and r.reason == "below_threshold"


# ------------------------------------------------------------------ assoc_hint_check off
def test_without_the_hint_check_a_lone_detection_takes_the_other_target(seq2):
    trk = Tracker(TrackerParams(tr_register=False, assoc_hint_check=False))
    out = trk.step(*_two(seq2, 0, _frame_with(seq2, 0, [1]), _no_template))
    # Only b is in the image; a alone is detected on it (the identity swap the check stops).
    assert out["a"].declared
    uv_b = seq2["uv"][0, 1]
    assert np.hypot(out["a"].u - uv_b[0], out["a"].v - uv_b[1]) < 1.0


# ------------------------------------------------------------------ recenter='anchor'
def test_anchor_recentring_cuts_updates_on_the_database_template():
    seq = make_sequence(np.random.default_rng(12), n=10)
    params = TrackerParams(tr_register=False, tau_upd=0.999, recenter="anchor")  # renew at every TM-inside
    trk = Tracker(params if params is not None else TrackerParams(tr_register=False))
    errs, notes = [], []
    for k in range(10):
        r = trk.step(seq["t"][k], seq["frames"][k], CAM, C_BC, seq["C_nb"][k],
                     {"d1": TargetInput(SELECT, seq["rho_n"][k][0])})["d1"]
        assert r.declared, r.detail
        errs.append(np.hypot(r.u - seq["uv"][k, 0, 0], r.v - seq["uv"][k, 0, 1]))
        notes.append(r.detail)
    assert sum("RECENTER:anchor(" in d for d in notes) >= 5, notes
    assert max(errs) < 0.5, errs
    # A template the anchor does not fit (a low floor for it impossible to meet) is cut at
    # the measurement.
    trk = Tracker(params.replace(recenter_anchor_min=1.0))
    for k in range(3):
        r = trk.step(seq["t"][k], seq["frames"][k], CAM, C_BC, seq["C_nb"][k],
                     {"d1": TargetInput(SELECT, seq["rho_n"][k][0])})["d1"]
    assert "RECENTER:anchor_rejected" in r.detail


# ------------------------------------------------------------------ mf_verify_snr
def _mf_frame():
    from vision_synth import size_at

    seq = make_sequence(np.random.default_rng(1), n=6)
    frames = list(seq["frames"])
    uv, r = seq["uv"][4, 0], seq["range"][4, 0]
    rng = np.random.default_rng(3)
    img = compose(background((480, 752), rng, 40.0, 6.0), [tuple(uv)], rng, size_at(r),
                  contrast=-100.0, noise=3.0)
    yy, xx = np.mgrid[0:480, 0:752]
    img = img + 70.0 * np.exp(-((xx - uv[0] - 6) ** 2 + (yy - uv[1]) ** 2) / 32.0)  # a cloud
    frames[4] = np.clip(img, 0, 255).astype(np.uint8)
    return seq, frames


def _run_mf(params):
    seq, frames = _mf_frame()
    trk = Tracker(params if params is not None else TrackerParams(tr_register=False))
    for k in range(5):
        r = trk.step(seq["t"][k], frames[k], CAM, C_BC, seq["C_nb"][k],
                     {"d1": TargetInput(SELECT, seq["rho_n"][k][0])})["d1"]
    return r


@pytest.mark.parametrize("snr_bar, accepted", [(0.0, False), (5.0, True), (1e4, False)])
def test_mf_verify_snr_exempts_salient_blobs(snr_bar, accepted):
    base = TrackerParams(tr_register=False, tm_prefilter="none")
    plain = _run_mf(base)
    assert plain.method == "MF" and plain.snr > 5.0, plain.detail  # the MF rescue
    # An impossible resemblance bar refuses the blob, unless its SNR exempts it.
    r = _run_mf(base.replace(mf_verify_min=1.0, mf_verify_snr=snr_bar))
    assert (r.method == "MF") is accepted, r.detail
    if not accepted:
        assert "MF_VERIFY:below(" in r.detail
    with pytest.raises(ValueError, match="mf_verify_snr"):
        TrackerParams(tr_register=False, mf_verify_snr=-1.0)
