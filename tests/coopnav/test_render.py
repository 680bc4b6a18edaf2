"""Camera renderer: geometry of the target, label consistency, backgrounds, exposure, errors."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from coopnav.sim.render import (
    ExposureState,
    FrameInput,
    Renderer,
    SceneConfig,
    TargetPose,
)
from coopnav.sim.render.sensor import motion_blur_kernel
from filters.so3 import euler_to_dcm
from vision.camera import PinholeCamera

CAM = PinholeCamera(752, 480, 1000.0, 1000.0, 375.5, 239.5, (-0.12, 0.08, 0.0003, -0.0002))
# Camera axes in a forward-right-down body: z_c = forward, x_c = right, y_c = down.
C_BC = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
P_CAM = np.array([10.0, -5.0, -35.0])
# A plain scene: nothing can hide or clutter the target unless a test asks for it.
PLAIN = dict(cloud_cover=0.0, wisps=False, mountains=False, tree_line=False)


def C_nc(yaw_deg: float, pitch_deg: float = 0.0, roll_deg: float = 0.0) -> np.ndarray:
    return euler_to_dcm(np.radians(roll_deg), np.radians(pitch_deg), np.radians(yaw_deg)) @ C_BC


def target_at(range_m, az_deg, el_deg, yaw_deg=30.0, name="deputy", p=P_CAM) -> TargetPose:
    az, el = np.radians(az_deg), np.radians(el_deg)
    d = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)])
    return TargetPose(name, p + range_m * d, euler_to_dcm(0.03, -0.02, np.radians(yaw_deg)))


def box_wh(label) -> tuple[float, float]:
    return label.box_u1 - label.box_u0, label.box_v1 - label.box_v0


@pytest.fixture(scope="module")
def plain() -> Renderer:
    return Renderer(CAM, SceneConfig(**PLAIN), 100.0, np.random.default_rng(11))


@pytest.fixture(scope="module")
def default() -> Renderer:
    return Renderer(CAM, SceneConfig(), 100.0, np.random.default_rng(12))


def render_one(r: Renderer, frame: FrameInput, state: ExposureState | None = None):
    state = state or r.initial_exposure_state(frame)
    return r.render(frame, state)


# ----------------------------------------------------------------------------- target size
@pytest.mark.parametrize("yaw", [0.0, 25.0, 45.0, 70.0, 90.0])
def test_box_is_about_15_by_10_px_at_53_m(plain, yaw):
    f = FrameInput(0.0, C_nc(20.0), P_CAM, targets=(target_at(53.0, 20.0, 2.0, yaw),))
    _, (lab,), _ = render_one(plain, f)
    w, h = box_wh(lab)
    assert lab.in_fov and lab.visible_fraction == pytest.approx(1.0)
    assert 15 * 0.7 <= w <= 15 * 1.3, (w, h)
    assert 10 * 0.7 <= h <= 10 * 1.3, (w, h)


@pytest.mark.parametrize(("range_m", "yaw"), [(141.0, 45.0), (150.0, 10.0), (160.0, 80.0)])
def test_box_is_a_few_px_beyond_140_m(plain, range_m, yaw):
    f = FrameInput(0.0, C_nc(-40.0, 5.0), P_CAM, targets=(target_at(range_m, -40.0, 4.0, yaw),))
    _, (lab,), _ = render_one(plain, f)
    w, h = box_wh(lab)
    assert 2 <= w <= 6 and 1 <= h <= 6, (w, h)


# ----------------------------------------------------------------------------- labels
def _intensity_centroid(r: Renderer, frame: FrameInput, lab) -> np.ndarray:
    """Centroid weighted by how much darker the frame is with the target than without it.

    Both renders share the exposure state and the frame time, hence the same noise draws.
    """
    state = r.initial_exposure_state(frame)
    with_t, _, _ = r.render(frame, state)
    empty = FrameInput(frame.t_s, frame.C_nc, frame.p_n_cam, frame.w_c, ())
    without, _, _ = r.render(empty, state)
    m = 6
    u0, u1 = int(np.floor(lab.box_u0)) - m, int(np.ceil(lab.box_u1)) + m
    v0, v1 = int(np.floor(lab.box_v0)) - m, int(np.ceil(lab.box_v1)) + m
    diff = without[v0:v1, u0:u1].astype(float) - with_t[v0:v1, u0:u1].astype(float)
    wgt = np.clip(diff, 0.0, None)
    vv, uu = np.mgrid[v0:v1, u0:u1]
    return np.array([(wgt * uu).sum(), (wgt * vv).sum()]) / wgt.sum()


@pytest.mark.parametrize(
    ("range_m", "az", "el", "look_yaw", "look_pitch"),
    [(53.0, 0.0, 1.0, 0.0, 0.0), (70.0, 8.0, 6.0, 0.0, 0.0), (100.0, -12.0, -5.0, 0.0, 0.0),
     (60.0, 30.0, 9.0, 40.0, 3.0)],
)
def test_label_centroid_matches_intensity_weighted_centroid(plain, range_m, az, el, look_yaw,
                                                            look_pitch):
    f = FrameInput(3.0, C_nc(look_yaw, look_pitch), P_CAM,
                   targets=(target_at(range_m, az, el, 57.0),))
    _, (lab,), _ = render_one(plain, f)
    c = _intensity_centroid(plain, f, lab)
    assert np.hypot(c[0] - lab.u, c[1] - lab.v) < 0.3, (c, lab.u, lab.v)


def test_label_centroid_follows_lens_distortion(plain):
    """Near the image corner barrel distortion moves the target by ~10 px; labels follow."""
    tp = target_at(100.0, -17.0, 11.0, 0.0)
    f = FrameInput(0.0, C_nc(0.0), P_CAM, targets=(tp,))
    _, (lab,), _ = render_one(plain, f)
    uv_true = CAM.project(f.C_nc.T @ (tp.p_n - P_CAM))
    undist = PinholeCamera(752, 480, 1000.0, 1000.0, 375.5, 239.5)
    uv_pinhole = undist.project(f.C_nc.T @ (tp.p_n - P_CAM))
    assert np.hypot(*(uv_true - uv_pinhole)) > 5.0  # the case is meaningful
    assert np.hypot(lab.u - uv_true[0], lab.v - uv_true[1]) < 1.0


def test_target_behind_or_outside_is_not_in_fov(plain):
    behind = target_at(60.0, 180.0, 0.0, name="behind")
    aside = target_at(60.0, 60.0, 0.0, name="aside")
    seen = target_at(60.0, 0.0, 1.0, name="seen")
    f = FrameInput(0.0, C_nc(0.0), P_CAM, targets=(behind, aside, seen))
    _, labels, _ = render_one(plain, f)
    assert [lab.name for lab in labels] == ["behind", "aside", "seen"]
    for lab in labels[:2]:
        assert not lab.in_fov and lab.background == "none" and lab.visible_fraction == 0.0
        assert np.isnan(lab.u) and np.isnan(lab.box_u0)
        assert lab.range_m == pytest.approx(60.0)
    assert labels[2].in_fov and labels[2].as_row()["target"] == "seen"


def test_near_target_hides_far_target(plain):
    far = target_at(120.0, 0.0, 1.0, name="far")
    near = target_at(53.0, 0.0, 1.0, name="near")
    f = FrameInput(0.0, C_nc(0.0), P_CAM, targets=(far, near))
    img, (lab_far, lab_near), _ = render_one(plain, f)
    assert lab_far.in_fov and lab_near.in_fov
    # The far one is drawn first and mostly hidden by the near one drawn over it.
    assert abs(lab_far.u - lab_near.u) < 2.0
    assert box_wh(lab_near)[0] > 2 * box_wh(lab_far)[0]
    assert lab_far.visible_fraction < 0.5 and lab_near.visible_fraction == pytest.approx(1.0)
    # Side by side, nothing is hidden.
    apart = FrameInput(0.0, C_nc(0.0), P_CAM,
                       targets=(target_at(120.0, 3.0, 1.0, name="far"), near))
    assert render_one(plain, apart)[1][0].visible_fraction == pytest.approx(1.0)


def test_centroid_of_a_target_partly_behind_wisps():
    """The label is the centroid of the *visible* part: weights shrink behind the wisps."""
    cfg = SceneConfig(**{**PLAIN, "wisps": True, "wisp_cover": 0.5, "wisp_range_m": 45.0})
    r = Renderer(CAM, cfg, 100.0, np.random.default_rng(21))
    checked = 0
    for az in np.linspace(-15.0, 15.0, 13):
        f = FrameInput(0.0, C_nc(0.0, 1.0), P_CAM, targets=(target_at(55.0, az, 1.0, 10.0),))
        _, (lab,), _ = render_one(r, f)
        if 0.2 < lab.visible_fraction < 0.95:
            c = _intensity_centroid(r, f, lab)
            assert np.hypot(c[0] - lab.u, c[1] - lab.v) < 0.3, (az, c, lab)
            checked += 1
    assert checked >= 2


# ----------------------------------------------------------------------------- determinism
def test_same_seed_gives_identical_png_bytes():
    cfg = SceneConfig()
    frames = [
        FrameInput(float(k), C_nc(30.0 * k, 4.0 - 3 * k, 5.0 * k), P_CAM + [k, 0, 0],
                   np.array([0.0, 0.4, 0.1]), (target_at(70.0 + 10 * k, 30.0 * k, 2.0),))
        for k in range(3)
    ]

    def run(seed):
        r = Renderer(CAM, cfg, 100.0, np.random.default_rng(seed))
        state = r.initial_exposure_state(frames[0])
        out = []
        for f in frames:
            img, _, state = r.render(f, state)
            out.append(cv2.imencode(".png", img)[1].tobytes())
        return out

    a, b, c = run(5), run(5), run(6)
    assert a == b
    assert a != c


# ----------------------------------------------------------------------------- backgrounds
def _horizon_rows(img: np.ndarray, cols) -> np.ndarray:
    """Row of the strongest downward dark step (bright sky → darker ground) per column."""
    sm = cv2.GaussianBlur(img.astype(np.float32), (0, 0), 1.5)
    g = sm[:-2] - sm[2:]  # positive where the image gets darker downwards
    return np.array([np.argmax(g[:, c]) + 1.0 for c in cols])


def _projected_horizon(camera: PinholeCamera, C_nc_: np.ndarray, cols) -> np.ndarray:
    """Row where the geometric horizon crosses each column, through ``camera``'s model."""
    az = np.radians(np.linspace(20.0, 160.0, 8001))
    d_n = np.stack([np.cos(az), np.sin(az), np.zeros_like(az)], axis=-1)
    uv = camera.project(d_n @ C_nc_)  # rows are C_cn @ d_n
    return np.array([uv[np.nanargmin(np.abs(uv[:, 0] - c)), 1] for c in cols])


