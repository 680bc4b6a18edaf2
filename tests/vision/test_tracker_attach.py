"""Attached morphological candidates (``mf_attach_px``, ``mf_attach_snr``, ``mf_attached``).

Beyond the paper: the bottom/top-hat isolates a bump of a skyline, a ridge's tip or a cloud's
edge as well as a target; such a candidate is the end of a region of the image that goes on
(:func:`vision.morphology.is_attached`), and it is taken only near the prediction or when it is
salient. The tracker-level tests fail without the rule (``mf_attach_px=0``).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from vision_synth import C_BC, background, camera, compose, make_sequence, start_track, template_db

from vision.morphology import ATTACH_MIN_REACH_PX, BlobResult, is_attached
from vision.params import TrackerParams
from vision.tracker import TargetInput, _Frame, _mf_attach_gate, track_target

CAM = camera()
SELECT = template_db()
BUMP_WH = (10, 5)
DEPTH = -50.0  # the terrain and its bump, grey levels below the sky: MF peak ≈ 16 σ_BH


def _skyline(shape_hw, bump_uv, depth=DEPTH, seed=3, bump=True):
    """Sky above a straight skyline with a ``BUMP_WH`` bump on it centred at ``bump_uv``."""
    rng = np.random.default_rng(seed)
    img = background(shape_hw, rng, 170.0, 40.0)
    bu, bv = bump_uv
    top = int(round(bv + BUMP_WH[1] / 2))
    img[top:, :] += depth
    if bump:
        u0, v0 = int(round(bu - BUMP_WH[0] / 2)), int(round(bv - BUMP_WH[1] / 2))
        img[v0:top, u0:u0 + BUMP_WH[0]] += depth
    img = cv2.GaussianBlur(img, (0, 0), 0.6) + 3.0 * rng.standard_normal(img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def _isolated(shape_hw, uv, contrast=-45.0, seed=3):
    rng = np.random.default_rng(seed)
    return compose(background(shape_hw, rng, 170.0, 40.0), [uv], rng, (12.0, 4.0),
                   contrast=contrast, noise=3.0, kind="ellipse", as_uint8=True)


# ------------------------------------------------------------------ the region test itself
def test_a_skyline_bump_is_attached_an_isolated_blob_is_not():
    assert is_attached(_skyline((200, 300), (150.0, 100.0)), (150.0, 100.0), "dark", 40)
    assert not is_attached(_isolated((200, 300), (150.0, 100.0)), (150.0, 100.0), "dark", 40)


def test_bright_polarity_is_the_mirror():
    img = 255 - _skyline((200, 300), (150.0, 100.0))
    assert is_attached(img, (150.0, 100.0), "bright", 40)
    assert not is_attached(img, (150.0, 100.0), "dark", 40)  # dark sky: nothing darker


def test_the_reach_and_a_static_mask_bound_the_region():
    img = _skyline((200, 300), (150.0, 100.0))
    # the terrain ends 20 px below the bump: within a 40-px reach only sideways
    img[123:, :] = 170
    assert is_attached(img, (150.0, 100.0), "dark", 40)
    valid = np.ones(img.shape, bool)
    valid[:, :130] = False
    valid[:, 171:] = False  # the skyline beyond ±20 px is masked (burned-in text, say)
    assert not is_attached(img, (150.0, 100.0), "dark", 40, valid)
    assert is_attached(img, (150.0, 100.0), "dark", 15, valid)


def test_nothing_to_test_is_not_attached():
    flat = np.full((100, 100), 120, np.uint8)
    assert not is_attached(flat, (50.0, 50.0), "dark", 40)  # core no darker than the ring
    sky = _skyline((200, 300), (150.0, 100.0))
    assert is_attached(sky, (150.0, 100.0), "dark", 40)
    assert not is_attached(sky, (0.0, 100.0), "dark", 40)  # centroid on the border
    assert not is_attached(sky, (float("nan"), 100.0), "dark", 40)
    # 12 rows: the box cannot hold the 6-px ring above and below (attached without that guard)
    assert not is_attached(sky[94:106], (150.0, 6.0), "dark", 40)
    # a valid ring of less than a third: no background to cut against
    valid = np.zeros(sky.shape, bool)
    valid[95:106, 140:161] = True
    assert not is_attached(sky, (150.0, 100.0), "dark", 40, valid)


def test_a_structure_running_off_the_image_is_attached():
    """Near the edge the box is cut by the image: reaching the edge counts as reaching."""
    img = _isolated((200, 300), (150.0, 12.0))
    assert not is_attached(img, (150.0, 12.0), "dark", 40)
    img[:13, 146:155] = 60  # a dark band from the top edge down to the blob
    assert is_attached(img, (150.0, 12.0), "dark", 40)


def test_bad_arguments_are_named():
    img = _skyline((200, 300), (150.0, 100.0))
    with pytest.raises(ValueError, match="polarity"):
        is_attached(img, (150.0, 100.0), "both", 40)
    with pytest.raises(ValueError, match="reach_px"):
        is_attached(img, (150.0, 100.0), "dark", ATTACH_MIN_REACH_PX - 1)
    assert is_attached(img, (150.0, 100.0), "dark", ATTACH_MIN_REACH_PX)


# ------------------------------------------------------------------ in the tracker
@pytest.fixture(scope="module")
def seq():
    return make_sequence(np.random.default_rng(7), n=3)


def _second_frame(seq, params, img):
    s = start_track(seq, params, SELECT, CAM)
    return track_target(s, seq["t"][1], img, CAM, C_BC, seq["C_nb"][1], "d1",
                        TargetInput(SELECT, seq["rho_n"][1][0]), params)


@pytest.mark.parametrize("attach", [12.0, 0.0])
def test_a_skyline_bump_off_the_prediction_is_refused(seq, attach):
    """Frame 1 holds no target, only a skyline with a bump 14 px from the true position (inside
    ``mf_gate_px`` = 18, so the distance gate alone takes it)."""
    params = TrackerParams(tr_register=False, mf_attach_px=attach)
    uv = seq["uv"][1, 0]
    state, r = _second_frame(seq, params, _skyline((480, 752), (uv[0] + 14.0, uv[1] + 5.0)))
    assert r.detail.startswith("TM_IN:below_threshold")
    if attach > 0:
        assert not r.declared and r.reason == "mf_attached"
        assert "MF_ATTACH:far(" in r.detail and "MF:mf_attached" in r.detail
        assert "TM_OUT:" in r.detail  # the chain goes on after the refused blob
        assert state.mode == "track" and state.n_fail == 1
    else:
        assert r.method == "MF" and 12.0 < r.snr < 25.0
        assert 12.0 < np.hypot(r.u - r.u_pr, r.v - r.v_pr) < 18.0


def test_a_skyline_bump_near_the_prediction_is_kept(seq):
    uv = seq["uv"][1, 0]
    _, r = _second_frame(seq, TrackerParams(tr_register=False),
                         _skyline((480, 752), (uv[0] + 8.0, uv[1] + 3.0)))
    assert r.method == "MF" and "MF_ATTACH" not in r.detail
    assert np.hypot(r.u - r.u_pr, r.v - r.v_pr) < 12.0


def test_an_isolated_blob_as_far_is_kept(seq):
    uv = seq["uv"][1, 0]
    _, r = _second_frame(seq, TrackerParams(tr_register=False),
                         _isolated((480, 752), (uv[0] + 14.0, uv[1] + 5.0)))
    assert r.method == "MF" and "MF_ATTACH" not in r.detail and r.snr < 25.0
    assert np.hypot(r.u - r.u_pr, r.v - r.v_pr) > 12.0


def _blob(uv, snr):
    return BlobResult(True, uv, np.eye(2) * 0.1, 1, "dark", 20, snr, 50.0, None)


def _frame(img):
    return _Frame(1.0, img, "", CAM, C_BC, np.eye(3), None)


def test_gate_boundaries_and_missing_prediction():
    params = TrackerParams(tr_register=False, mf_attach_px=12.0, mf_attach_snr=25.0)
    f = _frame(_skyline((200, 300), (150.0, 100.0)))
    steps: list[str] = []
    assert _mf_attach_gate(f, _blob((150.0, 100.0), 15.0), 138.0, 100.0, params, steps).ok
    assert _mf_attach_gate(f, _blob((150.0, 100.0), 25.0), 130.0, 100.0, params, steps).ok
    assert steps == []
    out = _mf_attach_gate(f, _blob((150.0, 100.0), 24.9), 130.0, 100.0, params, steps)
    assert not out.ok and out.reason == "mf_attached"
    assert steps == ["MF_ATTACH:far(20.0px/24.9)"]
    assert _mf_attach_gate(f, _blob((150.0, 100.0), 13.0), float("nan"), 100.0, params, []).ok


def test_parameters_are_validated():
    p = TrackerParams()
    assert (p.mf_attach_px, p.mf_attach_snr, p.mf_attach_reach_px) == (12.0, 25.0, 40)
    with pytest.raises(ValueError, match="mf_attach_px"):
        TrackerParams(mf_attach_px=-1.0)
    with pytest.raises(ValueError, match="mf_attach_reach_px"):
        TrackerParams(mf_attach_reach_px=0)
    with pytest.raises(ValueError, match="mf_attach_reach_px"):
        TrackerParams(mf_attach_reach_px=ATTACH_MIN_REACH_PX - 1)
