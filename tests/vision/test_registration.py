"""Background registration between two frames (``vision.registration``, beyond the paper).

Synthetic frames: a textured scene shifted by a known sub-pixel offset (with gain, offset and
noise, as the auto-exposure and the sensor give), a straight horizon that fixes only one axis,
a flat sky that fixes none, and every refusal.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vision.registration import Registration, register_background

H, W = 240, 320


def _scene(rng, smooth: float = 2.0) -> np.ndarray:
    """A smooth random texture, grey levels ~ 60–190, float32, larger than the frame."""
    z = rng.normal(0.0, 1.0, (H + 80, W + 80)).astype(np.float32)
    z = cv2.GaussianBlur(z, (0, 0), smooth)
    z = (z - z.mean()) / z.std()
    return 125.0 + 30.0 * z


def _view(scene: np.ndarray, du: float, dv: float, gain=1.0, bias=0.0, noise=0.0, rng=None):
    """The frame of ``scene`` whose content moved by (du, dv) px (sub-pixel, bilinear)."""
    M = np.float32([[1, 0, du - 40.0], [0, 1, dv - 40.0]])
    img = cv2.warpAffine(scene, M, (W, H), flags=cv2.INTER_LINEAR)
    img = gain * img + bias
    if noise > 0:
        img = img + rng.normal(0.0, noise, img.shape)
    return np.clip(img, 0, 255).astype(np.float32)


def test_a_textured_background_is_registered_to_a_tenth_of_a_pixel():
    rng = np.random.default_rng(1)
    scene = _scene(rng)
    ref = _view(scene, 0.0, 0.0, noise=2.0, rng=rng)
    for du, dv in ((7.3, -4.6), (-18.2, 11.7), (0.4, 0.0)):
        cur = _view(scene, du, dv, gain=1.3, bias=-20.0, noise=2.0, rng=rng)
        # the attitude said (3, 2) px: the correction is what is left
        guess = (160.0 + 3.0, 120.0 + 2.0)
        r = register_background(ref, cur, (160.0, 120.0), guess, prior_sigma_px=10.0)
        assert r.ok and r.reason is None and r.score > 0.95
        assert r.shift[0] == pytest.approx(du - 3.0, abs=0.15)
        assert r.shift[1] == pytest.approx(dv - 2.0, abs=0.15)
        assert r.offset == r.shift  # one grid position holds the posterior: the peak
        assert np.all(np.sqrt(np.diag(r.cov)) < 1.0)


def test_a_straight_horizon_fixes_only_the_axis_across_it():
    """A sky-over-ground step: v is measured, u stays on the attitude (the prior's mean)."""
    rng = np.random.default_rng(2)
    yy = np.arange(H + 80, dtype=np.float32)[:, None] * np.ones((1, W + 80), np.float32)
    scene = np.where(yy < 160, 200.0, 90.0).astype(np.float32)
    scene = cv2.GaussianBlur(scene, (0, 0), 1.5)
    ref = _view(scene, 0.0, 0.0, noise=1.0, rng=rng)
    cur = _view(scene, 12.0, -6.0, noise=1.0, rng=rng)
    r = register_background(ref, cur, (160.0, 120.0), (160.0, 120.0), prior_sigma_px=10.0)
    assert r.ok
    assert r.shift[1] == pytest.approx(-6.0, abs=0.3)
    assert abs(r.shift[0]) < 2.0  # the ridge says nothing of u: the prior's mean, 0
    sd = np.sqrt(np.diag(r.cov))
    assert sd[0] > 5.0 and sd[1] < 1.0


def test_refusals_name_their_reason():
    rng = np.random.default_rng(3)
    scene = _scene(rng)
    ref = _view(scene, 0.0, 0.0)
    flat = np.full((H, W), 180.0, np.float32)
    c = (160.0, 120.0)
    assert register_background(None, ref, c, c).reason == "no_reference"
    assert register_background(flat, flat, c, c).reason == "flat_patch"
    assert register_background(ref, ref, (20.0, 120.0), c).reason == "outside_image"
    assert register_background(ref, ref, c, (float("nan"), 0.0)).reason == "outside_image"
    assert register_background(ref, ref, c, (900.0, 120.0)).reason == "outside_image"
    unrelated = _view(_scene(np.random.default_rng(99)), 0.0, 0.0)
    r = register_background(ref, unrelated, c, c)
    assert not r.ok and r.reason in ("weak_peak", "at_search_edge")
    # moved farther than the search: the peak is on its edge (or nowhere)
    far = _view(scene, 45.0, 0.0)
    r = register_background(ref, far, c, c, radius_px=20)
    assert not r.ok and r.reason in ("at_search_edge", "weak_peak")
    mask = np.ones((H, W), bool)
    mask[110:115, 150:155] = False
    assert register_background(ref, ref, c, c, valid_mask=mask).reason == "masked"
    assert isinstance(r, Registration) and r.shift == (0.0, 0.0)


def test_bad_arguments_raise_naming_them():
    img = np.zeros((H, W), np.float32)
    with pytest.raises(ValueError, match="ref_image"):
        register_background(np.zeros((10, 10), np.float32), img, (5, 5), (5, 5))
    with pytest.raises(ValueError, match="radius_px"):
        register_background(img, img, (160, 120), (160, 120), radius_px=1)


def _target(img: np.ndarray, u: float, v: float, level: float = 40.0) -> np.ndarray:
    """A dark 5×4 px blob centred at (u, v) (whole pixels), as the deputy on the frames."""
    out = img.copy()
    iu, iv = int(round(u)), int(round(v))
    out[iv - 2:iv + 2, iu - 2:iu + 3] = level
    return out


def test_a_hole_registers_the_background_without_the_target():
    """A faint texture (σ 4.5 grey levels) moved (4, −3); the dark target moved (13, −3), 9 px
    farther. Without the hole the target, the patch's strongest structure, is registered
    itself; with it the background's shift is measured (to 0.7 px: in the current frame the
    target has moved into the ring around the hole)."""
    rng = np.random.default_rng(4)
    scene = 125.0 + (_scene(rng) - 125.0) * 0.15
    ref = _target(_view(scene, 0.0, 0.0, noise=0.2, rng=rng), 160.0, 120.0, level=20.0)
    cur = _target(_view(scene, 4.0, -3.0, noise=0.2, rng=rng), 160.0 + 13.0, 120.0 - 3.0,
                  level=20.0)
    c = (160.0, 120.0)
    r = register_background(ref, cur, c, c, hole_wh=(15, 12))
    assert r.ok
    assert r.shift[0] == pytest.approx(4.0, abs=0.7)
    assert r.shift[1] == pytest.approx(-3.0, abs=0.3)
    plain = register_background(ref, cur, c, c)
    assert plain.ok and plain.shift == pytest.approx((13.0, -3.0), abs=0.2)  # the target's
    # a hole that leaves less than 8 px of patch on a side is refused
    assert register_background(ref, cur, c, c, hole_wh=(90, 20)).reason == "hole_too_large"
    assert register_background(ref, cur, c, c, hole_wh=(20, 50)).reason == "hole_too_large"


def test_on_a_flat_sky_the_target_is_registered_unless_a_hole_takes_it_out():
    """The target is the only structure of a flat-sky patch: without the hole the registration
    follows it; with the hole nothing is left to register (``flat_patch``)."""
    rng = np.random.default_rng(5)
    sky = np.full((H, W), 200.0, np.float32)
    ref = _target(sky + rng.normal(0.0, 0.5, sky.shape).astype(np.float32), 160.0, 120.0)
    cur = _target(sky + rng.normal(0.0, 0.5, sky.shape).astype(np.float32), 168.0, 115.0)
    c = (160.0, 120.0)
    r = register_background(ref, cur, c, c)
    assert r.ok and r.shift == pytest.approx((8.0, -5.0), abs=0.5)
    assert register_background(ref, cur, c, c, hole_wh=(15, 12)).reason == "flat_patch"
