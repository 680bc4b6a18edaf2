"""The camera as a sensor: auto-exposure, vignetting, shot/read noise, quantisation, motion blur.

Image formation per pixel (electrons ``e``, digital numbers ``DN``)::

    e   = min(L · t_exp · quantum_e_per_s · V(u, v) · (1 + PRNU(u, v)), full_well)
    e'  = min(e + sqrt(e + read_noise²) · N(0, 1), full_well)     # shot + read noise
    DN  = round(clip(e' · gain + black_level + DSNU(u, v), 0, 255))

with ``V`` the vignetting (cos⁴-shaped, ``1 - vignetting`` in the corners). Shot noise is the
Gaussian approximation of Poisson noise (exact enough above a few electrons). The standard normal
draws come from a 16-bit inverse-CDF table indexed by uniform integers: a Gaussian quantised to
probability steps of 2⁻¹⁶ (tails to ±4.3 σ, far finer than the 8-bit output), five times faster
than numpy's ziggurat sampler. Saturated pixels are flat 255, as on a real sensor.

Auto-exposure is a log-domain proportional controller on the centre-weighted mean grey level,
with a dead band and a delay of ``ae_delay_frames`` frames before a new integration time takes
effect (the lag of a real camera's AE loop). The command is computed relative to the exposure of
the measured frame, so the delay does not make the loop overshoot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.special import ndtri

from coopnav.sim.render.config import SceneConfig

__all__ = ["ExposureState", "ae_update", "Sensor", "motion_blur_kernel", "standard_normal_fast"]

_NORMAL_TABLE = ndtri((np.arange(65536) + 0.5) / 65536).astype(np.float32)
_NORMAL_TABLE.setflags(write=False)


def standard_normal_fast(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Standard normal float32 samples by inverse-CDF lookup (16-bit probability resolution)."""
    return np.take(_NORMAL_TABLE, rng.integers(0, 65536, size=shape, dtype=np.uint16))


@dataclass(frozen=True)
class ExposureState:
    """State of the auto-exposure loop between frames.

    Attributes
    ----------
    exposure_s : float
        Integration time the next frame will use, s.
    pending_s : tuple of float
        Commands already issued that take effect on the following frames, oldest first
        (length ``ae_delay_frames`` in steady state).
    metered_dn : float
        Centre-weighted mean grey level of the last rendered frame (NaN before the first).
    frame_index : int
        Number of frames rendered so far with this state chain.
    """

    exposure_s: float
    pending_s: tuple[float, ...] = ()
    metered_dn: float = float("nan")
    frame_index: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.exposure_s) and self.exposure_s > 0):
            raise ValueError(f"ExposureState.exposure_s: {self.exposure_s!r} must be > 0")
        pend = tuple(float(p) for p in self.pending_s)
        if any(not (math.isfinite(p) and p > 0) for p in pend):
            raise ValueError(f"ExposureState.pending_s: {self.pending_s!r} must be > 0")
        object.__setattr__(self, "pending_s", pend)


def ae_update(
    cfg: SceneConfig, state: ExposureState, used_exposure_s: float, metered_dn: float
) -> ExposureState:
    """One step of the auto-exposure controller (pure).

    Parameters
    ----------
    cfg : SceneConfig
    state : ExposureState
        State before the frame that was just rendered.
    used_exposure_s : float
        Integration time of that frame, s.
    metered_dn : float
        Its centre-weighted mean grey level, DN.

    Returns
    -------
    ExposureState
        State for the next frame.
    """
    # Signal above the black level is proportional to the integration time.
    ratio = max(cfg.ae_target_dn - cfg.black_level_dn, 1.0) / max(
        metered_dn - cfg.black_level_dn, 1.0
    )
    if abs(math.log(ratio)) <= math.log1p(cfg.ae_deadband):
        cmd = used_exposure_s
    else:
        cmd = used_exposure_s * ratio**cfg.ae_gain
    cmd = min(max(cmd, cfg.exposure_min_s), cfg.exposure_max_s)
    queue = state.pending_s + (cmd,)
    if len(queue) > cfg.ae_delay_frames:
        nxt, queue = queue[0], queue[1:]
    else:
        nxt = state.exposure_s
    return ExposureState(
        exposure_s=nxt, pending_s=queue, metered_dn=float(metered_dn),
        frame_index=state.frame_index + 1,
    )


def motion_blur_kernel(b_uv: np.ndarray, min_length_px: float = 0.35) -> np.ndarray | None:
    """Normalised linear-motion kernel for a smear vector ``b_uv`` (px), centred.

    The smear is symmetric about the frame's time stamp (the exposure is centred on it), so the
    kernel is point-symmetric and correlation equals convolution in ``cv2.filter2D``.

    Returns
    -------
    ndarray (2r+1, 2r+1), float32, or None when the smear is shorter than ``min_length_px``.
    """
    b = np.asarray(b_uv, dtype=float)
    length = float(np.hypot(*b))
    if not np.isfinite(length) or length < min_length_px:
        return None
    r = int(np.ceil(max(abs(b[0]), abs(b[1])) / 2.0)) + 1
    k = np.zeros((2 * r + 1, 2 * r + 1), np.float64)
    n = max(int(np.ceil(length * 4.0)), 2)
    s = (np.arange(n) + 0.5) / n - 0.5
    x = r + s * b[0]
    y = r + s * b[1]
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    np.add.at(k, (y0, x0), (1 - fx) * (1 - fy))
    np.add.at(k, (y0, x0 + 1), fx * (1 - fy))
    np.add.at(k, (y0 + 1, x0), (1 - fx) * fy)
    np.add.at(k, (y0 + 1, x0 + 1), fx * fy)
    # Bilinear splatting of symmetric samples keeps the kernel point-symmetric.
    k = 0.5 * (k + k[::-1, ::-1])
    return (k / k.sum()).astype(np.float32)


