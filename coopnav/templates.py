"""The offline template database of the seed paper (the dashed box of its Figure 3).

The detector starts from a template of the target chosen by the hinted range. The database is
built from labelled frames of *other* flights: for every range bin (default 50–160 m in 10 m
bins) the target is cropped around its truth box with a margin, low-contrast crops are discarded
as the paper does (its Section 5.3: "images with low target contrast with respect to the local
background are discarded"), and the best few per bin are kept.

Contrast (Weber, dark target on a brighter background, dimensionless)::

    contrast = (median(ring) - mean(darkest quarter of the box)) / median(ring)

where *ring* is the band of the crop outside the truth box (dilated by one pixel): the local
background. The darkest quarter of the box approximates the target's body without needing its
mask. ``ring_cv = std(ring) / mean(ring)`` measures background clutter; templates are ranked by
contrast, then by low clutter.

On disk (``format: coopnav-templates``, ``format_version: 1``)::

    <db>/index.yaml        format, version, bins, selection settings, one entry per template
    <db>/r050_00.png ...   8-bit grey crops, one per template

Each index entry carries ``file``, ``range_m``, ``bin_m``, ``width_px``/``height_px``,
``contrast``, ``ring_cv``, ``background``, ``centre_px`` (label centroid in template pixels,
origin at the template's top-left pixel centre), ``box_px`` (truth box in template pixels,
pixel edges), ``sha256`` of the PNG, and ``source`` (flight, folder, vehicle, target, t_ns,
seed). Rebuilding from the same flights gives the same bytes.
"""

from __future__ import annotations

import hashlib
import math
import os
import tempfile
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
import yaml

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "DEFAULT_RANGE_BINS_M",
    "Template",
    "TemplateDatabase",
    "template_contrast",
    "build_template_database",
    "load_template_database",
]

FORMAT = "coopnav-templates"
FORMAT_VERSION = 1
#: Bin edges, m: 50–60, 60–70, …, 150–160.
DEFAULT_RANGE_BINS_M = tuple(float(x) for x in range(50, 161, 10))
INDEX = "index.yaml"


