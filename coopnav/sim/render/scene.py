"""The world behind the target: sky, sun, clouds, terrain, tree line, mountains and low wisps.

Everything is a function of the *ray direction in NED* (plus the camera position for the ground
and the cloud layer, and time for drifting clouds), so the background follows the camera's true
attitude exactly: the horizon moves with pitch and tilts with roll, the sun enters and leaves the
view, the ground slides underneath.

Model (radiance in scene units, DESIGN-free decisions documented here):

- **Sky**: a gradient from a bright hazy horizon to a darker zenith, plus the sun: a disc
  (0.27° radius, far above saturation), an aureole (Gaussian in angle, ~1.5°) and a broad
  forward-scattering lobe (~8°), both stronger with haze.
- **Clouds**: a flat layer ``cloud_height_m`` above the ground textured by tileable fractal
  noise, thresholded to ``cloud_cover``; distance-faded into the horizon haze; the pattern drifts
  with the wind. When the sun is behind a cloud the direct sunlight on the ground and the target
  drops (global cloud shadow).
- **Terrain**: a ground plane textured with fields (crop rows), forest patches and fine
  vegetation noise; two tiles (0.5 m and 4 m per texel) and pre-filtered copies form a mip
  chain read through one atlas, the level chosen per pixel by its ground footprint (grazing
  distant ground is filtered, not aliased); a tree line of rounded crowns at
  ``tree_distance_m``; a distant ridge. Ray/terrain hits are ordered by distance; the skyline
  is antialiased analytically (signed distance to it over its local slope). Aerial
  perspective blends every terrain radiance towards the horizon air light with the
  transmission ``exp(-d / visibility)``.
- **Resolution**: the smooth parts (sky, sun, clouds, wisps) are evaluated on a 1/4-resolution
  ray grid, the terrain on a 1/2-resolution grid (only rays near or below the skyline), and
  both are upsampled bilinearly; the target is rendered separately at full detail.
- **Wisps**: semi-transparent, horizontally stretched cloud wisps in a band of elevations around
  the horizon, at a fixed distance ``wisp_range_m`` from the camera, drifting in azimuth; a target
  farther away than the wisps is partly hidden by them.

All textures are built once from the renderer's generator, so a scene is reproducible.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from coopnav.sim.render.config import SceneConfig
from coopnav.sim.render.textures import fbm, fbm_1d, smoothstep, to_uniform

__all__ = ["Scene", "BackgroundLayers", "LUMA"]

LUMA = np.array([0.2126, 0.7152, 0.0722])

_N_AZ = 4096  # azimuth bins of the skyline tables and panorama textures (0.088° each)
_PANO_ROWS = 512
_PANO_TAN = (-0.20, 0.25)  # tan(elevation) range covered by the panorama texture
_CLOUD_TEXEL_M = 40.0
_GROUND_NEAR_M = 0.5
_GROUND_FAR_M = 4.0
_SUN_DISC_RAD = np.radians(0.27)
# Ground mip nodes: log2(footprint / near texel) at which each texture level is used alone.
_MIP_NODES = (0.5, 2.0, 3.0, 5.0, 8.0)

# RGB albedo palettes per terrain type: (open-land colours, probabilities, forest, forest fraction)
_PALETTES = {
    "vegetation": (
        [[0.07, 0.11, 0.045], [0.13, 0.14, 0.075], [0.15, 0.115, 0.08], [0.18, 0.165, 0.10],
         [0.10, 0.14, 0.06], [0.20, 0.195, 0.19]],
        [0.30, 0.2, 0.12, 0.13, 0.2, 0.05], [0.04, 0.065, 0.035], 0.30,
    ),
    "fields": (
        [[0.15, 0.16, 0.085], [0.17, 0.13, 0.085], [0.22, 0.20, 0.11], [0.09, 0.13, 0.05],
         [0.26, 0.23, 0.14]],
        [0.28, 0.2, 0.2, 0.22, 0.1], [0.04, 0.065, 0.035], 0.10,
    ),
    "forest": (
        [[0.07, 0.11, 0.045], [0.10, 0.13, 0.06]],
        [0.6, 0.4], [0.03, 0.055, 0.028], 0.75,
    ),
    "arid": (
        [[0.30, 0.25, 0.18], [0.25, 0.20, 0.15], [0.34, 0.30, 0.22], [0.20, 0.17, 0.12]],
        [0.35, 0.3, 0.2, 0.15], [0.12, 0.11, 0.07], 0.12,
    ),
}


@dataclass(frozen=True)
class BackgroundLayers:
    """Background on the sharp (reduced-resolution) pixel grid.

    Attributes
    ----------
    radiance : ndarray, shape (h, w, C), float32
        Final background radiance (wisps included).
    terrain : ndarray, shape (h, w), float32
        Coverage of the pixel by the ground, the tree line or the mountains (0–1; fractional
        on the antialiased skyline).
    cloud : ndarray, shape (h, w), float32
        Opacity of clouds and wisps along the ray (0 = clear).
    wisp_alpha : ndarray, shape (h, w), float32
        Opacity of the low wisps alone (they are in front of far targets).
    wisp_radiance_pm : ndarray, shape (h, w, C), float32
        The wisps' own premultiplied radiance (alpha × radiance).
    """

    radiance: np.ndarray
    terrain: np.ndarray
    cloud: np.ndarray
    wisp_alpha: np.ndarray
    wisp_radiance_pm: np.ndarray


def _upsample_periodic(tex: np.ndarray, size: int) -> np.ndarray:
    """Bilinear upsampling of a periodic square texture to ``size`` × ``size`` (stays periodic)."""
    q = tex.shape[0]
    f = size / q
    coords = ((np.arange(size) + 0.5) / f - 0.5).astype(np.float32)
    mx, my = np.meshgrid(coords, coords)
    out = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    return out


def _coverage(u: np.ndarray, fraction: float, soft: float) -> np.ndarray:
    """Soft mask covering ``fraction`` of a ~uniform field ``u``: 0 → empty, 1 → full.

    The threshold moves from above 1 to below 0 as the fraction goes from 0 to 1, so both
    ends are exact, with a smooth edge of width ``2 soft`` in ``u``.
    """
    thr = (1.0 - fraction) * (1.0 + 2.0 * soft) - soft
    return smoothstep(thr - soft, thr + soft, u).astype(np.float32)


def _tree_crowns(rng: np.random.Generator, dist_m: np.ndarray, height_m: float) -> np.ndarray:
    """Height profile (m) over azimuth of a row of rounded tree crowns seen at ``dist_m``.

    Crowns 4–10 m wide, spaced by ~0.6 of their width, 60–130 % of ``height_m`` tall, with
    elliptic tops; the profile is the maximum over the crowns (periodic in azimuth).
    """
    bins_per_rad = _N_AZ / (2 * np.pi)
    prof = np.zeros(_N_AZ)
    x = 0.0
    while x < _N_AZ:
        i = int(x) % _N_AZ
        width_m = rng.uniform(4.0, 10.0)
        r = max(0.5 * width_m / dist_m[i] * bins_per_rad, 1.0)
        top = height_m * rng.uniform(0.6, 1.3)
        trunk = 0.35 * top  # crowns sit on trunks: their lower part is hidden by neighbours
        k = np.arange(int(np.floor(x - r)), int(np.ceil(x + r)) + 1)
        z = np.clip(1.0 - ((k - x) / r) ** 2, 0.0, None)
        h = trunk + (top - trunk) * np.sqrt(z)
        kk = k % _N_AZ
        prof[kk] = np.maximum(prof[kk], np.where(z > 0, h, 0.0))
        x += r * rng.uniform(0.9, 1.5)
    return prof


def _blur_periodic(tex: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur of a periodic texture (wrap-around padding)."""
    p = int(np.ceil(4 * sigma))
    pad = np.pad(tex, ((p, p), (p, p), (0, 0)), mode="wrap")
    out = cv2.GaussianBlur(pad, (0, 0), sigma)
    if out.ndim == 2:
        out = out[..., None]
    return np.ascontiguousarray(out[p:-p, p:-p])


