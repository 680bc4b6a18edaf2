"""Pinhole camera with radial-tangential (Brown–Conrady, OpenCV/Kalibr ``radtan``) distortion.

Frames and units: the camera frame ``c`` has x right, y down, z along the boresight (OpenCV).
Pixels: ``u`` right, ``v`` down, origin at the centre of the top-left pixel (OpenCV's
convention, so ``cv2.undistortPoints`` agrees with :meth:`PinholeCamera.unproject`).

This module reads no files: ``coopnav`` builds a :class:`PinholeCamera` from a dataset's
``cam0/sensor.yaml`` (EuRoC/Kalibr keys ``intrinsics: [fu, fv, cu, cv]``,
``distortion_coefficients: [k1, k2, p1, p2]``, ``resolution: [width, height]``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

__all__ = ["PinholeCamera"]


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsic model of one camera.

    Parameters
    ----------
    width, height : int
        Image size, px.
    fu, fv : float
        Focal lengths, px.
    cu, cv : float
        Principal point, px.
    dist : tuple of 4 floats
        Radial-tangential coefficients ``(k1, k2, p1, p2)`` (dimensionless).
    """

    width: int
    height: int
    fu: float
    fv: float
    cu: float
    cv: float
    dist: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    _K: np.ndarray = field(init=False, repr=False, compare=False)
    _D: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # int() alone would raise OverflowError for inf and silently truncate 752.5.
        for name in ("width", "height"):
            val = getattr(self, name)
            if not (np.isfinite(val) and float(val) == int(val) and int(val) > 0):
                raise ValueError(f"camera {name}: {val} must be a positive whole number of px")
        for name in ("fu", "fv"):
            val = getattr(self, name)
            if not np.isfinite(val) or val <= 0:
                raise ValueError(f"camera {name}: {val} must be a positive focal length in px")
        for name, size in (("cu", self.width), ("cv", self.height)):
            val = getattr(self, name)
            if not np.isfinite(val):
                raise ValueError(f"camera {name}: not finite")
            # A principal point outside the image is a calibration mistake (pixels vs. normalised
            # units, or swapped axes), not an optical design.
            if not -0.5 <= val <= float(size) - 0.5:
                raise ValueError(f"camera {name}: {val} px lies outside the image (0 … {size})")
        d = tuple(float(x) for x in self.dist)
        if len(d) != 4 or not all(np.isfinite(d)):
            raise ValueError(f"camera distortion: expected 4 finite radtan coefficients, got {self.dist}")
        object.__setattr__(self, "dist", d)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        K = np.array([[self.fu, 0.0, self.cu], [0.0, self.fv, self.cv], [0.0, 0.0, 1.0]])
        object.__setattr__(self, "_K", K)
        object.__setattr__(self, "_D", np.array(d))

    # ------------------------------------------------------------------ basic properties
    @property
    def K(self) -> np.ndarray:
        """Calibration matrix, shape (3, 3) (a copy)."""
        return self._K.copy()

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` in px."""
        return self.width, self.height

    def scaled(self, factor: float) -> PinholeCamera:
        """The same camera at ``factor`` × the resolution (used to render supersampled frames).

        The pixel-centre convention is kept: a pixel centre at ``u`` maps to
        ``(u + 0.5) * factor - 0.5``.
        """
        return PinholeCamera(
            width=int(round(self.width * factor)),
            height=int(round(self.height * factor)),
            fu=self.fu * factor,
            fv=self.fv * factor,
            cu=(self.cu + 0.5) * factor - 0.5,
            cv=(self.cv + 0.5) * factor - 0.5,
            dist=self.dist,
        )

    # ------------------------------------------------------------------ distortion
    def _distort_one(self, x: float, y: float, jacobian: bool = False) -> tuple[float, ...]:
        """:meth:`distort` of one point on Python floats.

        Returns ``(xd, yd)``, or ``(xd, yd, J00, J01, J10, J11)`` with ``jacobian``. Every
        expression is written exactly as in the array form of :meth:`distort` (numpy's
        elementwise operations round like Python's), so both give identical bits.
        """
        k1, k2, p1, p2 = self.dist
        r2 = x * x + y * y
        radial = 1.0 + k1 * r2 + k2 * r2 * r2
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        if not jacobian:
            return xd, yd
        dradial = k1 + 2.0 * k2 * r2  # d radial / d r2
        return (
            xd,
            yd,
            radial + x * dradial * 2.0 * x + 2.0 * p1 * y + 6.0 * p2 * x,
            x * dradial * 2.0 * y + 2.0 * p1 * x + 2.0 * p2 * y,
            y * dradial * 2.0 * x + 2.0 * p1 * x + 2.0 * p2 * y,
            radial + y * dradial * 2.0 * y + 6.0 * p1 * y + 2.0 * p2 * x,
        )

    def distort(self, xy: np.ndarray, jacobian: bool = False):
        """Apply radial-tangential distortion to normalised coordinates.

        Parameters
        ----------
        xy : array_like, shape (..., 2)
            Undistorted normalised coordinates ``(x/z, y/z)``.
        jacobian : bool
            Also return ``d xy_d / d xy``.

        Returns
        -------
        xy_d : ndarray, shape (..., 2)
        J : ndarray, shape (..., 2, 2), only if ``jacobian``
        """
        xy = np.asarray(xy, dtype=float)
        if xy.shape == (2,):
            # One point (every tracked frame): Python floats, for which numpy's per-call
            # overhead exceeds the arithmetic. The same expressions in the same order, so the
            # same IEEE results as the array form below.
            d = self._distort_one(*xy.tolist(), jacobian)
            if not jacobian:
                return np.array(d)
            xd, yd, j00, j01, j10, j11 = d
            return np.array([xd, yd]), np.array([[j00, j01], [j10, j11]])
        k1, k2, p1, p2 = self.dist
        x, y = xy[..., 0], xy[..., 1]
        r2 = x * x + y * y
        radial = 1.0 + k1 * r2 + k2 * r2 * r2
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        out = np.stack([xd, yd], axis=-1)
        if not jacobian:
            return out
        dradial = k1 + 2.0 * k2 * r2  # d radial / d r2
        J = np.empty(xy.shape[:-1] + (2, 2))
        J[..., 0, 0] = radial + x * dradial * 2.0 * x + 2.0 * p1 * y + 6.0 * p2 * x
        J[..., 0, 1] = x * dradial * 2.0 * y + 2.0 * p1 * x + 2.0 * p2 * y
        J[..., 1, 0] = y * dradial * 2.0 * x + 2.0 * p1 * x + 2.0 * p2 * y
        J[..., 1, 1] = radial + y * dradial * 2.0 * y + 6.0 * p1 * y + 2.0 * p2 * x
        return out, J

    # ------------------------------------------------------------------ projection
    def project(self, p_c: np.ndarray, jacobian: bool = False):
        """Project camera-frame points (or directions) to distorted pixels.

        Parameters
        ----------
        p_c : array_like, shape (..., 3)
            Points or LOS vectors in the camera frame; only the direction matters. Points with
            ``z <= 0`` (behind the camera) give NaN pixels.
        jacobian : bool
            Also return ``d uv / d p_c``.

        Returns
        -------
        uv : ndarray, shape (..., 2)
            Pixel coordinates, px.
        J : ndarray, shape (..., 2, 3), only if ``jacobian``
        """
        p_c = np.asarray(p_c, dtype=float)
        if p_c.shape == (3,) and not jacobian:
            # One point (the prediction of every tracked frame): scalar arithmetic, the same
            # operations as the array form, so the same bits.
            x, y, z = p_c.tolist()
            if z > 0:
                xd, yd = self._distort_one(x / z, y / z)
            else:  # behind the camera (or NaN): NaN pixels, as np.where(z > 0, z, nan) gives
                xd = yd = math.nan
            return np.array([self.fu * xd + self.cu, self.fv * yd + self.cv])
        z = p_c[..., 2]
        with np.errstate(invalid="ignore", divide="ignore"):
            zs = np.where(z > 0, z, np.nan)
            xy = p_c[..., :2] / zs[..., None]
        if jacobian:
            xy_d, Jd = self.distort(xy, jacobian=True)
        else:
            xy_d = self.distort(xy)
        uv = np.empty_like(xy_d)
        uv[..., 0] = self.fu * xy_d[..., 0] + self.cu
        uv[..., 1] = self.fv * xy_d[..., 1] + self.cv
        if not jacobian:
            return uv
        # d xy / d p_c
        Jn = np.zeros(p_c.shape[:-1] + (2, 3))
        inv_z = 1.0 / zs
        Jn[..., 0, 0] = inv_z
        Jn[..., 1, 1] = inv_z
        Jn[..., 0, 2] = -xy[..., 0] * inv_z
        Jn[..., 1, 2] = -xy[..., 1] * inv_z
        F = np.array([[self.fu, 0.0], [0.0, self.fv]])
        return uv, F @ Jd @ Jn

    def undistort_normalized(self, uv: np.ndarray) -> np.ndarray:
        """Pixels → undistorted normalised coordinates ``(x/z, y/z)`` (``cv2.undistortPoints``).

        Parameters
        ----------
        uv : array_like, shape (..., 2)

        Returns
        -------
        ndarray, shape (..., 2)
        """
        uv = np.asarray(uv, dtype=float)
        if uv.shape == (2,):
            return np.array(self._undistort_one(uv))
        flat = uv.reshape(-1, 1, 2)
        if flat.shape[0] == 0:
            return uv.copy()
        xy_d = (flat[:, 0, :] - [self.cu, self.cv]) / [self.fu, self.fv]
        if not np.any(self._D):
            return xy_d.reshape(uv.shape)
        # OpenCV's fixed-point iteration gives the start; a few Newton steps on our own
        # distortion model make unproject() the exact inverse of project() (to ~1e-12).
        xy = cv2.undistortPoints(flat, self._K, self._D)[:, 0, :].astype(float)
        for _ in range(3):
            f, J = self.distort(xy, jacobian=True)
            xy = xy - np.linalg.solve(J, (f - xy_d)[..., None])[..., 0]
        return xy.reshape(uv.shape)

    def _undistort_one(self, uv: np.ndarray) -> tuple[float, float]:
        """:meth:`undistort_normalized` of one pixel, ``uv`` of shape (2,), as two floats.

        The distortion model and the residuals are evaluated on Python floats; OpenCV's start
        and the 2×2 Newton solves are the very calls of the array form, on arrays of the same
        shapes, so the result is bit-identical to it.
        """
        u, v = uv.tolist()
        xd, yd = (u - self.cu) / self.fu, (v - self.cv) / self.fv
        if not any(self.dist):
            return xd, yd
        x, y = cv2.undistortPoints(uv.reshape(1, 1, 2), self._K, self._D).reshape(2).tolist()
        for _ in range(3):
            fx, fy, j00, j01, j10, j11 = self._distort_one(x, y, jacobian=True)
            step = np.linalg.solve(np.array([[[j00, j01], [j10, j11]]]),
                                   np.array([[[fx - xd], [fy - yd]]]))
            sx, sy = step.reshape(2).tolist()
            x, y = x - sx, y - sy
        return x, y

    def unproject(self, uv: np.ndarray, jacobian: bool = False):
        """Pixels → unit line-of-sight vectors in the camera frame.

        Parameters
        ----------
        uv : array_like, shape (..., 2)
            Distorted pixel coordinates, px.
        jacobian : bool
            Also return ``d los_c / d uv`` (from the inverse of the projection Jacobian).

        Returns
        -------
        los_c : ndarray, shape (..., 3)
            Unit vectors, ``z > 0``.
        J : ndarray, shape (..., 3, 2), only if ``jacobian``
        """
        uv = np.asarray(uv, dtype=float)
        if uv.shape == (2,):
            return self._unproject_one(uv, jacobian)
        xy = self.undistort_normalized(uv)
        ray = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)
        norm = np.linalg.norm(ray, axis=-1, keepdims=True)
        los = ray / norm
        if not jacobian:
            return los
        # d los / d xy (normalisation of (x, y, 1)), then d xy / d xy_d = inv(d xy_d / d xy).
        _, Jd = self.distort(xy, jacobian=True)
        Jd_inv = np.linalg.inv(Jd)
        F_inv = np.array([[1.0 / self.fu, 0.0], [0.0, 1.0 / self.fv]])
        eye = np.eye(3)
        Jl = (eye - los[..., :, None] * los[..., None, :]) / norm[..., None]  # d los / d ray
        Jl = Jl[..., :, :2]  # ray depends on xy only through its first two entries
        return los, Jl @ Jd_inv @ F_inv

    def _unproject_one(self, uv: np.ndarray, jacobian: bool):
        """:meth:`unproject` of one pixel (shape (2,)): scalar arithmetic where the array
        form is elementwise, the same numpy calls where it multiplies matrices (their BLAS
        kernels round differently from Python), hence bit-identical results."""
        x, y = self._undistort_one(uv)
        n = math.sqrt(x * x + y * y + 1.0)  # np.linalg.norm of (x, y, 1): the same sum order
        lx, ly, lz = x / n, y / n, 1.0 / n
        los = np.array([lx, ly, lz])
        if not jacobian:
            return los
        _, _, j00, j01, j10, j11 = self._distort_one(x, y, jacobian=True)
        Jd_inv = np.linalg.inv(np.array([[j00, j01], [j10, j11]]))
        F_inv = np.array([[1.0 / self.fu, 0.0], [0.0, 1.0 / self.fv]])
        Jl = np.array([[(1.0 - lx * lx) / n, (0.0 - lx * ly) / n, (0.0 - lx * lz) / n],
                       [(0.0 - ly * lx) / n, (1.0 - ly * ly) / n, (0.0 - ly * lz) / n],
                       [(0.0 - lz * lx) / n, (0.0 - lz * ly) / n, (1.0 - lz * lz) / n]])
        return los, Jl[:, :2] @ Jd_inv @ F_inv

    def los_covariance(self, uv: np.ndarray, cov_uv: np.ndarray) -> np.ndarray:
        """Map a pixel covariance to the covariance of the unit LOS (rank 2).

        Parameters
        ----------
        uv : array_like, shape (2,) or (N, 2)
        cov_uv : array_like, shape (2, 2) or (N, 2, 2), px²

        Returns
        -------
        ndarray, shape (3, 3) or (N, 3, 3), dimensionless (rad² in the tangent plane)
        """
        _, J = self.unproject(uv, jacobian=True)
        return J @ np.asarray(cov_uv, dtype=float) @ np.swapaxes(J, -1, -2)

    def in_image(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Whether pixels lie inside the image, at least ``margin`` px from the border.

        Parameters
        ----------
        uv : array_like, shape (..., 2)

        Returns
        -------
        ndarray of bool, shape (...)
        """
        uv = np.asarray(uv, dtype=float)
        if uv.shape == (2,) and isinstance(margin, (int, float)):
            # One pixel (twice per tracked frame): Python comparisons (False for NaN, as
            # numpy's), returned as numpy's 0-d result type.
            u, v = uv.tolist()
            return np.bool_(
                (u >= -0.5 + margin)
                & (u <= self.width - 0.5 - margin)
                & (v >= -0.5 + margin)
                & (v <= self.height - 0.5 - margin)
            )
        with np.errstate(invalid="ignore"):
            return (
                (uv[..., 0] >= -0.5 + margin)
                & (uv[..., 0] <= self.width - 0.5 - margin)
                & (uv[..., 1] >= -0.5 + margin)
                & (uv[..., 1] <= self.height - 0.5 - margin)
            )
