"""Tests of the front-end additions made for the flight pipeline (docs/vision.md, "our additions"):

local-contrast matching with the grey-level gate, the morphological filter's peak-SNR test,
the velocity-aided tracking prediction, the bounded TM-outside search and its skip when the
target has left the image, the remembered detection template, the template renewal after MF,
and :meth:`Tracker.start`.
"""

from __future__ import annotations

import numpy as np
import pytest
from vision_synth import (
    C_BC,
    background,
    camera,
    clean_template,
    compose,
    make_sequence,
    size_at,
    template_db,
)

from vision.matching import hat_response, match_template
from vision.metrics import evaluate
from vision.morphology import morphological_detect
from vision.params import TrackerParams
from vision.tracker import TargetInput, Tracker, TrackState, track_target

CAM = camera()
SELECT = template_db()

# The background registration (tr_register) is off here: vision_synth's backgrounds do not
# move with the camera's rotation, so it would measure a motion the scene does not have
# (tests/vision/test_tracker_register.py renders a world-fixed scene for it).


def _run(seq, params=None, rates=None, frames=None):
    trk = Tracker(params if params is not None else TrackerParams(tr_register=False))
    out = []
    frames = seq["frames"] if frames is None else frames
    for k in range(len(seq["t"])):
        rate = None if rates is None else rates[k]
        res = trk.step(seq["t"][k], frames[k], CAM, C_BC, seq["C_nb"][k],
                       {"d1": TargetInput(SELECT, seq["rho_n"][k][0], rho_n_rate=rate)})
        out.append(res["d1"])
    return trk, out


# ------------------------------------------------------------------ local-contrast matching
def test_hat_response_polarities():
    img = np.full((21, 21), 100.0, np.float32)
    img[9:12, 9:12] = 40.0  # dark blob
    img[2:4, 2:4] = 180.0  # bright blob
    dark = hat_response(img, (7, 7), "dark")
    bright = hat_response(img, (7, 7), "bright")
    assert dark[10, 10] == pytest.approx(60.0) and dark[2, 2] == 0.0
    assert bright[2, 2] == pytest.approx(80.0) and bright[10, 10] == 0.0
    with pytest.raises(ValueError, match="polarity"):
        hat_response(img, (7, 7), "both")


def test_hat_matching_ignores_a_horizon_behind_the_target():
    # Template on plain sky; in the frame the target sits on a horizon (sky above, dark
    # ground below). Grey-level NCC is dragged down by the edge, local contrast is not.
    rng = np.random.default_rng(0)
    tpl = clean_template(size_at(80.0), contrast=-100.0, level=170.0)
    bg = background((120, 160), rng, level=170.0, gradient=0.0)
    bg[62:, :] -= 90.0
    uv = (80.3, 61.6)
    img = compose(bg, [uv], rng, size_at(80.0), contrast=-60.0, noise=2.0)
    bounds = (uv[0] - 6, uv[0] + 6, uv[1] - 6, uv[1] + 6)
    raw = match_template(img, tpl, bounds)
    hat = match_template(img, tpl, bounds, hat=((19, 13), "dark"))
    assert hat.ok and hat.score > 0.9 > raw.score
    assert np.hypot(hat.uv[0] - uv[0], hat.uv[1] - uv[1]) < 0.5


def test_grey_level_gate_semantics():
    rng = np.random.default_rng(1)
    tpl = clean_template(size_at(80.0), contrast=-100.0, level=170.0)
    img = compose(background((80, 120), rng, 170.0, 20.0), [(60.3, 40.2)], rng, size_at(80.0),
                  contrast=-100.0, noise=3.0)
    bounds = (50.0, 70.0, 30.0, 50.0)
    hat = ((19, 13), "dark")
    free = match_template(img, tpl, bounds, hat=hat)
    raw = match_template(img, tpl, bounds)
    open_gate = match_template(img, tpl, bounds, hat=hat, raw_min=-1.0)
    assert open_gate.score == free.score and open_gate.uv == free.uv
    # A gate nothing passes: every position keeps the lower of its two scores (finite, so
    # the tracker reports "below threshold" with a meaningful score).
    shut = match_template(img, tpl, bounds, hat=hat, raw_min=1.0)
    assert shut.ok and np.isfinite(shut.score)
    assert shut.score <= min(free.score, raw.score) + 1e-6


