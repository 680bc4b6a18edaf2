"""Tests of vision/template.py: eq. (7), sub-pixel cut, Harris re-centring, scale adaptation."""

from __future__ import annotations

import numpy as np
import pytest
from vision_synth import background, clean_template, compose

from vision.matching import match_template
from vision.template import (
    adapt_template_scale,
    center_template,
    extract_patch,
    harris_center,
    scale_template,
    should_update,
    update_template,
)

SIZE = (15.0, 10.0)


def _scene(rng, c, noise=1.0, size=SIZE, shape=(100, 120)):
    return compose(background(shape, rng, gradient=20.0), [c], rng, size, contrast=-100.0,
                   noise=noise)


def test_eq7_update_band():
    assert should_update(0.865, 0.86, 0.87)
    assert not should_update(0.86, 0.86, 0.87)  # strict on both sides
    assert not should_update(0.87, 0.86, 0.87)
    assert not should_update(0.95, 0.86, 0.87)
    assert not should_update(0.865, 0.86, 0.86)  # tau_upd <= tau_tr_in: never while tracking


def test_extract_patch_is_subpixel_centred():
    rng = np.random.default_rng(0)
    c = (60.37, 49.71)
    img = _scene(rng, c, noise=0.0)
    tpl = clean_template()
    patch, why = extract_patch(img, c, (tpl.shape[1], tpl.shape[0]))
    assert why is None and patch.shape == tpl.shape and patch.dtype == np.float32
    # The cut patch, used as a template, finds the target at the same place.
    img2 = _scene(rng, (70.0, 40.0), noise=0.0)
    r = match_template(img2, patch, (60, 80, 30, 50))
    assert np.hypot(r.uv[0] - 70.0, r.uv[1] - 40.0) < 0.1


def test_extract_patch_failures():
    img = np.zeros((50, 60), np.float32)
    assert extract_patch(img, (2.0, 25.0), (11, 11))[1] == "target_at_border"
    assert extract_patch(img, (30.0, 48.0), (11, 11))[1] == "target_at_border"
    assert extract_patch(img, (np.nan, 25.0), (11, 11))[1] == "target_at_border"
    mask = np.ones(img.shape, bool)
    mask[20:30, 25:35] = False
    assert extract_patch(img, (30.0, 25.0), (11, 11), mask)[1] == "masked"


@pytest.mark.parametrize("size", [(15.0, 10.0), (9.0, 6.0)])
def test_harris_finds_the_target_middle(size):
    rng = np.random.default_rng(1)
    errs = []
    for _ in range(20):
        off = rng.uniform(-2.5, 2.5, 2)
        c = (20.0 + off[0], 20.0 + off[1])
        img = _scene(rng, c, noise=1.0, size=size, shape=(41, 41))
        h = harris_center(img, int(round(max(size))) | 1, 3.0)
        assert h is not None
        errs.append(np.subtract((20.0 + h[0], 20.0 + h[1]), c))
    # The corner window spans the target, so the strongest "corner" is its middle.
    assert np.abs(errs).max() < 0.5 and np.sqrt(np.mean(np.square(errs))) < 0.2


@pytest.mark.parametrize("method", ["harris", "centroid"])
def test_update_recenters_a_drifted_template(method):
    rng = np.random.default_rng(2)
    c = (60.3, 50.6)
    img = _scene(rng, c, noise=1.0)
    tpl = clean_template()
    # The measurement has drifted by (+2, -1.5) px: the re-centred template is back on target.
    upd = update_template(img, (c[0] + 2.0, c[1] - 1.5), (tpl.shape[1], tpl.shape[0]), SIZE,
                          recenter=method, max_shift_px=3.0)
    assert upd.ok and upd.template.shape == tpl.shape
    assert np.hypot(upd.center_uv[0] - c[0], upd.center_uv[1] - c[1]) < 0.35
    assert not upd.template.flags.writeable
    # Matching it back onto a fresh frame reports the target centre, not the drifted point.
    img2 = _scene(rng, (55.0, 45.0), noise=1.0)
    r = match_template(img2, upd.template, (45, 65, 35, 55))
    assert np.hypot(r.uv[0] - 55.0, r.uv[1] - 45.0) < 0.4