def test_horizon_tilts_with_roll_and_bends_with_distortion():
    # Clear air: the sky/ground edge is the geometric (flat-earth) horizon itself.
    r = Renderer(CAM, SceneConfig(**PLAIN, haze=0.0), 100.0, np.random.default_rng(10))
    pinhole = PinholeCamera(752, 480, 1000.0, 1000.0, 375.5, 239.5)
    cols = [8, 200, 375, 550, 743]
    level = FrameInput(0.0, C_nc(90.0, 10.0), P_CAM)
    rolled = FrameInput(0.0, C_nc(90.0, 10.0, 8.0), P_CAM)
    img0, _, _ = render_one(r, level)
    img1, _, _ = render_one(r, rolled)
    v0, v1 = _horizon_rows(img0, cols), _horizon_rows(img1, cols)
    for f, v in ((level, v0), (rolled, v1)):
        expected = _projected_horizon(CAM, f.C_nc, cols)
        assert np.all(np.abs(v - expected) < 1.5), (v, expected)
    # The distortion matters at the edges (a pinhole model would be off by > 2 px there),
    # and the rendered horizon bends with it (centre lower than the edges).
    straight = _projected_horizon(pinhole, level.C_nc, cols)
    assert np.all(np.abs(straight - _projected_horizon(CAM, level.C_nc, cols))[[0, -1]] > 2.0)
    assert v0[2] - v0[0] > 1.5 and v0[2] - v0[-1] > 1.5
    # Rolled right: the right-hand side of the horizon rises.
    assert v1[0] - v1[-1] > 80.0
    # The ground rows changed: rolled right, the right half shows more ground, the left less.
    def ground(img, half):
        return (img[:, half] < img[:100].mean() * 0.8).mean()

    right, left = slice(376, None), slice(None, 376)
    assert ground(img1, right) > ground(img0, right) + 0.03
    assert ground(img1, left) < ground(img0, left) - 0.03


