"""Scene and sensor configuration of the camera renderer (the scenario YAML's ``camera_scene:``).

Every key of the ``camera_scene:`` mapping is a field of :class:`SceneConfig`; all have defaults,
so an empty or missing section gives a plausible clear-day scene. Angles carry ``_deg`` (they are
an I/O edge); everything else is SI or dimensionless. Radiances are in *scene units*: the clear
sky at the horizon has radiance ≈ 1 and a white Lambertian surface under the sun ≈ 3; the sensor
turns them into electrons with ``quantum_e_per_s`` (electrons per second of exposure per unit
radiance at the image centre).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

__all__ = ["SceneConfig", "TERRAIN_TYPES"]

#: Accepted values of ``terrain_type`` (palettes live in :mod:`coopnav.sim.render.scene`).
TERRAIN_TYPES = ("vegetation", "fields", "forest", "arid")


@dataclass(frozen=True)
class SceneConfig:
    """Everything the renderer needs beyond the geometry: sky, terrain, optics and sensor.

    Sky and sun
        sun_azimuth_deg : float
            Sun azimuth from north, clockwise (deg, 0–360).
        sun_elevation_deg : float
            Sun elevation above the horizon (deg, −10…90; below 0 no direct sunlight).
        haze : float
            0 (crystal clear, ~40 km visibility) … 1 (hazy, ~2 km); sets the meteorological
            range used for aerial perspective and the strength of the glare around the sun.
    Clouds
        cloud_cover : float
            Fraction of the sky covered by the cloud layer, 0–1.
        cloud_height_m : float
            Height of the cloud layer above the ground, m (> 0).
        cloud_speed_mps, cloud_direction_deg : float
            Drift of the cloud pattern (m/s, direction it moves *towards*, deg from north).
        wisps : bool
            Whether low cloud wisps exist near the horizon band that can pass between the camera
            and the target (partial occlusion: visible fraction < 1).
        wisp_cover : float
            Fraction of the wisp band (elevation ±``wisp_band_deg``) covered by wisps, 0–1.
        wisp_band_deg : float
            Half-height of the band of elevations where wisps live, deg (> 0).
        wisp_range_m : float
            Distance of the wisps from the camera, m: targets farther than this are behind them.
        wisp_drift_deg_s : float
            Angular drift of the wisp pattern in azimuth, deg/s.
    Terrain
        terrain_type : str
            One of ``TERRAIN_TYPES``.
        terrain_brightness : float
            Multiplier of the terrain albedo palette (> 0; 1 = nominal).
        terrain_height_m : float or None
            Ellipsoidal height of the ground plane, m; ``None`` puts it at the NED origin's height.
        mountains : bool
            Draw a distant mountain ridge (silhouette against the sky, hazed).
        mountain_height_m, mountain_distance_m : float
            Typical ridge height above the ground and its distance, m.
        tree_line : bool
            Draw a ragged tree line at ``tree_distance_m`` (trees ``tree_height_m`` tall).
        tree_distance_m, tree_height_m : float
    Auto-exposure
        ae_target_dn : float
            Mean grey level the controller aims for (DN, 10–245).
        ae_gain : float
            Fraction of the log-exposure error corrected per step (0 < g ≤ 1).
        ae_delay_frames : int
            Frames between the measurement and the exposure change taking effect (≥ 0).
        ae_deadband : float
            Relative error below which the controller does not react (0–0.5).
        ae_center_weight : float
            0 = plain mean metering, 1 = strongly centre-weighted.
        exposure_init_s, exposure_min_s, exposure_max_s : float
            Initial integration time and its limits, s.
    Sensor and optics
        quantum_e_per_s : float
            Electrons per second of integration per unit scene radiance (image centre).
        full_well_e : float
            Full-well capacity, e−.
        read_noise_e : float
            Read noise, e− rms.
        gain_dn_per_e : float or None
            Conversion gain, DN/e−; ``None`` maps the full well onto 255 DN.
        black_level_dn : float
            Offset added before quantisation, DN.
        prnu : float
            Pixel response non-uniformity (relative rms, fixed per renderer).
        dsnu_dn : float
            Dark-signal non-uniformity (DN rms, fixed per renderer).
        vignetting : float
            Relative brightness loss in the image corners, 0–0.9.
        psf_sigma_px : float
            Gaussian optical blur of the target, px (0 = none).
        colour : bool
            RGB output (H, W, 3) instead of grey (H, W).
    Rendering
        supersample : int
            Supersampling factor of the target ROI (2–8).
        background_scale : int
            The background is computed at 1/``background_scale`` resolution (1–4) and
            bilinearly upsampled; its content is smooth, the target is rendered at full detail.
    """

    sun_azimuth_deg: float = 135.0
    sun_elevation_deg: float = 35.0
    haze: float = 0.3
    cloud_cover: float = 0.35
    cloud_height_m: float = 1500.0
    cloud_speed_mps: float = 6.0
    cloud_direction_deg: float = 60.0
    wisps: bool = True
    wisp_cover: float = 0.08
    wisp_band_deg: float = 6.0
    wisp_range_m: float = 40.0
    wisp_drift_deg_s: float = 0.15
    terrain_type: str = "vegetation"
    terrain_brightness: float = 1.0
    terrain_height_m: float | None = None
    mountains: bool = True
    mountain_height_m: float = 220.0
    mountain_distance_m: float = 6000.0
    tree_line: bool = True
    tree_distance_m: float = 700.0
    tree_height_m: float = 22.0
    ae_target_dn: float = 110.0
    ae_gain: float = 0.6
    ae_delay_frames: int = 1
    ae_deadband: float = 0.08
    ae_center_weight: float = 0.6
    exposure_init_s: float = 0.004
    exposure_min_s: float = 2.0e-5
    exposure_max_s: float = 0.03
    quantum_e_per_s: float = 1.2e6
    full_well_e: float = 10000.0
    read_noise_e: float = 12.0
    gain_dn_per_e: float | None = None
    black_level_dn: float = 2.0
    prnu: float = 0.006
    dsnu_dn: float = 0.4
    vignetting: float = 0.35
    psf_sigma_px: float = 0.45
    colour: bool = False
    supersample: int = 4
    background_scale: int = 2

    def __post_init__(self) -> None:
        for f in fields(self):
            val = getattr(self, f.name)
            if f.name in _BOOL_KEYS:
                if not isinstance(val, bool):
                    raise ValueError(f"camera_scene.{f.name}: expected true/false, got {val!r}")
                continue
            if f.name == "terrain_type":
                if val not in TERRAIN_TYPES:
                    raise ValueError(
                        f"camera_scene.terrain_type: {val!r} is not one of {TERRAIN_TYPES}"
                    )
                continue
            if val is None and f.name in _OPTIONAL_KEYS:
                continue
            if isinstance(val, bool) or not isinstance(val, (int, float)):
                raise ValueError(f"camera_scene.{f.name}: expected a number, got {val!r}")
            if not math.isfinite(val):
                raise ValueError(f"camera_scene.{f.name}: {val!r} is not finite")
            if f.name in _INT_KEYS:
                if int(val) != val:
                    raise ValueError(f"camera_scene.{f.name}: expected an integer, got {val!r}")
                object.__setattr__(self, f.name, int(val))
            else:
                object.__setattr__(self, f.name, float(val))
            lo, hi, lo_open = _RANGES.get(f.name, (None, None, False))
            v = getattr(self, f.name)
            if lo is not None and (v < lo or (lo_open and v == lo)):
                raise ValueError(
                    f"camera_scene.{f.name}: {v!r} must be {'>' if lo_open else '>='} {lo}"
                )
            if hi is not None and v > hi:
                raise ValueError(f"camera_scene.{f.name}: {v!r} must be <= {hi}")
        if not self.exposure_min_s <= self.exposure_init_s <= self.exposure_max_s:
            raise ValueError(
                "camera_scene.exposure_init_s: must lie within "
                f"[exposure_min_s, exposure_max_s] = [{self.exposure_min_s}, {self.exposure_max_s}]"
            )

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_mapping(cls, data: Mapping[str, Any] | None, source: str = "camera_scene") -> SceneConfig:
        """Build from the scenario's ``camera_scene:`` mapping (``None`` → all defaults).

        Parameters
        ----------
        data : mapping or None
            Keys are field names of this class; unknown keys are an error (typos must not be
            silently ignored).
        source : str
            Where the mapping came from (file name), prefixed to error messages.

        Raises
        ------
        ValueError
            Unknown key or bad value, naming ``source`` and the key.
        """
        if data is None:
            return cls()
        if not isinstance(data, Mapping):
            raise ValueError(f"{source}: camera_scene must be a mapping, got {type(data).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"{source}: unknown camera_scene key(s) {unknown}")
        try:
            return cls(**dict(data))
        except ValueError as exc:
            raise ValueError(f"{source}: {exc}") from None

    # ------------------------------------------------------------------ derived values
    @property
    def gain(self) -> float:
        """Conversion gain actually used, DN/e−."""
        return 255.0 / self.full_well_e if self.gain_dn_per_e is None else self.gain_dn_per_e

    @property
    def visibility_m(self) -> float:
        """Meteorological range used for aerial perspective, m (from ``haze``)."""
        return 2000.0 + 38000.0 * (1.0 - self.haze) ** 2

    @property
    def n_channels(self) -> int:
        """1 for grey, 3 for colour."""
        return 3 if self.colour else 1


_BOOL_KEYS = frozenset({"wisps", "mountains", "tree_line", "colour"})
_INT_KEYS = frozenset({"ae_delay_frames", "supersample", "background_scale"})
_OPTIONAL_KEYS = frozenset({"terrain_height_m", "gain_dn_per_e"})
# name -> (min, max, min is exclusive)
_RANGES: dict[str, tuple[float | None, float | None, bool]] = {
    "sun_azimuth_deg": (0.0, 360.0, False),
    "sun_elevation_deg": (-10.0, 90.0, False),
    "haze": (0.0, 1.0, False),
    "cloud_cover": (0.0, 1.0, False),
    "cloud_height_m": (0.0, 20000.0, True),
    "cloud_speed_mps": (0.0, 100.0, False),
    "cloud_direction_deg": (-360.0, 360.0, False),
    "wisp_cover": (0.0, 1.0, False),
    "wisp_band_deg": (0.0, 45.0, True),
    "wisp_range_m": (0.0, None, True),
    "wisp_drift_deg_s": (-10.0, 10.0, False),
    "terrain_brightness": (0.0, 5.0, True),
    "terrain_height_m": (-500.0, 9000.0, False),
    "mountain_height_m": (0.0, 5000.0, True),
    "mountain_distance_m": (500.0, 100000.0, False),
    "tree_distance_m": (20.0, 20000.0, False),
    "tree_height_m": (0.0, 100.0, True),
    "ae_target_dn": (10.0, 245.0, False),
    "ae_gain": (0.0, 1.0, True),
    "ae_delay_frames": (0, 30, False),
    "ae_deadband": (0.0, 0.5, False),
    "ae_center_weight": (0.0, 1.0, False),
    "exposure_init_s": (0.0, 1.0, True),
    "exposure_min_s": (0.0, 1.0, True),
    "exposure_max_s": (0.0, 1.0, True),
    "quantum_e_per_s": (0.0, None, True),
    "full_well_e": (100.0, 1e7, False),
    "read_noise_e": (0.0, 1000.0, False),
    "gain_dn_per_e": (0.0, 100.0, True),
    "black_level_dn": (0.0, 64.0, False),
    "prnu": (0.0, 0.2, False),
    "dsnu_dn": (0.0, 20.0, False),
    "vignetting": (0.0, 0.9, False),
    "psf_sigma_px": (0.0, 5.0, False),
    "supersample": (2, 8, False),
    "background_scale": (1, 4, False),
}
