"""A whole flight on disk: metadata, writer and lazily-loading reader (DESIGN §4).

``FlightWriter(root)`` writes ``flight.yaml``, every table, every ``sensor.yaml`` and the PNG
frames, each atomically and deterministically, and checks each one with the same rules the
reader applies. ``Flight.open(root)`` parses and checks ``flight.yaml`` into frozen dataclasses
(:class:`FlightMeta`, :class:`VehicleMeta` …) and loads tables on first use, caching them as
read-only arrays; every problem is a :class:`~coopnav.io.schema.DatasetError` naming the file
(relative to the flight root), the line and the field.

Streams of a vehicle are addressed by name: ``imu0``, ``mag0``, ``baro0``, ``ahrs0``, ``cam0``,
``gnss0/fix``, ``gnss0/raw``, ``groundtruth``, ``groundtruth/clock``, ``groundtruth/cam0``
(see :func:`coopnav.io.schema.resolve_stream`).
"""

from __future__ import annotations

import os
import struct
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from types import MappingProxyType
from typing import Any

import numpy as np

from coopnav.geodesy import Origin
from coopnav.io.csvio import atomic_write_bytes, read_table, write_table
from coopnav.io.schema import (
    DEFAULT_UNITS,
    FORMAT_NAME,
    FORMAT_VERSION,
    IMAGE_MARGIN_PX,
    SENSOR_YAML_KIND,
    DatasetError,
    resolve_stream,
    sensor_prefix,
)
from coopnav.io.yamlio import (
    check_yaml_data,
    check_yaml_file,
    dotted,
    line_of,
    read_yaml,
    write_yaml,
)

__all__ = [
    "GeneratorMeta",
    "GpsTime",
    "VehicleMeta",
    "RelativeMeta",
    "LinkMeta",
    "FlightMeta",
    "FlightWriter",
    "Flight",
    "flight_semantic_errors",
    "label_pixel_limits",
    "png_header",
    "read_flight_meta",
    "check_flight_meta",
    "label_errors",
    "frame_subset_errors",
    "PNG_COMPRESSION",
    "thaw",
]

FLIGHT_YAML = "flight.yaml"
#: the optional city model at the flight's root (YAML kind ``city_map``)
CITY_MAP_YAML = "map.yaml"
#: zlib level of the PNG writer. Level 1 encodes a 752x480 frame in ~9 ms against ~40 ms at
#: OpenCV's default (6) for ~15 % more bytes: the simulator writes hundreds of frames per flight.
PNG_COMPRESSION = 1


# ----------------------------------------------------------------------------------- metadata
def _freeze(v: Any) -> Any:
    if isinstance(v, Mapping):
        return MappingProxyType({str(k): _freeze(x) for k, x in v.items()})
    if isinstance(v, (list, tuple)):
        return tuple(_freeze(x) for x in v)
    return v


