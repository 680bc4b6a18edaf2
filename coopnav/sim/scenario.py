"""Scenario files: what a flight is made of (vehicles, motion, sensors, GNSS, link, scene).

A scenario is YAML data under ``data/scenarios/`` (the presets ``ft1``, ``ft2``, ``ft3``,
``ft1-2dep``, ``canyon``) or any file a user writes; ``docs/scenarios.md`` documents every key.
This module parses it into frozen dataclasses, validating every value: a bad one raises
:class:`coopnav.config.ConfigError` (a ``ValueError``) naming the file, the line and the key.
"""

from __future__ import annotations

import copy
import re
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from vision.camera import PinholeCamera

from ..config import ConfigError, Section, load_yaml_section
from ..geodesy import Origin
from ..paths import data_path
from .sensors import AhrsParams, BaroParams, CameraTiming, ImuParams, LinkParams, MagParams

__all__ = [
    "ROLES",
    "SENSORS",
    "CameraSpec",
    "VehicleSpec",
    "Scenario",
    "list_presets",
    "resolve_scenario",
    "load_scenario",
]

ROLES = ("chief", "deputy", "son", "father", "tracker", "target")
SENSORS = ("imu0", "mag0", "baro0", "ahrs0", "gnss0", "cam0")


@dataclass(frozen=True)
class CameraSpec:
    """A vehicle's camera: intrinsics, timing and mount."""

    camera: PinholeCamera
    timing: CameraTiming


@dataclass(frozen=True)
class VehicleSpec:
    """One vehicle of a scenario (its ``motion`` stays a Section for :mod:`.motion`)."""

    name: str
    role: str
    sensors: tuple[str, ...]
    targets: tuple[str, ...]
    r_ba_b: np.ndarray  #: GNSS antenna lever arm from the body origin, body axes, m
    imu: ImuParams
    mag: MagParams | None
    baro: BaroParams | None
    ahrs: AhrsParams | None
    camera: CameraSpec | None
    gnss: Section  #: receiver-specific GNSS options (parsed by the GNSS simulator)
    motion: Section


@dataclass(frozen=True)
class Scenario:
    """A parsed scenario."""

    name: str
    description: str
    source: str
    seed: int
    duration_s: float
    nominal_duration_s: float
    origin: Origin
    gps_week: int
    gps_tow_s: float
    vehicles: tuple[VehicleSpec, ...]
    vehicle_sections: tuple[Section, ...]
    gnss: Section
    link: LinkParams
    relative: tuple[tuple[str, str], ...]
    camera_scene: Section
    canyon: Section
    #: the scenario document as simulated (the file with the overrides merged in), recorded in
    #: flight.yaml so that a flight can be re-simulated (the gnss-ins twin) wherever it is moved
    document: dict | None = None

    def vehicle(self, name: str) -> VehicleSpec:
        """The vehicle called ``name``."""
        for v in self.vehicles:
            if v.name == name:
                return v
        raise KeyError(name)


def list_presets() -> list[str]:
    """Names of the scenario presets shipped in ``data/scenarios``."""
    return sorted(p.stem for p in data_path("scenarios").glob("*.yaml"))


def resolve_scenario(name_or_path: str | Path) -> Path:
    """Path of a preset name (``ft1``) or of a scenario file.

    Raises
    ------
    ValueError
        If neither a preset nor an existing file.
    """
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") and p.is_file():
        return p
    preset = data_path("scenarios", f"{name_or_path}.yaml")
    if preset.is_file():
        return preset
    raise ValueError(f"scenario {name_or_path!r}: neither a preset ({', '.join(list_presets())}) nor a YAML file")


def _dataclass_from(cls, sec: Section, **extra):
    """Build a parameter dataclass from a section: every key must be a field of ``cls``."""
    names = {f.name for f in fields(cls)}
    sec.check_keys(names - set(extra))
    kwargs = dict(extra)
    for k in sec:
        default = getattr(cls, k)
        if isinstance(default, tuple):
            kwargs[k] = tuple(sec.floats(k, len(default)))
        else:
            kwargs[k] = sec.float(k)
    try:
        return cls(**kwargs)
    except ValueError as exc:
        # The dataclass names the parameter; add the file and line.
        key = str(exc).split(":")[0].split(".")[-1]
        raise sec.error(key if key in names else next(iter(sec.keys()), ""), str(exc)) from None