@dataclass(frozen=True)
class Template:
    """One target template.

    Attributes
    ----------
    image : ndarray, shape (h, w), uint8 (read-only)
    range_m : float
        Camera–target distance of the source frame, m.
    bin_m : (float, float)
        Range bin the template belongs to, m.
    contrast : float
        Weber contrast target vs. local background ring (see module docstring).
    ring_cv : float
        Coefficient of variation of the background ring (clutter).
    centre_px : (float, float)
        Labelled target centroid in template pixel coordinates (u right, v down, origin at the
        template's top-left pixel centre): where the tracker should put the target when the
        template matches.
    box_px : (float, float, float, float)
        Truth box ``(u0, v0, u1, v1)`` in template pixel coordinates (pixel edges).
    background : str
        Background class of the source frame.
    source : mapping
        ``flight``, ``folder``, ``vehicle``, ``target``, ``t_ns``, ``seed``.
    file : str
        PNG file name inside the database folder.
    """

    image: np.ndarray
    range_m: float
    bin_m: tuple[float, float]
    contrast: float
    ring_cv: float
    centre_px: tuple[float, float]
    box_px: tuple[float, float, float, float]
    background: str
    source: Mapping[str, Any]
    file: str

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` in px."""
        return int(self.image.shape[1]), int(self.image.shape[0])


@dataclass(frozen=True)
class TemplateDatabase:
    """A loaded template database (immutable).

    Attributes
    ----------
    templates : tuple of Template
        Sorted by bin, then best first.
    range_bins_m : tuple of float
        Bin edges, m.
    settings : mapping
        Selection settings the database was built with.
    path : Path or None
        Folder it was loaded from.
    format_version : int
    """

    templates: tuple[Template, ...]
    range_bins_m: tuple[float, ...]
    settings: Mapping[str, Any] = field(default_factory=dict)
    path: Path | None = None
    format_version: int = FORMAT_VERSION

    def __len__(self) -> int:
        return len(self.templates)

    def bin_index(self, range_m: float) -> int:
        """Index of the bin whose centre is nearest to ``range_m`` (clamped to the ends)."""
        if not math.isfinite(range_m) or range_m <= 0:
            raise ValueError(f"range_m: {range_m!r} must be a positive distance in m")
        edges = np.asarray(self.range_bins_m)
        centres = 0.5 * (edges[:-1] + edges[1:])
        return int(np.argmin(np.abs(centres - range_m)))

    def in_bin(self, range_m: float) -> tuple[Template, ...]:
        """Templates of the bin nearest to ``range_m``, best first (may be empty)."""
        edges = self.range_bins_m
        i = self.bin_index(range_m)
        lo, hi = edges[i], edges[i + 1]
        return tuple(t for t in self.templates if t.bin_m == (lo, hi))

    def select(self, range_m: float) -> Template:
        """The starting template for a hinted range: best of the nearest bin.

        If that bin is empty, the template whose own range is nearest to ``range_m``.

        Raises
        ------
        ValueError
            Empty database or a non-positive range.
        """
        if not self.templates:
            raise ValueError(f"template database {self.path or ''}: no templates")
        same = self.in_bin(range_m)
        if same:
            return same[0]
        return min(self.templates, key=lambda t: (abs(t.range_m - range_m), -t.contrast))


# ------------------------------------------------------------------------------ contrast
def template_contrast(crop: np.ndarray, box_px: tuple[float, float, float, float]):
    """Contrast of a dark target against its local background ring.

    Parameters
    ----------
    crop : ndarray, shape (h, w), uint8 or float
        Image crop around the target.
    box_px : (u0, v0, u1, v1)
        Truth box in crop pixel coordinates (pixel edges).

    Returns
    -------
    contrast : float
        ``(median(ring) - mean(darkest quarter of the box)) / median(ring)``; 0 when the ring
        is black.
    ring_cv : float
        ``std(ring) / mean(ring)``.
    """
    img = np.asarray(crop, dtype=np.float64)
    h, w = img.shape
    c0, r0 = int(round(box_px[0] + 0.5)), int(round(box_px[1] + 0.5))
    c1, r1 = int(round(box_px[2] - 0.5)), int(round(box_px[3] - 0.5))
    if not (0 <= c0 <= c1 < w and 0 <= r0 <= r1 < h):
        raise ValueError(f"box_px: {box_px} does not lie inside the {w}x{h} crop")
    inner = img[r0 : r1 + 1, c0 : c1 + 1].ravel()
    ring_mask = np.ones((h, w), bool)
    ring_mask[max(r0 - 1, 0) : r1 + 2, max(c0 - 1, 0) : c1 + 2] = False
    ring = img[ring_mask]
    if ring.size == 0:
        raise ValueError("crop: no background ring around the box (margin too small)")
    k = max(inner.size // 4, 1)
    dark = np.partition(inner, k - 1)[:k].mean()
    med = float(np.median(ring))
    mean = float(ring.mean())
    contrast = (med - dark) / med if med > 0 else 0.0
    ring_cv = float(ring.std() / mean) if mean > 0 else float("inf")
    return float(contrast), ring_cv


# ------------------------------------------------------------------------------ building
@dataclass(frozen=True)
class _Candidate:
    contrast: float
    ring_cv: float
    range_m: float
    bin_i: int
    crop: np.ndarray
    centre: tuple[float, float]
    box: tuple[float, float, float, float]
    background: str
    source: dict


def _candidates(flight, folder: str, vehicles, edges, margin_px, min_visible_fraction,
                min_contrast, max_ring_cv):
    from coopnav.io import DatasetError

    names = vehicles if vehicles is not None else flight.vehicles
    for veh in names:
        vmeta = flight.vehicle(veh)
        if "cam0" not in vmeta.sensors:
            continue
        try:
            lab = flight.labels(veh)
        except (FileNotFoundError, DatasetError) as exc:
            if vehicles is not None:
                raise ValueError(f"{folder}: no usable labels for {veh}: {exc}") from exc
            continue
        W, H = flight.sensor_yaml(veh, "cam0")["resolution"]
        rng_m = lab["range"]
        ok = (
            (lab["in_fov"] == 1)
            & np.isfinite(lab["box_u0"])
            & (lab["visible_fraction"] >= min_visible_fraction)
            & (lab["background"] != "saturated")
            & (rng_m >= edges[0])
            & (rng_m < edges[-1])
        )
        for i in np.flatnonzero(ok):
            u0 = int(round(lab["box_u0"][i] + 0.5)) - margin_px
            v0 = int(round(lab["box_v0"][i] + 0.5)) - margin_px
            u1 = int(round(lab["box_u1"][i] - 0.5)) + margin_px
            v1 = int(round(lab["box_v1"][i] - 0.5)) + margin_px
            if u0 < 0 or v0 < 0 or u1 >= W or v1 >= H:
                continue  # templates are whole crops: skip targets at the border
            t_ns = int(lab["t_ns"][i])
            img = flight.read_frame(veh, t_ns)
            crop = np.ascontiguousarray(img[v0 : v1 + 1, u0 : u1 + 1])
            box = (lab["box_u0"][i] - u0, lab["box_v0"][i] - v0,
                   lab["box_u1"][i] - u0, lab["box_v1"][i] - v0)
            box = tuple(float(x) for x in box)
            contrast, ring_cv = template_contrast(crop, box)
            if contrast < min_contrast or (max_ring_cv is not None and ring_cv > max_ring_cv):
                continue
            bin_i = int(np.searchsorted(edges, rng_m[i], side="right") - 1)
            yield _Candidate(
                contrast=contrast,
                ring_cv=ring_cv,
                range_m=float(rng_m[i]),
                bin_i=bin_i,
                crop=crop,
                centre=(float(lab["u"][i] - u0), float(lab["v"][i] - v0)),
                box=box,
                background=str(lab["background"][i]),
                source={
                    "flight": flight.meta.scenario,
                    "folder": folder,
                    "vehicle": veh,
                    "target": str(lab["target"][i]),
                    "t_ns": t_ns,
                    "seed": flight.meta.seed,
                },
            )


def _atomic_write(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def build_template_database(
    flight_dirs: Iterable[str | os.PathLike],
    out_dir: str | os.PathLike,
    range_bins: Iterable[float] = DEFAULT_RANGE_BINS_M,
    min_contrast: float = 0.25,
    per_bin: int = 3,
    margin_px: int = 4,
    min_visible_fraction: float = 0.98,
    max_ring_cv: float | None = 0.15,
    min_separation_s: float = 5.0,
    vehicles: Iterable[str] | None = None,
    forbid_seeds: Iterable[int] = (),
) -> TemplateDatabase:
    """Extract, select and write a template database from labelled flights.

    Parameters
    ----------
    flight_dirs : iterable of path-like
        Flight folders (``coopnav.io`` format) with camera labels.
    out_dir : path-like
        Database folder (created; existing ``r*.png`` and ``index.yaml`` are replaced).
    range_bins : iterable of float
        Increasing bin edges, m.
    min_contrast : float
        Crops with a lower contrast are discarded (the paper's low-contrast rule).
    per_bin : int
        Templates kept per bin (highest contrast, then least clutter).
    margin_px : int
        Background margin around the truth box, px.
    min_visible_fraction : float
        Only (almost) unoccluded targets make templates.
    max_ring_cv : float or None
        Discard crops whose background ring is more cluttered than this (None: no limit).
    min_separation_s : float
        Two templates of one bin from the same flight/vehicle/target are at least this far
        apart in time (no near-duplicates).
    vehicles : iterable of str, optional
        Camera vehicles to use (default: every vehicle with a ``cam0`` and labels).
    forbid_seeds : iterable of int
        Seeds that must not appear among the source flights (e.g. the presets' seeds, so the
        database never contains frames of the flights it will be evaluated on).

    Returns
    -------
    TemplateDatabase
        As loaded back from ``out_dir``.

    Raises
    ------
    ValueError
        Bad parameter, a flight with a forbidden seed, or no template survived the selection.
    """
    import cv2

    from coopnav.io import Flight

    edges = np.asarray(list(range_bins), dtype=float)
    if edges.ndim != 1 or edges.size < 2 or not np.all(np.diff(edges) > 0) or edges[0] <= 0:
        raise ValueError(f"range_bins: {list(edges)} must be >= 2 increasing positive edges (m)")
    if not (0.0 <= min_contrast < 1.0):
        raise ValueError(f"min_contrast: {min_contrast!r} must be in [0, 1)")
    if int(per_bin) != per_bin or per_bin < 1:
        raise ValueError(f"per_bin: {per_bin!r} must be a positive integer")
    if int(margin_px) != margin_px or margin_px < 1:
        raise ValueError(f"margin_px: {margin_px!r} must be a positive integer")
    if not (0.0 <= min_visible_fraction <= 1.0):
        raise ValueError(f"min_visible_fraction: {min_visible_fraction!r} must be in [0, 1]")
    if max_ring_cv is not None and not max_ring_cv > 0:
        raise ValueError(f"max_ring_cv: {max_ring_cv!r} must be > 0 or None")
    if not min_separation_s >= 0:
        raise ValueError(f"min_separation_s: {min_separation_s!r} must be >= 0")
    dirs = [Path(d) for d in flight_dirs]
    if not dirs:
        raise ValueError("flight_dirs: no flights given")
    forbidden = {int(s) for s in forbid_seeds}
    veh = tuple(vehicles) if vehicles is not None else None

    cands: list[_Candidate] = []
    for d in dirs:
        flight = Flight.open(d)
        if flight.meta.seed is not None and int(flight.meta.seed) in forbidden:
            raise ValueError(f"{d}: seed {flight.meta.seed} is forbidden (forbid_seeds): "
                             "templates must come from other flights")
        cands.extend(_candidates(flight, d.name, veh, edges, int(margin_px),
                                 min_visible_fraction, min_contrast, max_ring_cv))

    chosen: list[_Candidate] = []
    sep_ns = min_separation_s * 1e9
    for b in range(edges.size - 1):
        pool = sorted((c for c in cands if c.bin_i == b),
                      key=lambda c: (-c.contrast, c.ring_cv, c.source["folder"], c.source["t_ns"]))
        kept: list[_Candidate] = []
        for c in pool:
            key = (c.source["folder"], c.source["vehicle"], c.source["target"])
            if any((k.source["folder"], k.source["vehicle"], k.source["target"]) == key
                   and abs(k.source["t_ns"] - c.source["t_ns"]) < sep_ns for k in kept):
                continue
            kept.append(c)
            if len(kept) == per_bin:
                break
        chosen.extend(kept)
    if not chosen:
        raise ValueError(f"no template survived the selection from {len(cands)} candidate(s) "
                         f"in {len(dirs)} flight(s) (min_contrast={min_contrast}, "
                         f"max_ring_cv={max_ring_cv}); check the flights' labels and ranges")

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("r*_*.png"):
        old.unlink()
    entries = []
    counters: dict[int, int] = {}
    for c in chosen:
        k = counters.get(c.bin_i, 0)
        counters[c.bin_i] = k + 1
        name = f"r{int(round(edges[c.bin_i])):03d}_{k:02d}.png"
        ok, buf = cv2.imencode(".png", c.crop, [cv2.IMWRITE_PNG_COMPRESSION, 9])
        if not ok:
            raise ValueError(f"{name}: PNG encoding failed")
        data = buf.tobytes()
        _atomic_write(out / name, data)
        h, w = c.crop.shape
        entries.append({
            "file": name,
            "range_m": round(c.range_m, 4),
            "bin_m": [float(edges[c.bin_i]), float(edges[c.bin_i + 1])],
            "width_px": int(w),
            "height_px": int(h),
            "contrast": round(c.contrast, 6),
            "ring_cv": round(c.ring_cv, 6),
            "background": c.background,
            "centre_px": [round(c.centre[0], 6), round(c.centre[1], 6)],
            "box_px": [round(x, 6) for x in c.box],
            "sha256": hashlib.sha256(data).hexdigest(),
            "source": c.source,
        })
    from coopnav import __version__

    index = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "created_by": f"coopnav {__version__}",
        "range_bins_m": [float(x) for x in edges],
        "settings": {
            "min_contrast": float(min_contrast),
            "per_bin": int(per_bin),
            "margin_px": int(margin_px),
            "min_visible_fraction": float(min_visible_fraction),
            "max_ring_cv": None if max_ring_cv is None else float(max_ring_cv),
            "min_separation_s": float(min_separation_s),
            "contrast": "(median(ring) - mean(darkest quarter of box)) / median(ring)",
        },
        "sources": sorted({d.name for d in dirs}),
        "templates": entries,
    }
    text = "# coopnav template database (see coopnav/templates.py)\n" + yaml.safe_dump(
        index, sort_keys=False, default_flow_style=None, width=100
    )
    _atomic_write(out / INDEX, text.encode())
    return load_template_database(out)


# ------------------------------------------------------------------------------ loading
def _need(d: Mapping, key: str, where: str, types):
    if key not in d:
        raise ValueError(f"{where}: missing key {key!r}")
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, types):
        raise ValueError(f"{where}: {key} has the wrong type ({type(v).__name__})")
    return v


def load_template_database(path: str | os.PathLike | None = None) -> TemplateDatabase:
    """Load and check a template database.

    Parameters
    ----------
    path : path-like, optional
        The database folder or its ``index.yaml``; default: the shipped database
        ``data/templates`` (:func:`coopnav.paths.data_path`).

    Raises
    ------
    ValueError
        Naming the file (and key) for a missing/unreadable index or PNG, a wrong format or
        version, a size or checksum mismatch, or inconsistent ranges.
    """
    import cv2

    if path is None:
        from coopnav.paths import data_path

        path = data_path("templates")
    p = Path(path)
    folder = p.parent if p.name == INDEX else p
    idx = folder / INDEX
    if not idx.is_file():
        raise ValueError(f"{idx}: template database index not found")
    try:
        d = yaml.safe_load(idx.read_text())
    except yaml.YAMLError as exc:
        raise ValueError(f"{idx}: not valid YAML: {exc}") from None
    if not isinstance(d, Mapping):
        raise ValueError(f"{idx}: expected a mapping at the top level")
    if d.get("format") != FORMAT:
        raise ValueError(f"{idx}: format is {d.get('format')!r}, expected {FORMAT!r}")
    ver = _need(d, "format_version", str(idx), int)
    if ver != FORMAT_VERSION:
        raise ValueError(f"{idx}: format_version {ver} is not supported (this is "
                         f"{FORMAT_VERSION})")
    edges = _need(d, "range_bins_m", str(idx), list)
    try:
        edges_t = tuple(float(x) for x in edges)
    except (TypeError, ValueError):
        raise ValueError(f"{idx}: range_bins_m must be numbers") from None
    if len(edges_t) < 2 or any(b <= a for a, b in zip(edges_t, edges_t[1:])):
        raise ValueError(f"{idx}: range_bins_m must be increasing edges")
    entries = _need(d, "templates", str(idx), list)
    out = []
    for k, e in enumerate(entries):
        where = f"{idx}: templates[{k}]"
        if not isinstance(e, Mapping):
            raise ValueError(f"{where}: expected a mapping")
        name = _need(e, "file", where, str)
        if "/" in name or "\\" in name or name.startswith("."):
            raise ValueError(f"{where}: file {name!r} must be a plain file name")
        f = folder / name
        if not f.is_file():
            raise ValueError(f"{f}: template image listed in {INDEX} is missing")
        data = f.read_bytes()
        sha = e.get("sha256")
        if sha is not None and hashlib.sha256(data).hexdigest() != sha:
            raise ValueError(f"{f}: sha256 does not match {INDEX} (file changed?)")
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None or img.dtype != np.uint8 or img.ndim != 2:
            raise ValueError(f"{f}: not an 8-bit grey PNG")
        w = _need(e, "width_px", where, int)
        h = _need(e, "height_px", where, int)
        if img.shape != (h, w):
            raise ValueError(f"{f}: image is {img.shape[1]}x{img.shape[0]} px, {INDEX} says "
                             f"{w}x{h}")
        rng_m = float(_need(e, "range_m", where, (int, float)))
        bin_m = tuple(float(x) for x in _need(e, "bin_m", where, list))
        if len(bin_m) != 2 or not bin_m[0] <= rng_m < bin_m[1] or bin_m[0] not in edges_t:
            raise ValueError(f"{where}: range_m {rng_m} is not inside its bin_m {list(bin_m)}")
        centre = tuple(float(x) for x in _need(e, "centre_px", where, list))
        box = tuple(float(x) for x in _need(e, "box_px", where, list))
        if len(centre) != 2 or len(box) != 4:
            raise ValueError(f"{where}: centre_px needs 2 values and box_px 4")
        if not (-0.5 <= centre[0] <= w - 0.5 and -0.5 <= centre[1] <= h - 0.5):
            raise ValueError(f"{where}: centre_px {list(centre)} lies outside the {w}x{h} image")
        img.setflags(write=False)
        out.append(Template(
            image=img,
            range_m=rng_m,
            bin_m=(bin_m[0], bin_m[1]),
            contrast=float(_need(e, "contrast", where, (int, float))),
            ring_cv=float(_need(e, "ring_cv", where, (int, float))),
            centre_px=(centre[0], centre[1]),
            box_px=(box[0], box[1], box[2], box[3]),
            background=str(e.get("background", "")),
            source=MappingProxyType(dict(e.get("source") or {})),
            file=name,
        ))
    out.sort(key=lambda t: (t.bin_m, -t.contrast, t.ring_cv))
    return TemplateDatabase(
        templates=tuple(out),
        range_bins_m=edges_t,
        settings=MappingProxyType(dict(d.get("settings") or {})),
        path=folder,
        format_version=ver,
    )
