"""Motion consistency of the morphological filter (``mf_gate_px``, ``mf_gate_snr``).

Beyond the paper: the MF accepts the single blob of the tracking window wherever it lies;
with the gate, a blob farther than ``mf_gate_px`` from the tracking prediction is taken only
when it is salient (``mf_gate_snr`` σ above the background), else it is refused
(``mf_gated``) and TM-outside follows. Each test below fails without the gate.
"""

from __future__ import annotations

import numpy as np
import pytest
from vision_synth import C_BC, background, camera, compose, make_sequence, start_track, template_db

from vision.morphology import BlobResult
from vision.params import TrackerParams
from vision.tracker import TargetInput, _mf_gate, track_target

CAM = camera()
SELECT = template_db()
# An elongated blob: the MF takes it (one compact candidate), TM-inside does not (γ ≈ 0.75).
BLOB_WH = (12.0, 4.0)
FAINT = -45.0  # peak ≈ 16 σ above the background: above mf_min_snr 12, below mf_gate_snr 20
SALIENT = -150.0  # ≈ 50 σ

# The background registration (tr_register) is off here: vision_synth's backgrounds do not
# move with the camera's rotation, so it would measure a motion the scene does not have
# (tests/vision/test_tracker_register.py renders a world-fixed scene for it).


@pytest.fixture(scope="module")
def seq():
    return make_sequence(np.random.default_rng(7), n=3)


def _second_frame(seq, params, offset, contrast):
    """Frame 1 holds no target, only a blob at the true position + ``offset`` (px)."""
    s = start_track(seq, params, SELECT, CAM)
    uv = seq["uv"][1, 0]
    rng = np.random.default_rng(3)
    img = compose(background((480, 752), rng, 170.0, 40.0),
                  [(uv[0] + offset[0], uv[1] + offset[1])], rng, BLOB_WH, contrast=contrast,
                  noise=3.0, kind="ellipse", as_uint8=True)
    return track_target(s, seq["t"][1], img, CAM, C_BC, seq["C_nb"][1], "d1",
                        TargetInput(SELECT, seq["rho_n"][1][0]), params)


@pytest.mark.parametrize("gate", [18.0, 0.0])
def test_a_faint_blob_far_from_the_prediction_is_refused(seq, gate):
    params = TrackerParams(tr_register=False, mf_gate_px=gate)
    state, r = _second_frame(seq, params, (22.0, 8.0), FAINT)
    assert r.detail.startswith("TM_IN:below_threshold")
    if gate > 0:
        assert not r.declared and r.reason == "mf_gated"
        assert "MF_GATE:far(" in r.detail and "MF:mf_gated" in r.detail
        assert "TM_OUT:" in r.detail  # the chain goes on after the refused blob
        assert state.mode == "track" and state.n_fail == 1
    else:  # the paper's filter: the lone blob is taken, and the track moves onto it
        assert r.method == "MF" and 12.0 < r.snr < 20.0
        assert np.hypot(r.u - r.u_pr, r.v - r.v_pr) > 18.0


def test_a_faint_blob_near_the_prediction_is_kept(seq):
    _, r = _second_frame(seq, TrackerParams(tr_register=False), (4.0, 0.0), FAINT)
    assert r.method == "MF" and "MF_GATE" not in r.detail
    assert 12.0 < r.snr < 20.0 and np.hypot(r.u - r.u_pr, r.v - r.v_pr) < 18.0


def test_a_salient_blob_far_from_the_prediction_is_kept(seq):
    _, r = _second_frame(seq, TrackerParams(tr_register=False), (22.0, 8.0), SALIENT)
    assert r.method == "MF" and r.snr >= 20.0 and "MF_GATE" not in r.detail
    assert np.hypot(r.u - r.u_pr, r.v - r.v_pr) > 18.0


def _blob(uv, snr):
    return BlobResult(True, uv, np.eye(2) * 0.1, 1, "dark", 20, snr, 50.0, None)


def test_gate_boundaries_and_missing_prediction():
    params = TrackerParams(tr_register=False, mf_gate_px=10.0, mf_gate_snr=20.0)
    steps: list[str] = []
    assert _mf_gate(_blob((110.0, 100.0), 15.0), 100.0, 100.0, params, steps).ok  # on the edge
    assert _mf_gate(_blob((100.0, 100.0), 15.0), 100.0, 100.0, params, steps).ok
    assert _mf_gate(_blob((130.0, 100.0), 20.0), 100.0, 100.0, params, steps).ok  # salient
    assert steps == []
    out = _mf_gate(_blob((108.0, 107.0), 19.9), 100.0, 100.0, params, steps)
    assert not out.ok and out.reason == "mf_gated" and out.snr == 19.9
    assert steps == ["MF_GATE:far(10.6px/19.9)"]
    # No finite prediction: nothing to compare with, the blob stands.
    assert _mf_gate(_blob((300.0, 100.0), 13.0), float("nan"), 100.0, params, []).ok


def test_gate_parameters_are_validated():
    assert TrackerParams(tr_register=False).mf_gate_px == 18.0 and TrackerParams(tr_register=False).mf_gate_snr == 20.0
    p = TrackerParams(tr_register=False).replace_from_strings(["mf_gate_px=0", "mf_gate_snr=30"])
    assert p.mf_gate_px == 0.0 and p.mf_gate_snr == 30.0
    with pytest.raises(ValueError, match="mf_gate_px"):
        TrackerParams(tr_register=False, mf_gate_px=-1.0)
    with pytest.raises(ValueError, match="mf_gate_snr"):
        TrackerParams(tr_register=False, mf_gate_snr=-5.0)
    with pytest.raises(ValueError, match="mf_gate_px"):
        TrackerParams(tr_register=False).replace_from_strings(["mf_gate_px=wide"])
