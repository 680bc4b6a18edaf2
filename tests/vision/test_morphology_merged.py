"""A target merged with a clutter fringe: the centroid refinement starts at the peak."""

from __future__ import annotations

import numpy as np
from vision_synth import compose

from vision.morphology import morphological_detect

SIZE = (8.0, 5.0)
WIN = (60 - 25, 60 + 25, 50 - 25, 50 + 25)


def _merged_scene(tail_contrast: float) -> np.ndarray:
    """A dark 8x5 px target at (60, 50) on a flat sky, with a weaker dark streak (a cloud
    edge's fringe) that starts 1 px from it and runs 24 px down and to the right, so that the
    two form one candidate whose weighted centroid lies between them."""
    rng = np.random.default_rng(3)
    img = compose(np.full((100, 120), 230.0), [(60.0, 50.0)], rng, SIZE, contrast=-90.0,
                  noise=0.0, kind="ellipse")
    for k in range(24):
        u, v = 65 + k, 52 + k // 2
        img[v - 1: v + 2, u] -= tail_contrast
    return img


def test_merged_fringe_does_not_pull_the_target():
    img = _merged_scene(tail_contrast=45.0)
    r = morphological_detect(img, WIN, SIZE, polarity="dark")
    assert r.ok and r.n_candidates == 1
    assert r.area_px > 2 * SIZE[0] * SIZE[1]  # the fringe is part of the one candidate
    assert np.hypot(r.uv[0] - 60.0, r.uv[1] - 50.0) < 1.5  # ...but not of the position


def test_compact_target_is_unchanged_by_a_faint_fringe():
    # A fringe too faint to pass eq. (6): the plain centroid, sub-pixel.
    img = _merged_scene(tail_contrast=0.0)
    r = morphological_detect(img, WIN, SIZE, polarity="dark")
    assert r.ok and np.hypot(r.uv[0] - 60.0, r.uv[1] - 50.0) < 0.2
