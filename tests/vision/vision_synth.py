"""Synthetic frames for the vision tests: a dark (or bright) cross/ellipse target on gradients.

The target is rendered at 8x supersampling with an exact sub-pixel centre and area-averaged
down to the frame's pixels, so its coverage-weighted centroid is the centre passed in (the
shapes are point-symmetric). Everything random takes a ``numpy.random.Generator``.
"""

from __future__ import annotations

import cv2
import numpy as np

SS = 8  # supersampling factor for rendering


def target_alpha(
    center_uv: tuple[float, float],
    size_wh: tuple[float, float] = (15.0, 10.0),
    kind: str = "cross",
    patch: int | None = None,
) -> tuple[np.ndarray, int, int]:
    """Coverage (0..1) of a point-symmetric target in a local patch.

    The shape is evaluated exactly on an ``SS``×``SS`` grid of sample points per pixel (an
    implicit function, no rasteriser rounding), so its coverage centroid is ``center_uv``.

    Returns
    -------
    alpha : ndarray (P, P) float32
    u0, v0 : int
        Image coordinates of the patch's top-left pixel.
    """
    w, h = float(size_wh[0]), float(size_wh[1])
    if patch is None:
        patch = int(2 * np.ceil(max(w, h)) + 8)
    u0 = int(np.floor(center_uv[0])) - patch // 2
    v0 = int(np.floor(center_uv[1])) - patch // 2
    # Sample points of pixel u: u - 0.5 + (k + 0.5)/SS, k = 0..SS-1 (pixel centres at integers).
    s = (np.arange(patch * SS) + 0.5) / SS - 0.5
    x = (u0 + s)[None, :] - center_uv[0]
    y = (v0 + s)[:, None] - center_uv[1]
    if kind == "ellipse":
        inside = (x / (0.5 * w)) ** 2 + (y / (0.5 * h)) ** 2 <= 1.0
    elif kind == "cross":
        inside = (x / (0.5 * w * 0.55)) ** 2 + (y / (0.5 * h * 0.7)) ** 2 <= 1.0
        half_t = max(0.5, 0.075 * h)  # arms ~ 1.5 px thick at 10 px height
        for sgn in (1.0, -1.0):
            # Segment from -(w/2, sgn h/2) to +(w/2, sgn h/2): distance to the line, clipped.
            dx, dy = 0.5 * w, sgn * 0.5 * h
            L = np.hypot(dx, dy)
            t = (x * dx + y * dy) / L  # along-segment coordinate
            d = np.abs(x * dy - y * dx) / L
            inside |= (d <= half_t) & (np.abs(t) <= L)
    else:
        raise ValueError(kind)
    big = inside.astype(np.float32)
    alpha = big.reshape(patch, SS, patch, SS).mean(axis=(1, 3))
    return alpha.astype(np.float32), u0, v0


