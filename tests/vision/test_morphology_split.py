"""A target merged with a long clutter fringe into a blob too large to be a target
(``split_frac``): the blob is cut again at a fraction of its own peak."""

from __future__ import annotations

import numpy as np
import pytest
from vision_synth import compose

from vision.morphology import morphological_detect

SIZE = (8.0, 5.0)  # max_blob_frac 4 -> 160 px at most
WIN = (60 - 25, 60 + 25, 50 - 25, 50 + 25)


def _scene(clutter: bool) -> np.ndarray:
    """A dark 8x5 px target at (60, 50) on a flat sky, touching a weaker horizontal streak
    (a cloud edge's fringe) 3 px tall across the whole window, so that the two form one blob of
    ~200 px at the eq. (6) threshold; optionally a faint compact clutter blob at (45, 68)."""
    rng = np.random.default_rng(5)
    centres = [(60.0, 50.0)] + ([(45.0, 68.0)] if clutter else [])
    img = compose(np.full((100, 120), 230.0), centres[:1], rng, SIZE, contrast=-90.0,
                  noise=0.0, kind="ellipse")
    if clutter:
        img = compose(img, centres[1:], rng, (6.0, 4.0), contrast=-40.0, noise=0.0,
                      kind="ellipse")
    img[52:55, 10:110] -= 45.0
    return img


def test_oversize_merged_blob_is_dropped_without_the_split():
    r = morphological_detect(_scene(False), WIN, SIZE, polarity="dark")
    assert not r.ok and r.reason == "mf_none"


def test_split_recovers_the_target_from_the_merged_blob():
    r = morphological_detect(_scene(False), WIN, SIZE, polarity="dark", split_frac=0.5)
    assert r.ok and r.n_candidates == 1
    # Refined on its own pixels above the cut, not pulled towards the streak it touches.
    assert np.hypot(r.uv[0] - 60.0, r.uv[1] - 50.0) < 0.6
    assert r.area_px < 4 * SIZE[0] * SIZE[1]


def test_clutter_is_not_the_only_candidate_once_the_target_is_split_out():
    img = _scene(True)
    # Without the split the clutter blob is the "only" candidate: a wrong detection.
    r0 = morphological_detect(img, WIN, SIZE, polarity="dark")
    assert r0.ok and np.hypot(r0.uv[0] - 45.0, r0.uv[1] - 68.0) < 1.5
    # With it, the target is a candidate too: two candidates, the paper's "ambiguous".
    r1 = morphological_detect(img, WIN, SIZE, polarity="dark", split_frac=0.5)
    assert not r1.ok and r1.reason == "mf_ambiguous" and r1.n_candidates == 2


def test_weak_oversize_blob_is_not_split_below_min_snr():
    # The streak alone (no target): its peak is ~45 sigma; with min_snr above that nothing
    # of it may become a candidate, split or not.
    img = np.full((100, 120), 230.0)
    img[52:55, 10:110] -= 45.0
    for frac in (0.0, 0.5):
        r = morphological_detect(img, WIN, SIZE, polarity="dark", min_snr=60.0,
                                 split_frac=frac)
        assert not r.ok and r.reason == "mf_none"


@pytest.mark.parametrize("bad", [-0.1, 1.0, float("nan")])
def test_split_frac_is_validated(bad):
    from vision.params import TrackerParams

    with pytest.raises(ValueError, match="mf_split_frac"):
        TrackerParams(mf_split_frac=bad)