def thaw(v: Any) -> Any:
    """A plain, mutable copy (dicts and lists) of a frozen ``flight.yaml`` value such as
    :attr:`FlightMeta.truth`."""
    if isinstance(v, Mapping):
        return {k: thaw(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [thaw(x) for x in v]
    return v


@dataclass(frozen=True)
class GeneratorMeta:
    """Program that wrote the flight (simulator or log converter) and its version."""

    name: str
    version: str


@dataclass(frozen=True)
class GpsTime:
    """GPS time: continuous week number and time of week, s."""

    week: int
    tow_s: float


@dataclass(frozen=True)
class VehicleMeta:
    """One vehicle: folder name, role, sensor folders present, camera targets."""

    name: str
    role: str
    sensors: tuple[str, ...]
    targets: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "sensors", tuple(self.sensors))
        object.__setattr__(self, "targets", tuple(self.targets))

    def sensors_of(self, prefix: str) -> tuple[str, ...]:
        """Declared sensors of a type (``cam`` → ``("cam0",)``)."""
        return tuple(s for s in self.sensors if sensor_prefix(s) == prefix)


@dataclass(frozen=True)
class RelativeMeta:
    """A relative-position file: rover minus base; ``file`` defaults to
    ``relative/<base>__<rover>.csv``."""

    base: str
    rover: str
    file: str = ""

    def __post_init__(self) -> None:
        if not self.file:
            object.__setattr__(self, "file", f"relative/{self.base}__{self.rover}.csv")


@dataclass(frozen=True)
class LinkMeta:
    """A data-link file from ``src`` to ``dst`` (``from``/``to`` in flight.yaml); ``file``
    defaults to ``links/<src>__<dst>.csv``."""

    src: str
    dst: str
    file: str = ""

    def __post_init__(self) -> None:
        if not self.file:
            object.__setattr__(self, "file", f"links/{self.src}__{self.dst}.csv")


@dataclass(frozen=True)
class FlightMeta:
    """Parsed ``flight.yaml``. Construction checks it with the reader's rules (ValueError).

    Attributes
    ----------
    scenario : str
    seed : int or None
        Seed of the simulation (None for a real flight).
    duration_s : float
    gps_start : GpsTime
        GPS time of ``t_ns = 0``.
    origin : coopnav.geodesy.Origin
        Origin of the NED frame ``n``.
    vehicles : tuple of VehicleMeta
    generator : GeneratorMeta
    relative : tuple of RelativeMeta
    links : tuple of LinkMeta
    units : mapping
        Informative units table (read-only).
    truth : mapping
        Free-form scenario truth (read-only, nested mappings/tuples).
    format_version : int
    images : bool
        False for a geometry-only flight (frames listed in cam<k>/data.csv, no PNGs).
    """

    scenario: str
    seed: int | None
    duration_s: float
    gps_start: GpsTime
    origin: Origin
    vehicles: tuple[VehicleMeta, ...]
    generator: GeneratorMeta
    relative: tuple[RelativeMeta, ...] = ()
    links: tuple[LinkMeta, ...] = ()
    units: Mapping[str, str] = field(default_factory=lambda: dict(DEFAULT_UNITS))
    truth: Mapping[str, Any] = field(default_factory=dict)
    format_version: int = FORMAT_VERSION
    images: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "vehicles", tuple(self.vehicles))
        object.__setattr__(self, "relative", tuple(self.relative))
        object.__setattr__(self, "links", tuple(self.links))
        object.__setattr__(self, "units", _freeze(self.units))
        object.__setattr__(self, "truth", _freeze(self.truth))
        d = self.to_dict()
        _, errs = check_yaml_data(d, "flight", file=FLIGHT_YAML)
        errs += flight_semantic_errors(d, None, FLIGHT_YAML)
        if errs:
            raise errs[0]

    @property
    def vehicle_names(self) -> tuple[str, ...]:
        return tuple(v.name for v in self.vehicles)

    def vehicle(self, name: str) -> VehicleMeta:
        """The vehicle called ``name`` (ValueError naming the known ones)."""
        for v in self.vehicles:
            if v.name == name:
                return v
        raise ValueError(f"vehicle {name!r}: not in flight.yaml (vehicles: "
                         f"{list(self.vehicle_names)})")

    def to_dict(self) -> dict:
        """Plain mapping in flight.yaml form."""
        return {
            "format": FORMAT_NAME,
            "format_version": self.format_version,
            "generator": {"name": self.generator.name, "version": self.generator.version},
            "scenario": self.scenario,
            "seed": self.seed,
            "duration_s": self.duration_s,
            "gps_start": {"week": self.gps_start.week, "tow_s": self.gps_start.tow_s},
            "origin": {"lat_deg": self.origin.lat_deg, "lon_deg": self.origin.lon_deg,
                       "h_m": self.origin.h_m},
            "vehicles": [{"name": v.name, "role": v.role, "sensors": list(v.sensors),
                          "targets": list(v.targets)} for v in self.vehicles],
            "relative": [{"base": r.base, "rover": r.rover, "file": r.file}
                         for r in self.relative],
            "links": [{"from": k.src, "to": k.dst, "file": k.file} for k in self.links],
            "images": bool(self.images),
            "units": thaw(self.units),
            "truth": thaw(self.truth),
        }

    @classmethod
    def from_dict(cls, d: Mapping) -> FlightMeta:
        """From a flight.yaml mapping already checked by :func:`check_yaml_data`."""
        return cls(
            scenario=d["scenario"],
            seed=d["seed"],
            duration_s=float(d["duration_s"]),
            gps_start=GpsTime(int(d["gps_start"]["week"]), float(d["gps_start"]["tow_s"])),
            origin=Origin(float(d["origin"]["lat_deg"]), float(d["origin"]["lon_deg"]),
                          float(d["origin"]["h_m"])),
            vehicles=tuple(VehicleMeta(v["name"], v["role"], tuple(v["sensors"]),
                                       tuple(v.get("targets") or ())) for v in d["vehicles"]),
            generator=GeneratorMeta(d["generator"]["name"], d["generator"]["version"]),
            relative=tuple(RelativeMeta(r["base"], r["rover"], r["file"])
                           for r in d.get("relative") or ()),
            links=tuple(LinkMeta(k["from"], k["to"], k["file"]) for k in d.get("links") or ()),
            units=d.get("units") or dict(DEFAULT_UNITS),
            truth=d.get("truth") or {},
            format_version=int(d["format_version"]),
            images=bool(d.get("images", True)),
        )