def _camera(sec: Section, override_rate: float | None) -> CameraSpec:
    sec.check_keys(
        {
            "rate_hz",
            "mount_rpy_deg",
            "misalignment_sigma_deg",
            "time_offset_s",
            "jitter_s",
            "start_s",
            "intrinsics",
            "distortion",
            "resolution",
        }
    )
    fu, fv, cu, cv = sec.floats("intrinsics", 4, broadcast=False)
    w, h = sec.floats("resolution", 2, [752, 480], broadcast=False)
    dist = tuple(sec.floats("distortion", 4, [0.0, 0.0, 0.0, 0.0], broadcast=False))
    try:
        camera = PinholeCamera(int(w), int(h), fu, fv, cu, cv, dist)
    except ValueError as exc:
        raise sec.error("intrinsics", str(exc)) from None
    timing_sec = Section(
        {k: v for k, v in sec.raw().items() if k not in ("intrinsics", "distortion", "resolution")},
        sec.path,
        sec.source,
        sec.line,
        sec._marks,
    )
    extra = {"rate_hz": override_rate} if override_rate is not None else {}
    if override_rate is not None and "rate_hz" in timing_sec:
        timing_sec = Section(
            {k: v for k, v in timing_sec.raw().items() if k != "rate_hz"}, sec.path, sec.source, sec.line, sec._marks
        )
    timing = _dataclass_from(CameraTiming, timing_sec, **extra)
    return CameraSpec(camera, timing)


_VEHICLE_KEYS = {
    "name",
    "role",
    "sensors",
    "targets",
    "gnss_antenna_b",
    "imu",
    "mag",
    "baro",
    "ahrs",
    "camera",
    "gnss",
    "motion",
}
_TOP_KEYS = {
    "name",
    "description",
    "seed",
    "duration_s",
    "origin",
    "gps_start",
    "vehicles",
    "gnss",
    "link",
    "relative",
    "camera_scene",
    "canyon",
}


def load_scenario(
    name_or_path: str | Path,
    *,
    duration_s: float | None = None,
    camera_rate_hz: float | None = None,
    overrides: dict | None = None,
) -> Scenario:
    """Parse and validate a scenario.

    Parameters
    ----------
    name_or_path : str or Path
        Preset name or YAML file.
    duration_s, camera_rate_hz : float, optional
        Overrides from the command line.
    overrides : dict, optional
        ``{"link": {key: value}, "vehicles": {name: {section: {key: value}}}}``, merged into the
        file's ``link`` section and into a vehicle's ``gnss``, ``imu``, ``mag``, ``baro`` or
        ``ahrs`` section (:data:`OVERRIDABLE`; ``coopnav simulate --set``, campaigns, the
        data-link and reflection studies). The values are checked as the file's would be.

    Raises
    ------
    ConfigError
        A bad file or value (file, line and key; a bad overridden value also lists the
        overrides), or overrides naming a vehicle or section the scenario does not have.
    """
    try:
        return _load_scenario(name_or_path, duration_s, camera_rate_hz, overrides)
    except ConfigError as exc:
        if not overrides or ": overrides" in str(exc):
            raise
        raise ConfigError(f"{exc} (with the overrides {describe_overrides(overrides)})") from None


def describe_overrides(overrides: dict | None) -> str:
    """``overrides`` as the ``--set`` items that give them (for messages)."""
    import json

    def text(v):
        return v if isinstance(v, str) else json.dumps(v, default=str)

    try:
        items = [f"link.{k}={text(v)}" for k, v in (overrides.get("link") or {}).items()]
        for name, secs in (overrides.get("vehicles") or {}).items():
            items += [f"{name}.{sec}.{k}={text(v)}" for sec, kv in secs.items() for k, v in kv.items()]
    except (AttributeError, TypeError):  # not of the documented shape: as it is
        return repr(overrides)
    return ", ".join(items)