def test_background_class_terrain_sky_cloud_saturated():
    r_plain = Renderer(CAM, SceneConfig(**PLAIN), 100.0, np.random.default_rng(1))
    down = FrameInput(0.0, C_nc(0.0, -30.0), P_CAM, targets=(target_at(60.0, 0.0, -28.0),))
    up = FrameInput(0.0, C_nc(0.0, 20.0), P_CAM, targets=(target_at(60.0, 0.0, 20.0),))
    assert render_one(r_plain, down)[1][0].background == "terrain"
    assert render_one(r_plain, up)[1][0].background == "sky"
    overcast = Renderer(CAM, SceneConfig(**{**PLAIN, "cloud_cover": 1.0}), 100.0,
                        np.random.default_rng(2))
    assert render_one(overcast, up)[1][0].background == "cloud"
    sunny = Renderer(CAM, SceneConfig(**{**PLAIN, "sun_azimuth_deg": 0.0,
                                         "sun_elevation_deg": 15.0}),
                     100.0, np.random.default_rng(3))
    near_sun = FrameInput(0.0, C_nc(0.0, 15.0), P_CAM, targets=(target_at(60.0, 1.2, 15.5),))
    assert render_one(sunny, near_sun)[1][0].background == "saturated"


def test_wisps_occlude_only_targets_behind_them():
    cfg = SceneConfig(**{**PLAIN, "wisps": True, "wisp_cover": 1.0, "wisp_range_m": 45.0})
    r = Renderer(CAM, cfg, 100.0, np.random.default_rng(4))
    far = FrameInput(0.0, C_nc(0.0), P_CAM, targets=(target_at(60.0, 0.0, 0.5),))
    near = FrameInput(0.0, C_nc(0.0), P_CAM, targets=(target_at(30.0, 0.0, 0.5),))
    lab_far = render_one(r, far)[1][0]
    lab_near = render_one(r, near)[1][0]
    assert lab_far.in_fov and lab_far.visible_fraction < 0.7
    assert lab_far.background == "cloud"
    assert lab_near.visible_fraction == pytest.approx(1.0)