def _safe_rel_path(p: str) -> bool:
    pp = PurePosixPath(p)
    return bool(p) and "\\" not in p and not pp.is_absolute() and ".." not in pp.parts


def flight_semantic_errors(d: Mapping, lines: Mapping | None, file: str) -> list[DatasetError]:
    """Checks of flight.yaml that span keys: unique names, references to declared vehicles,
    safe file paths, units that contradict the format.

    Parameters
    ----------
    d : mapping
        flight.yaml data after :func:`check_yaml_data` (entries that failed it are None).
    lines : mapping or None
        Key path → line.
    file : str
    """
    errs: list[DatasetError] = []

    def err(path: tuple, msg: str) -> None:
        errs.append(DatasetError(file, line_of(lines, path), dotted(path), msg))

    vehicles = [v for v in (d.get("vehicles") or []) if isinstance(v, dict)]
    if isinstance(d.get("vehicles"), list) and not d["vehicles"]:
        err(("vehicles",), "at least one vehicle is needed")
    names: list[str] = []
    for i, v in enumerate(vehicles):
        name = v.get("name")
        if name is None:
            continue
        if name in names:
            err(("vehicles", i, "name"), f"duplicate vehicle name {name!r}")
        names.append(name)
    for i, v in enumerate(vehicles):
        sensors = v.get("sensors") or []
        seen: set = set()
        for j, s in enumerate(sensors):
            if s in seen:
                err(("vehicles", i, "sensors", j), f"sensor {s!r} listed twice")
            seen.add(s)
        for j, t in enumerate(v.get("targets") or []):
            if t == v.get("name"):
                err(("vehicles", i, "targets", j), "a vehicle cannot target itself")
            elif t not in names:
                err(("vehicles", i, "targets", j), f"{t!r} is not a vehicle of this flight "
                    f"({names})")
    files: set = set()
    for key, a, b, folder in (("relative", "base", "rover", "relative"),
                              ("links", "from", "to", "links")):
        pairs: set = set()
        for i, r in enumerate(d.get(key) or []):
            if not isinstance(r, dict):
                continue
            for role in (a, b):
                if r.get(role) is not None and r[role] not in names:
                    err((key, i, role), f"{r[role]!r} is not a vehicle of this flight ({names})")
            if r.get(a) is not None and r.get(a) == r.get(b):
                err((key, i, b), f"{a} and {b} are the same vehicle")
            pair = (r.get(a), r.get(b))
            if pair in pairs:
                err((key, i), f"{a}/{b} pair {pair} listed twice")
            pairs.add(pair)
            f = r.get("file")
            if f is None:
                continue
            if not _safe_rel_path(f) or not f.endswith(".csv"):
                err((key, i, "file"), f"{f!r} must be a relative path to a .csv file inside "
                    "the flight folder")
            elif PurePosixPath(f).parts[0] != folder:
                err((key, i, "file"), f"{f!r} must be inside {folder}/")
            elif f in files:
                err((key, i, "file"), f"{f!r} is used twice")
            files.add(f)
    units = d.get("units")
    if isinstance(units, Mapping):
        for k, v in units.items():
            if k in DEFAULT_UNITS and v != DEFAULT_UNITS[k]:
                err(("units", k), f"this format stores {k} in {DEFAULT_UNITS[k]!r}, "
                    f"flight.yaml says {v!r}")
    return errs