def _load_scenario(
    name_or_path: str | Path,
    duration_s: float | None,
    camera_rate_hz: float | None,
    overrides: dict | None,
) -> Scenario:
    path = resolve_scenario(name_or_path)
    root = _with_overrides(load_yaml_section(path), overrides)
    root.check_keys(_TOP_KEYS)
    name = root.str("name")
    dur = root.float("duration_s", positive=True, max=7200.0)
    if duration_s is not None:
        if not (np.isfinite(duration_s) and 10.0 <= duration_s <= 7200.0):
            raise ConfigError(f"--duration: {duration_s} s outside [10, 7200]")
        dur = float(duration_s)
    if camera_rate_hz is not None and not (np.isfinite(camera_rate_hz) and 0.1 <= camera_rate_hz <= 60):
        raise ConfigError(f"--camera-rate: {camera_rate_hz} Hz outside [0.1, 60]")
    o = root.section("origin")
    o.check_keys({"lat_deg", "lon_deg", "h_m"})
    lat, lon, h = o.float("lat_deg"), o.float("lon_deg"), o.float("h_m")
    try:
        origin = Origin(lat, lon, h)
    except ValueError as exc:
        raise o.error("lat_deg", str(exc)) from None
    g = root.section("gps_start")
    g.check_keys({"week", "tow_s"})
    vsecs = root.sections("vehicles")
    if not vsecs:
        raise root.error("vehicles", "at least one vehicle is required")
    vehicles = []
    names = set()
    for vs in vsecs:
        vs.check_keys(_VEHICLE_KEYS)
        vname = vs.str("name")
        if vname in names:
            raise vs.error("name", f"duplicate vehicle name {vname!r}")
        if "__" in vname or "/" in vname or not vname:
            raise vs.error("name", f"{vname!r}: vehicle names may not contain '__' or '/'")
        names.add(vname)
        sensors = tuple(vs.get("sensors"))
        for s in sensors:
            if s not in SENSORS:
                raise vs.error("sensors", f"unknown sensor {s!r} (known: {', '.join(SENSORS)})")
        if "imu0" not in sensors:
            raise vs.error("sensors", "every vehicle needs imu0")
        cam = _camera(vs.section("camera"), camera_rate_hz) if "cam0" in sensors else None
        vehicles.append(
            VehicleSpec(
                name=vname,
                role=vs.str("role", choices=ROLES),
                sensors=sensors,
                targets=tuple(vs.get("targets", [])),
                r_ba_b=np.array(vs.floats("gnss_antenna_b", 3, [0.0, 0.0, 0.0])),
                imu=_dataclass_from(ImuParams, vs.section("imu", {})),
                mag=_dataclass_from(MagParams, vs.section("mag", {})) if "mag0" in sensors else None,
                baro=_dataclass_from(BaroParams, vs.section("baro", {})) if "baro0" in sensors else None,
                ahrs=_dataclass_from(AhrsParams, vs.section("ahrs", {})) if "ahrs0" in sensors else None,
                camera=cam,
                gnss=vs.section("gnss", {}),
                motion=vs.section("motion"),
            )
        )
    for v, vs in zip(vehicles, vsecs):
        for t in v.targets:
            if t not in names or t == v.name:
                raise vs.error("targets", f"no other vehicle named {t!r}")
        if v.targets and v.camera is None:
            raise vs.error("targets", "a vehicle with targets needs a cam0 sensor")
    link = _dataclass_from(LinkParams, root.section("link", {}))
    # Relative-positioning pairs: explicit, or every tracker → target pair with GNSS on both.
    if "relative" in root:
        rel = []
        for i, pair in enumerate(root.get("relative")):
            if not (isinstance(pair, list) and len(pair) == 2 and all(p in names for p in pair)):
                raise root.error("relative", f"entry {i}: expected [base, rover] vehicle names, got {pair!r}")
            rel.append((pair[0], pair[1]))
    else:
        rel = [(v.name, t) for v in vehicles for t in v.targets if v.role in ("chief", "tracker")]
    return Scenario(
        name=name,
        description=root.str("description", ""),
        source=str(path),
        seed=root.int("seed", 0, min=0),
        duration_s=dur,
        nominal_duration_s=root.float("duration_s"),
        origin=origin,
        gps_week=g.int("week", min=0, max=10000),
        gps_tow_s=g.float("tow_s", min=0.0, max=604800.0),
        vehicles=tuple(vehicles),
        vehicle_sections=tuple(vsecs),
        gnss=root.section("gnss", {}),
        link=link,
        relative=tuple(rel),
        camera_scene=root.section("camera_scene", {}),
        canyon=root.section("canyon", {}),
        document=copy.deepcopy(root.raw()),
    )


#: the sections of a vehicle that overrides may change (``load_scenario(overrides=...)``), and
#: the sensor each belongs to (an override of a sensor the vehicle lacks would be ignored)
OVERRIDABLE = {"gnss": "gnss0", "imu": "imu0", "mag": "mag0", "baro": "baro0", "ahrs": "ahrs0"}


