"""The innovation carry of the tracking prediction (``tr_innov_carry``, beyond the paper).

The autopilot's heading error drifts smoothly (a Gauss–Markov process of seconds), so part of
the target's image motion is unexplained by eq. (4) frame after frame in the same direction.
Here the coarse attitude's heading error grows by 1.4° per frame (≈ 24 px at f = 1000 px):
without the carry the target sits at the edge of the 50-px window every frame and only
TM-outside finds it; with half of the measured rate carried the window follows and TM-inside
measures it.
"""

from __future__ import annotations

import numpy as np
import pytest
from vision_synth import C_BC, camera, euler, make_sequence, template_db

from vision.params import TrackerParams
from vision.tracker import TargetInput, TrackState, track_target

CAM = camera()
SELECT = template_db()
DRIFT_DEG = 1.4  # heading-error growth per frame of the coarse attitude


@pytest.fixture(scope="module")
def seq():
    s = make_sequence(np.random.default_rng(21), n=10)
    # a heading error growing linearly: C_nb' = Rz(δψ_k) C_nb, the target appears to move in u
    s["C_nb"] = np.array([euler(0.0, 0.0, np.deg2rad(DRIFT_DEG * k)) @ C for k, C in enumerate(s["C_nb"])])
    return s


# The thresholds below were set with the relative velocity as hinted (before tr_rel_align):
# the heading error then also leaks the radial motion across the image, on top of the 24-px
# drift. Aligned, the plain prediction lands just inside the 50-px window on some frames; the
# carry is what is tested here, so the alignment is off.
def _methods(seq, carry):
    params = TrackerParams(tr_innov_carry=carry, tr_rel_align=False)
    s, out = TrackState(), []
    for k in range(len(seq["t"])):
        s, r = track_target(s, seq["t"][k], seq["frames"][k], CAM, C_BC, seq["C_nb"][k], "d1",
                            TargetInput(SELECT, seq["rho_n"][k][0]), params)
        err = np.hypot(r.u - seq["uv"][k, 0, 0], r.v - seq["uv"][k, 0, 1]) if r.declared else np.nan
        out.append((r.method, err, r.u_pr - seq["uv"][k, 0, 0]))
    return out


def test_the_window_follows_a_drifting_heading_error(seq):
    plain, carried = _methods(seq, 0.0), _methods(seq, 0.5)
    assert plain[0][0] == carried[0][0] == "DET"
    # without the carry the eq. (4) prediction misses by the drift every frame: TM-outside
    assert all(abs(p[2]) > 24.0 and p[0] == "TM_OUT" for p in plain[1:])
    # with it, once two template matches agree on the drift, the window follows (half of it
    # carried) and TM-inside measures the target
    assert [c[0] for c in carried[1:3]] == ["TM_OUT"] * 2
    assert all(abs(c[2]) < 16.0 and c[0] == "TM_IN" and c[1] < 1.0 for c in carried[3:])
    assert TrackerParams().tr_innov_carry == 0.5


def test_no_carry_after_a_detection_or_a_blob_fix(seq):
    """A new track starts without a carried rate; a template match (TM-inside or TM-outside)
    sets it, a morphological fix (the source of most wrong measurements) clears it."""
    from dataclasses import replace as dc_replace

    from vision.tracker import _innov_rate

    params = TrackerParams(tr_innov_carry=0.5, tr_rel_align=False)
    s, r = track_target(TrackState(), seq["t"][0], seq["frames"][0], CAM, C_BC, seq["C_nb"][0], "d1",
                        TargetInput(SELECT, seq["rho_n"][0][0]), params)
    assert r.method == "DET" and s.innov_rate == (0.0, 0.0)
    s1, r = track_target(s, seq["t"][1], seq["frames"][1], CAM, C_BC, seq["C_nb"][1], "d1",
                         TargetInput(SELECT, seq["rho_n"][1][0]), params)
    assert r.method == "TM_OUT" and s1.innov_rate[0] > 20.0  # px/s: the drift, measured
    assert s1.innov_rate_prev == (0.0, 0.0)  # one match: nothing carried yet
    from vision.tracker import _carried_rate

    assert _carried_rate((30.0, -2.0), (20.0, 1.0)) == (20.0, 0.0)  # agreed / disagreeing axes
    assert _carried_rate((70.0, 0.0), (0.0, 0.0)) == (0.0, 0.0)  # a one-frame glitch
    assert _innov_rate((10.0, 5.0), 4.0, 7.0, 2.0) == (3.0, -1.0)
    assert _innov_rate((10.0, 5.0), float("nan"), 7.0, 2.0) == (0.0, 0.0)
    # a frame the template misses but the MF measures: no rate carried further
    blank = seq["frames"][2].copy()
    s2, r2 = track_target(dc_replace(s1, template=np.full_like(s1.template, 255.0)), seq["t"][2], blank,
                          CAM, C_BC, seq["C_nb"][2], "d1", TargetInput(SELECT, seq["rho_n"][2][0]), params)
    if r2.method == "MF":
        assert s2.innov_rate == (0.0, 0.0)


def test_carry_is_validated():
    with pytest.raises(ValueError, match="tr_innov_carry"):
        TrackerParams(tr_innov_carry=-0.1)