# -------------------------------------------------------------------------------- PNG helpers
_PNG_SIG = b"\x89PNG\r\n\x1a\n"


def png_header(path: str | os.PathLike) -> tuple[int, int, int, int] | None:
    """``(width, height, bit_depth, colour_type)`` from a PNG's IHDR without decoding it;
    None if the file is not a PNG (or is truncated)."""
    with open(path, "rb") as f:
        head = f.read(26)
    if len(head) < 26 or head[:8] != _PNG_SIG or head[12:16] != b"IHDR":
        return None
    w, h = struct.unpack(">II", head[16:24])
    return int(w), int(h), head[24], head[25]


def _encode_png(image: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION])
    if not ok:
        raise ValueError("image: PNG encoding failed")
    return buf.tobytes()


def label_pixel_limits(width: int, height: int) -> dict[str, tuple[float, float]]:
    """Ranges of the label pixel columns for an image of ``width`` x ``height`` px
    (pixel centres at integers, so the image spans [-0.5, size - 0.5], plus a margin)."""
    m = IMAGE_MARGIN_PX
    lu = (-0.5 - m, width - 0.5 + m)
    lv = (-0.5 - m, height - 0.5 + m)
    return {"u": lu, "box_u0": lu, "box_u1": lu, "v": lv, "box_v0": lv, "box_v1": lv}


def _rel(root: Path, path: Path) -> str:
    try:
        return path.relative_to(root).as_posix()
    except ValueError:
        return str(path)


