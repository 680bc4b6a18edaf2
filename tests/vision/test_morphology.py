"""Tests of vision/morphology.py: hat filters, eq. (6), one-candidate rule, polarity, centroid."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from vision_synth import background, clean_template, compose

from vision.morphology import (
    hat_filter,
    morphological_detect,
    noise_sigma,
    structuring_element_size,
    template_polarity,
)

SIZE = (15.0, 10.0)
WIN = (60 - 25, 60 + 25, 50 - 25, 50 + 25)  # the paper's 50x50 window around (60, 50)


def _img(rng, centers, contrast=-90.0, noise=3.0, size=SIZE, kind="cross", clutter=0.0):
    bg = background((100, 120), rng, gradient=40.0, clutter=clutter)
    return compose(bg, centers, rng, size, contrast=contrast, noise=noise, kind=kind)


def test_structuring_element_size():
    assert structuring_element_size((15.0, 10.0)) == (23, 15)
    assert structuring_element_size((1.0, 0.5)) == (3, 3)
    kw, kh = structuring_element_size((8.2, 5.5), 2.0)
    assert kw % 2 == 1 and kh % 2 == 1 and kw >= 16.4 and kh >= 11
    with pytest.raises(ValueError, match="expected_wh_px"):
        structuring_element_size((0.0, 5.0))


def test_hat_filters_extract_their_polarity_only():
    rng = np.random.default_rng(0)
    dark = _img(rng, [(60.0, 50.0)], contrast=-80.0, noise=0.0, kind="ellipse")
    bright = _img(rng, [(60.0, 50.0)], contrast=+80.0, noise=0.0, kind="ellipse")
    k = structuring_element_size(SIZE)
    assert hat_filter(dark, k, "dark")[50, 60] > 60 and hat_filter(dark, k, "bright").max() < 10
    assert hat_filter(bright, k, "bright")[50, 60] > 60 and hat_filter(bright, k, "dark").max() < 10
    with pytest.raises(ValueError, match="polarity"):
        hat_filter(dark, k, "grey")


def test_noise_sigma_ignores_gradients():
    rng = np.random.default_rng(1)
    img = background((100, 120), rng, gradient=80.0) + rng.normal(0, 5.0, (100, 120))
    assert noise_sigma(img.astype(np.float32)) == pytest.approx(5.0, rel=0.1)


def test_template_polarity():
    assert template_polarity(clean_template(contrast=-80.0)) == "dark"
    assert template_polarity(clean_template(contrast=+80.0)) == "bright"
    assert template_polarity(np.full((11, 11), 100.0)) == "both"


@pytest.mark.parametrize("size, kind", [((15.0, 10.0), "cross"), ((9.0, 6.0), "cross"),
                                        ((5.0, 3.5), "ellipse")])
def test_single_blob_subpixel_centroid(size, kind):
    rng = np.random.default_rng(2)
    errs = []
    for _ in range(30):
        c = (60.0 + rng.uniform(-10, 10), 50.0 + rng.uniform(-10, 10))
        img = _img(rng, [c], noise=1.0, size=size, kind=kind)
        r = morphological_detect(img, WIN, size, polarity="dark")
        assert r.ok, r.reason
        assert r.n_candidates == 1 and r.polarity == "dark" and r.area_px > 0
        errs.append(np.subtract(r.uv, c))
    errs = np.abs(np.array(errs))
    assert errs.max() < 0.2, errs.max()  # measured 0.03-0.06 px RMS


def test_covariance_is_honest_on_average():
    rng = np.random.default_rng(3)
    nees = []
    for _ in range(150):
        c = (60.0 + rng.uniform(-0.5, 0.5), 50.0 + rng.uniform(-0.5, 0.5))
        img = _img(rng, [c], noise=8.0)
        r = morphological_detect(img, WIN, SIZE, polarity="dark")
        assert r.ok
        e = np.subtract(r.uv, c)
        nees.append(e @ np.linalg.solve(r.cov_uv, e))
    # Measured 1.1-2.5 over target sizes 5-15 px and noise 3-8 (slightly conservative for
    # small targets); 2 is the chi-square(2) mean.
    assert 1.2 < np.mean(nees) < 3.2, np.mean(nees)


def test_two_blobs_are_ambiguous_one_is_picked():
    rng = np.random.default_rng(4)
    img = _img(rng, [(48.0, 50.0), (72.0, 50.0)])
    r = morphological_detect(img, WIN, SIZE, polarity="dark")
    assert not r.ok and r.reason == "mf_ambiguous" and r.n_candidates == 2
    img = _img(rng, [(48.0, 50.0)])
    r = morphological_detect(img, WIN, SIZE, polarity="dark")
    assert r.ok and abs(r.uv[0] - 48.0) < 0.3


def test_no_blob():
    rng = np.random.default_rng(5)
    img = _img(rng, [], noise=3.0)
    r = morphological_detect(img, WIN, SIZE, polarity="dark")
    assert not r.ok and r.reason == "mf_none" and np.isnan(r.uv[0])


def test_small_speck_is_discarded_as_outlier():
    """The paper's Figure 8c: the smaller extracted region is discarded by its size."""
    rng = np.random.default_rng(6)
    img = _img(rng, [(55.0, 50.0)])
    img[40, 75] -= 80.0  # a one-pixel dark speck (a bird, a dead pixel)
    r = morphological_detect(img, WIN, SIZE, polarity="dark")
    assert r.ok and abs(r.uv[0] - 55.0) < 0.3


def test_large_dark_region_is_not_a_candidate():
    rng = np.random.default_rng(7)
    img = _img(rng, [(60.0, 40.0)])
    img[60:, :] -= 70.0  # terrain below a straight horizon
    r = morphological_detect(img, WIN, SIZE, polarity="dark")
    assert r.ok and np.hypot(r.uv[0] - 60.0, r.uv[1] - 40.0) < 0.3