def test_tracker_mf_splits_a_target_merged_with_a_fringe():
    """End to end: TM fails (thresholds out of reach), the MF of the tracking window sees the
    target merged with a cloud-edge fringe; ``mf_split_frac`` (the tracker's default) finds
    it, 0 drops the blob."""
    from vision_synth import C_BC, camera, make_sequence, size_at, start_track, template_db

    from vision.params import TrackerParams
    from vision.tracker import TargetInput, track_target

    cam, select = camera(), template_db()
    seq = make_sequence(np.random.default_rng(7), n=3)
    uv = seq["uv"][1, 0]
    wh = size_at(float(seq["range"][1, 0]))
    img = compose(np.full((480, 752), 220.0), [tuple(uv)], np.random.default_rng(3), wh,
                  contrast=-100.0, noise=2.0)
    v0 = int(round(uv[1] + 0.5 * wh[1] + 1.0))
    img[v0 : v0 + 6, int(uv[0]) - 60 : int(uv[0]) + 60] -= 45.0  # the fringe, 1 px below it
    img = np.clip(img, 0, 255).astype(np.uint8)
    out = {}
    for frac in (0.0, 0.5):
        p = TrackerParams(tau_tr_in=0.999, tau_tr_out=0.999, mf_split_frac=frac)
        s = start_track(seq, p, select, cam)
        _, r = track_target(s, seq["t"][1], img, cam, C_BC, seq["C_nb"][1], "d1",
                            TargetInput(select, seq["rho_n"][1][0]), p)
        out[frac] = r
    assert "MF:mf_none" in out[0.0].detail and not out[0.0].declared
    r = out[0.5]
    assert r.declared and r.method == "MF", r.detail
    assert np.hypot(r.u - uv[0], r.v - uv[1]) < 0.5, (r.u - uv[0], r.v - uv[1])


def test_ambiguous_result_lists_the_candidates():
    img = _scene(True)
    r = morphological_detect(img, WIN, SIZE, polarity="dark", split_frac=0.5)
    assert r.reason == "mf_ambiguous" and len(r.candidates_uv) == 2
    near = sorted(r.candidates_uv, key=lambda c: np.hypot(c[0] - 60.0, c[1] - 50.0))
    assert np.hypot(near[0][0] - 60.0, near[0][1] - 50.0) < 1.5
    assert np.hypot(near[1][0] - 45.0, near[1][1] - 68.0) < 1.5
    # Searching again with one of them preferred returns that one.
    r2 = morphological_detect(img, WIN, SIZE, polarity="dark", split_frac=0.5,
                              prefer_uv=near[1], prefer_px=0.5)
    assert r2.ok and np.hypot(r2.uv[0] - 45.0, r2.uv[1] - 68.0) < 1.5
    assert morphological_detect(_scene(False), WIN, SIZE, polarity="dark",
                                split_frac=0.5).candidates_uv == ()


def test_grey_pick_takes_the_only_candidate_like_the_template():
    from vision.params import TrackerParams
    from vision.tracker import _mf_grey_pick

    class _Frame:
        def __init__(self, image):
            self.image = image

    tpl = np.full((11, 15), 200, np.uint8)
    tpl[4:7, 4:11] = 40
    img = np.full((120, 160), 200, np.uint8)
    img[40:51, 33:48] = tpl  # like the template, centre (40, 45)
    img[40:51, 73:88] = tpl
    img[46:, 60:110] = 40  # a skyline bump: terrain under it, centre (80, 45)
    p = TrackerParams(mf_grey_pick=0.5)
    steps: list[str] = []
    assert _mf_grey_pick(_Frame(img), tpl, ((80.0, 45.0), (40.0, 45.0)), p, steps) == (40.0,
                                                                                     45.0)
    assert steps[0].startswith("MF_PICK:grey(")
    img2 = img.copy()
    img2[40:51, 113:128] = tpl  # a second look-alike on sky: no single pick
    assert _mf_grey_pick(_Frame(img2), tpl, ((80.0, 45.0), (40.0, 45.0), (120.0, 45.0)), p,
                         steps) is None
    assert TrackerParams().mf_grey_pick == 0.0  # off by default (docs/vision.md §8.0.11)
    with pytest.raises(ValueError, match="mf_grey_pick"):
        TrackerParams(mf_grey_pick=1.5)