def test_default_scene_has_varied_backgrounds(default):
    """Across a few views the default scene gives the target sky, terrain and cloud behind it."""
    seen = set()
    for k, (yaw, el) in enumerate([(0.0, 1.0), (60.0, 0.5), (120.0, -3.0), (200.0, 6.0),
                                   (250.0, 1.5), (300.0, 0.0), (330.0, 12.0)]):
        f = FrameInput(float(k), C_nc(yaw, el), P_CAM, targets=(target_at(80.0, yaw, el),))
        seen.add(render_one(default, f)[1][0].background)
    assert {"sky", "terrain"} <= seen and len(seen) >= 3


# ----------------------------------------------------------------------------- camera
def test_exposure_drops_after_the_sun_enters_the_view():
    cfg = SceneConfig(**{**PLAIN, "sun_azimuth_deg": 90.0, "sun_elevation_deg": 8.0,
                         "ae_delay_frames": 1})
    r = Renderer(CAM, cfg, 100.0, np.random.default_rng(8))
    away = FrameInput(0.0, C_nc(270.0, 5.0), P_CAM)
    state = r.initial_exposure_state(away)
    means, exposures = [], []
    for k in range(8):
        f = FrameInput(float(k), C_nc(270.0 if k < 3 else 90.0, 5.0), P_CAM)
        exposures.append(state.exposure_s)
        img, _, state = r.render(f, state)
        means.append(img.mean())
    # The sun appears at k = 3: the first sun frames are over-exposed (AE lag), then the
    # integration time drops and the frame gets darker again.
    assert exposures[3] == exposures[2] and exposures[4] == exposures[3]  # one frame of delay
    assert exposures[-1] < 0.8 * exposures[2]
    assert means[3] > 1.2 * means[2]
    assert means[-1] < means[3]