def _lookup(tex: np.ndarray, mx: np.ndarray, my: np.ndarray, border=cv2.BORDER_WRAP) -> np.ndarray:
    """Bilinear lookups at n scattered points: (n,) maps → (n, channels).

    OpenCV's remap needs 2-D maps smaller than 32767 per side, so the points are laid out
    in rows of 512.
    """
    n = mx.size
    width = 512
    rows = -(-n // width)
    pad = rows * width - n
    mx2, my2 = _fold(tex, np.pad(mx, (0, pad)), np.pad(my, (0, pad)), border)
    out = cv2.remap(tex, mx2.reshape(rows, width), my2.reshape(rows, width), cv2.INTER_LINEAR,
                    borderMode=border)
    return out.reshape(rows * width, -1)[:n]


def _wrap(x: np.ndarray, n: int) -> np.ndarray:
    """``x mod n`` for float32 arrays (np.mod is several times slower: it handles signs)."""
    n32 = np.float32(n)
    return x - np.floor(x * np.float32(1.0 / n)) * n32


def _fold(tex: np.ndarray, mx: np.ndarray, my: np.ndarray, border) -> tuple[np.ndarray, np.ndarray]:
    """Bring texture coordinates into range before ``cv2.remap``.

    OpenCV handles out-of-range coordinates pixel by pixel on a slow path; wrapping (periodic
    textures) or clamping (replicated borders) them in numpy first is an order of magnitude
    faster and gives the same result.
    """
    rows, cols = tex.shape[:2]
    if border == cv2.BORDER_WRAP:
        return _wrap(mx, cols), _wrap(my, rows)
    if border == cv2.BORDER_REPLICATE:
        return (np.clip(mx, 0.0, np.float32(cols - 1)), np.clip(my, 0.0, np.float32(rows - 1)))
    return mx, my


def _remap(tex: np.ndarray, mx: np.ndarray, my: np.ndarray, border=cv2.BORDER_WRAP) -> np.ndarray:
    """Bilinear texture lookup; always returns (..., channels) for multi-channel textures."""
    mx, my = _fold(tex, mx, my, border)
    out = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=border)
    if tex.ndim == 3 and out.ndim == 2:
        out = out[..., None]
    return out