def test_update_without_recentering_and_deadband():
    rng = np.random.default_rng(3)
    c = (60.3, 50.6)
    img = _scene(rng, c, noise=1.0)
    size_wh = (21, 17)
    upd = update_template(img, (c[0] + 2.0, c[1]), size_wh, SIZE, recenter="none")
    assert upd.ok and upd.shift_uv == (0.0, 0.0) and upd.center_uv == (c[0] + 2.0, c[1])
    # A 0.2 px Harris correction is within the deadband: not applied.
    upd = update_template(img, (c[0] + 0.2, c[1]), size_wh, SIZE, recenter="harris")
    assert upd.shift_uv == (0.0, 0.0)
    # A shift beyond max_shift_px is refused (the corner belongs to something else).
    upd = update_template(img, (c[0] + 2.0, c[1]), size_wh, SIZE, recenter="harris",
                          max_shift_px=1.0)
    assert upd.ok and upd.shift_uv == (0.0, 0.0) and upd.reason == "recenter_rejected"
    with pytest.raises(ValueError, match="recenter"):
        update_template(img, c, size_wh, SIZE, recenter="sift")


def test_update_failures():
    rng = np.random.default_rng(4)
    img = _scene(rng, (60.0, 50.0))
    assert update_template(img, (3.0, 50.0), (21, 17), SIZE).reason == "target_at_border"
    flat = np.full((100, 120), 9.0, np.float32)
    upd = update_template(flat, (60.0, 50.0), (21, 17), SIZE, recenter="none")
    assert not upd.ok and upd.reason == "flat_template"


def test_scale_template_keeps_the_centre():
    big = clean_template((15.0, 10.0))
    for factor, size in [(0.6, (9.0, 6.0)), (1.5, (22.5, 15.0))]:
        t = scale_template(big, factor)
        assert t.shape[0] % 2 == 1 and t.shape[1] % 2 == 1
        assert abs(t.shape[1] - big.shape[1] * factor) <= 1.5
        # The rescaled template locates a target of the new size at its true centre.
        rng = np.random.default_rng(5)
        c = (60.4, 50.3)
        img = _scene(rng, c, noise=0.0, size=size)
        r = match_template(img, t, (50, 70, 40, 60))
        assert r.score > 0.9
        assert np.hypot(r.uv[0] - c[0], r.uv[1] - c[1]) < 0.15
    assert scale_template(big, 0.05) is None
    with pytest.raises(ValueError, match="factor"):
        scale_template(big, -1.0)


def test_adapt_template_scale():
    t = clean_template((15.0, 10.0))
    same, r = adapt_template_scale(t, 53.0, 55.0, tol=0.1)
    assert same is t and r == 53.0
    out, r = adapt_template_scale(t, 53.0, 106.0, tol=0.1)
    assert r == 106.0 and out.shape[1] < t.shape[1]
    out, r = adapt_template_scale(t, 53.0, 5000.0, tol=0.1)
    assert out is None and r == 53.0
    with pytest.raises(ValueError, match="range_m"):
        adapt_template_scale(t, 53.0, float("nan"))
    with pytest.raises(ValueError, match="template_range_m"):
        adapt_template_scale(t, 0.0, 50.0)


def test_center_template_moves_the_labelled_centre_to_the_middle():
    rng = np.random.default_rng(6)
    c = (60.3, 50.6)
    img = _scene(rng, c, noise=0.0)
    # A database crop whose target centre is 2.3 px left / 1.4 px above its geometric centre.
    off = (-2.3, -1.4)
    patch, _ = extract_patch(img, (c[0] - off[0], c[1] - off[1]), (23, 17))
    centre_px = (11.0 + off[0], 8.0 + off[1])
    t = center_template(patch, centre_px)
    assert t.shape == patch.shape and not t.flags.writeable
    img2 = _scene(rng, (70.2, 45.7), noise=0.0)
    r = match_template(img2, t, (60, 80, 35, 55))
    assert np.hypot(r.uv[0] - 70.2, r.uv[1] - 45.7) < 0.15
    r0 = match_template(img2, patch, (60, 80, 35, 55))  # uncorrected: off by the offset
    assert np.hypot(r0.uv[0] - 70.2 + off[0], r0.uv[1] - 45.7 + off[1]) < 0.3
    same = center_template(patch, (11.0, 8.0))
    assert same is not patch and patch.flags.writeable  # the input is not frozen
    np.testing.assert_array_equal(same, patch)
    with pytest.raises(ValueError, match="centre_px"):
        center_template(patch, (40.0, 8.0))