def test_frame_mean_varies_by_20_percent_over_a_turn(default):
    state = None
    means = []
    for k in range(24):
        yaw = 15.0 * k
        pitch = 6.0 * np.sin(k / 3.0)
        f = FrameInput(float(k), C_nc(yaw, pitch, 4.0 * np.cos(k / 2.0)), P_CAM)
        state = state or default.initial_exposure_state(f)
        img, _, state = default.render(f, state)
        means.append(img.mean())
    means = np.asarray(means)
    assert (means.max() - means.min()) / np.median(means) >= 0.2


def test_motion_blur_smears_along_the_apparent_motion(plain):
    tp = target_at(53.0, 0.0, 1.0, 0.0)
    still = FrameInput(0.0, C_nc(0.0), P_CAM, targets=(tp,), exposure_s=0.01)
    # Yaw rate of the camera about its own y axis → horizontal image motion -fu wy t_exp.
    moving = FrameInput(0.0, C_nc(0.0), P_CAM, w_c=np.array([0.0, 1.5, 0.0]), targets=(tp,),
                        exposure_s=0.01)
    lab0 = render_one(plain, still)[1][0]
    lab1 = render_one(plain, moving)[1][0]
    w0, h0 = box_wh(lab0)
    w1, h1 = box_wh(lab1)
    # A 15 px smear: the box grows by most of it (its ends fall below the box coverage; so do
    # the thin legs, the box gets lower).
    assert w1 >= w0 + 8 and h1 <= h0
    # Centred exposure: the smear is symmetric, the centroid stays.
    assert abs(lab1.u - lab0.u) < 0.3 and abs(lab1.v - lab0.v) < 0.3
    k = motion_blur_kernel(np.array([8.0, 0.0]))
    assert k.sum() == pytest.approx(1.0) and np.allclose(k, k[::-1, ::-1])
    assert motion_blur_kernel(np.array([0.1, 0.1])) is None


def test_colour_output_and_vignetting():
    r = Renderer(CAM, SceneConfig(**{**PLAIN, "colour": True, "vignetting": 0.5}), 100.0,
                 np.random.default_rng(9))
    f = FrameInput(0.0, C_nc(0.0, 30.0), P_CAM, targets=(target_at(60.0, 0.0, 30.0),))
    img, (lab,), _ = render_one(r, f)
    assert img.shape == (480, 752, 3) and img.dtype == np.uint8
    assert lab.in_fov and lab.background == "sky"
    # Blue sky: more blue than red; corners darker than the centre (vignetting).
    assert img[..., 2].mean() > img[..., 0].mean() + 10
    assert img[:40, :40].mean() < 0.85 * img[220:260, 356:396].mean()


# ----------------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("sun_elevation_deg", 95.0), ("sun_azimuth_deg", -1.0), ("haze", 1.5),
        ("cloud_cover", -0.1), ("cloud_height_m", 0.0), ("wisp_cover", 2.0),
        ("wisp_band_deg", 0.0), ("wisp_range_m", -5.0), ("terrain_brightness", 0.0),
        ("terrain_type", "lava"), ("mountain_distance_m", 10.0), ("tree_height_m", 0.0),
        ("ae_target_dn", 300.0), ("ae_gain", 0.0), ("ae_delay_frames", 1.5),
        ("ae_deadband", 0.7), ("exposure_init_s", 0.5), ("exposure_min_s", 0.0),
        ("full_well_e", 10.0), ("read_noise_e", -1.0), ("gain_dn_per_e", 0.0),
        ("vignetting", 0.95), ("psf_sigma_px", -0.1), ("supersample", 1),
        ("background_scale", 5), ("colour", "yes"), ("wisps", 1), ("haze", float("nan")),
        ("cloud_cover", "0.5"), ("quantum_e_per_s", True),
    ],
)
def test_scene_config_rejects_bad_values(key, value):
    with pytest.raises(ValueError, match=key):
        SceneConfig.from_mapping({key: value}, source="ft9.yaml")
    with pytest.raises(ValueError, match="ft9.yaml"):
        SceneConfig.from_mapping({key: value}, source="ft9.yaml")