# ------------------------------------------------------------------------------------- writer
class FlightWriter:
    """Writes one flight folder. Every method checks what it writes (DatasetError otherwise)
    and writes atomically; the same inputs give the same bytes.

    Parameters
    ----------
    root : path-like
        The flight folder (created).
    fsync : bool
        fsync every file before its rename (turn off for throw-away test flights).
    """

    def __init__(self, root: str | os.PathLike, *, fsync: bool = True):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.fsync = fsync
        self._resolution: dict[tuple[str, str], tuple[int, int]] = {}

    def _path(self, rel: str) -> Path:
        return self.root / rel

    def write_meta(self, meta: FlightMeta) -> Path:
        """Write ``flight.yaml``."""
        if not isinstance(meta, FlightMeta):
            raise TypeError(f"meta: expected FlightMeta, got {type(meta).__name__}")
        return write_yaml(self._path(FLIGHT_YAML), "flight", meta.to_dict(), name=FLIGHT_YAML,
                          fsync=self.fsync)

    def write_city_map(self, data: Mapping[str, Any]) -> Path:
        """Write ``map.yaml`` (the city model, :func:`read_city_map`)."""
        return write_yaml(self._path(CITY_MAP_YAML), "city_map", data, name=CITY_MAP_YAML, fsync=self.fsync)

    def write_table(self, vehicle: str, stream: str, columns: Mapping[str, Any]) -> Path:
        """Write ``<vehicle>/<stream file>``; for ``cam<k>`` the ``filename`` column may be
        omitted (it becomes ``<t_ns>.png``)."""
        rel_in_vehicle, kind = resolve_stream(stream)
        if kind.name == "cam" and "filename" not in columns:
            t = np.asarray(columns["t_ns"])
            columns = {**columns, "filename": [f"{int(x)}.png" for x in t]}
        rel = f"{vehicle}/{rel_in_vehicle}"
        return write_table(self._path(rel), kind, columns, name=rel, fsync=self.fsync)

    def write_relative(self, base: str, rover: str, columns: Mapping[str, Any],
                       file: str | None = None) -> Path:
        """Write ``relative/<base>__<rover>.csv`` (or ``file``)."""
        rel = file or RelativeMeta(base, rover).file
        return write_table(self._path(rel), "relative", columns, name=rel, fsync=self.fsync)

    def write_link(self, src: str, dst: str, columns: Mapping[str, Any],
                   file: str | None = None) -> Path:
        """Write ``links/<src>__<dst>.csv`` (or ``file``)."""
        rel = file or LinkMeta(src, dst).file
        return write_table(self._path(rel), "link", columns, name=rel, fsync=self.fsync)

    def write_labels(self, vehicle: str, columns: Mapping[str, Any],
                     camera: str = "cam0") -> Path:
        """Write ``labels/<vehicle>/<camera>.csv`` (pixel ranges from the camera's resolution
        when its sensor.yaml was written by this writer)."""
        rel = f"labels/{vehicle}/{camera}.csv"
        res = self._resolution.get((vehicle, camera))
        limits = label_pixel_limits(*res) if res else None
        return write_table(self._path(rel), "labels", columns, name=rel, limits=limits,
                           fsync=self.fsync)

    def write_sensor_yaml(self, vehicle: str, sensor: str, data: Mapping[str, Any]) -> Path:
        """Write ``<vehicle>/<sensor>/sensor.yaml`` (``sensor_type`` may be omitted)."""
        prefix = sensor_prefix(sensor)
        kind_name, _ = SENSOR_YAML_KIND[prefix]
        stype = {"imu": "imu", "cam": "camera", "mag": "magnetometer", "baro": "barometer",
                 "gnss": "gnss", "ahrs": "ahrs"}[prefix]
        data = {"sensor_type": stype, **data}
        rel = f"{vehicle}/{sensor}/sensor.yaml"
        path = write_yaml(self._path(rel), kind_name, data, name=rel, fsync=self.fsync)
        if prefix == "cam":
            w, h = data["resolution"]
            self._resolution[(vehicle, sensor)] = (int(w), int(h))
        return path

    def write_groundtruth_camera(self, vehicle: str, data: Mapping[str, Any],
                                 camera: str = "cam0") -> Path:
        """Write ``<vehicle>/groundtruth/<camera>.yaml`` (T_BS_true, time offset, jitter)."""
        rel = f"{vehicle}/groundtruth/{camera}.yaml"
        return write_yaml(self._path(rel), "groundtruth_camera", data, name=rel,
                          fsync=self.fsync)

    def write_frame(self, vehicle: str, t_ns: int, image: np.ndarray,
                    camera: str = "cam0") -> str:
        """Write ``<vehicle>/<camera>/data/<t_ns>.png`` (grey uint8, lossless PNG).

        Returns
        -------
        str
            The file name (for the ``filename`` column of cam data.csv).
        """
        if isinstance(t_ns, bool) or not isinstance(t_ns, (int, np.integer)):
            raise ValueError(f"t_ns: frame timestamps are integer ns, got {t_ns!r}")
        img = np.asarray(image)
        if img.dtype != np.uint8 or img.ndim != 2:
            raise ValueError(f"image: expected a 2-D uint8 grey image, got {img.dtype} "
                             f"shape {img.shape}")
        name = f"{int(t_ns)}.png"
        rel = f"{vehicle}/{camera}/data/{name}"
        res = self._resolution.get((vehicle, camera))
        if res is not None and (img.shape[1], img.shape[0]) != res:
            raise DatasetError(rel, None, None, f"image is {img.shape[1]}x{img.shape[0]} px, "
                               f"{vehicle}/{camera}/sensor.yaml says {res[0]}x{res[1]}")
        atomic_write_bytes(self._path(rel), _encode_png(img), fsync=self.fsync)
        return name