def test_fragments_are_merged_into_one_candidate():
    rng = np.random.default_rng(8)
    img = _img(rng, [], noise=1.0)
    # Two halves of a target split by a 1 px gap (a thin bright arm, a cloud wisp).
    img[45:55, 52:59] -= 80.0
    img[45:55, 60:67] -= 80.0
    r = morphological_detect(img, WIN, SIZE, polarity="dark", merge_px=1.5)
    assert r.ok and abs(r.uv[0] - 59.0) < 0.3
    r = morphological_detect(img, WIN, SIZE, polarity="dark", merge_px=0.0)
    assert r.reason == "mf_ambiguous"


def test_polarity_auto_choice():
    rng = np.random.default_rng(9)
    # Ellipses: a cross also has bright gaps between its dark arms, which a top-hat sees.
    bright = _img(rng, [(60.0, 50.0)], contrast=+90.0, kind="ellipse")
    dark = _img(rng, [(60.0, 50.0)], contrast=-90.0, kind="ellipse")
    # No template: both filters run, the stronger response wins.
    assert morphological_detect(bright, WIN, SIZE, polarity="auto").polarity == "bright"
    assert morphological_detect(dark, WIN, SIZE, polarity="auto").polarity == "dark"
    # With a template, its polarity decides.
    r = morphological_detect(bright, WIN, SIZE, polarity="auto",
                             template=clean_template(contrast=+90.0, kind="ellipse"))
    assert r.ok and r.polarity == "bright" and abs(r.uv[0] - 60.0) < 0.3
    r = morphological_detect(bright, WIN, SIZE, polarity="dark")
    assert not r.ok


def test_robust_statistics_keep_a_near_target():
    """With the literal eq. (6) (mean, std) a 19x13 px target (42 m) in the 50x50 window inflates
    σ_BH above its own contrast/6 and is lost; the robust estimate keeps it."""
    rng = np.random.default_rng(10)
    size = (19.0, 12.7)
    img = _img(rng, [(60.0, 50.0)], noise=3.0, kind="ellipse", size=size)
    assert morphological_detect(img, WIN, size, polarity="dark", stats="robust").ok
    assert morphological_detect(img, WIN, size, polarity="dark", stats="plain").reason == "mf_none"
    with pytest.raises(ValueError, match="stats"):
        morphological_detect(img, WIN, SIZE, polarity="dark", stats="median")


def test_target_at_image_border():
    rng = np.random.default_rng(11)
    img = _img(rng, [(3.0, 50.0)])
    r = morphological_detect(img, (0, 30, 25, 75), SIZE, polarity="dark")
    assert not r.ok and r.reason == "target_at_border"


def test_window_outside_image_and_mask():
    rng = np.random.default_rng(12)
    img = _img(rng, [(60.0, 50.0), (60.0, 26.0)])
    assert morphological_detect(img, (300, 350, 10, 20), SIZE).reason == "region_outside_image"
    assert morphological_detect(img, (np.nan, 1, 1, 2), SIZE).reason == "region_outside_image"
    mask = np.ones(img.shape, bool)
    r = morphological_detect(img, WIN, SIZE, polarity="dark", valid_mask=mask)
    assert r.reason == "mf_ambiguous"
    mask[:32, :] = False  # burned-in text over the upper blob
    r = morphological_detect(img, WIN, SIZE, polarity="dark", valid_mask=mask)
    assert r.ok and abs(r.uv[1] - 50.0) < 0.3
    mask[:] = False
    assert morphological_detect(img, WIN, SIZE, valid_mask=mask).reason == "masked"
    with pytest.raises(ValueError, match="polarity"):
        morphological_detect(img, WIN, SIZE, polarity="grey")


def test_exclusion_zone_removes_a_claimed_candidate():
    rng = np.random.default_rng(13)
    img = _img(rng, [(48.0, 50.0), (72.0, 50.0)])
    r = morphological_detect(img, WIN, SIZE, polarity="dark", exclude=((48.0, 50.0, 10.0),))
    assert r.ok and abs(r.uv[0] - 72.0) < 0.3


def test_correlated_clutter_inflates_the_centroid_covariance():
    from vision.morphology import _correlation_inflation

    rng = np.random.default_rng(14)
    bgmask = np.ones((60, 60), bool)
    white = [_correlation_inflation(rng.normal(0, 3, (60, 60)), bgmask) for _ in range(20)]
    assert 1.0 <= np.mean(white) < 1.2
    smooth = [_correlation_inflation(cv2.GaussianBlur(rng.normal(0, 3, (60, 60)), (0, 0), 2.0),
                                     bgmask) for _ in range(20)]
    assert np.mean(smooth) > 5.0
    # End to end: the same target over smooth clutter of the same per-pixel spread as white
    # noise gets a larger covariance.
    clutter = cv2.GaussianBlur(np.random.default_rng(16).normal(0, 12, (100, 120))
                               .astype(np.float32), (0, 0), 2.0)
    sd = float(clutter.std())
    img_w = _img(np.random.default_rng(15), [(60.0, 50.0)], noise=sd)
    img_c = _img(np.random.default_rng(15), [(60.0, 50.0)], noise=0.0) + clutter
    rw = morphological_detect(img_w, WIN, SIZE, polarity="dark", cov_floor_px=0.0)
    rc = morphological_detect(img_c, WIN, SIZE, polarity="dark", cov_floor_px=0.0)
    assert rw.ok and rc.ok
    assert np.trace(rc.cov_uv) > 2.0 * np.trace(rw.cov_uv)
