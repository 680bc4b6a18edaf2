"""Sky-visibility masks: an elevation cut-off and an urban canyon.

A mask answers, for a receiver at NED position ``p_n`` (flight origin frame, m) and a satellite
at azimuth ``az`` (rad, from north towards east), the *blocking elevation* below which the
satellite is not tracked. It is a frozen value object, evaluated per epoch or for a whole flight
at once: ``p_n`` has shape ``(..., 3)`` and ``azimuth`` shape ``(..., S)`` (the leading axes
broadcast; ``p_n`` of shape (3,) with azimuth (S,) is one epoch).

The masks take the satellite azimuth in the receiver's local NED frame and the position in the
flight's NED frame; over a flight of a few km the two frames differ by less than 0.05 deg.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ElevationMask", "CanyonMask", "VisibilityMask"]


def _check_mask_deg(value: float) -> None:
    if not np.isfinite(value) or not 0.0 <= value < 90.0:
        raise ValueError(f"elevation_mask_deg: {value} outside [0, 90) deg")


@dataclass(frozen=True)
class ElevationMask:
    """Open sky above an elevation cut-off.

    Parameters
    ----------
    elevation_mask_deg : float
        Cut-off elevation, deg (default 10, a usual receiver setting).
    """

    elevation_mask_deg: float = 10.0

    def __post_init__(self) -> None:
        _check_mask_deg(self.elevation_mask_deg)

    def obstruction_elevation(self, azimuth: np.ndarray, p_n: np.ndarray) -> np.ndarray:
        """Elevation of physical obstacles (none: the horizon), rad, shape of ``azimuth``."""
        az = np.asarray(azimuth, float)
        shape = np.broadcast_shapes(az.shape, np.shape(p_n)[:-1] + (1,))
        return np.zeros(shape)

    def blocking_elevation(self, azimuth: np.ndarray, p_n: np.ndarray) -> np.ndarray:
        """Lowest tracked elevation, rad: max(obstruction, cut-off)."""
        return np.maximum(self.obstruction_elevation(azimuth, p_n),
                          np.radians(self.elevation_mask_deg))

    def visible(self, elevation: np.ndarray, azimuth: np.ndarray, p_n: np.ndarray) -> np.ndarray:
        """Boolean visibility of satellites at (elevation, azimuth), rad."""
        return np.asarray(elevation) > self.blocking_elevation(azimuth, p_n)


@dataclass(frozen=True)
class CanyonMask:
    """A straight urban canyon: two parallel walls of equal height on flat ground.

    The street (width ``width_m``) runs along the azimuth ``axis_azimuth_deg`` with its
    centreline through the NED origin; the ground is at the origin's height, the walls rise
    ``wall_height_m`` above it and extend indefinitely along the axis and away from the street.
    For a receiver at ``p_n`` with height above ground ``h = -p_n[2]`` and signed cross-track
    offset ``s`` (positive to the right of the axis direction), a ray of azimuth ``az`` meets
    the wall on the side of ``sign(sin(az - axis))`` after the horizontal distance
    ``d_side / |sin(az - axis)|``, ``d_side = width/2 - s`` (right) or ``width/2 + s`` (left),
    so it is blocked below ``atan((H - h) / (d_side / |sin(az - axis)|))``. A receiver at or
    above the walls (``h >= H``) sees the full sky (down to the cut-off). A receiver below
    roof level outside the street (``|s| > width/2``) is treated as touching the wall on that
    side (``d_side = 0``: blocked up to 90 deg there).

    Parameters
    ----------
    width_m : float
        Street width, m (> 0).
    wall_height_m : float
        Wall height above the ground, m (> 0).
    axis_azimuth_deg : float
        Azimuth of the street axis, deg from north.
    elevation_mask_deg : float
        Receiver cut-off applied on top of the walls, deg.
    """

    width_m: float
    wall_height_m: float
    axis_azimuth_deg: float = 0.0
    elevation_mask_deg: float = 10.0

    def __post_init__(self) -> None:
        if not np.isfinite(self.width_m) or self.width_m <= 0.0:
            raise ValueError(f"width_m: {self.width_m} must be a positive width in m")
        if not np.isfinite(self.wall_height_m) or self.wall_height_m <= 0.0:
            raise ValueError(f"wall_height_m: {self.wall_height_m} must be positive, m")
        if not np.isfinite(self.axis_azimuth_deg):
            raise ValueError(f"axis_azimuth_deg: {self.axis_azimuth_deg} is not finite")
        _check_mask_deg(self.elevation_mask_deg)

    def obstruction_elevation(self, azimuth: np.ndarray, p_n: np.ndarray) -> np.ndarray:
        """Elevation of the wall top seen in each azimuth, rad (0 where nothing blocks)."""
        az = np.asarray(azimuth, float)
        p = np.asarray(p_n, float)[..., None, :]
        axis = np.radians(self.axis_azimuth_deg)
        s = -p[..., 0] * np.sin(axis) + p[..., 1] * np.cos(axis)
        above = self.wall_height_m - (-p[..., 2])  # wall top above the antenna, m
        sin_rel = np.sin(az - axis)
        half = 0.5 * self.width_m
        d_side = np.maximum(np.where(sin_rel > 0.0, half - s, half + s), 0.0)
        # atan(above / (d / |sin|)) written as atan2 so that rays along the axis (sin = 0)
        # and a receiver against a wall (d = 0) need no special case.
        el = np.arctan2(np.maximum(above, 0.0) * np.abs(sin_rel), d_side)
        return np.where(above > 0.0, el, 0.0)

    def blocking_elevation(self, azimuth: np.ndarray, p_n: np.ndarray) -> np.ndarray:
        """Lowest tracked elevation, rad: max(wall, cut-off)."""
        return np.maximum(self.obstruction_elevation(azimuth, p_n),
                          np.radians(self.elevation_mask_deg))

    def visible(self, elevation: np.ndarray, azimuth: np.ndarray, p_n: np.ndarray) -> np.ndarray:
        """Boolean visibility of satellites at (elevation, azimuth), rad."""
        return np.asarray(elevation) > self.blocking_elevation(azimuth, p_n)


VisibilityMask = ElevationMask | CanyonMask