# ------------------------------------------------------------------------------------- reader
def _frozen(cols: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    for a in cols.values():
        a.setflags(write=False)
    return cols


class Flight:
    """A flight folder opened for reading. Use :meth:`open`.

    Tables are loaded on first use and cached; the arrays are read-only (shared by every
    caller), and each call returns a new dict.
    """

    def __init__(self, root: Path, meta: FlightMeta):
        self.root = Path(root)
        self.meta = meta
        self._tables: dict[tuple, dict[str, np.ndarray]] = {}
        self._yaml: dict[tuple, dict] = {}

    @classmethod
    def open(cls, root: str | os.PathLike) -> Flight:
        """Open a flight folder: parse and check ``flight.yaml``.

        Raises
        ------
        DatasetError
            Missing folder or flight.yaml, or the first problem in flight.yaml (line, key).
        """
        root = Path(root)
        if not root.is_dir():
            raise DatasetError(str(root), None, None, "not a folder")
        meta = read_flight_meta(root)
        return cls(root, meta)

    # -- identity
    @property
    def vehicles(self) -> tuple[str, ...]:
        """Vehicle names, in flight.yaml order."""
        return self.meta.vehicle_names

    def vehicle(self, name: str) -> VehicleMeta:
        return self.meta.vehicle(name)

    def rel(self, path: Path) -> str:
        """Path relative to the flight root, as used in errors."""
        return _rel(self.root, path)

    # -- tables
    def stream_path(self, vehicle: str, stream: str) -> Path:
        """File of a vehicle's stream; ValueError if the vehicle or its sensor is undeclared."""
        v = self.vehicle(vehicle)
        rel_in_vehicle, _ = resolve_stream(stream)
        top = rel_in_vehicle.split("/")[0]
        if top != "groundtruth" and top not in v.sensors:
            raise ValueError(f"vehicle {vehicle!r} has no sensor {top!r} (declared: "
                             f"{list(v.sensors)})")
        return self.root / vehicle / rel_in_vehicle

    def _cached(self, key: tuple, path: Path, kind: str, limits=None) -> dict[str, np.ndarray]:
        if key not in self._tables:
            self._tables[key] = _frozen(read_table(path, kind, name=self.rel(path),
                                                   limits=limits))
        return dict(self._tables[key])

    def table(self, vehicle: str, stream: str) -> dict[str, np.ndarray]:
        """A vehicle's table, e.g. ``table("chief", "imu0")``, ``table("son", "gnss0/raw")``."""
        path = self.stream_path(vehicle, stream)
        _, kind = resolve_stream(stream)
        key = ("stream", vehicle, stream)
        fresh = key not in self._tables
        cols = self._cached(key, path, kind.name)
        if fresh and kind.name == "groundtruth_cam":
            cam = stream.split("/")[1]
            errs = frame_subset_errors(cols["t_ns"], self.frame_times(vehicle, cam),
                                       self.rel(path), f"{vehicle}/{cam}/data.csv")
            if errs:
                del self._tables[key]
                raise errs[0]
        return cols

    def relative(self, base: str, rover: str) -> dict[str, np.ndarray]:
        """Relative position rover minus base (``relative/<base>__<rover>.csv``)."""
        for r in self.meta.relative:
            if r.base == base and r.rover == rover:
                return self._cached(("relative", base, rover), self.root / r.file, "relative")
        raise ValueError(f"relative {base}->{rover}: not in flight.yaml (relative: "
                         f"{[(r.base, r.rover) for r in self.meta.relative]})")

    def link(self, src: str, dst: str) -> dict[str, np.ndarray]:
        """Data-link messages from ``src`` received by ``dst``."""
        for k in self.meta.links:
            if k.src == src and k.dst == dst:
                return self._cached(("link", src, dst), self.root / k.file, "link")
        raise ValueError(f"link {src}->{dst}: not in flight.yaml (links: "
                         f"{[(k.src, k.dst) for k in self.meta.links]})")

    def labels(self, vehicle: str, camera: str = "cam0") -> dict[str, np.ndarray]:
        """Truth labels of a vehicle's camera (pixels checked against its resolution, targets
        against flight.yaml, timestamps against the frame list)."""
        v = self.vehicle(vehicle)
        if camera not in v.sensors:
            raise ValueError(f"vehicle {vehicle!r} has no camera {camera!r}")
        w, h = self.sensor_yaml(vehicle, camera)["resolution"]
        path = self.root / "labels" / vehicle / f"{camera}.csv"
        key = ("labels", vehicle, camera)
        fresh = key not in self._tables
        cols = self._cached(key, path, "labels", limits=label_pixel_limits(w, h))
        if fresh:
            errs = label_errors(cols, v, self.vehicles, self.frame_times(vehicle, camera),
                                self.rel(path), f"{vehicle}/{camera}/data.csv")
            if errs:
                del self._tables[key]
                raise errs[0]
        return cols

    # -- YAML
    def sensor_yaml(self, vehicle: str, sensor: str) -> dict:
        """A sensor's checked ``sensor.yaml`` (T_BS as a read-only (4, 4) array)."""
        v = self.vehicle(vehicle)
        if sensor not in v.sensors:
            raise ValueError(f"vehicle {vehicle!r} has no sensor {sensor!r} (declared: "
                             f"{list(v.sensors)})")
        key = ("sensor", vehicle, sensor)
        if key not in self._yaml:
            path = self.root / vehicle / sensor / "sensor.yaml"
            kind_name, _ = SENSOR_YAML_KIND[sensor_prefix(sensor)]
            self._yaml[key] = read_yaml(path, kind_name, name=self.rel(path))
        return dict(self._yaml[key])

    def city_map(self) -> dict | None:
        """The checked ``map.yaml`` (the city model), or None when the flight has none."""
        path = self.root / CITY_MAP_YAML
        if not path.is_file():
            return None
        key = ("city_map",)
        if key not in self._yaml:
            self._yaml[key] = read_yaml(path, "city_map", name=self.rel(path))
        return dict(self._yaml[key])

    def groundtruth_camera(self, vehicle: str, camera: str = "cam0") -> dict:
        """``<vehicle>/groundtruth/<camera>.yaml``: T_BS_true, time_offset_true_s,
        jitter_std_s."""
        self.vehicle(vehicle)
        key = ("gtcam", vehicle, camera)
        if key not in self._yaml:
            path = self.root / vehicle / "groundtruth" / f"{camera}.yaml"
            self._yaml[key] = read_yaml(path, "groundtruth_camera", name=self.rel(path))
        return dict(self._yaml[key])

    def camera(self, vehicle: str, camera: str = "cam0"):
        """The camera's intrinsics as a :class:`vision.camera.PinholeCamera`."""
        from vision.camera import PinholeCamera

        y = self.sensor_yaml(vehicle, camera)
        (w, h), (fu, fv, cu, cv) = y["resolution"], y["intrinsics"]
        return PinholeCamera(w, h, fu, fv, cu, cv, dist=tuple(y["distortion_coefficients"]))

    # -- frames
    def frame_times(self, vehicle: str, camera: str = "cam0") -> np.ndarray:
        """Frame timestamps (int64 ns, increasing, read-only)."""
        return self.table(vehicle, camera)["t_ns"]

    def frame_path(self, vehicle: str, t_ns: int, camera: str = "cam0") -> Path:
        """Image file of the frame stamped exactly ``t_ns`` (an integer: no float look-up)."""
        if isinstance(t_ns, bool) or not isinstance(t_ns, (int, np.integer)):
            raise ValueError(f"t_ns: frame timestamps are integer ns, got {t_ns!r}")
        cols = self.table(vehicle, camera)
        t = cols["t_ns"]
        i = int(np.searchsorted(t, t_ns))
        if i >= len(t) or t[i] != t_ns:
            raise ValueError(f"t_ns: no frame at {int(t_ns)} ns in {vehicle}/{camera}/data.csv")
        return self.root / vehicle / camera / "data" / str(cols["filename"][i])

    def read_frame(self, vehicle: str, t_ns: int, camera: str = "cam0") -> np.ndarray:
        """The frame as a grey uint8 image, shape (height, width).

        Raises
        ------
        DatasetError
            Naming the image file if it is missing, unreadable, or not of the resolution in
            the camera's sensor.yaml.
        """
        import cv2

        path = self.frame_path(vehicle, t_ns, camera)
        rel = self.rel(path)
        try:
            buf = np.fromfile(path, dtype=np.uint8)
        except FileNotFoundError:
            raise DatasetError(rel, None, None, "missing image file (listed in "
                               f"{vehicle}/{camera}/data.csv)") from None
        img = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE) if buf.size else None
        if img is None:
            raise DatasetError(rel, None, None, "unreadable image")
        w, h = self.sensor_yaml(vehicle, camera)["resolution"]
        if img.shape != (h, w):
            raise DatasetError(rel, None, None, f"image is {img.shape[1]}x{img.shape[0]} px, "
                               f"{vehicle}/{camera}/sensor.yaml resolution is {w}x{h}")
        return img