class Sensor:
    """Fixed per-camera sensor maps and the conversion radiance → 8-bit image.

    Parameters
    ----------
    cfg : SceneConfig
    cos_theta_lo : ndarray, shape (h, w)
        Cosine of the angle between each low-resolution pixel's ray and the optical axis.
    size : (width, height)
        Full image size, px.
    rng : numpy.random.Generator
        Draws the fixed-pattern maps (PRNU, DSNU).
    """

    def __init__(self, cfg: SceneConfig, cos_theta_lo: np.ndarray, size: tuple[int, int],
                 rng: np.random.Generator) -> None:
        self.cfg = cfg
        W, H = size
        c4 = cos_theta_lo.astype(np.float64) ** 4
        c4_corner = float(c4.min())
        if cfg.vignetting > 0 and c4_corner < 1.0:
            v_lo = 1.0 - cfg.vignetting * (1.0 - c4) / (1.0 - c4_corner)
        else:
            v_lo = np.ones_like(c4)
        self.vignette_lo = v_lo.astype(np.float32)
        vig = cv2.resize(self.vignette_lo, (W, H), interpolation=cv2.INTER_LINEAR)
        prnu = 1.0 + cfg.prnu * rng.standard_normal((H, W))
        self.gain_map = (vig * prnu).astype(np.float32)  # relative response per pixel
        self.offset_map = (cfg.black_level_dn + cfg.dsnu_dn * rng.standard_normal((H, W))).astype(
            np.float32
        )
        h, w = cos_theta_lo.shape
        yy, xx = np.mgrid[0:h, 0:w]
        r2 = ((xx - (w - 1) / 2) / (w / 2)) ** 2 + ((yy - (h - 1) / 2) / (h / 2)) ** 2
        cw = cfg.ae_center_weight
        wts = (1.0 - cw) + cw * 2.5 * np.exp(-r2 / (2 * 0.45**2))
        self.meter_weights = (wts / wts.sum()).astype(np.float32)
        self.gain = cfg.gain

    def electrons_per_radiance(self, exposure_s: float) -> float:
        """Electrons per unit radiance at the image centre for this integration time."""
        return exposure_s * self.cfg.quantum_e_per_s

    def meter(self, L_lo: np.ndarray, exposure_s: float) -> float:
        """Centre-weighted mean grey level (DN) the AE sees, from low-resolution radiance."""
        k = np.float32(self.electrons_per_radiance(exposure_s) * self.gain)
        lum = L_lo if L_lo.ndim == 2 else L_lo.mean(axis=2)
        dn = np.minimum(lum * self.vignette_lo * k + np.float32(self.cfg.black_level_dn), 255.0)
        return float(np.sum(dn * self.meter_weights, dtype=np.float64))

    def predicted_dn(self, L: np.ndarray, exposure_s: float, rows: slice, cols: slice) -> np.ndarray:
        """Noise-free grey level of radiance ``L`` at image region ``rows, cols`` (no clipping)."""
        k = np.float32(self.electrons_per_radiance(exposure_s) * self.gain)
        lum = L if L.ndim == 2 else L.mean(axis=2)
        return lum * self.gain_map[rows, cols] * k + self.offset_map[rows, cols]

    def expose(self, L: np.ndarray, exposure_s: float, rng: np.random.Generator) -> np.ndarray:
        """Radiance image (H, W) or (H, W, 3), float32 → uint8 image with noise.

        Parameters
        ----------
        L : ndarray, float32
            Scene radiance at full resolution (after optics).
        exposure_s : float
            Integration time, s.
        rng : numpy.random.Generator
            Draws the temporal noise.
        """
        cfg = self.cfg
        fw = np.float32(cfg.full_well_e)
        k = np.float32(self.electrons_per_radiance(exposure_s))
        gm = self.gain_map if L.ndim == 2 else self.gain_map[..., None]
        e = L * k
        e *= gm
        np.minimum(e, fw, out=e)
        np.maximum(e, 0.0, out=e)
        sigma = np.sqrt(e + np.float32(cfg.read_noise_e**2))
        sigma *= standard_normal_fast(rng, e.shape)
        e += sigma
        np.minimum(e, fw, out=e)
        e *= np.float32(self.gain)
        e += self.offset_map if L.ndim == 2 else self.offset_map[..., None]
        np.clip(e, 0.0, 255.0, out=e)
        e += np.float32(0.5)
        return e.astype(np.uint8)