def test_scene_config_mapping_errors_and_defaults():
    assert SceneConfig.from_mapping(None) == SceneConfig()
    cfg = SceneConfig.from_mapping({"cloud_cover": 1, "ae_delay_frames": 2.0})
    assert cfg.cloud_cover == 1.0 and cfg.ae_delay_frames == 2
    with pytest.raises(ValueError, match="cloud_covr"):
        SceneConfig.from_mapping({"cloud_covr": 0.5})
    with pytest.raises(ValueError, match="mapping"):
        SceneConfig.from_mapping([("haze", 0.2)])
    with pytest.raises(ValueError, match="exposure_init_s"):
        SceneConfig(exposure_init_s=0.05, exposure_max_s=0.03)


def test_frame_and_target_inputs_are_validated():
    good = dict(t_s=0.0, C_nc=C_nc(0.0), p_n_cam=P_CAM)
    with pytest.raises(ValueError, match="C_nc"):
        FrameInput(**{**good, "C_nc": 2.0 * np.eye(3)})
    with pytest.raises(ValueError, match="C_nc"):
        FrameInput(**{**good, "C_nc": np.diag([1.0, 1.0, -1.0])})
    with pytest.raises(ValueError, match="p_n_cam"):
        FrameInput(**{**good, "p_n_cam": [0.0, 1.0]})
    with pytest.raises(ValueError, match="t_s"):
        FrameInput(**{**good, "t_s": float("nan")})
    with pytest.raises(ValueError, match="w_c"):
        FrameInput(**good, w_c=[0.0, np.inf, 0.0])
    with pytest.raises(ValueError, match="exposure_s"):
        FrameInput(**good, exposure_s=-1e-3)
    with pytest.raises(ValueError, match="duplicate"):
        FrameInput(**good, targets=(target_at(50, 0, 0), target_at(60, 0, 0)))
    with pytest.raises(ValueError, match="targets"):
        FrameInput(**good, targets=("deputy",))
    with pytest.raises(ValueError, match="TargetPose.name"):
        TargetPose("", np.zeros(3), np.eye(3))
    with pytest.raises(ValueError, match="TargetPose.C_nb"):
        TargetPose("x", np.zeros(3), np.ones((3, 3)))
    with pytest.raises(ValueError, match="exposure_s"):
        ExposureState(0.0)
    with pytest.raises(ValueError, match="pending_s"):
        ExposureState(1e-3, (1e-3, -1.0))
    with pytest.raises(ValueError, match="scene"):
        Renderer(CAM, {"haze": 0.1}, 0.0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="rng"):
        Renderer(CAM, SceneConfig(), 0.0, 42)
    with pytest.raises(ValueError, match="origin_h_m"):
        Renderer(CAM, SceneConfig(), float("nan"), np.random.default_rng(0))


def test_render_does_not_mutate_inputs(plain):
    f = FrameInput(0.0, C_nc(10.0), P_CAM, targets=(target_at(60.0, 10.0, 1.0),))
    state = plain.initial_exposure_state(f)
    before = (f.C_nc.copy(), f.p_n_cam.copy(), state)
    _, _, new = plain.render(f, state)
    assert np.array_equal(f.C_nc, before[0]) and np.array_equal(f.p_n_cam, before[1])
    assert state == before[2] and new.frame_index == state.frame_index + 1
    assert not f.C_nc.flags.writeable
