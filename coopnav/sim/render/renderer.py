"""Per-frame camera renderer: background + targets + sensor → 8-bit image and truth labels.

Pipeline of :meth:`Renderer.render` (one camera frame):

1. Rotate the precomputed unit rays of a reduced-resolution pixel grid (1/``background_scale``;
   unprojected once through the camera's distortion, so the background is born distorted) into
   NED with the true camera attitude ``C_nc``, and evaluate the scene along them
   (:class:`~coopnav.sim.render.scene.Scene`).
2. Smear the background along the apparent image motion of the camera's rotation during the
   integration time (motion blur), meter it for the auto-exposure, upsample to full resolution.
3. Render every target in a small supersampled ROI through the full camera model, blur it with
   the optics and the same motion kernel, composite it farthest first, behind the low wisps when
   it is farther than them. Truth labels come from the composited coverage itself, so they are
   exactly consistent with the pixels.
4. Convert to electrons, add shot/read noise, quantise (:class:`~coopnav.sim.render.sensor.Sensor`);
   step the auto-exposure loop.

Determinism: textures and fixed-pattern noise come from the generator given to the constructor;
the temporal noise of a frame from a generator seeded by (renderer seed, frame time), so a frame
is reproducible on its own and the same seed gives byte-identical images.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from coopnav.sim.render.config import SceneConfig
from coopnav.sim.render.scene import Scene
from coopnav.sim.render.sensor import ExposureState, Sensor, ae_update, motion_blur_kernel
from coopnav.sim.render.target import TargetModel, render_target, x8_octocopter

__all__ = [
    "TargetPose",
    "FrameInput",
    "TargetLabel",
    "Renderer",
    "BACKGROUND_CLASSES",
    "BOX_COVERAGE",
]

#: Background classes of a label (``"none"`` when the target is not in the field of view).
BACKGROUND_CLASSES = ("sky", "cloud", "terrain", "saturated", "none")
#: Coverage above which a pixel belongs to the target's truth box.
BOX_COVERAGE = 0.1
#: Background grey level at or above which the background counts as saturated, DN.
SATURATED_DN = 250.0
#: Fraction of the atmospheric glare that the lens adds on top of a target near the sun.
_VEIL = 0.25


def _rotation(name: str, C: np.ndarray) -> np.ndarray:
    C = np.array(C, dtype=float)
    if C.shape != (3, 3) or not np.all(np.isfinite(C)):
        raise ValueError(f"{name}: expected a finite 3x3 rotation matrix, got shape {C.shape}")
    if np.max(np.abs(C.T @ C - np.eye(3))) > 1e-6 or np.linalg.det(C) < 0:
        raise ValueError(f"{name}: not a proper rotation matrix (C^T C != I or det < 0)")
    C.setflags(write=False)
    return C


def _vector(name: str, v, n: int = 3) -> np.ndarray:
    v = np.array(v, dtype=float).reshape(-1)
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name}: expected {n} finite values, got {v!r}")
    v.setflags(write=False)
    return v


@dataclass(frozen=True)
class TargetPose:
    """True pose of one target vehicle at the frame time.

    Attributes
    ----------
    name : str
        Vehicle name (goes into the label's ``target`` column).
    p_n : ndarray, shape (3,)
        Position of the target's body origin in NED, m.
    C_nb : ndarray, shape (3, 3)
        Target body → NED rotation.
    """

    name: str
    p_n: np.ndarray
    C_nb: np.ndarray

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"TargetPose.name: expected a non-empty string, got {self.name!r}")
        object.__setattr__(self, "p_n", _vector("TargetPose.p_n", self.p_n))
        object.__setattr__(self, "C_nb", _rotation("TargetPose.C_nb", self.C_nb))


@dataclass(frozen=True)
class FrameInput:
    """Everything that changes from frame to frame.

    Attributes
    ----------
    t_s : float
        Frame time (centre of the exposure), s.
    C_nc : ndarray, shape (3, 3)
        True camera → NED rotation (``C_nb_true @ C_bc_true``).
    p_n_cam : ndarray, shape (3,)
        Camera position in NED, m.
    w_c : ndarray, shape (3,)
        Camera angular rate w.r.t. NED in camera axes, rad/s (drives the motion blur).
    targets : tuple of TargetPose
    exposure_s : float or None
        Integration time to use for this frame, s; ``None`` (default) lets the auto-exposure
        state decide. Give it to replay a logged shutter time.
    """

    t_s: float
    C_nc: np.ndarray
    p_n_cam: np.ndarray
    w_c: np.ndarray = field(default_factory=lambda: np.zeros(3))
    targets: tuple[TargetPose, ...] = ()
    exposure_s: float | None = None

    def __post_init__(self) -> None:
        if not math.isfinite(self.t_s):
            raise ValueError(f"FrameInput.t_s: {self.t_s!r} is not finite")
        object.__setattr__(self, "t_s", float(self.t_s))
        object.__setattr__(self, "C_nc", _rotation("FrameInput.C_nc", self.C_nc))
        object.__setattr__(self, "p_n_cam", _vector("FrameInput.p_n_cam", self.p_n_cam))
        object.__setattr__(self, "w_c", _vector("FrameInput.w_c", self.w_c))
        targets = tuple(self.targets)
        for tp in targets:
            if not isinstance(tp, TargetPose):
                raise ValueError(f"FrameInput.targets: expected TargetPose items, got {tp!r}")
        names = [tp.name for tp in targets]
        if len(set(names)) != len(names):
            raise ValueError(f"FrameInput.targets: duplicate target names {names}")
        object.__setattr__(self, "targets", targets)
        if self.exposure_s is not None and not (
            math.isfinite(self.exposure_s) and 0 < self.exposure_s <= 1.0
        ):
            raise ValueError(f"FrameInput.exposure_s: {self.exposure_s!r} must be in (0, 1] s")


@dataclass(frozen=True)
class TargetLabel:
    """Truth for one target in one frame (one row of ``labels/<vehicle>/cam0.csv``).

    Pixel conventions of DESIGN §3 (origin at the top-left pixel's centre). The box is given by
    its pixel *edges*: ``box_u1 - box_u0`` is its width in pixels.

    Attributes
    ----------
    name : str
    in_fov : bool
        The target's body origin projects inside the image, in front of the camera. A target
        so close that it would cover more than 400 px (closer than ~2 m) is not rendered and is
        labelled out of view.
    u, v : float
        Coverage-weighted centroid of the target's *visible* pixels in the final (distorted)
        image, after occlusion by wisps, px. NaN when not in the field of view.
    box_u0, box_v0, box_u1, box_v1 : float
        Bounding box (pixel edges) of the pixels the target covers by at least
        ``BOX_COVERAGE`` (before wisp occlusion), clipped to the image; NaN when not in FOV.
    range_m : float
        Distance camera → target body origin, m.
    visible_fraction : float
        Visible coverage / total coverage (wisps and image borders hide parts), 0–1.
    background : str
        One of ``BACKGROUND_CLASSES``: what lies behind the target (coverage-weighted
        majority): ``saturated`` (background ≥ 250 DN), else ``terrain``, else ``cloud``
        (cloud or wisp opacity ≥ 0.3), else ``sky``; ``none`` when not in the field of view.
    """

    name: str
    in_fov: bool
    u: float
    v: float
    box_u0: float
    box_v0: float
    box_u1: float
    box_v1: float
    range_m: float
    visible_fraction: float
    background: str

    def as_row(self) -> dict:
        """Columns of the labels file (names and types of ``coopnav.io``'s ``labels`` kind:
        ``in_fov`` as 0/1, NaN for the pixel fields of a target out of view)."""
        return {
            "target": self.name,
            "in_fov": int(self.in_fov),
            "u": self.u,
            "v": self.v,
            "box_u0": self.box_u0,
            "box_v0": self.box_v0,
            "box_u1": self.box_u1,
            "box_v1": self.box_v1,
            "range": self.range_m,
            "visible_fraction": self.visible_fraction,
            "background": self.background,
        }


class _Placed:
    """A target composited into the frame, before its label is final (mutable, private).

    Its visible coverage may still shrink when a nearer target is drawn over it.
    """

    def __init__(self, name, range_m, u0, v0, A, A_vis, total, box, background):
        self.name, self.range_m, self.u0, self.v0 = name, range_m, u0, v0
        self.A, self.A_vis, self.total = A, A_vis.copy(), total
        self.box, self.background = box, background

    def occlude_by(self, near: _Placed) -> None:
        h, w = self.A_vis.shape
        nh, nw = near.A.shape
        c0, c1 = max(self.u0, near.u0), min(self.u0 + w, near.u0 + nw)
        r0, r1 = max(self.v0, near.v0), min(self.v0 + h, near.v0 + nh)
        if c1 <= c0 or r1 <= r0:
            return
        mine = self.A_vis[r0 - self.v0 : r1 - self.v0, c0 - self.u0 : c1 - self.u0]
        mine *= 1.0 - near.A[r0 - near.v0 : r1 - near.v0, c0 - near.u0 : c1 - near.u0]

    def label(self) -> TargetLabel:
        h, w = self.A.shape
        vis_sum = float(self.A_vis.sum())
        wts = self.A_vis if vis_sum > 1e-9 else self.A
        ws = float(wts.sum())
        u_c = float((wts.sum(axis=0) * np.arange(self.u0, self.u0 + w)).sum() / ws)
        v_c = float((wts.sum(axis=1) * np.arange(self.v0, self.v0 + h)).sum() / ws)
        return TargetLabel(
            name=self.name,
            in_fov=True,
            u=u_c,
            v=v_c,
            box_u0=self.box[0],
            box_v0=self.box[1],
            box_u1=self.box[2],
            box_v1=self.box[3],
            range_m=self.range_m,
            visible_fraction=float(min(vis_sum / self.total, 1.0)),
            background=self.background,
        )


def _not_visible(name: str, range_m: float) -> TargetLabel:
    nan = float("nan")
    return TargetLabel(name, False, nan, nan, nan, nan, nan, nan, range_m, 0.0, "none")


class Renderer:
    """Renders the frames of one camera.

    Parameters
    ----------
    camera : vision.camera.PinholeCamera
        Intrinsics and distortion of the camera (from its ``sensor.yaml``).
    scene : SceneConfig
        Environment, optics and sensor settings.
    origin_h_m : float
        Ellipsoidal height of the flight's NED origin, m (the ground plane is at
        ``scene.terrain_height_m``, or at the origin's height when that is ``None``).
    rng : numpy.random.Generator
        Seeds everything random in this renderer (consumed once, here).
    model : TargetModel, optional
        3-D model of the targets (default: :func:`x8_octocopter`).
    """

    def __init__(self, camera, scene: SceneConfig, origin_h_m: float, rng: np.random.Generator,
                 model: TargetModel | None = None) -> None:
        if not isinstance(scene, SceneConfig):
            raise ValueError(f"Renderer.scene: expected a SceneConfig, got {type(scene).__name__}")
        if not math.isfinite(origin_h_m):
            raise ValueError(f"Renderer.origin_h_m: {origin_h_m!r} is not finite")
        if not isinstance(rng, np.random.Generator):
            raise ValueError("Renderer.rng: expected a numpy.random.Generator")
        self.camera = camera
        self.cfg = scene
        self.model = model if model is not None else x8_octocopter()
        seeds = rng.integers(0, 2**63 - 1, size=3)
        self._noise_seed = int(seeds[2])
        ground_d = 0.0 if scene.terrain_height_m is None else origin_h_m - scene.terrain_height_m
        self.scene = Scene(scene, ground_d, np.random.default_rng(int(seeds[0])))
        W, H = camera.width, camera.height
        s = scene.background_scale
        self.lo_size = (int(math.ceil(W / s)), int(math.ceil(H / s)))
        w, h = self.lo_size
        rays = self._grid_rays(w, h)
        # Components first (3, N): one BLAS product per frame rotates them, and each
        # component is contiguous for the per-pixel arithmetic.
        self._rays_lo = np.ascontiguousarray(rays.reshape(-1, 3).T.astype(np.float32))
        # Coarser grid (half the sharp one) for the smooth sky/cloud/wisp components.
        self._soft_size = (max(w // 2, 1), max(h // 2, 1))
        soft = self._grid_rays(*self._soft_size)
        self._rays_soft = np.ascontiguousarray(soft.reshape(-1, 3).T.astype(np.float32))
        self._pixel_angle = s / max(camera.fu, camera.fv)
        self.sensor = Sensor(scene, rays[..., 2], (W, H), np.random.default_rng(int(seeds[1])))
        self._sx = w / W
        self._sy = h / H

    # ------------------------------------------------------------------ helpers
    def _grid_rays(self, w: int, h: int) -> np.ndarray:
        """Unit camera-frame rays (h, w, 3) of a w × h grid spanning the image.

        Grid pixel j covers full-resolution u = (j + 0.5) W / w - 0.5 (the convention of
        ``cv2.resize``, so upsampling with it puts every sample back where it was computed);
        rays go through the camera's distortion model, so the background is born distorted.
        """
        W, H = self.camera.width, self.camera.height
        uu = (np.arange(w) + 0.5) * (W / w) - 0.5
        vv = (np.arange(h) + 0.5) * (H / h) - 0.5
        grid = np.stack(np.meshgrid(uu, vv), axis=-1).reshape(-1, 2)
        return self.camera.unproject(grid).reshape(h, w, 3)

    def _lo_coords(self, iu0: int, iv0: int, w: int, h: int) -> tuple[np.ndarray, np.ndarray]:
        """Low-resolution map coordinates of the full-resolution pixels of an ROI."""
        mx = ((np.arange(iu0, iu0 + w) + 0.5) * self._sx - 0.5).astype(np.float32)
        my = ((np.arange(iv0, iv0 + h) + 0.5) * self._sy - 0.5).astype(np.float32)
        return np.broadcast_to(mx[None, :], (h, w)).copy(), np.broadcast_to(my[:, None], (h, w)).copy()

    def _background(self, frame: FrameInput):
        e_sun, e_amb = self.scene.lighting(frame.p_n_cam, frame.t_s)
        C_nc = frame.C_nc.astype(np.float32)
        w, h = self.lo_size
        ws, hs = self._soft_size
        d_soft = (C_nc @ self._rays_soft).reshape(3, hs, ws)
        d_sharp = (C_nc @ self._rays_lo).reshape(3, h, w)
        bg = self.scene.background(d_soft, d_sharp, frame.p_n_cam, frame.t_s, e_sun, e_amb,
                                   self._pixel_angle)
        return bg, e_sun, e_amb

    @staticmethod
    def _lo_image(img: np.ndarray) -> np.ndarray:
        """(h, w, 1) → (h, w) for grey, so OpenCV and numpy treat grey images alike."""
        return img[..., 0] if img.ndim == 3 and img.shape[2] == 1 else img

    # ------------------------------------------------------------------ public API
    def initial_exposure_state(self, frame: FrameInput | None = None) -> ExposureState:
        """Exposure state to start a flight with.

        Parameters
        ----------
        frame : FrameInput, optional
            When given, the integration time is pre-converged on this frame's background (as
            a camera that has been running before recording starts); otherwise
            ``exposure_init_s``.
        """
        cfg = self.cfg
        E = cfg.exposure_init_s
        if frame is not None:
            bg, _, _ = self._background(frame)
            L_lo = self._lo_image(bg.radiance)
            for _ in range(30):
                m = self.sensor.meter(L_lo, E)
                ratio = (cfg.ae_target_dn - cfg.black_level_dn) / max(m - cfg.black_level_dn, 1.0)
                E = min(max(E * ratio, cfg.exposure_min_s), cfg.exposure_max_s)
                if abs(math.log(ratio)) < 1e-3:
                    break
        return ExposureState(exposure_s=E, pending_s=(E,) * cfg.ae_delay_frames)

    def render(self, frame: FrameInput, state: ExposureState):
        """Render one frame.

        Parameters
        ----------
        frame : FrameInput
        state : ExposureState
            Auto-exposure state before this frame (from :meth:`initial_exposure_state` or the
            previous call).

        Returns
        -------
        image : ndarray, uint8, shape (H, W) or (H, W, 3) (RGB)
        labels : list of TargetLabel
            In the order of ``frame.targets``.
        new_state : ExposureState
        """
        if not isinstance(frame, FrameInput):
            raise ValueError(f"Renderer.render: frame must be a FrameInput, got {type(frame)}")
        if not isinstance(state, ExposureState):
            raise ValueError(f"Renderer.render: state must be an ExposureState, got {type(state)}")
        cfg, cam = self.cfg, self.camera
        E = frame.exposure_s if frame.exposure_s is not None else state.exposure_s
        bg, e_sun, e_amb = self._background(frame)
        L_lo = self._lo_image(bg.radiance)
        wisp_o = self._lo_image(bg.wisp_alpha)
        wisp_pm = self._lo_image(bg.wisp_radiance_pm)

        # Image motion of a static scene point under pure camera rotation: d(u, v)/dt at the
        # principal point is (-fu wy, fv wx); the roll rate's rotational smear is neglected.
        b_uv = E * np.array([-cam.fu * frame.w_c[1], cam.fv * frame.w_c[0]])
        k_full = motion_blur_kernel(b_uv)
        k_lo = motion_blur_kernel(b_uv * np.array([self._sx, self._sy]))
        if k_lo is not None:
            L_lo = cv2.filter2D(L_lo, -1, k_lo, borderType=cv2.BORDER_REFLECT)
            wisp_o = cv2.filter2D(wisp_o, -1, k_lo, borderType=cv2.BORDER_REFLECT)
            wisp_pm = cv2.filter2D(wisp_pm, -1, k_lo, borderType=cv2.BORDER_REFLECT)
        metered = self.sensor.meter(L_lo, E)
        L = cv2.resize(L_lo, (cam.width, cam.height), interpolation=cv2.INTER_LINEAR)
        maps = {
            "terrain": bg.terrain,
            "cloud": self._lo_image(bg.cloud),
            "wisp_o": wisp_o,
            "wisp_pm": wisp_pm,
        }
        ranges = [float(np.linalg.norm(tp.p_n - frame.p_n_cam)) for tp in frame.targets]
        labels: list[TargetLabel | None] = [None] * len(frame.targets)
        order = [int(i) for i in np.argsort(-np.asarray(ranges), kind="stable")]  # farthest first
        placed: dict[int, _Placed] = {}
        for i in order:
            res = self._composite(L, frame, frame.targets[i], ranges[i], E, maps, k_full,
                                  e_sun, e_amb)
            if isinstance(res, TargetLabel):
                labels[i] = res
            else:
                placed[i] = res
        for k, i in enumerate(order):
            if i in placed:
                for j in order[k + 1 :]:  # nearer targets hide parts of farther ones
                    if j in placed:
                        placed[i].occlude_by(placed[j])
                labels[i] = placed[i].label()
        t_key = int(round(frame.t_s * 1e9)) % (2**63)
        image = self.sensor.expose(L, E, np.random.default_rng([self._noise_seed, t_key]))
        new_state = ae_update(cfg, state, E, metered)
        return image, labels, new_state

    # ------------------------------------------------------------------ targets
    def _composite(self, L, frame, tp: TargetPose, range_m, E, maps, k_full, e_sun, e_amb):
        cfg, cam = self.cfg, self.camera
        p_c = frame.C_nc.T @ (tp.p_n - frame.p_n_cam)
        in_fov = bool(p_c[2] > 0 and cam.in_image(cam.project(p_c)))
        spr = render_target(
            self.model, cam, frame.C_nc, frame.p_n_cam, tp.p_n, tp.C_nb, self.scene.sun_n,
            e_sun, e_amb, cfg.n_channels, cfg.supersample, cfg.psf_sigma_px,
        )
        if spr is None:
            return _not_visible(tp.name, range_m)
        A, P = spr.alpha, spr.radiance_pm
        iu0, iv0 = spr.iu0, spr.iv0
        # Veiling glare of the lens: light scattered from the sun lands on top of the target.
        d_t = (tp.p_n - frame.p_n_cam) / max(range_m, 1e-9)
        veil = _VEIL * float(self.scene.glare(d_t[None, :].astype(np.float32))[0])
        if veil > 0:
            P = P + (veil * self.scene.L_hor)[None, None, :] * A[..., None]
        if k_full is not None:
            r = k_full.shape[0] // 2
            A = cv2.filter2D(np.pad(A, r), -1, k_full, borderType=cv2.BORDER_CONSTANT)
            P = cv2.filter2D(np.pad(P, ((r, r), (r, r), (0, 0))), -1, k_full,
                             borderType=cv2.BORDER_CONSTANT)
            P = P.reshape(A.shape + (cfg.n_channels,))
            iu0, iv0 = iu0 - r, iv0 - r
        h, w = A.shape
        total = float(A.sum())
        u0, v0 = max(iu0, 0), max(iv0, 0)
        u1, v1 = min(iu0 + w, cam.width), min(iv0 + h, cam.height)
        if u1 <= u0 or v1 <= v0 or total <= 0:
            return _not_visible(tp.name, range_m)
        A = A[v0 - iv0 : v1 - iv0, u0 - iu0 : u1 - iu0]
        P = P[v0 - iv0 : v1 - iv0, u0 - iu0 : u1 - iu0]
        rows, cols = slice(v0, v1), slice(u0, u1)
        mx, my = self._lo_coords(u0, v0, u1 - u0, v1 - v0)

        def sample(img):
            out = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            return out if out.ndim == 3 or img.ndim == 2 else out[..., None]

        behind_wisps = cfg.wisps and range_m > cfg.wisp_range_m
        if behind_wisps:
            o = sample(maps["wisp_o"])
            W_pm = sample(maps["wisp_pm"])
        else:
            o = np.zeros_like(A)
            W_pm = 0.0
        L_roi = L[rows, cols]
        L_bg = L_roi.copy()
        A_vis = A * (1.0 - o)
        # Target between the background and the wisps (exact "over" compositing):
        # new = (bg_behind (1 - A) + P)(1 - o) + W_pm with bg_behind (1 - o) = L_bg - W_pm.
        if L.ndim == 2:
            L_roi[...] = L_bg - (L_bg - W_pm) * A + P[..., 0] * (1.0 - o)
        else:
            W3 = W_pm if np.isscalar(W_pm) else W_pm.reshape(A.shape + (-1,))
            L_roi[...] = L_bg - (L_bg - W3) * A[..., None] + P * (1.0 - o)[..., None]

        if not in_fov:
            return _not_visible(tp.name, range_m)
        mask = A >= BOX_COVERAGE
        if not mask.any():
            mask = 0.5 * A.max() <= A
        cols_in = np.flatnonzero(mask.any(axis=0))
        rows_in = np.flatnonzero(mask.any(axis=1))
        box = (u0 + cols_in[0] - 0.5, v0 + rows_in[0] - 0.5,
               u0 + cols_in[-1] + 0.5, v0 + rows_in[-1] + 0.5)
        # Background class, coverage-weighted over the target's pixels.
        a_sum = float(A.sum())
        sat = float((A * (self.sensor.predicted_dn(L_bg, E, rows, cols) >= SATURATED_DN)).sum())
        terr = float((A * sample(maps["terrain"])).sum())
        cld = float((A * sample(maps["cloud"])).sum())
        if sat >= 0.5 * a_sum:
            cls = "saturated"
        elif terr >= 0.5 * a_sum:
            cls = "terrain"
        elif cld >= 0.3 * a_sum:
            cls = "cloud"
        else:
            cls = "sky"
        return _Placed(tp.name, range_m, u0, v0, A, A_vis, total, tuple(map(float, box)), cls)
