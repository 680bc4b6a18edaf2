"""Procedural, tileable noise textures (built once per renderer from its generator).

Spectral synthesis: white Gaussian noise shaped by a power-law spectrum in the Fourier domain.
The result is exactly periodic, so textures can be sampled with ``cv2.BORDER_WRAP`` without
seams. All functions are deterministic given the generator state.
"""

from __future__ import annotations

import numpy as np
from scipy.special import ndtr

__all__ = ["fbm", "fbm_1d", "smoothstep", "to_uniform"]


def fbm(
    rng: np.random.Generator,
    shape: tuple[int, int],
    beta: float,
    stretch: tuple[float, float] = (1.0, 1.0),
    k_min: float = 1.0,
) -> np.ndarray:
    """Periodic fractal (power-law) noise, zero mean and unit standard deviation.

    The spectrum is drawn directly (complex Gaussian coefficients shaped by the power law) and
    transformed once, which is statistically the same as filtering white noise.

    Parameters
    ----------
    rng : numpy.random.Generator
    shape : (rows, cols)
    beta : float
        Spectral exponent: power ∝ 1 / k**beta (2 = rough, 3–4 = smooth, cloud-like).
    stretch : (sy, sx)
        Anisotropy: frequencies along rows/columns are multiplied by these before the power
        law, so ``sy > sx`` gives features elongated along x (wisps, crop rows).
    k_min : float
        Frequencies below this (in cycles per texture) are suppressed, avoiding one huge blob.

    Returns
    -------
    ndarray, shape ``shape``, float32
    """
    rows, cols = shape
    ky = (np.fft.fftfreq(rows) * (rows * stretch[0])).astype(np.float32)
    kx = (np.fft.rfftfreq(cols) * (cols * stretch[1])).astype(np.float32)
    k2 = ky[:, None] ** 2 + kx[None, :] ** 2
    amp = np.where(k2 >= k_min**2, np.maximum(k2, 1e-12) ** np.float32(-beta / 4.0), 0.0)
    amp = amp.astype(np.float32)
    re = rng.standard_normal(k2.shape, dtype=np.float32)
    im = rng.standard_normal(k2.shape, dtype=np.float32)
    out = np.fft.irfft2((re + 1j * im).astype(np.complex64) * amp, s=(rows, cols))
    out = out.astype(np.float32, copy=False)
    out -= out.mean()
    sd = out.std()
    return out / sd if sd > 0 else out


def fbm_1d(rng: np.random.Generator, n: int, beta: float, k_min: float = 1.0) -> np.ndarray:
    """Periodic 1-D power-law noise (zero mean, unit std), float64, length ``n``."""
    spec = np.fft.rfft(rng.standard_normal(n))
    k = np.fft.rfftfreq(n) * n
    amp = np.zeros_like(k)
    ok = k >= k_min
    amp[ok] = k[ok] ** (-beta / 2.0)
    out = np.fft.irfft(spec * amp, n=n)
    out -= out.mean()
    sd = out.std()
    return out / sd if sd > 0 else out


def smoothstep(edge0: float, edge1: float, x: np.ndarray) -> np.ndarray:
    """Hermite step from 0 at ``edge0`` to 1 at ``edge1`` (vectorised, dtype kept)."""
    t = np.clip((x - edge0) / (edge1 - edge0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def to_uniform(x: np.ndarray) -> np.ndarray:
    """Map unit-variance Gaussian-like noise to ~uniform [0, 1] with the normal CDF.

    Fractal noise is close to Gaussian, so thresholds on the result are area fractions
    (``to_uniform(n) > 1 - c`` covers about a fraction ``c``) without a full sort.
    """
    return ndtr(x).astype(np.float32)