def background(
    shape_hw: tuple[int, int],
    rng: np.random.Generator,
    level: float = 170.0,
    gradient: float = 40.0,
    clutter: float = 0.0,
) -> np.ndarray:
    """Smooth sky-like background: a vertical/horizontal gradient plus low-frequency clutter."""
    H, W = shape_hw
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    bg = level + gradient * (yy / H - 0.5) + 0.3 * gradient * (xx / W - 0.5)
    if clutter > 0:
        small = rng.normal(0.0, 1.0, (max(2, H // 24), max(2, W // 24))).astype(np.float32)
        bg += clutter * cv2.resize(small, (W, H), interpolation=cv2.INTER_CUBIC)
    return bg.astype(np.float32)


def compose(
    bg: np.ndarray,
    centers: list[tuple[float, float]],
    rng: np.random.Generator,
    size_wh: tuple[float, float] = (15.0, 10.0),
    contrast: float = -110.0,
    noise: float = 2.0,
    kind: str = "cross",
    blur: float = 0.6,
    as_uint8: bool = False,
) -> np.ndarray:
    """Paste targets (``contrast`` < 0: dark) into ``bg``, blur (optics), add white noise."""
    img = bg.copy()
    H, W = img.shape
    for c in centers:
        a, u0, v0 = target_alpha(c, size_wh, kind)
        P = a.shape[0]
        uu0, vv0 = max(u0, 0), max(v0, 0)
        uu1, vv1 = min(u0 + P, W), min(v0 + P, H)
        if uu1 <= uu0 or vv1 <= vv0:
            continue
        sub = a[vv0 - v0 : vv1 - v0, uu0 - u0 : uu1 - u0]
        img[vv0:vv1, uu0:uu1] += contrast * sub
    if blur > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    if noise > 0:
        img = img + rng.normal(0.0, noise, img.shape).astype(np.float32)
    if as_uint8:
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)
    return img.astype(np.float32)


def clean_template(
    size_wh: tuple[float, float] = (15.0, 10.0),
    contrast: float = -110.0,
    level: float = 170.0,
    kind: str = "cross",
    blur: float = 0.6,
    pad: int = 3,
) -> np.ndarray:
    """Noise-free template centred on the target: its geometric centre is the target centre."""
    tw = int(np.ceil(size_wh[0])) + 2 * pad
    th = int(np.ceil(size_wh[1])) + 2 * pad
    tw += 1 - tw % 2  # odd sizes: the centre is a pixel centre
    th += 1 - th % 2
    H, W = th + 20, tw + 20
    bg = np.full((H, W), level, np.float32)
    c = ((W - 1) / 2.0, (H - 1) / 2.0)
    img = compose(bg, [c], np.random.default_rng(0), size_wh, contrast, 0.0, kind, blur)
    v0 = (H - th) // 2
    u0 = (W - tw) // 2
    return img[v0 : v0 + th, u0 : u0 + tw].copy()


# ------------------------------------------------------------------ flight-like sequences
def camera():
    """The paper's camera: 752×480, f ≈ 1000 px, with a mild barrel distortion."""
    from vision.camera import PinholeCamera

    return PinholeCamera(752, 480, 1000.0, 1000.0, 375.5, 239.5, dist=(-0.05, 0.01, 0.0, 0.0))


#: Camera → body: the boresight (camera z) along body x, camera x right (body y), y down (z).
C_BC = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def size_at(range_m: float, span: float = 0.8, aspect: float = 0.67, f: float = 1000.0):
    """Apparent (w, h) of the 0.8 m target, px."""
    w = span * f / range_m
    return (w, aspect * w)


def template_db(ranges=(50.0, 70.0, 90.0, 110.0, 130.0, 150.0), contrast=-100.0, level=170.0,
                kind="cross", max_range=170.0):
    """A database selector ``select(range_m) -> (template, template_range_m)`` (nearest bin)."""
    db = {r: clean_template(size_at(r), contrast, level, kind) for r in ranges}

    def select(range_m: float):
        if not (np.isfinite(range_m) and 0 < range_m <= max_range):
            return None
        k = min(db, key=lambda x: abs(x - range_m))
        return db[k], float(k)

    return select


def euler(roll, pitch, yaw):
    """C_nb = Rz(yaw) Ry(pitch) Rx(roll) (rad)."""
    cr, sr, cp, sp, cy, sy = (np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch),
                              np.cos(yaw), np.sin(yaw))
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1.0]])
    Ry = np.array([[cp, 0, sp], [0, 1.0, 0], [-sp, 0, cp]])
    Rx = np.array([[1.0, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return Rz @ Ry @ Rx


def make_sequence(rng: np.random.Generator, n: int = 40, turn: tuple[int, int] | None = None,
                  heading_bias_deg: float = 8.0, noise: float = 3.0, clutter: float = 6.0,
                  range0: float = 80.0, n_targets: int = 1, east_rate: float = 0.0,
                  range_rate: float = 0.0):
    """A 1 Hz flight-like sequence: frames, hints and truth.

    The tracker sits at the origin and yaws gently (±5°); each target moves around
    ``range0`` m ahead. With ``turn=(k0, k1)`` the tracker yaws by an extra 90° between frames
    k0 and k1 (the target leaves the image) and back. The coarse attitude has a constant
    heading bias and 0.5° pitch bias, as a magnetometer-aided autopilot. ``east_rate`` (m per
    frame) adds a lateral relative motion, ``range_rate`` (m per frame) an approach/recession.

    Returns
    -------
    dict with ``t (n,)``, ``frames`` (list of uint8 images), ``C_nb`` (coarse, (n,3,3)),
    ``rho_n (n, k, 3)``, ``uv (n, k, 2)`` truth, ``in_fov (n, k)``, ``range (n, k)``.
    """
    cam = camera()
    H, W = cam.height, cam.width
    out = {k: [] for k in ("t", "frames", "C_nb", "rho_n", "uv", "in_fov", "range")}
    for k in range(n):
        yaw = np.deg2rad(5.0 * np.sin(0.2 * k))
        if turn is not None and turn[0] <= k < turn[1]:
            yaw += np.deg2rad(90.0)
        pitch = np.deg2rad(2.0 * np.sin(0.3 * k))
        C_true = euler(0.0, pitch, yaw)
        C_coarse = euler(0.0, pitch + np.deg2rad(0.5), yaw + np.deg2rad(heading_bias_deg))
        rhos, uvs, fov, rngs = [], [], [], []
        for j in range(n_targets):
            rho = np.array([range0 + range_rate * k + 10 * np.sin(0.1 * k + j),
                            8 * np.sin(0.15 * k) + 14 * j - 7 * (n_targets - 1) + east_rate * k,
                            -3 + 2 * np.cos(0.1 * k) - 3 * j])
            pc = C_BC.T @ C_true.T @ rho
            uv = cam.project(pc)
            r = float(np.linalg.norm(rho))
            sw, sh = size_at(r)
            inside = bool(pc[2] > 0 and sw / 2 <= uv[0] <= W - 1 - sw / 2
                          and sh / 2 <= uv[1] <= H - 1 - sh / 2)
            rhos.append(rho)
            uvs.append(uv)
            fov.append(inside)
            rngs.append(r)
        bg = background((H, W), rng, gradient=40.0, clutter=clutter)
        centers = [tuple(uv) for uv, f in zip(uvs, fov) if f]
        img = compose(bg, centers, rng, size_at(float(np.mean(rngs))), contrast=-100.0,
                      noise=noise, as_uint8=True)
        out["t"].append(float(k))
        out["frames"].append(img)
        out["C_nb"].append(C_coarse)
        out["rho_n"].append(rhos)
        out["uv"].append(uvs)
        out["in_fov"].append(fov)
        out["range"].append(rngs)
    for key in ("t", "C_nb", "rho_n", "uv", "in_fov", "range"):
        out[key] = np.array(out[key])
    return out


def start_track(seq: dict, params, select, cam=None):
    """The tracker's state after detecting the target in frame 0 of a :func:`make_sequence`
    sequence (asserting that it did), for tests of what happens at frame 1."""
    from vision.tracker import TargetInput, TrackState, track_target

    s, r = track_target(TrackState(), seq["t"][0], seq["frames"][0], cam or camera(), C_BC, seq["C_nb"][0],
                        "d1", TargetInput(select, seq["rho_n"][0][0]), params)
    assert s.mode == "track" and r.method == "DET"
    return s


def ridge_panorama(rng: np.random.Generator):
    """A world-fixed scene at infinity: grey level as a function of (azimuth, elevation), rad —
    a sky gradient above a rough, textured ridge (its top ≈ 2° below the horizon)."""
    az = np.linspace(-0.6, 0.6, 1201)  # 1 mrad steps
    ridge = cv2.GaussianBlur(rng.normal(0.0, 1.0, (1, az.size)).astype(np.float32), (0, 0), 6.0)
    ridge = -0.035 + 0.01 * ridge.ravel() / ridge.std()  # ridge top, rad (below the target)
    tex = cv2.GaussianBlur(rng.normal(0.0, 1.0, (600, az.size)).astype(np.float32), (0, 0), 2.0)
    tex = 12.0 * tex / tex.std()

    def grey(a, e):
        i = np.clip(np.rint((a + 0.6) * 1000.0).astype(int), 0, az.size - 1)
        j = np.clip(np.rint((0.3 - e) * 1000.0).astype(int), 0, 599)
        ground = e < ridge[i]
        return np.where(ground, 95.0 + tex[j, i], 185.0 + 30.0 * e)

    return grey


def world_renderer(grey, cam, C_bc):
    """``view(C_nb) -> ndarray (H, W) float32``: the scene ``grey(az, el)`` (rad) seen through
    ``cam`` mounted by ``C_bc`` (camera → body) on a body of attitude ``C_nb`` (body → NED).
    The pixel rays are unprojected once."""
    H, W = cam.height, cam.width
    vv, uu = np.mgrid[0:H, 0:W]
    rays_c = cam.unproject(np.stack([uu.ravel(), vv.ravel()], axis=1).astype(float))

    def view(C_nb):
        r_n = rays_c @ (C_nb @ C_bc).T
        a = np.arctan2(r_n[:, 1], r_n[:, 0])
        e = np.arctan2(-r_n[:, 2], np.hypot(r_n[:, 0], r_n[:, 1]))
        return grey(a, e).reshape(H, W).astype(np.float32)

    return view
