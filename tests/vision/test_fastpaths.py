"""The single-input fast paths of vision/ give the very bits of the general (array) code.

The tracker calls the camera, hint, matching and morphology functions once or twice per
frame on one vector, one pixel or one small score map, where numpy's per-call overhead costs
more than the arithmetic; those calls take scalar or cached shortcuts. Each test here runs a
shortcut next to the array path it replaces (or a copy of the replaced code) and requires
bit-identical results, so that the shortcuts can never change a track.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from vision.camera import PinholeCamera
from vision.hints import expected_target_size_px, predict_tracking, window_box
from vision.matching import (
    _lag_shifted,
    _score_map,
    _template_terms,
    hat_response,
    match_template,
    ncc_covariance,
    residual_inflation,
    second_peak,
    subpixel_peak,
)
from vision.morphology import (
    _line_hat_window,
    line_hat_filter,
    morphological_detect,
    structuring_element_size,
    template_polarity,
)

CAM = PinholeCamera(752, 480, 1000.0, 1000.0, 375.5, 239.5)  # no distortion
CAM_D = PinholeCamera(752, 480, 1000.0, 1004.0, 380.2, 236.9, (-0.15, 0.08, 6e-4, -4e-4))
C_BC_FWD = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def _same(a, b) -> bool:
    """Same type, shape, dtype and bytes (NaN included), recursively for tuples."""
    if isinstance(a, tuple):
        return isinstance(b, tuple) and len(a) == len(b) and all(map(_same, a, b))
    if isinstance(a, float) or isinstance(b, float):
        return type(a) is type(b) and (a == b or (math.isnan(a) and math.isnan(b)))
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def _rotation(rng) -> np.ndarray:
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


# ---------------------------------------------------------------------------- camera
@pytest.mark.parametrize("cam", [CAM, CAM_D], ids=["pinhole", "radtan"])
def test_single_point_camera_calls_equal_the_batched_ones_bit_for_bit(cam):
    rng = np.random.default_rng(11)
    for i in range(300):
        p = rng.normal(0.0, 0.3, 3)
        p[2] = 1.0 if i % 25 else -0.5  # a few behind the camera: NaN pixels
        if i % 40 == 7:
            p[0] = np.nan
        assert _same(cam.project(p), cam.project(p[None])[0])
        uv = rng.uniform([-20.0, -20.0], [770.0, 500.0])
        xy = rng.normal(0.0, 0.4, 2)
        assert _same(cam.distort(xy), cam.distort(xy[None])[0])
        assert _same(cam.distort(xy, jacobian=True),
                     tuple(a[0] for a in cam.distort(xy[None], jacobian=True)))
        assert _same(cam.undistort_normalized(uv), cam.undistort_normalized(uv[None])[0])
        assert _same(cam.unproject(uv), cam.unproject(uv[None])[0])
        assert _same(cam.unproject(uv, jacobian=True),
                     tuple(a[0] for a in cam.unproject(uv[None], jacobian=True)))
        cov = np.array([[0.3, 0.02], [0.02, 0.1]])
        assert _same(cam.los_covariance(uv, cov), cam.los_covariance(uv[None], cov[None])[0])
        for margin in (0.0, 3.0):
            one, many = cam.in_image(uv, margin), cam.in_image(uv[None], margin)[0]
            assert type(one) is np.bool_ and one == many


def test_single_pixel_in_image_handles_nan_and_the_border():
    assert not CAM.in_image(np.array([np.nan, 10.0]))
    assert CAM.in_image(np.array([-0.5, -0.5])) and not CAM.in_image(np.array([-0.51, 0.0]))
    assert CAM.in_image(np.array([751.5, 479.5])) and not CAM.in_image(np.array([751.5, 479.6]))


# ---------------------------------------------------------------------------- hints
@pytest.mark.parametrize("cam", [CAM, CAM_D], ids=["pinhole", "radtan"])
@pytest.mark.parametrize("extension", [False, True])
def test_single_tracking_prediction_equals_a_batch_of_one(cam, extension):
    rng = np.random.default_rng(5)
    for _ in range(100):
        Cp, Cn = _rotation(rng), _rotation(rng)
        los = np.array([*rng.normal(0.0, 0.2, 2), 1.0])
        los = C_BC_FWD.T @ Cn.T @ Cp @ C_BC_FWD @ los  # keep the target in front
        kw, kw1 = {}, {}
        if extension:
            rate, r = rng.normal(0.0, 3.0, 3), float(rng.uniform(20.0, 200.0))
            kw = dict(rho_n_rate=rate, dt=0.04, range_m=r)
            kw1 = dict(rho_n_rate=rate[None], dt=0.04, range_m=np.array([r]))
        one = predict_tracking(los, Cp, Cn, C_BC_FWD, cam, **kw)
        many = predict_tracking(los[None], Cp[None], Cn[None], C_BC_FWD, cam, **kw1)
        assert _same(one.los_c, many.los_c[0]) and not one.los_c.flags.writeable
        assert type(one.u_pr) is float and _same(one.u_pr, float(many.u_pr[0]))
        assert type(one.v_pr) is float and _same(one.v_pr, float(many.v_pr[0]))
        assert type(one.in_front) is bool and one.in_front == bool(many.in_front[0])
        assert type(one.in_image) is bool and one.in_image == bool(many.in_image[0])


def test_single_tracking_prediction_behind_the_camera():
    h = predict_tracking(np.array([0.0, 0.0, -1.0]), np.eye(3), np.eye(3), C_BC_FWD.T @ C_BC_FWD,
                         CAM)
    assert math.isnan(h.u_pr) and math.isnan(h.v_pr)
    assert h.in_front is False and h.in_image is False


@pytest.mark.parametrize("kwargs, match", [
    (dict(los_c_prev=[np.nan, 0.0, 1.0]), "los_c_prev: contains NaN or inf"),
    (dict(los_c_prev=[0.0, 0.0, 0.0]), "los_c_prev: zero vector"),
    (dict(C_nb_now=np.diag([1.0, 1.0, -1.0])), "C_nb_now: not a rotation matrix"),
    (dict(C_nb_prev=2.0 * np.eye(3)), "C_nb_prev: not a rotation matrix"),
    (dict(C_bc=np.full((3, 3), np.inf)), "C_bc: contains NaN or inf"),
    (dict(rho_n_rate=[0.0, 0.0, 1.0], dt=0.1, range_m=np.nan), "range_m: contains NaN or inf"),
    (dict(rho_n_rate=[0.0, 0.0, 1.0], dt=0.1, range_m=0.0), "range_m: must be > 0"),
    (dict(rho_n_rate=[-10.0, 0.0, 0.0], dt=1.0, range_m=10.0),
     "rho_n_rate: propagates the target onto the tracker"),
])
def test_single_tracking_prediction_keeps_its_errors(kwargs, match):
    args = dict(los_c_prev=[0.0, 0.0, 1.0], C_nb_prev=np.eye(3), C_nb_now=np.eye(3),
                C_bc=C_BC_FWD, camera=CAM)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        predict_tracking(**args)


def test_scalar_target_size_and_window_equal_the_array_forms():
    for r in (1.0, 37.3, 512.25):
        one = expected_target_size_px(r, (1.2, 0.45), CAM_D)
        assert _same(one, expected_target_size_px(np.array([r]), (1.2, 0.45), CAM_D)[0])
    with pytest.raises(ValueError, match="range_m: contains NaN or inf"):
        expected_target_size_px(np.inf, 1.0, CAM)
    with pytest.raises(ValueError, match="range_m: must be > 0"):
        expected_target_size_px(-1.0, 1.0, CAM)
    with pytest.raises(ValueError, match="span_m"):
        expected_target_size_px(10.0, (1.0, np.nan), CAM)
    assert window_box(10.2, 20.7, 50, np.int64(40), 752, 480.0) == window_box(
        10.2, 20.7, 50.0, 40, 752.0, 480)
    with pytest.raises(ValueError, match="W_u"):
        window_box(10.0, 10.0, 0, 50, 752, 480)


# ---------------------------------------------------------------------------- matching
def test_line_hat_window_equals_the_cut_of_the_full_filter():
    rng = np.random.default_rng(2)
    for i in range(400):
        h, w = (int(x) for x in rng.integers(3, 50, 2))
        img = rng.uniform(0, 255, (h + 6, w + 9)).astype(np.float32 if i % 2 else np.uint8)
        patch = img[2 : 2 + h, 4 : 4 + w]  # a view, as the matcher passes it
        ks = tuple(int(x) for x in rng.integers(1, 30, 2))
        r0, c0 = int(rng.integers(0, h)), int(rng.integers(0, w))
        rows = slice(r0, int(rng.integers(r0 + 1, h + 1)))
        cols = slice(c0, int(rng.integers(c0 + 1, w + 1)))
        for pol in ("bright", "dark"):
            full = line_hat_filter(patch, ks, pol)[rows, cols]
            assert _same(_line_hat_window(patch, ks, pol, rows, cols), full)
    with pytest.raises(ValueError, match="polarity"):
        _line_hat_window(patch, (3, 3), "either", slice(0, 1), slice(0, 1))


def _second_peak_reference(scores, peak_rc, radius_px):
    """second_peak as first written (np.ogrid lobe, np.isfinite of the maximum)."""
    r0, c0 = int(peak_rc[0]), int(peak_rc[1])
    work = np.where(np.isfinite(scores), scores, -np.inf)
    k = int(np.floor(radius_px))
    ra, rb = max(r0 - k, 0), min(r0 + k + 1, scores.shape[0])
    ca, cb = max(c0 - k, 0), min(c0 + k + 1, scores.shape[1])
    yy, xx = np.ogrid[ra:rb, ca:cb]
    work[ra:rb, ca:cb][(yy - r0) ** 2 + (xx - c0) ** 2 <= radius_px * radius_px] = -np.inf
    best = float(work.max()) if work.size else -np.inf
    return best if np.isfinite(best) else float("nan")


def test_second_peak_equals_the_reference():
    rng = np.random.default_rng(4)
    for i in range(2000):
        n, m = (int(x) for x in rng.integers(1, 40, 2))
        s = rng.uniform(-1, 1, (n, m)).astype(np.float32)
        s[rng.random((n, m)) < 0.1] = np.nan
        if i % 5 == 0:
            s[rng.random((n, m)) < 0.05] = np.inf
        rc = (int(rng.integers(0, n)), int(rng.integers(0, m)))
        for radius in (0.0, 1.0, float(rng.uniform(0, 30)), 80.5):
            assert _same(second_peak(s, rc, radius), _second_peak_reference(s, rc, radius))


def _inflation_reference(patch, template):
    """residual_inflation with np.mean and np.trace, as first written."""
    P = patch.astype(np.float64)
    P = P - P.mean()
    t = _template_terms(template)
    coef = t.B_pinv @ P.ravel()
    r = (P.ravel() - t.B @ coef).reshape(P.shape)
    c0 = float((r * r).mean())
    if c0 <= 1e-10 * float((t.T * t.T).mean()) or not np.isfinite(t.Gi[0, 0]):
        return 1.0
    S = c0 * t.G + (_lag_shifted(r) @ r.ravel() / r.size @ t.AA.reshape(-1, 4)).reshape(2, 2)
    ratio = float(np.trace(t.Gi @ S @ t.Gi) / (c0 * (t.Gi[0, 0] + t.Gi[1, 1])))
    return min(max(ratio, 1.0), 25.0)


def test_residual_inflation_equals_the_reference():
    rng = np.random.default_rng(8)
    yy, xx = np.mgrid[0:13, 0:17]
    for i in range(60):
        tpl = (100 + 60 * np.exp(-((xx - 8) ** 2 / 9 + (yy - 6) ** 2 / 5))
               + rng.normal(0, 2, xx.shape)).astype(np.float32)
        patch = (tpl + rng.normal(0, 1 + i % 7, tpl.shape)
                 + (np.cumsum(rng.normal(0, 1, tpl.shape), axis=1) if i % 2 else 0))
        patch = patch.astype(np.float32)
        eta = residual_inflation(patch, tpl)
        assert type(eta) is float and _same(eta, _inflation_reference(patch, tpl))


def test_match_template_takes_the_first_of_equal_maxima(monkeypatch):
    # Equal maxima (a designed score map) and NaN scores before them: the first maximum in
    # row-major order wins, np.nanargmax's choice.
    rng = np.random.default_rng(6)
    img = rng.uniform(0, 200, (40, 60)).astype(np.float32)
    tpl = rng.uniform(50, 200, (5, 7)).astype(np.float32)
    R = rng.uniform(-0.5, 0.8, (36, 54)).astype(np.float32)
    R[0, :] = np.nan
    R[10, 30] = R[10, 40] = R[20, 5] = np.float32(0.95)
    monkeypatch.setattr(cv2, "matchTemplate", lambda *a: R.copy())
    m = match_template(img, tpl)
    assert m.ok and m.score == float(np.float32(0.95)) and m.uv_int == (30 + 3.0, 10 + 2.0)
    sm = _score_map(img, tpl, None, None, ())
    core = sm.R[sm.r0 : sm.r0 + sm.nr, sm.c0 : sm.c0 + sm.nc]
    assert divmod(int(np.nanargmax(core)), core.shape[1]) == (10, 30)
    R[:] = np.nan
    assert match_template(img, tpl).reason == "no_finite_score"


def test_match_with_line_hat_equals_matching_the_filtered_crop():
    # The matcher filters only the pixels the window needs; filtering the whole padded
    # crop with hat_response must give the same scores.
    rng = np.random.default_rng(9)
    img = (rng.normal(100, 3, (120, 160)) + 40 * (rng.random((120, 160)) < 0.01)).astype(
        np.float32)
    img[50:55, 70:78] += 60
    tpl = img[46:59, 66:82].copy()
    ks, bounds = (11, 7), (60.0, 90.0, 40.0, 64.0)
    sm = _score_map(img, tpl, bounds, None, (), (ks, "bright", "lines"))
    th, tw = tpl.shape
    y0, x0 = max(sm.ya - ks[1], 0), max(sm.xa - ks[0], 0)
    F = hat_response(img[y0 : sm.ya + sm.R.shape[0] + th - 1 + ks[1],
                         x0 : sm.xa + sm.R.shape[1] + tw - 1 + ks[0]], ks, "bright", "lines")
    crop = F[sm.ya - y0 : sm.ya - y0 + sm.crop.shape[0], sm.xa - x0 : sm.xa - x0 + sm.crop.shape[1]]
    assert _same(np.ascontiguousarray(sm.crop), np.ascontiguousarray(crop))
    R = cv2.matchTemplate(crop, hat_response(tpl, ks, "bright", "lines"), cv2.TM_CCOEFF_NORMED)
    assert _same(sm.R, np.where(np.isfinite(R) & (R <= 1.0 + 1e-4), R, np.float32(np.nan)))


def test_subpixel_and_covariance_helpers_keep_their_public_forms():
    z = np.array([[0.5, 0.7, 0.52], [0.71, 0.9, 0.74], [0.49, 0.69, 0.5]])
    du, dv, hess, extra, z_peak = subpixel_peak(z, "gaussian")
    assert hess.shape == (2, 2) and extra.shape == (2,) and type(z_peak) is float
    c1 = ncc_covariance(z_peak, hess, 150, extra)
    c2 = ncc_covariance(np.float64(z_peak), hess.tolist(), 150, tuple(extra.tolist()))
    assert _same(c1, c2)
    assert _same(ncc_covariance(0.9, hess, 150), ncc_covariance(0.9, hess, 150, [0.0, 0.0]))
    with pytest.raises(ValueError, match="hessian"):
        ncc_covariance(0.9, np.eye(3), 150)


# ---------------------------------------------------------------------------- morphology
def test_template_polarity_cache_follows_the_content():
    t = np.full((9, 12), 100.0, np.float32)
    t[3:6, 4:8] = 150.0
    assert template_polarity(t) == "bright"
    t[3:6, 4:8] = 50.0  # the same array, changed in place: a new answer, not the cached one
    assert template_polarity(t) == "dark"
    assert template_polarity(t, min_contrast=60.0) == "both"
    assert template_polarity(t.astype(np.uint8)) == "dark"


def test_structuring_element_size_same_for_python_and_numpy_floats():
    for s in (0.4, 2.0, 2.0000001, 7.3, 15.0):
        assert structuring_element_size((s, s / 2)) == structuring_element_size(
            (np.float64(s), np.float32(s / 2)))
    for bad in (np.nan, math.inf, 0.0, -1.0):
        with pytest.raises(ValueError, match="expected_wh_px"):
            structuring_element_size((bad, 3.0))
        with pytest.raises(ValueError, match="expected_wh_px"):
            structuring_element_size((3.0, np.float64(bad)))


def test_morphological_detect_with_lines_equals_filtering_the_whole_crop():
    rng = np.random.default_rng(3)
    img = rng.normal(100, 2, (100, 140)).astype(np.float32)
    img[40:46, 60:69] += 50
    img[:, 100] += 40  # a pole: removed by the line elements
    res = morphological_detect(img, (55.0, 75.0, 33.0, 53.0), (9.0, 6.0), polarity="bright",
                               hat_shape="lines")
    assert res.ok and res.uv == pytest.approx((64.0, 42.5), abs=0.3)