# ------------------------------------------------------------------ morphological filter
def test_mf_min_snr_drops_a_faint_blob_and_keeps_a_strong_one():
    rng = np.random.default_rng(2)
    bg = background((100, 100), rng, 150.0, 0.0)
    img = compose(bg, [(30.0, 50.0)], rng, (6.0, 4.0), contrast=-12.0, noise=1.0, kind="ellipse")
    img = compose(img, [(70.0, 50.0)], rng, (6.0, 4.0), contrast=-80.0, noise=0.0,
                  kind="ellipse", blur=0.0)
    kw = dict(expected_wh_px=(6.0, 4.0), polarity="dark", min_blob_frac=0.05)
    both = morphological_detect(img, (10.0, 90.0, 30.0, 70.0), **kw)
    assert both.reason == "mf_ambiguous"
    strong = morphological_detect(img, (10.0, 90.0, 30.0, 70.0), min_snr=20.0, **kw)
    assert strong.ok and abs(strong.uv[0] - 70.0) < 0.5
    none = morphological_detect(img, (10.0, 50.0, 30.0, 70.0), min_snr=20.0, **kw)
    assert not none.ok and none.reason == "mf_none"


# ------------------------------------------------------------------ prediction and search
def test_velocity_hint_keeps_a_fast_target_inside_the_window():
    # 3.5 m/frame lateral at 80 m: ~44 px per frame. The rate from the hint is exact here.
    seq = make_sequence(np.random.default_rng(3), n=10, east_rate=3.5)
    rates = [np.gradient(seq["rho_n"][:, 0], axis=0)[k] for k in range(10)]
    _, with_rate = _run(seq, TrackerParams(tr_register=False), rates)
    _, eq4 = _run(seq, TrackerParams(tr_register=False, tr_relative_motion=False, tr_innov_carry=0.0))
    assert [r.method for r in with_rate[1:]] == ["TM_IN"] * 9
    assert all(r.method != "TM_IN" for r in eq4[1:])
    # eq. (4) with the innovation carry learns the unexplained motion from the TM-outside
    # matches and brings the window back onto it after two of them
    _, carried = _run(seq, TrackerParams(tr_register=False, tr_relative_motion=False, tr_innov_carry=0.5))
    assert [r.method for r in carried[1:3]] == ["TM_OUT"] * 2
    assert sum(r.method == "TM_IN" for r in carried[3:]) >= 5
    in_fov, ut, vt = seq["in_fov"][:, 0], seq["uv"][:, 0, 0], seq["uv"][:, 0, 1]
    assert evaluate(with_rate, in_fov, ut, vt).CD == 100.0


def test_tm_outside_searches_a_bounded_window_unless_told_otherwise():
    seq = make_sequence(np.random.default_rng(4), n=3)
    s, r = track_target(TrackState(), 0.0, seq["frames"][0], CAM, C_BC, seq["C_nb"][0], "d1",
                        TargetInput(SELECT, seq["rho_n"][0][0]), TrackerParams(tr_register=False))
    assert r.method == "DET"
    # Frame 1: the target is gone from its place and a look-alike sits 200 px away.
    rng = np.random.default_rng(5)
    uv = seq["uv"][1, 0]
    decoy = (uv[0] + 200.0 if uv[0] < 400 else uv[0] - 200.0, uv[1])
    img = compose(background((480, 752), rng, 170.0, 40.0), [decoy], rng,
                  size_at(float(seq["range"][1, 0])), contrast=-100.0, noise=2.0,
                  as_uint8=True)
    args = (1.0, img, CAM, C_BC, seq["C_nb"][1], "d1", TargetInput(SELECT, seq["rho_n"][1][0]))
    _, bounded = track_target(s, *args, TrackerParams(tr_register=False))
    _, whole = track_target(s, *args, TrackerParams(tr_register=False, W_out_scale=0.0))
    assert bounded.method == "NONE" and "TM_OUT:below_threshold" in bounded.detail
    assert whole.method == "TM_OUT" and abs(whole.u - decoy[0]) < 1.0


def test_tm_outside_is_skipped_when_the_target_has_left_the_image():
    seq = make_sequence(np.random.default_rng(7), n=40, turn=(15, 21))
    _, res = _run(seq)
    gone = [r for r, f in zip(res, seq["in_fov"][:, 0]) if not f and r.detail.startswith("TM_IN")]
    assert gone and all("TM_OUT:skipped(prediction_outside_image)" in r.detail for r in gone)
    assert all(r.status == "not_in_fov" and r.reason == "window_outside_image" for r in gone)
    _, every = _run(seq, TrackerParams(tr_register=False, tm_out_outside_fov=True))
    assert any("TM_OUT:below_threshold" in r.detail for r in every[15:21])


