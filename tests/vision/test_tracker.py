"""Tests of vision/tracker.py: the Figure 3 state machine on synthetic 752x480 sequences.

Every failure path must give "no measurement" with a reason, never an exception.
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
    euler,
    make_sequence,
    size_at,
    template_db,
)

from vision.metrics import evaluate
from vision.params import TrackerParams
from vision.tracker import TargetInput, Tracker, TrackResult, TrackState, track_target

CAM = camera()
SELECT = template_db()

# The background registration (tr_register) is off here: vision_synth's backgrounds do not
# move with the camera's rotation, so it would measure a motion the scene does not have
# (tests/vision/test_tracker_register.py renders a world-fixed scene for it).


def _run(seq, params=None, select=SELECT, frames=None, C_nb=None, target=0, mask=None):
    trk = Tracker(params if params is not None else TrackerParams(tr_register=False), mask)
    out = []
    frames = seq["frames"] if frames is None else frames
    C_nb = seq["C_nb"] if C_nb is None else C_nb
    for k in range(len(seq["t"])):
        res = trk.step(seq["t"][k], frames[k], CAM, C_BC, C_nb[k],
                       {"d1": TargetInput(select, seq["rho_n"][k][target])})
        out.append(res["d1"])
    return trk, out


@pytest.fixture(scope="module")
def seq_turn():
    # 40 frames at 1 Hz; a 90° turn between frames 15 and 21 takes the target out of view.
    return make_sequence(np.random.default_rng(7), n=40, turn=(15, 21))


def _truth(seq, j=0):
    return seq["in_fov"][:, j], seq["uv"][:, j, 0], seq["uv"][:, j, 1]


def test_sequence_detect_track_lose_redetect(seq_turn):
    trk, res = _run(seq_turn)
    in_fov, ut, vt = _truth(seq_turn)
    m = evaluate(res, in_fov, ut, vt)
    assert m.CD == 100.0 and m.FA_WD == 0.0
    # Sub-pixel: the synthetic target is found to a few hundredths of a pixel.
    assert abs(m.err_u_mean_px) < 0.2 and abs(m.err_v_mean_px) < 0.2
    assert m.err_u_std_px < 0.2 and m.err_v_std_px < 0.2
    assert res[0].status == "detected" and res[0].method == "DET"
    assert res[1].status == "tracked" and res[1].method == "TM_IN"
    # The turn: N_d = 3 failures, track deleted, detection resumes and re-acquires.
    out = [k for k in range(40) if not in_fov[k]]
    assert out == list(range(15, 21))
    for k in out:
        assert res[k].method == "NONE" and res[k].status == "not_in_fov" and res[k].reason
    assert "TRACK_DELETED" in res[17].detail
    assert res[18].detail.startswith("DET:")
    assert res[21].method == "DET" and res[22].method == "TM_IN"
    # N_upd counts the two detections (tau_upd 0.87 > 0.86 rarely triggers on clean frames).
    assert m.N_upd == sum(r.template_updated for r in res) == trk.n_upd["d1"] >= 2


def test_results_carry_unit_los_and_covariances(seq_turn):
    _, res = _run(seq_turn)
    r = res[5]
    assert isinstance(r, TrackResult) and r.declared and r.reason == ""
    assert np.linalg.norm(r.los_c) == pytest.approx(1.0)
    np.testing.assert_allclose(CAM.project(r.los_c), [r.u, r.v], atol=1e-6)
    assert r.cov_uv.shape == (2, 2) and np.all(np.linalg.eigvalsh(r.cov_uv) > 0)
    np.testing.assert_allclose(r.cov_los, CAM.los_covariance(r.uv, r.cov_uv))
    assert 0.86 < r.score <= 1.0 and np.isfinite(r.u_pr) and r.range_m > 0
    with pytest.raises(ValueError):
        r.los_c[0] = 0.0  # read-only
    missing = res[16]
    assert np.isnan(missing.u) and np.all(np.isnan(missing.cov_uv)) and not missing.declared


def test_track_result_validation():
    with pytest.raises(ValueError, match="status"):
        TrackResult(0.0, "a", "found", "DET")
    with pytest.raises(ValueError, match="method"):
        TrackResult(0.0, "a", "tracked", "KCF")
    with pytest.raises(ValueError, match="status"):
        TrackResult(0.0, "a", "lost", "TM_IN")


def test_morphological_filter_rescues_a_partially_occluded_target():
    seq = make_sequence(np.random.default_rng(1), n=6)
    frames = list(seq["frames"])
    uv, r = seq["uv"][4, 0], seq["range"][4, 0]
    rng = np.random.default_rng(3)
    img = compose(background((480, 752), rng, 40.0, 6.0), [tuple(uv)], rng, size_at(r),
                  contrast=-100.0, noise=3.0)
    yy, xx = np.mgrid[0:480, 0:752]
    img = img + 70.0 * np.exp(-((xx - uv[0] - 6) ** 2 + (yy - uv[1]) ** 2) / 32.0)  # a cloud
    frames[4] = np.clip(img, 0, 255).astype(np.uint8)
    # Grey-level matching (the paper's): the cloud defeats TM-inside, MF must rescue it.
    _, res = _run(seq, TrackerParams(tr_register=False, tm_prefilter="none"), frames=frames)
    assert res[4].method == "MF" and res[4].status == "tracked", res[4].detail
    assert "TM_IN:below_threshold" in res[4].detail
    assert np.hypot(res[4].u - uv[0], res[4].v - uv[1]) < 2.0
    assert np.isfinite(res[4].snr) and res[4].score < 0.86
    assert res[5].method == "TM_IN"


def test_tm_outside_recovers_when_the_prediction_jumps():
    seq = make_sequence(np.random.default_rng(2), n=6, clutter=0.0)
    C = seq["C_nb"].copy()
    C[3] = C[3] @ euler(0.0, 0.0, np.deg2rad(4.0))  # a 4° attitude glitch: ~70 px off
    _, res = _run(seq, C_nb=C)
    assert res[3].method == "TM_OUT", res[3].detail
    assert "TM_IN:" in res[3].detail and "MF:" in res[3].detail
    uv = seq["uv"][3, 0]
    assert np.hypot(res[3].u - uv[0], res[3].v - uv[1]) < 0.3
    assert res[4].declared


def test_template_updates_follow_eq7():
    seq = make_sequence(np.random.default_rng(4), n=8)
    _, res = _run(seq, TrackerParams(tr_register=False, tau_upd=0.999))  # every TM_IN success is in the band
    assert all(r.template_updated for r in res if r.method in ("DET", "TM_IN"))
    _, res = _run(seq, TrackerParams(tr_register=False, tau_upd=0.5))  # below tau_tr_in: detection only
    assert [r.template_updated for r in res] == [True] + [False] * 7


def test_several_targets_one_track_each():
    seq = make_sequence(np.random.default_rng(5), n=8, n_targets=2)
    trk = Tracker(TrackerParams(tr_register=False))
    results = {"a": [], "b": []}
    for k in range(8):
        out = trk.step(seq["t"][k], seq["frames"][k], CAM, C_BC, seq["C_nb"][k],
                       {"a": TargetInput(SELECT, seq["rho_n"][k][0]),
                        "b": TargetInput(SELECT, seq["rho_n"][k][1])})
        for name in results:
            results[name].append(out[name])
    for j, name in enumerate(("a", "b")):
        in_fov, ut, vt = _truth(seq, j)
        assert in_fov.all()
        m = evaluate(results[name], in_fov, ut, vt)
        assert m.CD == 100.0, (name, [r.detail for r in results[name]])
    assert set(trk.states) == {"a", "b"}
    assert all(r.target == "b" for r in results["b"])


def test_pure_step_does_not_mutate_inputs(seq_turn):
    img = seq_turn["frames"][0].copy()
    C = seq_turn["C_nb"][0].copy()
    rho = seq_turn["rho_n"][0][0].copy()
    s0 = TrackState()
    s1, r = track_target(s0, 0.0, img, CAM, C_BC, C, "d1", TargetInput(SELECT, rho),
                         TrackerParams(tr_register=False))
    assert s0 == TrackState() and s1.mode == "track" and r.method == "DET"
    np.testing.assert_array_equal(img, seq_turn["frames"][0])
    np.testing.assert_array_equal(C, seq_turn["C_nb"][0])
    np.testing.assert_array_equal(rho, seq_turn["rho_n"][0][0])


def test_colour_and_float_frames_are_accepted(seq_turn):
    img = seq_turn["frames"][0]
    bgr = np.repeat(img[:, :, None], 3, axis=2)
    for frame in (bgr, img.astype(np.float64), img.astype(np.uint16)):
        _, r = track_target(TrackState(), 0.0, frame, CAM, C_BC, seq_turn["C_nb"][0], "d1",
                            TargetInput(SELECT, seq_turn["rho_n"][0][0]), TrackerParams(tr_register=False))
        assert r.method == "DET", r.detail


def test_static_mask_hides_burned_in_text(seq_turn):
    mask = np.ones((480, 752), bool)
    mask[:90, :] = False
    trk, res = _run(seq_turn, mask=mask)
    in_fov, ut, vt = _truth(seq_turn)
    assert evaluate(res, in_fov, ut, vt).CD == 100.0  # the target never enters rows < 90
    everything = np.zeros((480, 752), bool)
    _, res = _run(seq_turn, mask=everything)
    assert res[0].reason == "masked" and res[0].method == "NONE"
    with pytest.raises(ValueError, match="valid_mask"):
        Tracker(valid_mask=np.ones(5, bool))


# ------------------------------------------------------------------ every failure path
_DEFAULT = object()


def _one(image=_DEFAULT, C_nb=None, rho=None, select=SELECT, state=None, seq=None, k=0,
         params=None, range_m=None):
    seq = seq if seq is not None else _one.seq
    image = seq["frames"][k] if image is _DEFAULT else image
    C_nb = seq["C_nb"][k] if C_nb is None else C_nb
    rho = seq["rho_n"][k][0] if rho is None else rho
    return track_target(state or TrackState(), seq["t"][k], image, CAM, C_BC, C_nb, "d1",
                        TargetInput(select, rho, range_m), params or TrackerParams(tr_register=False))


@pytest.fixture(autouse=True)
def _seq_for_one(seq_turn):
    _one.seq = seq_turn


def _tracking_state(seq_turn):
    s, r = _one()
    assert s.mode == "track" and r.method == "DET"
    return s


def _no_measurement(r, reason, status=None):
    assert r.method == "NONE" and not r.declared and np.isnan(r.u), r
    assert r.reason == reason, (r.reason, r.detail)
    if status is not None:
        assert r.status == status


def test_fail_unreadable_frame():
    for bad in (None, "frame.png", np.zeros((0, 0), np.uint8), np.zeros((480, 752), bool),
                np.zeros((480, 752, 2), np.uint8), np.full((480, 752), np.nan, np.float32)):
        s, r = _one(image=bad)
        _no_measurement(r, "unreadable_frame", "lost")
        assert s.mode == "detect"
    _, r = _one(image=np.zeros((240, 376), np.uint8))
    _no_measurement(r, "frame_size_mismatch")


def test_fail_unreadable_frame_while_tracking_counts_as_failure(seq_turn):
    s = _tracking_state(seq_turn)
    for _ in range(3):
        s, r = _one(image=None, state=s, k=1)
        _no_measurement(r, "unreadable_frame")
    assert s.mode == "detect" and "TRACK_DELETED" in r.detail  # N_d = 3


def test_fail_nan_hint():
    _, r = _one(rho=np.array([80.0, np.nan, 0.0]))
    _no_measurement(r, "nan_hint")
    C = np.full((3, 3), np.nan)
    _, r = _one(C_nb=C)
    _no_measurement(r, "nan_hint")
    _, r = _one(C_nb=2.0 * np.eye(3))  # not a rotation
    _no_measurement(r, "nan_hint")


def test_fail_nan_attitude_while_tracking(seq_turn):
    s = _tracking_state(seq_turn)
    s2, r = _one(C_nb=np.full((3, 3), np.nan), state=s, k=1)
    _no_measurement(r, "nan_hint")
    assert s2.n_fail == 1 and s2.mode == "track"


def test_fail_no_hint_and_behind_camera():
    _, r = track_target(TrackState(), 0.0, _one.seq["frames"][0], CAM, C_BC,
                        _one.seq["C_nb"][0], "d1", TargetInput(SELECT, None), TrackerParams(tr_register=False))
    _no_measurement(r, "no_hint", "lost")
    _, r = _one(rho=np.array([-80.0, 0.0, 0.0]))
    _no_measurement(r, "behind_camera", "not_in_fov")


def test_fail_empty_stripe():
    # 60 m above the tracker at 80 m: v_pr far above the image.
    _, r = _one(rho=np.array([80.0, 0.0, -60.0]))
    _no_measurement(r, "empty_stripe", "not_in_fov")
    assert r.v_pr < -50


def test_fail_no_template_for_range():
    _, r = _one(select=lambda rng: None)
    _no_measurement(r, "no_template_for_range")

    def raising(rng):
        raise LookupError("no bin")

    _, r = _one(select=raising)
    _no_measurement(r, "no_template_for_range")
    _, r = _one(select=lambda rng: (np.full((11, 11), 5.0), 80.0))  # flat: unusable
    _no_measurement(r, "no_template_for_range")
    _, r = _one(select=lambda rng: (clean_template(), -1.0))
    _no_measurement(r, "no_template_for_range")
    _, r = _one(range_m=500.0)  # beyond the database (template_db: max 170 m)
    _no_measurement(r, "no_template_for_range")


def test_fail_template_too_large():
    _, r = _one(select=lambda rng: (np.random.default_rng(0).random((600, 30)), 80.0),
                params=TrackerParams(tr_register=False, scale_adapt=False))
    _no_measurement(r, "template_too_large")


def test_fail_target_at_border():
    rng = np.random.default_rng(8)
    bg = background((480, 752), rng, 40.0, 0.0)
    # The 80 m template is 17 px wide: its centre cannot come closer than 8 px to the edge.
    img = compose(bg, [(7.6, 240.0)], rng, size_at(80.0), contrast=-100.0, noise=1.0,
                  as_uint8=True)
    # A hint that puts the stripe on the target's row; the target touches the left edge.
    rho = C_BC @ CAM.unproject(np.array([7.6, 240.0])) * 80.0
    _, r = _one(image=img, C_nb=np.eye(3), rho=rho)
    _no_measurement(r, "target_at_border")


def test_fail_below_threshold():
    rng = np.random.default_rng(9)
    img = compose(background((480, 752), rng, 40.0, 6.0), [], rng, noise=3.0, as_uint8=True)
    _, r = _one(image=img)
    _no_measurement(r, "below_threshold", "lost")
    assert 0 < r.score < 0.86


def test_fail_window_outside_image(seq_turn):
    s = _tracking_state(seq_turn)
    C = seq_turn["C_nb"][1] @ euler(0.0, 0.0, np.deg2rad(60.0))
    # With the target in the frame TM-outside would still find it; here it has gone too.
    rng = np.random.default_rng(12)
    img = compose(background((480, 752), rng, 40.0, 6.0), [], rng, noise=3.0, as_uint8=True)
    s2, r = _one(image=img, C_nb=C, state=s, k=1)
    _no_measurement(r, "window_outside_image", "not_in_fov")
    assert "TM_IN:window_outside_image" in r.detail and "TM_OUT:" in r.detail
    assert s2.n_fail == 1


def test_fail_target_gone_while_tracking_reports_every_step(seq_turn):
    s = _tracking_state(seq_turn)
    rng = np.random.default_rng(10)
    img = compose(background((480, 752), rng, 40.0, 6.0), [], rng, noise=3.0, as_uint8=True)
    s2, r = _one(image=img, state=s, k=1)
    _no_measurement(r, "mf_none", "lost")
    assert r.detail.startswith("TM_IN:below_threshold") and "MF:mf_none" in r.detail
    assert "TM_OUT:below_threshold" in r.detail


def test_fail_mf_ambiguous_is_reported(seq_turn):
    s = _tracking_state(seq_turn)
    uv = seq_turn["uv"][1, 0]
    rng = np.random.default_rng(11)
    # Two half-size ellipses 16 px apart instead of the cross: TM fails, MF sees two blobs.
    img = compose(background((480, 752), rng, 40.0, 0.0),
                  [(uv[0] - 8, uv[1]), (uv[0] + 8, uv[1])], rng, (6.0, 4.0), contrast=-100.0,
                  noise=2.0, kind="ellipse", as_uint8=True)
    _, r = _one(image=img, state=s, k=1, params=TrackerParams(tr_register=False, mf_min_blob_frac=0.05))
    _no_measurement(r, "mf_ambiguous")
    assert "MF:mf_ambiguous(2)" in r.detail and "TM_OUT:below_threshold" in r.detail


# ------------------------------------------------------------------ several targets
def _multi(seq, hints_fn, n):
    trk = Tracker(TrackerParams(tr_register=False))
    res = []
    for k in range(n):
        res.append(trk.step(seq["t"][k], seq["frames"][k], CAM, C_BC, seq["C_nb"][k],
                            hints_fn(k)))
    return trk, res


def test_late_second_target_is_anchored_on_the_tracked_one():
    seq = make_sequence(np.random.default_rng(6), n=6, n_targets=2)
    # b's broadcast arrives from frame 3 on; a is tracked by then and anchors the offset.
    _, res = _multi(seq, lambda k: {
        "a": TargetInput(SELECT, seq["rho_n"][k][0]),
        "b": TargetInput(SELECT, seq["rho_n"][k][1] if k >= 3 else None)}, 6)
    assert [r["b"].reason for r in res[:3]] == ["no_hint"] * 3
    assert res[3]["b"].method == "DET" and res[3]["b"].detail.startswith("DET:ok")
    for k in range(3, 6):
        for j, name in enumerate(("a", "b")):
            uv = seq["uv"][k, j]
            assert np.hypot(res[k][name].u - uv[0], res[k][name].v - uv[1]) < 0.5, (k, name)


def test_one_visible_target_two_hints_gives_no_swapped_identity():
    seq = make_sequence(np.random.default_rng(6), n=1, n_targets=1)
    rho_a = seq["rho_n"][0][0]
    # A second deputy hinted 14 m to the east, but not in the frame (hidden, far, absent).
    rho_b = rho_a + np.array([0.0, 14.0, 0.0])
    _, res = _multi(seq, lambda k: {"a": TargetInput(SELECT, rho_a),
                                    "b": TargetInput(SELECT, rho_b)}, 1)
    # One blob, two hypotheses (it is a, or it is b) equally complete: neither is declared.
    assert not res[0]["a"].declared and not res[0]["b"].declared
    assert res[0]["a"].reason == res[0]["b"].reason == "det_ambiguous"


def test_claimed_pixels_are_not_matched_twice():
    seq = make_sequence(np.random.default_rng(6), n=4, n_targets=1)
    # Two names for one physical target: once "a" tracks it, "b" may not claim it too.
    _, res = _multi(seq, lambda k: {
        "a": TargetInput(SELECT, seq["rho_n"][k][0]),
        "b": TargetInput(SELECT, seq["rho_n"][k][0] if k >= 2 else None)}, 4)
    assert res[2]["a"].declared and not res[2]["b"].declared
    assert res[3]["a"].declared and not res[3]["b"].declared


def test_relative_motion_extension_keeps_a_fast_target_in_the_window():
    # 3.5 m/frame lateral at 80 m: ~44 px per frame, outside eq. (4)'s 50x50 window.
    seq = make_sequence(np.random.default_rng(3), n=10, east_rate=3.5)
    # (the innovation carry off: it would learn the same motion from the misses)
    _, plain = _run(seq, TrackerParams(tr_register=False, tr_relative_motion=False, tr_innov_carry=0.0))
    _, ext = _run(seq, TrackerParams(tr_register=False, tr_relative_motion=True))
    assert [r.method for r in plain[1:]] == ["TM_OUT"] * 9  # eq. (4) alone: the window misses
    assert [r.method for r in ext[1:]] == ["TM_IN"] * 9
    in_fov, ut, vt = _truth(seq)
    assert evaluate(ext, in_fov, ut, vt).CD == 100.0


def test_scale_adaptation_follows_an_approaching_target():
    seq = make_sequence(np.random.default_rng(3), n=16, range0=150.0, range_rate=-6.0)
    # No template updates while tracking, so only scale adaptation can follow the size.
    trk, res = _run(seq, TrackerParams(tr_register=False, tau_upd=0.5))
    _, fixed = _run(seq, TrackerParams(tr_register=False, tau_upd=0.5, scale_adapt=False))
    in_fov, ut, vt = _truth(seq)
    assert evaluate(res, in_fov, ut, vt).CD == 100.0
    first = clean_template(size_at(150.0)).shape[1]
    assert trk.states["d1"].template.shape[1] > 1.8 * first  # 150 m -> 70 m
    late = slice(10, 16)
    assert np.mean([r.score for r in res[late]]) > np.mean([r.score for r in fixed[late]])


@pytest.mark.parametrize("recenter", ["harris", "anchor"])
def test_template_reference_uncertainty_carries_over_and_accumulates(recenter):
    """Cut at the measurement (the paper's Harris re-centring), each update's reference
    inherits the previous one's error and the drift grows like a random walk; cut at the
    database template's peak (``anchor``), the reference error is that peak's and does not
    accumulate."""
    params = TrackerParams(tr_register=False, tau_upd=0.999, recenter=recenter)
    seq = make_sequence(np.random.default_rng(4), n=6)
    s, r = track_target(TrackState(), 0.0, seq["frames"][0], CAM, C_BC, seq["C_nb"][0], "d1",
                        TargetInput(SELECT, seq["rho_n"][0][0]), params)
    # Cut at the detection: its reference is as uncertain as the detection itself.
    np.testing.assert_allclose(s.template_cov, r.cov_uv)
    traces = [np.trace(s.template_cov)]
    for k in range(1, 6):
        prev = s.template_cov
        s, r = track_target(s, float(k), seq["frames"][k], CAM, C_BC, seq["C_nb"][k], "d1",
                            TargetInput(SELECT, seq["rho_n"][k][0]), params)
        assert r.method == "TM_IN" and r.template_updated
        assert np.all(np.linalg.eigvalsh(r.cov_uv - prev) > 0)  # match error + reference error
        traces.append(np.trace(s.template_cov))
    if recenter == "harris":
        assert all(b > a for a, b in zip(traces, traces[1:]))  # drift grows like a random walk
    else:
        assert "RECENTER:anchor(" in r.detail
        assert max(traces[1:]) < 3.0 * traces[0]  # bounded by the anchor peak's own error


def test_database_centre_is_honoured(seq_turn):
    tpl = clean_template(size_at(80.0))
    h, w = tpl.shape
    shifted = np.roll(np.roll(tpl, 2, axis=1), 1, axis=0)  # target 2 px right, 1 px down
    centre = ((w - 1) / 2 + 2.0, (h - 1) / 2 + 1.0)
    _, r = _one(select=lambda rng: (shifted, 80.0, centre))
    uv = seq_turn["uv"][0, 0]
    assert r.method == "DET" and np.hypot(r.u - uv[0], r.v - uv[1]) < 0.3
    _, r = _one(select=lambda rng: (shifted, 80.0))  # without it, off by the shift
    assert np.hypot(r.u - uv[0] + 2.0, r.v - uv[1] + 1.0) < 0.3
    _, r = _one(select=lambda rng: (shifted, 80.0, (1e6, 0.0)))
    _no_measurement(r, "no_template_for_range")