def read_flight_meta(root: str | os.PathLike) -> FlightMeta:
    """Parse and check ``<root>/flight.yaml`` (raises the first DatasetError)."""
    meta, errs = check_flight_meta(root)
    if errs:
        raise errs[0]
    return meta


def check_flight_meta(root: str | os.PathLike) -> tuple[FlightMeta | None, list[DatasetError]]:
    """``(meta or None, all errors)`` of ``<root>/flight.yaml``; never raises DatasetError."""
    path = Path(root) / FLIGHT_YAML
    d, errs, lines = check_yaml_file(path, "flight", name=FLIGHT_YAML)
    if d is None:
        return None, errs
    errs = errs + flight_semantic_errors(d, lines, FLIGHT_YAML)
    errs.sort(key=lambda e: (e.line is None, e.line or 0))
    if errs:
        return None, errs
    try:
        return FlightMeta.from_dict(d), []
    except ValueError as exc:  # Origin's own checks, kept as a located error
        return None, [DatasetError(FLIGHT_YAML, line_of(lines, ("origin",)), "origin", str(exc))]


# ------------------------------------------------------------------------- cross-file checks
def frame_subset_errors(t: np.ndarray, frames: np.ndarray, file: str,
                        frames_file: str) -> list[DatasetError]:
    """Rows whose ``t_ns`` is not a frame timestamp (first offending line)."""
    ok = np.isin(t, frames)
    bad = np.flatnonzero(~ok)
    if bad.size:
        i = int(bad[0])
        return [DatasetError(file, i + 2, "t_ns", f"{int(t[i])} is not a frame timestamp of "
                             f"{frames_file}")]
    return []


def label_errors(cols: Mapping[str, np.ndarray], vehicle: VehicleMeta, names: tuple[str, ...],
                 frames: np.ndarray | None, file: str, frames_file: str) -> list[DatasetError]:
    """Label rows referring to an undeclared target or to no frame."""
    errs = []
    allowed = set(vehicle.targets) if vehicle.targets else set(names) - {vehicle.name}
    tgt = cols["target"]
    if tgt.size:
        bad = np.flatnonzero(~np.isin(tgt, np.array(sorted(allowed) or [""])))
        if bad.size:
            i = int(bad[0])
            errs.append(DatasetError(file, i + 2, "target", f"{str(tgt[i])!r} is not a target "
                                     f"of {vehicle.name} in flight.yaml ({sorted(allowed)})"))
    if frames is not None:
        errs += frame_subset_errors(cols["t_ns"], frames, file, frames_file)
    errs.sort(key=lambda e: e.line or 0)
    return errs