# ------------------------------------------------------------------ templates
def test_detection_memory_is_tried_after_a_track_deletion():
    seq = make_sequence(np.random.default_rng(7), n=30, turn=(10, 16))
    trk, res = _run(seq, TrackerParams(tr_register=False, det_memory=True))
    assert trk.states["d1"].memory is not None
    redet = [r for r in res[16:] if r.method == "DET"]
    assert redet, [r.detail for r in res[16:]]
    _, plain = _run(seq, TrackerParams(tr_register=False, det_memory=False))
    assert not any(":memory" in r.detail for r in plain)


def test_template_renewed_after_mf_when_asked():
    seq = make_sequence(np.random.default_rng(1), n=6)
    frames = list(seq["frames"])
    uv, r = seq["uv"][4, 0], seq["range"][4, 0]
    rng = np.random.default_rng(3)
    img = compose(background((480, 752), rng, 40.0, 6.0), [tuple(uv)], rng, size_at(r),
                  contrast=-100.0, noise=3.0)
    yy, xx = np.mgrid[0:480, 0:752]
    img = img + 70.0 * np.exp(-((xx - uv[0] - 6) ** 2 + (yy - uv[1]) ** 2) / 32.0)
    frames[4] = np.clip(img, 0, 255).astype(np.uint8)
    base = TrackerParams(tr_register=False, tm_prefilter="none")
    _, off = _run(seq, base, frames=frames)
    _, on = _run(seq, base.replace(upd_after_mf=True), frames=frames)
    assert off[4].method == on[4].method == "MF"
    assert not off[4].template_updated and on[4].template_updated
    assert "UPD:ok" in on[4].detail


# ------------------------------------------------------------------ Tracker.start
def test_start_at_a_known_box_and_failures():
    seq = make_sequence(np.random.default_rng(2), n=4)
    trk = Tracker(TrackerParams(tr_register=False))
    uv = seq["uv"][0, 0]
    tgt = TargetInput(SELECT, seq["rho_n"][0][0])
    r = trk.start(0.0, seq["frames"][0], CAM, C_BC, seq["C_nb"][0], "d1", tgt, uv + 1.0)
    assert r.method == "DET" and r.detail.endswith(":start")
    assert np.hypot(r.u - uv[0], r.v - uv[1]) < 0.5 and trk.states["d1"].mode == "track"
    nxt = trk.step(1.0, seq["frames"][1], CAM, C_BC, seq["C_nb"][1],
                   {"d1": TargetInput(SELECT, seq["rho_n"][1][0])})["d1"]
    assert nxt.method == "TM_IN"
    # Nothing there: below threshold, no track; an unreadable frame: its reason.
    far = trk.start(0.0, seq["frames"][0], CAM, C_BC, seq["C_nb"][0], "d1", tgt, (40.0, 40.0))
    assert far.method == "NONE" and trk.states["d1"].mode == "detect"
    bad = trk.start(0.0, None, CAM, C_BC, seq["C_nb"][0], "d1", tgt, uv)
    assert bad.reason == "unreadable_frame"


def test_new_parameters_validate():
    with pytest.raises(ValueError, match="tm_prefilter"):
        TrackerParams(tr_register=False, tm_prefilter="sobel")
    with pytest.raises(ValueError, match="tm_raw_min"):
        TrackerParams(tr_register=False, tm_raw_min=1.5)
    with pytest.raises(ValueError, match="W_out_scale"):
        TrackerParams(tr_register=False, W_out_scale=-1.0)
    with pytest.raises(ValueError, match="mf_min_snr"):
        TrackerParams(tr_register=False, mf_min_snr=-2.0)
    p = TrackerParams(tr_register=False).replace_from_strings(["tm_prefilter=none", "det_memory=true",
                                              "W_out_scale=0"])
    assert (p.tm_prefilter, p.det_memory, p.W_out_scale) == ("none", True, 0.0)


