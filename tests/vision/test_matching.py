"""Tests of vision/matching.py: NCC search, sub-pixel peak, covariance honesty, failure paths."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from vision_synth import background, clean_template, compose

from vision.matching import (
    match_candidates,
    match_template,
    ncc_covariance,
    residual_inflation,
    subpixel_peak,
    template_center,
)


def _scene(rng, c, size=(15.0, 10.0), noise=0.0, kind="cross", shape=(100, 120), gradient=40.0):
    bg = background(shape, rng, gradient=gradient)
    return compose(bg, [c], rng, size, noise=noise, kind=kind)


def test_template_center():
    assert template_center((11, 21)) == (10.0, 5.0)
    assert template_center((10, 20)) == (9.5, 4.5)


@pytest.mark.parametrize("method", ["gaussian", "quadratic"])
@pytest.mark.parametrize("size, kind", [((15.0, 10.0), "cross"), ((9.0, 6.0), "cross"),
                                        ((5.0, 3.5), "ellipse")])
def test_subpixel_accuracy_on_clean_targets(method, size, kind):
    rng = np.random.default_rng(1)
    tpl = clean_template(size, kind=kind)
    errs = []
    for _ in range(40):
        c = (60.0 + rng.uniform(-3, 3), 50.0 + rng.uniform(-3, 3))
        img = _scene(rng, c, size, noise=0.0, kind=kind)
        r = match_template(img, tpl, (c[0] - 8, c[0] + 8, c[1] - 8, c[1] + 8), subpixel=method)
        assert r.ok and r.score > 0.9
        errs.append(np.subtract(r.uv, c))
    errs = np.abs(np.array(errs))
    # The brief asks < 0.2 px; measured 0.01-0.05 px RMS (the background gradient biases the
    # NCC by ~0.02-0.04 px).
    assert errs.max() < 0.12, errs.max()
    assert np.sqrt((errs**2).mean()) < 0.06


def test_integer_peak_is_worse_than_subpixel():
    rng = np.random.default_rng(2)
    tpl = clean_template()
    e_int, e_sub = [], []
    for _ in range(30):
        c = (60.0 + rng.uniform(-0.5, 0.5), 50.0 + rng.uniform(-0.5, 0.5))
        img = _scene(rng, c)
        b = (50, 70, 40, 60)
        e_int.append(np.subtract(match_template(img, tpl, b, subpixel="none").uv, c))
        e_sub.append(np.subtract(match_template(img, tpl, b).uv, c))
    assert np.sqrt(np.mean(np.square(e_int))) > 0.2  # ~ uniform on ±0.5 px: 0.29 px RMS
    assert np.sqrt(np.mean(np.square(e_sub))) < 0.06


@pytest.mark.parametrize("size, kind, noise", [((15.0, 10.0), "cross", 8.0),
                                               ((9.0, 6.0), "cross", 12.0),
                                               ((15.0, 10.0), "ellipse", 16.0)])
def test_covariance_is_honest(size, kind, noise):
    """Normalised squared error averages 2 (a chi-square with 2 dof) over noise realisations."""
    rng = np.random.default_rng(3)
    tpl = clean_template(size, kind=kind)
    nees = []
    for _ in range(150):
        c = (60.0 + rng.uniform(-0.5, 0.5), 50.0 + rng.uniform(-0.5, 0.5))
        img = _scene(rng, c, size, noise=noise, kind=kind, gradient=0.0)
        # No floor: this checks the noise model itself (the floor covers interpolation bias).
        r = match_template(img, tpl, (c[0] - 8, c[0] + 8, c[1] - 8, c[1] + 8), cov_floor_px=0.0)
        e = np.subtract(r.uv, c)
        nees.append(e @ np.linalg.solve(r.cov_uv, e))
    m = float(np.mean(nees))
    # 150 samples of chi2(2): the mean has a standard error of ~0.16; measured 1.8-2.3.
    assert 1.5 < m < 2.6, m


def test_covariance_stays_honest_on_a_gradient_at_low_noise():
    """At low noise the gradient bias (~0.03 px) dominates the white-noise error; the residual
    inflation sees the correlated residual and keeps the normalised error honest."""
    rng = np.random.default_rng(13)
    tpl = clean_template()
    nees = []
    for _ in range(150):
        c = (60.0 + rng.uniform(-0.5, 0.5), 50.0 + rng.uniform(-0.5, 0.5))
        img = _scene(rng, c, noise=1.0, gradient=40.0)
        r = match_template(img, tpl, (c[0] - 8, c[0] + 8, c[1] - 8, c[1] + 8))
        e = np.subtract(r.uv, c)
        nees.append(e @ np.linalg.solve(r.cov_uv, e))
    assert 1.3 < np.mean(nees) < 2.8, np.mean(nees)  # measured 1.6-2.3


def test_residual_inflation():
    rng = np.random.default_rng(14)
    tpl = clean_template()
    white = [residual_inflation(tpl + rng.normal(0, 5.0, tpl.shape), tpl) for _ in range(50)]
    assert 1.0 <= np.mean(white) < 1.3
    smooth = []
    for _ in range(50):
        n = cv2.GaussianBlur(rng.normal(0, 5.0, (tpl.shape[0] + 8, tpl.shape[1] + 8)), (0, 0), 1.5)
        smooth.append(residual_inflation(tpl + n[4:-4, 4:-4], tpl))
    assert np.mean(smooth) > 2.0
    assert residual_inflation(tpl, tpl) == 1.0  # no residual
    assert residual_inflation(tpl[:3, :3], tpl[:3, :3]) == 1.0  # too small to tell


def test_covariance_grows_with_noise_and_shrinks_with_target_size():
    rng = np.random.default_rng(4)

    def mean_cov(size, noise):
        tpl = clean_template(size)
        covs = []
        for _ in range(20):
            c = (60.3, 50.2)
            img = _scene(rng, c, size, noise=noise)
            covs.append(match_template(img, tpl, (52, 68, 42, 58), cov_floor_px=0.0).cov_uv)
        return np.mean(covs, axis=0)

    lo, hi = mean_cov((15.0, 10.0), 3.0), mean_cov((15.0, 10.0), 15.0)
    assert hi[0, 0] > 4 * lo[0, 0] and hi[1, 1] > 4 * lo[1, 1]
    small = mean_cov((7.0, 4.7), 15.0)
    assert small[0, 0] > hi[0, 0]
    for C in (lo, hi, small):
        assert np.all(np.linalg.eigvalsh(C) > 0)


def test_region_restricts_the_search():
    rng = np.random.default_rng(5)
    bg = background((120, 200), rng)
    img = compose(bg, [(50.0, 60.0), (150.0, 60.0)], rng, noise=1.0)
    tpl = clean_template()
    r = match_template(img, tpl, (130, 170, 40, 80))
    assert abs(r.uv[0] - 150.0) < 0.2
    r = match_template(img, tpl, (30, 70, 40, 80))
    assert abs(r.uv[0] - 50.0) < 0.2
    assert r.n_positions == 41 * 41


def test_whole_image_search():
    rng = np.random.default_rng(6)
    img = _scene(rng, (83.4, 31.7), noise=2.0)
    r = match_template(img, clean_template())
    assert r.ok and np.hypot(r.uv[0] - 83.4, r.uv[1] - 31.7) < 0.15
    assert not r.at_image_border


def test_uint8_image_works():
    rng = np.random.default_rng(7)
    bg = background((100, 120), rng)
    img = compose(bg, [(60.2, 50.7)], rng, noise=2.0, as_uint8=True)
    r = match_template(img, clean_template(), (50, 70, 40, 60))
    assert np.hypot(r.uv[0] - 60.2, r.uv[1] - 50.7) < 0.15


def test_mask_excludes_positions():
    rng = np.random.default_rng(8)
    bg = background((120, 200), rng)
    img = compose(bg, [(50.0, 60.0), (150.0, 60.0)], rng, noise=1.0)
    tpl = clean_template()
    mask = np.ones(img.shape, bool)
    mask[:, :100] = False  # burned-in text over the left target
    r = match_template(img, tpl, None, mask)
    assert abs(r.uv[0] - 150.0) < 0.2
    mask[:] = False
    r = match_template(img, tpl, None, mask)
    assert not r.ok and r.reason == "masked"


def test_failure_reasons():
    rng = np.random.default_rng(9)
    img = _scene(rng, (60.0, 50.0))
    tpl = clean_template()
    assert match_template(img, np.zeros((200, 10), np.float32)).reason == "template_too_large"
    assert match_template(img, np.full((11, 11), 7.0, np.float32)).reason == "flat_template"
    r = match_template(img, tpl, (300, 350, 10, 20))
    assert not r.ok and r.reason == "region_outside_image" and np.isnan(r.score)
    r = match_template(img, tpl, (0, 3, 40, 60))  # inside the image, but the template can't fit
    assert r.reason == "region_at_border"
    assert match_template(img, tpl, (np.nan, 3, 40, 60)).reason == "region_outside_image"
    flat = np.full((100, 120), 100.0, np.float32)
    r = match_template(flat, tpl)  # 0/0 everywhere: never a spurious high score
    assert not (r.ok and r.score > 0.5)
    nan_img = np.full((100, 120), np.nan, np.float32)
    r = match_template(nan_img, tpl)
    assert not (r.ok and r.score > 0.5)
    with pytest.raises(ValueError, match="subpixel"):
        match_template(img, tpl, subpixel="spline")


def test_peak_at_image_border_is_flagged():
    rng = np.random.default_rng(10)
    img = _scene(rng, (4.0, 50.0), noise=1.0)  # target cut by the left edge
    tpl = clean_template()
    r = match_template(img, tpl)
    assert r.ok and r.at_image_border
    assert r.cov_uv[0, 0] >= 1.0 / 12.0  # the cut axis could not be refined


def test_peak_beyond_region_edge_is_inflated_not_moved_out():
    rng = np.random.default_rng(11)
    img = _scene(rng, (66.0, 50.0), noise=0.5)
    tpl = clean_template()
    r = match_template(img, tpl, (50, 62, 44, 56))  # the target centre is 4 px right of the box
    assert r.ok and r.uv[0] <= 62.5 + 1e-9
    assert r.cov_uv[0, 0] >= 0.25


def test_subpixel_peak_on_analytic_surfaces():
    du0, dv0 = 0.31, -0.22
    yy, xx = np.mgrid[-1:2, -1:2].astype(float)
    z = 0.9 - 0.1 * (xx - du0) ** 2 - 0.05 * (yy - dv0) ** 2
    du, dv, H, extra, zp = subpixel_peak(z, "quadratic")
    assert abs(du - du0) < 1e-12 and abs(dv - dv0) < 1e-12
    np.testing.assert_allclose(H, [[-0.2, 0.0], [0.0, -0.1]], atol=1e-12)
    assert abs(zp - 0.9) < 1e-12 and np.all(extra == 0)
    g = np.exp(-((xx - du0) ** 2) / 3.0 - (yy - dv0) ** 2 / 2.0)
    du, dv, _, _, _ = subpixel_peak(g, "gaussian")
    assert abs(du - du0) < 1e-12 and abs(dv - dv0) < 1e-12
    z2 = z.copy()
    z2[1, 0] = np.nan  # missing left neighbour
    du, dv, _, extra, _ = subpixel_peak(z2, "quadratic")
    assert du == 0.0 and extra[0] == pytest.approx(1.0 / 12.0) and extra[1] == 0.0
    with pytest.raises(ValueError, match="subpixel"):
        subpixel_peak(z, "cubic")


def test_ncc_covariance_formula():
    H = np.array([[-0.2, 0.0], [0.0, -0.1]])
    c = ncc_covariance(0.9, H, 100, scale=1.0, floor_px=0.0)
    nsr = (1 - 0.81) / (0.81 * 100)
    np.testing.assert_allclose(c, nsr * np.diag([5.0, 10.0]))
    c2 = ncc_covariance(0.9, H, 100, scale=1.0, floor_px=0.1)
    np.testing.assert_allclose(c2 - c, 0.01 * np.eye(2))
    # An undetermined axis gets a pixel-scale variance, not infinity.
    c3 = ncc_covariance(0.9, np.array([[-0.2, 0.0], [0.0, np.nan]]), 100)
    assert np.isfinite(c3).all() and c3[1, 1] >= 1.0


def test_exclusion_zones_and_candidates():
    rng = np.random.default_rng(12)
    bg = background((120, 300), rng)
    img = compose(bg, [(50.0, 60.0), (150.0, 60.0), (250.0, 60.0)], rng, noise=1.0)
    tpl = clean_template()
    r = match_template(img, tpl, None, exclude=((50.0, 60.0, 12.0), (150.0, 60.0, 12.0)))
    assert abs(r.uv[0] - 250.0) < 0.2
    assert match_template(img, tpl, (40, 60, 50, 70),
                          exclude=((50.0, 60.0, 30.0),)).reason == "masked"
    best, cands = match_candidates(img, tpl, None, max_candidates=5, min_score=0.86)
    assert len(cands) == 3 and best.score == cands[0].score
    assert sorted(round(c.uv[0]) for c in cands) == [50, 150, 250]
    assert all(a.score >= b.score for a, b in zip(cands, cands[1:]))
    best, cands = match_candidates(img, tpl, None, max_candidates=2, min_score=0.86)
    assert len(cands) == 2
    best, cands = match_candidates(img, tpl, (100, 200, 50, 70), min_score=0.999)
    assert cands == [] and abs(best.uv[0] - 150.0) < 0.2  # the best is reported anyway
    best, cands = match_candidates(img, tpl, (1000, 1200, 50, 70))
    assert not best.ok and best.reason == "region_outside_image" and cands == []


def _ncc_covariance_matrix_form(score, hessian, n_pixels, extra_var=None, scale=1.0, floor_px=0.01):
    """The matrix form of ncc_covariance (before its scalar arithmetic): the reference."""
    g = float(np.clip(score, 1e-3, 1.0 - 1e-6))
    nsr = (1.0 - g * g) / (g * g * max(int(n_pixels), 1))
    A = -np.array(hessian, dtype=float)
    if not np.all(np.isfinite(A)):
        A = np.where(np.isfinite(A), A, 0.0)
    d = np.diag(A).copy()
    bad = ~(d > 1e-9)
    if np.any(bad):
        A = np.diag(np.where(bad, 1e-9, d))
    det = A[0, 0] * A[1, 1] - A[0, 1] ** 2
    if det <= 1e-18 * max(A[0, 0] * A[1, 1], 1e-300):
        A = np.diag(np.diag(A))
    cov = scale * nsr * np.linalg.inv(A)
    for i in range(2):
        if bad[i]:
            cov[i, :] = 0.0
            cov[:, i] = 0.0
            cov[i, i] = 1.0
    if extra_var is not None:
        cov = cov + np.diag(np.asarray(extra_var, dtype=float))
    return 0.5 * (cov + cov.T) + (floor_px**2) * np.eye(2)


def test_ncc_covariance_equals_its_matrix_form():
    """Random peaks (concave, tilted, flat, convex, singular, NaN curvature, extra variance)."""
    rng = np.random.default_rng(5)
    special = [np.array([[np.nan, 0.1], [0.1, -2.0]]), np.array([[0.0, 0.0], [0.0, -1.0]]),
               np.array([[1.0, 0.5], [0.5, -1.0]]), np.array([[-1.0, 1.0], [1.0, -1.0]]),
               np.array([[-1.0, -1.0 - 1e-12], [-1.0, -1.0]]), np.full((2, 2), np.inf)]
    cases = special + [rng.normal(0, 3, (2, 2)) for _ in range(3000)]
    for i, H in enumerate(cases):
        H = 0.5 * (H + H.T) if i >= len(special) and i % 2 else H  # symmetric and not
        extra = None if i % 3 else rng.uniform(0, 0.3, 2)
        args = (rng.uniform(0.5, 0.999), H, int(rng.integers(50, 900)), extra, rng.uniform(0.5, 3), 0.05)
        got, want = ncc_covariance(*args), _ncc_covariance_matrix_form(*args)
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12, err_msg=f"case {i}: {H}")
    with pytest.raises(ValueError, match="hessian"):
        ncc_covariance(0.9, np.eye(3), 100)
