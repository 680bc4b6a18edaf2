"""Additions for ground-to-air footage (``coopnav track-sequence``): line-element hat filters,
the anchor template, and the vectorised residual-correlation sum of the NCC covariance.

Synthetic images only: a compact bright (or dark) target beside or on a thin pole.
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from vision.camera import PinholeCamera
from vision.matching import _LAGS, _lag_sum, hat_response, match_template, residual_inflation
from vision.morphology import hat_filter, line_hat_filter, morphological_detect
from vision.params import TrackerParams
from vision.tracker import TargetInput, Tracker

W, H = 240, 200
C_BC = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def _blob(cx: float, cy: float, amp: float, sx: float = 4.0, sy: float = 2.6) -> np.ndarray:
    yy, xx = np.mgrid[0:H, 0:W]
    return amp * np.exp(-(((xx - cx) / sx) ** 2 + ((yy - cy) / sy) ** 2))


def _scene(cx: float, cy: float, pole_x: float | None = 120.0, amp: float = 50.0,
           seed: int = 0, bar_y: float | None = None) -> np.ndarray:
    """Sky (80 grey levels, noise 1.5) with a 6-px bright vertical pole and a target blob."""
    rng = np.random.default_rng(seed)
    img = np.full((H, W), 80.0) + rng.normal(0.0, 1.5, (H, W))
    if pole_x is not None:
        x0 = int(round(pole_x - 3))
        img[:, x0: x0 + 6] += 60.0
    if bar_y is not None:
        y0 = int(round(bar_y - 2))
        img[y0: y0 + 4, :] += 60.0
    img += _blob(cx, cy, amp)
    return img.astype(np.float32)


# ------------------------------------------------------------------ line hat filters
@pytest.mark.parametrize("polarity", ["bright", "dark"])
def test_line_hat_removes_a_pole_and_a_bar_keeps_the_target(polarity):
    sign = 1.0 if polarity == "bright" else -1.0
    img = 128.0 + sign * (_scene(60.0, 100.0, 120.0, bar_y=40.0) - 80.0)
    img = img.astype(np.float32)
    ks = (19, 13)  # 1.5 x a 12 x 8 px target
    lines = line_hat_filter(img, ks, polarity)
    rect = hat_filter(img, ks, polarity)
    assert lines.shape == img.shape and lines.dtype == np.float32 and lines.min() >= 0.0
    # The pole (6 px < 19 px) and the bar (4 px < 13 px) hold the rectangle nowhere: the
    # rectangle's hat keeps them at full contrast; the lines' removes them.
    assert rect[100, 118:123].mean() > 50.0 and rect[40, 150:200].mean() > 50.0
    assert lines[100, 118:123].mean() < 8.0 and lines[40, 150:200].mean() < 8.0
    # The target keeps its contrast in both.
    assert lines[100, 60] > 40.0 and rect[100, 60] > 40.0
    np.testing.assert_array_equal(hat_filter(img, ks, polarity, "lines"), lines)
    np.testing.assert_array_equal(hat_response(img, ks, polarity, "lines"), lines)


def test_line_hat_keeps_a_target_on_the_pole_and_rejects_bad_arguments():
    img = _scene(120.0, 100.0, 120.0)
    lines = line_hat_filter(img, (19, 13), "bright")
    # On the pole the target's contrast is measured over the pole, not over the sky.
    assert 40.0 < lines[100, 120] < 60.0 and lines[60, 120] < 8.0
    with pytest.raises(ValueError, match="polarity"):
        line_hat_filter(img, (19, 13), "both")
    with pytest.raises(ValueError, match="shape"):
        hat_filter(img, (19, 13), "bright", "disk")
    with pytest.raises(ValueError, match="shape"):
        hat_response(img, (19, 13), "bright", "disk")


def test_matching_with_line_hats_finds_the_target_on_a_pole():
    tpl = _scene(60.0, 100.0, None)[88:113, 44:77]  # clean target, centre (16, 12)
    img = _scene(121.0, 101.0, 120.0, seed=3)
    bounds = (100.0, 140.0, 85.0, 115.0)
    rect = match_template(img, tpl, bounds, hat=((19, 13), "bright"))
    lines = match_template(img, tpl, bounds, hat=((19, 13), "bright", "lines"))
    assert lines.ok and lines.score > 0.86
    assert np.hypot(lines.uv[0] - 121.0, lines.uv[1] - 101.0) < 0.5
    # The rectangle's hat keeps the pole in the frame but not in the template.
    assert rect.score < lines.score - 0.1
    # The two-entry form is the rectangle (unchanged default).
    same = match_template(img, tpl, bounds, hat=((19, 13), "bright", "rect"))
    assert same.score == rect.score and same.uv == rect.uv


def test_morphological_filter_with_lines_ignores_the_pole():
    img = _scene(108.0, 100.0, 125.0, seed=5)
    kw = dict(polarity="bright", min_snr=12.0)
    lines = morphological_detect(img, (88.0, 128.0, 80.0, 120.0), (12.0, 8.0),
                                 hat_shape="lines", **kw)
    assert lines.ok and np.hypot(lines.uv[0] - 108.0, lines.uv[1] - 100.0) < 0.5
    rect = morphological_detect(img, (88.0, 128.0, 80.0, 120.0), (12.0, 8.0), **kw)
    # The rectangle's hat sees the pole as a second (or merged) candidate.
    assert not (rect.ok and np.hypot(rect.uv[0] - 108.0, rect.uv[1] - 100.0) < 0.5)


# ------------------------------------------------------------------ residual inflation
def _lag_sum_loop(r, gx, gy):
    """The original per-lag loop of residual_inflation (reference)."""
    S = np.zeros((2, 2))
    h, w = r.shape
    for dy, dx in _LAGS:
        ys, yd = slice(0, h - dy), slice(dy, h)
        xs, xd = (slice(0, w - dx), slice(dx, w)) if dx >= 0 else (slice(-dx, w), slice(0, w + dx))
        c = float((r[ys, xs] * r[yd, xd]).sum()) / r.size
        ax, ay = gx[ys, xs], gy[ys, xs]
        bx, by = gx[yd, xd], gy[yd, xd]
        A = np.array([[(ax * bx).sum(), (ax * by).sum()], [(ay * bx).sum(), (ay * by).sum()]])
        S += c * (A + A.T)
    return S


def _residual_inflation_reference(patch, template):
    """residual_inflation as first written (lstsq per call, per-lag loop)."""
    P = patch.astype(np.float64)
    T = template.astype(np.float64)
    P, T = P - P.mean(), T - T.mean()
    gy, gx = np.gradient(T)
    B = np.stack([T.ravel(), gx.ravel(), gy.ravel()], axis=1)
    coef, *_ = np.linalg.lstsq(B, P.ravel(), rcond=None)
    r = (P.ravel() - B @ coef).reshape(P.shape)
    G = np.array([[(gx * gx).sum(), (gx * gy).sum()], [(gx * gy).sum(), (gy * gy).sum()]])
    c0 = float((r * r).mean())
    S = c0 * G + _lag_sum_loop(r, gx, gy)
    Gi = np.linalg.inv(G)
    return float(np.clip(np.trace(Gi @ S @ Gi) / (c0 * np.trace(Gi)), 1.0, 25.0))


def test_cached_residual_inflation_equals_the_reference():
    rng = np.random.default_rng(11)
    T = cv2.GaussianBlur(rng.standard_normal((17, 21)), (5, 5), 1.5).astype(np.float32)
    for k in range(20):  # the same template again and again (the cache), varied patches
        noise = cv2.GaussianBlur(rng.standard_normal(T.shape), (0, 0), 0.5 + 0.1 * k)
        P = (3.0 * T + 0.2 * noise).astype(np.float32)
        assert residual_inflation(P, T) == pytest.approx(_residual_inflation_reference(P, T),
                                                         rel=1e-7)
    # A changed template (same shape) is not served from the cache.
    T2 = np.ascontiguousarray(T[::-1])
    P = (3.0 * T2 + 0.2 * rng.standard_normal(T.shape)).astype(np.float32)
    assert residual_inflation(P, T2) == pytest.approx(_residual_inflation_reference(P, T2),
                                                      rel=1e-7)
    assert residual_inflation(P, np.full_like(T, 5.0)) == 1.0  # flat template


def test_vectorised_lag_sum_equals_the_loop():
    rng = np.random.default_rng(7)
    for _ in range(50):
        h, w = (int(v) for v in rng.integers(5, 30, 2))
        r, gx, gy = rng.standard_normal((3, h, w))
        np.testing.assert_allclose(_lag_sum(r, gx, gy), _lag_sum_loop(r, gx, gy),
                                   rtol=1e-10, atol=1e-12)
    # Correlated residuals still inflate, white ones do not (the function's contract).
    T = cv2.GaussianBlur(rng.standard_normal((17, 21)), (5, 5), 1.5)
    white = residual_inflation(T + 0.05 * rng.standard_normal(T.shape), T)
    corr = residual_inflation(T + 0.3 * cv2.GaussianBlur(rng.standard_normal(T.shape),
                                                        (7, 7), 2.0), T)
    assert white < 1.6 and corr > 2.0


# ------------------------------------------------------------------ the anchor template
def _camera():
    return PinholeCamera(W, H, 1000.0, 1000.0, (W - 1) / 2.0, (H - 1) / 2.0)


def _started(params, img0, uv0):
    """A tracker started at uv0 with the clean template as its database (the anchor)."""
    tpl = _scene(60.0, 100.0, None)[88:113, 44:77]
    cam = _camera()
    los = cam.unproject(np.array(uv0, float))
    rho = C_BC @ los * 53.3

    def target(uv):
        los_t = cam.unproject(np.array(uv, float))
        return TargetInput(lambda r: (tpl, 53.3, (16.0, 12.0)), rho_n=C_BC @ los_t * 53.3,
                           range_m=53.3, rho_n_rate=np.zeros(3))

    trk = Tracker(params)
    res = trk.start(0.0, img0, cam, C_BC, np.eye(3), "t",
                    TargetInput(lambda r: (tpl, 53.3, (16.0, 12.0)), rho_n=rho, range_m=53.3),
                    uv0)
    assert res.method == "DET", res.detail
    # Spoil the track's own template (as after crossing clutter: it fits nothing any more).
    st = trk._states["t"]
    noise = np.random.default_rng(1).normal(100.0, 20.0, st.template.shape).astype(np.float32)
    trk._states["t"] = replace(st, template=noise, template_src=noise)
    return trk, cam, target


@pytest.mark.parametrize("anchor", [False, True])
def test_anchor_template_recovers_the_track_inside_the_window(anchor):
    p = TrackerParams(hat_shape="lines", tr_anchor=anchor, polarity="bright", N_d=25)
    trk, cam, target = _started(p, _scene(100.0, 100.0, 150.0), (100.0, 100.0))
    res = trk.step(0.04, _scene(103.0, 100.0, 150.0, seed=1), cam, C_BC, np.eye(3),
                   {"t": target((103.0, 100.0))})["t"]
    if anchor:
        assert res.method == "TM_IN" and "TM_IN_ANCHOR:ok" in res.detail, res.detail
        assert np.hypot(res.u - 103.0, res.v - 100.0) < 0.5 and res.template_updated
        # The track's template was renewed at the match: the next frame needs no anchor.
        res2 = trk.step(0.08, _scene(106.0, 100.0, 150.0, seed=2), cam, C_BC, np.eye(3),
                        {"t": target((106.0, 100.0))})["t"]
        assert res2.method == "TM_IN" and "ANCHOR" not in res2.detail, res2.detail
    else:
        assert "TM_IN:below_threshold" in res.detail and "ANCHOR" not in res.detail
        assert res.method != "TM_IN"


def test_anchor_template_in_the_tm_outside_search():
    # The hint puts the window 40 px off (outside ±25, inside the 3x TM-outside window), and
    # the morphological filter finds nothing there: only TM-outside with the anchor finds it.
    p = TrackerParams(hat_shape="lines", tr_anchor=True, polarity="bright", N_d=25)
    trk, cam, target = _started(p, _scene(100.0, 100.0, None), (100.0, 100.0))
    # A hinted attitude turned by atan(40 px / f) about the camera's y axis: the eq. (4)
    # prediction moves 40 px left of the target.
    a = np.arctan(40.0 / 1000.0)
    R = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    res = trk.step(0.04, _scene(100.0, 100.0, None, seed=1), cam, C_BC, C_BC @ R @ C_BC.T,
                   {"t": target((100.0, 100.0))})["t"]
    assert abs(res.u_pr - 60.0) < 2.0
    assert res.method == "TM_OUT" and "TM_OUT_ANCHOR:ok" in res.detail, res.detail
    assert np.hypot(res.u - 100.0, res.v - 100.0) < 0.5


def test_defaults_leave_the_paper_behaviour():
    p = TrackerParams()
    assert p.hat_shape == "rect" and p.tr_anchor is False
    assert TrackerParams().replace_from_strings(["hat_shape=lines"]).hat_shape == "lines"
    with pytest.raises(ValueError, match="hat_shape"):
        TrackerParams(hat_shape="disk")


@pytest.mark.parametrize("verify", [-1.0, 0.5])
def test_mf_verification_refuses_a_blob_unlike_the_target(verify):
    # No target in the window, only a lamp (a small vertical bar) that the morphological
    # filter takes as the single candidate; the anchor (the target's template) does not fit it.
    p = TrackerParams(hat_shape="lines", tr_anchor=True, polarity="bright", N_d=25,
                      mf_verify_min=verify)
    trk, cam, target = _started(p, _scene(100.0, 100.0, None), (100.0, 100.0))
    img = _scene(0.0, 0.0, None, amp=0.0, seed=4)
    img[96:104, 108:110] += 70.0  # 2 x 8 px lamp, 9 px right of the prediction
    res = trk.step(0.04, img, cam, C_BC, np.eye(3), {"t": target((100.0, 100.0))})["t"]
    if verify < 0:
        assert res.method == "MF", res.detail
    else:
        assert res.method != "MF" and "MF_VERIFY:below" in res.detail, res.detail
        assert "MF:mf_unverified" in res.detail
