"""3-D model of the cooperative target (an X8-style coaxial octocopter) and its rasteriser.

The model is a list of convex parts in the body frame (FRD, metres, origin at the centre of
the hub): a black hub with an electronics stack and a GPS mast, four arms in X configuration
(two of them dark metallic blue, as on the seed paper's 3DR X8+), a coaxial motor pair at the
end of each arm with two spinning-propeller discs (semi-transparent), a battery and a skid
landing gear. Span from propeller tip to tip across a diagonal ≈ 0.82 m, height ≈ 0.44 m.

Rendering is exact area sampling: every polygon is rasterised by point sampling at the centres
of a supersampled grid (half-plane tests, no edge dilation — OpenCV's ``fillConvexPoly`` fills
every pixel the polygon touches, which would thicken 2-cm arms by half a sample), composited
front-to-back by the painter's rule, then block-averaged to full resolution. Only a small region
of interest around the projection is touched, so the cost does not depend on the image size.
The supersampling factor adapts to the target's size in pixels (small, far targets get more
samples per pixel), so thin parts are sampled finely enough at every range.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["Part", "TargetModel", "TargetSprite", "x8_octocopter", "render_target"]

# RGB albedos. Grey renderings use the Rec. 709 luminance of these.
_BLACK = np.array([0.040, 0.040, 0.042])
_DARK_GREY = np.array([0.070, 0.070, 0.072])
_DARK_BLUE = np.array([0.030, 0.050, 0.150])
_PROP = np.array([0.035, 0.035, 0.035])


@dataclass(frozen=True)
class Part:
    """One convex part of the model.

    Attributes
    ----------
    name : str
    vertices_b : ndarray, shape (n, 3)
        Vertices in the body frame, m.
    faces : tuple of tuple of int
        Vertex indices of each planar face (any winding; normals are oriented outward from
        the part's centroid, flat parts are two-sided).
    albedo : ndarray, shape (3,)
        RGB diffuse reflectance.
    opacity : float
        1 for solid parts; < 1 for spinning-propeller discs.
    per_face : bool
        Draw every visible face with its own shading (large parts) or only the silhouette with
        the area-weighted mean shading (small parts, cheaper).
    """

    name: str
    vertices_b: np.ndarray
    faces: tuple[tuple[int, ...], ...]
    albedo: np.ndarray
    opacity: float = 1.0
    per_face: bool = False


def _box(name, lo, hi, albedo, per_face=False) -> Part:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    v = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    faces = ((0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5))
    return Part(name, v, faces, albedo, 1.0, per_face)


def _rod(name, p0, p1, thickness, albedo) -> Part:
    """Square-section bar from p0 to p1 (a box oriented along the segment)."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    ax = p1 - p0
    ax /= np.linalg.norm(ax)
    ref = np.array([0.0, 0.0, 1.0]) if abs(ax[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(ax, ref)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(ax, e1)
    h = thickness / 2.0
    corners = [(-h, -h), (h, -h), (h, h), (-h, h)]
    v = np.array([p + a * e1 + b * e2 for p in (p0, p1) for a, b in corners])
    faces = ((0, 1, 2, 3), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7))
    return Part(name, v, faces, albedo, 1.0, False)


def _cylinder(name, centre_xy, radius, z0, z1, albedo, n=8) -> Part:
    ang = np.arange(n) * 2.0 * np.pi / n
    ring = np.c_[centre_xy[0] + radius * np.cos(ang), centre_xy[1] + radius * np.sin(ang)]
    v = np.vstack([np.c_[ring, np.full(n, z0)], np.c_[ring, np.full(n, z1)]])
    faces = [tuple(range(n)), tuple(range(n, 2 * n))]
    faces += [(i, (i + 1) % n, n + (i + 1) % n, n + i) for i in range(n)]
    return Part(name, v, tuple(faces), albedo, 1.0, False)


def _prop_disc(name, centre_xy, radius, z, albedo, opacity, thickness=0.016, n=16) -> Part:
    """Spinning propeller: a thin translucent cylinder (blades have a profile, so the disc
    does not vanish when seen edge-on)."""
    cyl = _cylinder(name, centre_xy, radius, z - thickness / 2, z + thickness / 2, albedo, n)
    return Part(name, cyl.vertices_b, cyl.faces, albedo, opacity, False)


@dataclass(frozen=True)
class TargetModel:
    """A target made of convex parts, with the per-face arrays precomputed for rendering.

    Build it with :func:`x8_octocopter`; the arrays are read-only.
    """

    parts: tuple[Part, ...]
    vertices_b: np.ndarray  # (V, 3) all vertices
    part_vertex_slices: tuple[tuple[int, int], ...]
    face_part: np.ndarray  # (F,) part index of each face
    face_normals_b: np.ndarray  # (F, 3) outward unit normals
    face_areas: np.ndarray  # (F,) m²
    face_vertices: tuple[np.ndarray, ...]  # global vertex indices per face
    part_centres_b: np.ndarray  # (P, 3)
    two_sided: np.ndarray  # (F,) bool
    face_albedo: np.ndarray  # (F, 3) RGB
    part_faces: tuple[np.ndarray, ...]  # face indices of each part
    radius_m: float  # bounding-sphere radius about the body origin

    @staticmethod
    def from_parts(parts: tuple[Part, ...] | list[Part]) -> TargetModel:
        """Assemble the flat arrays of a model from its parts."""
        parts = tuple(parts)
        verts, slices, face_part, normals, areas, fverts, centres, two = [], [], [], [], [], [], [], []
        start = 0
        for ip, part in enumerate(parts):
            vb = np.asarray(part.vertices_b, float)
            c = vb.mean(axis=0)
            centres.append(c)
            for f in part.faces:
                pts = vb[list(f)]
                # Newell's method: robust normal and area of a planar polygon.
                nrm = np.zeros(3)
                for i in range(len(pts)):
                    a, b = pts[i], pts[(i + 1) % len(pts)]
                    nrm += np.cross(a, b)
                area = 0.5 * np.linalg.norm(nrm)
                nrm = nrm / max(np.linalg.norm(nrm), 1e-15)
                flat = len(part.faces) == 1
                if not flat and np.dot(nrm, pts.mean(axis=0) - c) < 0:
                    nrm = -nrm
                face_part.append(ip)
                normals.append(nrm)
                areas.append(area)
                fverts.append(np.asarray(f, dtype=np.intp) + start)
                two.append(flat)
            verts.append(vb)
            slices.append((start, start + len(vb)))
            start += len(vb)
        V = np.vstack(verts)
        fp = np.asarray(face_part)
        alb = np.array([p.albedo for p in parts], dtype=float)[fp]
        arrs = [V, fp, np.asarray(normals), np.asarray(areas),
                np.asarray(centres), np.asarray(two, dtype=bool), alb]
        part_faces = tuple(np.flatnonzero(fp == ip) for ip in range(len(parts)))
        for a in (*arrs, *fverts, *part_faces):
            a.setflags(write=False)
        return TargetModel(
            parts=parts,
            vertices_b=arrs[0],
            part_vertex_slices=tuple(slices),
            face_part=arrs[1],
            face_normals_b=arrs[2],
            face_areas=arrs[3],
            face_vertices=tuple(fverts),
            part_centres_b=arrs[4],
            two_sided=arrs[5],
            face_albedo=arrs[6],
            part_faces=part_faces,
            radius_m=float(np.max(np.linalg.norm(V, axis=1))),
        )


@functools.cache  # pure and immutable: build the arrays once per process
def x8_octocopter() -> TargetModel:
    """The X8-style coaxial octocopter (≈0.82 m tip-to-tip span, ≈0.44 m tall).

    Arms at ±45° and ±135° from the nose; the two front arms are dark metallic blue, the rest
    of the airframe black; each arm ends in an upper and a lower motor with a propeller disc
    (semi-transparent, as spinning blades look at millisecond exposures).
    """
    parts: list[Part] = []
    parts.append(_box("hub", (-0.095, -0.095, -0.03), (0.095, 0.095, 0.03), _BLACK, per_face=True))
    parts.append(_box("stack", (-0.065, -0.05, -0.075), (0.065, 0.05, -0.03), _BLACK, per_face=True))
    parts.append(_box("battery", (-0.085, -0.035, 0.03), (0.085, 0.035, 0.08), _DARK_GREY))
    parts.append(_rod("gps_mast", (0.0, 0.0, -0.075), (0.0, 0.0, -0.155), 0.014, _BLACK))
    parts.append(_cylinder("gps", (0.0, 0.0), 0.04, -0.155, -0.175, _DARK_GREY))
    r_arm, r_prop = 0.285, 0.125
    for k, az_deg in enumerate((45.0, 135.0, 225.0, 315.0)):
        az = np.radians(az_deg)
        d = np.array([np.cos(az), np.sin(az)])
        blue = az_deg in (45.0, 315.0)
        tip = d * r_arm
        parts.append(_rod(f"arm{k}", (*(d * 0.07), 0.0), (*tip, 0.0), 0.03,
                          _DARK_BLUE if blue else _BLACK))
        parts.append(_cylinder(f"motor{k}u", tip, 0.028, -0.05, -0.012, _BLACK))
        parts.append(_cylinder(f"motor{k}l", tip, 0.028, 0.012, 0.05, _BLACK))
        parts.append(_prop_disc(f"prop{k}u", tip, r_prop, -0.058, _PROP, 0.40))
        parts.append(_prop_disc(f"prop{k}l", tip, r_prop, 0.058, _PROP, 0.40))
    for side in (-1.0, 1.0):
        y = 0.10 * side
        for x in (-0.06, 0.06):
            parts.append(_rod(f"leg{x:+.2f}{side:+.0f}", (x, y, 0.03), (x * 1.8, y * 1.3, 0.26),
                              0.018, _BLACK))
        parts.append(_rod(f"skid{side:+.0f}", (-0.16, y * 1.3, 0.265), (0.16, y * 1.3, 0.265),
                          0.02, _BLACK))
    return TargetModel.from_parts(parts)


@dataclass(frozen=True)
class TargetSprite:
    """The target rendered into a full-resolution region of interest.

    Attributes
    ----------
    iu0, iv0 : int
        Image column and row of the ROI's top-left pixel (may be outside the image).
    radiance_pm : ndarray, shape (h, w, C), float32
        Premultiplied radiance (radiance × coverage), scene units.
    alpha : ndarray, shape (h, w), float32
        Coverage (opacity) in [0, 1].
    range_m : float
        Distance camera → target origin, m.
    uv_centre : ndarray, shape (2,)
        Projection of the target origin, px (distorted).
    supersample : int
        Samples per pixel per axis actually used.
    """

    iu0: int
    iv0: int
    radiance_pm: np.ndarray
    alpha: np.ndarray
    range_m: float
    uv_centre: np.ndarray
    supersample: int


def _luminance(rgb: np.ndarray) -> np.ndarray:
    return rgb @ np.array([0.2126, 0.7152, 0.0722])


def _convex_hull(pts: np.ndarray) -> np.ndarray:
    hull = cv2.convexHull(pts.astype(np.float32), clockwise=False)
    return hull[:, 0, :].astype(np.float64)


def _raster_convex(poly: np.ndarray, shape: tuple[int, int]):
    """Point-sample a convex polygon at the integer sample centres of a (rows, cols) canvas.

    A sample is inside when it is on the inner side of (or on) every edge. For the small
    polygons of the model, one broadcast over (edges, rows, cols) is the fastest exact way.

    Returns ``(r0, c0, mask)`` with ``mask`` covering ``[r0:r0+h, c0:c0+w]``, or None.
    """
    rows, cols = shape
    x0 = max(int(np.ceil(poly[:, 0].min())), 0)
    x1 = min(int(np.floor(poly[:, 0].max())), cols - 1)
    y0 = max(int(np.ceil(poly[:, 1].min())), 0)
    y1 = min(int(np.floor(poly[:, 1].max())), rows - 1)
    if x1 < x0 or y1 < y0:
        return None
    ax, ay = poly[:, 0], poly[:, 1]
    nxt = np.r_[1 : len(poly), 0]
    ex, ey = ax[nxt] - ax, ay[nxt] - ay
    # Orientation-independent: the signed area fixes which side is inside.
    area2 = float(np.dot(ax, ay[nxt]) - np.dot(ax[nxt], ay))
    if abs(area2) < 1e-12:
        return None
    if area2 < 0:
        ex, ey = -ex, -ey
    xs = np.arange(x0, x1 + 1, dtype=np.float64)
    ys = np.arange(y0, y1 + 1, dtype=np.float64)
    # Edge function e_i(x, y) = ex_i (y - ay_i) - ey_i (x - ax_i) ≥ 0 inside.
    fx = ey[:, None] * (xs[None, :] - ax[:, None])  # (n, w)
    fy = ex[:, None] * (ys[None, :] - ay[:, None])  # (n, h)
    inside = np.all(fy[:, :, None] >= fx[:, None, :], axis=0)
    return y0, x0, inside


def render_target(
    model: TargetModel,
    camera,
    C_nc: np.ndarray,
    p_n_cam: np.ndarray,
    p_n_target: np.ndarray,
    C_nb_target: np.ndarray,
    sun_n: np.ndarray,
    e_sun: float,
    e_ambient: float,
    n_channels: int,
    supersample_min: int = 4,
    psf_sigma_px: float = 0.0,
    pad_px: int = 2,
    max_roi_px: int = 400,
) -> TargetSprite | None:
    """Render one target into a small supersampled ROI.

    Parameters
    ----------
    model : TargetModel
    camera : vision.camera.PinholeCamera
        The (distorting) camera; vertices are projected with its full model.
    C_nc : ndarray, shape (3, 3)
        Camera → NED rotation.
    p_n_cam, p_n_target : ndarray, shape (3,)
        Camera and target positions in NED, m.
    C_nb_target : ndarray, shape (3, 3)
        Target body → NED rotation.
    sun_n : ndarray, shape (3,)
        Unit vector towards the sun in NED.
    e_sun, e_ambient : float
        Direct and diffuse irradiance in scene units (a white surface facing the sun has
        radiance ``e_sun + e_ambient``).
    n_channels : int
        1 (grey) or 3 (RGB).
    supersample_min : int
        Minimum samples per pixel per axis.
    psf_sigma_px : float
        Gaussian optical blur applied to the ROI, px.
    pad_px : int
        Extra margin around the projected extent, px.
    max_roi_px : int
        Targets whose projection would be larger than this (too close) are not rendered.

    Returns
    -------
    TargetSprite or None
        None when the target is behind the camera, too close, or entirely outside the image.
    """
    C_cn = C_nc.T
    p_c0 = C_cn @ (p_n_target - p_n_cam)
    rng_m = float(np.linalg.norm(p_c0))
    # Every vertex must be in front of the camera (z > 0) for the projection to be valid.
    if p_c0[2] - model.radius_m <= 0.05:
        return None
    C_cb = C_cn @ C_nb_target
    v_c = p_c0 + model.vertices_b @ C_cb.T
    uv = camera.project(v_c)
    uv_c = camera.project(p_c0)
    lo = np.floor(uv.min(axis=0)).astype(int)
    hi = np.ceil(uv.max(axis=0)).astype(int)
    margin = pad_px + int(np.ceil(3.0 * psf_sigma_px))
    iu0, iv0 = lo - margin
    iu1, iv1 = hi + margin + 1
    w, h = iu1 - iu0, iv1 - iv0
    if max(w, h) > max_roi_px:
        return None
    if iu1 <= 0 or iv1 <= 0 or iu0 >= camera.width or iv0 >= camera.height:
        return None
    extent = float(max(hi[0] - lo[0], hi[1] - lo[1], 1))
    # ~64 samples across the target's largest dimension, at least supersample_min per pixel.
    S = int(np.clip(np.ceil(64.0 / extent), supersample_min, 12))
    rows, cols = h * S, w * S
    X = (uv[:, 0] - iu0 + 0.5) * S - 0.5
    Y = (uv[:, 1] - iv0 + 0.5) * S - 0.5
    XY = np.c_[X, Y]

    # Shading of every face (vectorised over the model).
    n_n = model.face_normals_b @ C_nb_target.T
    view_b = C_cb.T @ (p_c0 / rng_m)  # camera→target direction in body axes
    facing = -(model.face_normals_b @ view_b)  # > 0 : face looks at the camera
    facing = np.where(model.two_sided, np.abs(facing), facing)
    n_n = np.where((model.two_sided & (model.face_normals_b @ view_b > 0))[:, None], -n_n, n_n)
    sky_factor = 0.55 + 0.45 * (-n_n[:, 2])  # sky dome brighter overhead than the ground below
    irr = e_ambient * sky_factor + e_sun * np.maximum(n_n @ sun_n, 0.0)
    albedo = model.face_albedo
    if n_channels == 1:
        albedo = _luminance(albedo)[:, None]
    shade = albedo * irr[:, None]  # (F, C)

    # Painter's order: farthest part first.
    depth = (p_c0 + model.part_centres_b @ C_cb.T)[:, 2]
    order = np.argsort(-depth, kind="stable")
    P = np.zeros((rows, cols, n_channels), np.float64)
    A = np.zeros((rows, cols), np.float64)
    proj_area = model.face_areas * np.maximum(facing, 0.0)
    for ip in order:
        part = model.parts[ip]
        fids = model.part_faces[ip]
        vis = fids[facing[fids] > 1e-9]
        if vis.size == 0:
            continue
        if part.per_face:
            polys = [(XY[model.face_vertices[f]], shade[f]) for f in vis]
        else:
            s0, s1 = model.part_vertex_slices[ip]
            wts = proj_area[vis]
            col = (shade[vis] * wts[:, None]).sum(axis=0) / max(wts.sum(), 1e-15)
            polys = [(_convex_hull(XY[s0:s1]), col)]
        op = part.opacity
        for poly, col in polys:
            if len(poly) < 3:
                continue
            r = _raster_convex(poly, (rows, cols))
            if r is None:
                continue
            r0, c0, m = r
            sl = (slice(r0, r0 + m.shape[0]), slice(c0, c0 + m.shape[1]))
            a_sub = A[sl]
            p_sub = P[sl]
            if op >= 1.0:
                a_sub[m] = 1.0
                p_sub[m] = col
            else:
                a_sub[m] = a_sub[m] * (1.0 - op) + op
                p_sub[m] = p_sub[m] * (1.0 - op) + op * col
    # Exact area integration over each full-resolution pixel.
    A_px = A.reshape(h, S, w, S).mean(axis=(1, 3)).astype(np.float32)
    P_px = P.reshape(h, S, w, S, n_channels).mean(axis=(1, 3)).astype(np.float32)
    if psf_sigma_px > 0:
        A_px = cv2.GaussianBlur(A_px, (0, 0), psf_sigma_px, borderType=cv2.BORDER_CONSTANT)
        P_px = cv2.GaussianBlur(P_px, (0, 0), psf_sigma_px, borderType=cv2.BORDER_CONSTANT)
        P_px = P_px.reshape(h, w, n_channels)
    return TargetSprite(
        iu0=int(iu0),
        iv0=int(iv0),
        radiance_pm=P_px,
        alpha=A_px,
        range_m=rng_m,
        uv_centre=uv_c,
        supersample=S,
    )