class Scene:
    """Procedural environment of one flight (immutable after construction).

    Parameters
    ----------
    cfg : SceneConfig
    ground_d_m : float
        NED down coordinate of the ground plane, m (0 when the ground is at the origin height).
    rng : numpy.random.Generator
        Source of every texture (consumed here only).
    """

    def __init__(self, cfg: SceneConfig, ground_d_m: float, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.ground_d_m = float(ground_d_m)
        self.C = cfg.n_channels
        az, el = np.radians(cfg.sun_azimuth_deg), np.radians(cfg.sun_elevation_deg)
        self.sun_n = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)])
        self.visibility_m = cfg.visibility_m
        haze = cfg.haze

        def col(rgb) -> np.ndarray:
            rgb = np.asarray(rgb, dtype=np.float64)
            return (rgb if self.C == 3 else np.array([rgb @ LUMA])).astype(np.float32)

        self._col = col
        # Sky colours: hazy horizon ~1, deep-blue zenith (darker in grey), lifted by haze.
        self.L_hor = col([0.92, 0.96, 1.04])
        zen = np.array([0.22, 0.36, 0.78])
        self.L_zen = col(zen + (np.array([0.92, 0.96, 1.04]) - zen) * 0.6 * haze)
        # Sun terms (x = 1 - cos(angle) ≈ angle² / 2).
        self.x_disc = float(1.0 - np.cos(_SUN_DISC_RAD))
        sig_aur = np.radians(1.3 + 1.5 * haze)
        sig_mie = np.radians(7.0 + 6.0 * haze)
        self.x_aur = float(sig_aur**2)  # exp(-x / x_aur) = exp(-θ² / (2 σ²))
        self.x_mie = float(sig_mie**2 / 2.0)
        self.A_disc = 3.0e4
        self.A_aur = 3.0 + 5.0 * haze
        self.A_mie = 0.35 + 0.9 * haze
        sun_up = max(np.sin(el), 0.0)
        # Irradiance (white Lambertian radiance): diffuse sky + direct sun.
        self.e_sun_clear = 3.0 * sun_up * (1.0 - 0.45 * haze) if el > -0.01 else 0.0
        self.e_amb_clear = 0.55 + 0.45 * sun_up + 0.25 * haze
        self.sun_elev_rad = el

        self._build_clouds(rng)
        self._build_ground(rng)
        self._build_skyline(rng)
        self._build_wisps(rng)

    # ------------------------------------------------------------------ construction
    def _build_clouds(self, rng: np.random.Generator) -> None:
        cfg = self.cfg
        n = fbm(rng, (512, 512), beta=3.4, k_min=2.0) + 0.35 * fbm(rng, (512, 512), 2.2, k_min=8.0)
        u = to_uniform(n / n.std())
        cover = _coverage(u, cfg.cloud_cover, 0.07)
        thick = np.clip((u - (1.0 - cfg.cloud_cover)) / 0.35, 0.0, 1.0)
        tex = np.dstack([cover, thick]).astype(np.float32)
        self.cloud_tex = tex
        # Pre-filtered copy for distant clouds (a texel there spans many pixels: avoid sparkle).
        pad = np.pad(tex, ((16, 16), (16, 16), (0, 0)), mode="wrap")
        self.cloud_tex_far = np.ascontiguousarray(cv2.GaussianBlur(pad, (0, 0), 3.0)[16:-16, 16:-16])
        d = np.radians(cfg.cloud_direction_deg)
        self.cloud_vel = cfg.cloud_speed_mps * np.array([np.cos(d), np.sin(d)])

    def _ground_texture(self, rng: np.random.Generator, texel_m: float, size: int) -> np.ndarray:
        """Albedo of a periodic tile of landscape: fields with crop rows, forest, fine noise."""
        colours, probs, forest_rgb, forest_frac = _PALETTES[self.cfg.terrain_type]
        colours = np.asarray(colours, np.float32) * np.float32(self.cfg.terrain_brightness)
        forest_rgb = np.asarray(forest_rgb, np.float32) * np.float32(self.cfg.terrain_brightness)
        probs = np.asarray(probs, float) / np.sum(probs)

        def boundaries(lo_m, hi_m):
            b, x = [], 0.0
            while x < size:
                b.append(x)
                x += rng.uniform(lo_m, hi_m) / texel_m
            return np.asarray(b)

        bx, by = boundaries(35.0, 160.0), boundaries(35.0, 160.0)
        labels = rng.choice(len(colours), size=(len(by), len(bx)), p=probs)
        idx = np.arange(size)
        ix = np.searchsorted(bx, idx, side="right") - 1
        iy = np.searchsorted(by, idx, side="right") - 1
        lab = labels[iy[:, None], ix[None, :]].astype(np.float32)
        # Slightly irregular field borders: warp the partition by a few metres with a smooth
        # periodic displacement (generated coarse and upsampled: it is smooth anyway).
        q = size // 4
        disp = np.float32(3.0 / texel_m)
        dxy = np.dstack([fbm(rng, (q, q), 3.5, k_min=2.0), fbm(rng, (q, q), 3.5, k_min=2.0)])
        dxy = _upsample_periodic(dxy, size) * disp
        gx, gy = np.meshgrid(idx.astype(np.float32), idx.astype(np.float32))
        lab = cv2.remap(lab, gx + dxy[..., 0], gy + dxy[..., 1], cv2.INTER_NEAREST,
                        borderMode=cv2.BORDER_WRAP).astype(np.intp)
        alb = colours[lab]
        # Crop rows: a stripe pattern with a random direction and period per field class.
        ang = rng.uniform(0, np.pi, size=len(colours)).astype(np.float32)[lab]
        period = rng.uniform(1.5, 4.0, size=len(colours)) / texel_m
        freq = (2 * np.pi / period).astype(np.float32)[lab]
        # Rows finer than 4 texels would only alias: coarse tiles do without them.
        stripes = np.cos(freq * (gx * np.cos(ang) + gy * np.sin(ang))) * np.float32(
            period.min() >= 4.0
        )
        micro = fbm(rng, (size, size), beta=1.8, k_min=4.0)
        fn = _upsample_periodic(fbm(rng, (q, q), 3.6, k_min=3.0), size) + 0.15 * micro
        forest = to_uniform(fn / fn.std()) < forest_frac
        shade = np.where(forest, 1.0 + 0.30 * micro, (1.0 + 0.05 * stripes) * (1.0 + 0.13 * micro))
        alb = np.where(forest[..., None], forest_rgb, alb) * np.clip(shade, 0.5, 1.6)[..., None]
        alb = np.clip(alb, 0.005, 1.0)
        if self.C == 1:
            return (alb @ LUMA.astype(np.float32)).astype(np.float32)[..., None]
        return alb.astype(np.float32)

    def _build_ground(self, rng: np.random.Generator) -> None:
        near = self._ground_texture(rng, _GROUND_NEAR_M, 1024)
        far = self._ground_texture(rng, _GROUND_FAR_M, 512)
        # Mip levels (texture, texel size): sharp near tile, the same pre-filtered, the far tile,
        # the far tile pre-filtered, then the mean albedo (None) for the haze-dominated distance.
        self.ground_levels = (
            (near, _GROUND_NEAR_M),
            (_blur_periodic(near, 2.0), _GROUND_NEAR_M),
            (far, _GROUND_FAR_M),
            (_blur_periodic(far, 3.0), _GROUND_FAR_M),
            (None, 0.0),
        )
        self.ground_mean = far.reshape(-1, self.C).mean(axis=0).astype(np.float32)
        self._build_ground_atlas()

    def _build_ground_atlas(self) -> None:
        """Pack the mip levels side by side into one texture, each tile padded by one wrapped
        texel, so every pixel needs exactly two bilinear look-ups (its two adjacent levels)."""
        tiles, scale, size, ox = [], [], [], []
        x = 0
        for tex, texel in self.ground_levels:
            if tex is None:  # the mean albedo: a small constant tile
                tex = np.broadcast_to(self.ground_mean, (4, 4, self.C)).astype(np.float32)
                texel = 0.0
            n = tex.shape[0]
            tiles.append(np.pad(tex, ((1, 1), (1, 1), (0, 0)), mode="wrap"))
            scale.append(0.0 if texel == 0.0 else 1.0 / texel)
            size.append(float(n))
            ox.append(float(x + 1))
            x += n + 2
        rows = max(t.shape[0] for t in tiles)
        atlas = np.zeros((rows, x, self.C), np.float32)
        x = 0
        for t in tiles:
            atlas[: t.shape[0], x : x + t.shape[1]] = t
            x += t.shape[1]
        self._atlas = atlas
        self._atlas_tab = np.array([scale, size, ox], np.float32)  # (3, levels)
        colours, _, forest_rgb, _ = _PALETTES[self.cfg.terrain_type]
        self.tree_albedo = self._col(np.asarray(forest_rgb) * 0.9 * self.cfg.terrain_brightness)
        mtn = np.asarray(forest_rgb) * 0.6 + np.asarray(colours[0]) * 0.4
        self.mountain_albedo = self._col(mtn * self.cfg.terrain_brightness)

    def _build_skyline(self, rng: np.random.Generator) -> None:
        cfg = self.cfg
        # The ridge rises over about 40 % of the horizon.
        env_m = smoothstep(0.0, 0.8, fbm_1d(rng, _N_AZ, beta=4.0, k_min=1.0))
        ridge = np.clip(0.55 + 0.35 * fbm_1d(rng, _N_AZ, beta=2.3, k_min=2.0), 0.1, 1.3)
        H_m = cfg.mountain_height_m * env_m * ridge if cfg.mountains else np.zeros(_N_AZ)
        D_m = cfg.mountain_distance_m * np.clip(1.0 + 0.25 * fbm_1d(rng, _N_AZ, 4.0), 0.5, 2.0)
        env_t = smoothstep(-0.8, -0.2, fbm_1d(rng, _N_AZ, beta=3.5, k_min=2.0))
        D_t = cfg.tree_distance_m * np.clip(1.0 + 0.35 * fbm_1d(rng, _N_AZ, 3.0), 0.4, 2.5)
        H_t = _tree_crowns(rng, D_t, cfg.tree_height_m) * env_t
        if not cfg.tree_line or cfg.terrain_type == "arid":
            H_t = np.zeros(_N_AZ)
        self._H_t, self._D_t, self._H_m, self._D_m = H_t, D_t, H_m, D_m
        self._D_t32, self._D_m32 = D_t.astype(np.float32), D_m.astype(np.float32)
        self._skyline_h = None
        pano_tree = fbm(rng, (_PANO_ROWS, _N_AZ), beta=1.7, k_min=4.0)
        pano_mtn = fbm(rng, (_PANO_ROWS, _N_AZ), beta=2.6, stretch=(1.0, 0.6), k_min=2.0)
        pano = np.dstack([1.0 + 0.30 * pano_tree, np.clip(1.0 + 0.28 * pano_mtn, 0.4, 1.8)])
        self.pano = pano.astype(np.float32)

    def _build_wisps(self, rng: np.random.Generator) -> None:
        cfg = self.cfg
        rows, cols = 192, 2048
        u = to_uniform(fbm(rng, (rows, cols), beta=3.0, stretch=(5.0, 1.0), k_min=2.0))
        window = np.sin(np.linspace(0.0, np.pi, rows)) ** 0.7  # exactly 0 on the edge rows
        # Soft, semi-transparent wisps: opacity grows gradually into the patches and varies
        # inside them (0.45–0.8).
        o = _coverage(u, cfg.wisp_cover, 0.06) * (0.45 + 0.35 * u)
        o = o * window[:, None]
        if not cfg.wisps or cfg.wisp_cover == 0:
            o = np.zeros_like(o)
        o = np.hstack([o, o[:, :1]])  # wrapped column (x interpolation across 360°)
        self.wisp_tex = np.ascontiguousarray(o.astype(np.float32))
        self.wisp_tan = float(np.tan(np.radians(cfg.wisp_band_deg)))

    # ------------------------------------------------------------------ per frame
    def skyline_max(self, h: float) -> float:
        """Highest tan(elevation) of the tree tops and the ridge seen from height ``h`` (m).

        Also refreshes the per-bin tables ``_sky_tan_t``/``_sky_tan_m`` for that height (absent
        features get a value far below any ray).
        """
        if self._skyline_h != h:
            self._sky_tan_t = np.where(self._H_t > 0, (self._H_t - h) / self._D_t, -1e3).astype(
                np.float32
            )
            self._sky_tan_m = np.where(self._H_m > 0, (self._H_m - h) / self._D_m, -1e3).astype(
                np.float32
            )
            self._skyline_max = float(max(self._sky_tan_t.max(), self._sky_tan_m.max(), 0.0))
            top = np.maximum(np.maximum(self._sky_tan_t, self._sky_tan_m), 0.0)
            bin_rad = 2 * np.pi / _N_AZ
            slope = (np.roll(top, -1) - np.roll(top, 1)) / (2 * bin_rad)
            self._sky_top = top.astype(np.float32)
            # d tan(skyline) / d azimuth, clamped: crown flanks are near-vertical.
            self._sky_slope = np.clip(np.abs(slope), 0.0, 30.0).astype(np.float32)
            self._sky_tab = np.ascontiguousarray(np.stack(
                [self._sky_tan_t, self._D_t32, self._sky_tan_m, self._D_m32, self._sky_top,
                 self._sky_slope]))
            self._skyline_h = h
        return self._skyline_max

    def sun_transmission(self, p_n_cam: np.ndarray, t_s: float) -> float:
        """Fraction of direct sunlight not blocked by the cloud layer (global cloud shadow)."""
        if self.sun_n[2] >= -1e-3 or self.cfg.cloud_cover == 0:
            return 1.0 if self.sun_n[2] < -1e-3 else 0.0
        h = max(self.ground_d_m - float(p_n_cam[2]), 0.5)
        up = -self.sun_n[2]
        dist = max(self.cfg.cloud_height_m - h, 1.0) / (up + 0.03)
        xy = p_n_cam[:2] + self.sun_n[:2] * dist - self.cloud_vel * t_s
        mx = np.array([[xy[1] / _CLOUD_TEXEL_M]], np.float32)
        my = np.array([[xy[0] / _CLOUD_TEXEL_M]], np.float32)
        c = _remap(self.cloud_tex, mx, my)[0, 0]
        return float(1.0 - 0.85 * c[0] * (0.5 + 0.5 * c[1]))

    def lighting(self, p_n_cam: np.ndarray, t_s: float) -> tuple[float, float]:
        """``(e_sun, e_ambient)`` irradiance for the current frame (cloud shadow included)."""
        tr = self.sun_transmission(p_n_cam, t_s)
        e_sun = self.e_sun_clear * tr
        e_amb = self.e_amb_clear * (1.0 + 0.15 * self.cfg.cloud_cover)
        return e_sun, e_amb

    def glare(self, d_n: np.ndarray) -> np.ndarray:
        """Atmospheric aureole + forward-scattering radiance around the sun, shape (N,)."""
        x = 1.0 - d_n @ self.sun_n
        if self.sun_n[2] > 0.05:  # sun well below the horizon: no glare
            return np.zeros(x.shape, np.float32)
        return (self.A_aur * np.exp(-x / self.x_aur) + self.A_mie / (1.0 + x / self.x_mie)).astype(
            np.float32
        )

    def _soft_layer(self, d: np.ndarray, p_n_cam: np.ndarray, t_s: float, e_sun: float,
                    e_amb: float, h: float) -> np.ndarray:
        """Smooth components on a coarse ray grid (3, h', w'): sky + sun + clouds, wisps.

        Returns channels ``[L_sky (C), glare, cloud cover, wisp alpha, wisp L·alpha (C)]``.
        """
        cfg = self.cfg
        f32 = np.float32
        dN, dE, dD = d[0], d[1], d[2]
        up = -dD
        s_n = self.sun_n.astype(f32)
        x = f32(1.0) - (s_n[0] * dN + s_n[1] * dE + s_n[2] * dD)
        grad = np.exp(-np.maximum(up, 0.0) * f32(1.0 / 0.22))[..., None]
        L = self.L_zen + (self.L_hor - self.L_zen) * grad
        sun_up = self.sun_n[2] < 0.05
        if sun_up:
            aur = np.exp(-x * f32(1.0 / self.x_aur))
            mie = f32(1.0) / (f32(1.0) + x * f32(1.0 / self.x_mie))
            glare = f32(self.A_aur) * aur + f32(self.A_mie) * mie
            L = L + (glare + np.where(x < self.x_disc, f32(self.A_disc), f32(0.0)))[..., None]
        else:
            mie = glare = np.zeros_like(up)
        cov = np.zeros_like(up)
        if cfg.cloud_cover > 0 and np.any(up > 0):
            hc = max(cfg.cloud_height_m - h, 50.0)
            dist_c = f32(hc) / (np.maximum(up, 0.0) + f32(0.03))  # floor ~ Earth curvature
            off = self.cloud_vel * t_s
            cx = (f32(p_n_cam[1]) + dE * dist_c - f32(off[1])) * f32(1.0 / _CLOUD_TEXEL_M)
            cy = (f32(p_n_cam[0]) + dN * dist_c - f32(off[0])) * f32(1.0 / _CLOUD_TEXEL_M)
            near = _remap(self.cloud_tex, cx, cy)
            far = _remap(self.cloud_tex_far, cx, cy)
            wf = np.clip(dist_c * f32(1.0 / 12000.0), 0.0, 1.0)[..., None]
            cc = near + (far - near) * wf
            trans = np.exp(-dist_c * f32(1.0 / (3.0 * self.visibility_m)))
            cov = cc[..., 0] * trans * smoothstep(0.0, 0.02, up)
            thick = cc[..., 1]
            lit = f32(0.75 * e_amb + 0.35 * e_sun)
            white = (self.L_hor / self.L_hor.max()).astype(f32)
            L_cloud = (lit * (f32(1.25) - f32(0.55) * thick))[..., None] * white
            if sun_up:
                # Forward scattering: cloud edges near the sun glow (silver lining).
                glow = f32(1.4 * self.A_aur) * np.exp(-x * f32(1.0 / (6.0 * self.x_aur))) + f32(0.6) * mie
                L_cloud = L_cloud + (glow * (f32(1.0) - f32(0.7) * thick))[..., None]
            L = L + (L_cloud - L) * cov[..., None]
        if cfg.wisps and cfg.wisp_cover > 0:
            hn = np.sqrt(dN * dN + dE * dE) + f32(1e-6)
            az_px = _wrap(np.arctan2(dE, dN) * f32(_N_AZ / (2 * np.pi)), _N_AZ)
            tw = self.wisp_tex.shape[1] - 1
            wx = az_px * f32(tw / _N_AZ) + f32(cfg.wisp_drift_deg_s * t_s * tw / 360.0)
            wx = _wrap(wx, tw)
            wy = (up / hn / f32(self.wisp_tan) + f32(1.0)) * f32(0.5 * (self.wisp_tex.shape[0] - 1))
            # The texture's first and last rows are zero (band edges): clamping is exact.
            wy = np.clip(wy, 0.0, f32(self.wisp_tex.shape[0] - 1))
            o = cv2.remap(self.wisp_tex, wx, wy, cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REPLICATE)
            lit_w = f32(0.7 * e_amb + 0.3 * e_sun)
            L_w = (self.L_hor * f32(0.45) + lit_w * f32(0.55)) * (self.L_hor / self.L_hor.max())
            L_w = L_w + (f32(0.36) * glare)[..., None]
            if sun_up:
                L_w = L_w + (f32(0.8 * self.A_aur) * np.exp(-x * f32(1.0 / (4.0 * self.x_aur))))[
                    ..., None
                ]
            W_pm = L_w * o[..., None]
        else:
            o = np.zeros_like(up)
            W_pm = np.zeros_like(L)
        return np.concatenate(
            [L, glare[..., None], cov[..., None], o[..., None], W_pm], axis=-1
        ).astype(f32, copy=False)

    def _ground_albedo(self, gx, gy, fp):
        """Ground albedo (n, C) at NED points (gy = north, gx = east), footprint ``fp`` (m).

        Mip blend over the texture levels by footprint, so distant ground is filtered rather
        than aliased (grazing rays sweep many texels per pixel): each pixel interpolates
        between the two levels bracketing its footprint, read from the level atlas.
        """
        f32 = np.float32
        last = len(self.ground_levels) - 1
        lvl = np.interp(np.log2(np.maximum(fp, f32(1e-3)) * f32(1.0 / _GROUND_NEAR_M)),
                        _MIP_NODES, np.arange(len(_MIP_NODES), dtype=float)).astype(f32)
        i0 = np.minimum(lvl.astype(np.int32), last - 1)
        frac = (lvl - i0)[:, None]
        out = None
        for i in (i0, i0 + 1):
            sc, sz, ox = np.take(self._atlas_tab, i, axis=1)
            x = gx * sc
            y = gy * sc
            x = x - np.floor(x / sz) * sz + ox  # wrap inside the tile, then into the atlas
            y = y - np.floor(y / sz) * sz + f32(1.0)
            a = _lookup(self._atlas, x, y, border=cv2.BORDER_CONSTANT)
            out = a if out is None else out + (a - out) * frac
        return out

    def background(
        self,
        d_soft: np.ndarray,
        d_sharp: np.ndarray,
        p_n_cam: np.ndarray,
        t_s: float,
        e_sun: float,
        e_amb: float,
        pixel_angle_rad: float,
    ) -> BackgroundLayers:
        """Evaluate the background along two grids of unit rays.

        The smooth components (sky gradient, sun, clouds, wisps) are evaluated on the coarse
        grid ``d_soft`` and bilinearly upsampled to the sharp grid ``d_sharp`` (exactly 2× finer,
        same pixel-centre convention as ``cv2.resize``), where the terrain and its skyline edges
        are evaluated.

        Parameters
        ----------
        d_soft : ndarray, shape (3, h/2, w/2), float32
            Unit ray directions in NED (components first), coarse grid.
        d_sharp : ndarray, shape (3, h, w), float32
            Unit ray directions in NED, sharp grid.
        p_n_cam : ndarray, shape (3,)
            Camera position in NED, m.
        t_s : float
            Time, s (cloud and wisp drift).
        e_sun, e_amb : float
            Irradiance from :meth:`lighting`.
        pixel_angle_rad : float
            Angular size of a sharp-grid pixel, rad (ground texture filtering).

        Returns
        -------
        BackgroundLayers
        """
        f32 = np.float32
        C = self.C
        h = max(self.ground_d_m - float(p_n_cam[2]), 0.5)
        rows, cols = d_sharp.shape[1:]
        soft = self._soft_layer(d_soft, p_n_cam, t_s, e_sun, e_amb, h)
        soft = cv2.resize(soft, (cols, rows), interpolation=cv2.INTER_LINEAR)
        if soft.ndim == 2:
            soft = soft[..., None]
        L = np.ascontiguousarray(soft[..., :C])
        cloud = np.ascontiguousarray(soft[..., C + 1])
        o = soft[..., C + 2]
        W_pm = soft[..., C + 3 :]
        terrain = np.zeros((rows, cols), f32)

        # ---- terrain: only rays below (or within a few pixels of) the skyline can hit it
        dN, dE, dD = (c.ravel() for c in d_sharp)
        hn = np.sqrt(dN * dN + dE * dE) + f32(1e-6)
        tan_el = -dD / hn
        pix = f32(pixel_angle_rad)
        cand = np.flatnonzero(tan_el < self.skyline_max(h) + 3.0 * pix)
        if cand.size:
            te, hnc = tan_el[cand], hn[cand]
            dNc, dEc, upc = dN[cand], dE[cand], -dD[cand]
            az = np.arctan2(dEc, dNc) * f32(_N_AZ / (2 * np.pi))
            # Nearest azimuth bin: a bin (0.088°) is finer than a sharp-grid pixel.
            ib = (az + f32(_N_AZ + 0.5)).astype(np.int32) & (_N_AZ - 1)
            tan_t, D_t, tan_m, D_m, top, slope = np.take(self._sky_tab, ib, axis=1)
            # The skyline is the highest of tree tops, ridge and the (flat-earth) horizon; a ray
            # below it hits the terrain. Which feature: the nearest one the ray reaches.
            f = top - te
            ground = te < 0
            r_g = np.where(ground, f32(h) / np.maximum(-te, f32(1e-6)), f32(1e9))
            tree_hit = (te < tan_t) & (r_g > D_t)
            mtn_hit = (te < tan_m) & (r_g > D_m) & ~tree_hit
            # Rays just above the skyline take the radiance of the feature forming it.
            above = f <= 0
            top_tree = above & (tan_t >= tan_m) & (tan_t >= 0)
            top_mtn = above & (tan_m > tan_t) & (tan_m >= 0)
            tree_hit |= top_tree
            mtn_hit |= top_mtn
            ground = ground & ~tree_hit & ~mtn_hit
            # Antialiased coverage of the silhouette: signed distance to the skyline in pixels,
            # |grad f| = pixel angle · sqrt(1 + slope²) in any camera roll.
            cov = np.clip(f32(0.5) + f / (pix * np.sqrt(f32(1.0) + slope * slope)), 0.0, 1.0)
            t_g = np.where(ground | above, np.minimum(r_g / hnc, f32(6.0e4)), f32(0.0))
            gx = f32(p_n_cam[1]) + dEc * t_g
            gy = f32(p_n_cam[0]) + dNc * t_g
            # Pixel footprint on the ground, leaning to its (long) radial extent t·α/sin(graze):
            # distant grazing ground is blurred along the view rather than aliased.
            fp = t_g * pix / np.maximum(-upc, f32(1e-3)) ** f32(0.8)
            alb = self._ground_albedo(gx, gy, fp)
            dist = t_g
            tm = np.flatnonzero(tree_hit | mtn_hit)
            if tm.size:
                # Tree line and ridge: albedo textured in (azimuth, elevation).
                py = (te[tm] - f32(_PANO_TAN[0])) * f32(_PANO_ROWS / (_PANO_TAN[1] - _PANO_TAN[0]))
                pano = _lookup(self.pano, az[tm] + f32(_N_AZ), py, border=cv2.BORDER_WRAP)
                is_tree = tree_hit[tm]
                alb[tm] = np.where(is_tree[:, None], self.tree_albedo * pano[:, :1],
                                   self.mountain_albedo * pano[:, 1:2])
                dist = dist.copy()
                dist[tm] = np.where(is_tree, D_t[tm], D_m[tm]) / hnc[tm]
            T = np.exp(-dist * f32(1.0 / self.visibility_m))[:, None]
            E_g = f32(e_amb * 0.85 + e_sun * max(np.sin(self.sun_elev_rad), 0.0))
            glare = soft[..., C].ravel()[cand]
            L_air = self.L_hor + (f32(0.8) * glare)[:, None]
            L_terr = alb * (E_g * T) + L_air * (f32(1.0) - T)
            Lf = L.reshape(-1, C)
            L_sky = Lf[cand]
            Lf[cand] = L_sky + (L_terr - L_sky) * cov[:, None]
            terrain.reshape(-1)[cand] = cov
            cf = cloud.reshape(-1)
            cf[cand] = cf[cand] * (f32(1.0) - cov)
        # Wisps float in front of everything (beyond wisp_range_m).
        L = L * (f32(1.0) - o)[..., None] + W_pm
        return BackgroundLayers(
            radiance=np.ascontiguousarray(L, dtype=f32),
            terrain=terrain,
            cloud=np.ascontiguousarray(np.maximum(cloud, o), dtype=f32),
            wisp_alpha=np.ascontiguousarray(o, dtype=f32),
            wisp_radiance_pm=np.ascontiguousarray(W_pm, dtype=f32),
        )