def _with_overrides(root: Section, overrides: dict | None) -> Section:
    """``root`` with ``overrides`` merged into its document (a copy; line marks kept, so an
    error on a file value still names its line; an overridden key names its section's)."""
    if not overrides:
        return root
    where = f"{root.source}: overrides"
    if not isinstance(overrides, dict) or set(overrides) - {"link", "vehicles"}:
        bad = sorted(set(overrides) - {"link", "vehicles"}) if isinstance(overrides, dict) else overrides
        raise ConfigError(f"{where}: expected the sections 'link' and/or 'vehicles', got {bad!r}")
    doc = copy.deepcopy(root.raw())
    link = overrides.get("link") or {}
    if not isinstance(link, dict):
        raise ConfigError(f"{where}: link: expected a mapping of key: value, got {link!r}")
    if link:
        if doc.get("link") is not None and not isinstance(doc["link"], dict):
            raise root.error("link", "expected a mapping")
        doc["link"] = {**(doc.get("link") or {}), **link}
    vehicles = overrides.get("vehicles") or {}
    if not isinstance(vehicles, dict):
        raise ConfigError(f"{where}: vehicles: expected {{name: {{section: {{key: value}}}}}}, got {vehicles!r}")
    items = doc.get("vehicles") if isinstance(doc.get("vehicles"), list) else []
    by_name = {v.get("name"): v for v in items if isinstance(v, dict)}  # the file's checks come later
    for name, secs in vehicles.items():
        if name not in by_name:
            raise ConfigError(f"{where}: vehicles.{name}: no such vehicle "
                              f"(the scenario has {', '.join(map(str, by_name))})")
        if not isinstance(secs, dict):
            raise ConfigError(f"{where}: vehicles.{name}: expected {{section: {{key: value}}}}, got {secs!r}")
        v = by_name[name]
        for sec, kv in secs.items():
            if sec not in OVERRIDABLE:
                raise ConfigError(f"{where}: vehicles.{name}.{sec}: not a section overrides may change "
                                  f"({', '.join(OVERRIDABLE)})")
            if not isinstance(kv, dict):
                raise ConfigError(f"{where}: vehicles.{name}.{sec}: expected a mapping of key: value, got {kv!r}")
            if OVERRIDABLE[sec] not in (v.get("sensors") or ()):
                raise ConfigError(f"{where}: vehicles.{name}.{sec}: the vehicle has no {OVERRIDABLE[sec]} "
                                  f"(sensors: {', '.join(map(str, v.get('sensors') or ()))})")
            if v.get(sec) is not None and not isinstance(v[sec], dict):
                raise ConfigError(f"{where}: vehicles.{name}.{sec}: the file's section is not a mapping")
            v[sec] = {**(v.get(sec) or {}), **kv}
    return Section(doc, root.path, root.source, root.line, root._marks)


_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?")


def parse_set_options(items) -> dict:
    """``--set`` items (``link.KEY=VALUE``, ``VEHICLE.SECTION.KEY=VALUE``) → ``overrides``.

    Values are YAML scalars or lists (``0.3``, ``1e-3``, ``true``, ``canyon``, ``[0, 0, -0.1]``);
    an empty value or ``null`` is refused (the scenario would silently take its default).

    Raises
    ------
    ConfigError
        An item not of that form, or without a value (naming it).
    TypeError
        ``items`` is a single string or a mapping instead of a sequence of items.
    """
    import yaml

    if isinstance(items, str | bytes | dict):
        raise TypeError(f"--set / overrides: expected a list of KEY=VALUE items, got {type(items).__name__}")
    out: dict = {}
    for item in items or ():
        key, eq, text = str(item).partition("=")
        parts = key.strip().split(".")
        if not eq or not all(parts) or not (len(parts) == 2 and parts[0] == "link" or len(parts) == 3):
            raise ConfigError(f"--set {item!r}: expected link.KEY=VALUE or VEHICLE.SECTION.KEY=VALUE "
                              f"(SECTION one of {', '.join(OVERRIDABLE)})")
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError:
            raise ConfigError(f"--set {item!r}: the value is not a YAML scalar or list") from None
        if value is None:
            raise ConfigError(f"--set {item!r}: no value (to use the scenario's, leave the item out)")
        if isinstance(value, str) and _NUMBER.fullmatch(value.strip()):  # YAML 1.1 reads 1e-3 as a string
            value = float(value)
        if len(parts) == 2:
            out.setdefault("link", {})[parts[1]] = value
        else:
            out.setdefault("vehicles", {}).setdefault(parts[0], {}).setdefault(parts[1], {})[parts[2]] = value
    return out