def test_detector_tries_several_database_templates():
    seq = make_sequence(np.random.default_rng(2), n=2)
    good = SELECT(float(seq["range"][0, 0]))
    wrong = (clean_template(size_at(80.0), contrast=+100.0, level=60.0, kind="ellipse"), 80.0)

    def several(range_m):
        return [wrong, good]

    args = (0.0, seq["frames"][0], CAM, C_BC, seq["C_nb"][0], "d1",
            TargetInput(several, seq["rho_n"][0][0]))
    _, r = track_target(TrackState(), *args, TrackerParams(tr_register=False))
    assert r.method == "DET" and ":template2" in r.detail
    _, r1 = track_target(TrackState(), *args, TrackerParams(tr_register=False, det_templates=1))
    assert r1.method == "NONE" and r1.reason == "below_threshold"


def test_recentring_keeps_a_reference_offset():
    from vision.template import corner_offset, update_template

    img = np.full((60, 60), 170.0, np.float32)
    img[28:36, 28:36] = 60.0  # a dark square: its corners are the strongest Harris responses
    c = (30.0, 30.0)  # a reference point 2 px off the square's top-left corner
    off = corner_offset(img, c, (15, 15), (8.0, 8.0), "harris", 3.0)
    assert off is not None and max(abs(off[0]), abs(off[1])) > 0.5
    plain = update_template(img, c, (15, 15), (8.0, 8.0), "harris", 3.0)
    kept = update_template(img, c, (15, 15), (8.0, 8.0), "harris", 3.0, ref_offset=off)
    np.testing.assert_allclose(plain.shift_uv, off, atol=1e-9)
    assert kept.shift_uv == (0.0, 0.0)
    assert corner_offset(np.full((60, 60), 9.0, np.float32), c, (15, 15), (8.0, 8.0)) is None
    with pytest.raises(ValueError, match="method"):
        corner_offset(img, c, (15, 15), (8.0, 8.0), "sift")
    # In the tracker the offset is measured at the detection and stored in the state.
    seq = make_sequence(np.random.default_rng(2), n=2)
    s, r = track_target(TrackState(), 0.0, seq["frames"][0], CAM, C_BC, seq["C_nb"][0], "d1",
                        TargetInput(SELECT, seq["rho_n"][0][0]),
                        TrackerParams(tr_register=False, recenter="harris", recenter_keep_offset=True))
    assert r.method == "DET" and len(s.corner_ref) == 2 and np.all(np.isfinite(s.corner_ref))
    # the anchor re-centring has no corner: the option does nothing there (it used to raise)
    s, r = track_target(TrackState(), 0.0, seq["frames"][0], CAM, C_BC, seq["C_nb"][0], "d1",
                        TargetInput(SELECT, seq["rho_n"][0][0]),
                        TrackerParams(tr_register=False, recenter="anchor", recenter_keep_offset=True))
    assert r.method == "DET" and s.corner_ref == (0.0, 0.0)


def test_lazy_grey_gate_finds_the_fully_gated_peak():
    from vision.matching import _grey_gate

    rng = np.random.default_rng(11)
    for _ in range(20):
        crop = rng.normal(100.0, 20.0, (40, 60)).astype(np.float32)
        tpl = rng.normal(100.0, 20.0, (9, 11)).astype(np.float32)
        R = rng.uniform(-1, 1, (40 - 9 + 1, 60 - 11 + 1)).astype(np.float32)
        R[rng.uniform(size=R.shape) < 0.1] = np.nan
        for g in (-0.2, 0.0, 0.1):
            lazy = _grey_gate(R, crop, tpl, g)
            full = _grey_gate(R, crop, tpl, g, exhaustive=True)
            k_l, k_f = np.nanargmax(lazy), np.nanargmax(full)
            assert k_l == k_f and abs(lazy.flat[k_l] - full.flat[k_f]) < 1e-4
            y, x = divmod(int(k_f), R.shape[1])
            nb = (slice(max(y - 1, 0), y + 2), slice(max(x - 1, 0), x + 2))
            np.testing.assert_allclose(lazy[nb], full[nb], atol=1e-4)


def test_covariance_skipped_below_the_callers_threshold():
    rng = np.random.default_rng(0)
    tpl = clean_template(size_at(80.0))
    img = compose(background((80, 120), rng, 170.0, 0.0), [(60.2, 40.3)], rng, size_at(80.0),
                  noise=3.0)
    bounds = (50.0, 70.0, 30.0, 50.0)
    full = match_template(img, tpl, bounds)
    lazy = match_template(img, tpl, bounds, cov_min_score=0.999)
    assert np.all(np.isfinite(full.cov_uv)) and np.all(np.isnan(lazy.cov_uv))
    assert lazy.uv == full.uv and lazy.score == full.score
