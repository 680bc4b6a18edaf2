"""Declarative schema of the flight dataset (DESIGN §4; documented in ``docs/dataset.md``).

One :class:`TableKind` per CSV file kind and one :class:`YamlKind` per YAML file kind. The
readers and writers in :mod:`coopnav.io.csvio`, :mod:`coopnav.io.yamlio` and
:mod:`coopnav.io.flight` are driven by these tables only: a column or key that is not declared
here does not exist. The tables say, for each column, its header text (EuRoC style: the header
line starts with ``#``, each column is ``name [unit]``), the short key used in code, the dtype,
the unit, the write format (so that the same values always give the same bytes), whether it
may be empty, and a plausibility range whose purpose is to catch wrong units (gyro rates in
deg/s trip ``|w| <= 35 rad/s``; a magnetic field in µT trips ``|m| <= 1e-3 T``).

Frames and units follow DESIGN §3: ``n`` is NED at the flight origin, ``b`` body
forward-right-down, ``c`` camera (x right, y down, z boresight), ``e`` ECEF; quaternions are
Hamilton, scalar first; SI everywhere except latitude/longitude in degrees (``_deg`` keys).
Times are integer nanoseconds ``t_ns``; t_ns = 0 is the GPS time ``gps_start`` of flight.yaml.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "DatasetError",
    "Column",
    "NormCheck",
    "Relation",
    "StatCheck",
    "TableKind",
    "Key",
    "YamlKind",
    "KINDS",
    "YAML_KINDS",
    "SENSOR_YAML_KIND",
    "DEFAULT_UNITS",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "VEHICLE_NAME_RE",
    "SENSOR_NAME_RE",
    "IMAGE_MARGIN_PX",
    "ROLES",
    "BACKGROUNDS",
    "resolve_stream",
    "sensor_prefix",
    "sensor_files",
]

FORMAT_NAME = "coopnav-flight"
FORMAT_VERSION = 1

#: Vehicle names: they appear in folder and file names (``relative/<a>__<b>.csv``), hence no
#: double underscore and no path characters.
VEHICLE_NAME_RE = re.compile(r"^[A-Za-z](?:[A-Za-z0-9-]|_(?!_))*$")
#: Sensor folder names: a type and an instance number, EuRoC style (``imu0``, ``cam1``).
SENSOR_NAME_RE = re.compile(r"^(imu|mag|baro|ahrs|gnss|cam)(\d+)$")
#: Pixel coordinates in labels may lie this far outside ``[-0.5, size - 0.5]`` (box edges and
#: centroids of targets that touch the border).
IMAGE_MARGIN_PX = 1.0

ROLES = ("chief", "deputy", "son", "father", "tracker", "target")
BACKGROUNDS = ("none", "sky", "cloud", "terrain", "saturated")


class DatasetError(ValueError):
    """A problem in a dataset file, located by file, line and field.

    ``str()`` reads ``chief/imu0/data.csv:17: field 'w_x': not a number ('abc')``; the line
    and the field are left out when unknown (a missing file, a file-level statistic).

    Parameters
    ----------
    file : str
        The file, relative to the flight root when known.
    line : int or None
        1-based line number (the CSV header is line 1).
    field : str or None
        Column key (CSV) or dotted key path (YAML, e.g. ``vehicles[1].role``).
    message : str
        What is wrong, with the offending value.
    """

    def __init__(self, file: str, line: int | None, field: str | None, message: str):
        # Passing all four to ValueError keeps the exception picklable (multiprocessing, dask).
        super().__init__(str(file), line, field, message)
        self.file = str(file)
        self.line = line
        self.field = field
        self.message = message

    def __str__(self) -> str:
        loc = self.file if self.line is None else f"{self.file}:{self.line}"
        if self.field is None:
            return f"{loc}: {self.message}"
        return f"{loc}: field '{self.field}': {self.message}"


# ---------------------------------------------------------------------------------- CSV kinds
_DTYPES = ("int64", "int", "float", "str")


@dataclass(frozen=True)
class Column:
    """One CSV column.

    Attributes
    ----------
    key : str
        Name used in code (the dict key of :func:`coopnav.io.csvio.read_table`).
    name : str
        Header name without the unit (EuRoC style, e.g. ``w_RS_S_x``).
    dtype : str
        ``int64`` (timestamps), ``int`` (counts, flags, enums), ``float`` or ``str``.
    unit : str or None
        Unit printed in brackets in the header (``""`` prints ``[]`` as EuRoC does for
        quaternions); ``None`` prints no brackets (identifiers, counts, flags).
    fmt : str
        printf-style write format (``%.9g``, ``%.4f``, ``%d``, ``%s``).
    optional : bool
        An empty field is allowed; it reads as NaN (float) or ``""`` (str).
    lo, hi : float
        Plausibility range (inclusive unless ``lo_open``); ``None`` means unbounded.
    lo_open : bool
        The lower bound is exclusive (ranges > 0).
    choices : tuple or None
        Allowed values (enums, flags).
    pattern : str or None
        Regular expression a str value must match in full.
    hint : str
        Appended to a range error: the likely cause (``deg/s where rad/s belong?``).
    doc : str
        One line for the documentation.
    """

    key: str
    name: str
    dtype: str
    unit: str | None
    fmt: str
    optional: bool = False
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    choices: tuple | None = None
    pattern: str | None = None
    hint: str = ""
    doc: str = ""

    def __post_init__(self) -> None:
        if self.dtype not in _DTYPES:
            raise ValueError(f"column {self.key}: dtype {self.dtype!r} not in {_DTYPES}")
        if self.optional and self.dtype in ("int64", "int"):
            # An empty integer has no NaN to read into; optional ints would need a sentinel.
            raise ValueError(f"column {self.key}: integer columns cannot be optional")

    @property
    def header(self) -> str:
        """Header text of the column, e.g. ``w_RS_S_x [rad s^-1]``."""
        return self.name if self.unit is None else f"{self.name} [{self.unit}]"


@dataclass(frozen=True)
class NormCheck:
    """Plausibility range of the Euclidean norm of a group of columns (a vector, a quaternion)."""

    keys: tuple[str, ...]
    lo: float
    hi: float
    label: str
    hint: str = ""


@dataclass(frozen=True)
class Relation:
    """Row-wise bound on a difference of two columns: ``lo <= row[a] - row[b] <= hi``."""

    a: str
    b: str
    lo: float
    hi: float
    hint: str = ""


@dataclass(frozen=True)
class StatCheck:
    """File-level bound on the median norm of a vector (catches accelerations in g)."""

    keys: tuple[str, ...]
    lo: float
    hi: float
    min_rows: int
    label: str
    hint: str = ""


@dataclass(frozen=True)
class TableKind:
    """One CSV file kind.

    Attributes
    ----------
    name : str
        Kind name (a key of :data:`KINDS`).
    path : str
        Where such files live, relative to the flight root (documentation).
    columns : tuple of Column
        In file order; the first is always ``t_ns``.
    order : str
        ``strict``: ``t_ns`` strictly increasing; ``nondecreasing``: several rows may share a
        ``t_ns`` (then ``unique`` must hold).
    unique : tuple of str
        Keys whose combination is unique per row.
    groups : tuple of tuple of str
        Optional columns that are empty together or filled together.
    norms, relations, stats : tuples
        Further plausibility checks (see :class:`NormCheck`, :class:`Relation`,
        :class:`StatCheck`).
    covariances : tuple of tuple of 6 str
        Upper-triangle keys ``(nn, ne, nd, ee, ed, dd)`` of 3x3 covariances that must be
        positive semi-definite.
    doc : str
        One paragraph for the documentation.
    """

    name: str
    path: str
    columns: tuple[Column, ...]
    order: str = "strict"
    unique: tuple[str, ...] = ("t_ns",)
    groups: tuple[tuple[str, ...], ...] = ()
    norms: tuple[NormCheck, ...] = ()
    relations: tuple[Relation, ...] = ()
    stats: tuple[StatCheck, ...] = ()
    covariances: tuple[tuple[str, ...], ...] = ()
    doc: str = ""
    _index: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.order not in ("strict", "nondecreasing"):
            raise ValueError(f"kind {self.name}: order {self.order!r}")
        if self.columns[0].key != "t_ns":
            raise ValueError(f"kind {self.name}: the first column must be t_ns")
        keys = [c.key for c in self.columns]
        if len(set(keys)) != len(keys):
            raise ValueError(f"kind {self.name}: duplicate column keys")
        index = {c.key: c for c in self.columns}
        referenced = list(self.unique)
        referenced += [k for g in self.groups for k in g]
        referenced += [k for n in self.norms for k in n.keys]
        referenced += [k for r in self.relations for k in (r.a, r.b)]
        referenced += [k for s in self.stats for k in s.keys]
        referenced += [k for c in self.covariances for k in c]
        for k in referenced:
            if k not in index:
                raise ValueError(f"kind {self.name}: check refers to unknown column {k!r}")
        object.__setattr__(self, "_index", index)

    @property
    def keys(self) -> tuple[str, ...]:
        """Column keys in file order."""
        return tuple(c.key for c in self.columns)

    def column(self, key: str) -> Column:
        """The column with this key (KeyError if none)."""
        return self._index[key]

    @property
    def header_line(self) -> str:
        """The header line as written (without the newline)."""
        return "#" + ",".join(c.header for c in self.columns)


def _t(name: str = "timestamp", doc: str = "timestamp, ns since gps_start") -> Column:
    return Column("t_ns", name, "int64", "ns", "%d", lo=-(2**62), hi=2**62, doc=doc)


def _f(key, name, unit, fmt, lo=None, hi=None, **kw) -> Column:
    return Column(key, name, "float", unit, fmt, lo=lo, hi=hi, **kw)


_DEG_HINT = "degrees where radians belong?"
_RAD_S = "rad s^-1"
_M_S = "m s^-1"
_M_S2 = "m s^-2"
_INF = math.inf
_PI = math.pi
_CLOCK_BIAS = dict(lo=-3.0e8, hi=3.0e8, hint="s where m belongs? 1 s = 2.998e8 m")
_CLOCK_DRIFT = dict(lo=-3.0e5, hi=3.0e5, hint="clock drift in m/s (drift in s/s times c)")
_VEHICLE = r"[A-Za-z](?:[A-Za-z0-9-]|_(?!_))*"


def _cov6(prefix: str = "cov", fmt: str = "%.9g") -> tuple[Column, ...]:
    out = []
    for ij in ("NN", "NE", "ND", "EE", "ED", "DD"):
        diag = ij[0] == ij[1]
        out.append(
            _f(
                f"{prefix}_{ij.lower()}",
                f"{prefix}_{ij}",
                "m^2",
                fmt,
                lo=0.0 if diag else -1e10,
                hi=1e10,
                doc=f"covariance element {ij} (NED), m^2",
            )
        )
    return tuple(out)


_COV_KEYS = ("cov_nn", "cov_ne", "cov_nd", "cov_ee", "cov_ed", "cov_dd")

_IMU = TableKind(
    name="imu",
    path="<vehicle>/imu<k>/data.csv",
    columns=(
        _t(),
        *(
            _f(f"w_{a}", f"w_RS_S_{a}", _RAD_S, "%.9g", -35.0, 35.0, hint="deg/s where rad/s belong?",
               doc=f"angular rate about the IMU {a} axis")
            for a in "xyz"
        ),
        *(
            _f(f"a_{a}", f"a_RS_S_{a}", _M_S2, "%.9g", -160.0, 160.0,
               doc=f"specific force along the IMU {a} axis")
            for a in "xyz"
        ),
    ),
    stats=(
        StatCheck(("a_x", "a_y", "a_z"), 3.0, 40.0, 20, "median |a|",
                  "a flying or resting IMU measures about 9.8 m/s^2: accelerations in g?"),
    ),
    doc="IMU samples in the IMU frame S (T_BS of sensor.yaml maps S to body b; the simulator "
    "writes T_BS = identity). Angular rate w_b and specific force f_b, EuRoC names.",
)

_MAG = TableKind(
    name="mag",
    path="<vehicle>/mag<k>/data.csv",
    columns=(
        _t(),
        *(_f(f"m_{a}", f"m_B_{a}", "T", "%.9g", -1e-3, 1e-3,
             hint="uT, nT or G where T belongs? Earth's field is 2.5e-5..6.5e-5 T",
             doc=f"magnetic flux density along body {a}") for a in "xyz"),
    ),
    doc="Magnetometer samples in the body frame (calibrated for the mounting, not necessarily "
    "for hard/soft iron).",
)

_BARO = TableKind(
    name="baro",
    path="<vehicle>/baro<k>/data.csv",
    columns=(
        _t(),
        _f("pressure", "pressure", "Pa", "%.3f", 1.0e4, 1.2e5, hint="hPa where Pa belongs?",
           doc="static pressure"),
        _f("altitude", "altitude", "m", "%.4f", -1000.0, 20000.0,
           doc="pressure altitude (ISA standard atmosphere), positive up"),
    ),
    doc="Barometer: static pressure and the pressure altitude computed from it.",
)

_AHRS = TableKind(
    name="ahrs",
    path="<vehicle>/ahrs<k>/data.csv",
    columns=(
        _t(),
        *(_f(f"q_{c}", f"q_NB_{c}", "", "%.9f", -1.0 - 1e-6, 1.0 + 1e-6,
             doc=f"attitude quaternion q_nb, {c} component") for c in "wxyz"),
    ),
    norms=(NormCheck(("q_w", "q_x", "q_y", "q_z"), 1.0 - 1e-6, 1.0 + 1e-6, "q_w..q_z",
                     "quaternions must be unit (Hamilton, scalar first)"),),
    doc="The autopilot's own coarse attitude q_nb (Hamilton, scalar first): the paper's "
    "navigation hint.",
)

_GNSS_FIX = TableKind(
    name="gnss_fix",
    path="<vehicle>/gnss<k>/fix.csv",
    columns=(
        _t(),
        _f("lat_deg", "lat", "deg", "%.10f", -90.0, 90.0, doc="geodetic latitude (WGS84)"),
        _f("lon_deg", "lon", "deg", "%.10f", -180.0, 180.0, doc="geodetic longitude (WGS84)"),
        _f("h", "h", "m", "%.4f", -1000.0, 20000.0, doc="ellipsoidal height (WGS84), not MSL"),
        *(_f(f"v_{a}", f"v_{a.upper()}", _M_S, "%.5f", -300.0, 300.0,
             doc=f"velocity, NED {a.upper()}") for a in "ned"),
        *(_f(f"sigma_{a}", f"sigma_{a.upper()}", "m", "%.4f", 0.0, 1e5,
             doc=f"reported 1-sigma position error, {a.upper()}") for a in "ned"),
        _f("sigma_vel", "sigma_vel", _M_S, "%.4f", 0.0, 1e4, doc="reported 1-sigma speed error"),
        Column("num_sv", "num_sv", "int", None, "%d", lo=0, hi=255, doc="satellites used"),
        _f("pdop", "pdop", None, "%.3f", 0.0, 1e4, doc="position dilution of precision"),
        _f("clock_bias", "clock_bias", "m", "%.4f", optional=True, **_CLOCK_BIAS,
           doc="receiver clock bias times c (empty if not reported)"),
        _f("clock_drift", "clock_drift", _M_S, "%.5f", optional=True, **_CLOCK_DRIFT,
           doc="receiver clock drift times c (empty if not reported)"),
    ),
    doc="The receiver's position/velocity solution of the antenna, as reported.",
)

_GNSS_RAW = TableKind(
    name="gnss_raw",
    path="<vehicle>/gnss<k>/raw.csv",
    columns=(
        _t(doc="receive time of the epoch, ns since gps_start"),
        Column("sv_id", "sv_id", "str", None, "%s", pattern=r"[GRECJIS][0-9]{2}",
               doc="satellite, RINEX 3 style: system letter + 2-digit PRN/slot (G05, E11)"),
        _f("pseudorange", "pseudorange", "m", "%.4f", 1.5e7, 4.2e7,
           hint="km where m belongs?", doc="raw pseudorange (receiver clock bias included)"),
        _f("carrier_phase", "carrier_phase", "cycles", "%.5f", -1e12, 1e12, optional=True,
           doc="accumulated carrier phase (empty if not tracked)"),
        _f("doppler", "doppler", "Hz", "%.5f", -1e5, 1e5, optional=True,
           doc="Doppler, positive when the satellite approaches (u-blox sign)"),
        _f("cn0", "cn0", "dB-Hz", "%.2f", 0.0, 70.0, doc="carrier-to-noise density"),
        *(_f(f"sat_{a}", f"sat_p_E_{a}", "m", "%.4f", -4.5e7, 4.5e7,
             doc=f"satellite ECEF {a} at transmit time") for a in "xyz"),
        *(_f(f"sat_v{a}", f"sat_v_E_{a}", _M_S, "%.5f", -6.0e3, 6.0e3,
             doc=f"satellite ECEF velocity {a}") for a in "xyz"),
        _f("sat_clock", "sat_clock", "m", "%.4f", -1e6, 1e6,
           doc="satellite clock offset times c, relativistic term included (subtracted in "
           "the pseudorange model)"),
        _f("iono_model", "iono_model", "m", "%.4f", 0.0, 150.0, doc="modelled ionospheric delay"),
        _f("tropo_model", "tropo_model", "m", "%.4f", 0.0, 100.0,
           doc="modelled tropospheric delay"),
        _f("elevation", "elevation", "rad", "%.9f", -_PI / 2, _PI / 2, hint=_DEG_HINT,
           doc="satellite elevation seen from the receiver"),
        _f("azimuth", "azimuth", "rad", "%.9f", -_PI, 2 * _PI, hint=_DEG_HINT,
           doc="satellite azimuth, from north towards east"),
    ),
    order="nondecreasing",
    unique=("t_ns", "sv_id"),
    norms=(
        NormCheck(("sat_x", "sat_y", "sat_z"), 2.0e7, 4.3e7, "sat_x..sat_z",
                  "satellite positions must be ECEF in m"),
        NormCheck(("sat_vx", "sat_vy", "sat_vz"), 0.0, 6.0e3, "sat_vx..sat_vz",
                  "satellite velocities must be ECEF in m/s"),
    ),
    doc="Raw measurements, one row per satellite and epoch (RXM-RAWX plus the satellite state "
    "computed from the broadcast ephemeris).",
)

_GNSS_SKY = TableKind(
    name="gnss_sky",
    path="<vehicle>/gnss<k>/sky.csv",
    columns=(
        _t(doc="epoch, ns since gps_start"),
        Column("sv_id", "sv_id", "str", None, "%s", pattern=r"[GRECJIS][0-9]{2}",
               doc="satellite, RINEX 3 style (as in raw.csv)"),
        _f("elevation", "elevation", "rad", "%.6f", -_PI / 2, _PI / 2, hint=_DEG_HINT,
           doc="satellite elevation from the almanac and the receiver's approximate position"),
        _f("azimuth", "azimuth", "rad", "%.6f", -_PI, 2 * _PI, hint=_DEG_HINT,
           doc="satellite azimuth, from north towards east"),
        Column("tracked", "tracked", "int", None, "%d", choices=(0, 1),
               doc="1: the receiver tracks it (a raw.csv row at this epoch); 0: above the cut-off, not tracked"),
    ),
    order="nondecreasing",
    unique=("t_ns", "sv_id"),
    doc="The receiver's sky view (UBX-NAV-SAT / NMEA GSV): every satellite of the almanac above the "
    "elevation cut-off at each epoch, tracked or not. Which satellites a receiver in a street loses "
    "tells where it is across the street (shadow matching, docs/son.md).",
)

_CAM = TableKind(
    name="cam",
    path="<vehicle>/cam<k>/data.csv",
    columns=(
        _t(doc="frame timestamp, ns since gps_start (as stamped by the camera driver)"),
        Column("filename", "filename", "str", None, "%s", pattern=r"[^/\\.][^/\\]*",
               doc="image file name in data/ (no folders)"),
    ),
    doc="The frame list, EuRoC style; images are <vehicle>/cam<k>/data/<filename>.",
)

_GROUNDTRUTH = TableKind(
    name="groundtruth",
    path="<vehicle>/groundtruth/data.csv",
    columns=(
        _t(),
        *(_f(f"p_{a}", f"p_NB_N_{a}", "m", "%.6f", -1e6, 1e6,
             doc=f"body position in NED, {a} = {'NED'['xyz'.index(a)]}") for a in "xyz"),
        *(_f(f"q_{c}", f"q_NB_{c}", "", "%.9f", -1.0 - 1e-6, 1.0 + 1e-6,
             doc=f"attitude q_nb, {c} component") for c in "wxyz"),
        *(_f(f"v_{a}", f"v_NB_N_{a}", _M_S, "%.6f", -300.0, 300.0,
             doc=f"body velocity in NED, {a}") for a in "xyz"),
        *(_f(f"bw_{a}", f"b_w_NB_B_{a}", _RAD_S, "%.9g", -1.0, 1.0, hint="deg/s where rad/s belong?",
             doc=f"gyroscope bias, {a}") for a in "xyz"),
        *(_f(f"ba_{a}", f"b_a_NB_B_{a}", _M_S2, "%.9g", -10.0, 10.0,
             doc=f"accelerometer bias, {a}") for a in "xyz"),
    ),
    norms=(NormCheck(("q_w", "q_x", "q_y", "q_z"), 1.0 - 1e-6, 1.0 + 1e-6, "q_w..q_z",
                     "quaternions must be unit (Hamilton, scalar first)"),),
    doc="True state (simulation only), EuRoC state_groundtruth_estimate layout in NED: "
    "x, y, z are N, E, D.",
)

_GT_CLOCK = TableKind(
    name="groundtruth_clock",
    path="<vehicle>/groundtruth/clock.csv",
    columns=(
        _t(),
        _f("clock_bias", "clock_bias", "m", "%.6f", **_CLOCK_BIAS, doc="true receiver clock bias"),
        _f("clock_drift", "clock_drift", _M_S, "%.6f", **_CLOCK_DRIFT,
           doc="true receiver clock drift"),
    ),
    doc="True receiver clock (times c).",
)

_GT_CAM = TableKind(
    name="groundtruth_cam",
    path="<vehicle>/groundtruth/cam<k>.csv",
    columns=(
        _t(doc="the frame's file timestamp (as in cam<k>/data.csv)"),
        Column("t_true_ns", "true_timestamp", "int64", "ns", "%d", lo=-(2**62), hi=2**62,
               doc="true mid-exposure time"),
    ),
    relations=(Relation("t_true_ns", "t_ns", -1e9, 1e9, "stamp error above 1 s"),),
    doc="True mid-exposure time of every frame (simulation only).",
)

_RELATIVE = TableKind(
    name="relative",
    path="relative/<base>__<rover>.csv",
    columns=(
        _t(doc="epoch (iTOW), ns since gps_start"),
        *(_f(f"rel_pos_{a}", f"rel_pos_{a.upper()}", "m", "%.4f", -1e5, 1e5,
             doc=f"rover minus base, NED {a.upper()} (relPos{a.upper()} + relPosHP{a.upper()})")
          for a in "ned"),
        _f("rel_pos_length", "rel_pos_length", "m", "%.4f", 0.0, 2e5, doc="baseline length"),
        _f("rel_pos_heading", "rel_pos_heading", "rad", "%.9f", -_PI, 2 * _PI, optional=True,
           hint=_DEG_HINT, doc="baseline heading from north (empty if not valid)"),
        *(_f(f"acc_{a}", f"acc_{a.upper()}", "m", "%.4f", 0.0, 1e5,
             doc=f"1-sigma accuracy of rel_pos_{a}") for a in "ned"),
        _f("acc_length", "acc_length", "m", "%.4f", 0.0, 1e5, doc="1-sigma of rel_pos_length"),
        _f("acc_heading", "acc_heading", "rad", "%.9f", 0.0, _PI, optional=True, hint=_DEG_HINT,
           doc="1-sigma of rel_pos_heading (empty if not valid)"),
        Column("carr_soln", "carr_soln", "int", None, "%d", choices=(0, 1, 2),
               doc="0 = code DGPS, 1 = float carrier, 2 = fixed carrier"),
        Column("rel_pos_valid", "rel_pos_valid", "int", None, "%d", choices=(0, 1),
               doc="flags.relPosValid"),
        Column("num_sv", "num_sv", "int", None, "%d", lo=0, hi=255,
               doc="satellites used in the solution (not in RELPOSNED: NAV-SAT/NAV-PVT)"),
        *_cov6(),
    ),
    order="nondecreasing",
    unique=("t_ns", "carr_soln"),
    groups=(("rel_pos_heading", "acc_heading"),),
    covariances=(_COV_KEYS,),
    doc="Relative position rover minus base (UBX-NAV-RELPOSNED, NED at the base antenna), "
    "with full covariance; up to one row per epoch and solution type.",
)

_LINK = TableKind(
    name="link",
    path="links/<from>__<to>.csv",
    columns=(
        _t(doc="receive time at <to>, ns since gps_start"),
        Column("send_t_ns", "send_timestamp", "int64", "ns", "%d", lo=-(2**62), hi=2**62,
               doc="send time at <from>"),
        Column("valid_t_ns", "valid_timestamp", "int64", "ns", "%d", lo=-(2**62), hi=2**62,
               doc="time at which the payload state is valid"),
        _f("lat_deg", "lat", "deg", "%.10f", -90.0, 90.0, doc="sender latitude (WGS84)"),
        _f("lon_deg", "lon", "deg", "%.10f", -180.0, 180.0, doc="sender longitude (WGS84)"),
        _f("h", "h", "m", "%.4f", -1000.0, 20000.0, doc="sender ellipsoidal height"),
        *_cov6(),
        *(_f(f"v_{a}", f"v_{a.upper()}", _M_S, "%.5f", -300.0, 300.0, optional=True,
             doc=f"sender velocity, NED {a.upper()} (optional)") for a in "ned"),
    ),
    order="nondecreasing",
    unique=("t_ns", "send_t_ns"),
    groups=(("v_n", "v_e", "v_d"),),
    relations=(
        Relation("send_t_ns", "t_ns", -60e9, 0.0, "a message is received after it is sent"),
        Relation("valid_t_ns", "send_t_ns", -60e9, 0.0, "a payload is valid before it is sent"),
    ),
    covariances=(_COV_KEYS,),
    doc="Data-link messages as received, in receive-time order: the sender's position (NED "
    "covariance at its own position) and optionally its velocity.",
)

_LABELS = TableKind(
    name="labels",
    path="labels/<vehicle>/cam<k>.csv",
    columns=(
        _t(doc="frame timestamp (as in cam<k>/data.csv)"),
        Column("target", "target", "str", None, "%s", pattern=_VEHICLE, doc="target vehicle name"),
        Column("in_fov", "in_fov", "int", None, "%d", choices=(0, 1),
               doc="1 if the target centre projects inside the image, in front of the camera"),
        _f("u", "u", "px", "%.6f", -0.5 - IMAGE_MARGIN_PX, 1e5, optional=True,
           doc="centroid of the visible target pixels, right (empty if none visible)"),
        _f("v", "v", "px", "%.6f", -0.5 - IMAGE_MARGIN_PX, 1e5, optional=True,
           doc="centroid of the visible target pixels, down"),
        _f("box_u0", "box_u0", "px", "%.6f", -0.5 - IMAGE_MARGIN_PX, 1e5, optional=True,
           doc="left edge of the tight box of visible pixels"),
        _f("box_v0", "box_v0", "px", "%.6f", -0.5 - IMAGE_MARGIN_PX, 1e5, optional=True,
           doc="top edge"),
        _f("box_u1", "box_u1", "px", "%.6f", -0.5 - IMAGE_MARGIN_PX, 1e5, optional=True,
           doc="right edge"),
        _f("box_v1", "box_v1", "px", "%.6f", -0.5 - IMAGE_MARGIN_PX, 1e5, optional=True,
           doc="bottom edge"),
        _f("range", "range", "m", "%.4f", 0.0, 1e5, lo_open=True,
           doc="distance camera to target centre"),
        _f("visible_fraction", "visible_fraction", "", "%.6f", 0.0, 1.0,
           doc="fraction of the target's pixels that are visible (not occluded/outside)"),
        Column("background", "background", "str", None, "%s", choices=BACKGROUNDS,
               doc="what lies behind the target: " + "/".join(BACKGROUNDS)),
    ),
    order="nondecreasing",
    unique=("t_ns", "target"),
    groups=(("u", "v"), ("box_u0", "box_v0", "box_u1", "box_v1")),
    relations=(
        Relation("box_u1", "box_u0", 0.0, _INF, "box_u1 must not be left of box_u0"),
        Relation("box_v1", "box_v0", 0.0, _INF, "box_v1 must not be above box_v0"),
    ),
    doc="Truth per frame and target (simulation, or hand labels).",
)

#: All CSV kinds by name.
KINDS: dict[str, TableKind] = {
    k.name: k
    for k in (_IMU, _MAG, _BARO, _AHRS, _GNSS_FIX, _GNSS_RAW, _GNSS_SKY, _CAM, _GROUNDTRUTH, _GT_CLOCK,
              _GT_CAM, _RELATIVE, _LINK, _LABELS)
}


def sensor_prefix(sensor: str) -> str:
    """Type prefix of a sensor folder name (``imu0`` → ``imu``); ValueError if malformed."""
    m = SENSOR_NAME_RE.match(sensor)
    if m is None:
        raise ValueError(
            f"sensor {sensor!r}: expected a type and a number, e.g. imu0, mag0, baro0, ahrs0, "
            "gnss0, cam0"
        )
    return m.group(1)


def resolve_stream(stream: str) -> tuple[str, TableKind]:
    """Map a per-vehicle stream name to its file (relative to the vehicle folder) and kind.

    Streams: ``imu0``, ``mag0``, ``baro0``, ``ahrs0``, ``cam0``, ``gnss0/fix``,
    ``gnss0/raw``, ``gnss0/sky``, ``groundtruth``, ``groundtruth/clock``, ``groundtruth/cam0``
    (any instance number).

    Raises
    ------
    ValueError
        For an unknown stream name, listing the valid forms.
    """
    simple = {"imu": "imu", "mag": "mag", "baro": "baro", "ahrs": "ahrs", "cam": "cam"}
    m = SENSOR_NAME_RE.match(stream)
    if m is not None and m.group(1) in simple:
        return f"{stream}/data.csv", KINDS[simple[m.group(1)]]
    m = re.match(r"^(gnss\d+)/(fix|raw|sky)$", stream)
    if m is not None:
        return f"{m.group(1)}/{m.group(2)}.csv", KINDS["gnss_" + m.group(2)]
    if stream == "groundtruth":
        return "groundtruth/data.csv", KINDS["groundtruth"]
    if stream == "groundtruth/clock":
        return "groundtruth/clock.csv", KINDS["groundtruth_clock"]
    m = re.match(r"^groundtruth/(cam\d+)$", stream)
    if m is not None:
        return f"groundtruth/{m.group(1)}.csv", KINDS["groundtruth_cam"]
    raise ValueError(
        f"stream {stream!r}: expected imu<k>, mag<k>, baro<k>, ahrs<k>, cam<k>, gnss<k>/fix, "
        "gnss<k>/raw, gnss<k>/sky, groundtruth, groundtruth/clock or groundtruth/cam<k>"
    )


def sensor_files(sensor: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Streams of a declared sensor: ``(required, optional)`` stream names.

    ``gnss0`` requires ``gnss0/fix`` and may have ``gnss0/raw`` and ``gnss0/sky``; the others
    have one stream.
    """
    prefix = sensor_prefix(sensor)
    if prefix == "gnss":
        return (f"{sensor}/fix",), (f"{sensor}/raw", f"{sensor}/sky")
    return (sensor,), ()


# --------------------------------------------------------------------------------- YAML kinds
_KEY_TYPES = ("str", "int", "float", "bool", "floats", "ints", "strs", "matrix", "mapping",
              "records", "any")


@dataclass(frozen=True)
class Key:
    """One YAML key.

    Attributes
    ----------
    name : str
    type : str
        ``str``, ``int``, ``float`` (an int is accepted), ``bool``, ``floats``/``ints``/``strs``
        (lists; ``length`` fixes the length), ``matrix`` (EuRoC ``{cols, rows, data}`` 4x4
        rigid transform, read as a (4, 4) ndarray), ``mapping`` (``keys`` nested; a mapping
        without ``keys`` is free-form), ``records`` (a list of mappings with ``keys``), ``any``.
    unit : str or None
    required : bool
    default : Any
        Filled in on read when an optional key is absent (``None``: left absent).
    nullable : bool
        ``null`` is allowed.
    length : int or None
    lo, hi : float or None
        Range of numbers (every element of a list).
    lo_open : bool
    choices : tuple or None
    pattern : str or None
        Regular expression for str values (every element of ``strs``).
    keys : tuple of Key
        Nested keys of ``mapping``/``records``.
    strict : bool
        Unknown nested keys are errors (catches typos in optional keys).
    doc : str
    """

    name: str
    type: str
    unit: str | None = None
    required: bool = True
    default: Any = None
    nullable: bool = False
    length: int | None = None
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    choices: tuple | None = None
    pattern: str | None = None
    keys: tuple[Key, ...] = ()
    strict: bool = True
    doc: str = ""

    def __post_init__(self) -> None:
        if self.type not in _KEY_TYPES:
            raise ValueError(f"key {self.name}: type {self.type!r} not in {_KEY_TYPES}")


@dataclass(frozen=True)
class YamlKind:
    """One YAML file kind: its top-level keys (``strict``: unknown keys are errors)."""

    name: str
    path: str
    keys: tuple[Key, ...]
    strict: bool = False
    doc: str = ""


def _comment() -> Key:
    return Key("comment", "str", required=False, doc="free text")


def _sensor_type(value: str) -> Key:
    return Key("sensor_type", "str", choices=(value,), doc=f"always {value}")


def _rate() -> Key:
    return Key("rate_hz", "float", "Hz", lo=0.0, hi=1e5, lo_open=True, doc="nominal sample rate")


def _T_BS(name: str = "T_BS", doc: str = "body <- sensor rigid transform, 4x4") -> Key:
    return Key(name, "matrix", "m", doc=doc)


#: The units of the format, written into flight.yaml ``units`` (informative). A flight.yaml
#: that states a different unit for one of these quantities is rejected rather than misread.
DEFAULT_UNITS: dict[str, str] = {
    "time": "ns",
    "length": "m",
    "angle": "rad",
    "latitude_longitude": "deg",
    "angular_rate": "rad s^-1",
    "velocity": "m s^-1",
    "acceleration": "m s^-2",
    "magnetic_field": "T",
    "pressure": "Pa",
    "pixel": "px",
}

_FLIGHT = YamlKind(
    name="flight",
    path="flight.yaml",
    strict=True,
    keys=(
        Key("format", "str", choices=(FORMAT_NAME,), doc=f"always {FORMAT_NAME}"),
        Key("format_version", "int", choices=(FORMAT_VERSION,),
            doc=f"format version ({FORMAT_VERSION})"),
        Key("generator", "mapping", keys=(
            Key("name", "str", doc="program that wrote the flight (simulator or converter)"),
            Key("version", "str", doc="its version"),
        ), doc="who wrote the flight"),
        Key("scenario", "str", doc="scenario preset or flight name"),
        Key("seed", "int", nullable=True, lo=0, doc="random seed (null for a real flight)"),
        Key("duration_s", "float", "s", lo=0.0, hi=1e6, lo_open=True, doc="flight duration"),
        Key("gps_start", "mapping", keys=(
            Key("week", "int", lo=0, hi=10000, doc="GPS week (continuous, no roll-over)"),
            Key("tow_s", "float", "s", lo=0.0, hi=604800.0, doc="GPS time of week"),
        ), doc="GPS time of t_ns = 0"),
        Key("origin", "mapping", keys=(
            Key("lat_deg", "float", "deg", lo=-90.0, hi=90.0, doc="geodetic latitude"),
            Key("lon_deg", "float", "deg", lo=-180.0, hi=180.0, doc="geodetic longitude"),
            Key("h_m", "float", "m", lo=-1000.0, hi=20000.0, doc="ellipsoidal height"),
        ), doc="origin of the NED frame n"),
        Key("vehicles", "records", keys=(
            Key("name", "str", pattern=VEHICLE_NAME_RE.pattern, doc="folder name of the vehicle"),
            Key("role", "str", choices=ROLES, doc="/".join(ROLES)),
            Key("sensors", "strs", pattern=SENSOR_NAME_RE.pattern,
                doc="sensor folders present (imu0, mag0, baro0, ahrs0, gnss0, cam0)"),
            Key("targets", "strs", required=False, default=[], pattern=VEHICLE_NAME_RE.pattern,
                doc="vehicles this vehicle's camera looks for (labels refer to them)"),
        ), doc="the vehicles, at least one"),
        Key("relative", "records", required=False, default=[], keys=(
            Key("base", "str", pattern=VEHICLE_NAME_RE.pattern, doc="base vehicle"),
            Key("rover", "str", pattern=VEHICLE_NAME_RE.pattern, doc="rover vehicle"),
            Key("file", "str", doc="relative/<base>__<rover>.csv"),
        ), doc="relative-position (DGPS/CDGPS) files"),
        Key("links", "records", required=False, default=[], keys=(
            Key("from", "str", pattern=VEHICLE_NAME_RE.pattern, doc="sender"),
            Key("to", "str", pattern=VEHICLE_NAME_RE.pattern, doc="receiver"),
            Key("file", "str", doc="links/<from>__<to>.csv"),
        ), doc="data-link files"),
        Key("images", "bool", required=False, default=True,
            doc="false for a geometry-only flight: cam<k>/data.csv lists frames that were not rendered"),
        Key("units", "mapping", required=False, strict=False,
            doc="units of the format (informative; a value contradicting the format is an error)"),
        Key("truth", "mapping", required=False, strict=False,
            doc="free mapping: scenario truth parameters (simulation)"),
    ),
    doc="Flight metadata.",
)

_IMU_YAML = YamlKind(
    name="imu_sensor",
    path="<vehicle>/imu<k>/sensor.yaml",
    keys=(
        _sensor_type("imu"), _comment(), _T_BS(), _rate(),
        Key("gyroscope_noise_density", "float", "rad s^-1 Hz^-1/2", lo=0.0, hi=1.0,
            doc="gyro white noise (continuous time)"),
        Key("gyroscope_random_walk", "float", "rad s^-2 Hz^-1/2", lo=0.0, hi=1.0,
            doc="gyro bias random walk"),
        Key("accelerometer_noise_density", "float", "m s^-2 Hz^-1/2", lo=0.0, hi=10.0,
            doc="accelerometer white noise"),
        Key("accelerometer_random_walk", "float", "m s^-3 Hz^-1/2", lo=0.0, hi=10.0,
            doc="accelerometer bias random walk"),
        Key("gyroscope_turn_on_bias_sigma", "float", "rad s^-1", required=False, lo=0.0, hi=1.0,
            doc="1-sigma of the gyro bias at power-on"),
        Key("accelerometer_turn_on_bias_sigma", "float", "m s^-2", required=False, lo=0.0,
            hi=10.0, doc="1-sigma of the accelerometer bias at power-on"),
    ),
    doc="IMU parameters, EuRoC/Kalibr names.",
)

_CAM_YAML = YamlKind(
    name="camera_sensor",
    path="<vehicle>/cam<k>/sensor.yaml",
    keys=(
        _sensor_type("camera"), _comment(),
        _T_BS(doc="body <- camera rigid transform C_bc, r_bc_b (4x4)"), _rate(),
        Key("resolution", "ints", "px", length=2, lo=1, hi=100000, doc="[width, height]"),
        Key("camera_model", "str", choices=("pinhole",), doc="pinhole"),
        Key("intrinsics", "floats", "px", length=4, lo=-1e6, hi=1e6, doc="[fu, fv, cu, cv]"),
        Key("distortion_model", "str", choices=("radial-tangential",), doc="radial-tangential"),
        Key("distortion_coefficients", "floats", length=4, lo=-100.0, hi=100.0,
            doc="[k1, k2, p1, p2]"),
        Key("time_offset_s", "float", "s", required=False, default=0.0, lo=-10.0, hi=10.0,
            doc="true exposure time = t_ns*1e-9 + time_offset_s (nominal calibration)"),
    ),
    doc="Camera calibration, EuRoC/Kalibr names.",
)

_MAG_YAML = YamlKind(
    name="magnetometer_sensor",
    path="<vehicle>/mag<k>/sensor.yaml",
    keys=(
        _sensor_type("magnetometer"), _comment(), _rate(),
        Key("noise_std", "float", "T", lo=0.0, hi=1e-4, doc="white noise per axis, 1-sigma"),
        Key("bias_sigma", "float", "T", required=False, lo=0.0, hi=1e-3,
            doc="residual hard-iron bias per axis, 1-sigma"),
    ),
)

_BARO_YAML = YamlKind(
    name="barometer_sensor",
    path="<vehicle>/baro<k>/sensor.yaml",
    keys=(
        _sensor_type("barometer"), _comment(), _rate(),
        Key("altitude_noise_std", "float", "m", lo=0.0, hi=100.0,
            doc="white noise of the altitude, 1-sigma"),
        Key("altitude_bias_sigma", "float", "m", required=False, lo=0.0, hi=1000.0,
            doc="constant altitude bias, 1-sigma"),
    ),
)

_AHRS_YAML = YamlKind(
    name="ahrs_sensor",
    path="<vehicle>/ahrs<k>/sensor.yaml",
    keys=(
        _sensor_type("ahrs"), _comment(), _rate(),
        Key("roll_pitch_noise_std", "float", "rad", required=False, lo=0.0, hi=_PI,
            doc="1-sigma roll/pitch error"),
        Key("yaw_noise_std", "float", "rad", required=False, lo=0.0, hi=_PI,
            doc="1-sigma heading error"),
    ),
    doc="Optional file.",
)

_GNSS_YAML = YamlKind(
    name="gnss_sensor",
    path="<vehicle>/gnss<k>/sensor.yaml",
    keys=(
        _sensor_type("gnss"), _comment(), _rate(),
        Key("raw_rate_hz", "float", "Hz", required=False, lo=0.0, hi=1e3, lo_open=True,
            doc="rate of raw.csv epochs when it differs from rate_hz (the fix rate)"),
        Key("antenna_lever_arm_b", "floats", "m", length=3, lo=-20.0, hi=20.0,
            doc="antenna phase centre in body axes, from the body origin"),
        Key("pseudorange_noise_std", "float", "m", lo=0.0, hi=1000.0,
            doc="pseudorange white noise at zenith, 1-sigma"),
        Key("doppler_noise_std", "float", "Hz", required=False, lo=0.0, hi=1000.0,
            doc="Doppler white noise, 1-sigma"),
        Key("carrier_phase_noise_std", "float", "cycles", required=False, lo=0.0, hi=10.0,
            doc="carrier-phase white noise, 1-sigma"),
        Key("elevation_mask", "float", "rad", required=False, lo=-_PI / 2, hi=_PI / 2,
            doc="elevation mask of the receiver"),
        Key("cn0_zenith_dbhz", "float", "dB-Hz", required=False, lo=0.0, hi=80.0,
            doc="open-sky C/N0 of a direct signal at 90 deg elevation (antenna pattern)"),
        Key("cn0_horizon_dbhz", "float", "dB-Hz", required=False, lo=0.0, hi=80.0,
            doc="the same at 0 deg; quadratic in the zenith angle in between"),
    ),
)

_GT_CAM_YAML = YamlKind(
    name="groundtruth_camera",
    path="<vehicle>/groundtruth/cam<k>.yaml",
    keys=(
        _comment(),
        _T_BS("T_BS_true", "true body <- camera transform (4x4)"),
        Key("time_offset_true_s", "float", "s", lo=-10.0, hi=10.0,
            doc="true mean offset: exposure time - file timestamp"),
        Key("jitter_std_s", "float", "s", lo=0.0, hi=10.0, doc="1-sigma of the stamp jitter"),
    ),
    doc="True camera extrinsics and timing (simulation only).",
)

_CITY_MAP_YAML = YamlKind(
    name="city_map",
    path="map.yaml",
    strict=True,
    keys=(
        _comment(),
        Key("streets", "records", keys=(
            Key("name", "str", doc="street name"),
            Key("axis_azimuth_deg", "float", "deg", lo=-360.0, hi=360.0,
                doc="azimuth of the street axis in n, from north towards east"),
            Key("center_ne", "floats", "m", length=2, lo=-1e6, hi=1e6,
                doc="a point of the centreline (north, east in n)"),
            Key("width_m", "float", "m", lo=0.0, hi=1000.0, lo_open=True,
                doc="distance between the two walls"),
            Key("wall_height_m", "float", "m", lo=0.0, hi=1000.0, lo_open=True,
                doc="height of both walls above the ground"),
            Key("ground_d_m", "float", "m", lo=-1e4, hi=1e4,
                doc="down coordinate of the street's ground in n (0: the origin's height)"),
            Key("sigma_wall_m", "float", "m", lo=0.0, hi=100.0, lo_open=True,
                doc="accuracy of each wall's position, 1-sigma"),
            Key("sigma_height_m", "float", "m", lo=0.0, hi=100.0, lo_open=True,
                doc="accuracy of the wall height, 1-sigma"),
        ), doc="straight streets between two parallel walls (a 2.5-D city model)"),
    ),
    doc="City model of the flight area (optional): what the son's shadow matching compares the "
    "satellites it tracks against (docs/son.md).",
)

#: All YAML kinds by name.
YAML_KINDS: dict[str, YamlKind] = {
    k.name: k
    for k in (_FLIGHT, _IMU_YAML, _CAM_YAML, _MAG_YAML, _BARO_YAML, _AHRS_YAML, _GNSS_YAML,
              _GT_CAM_YAML, _CITY_MAP_YAML)
}

#: sensor prefix → (YAML kind of its sensor.yaml, whether the file is required).
SENSOR_YAML_KIND: dict[str, tuple[str, bool]] = {
    "imu": ("imu_sensor", True),
    "cam": ("camera_sensor", True),
    "mag": ("magnetometer_sensor", True),
    "baro": ("barometer_sensor", True),
    "gnss": ("gnss_sensor", True),
    "ahrs": ("ahrs_sensor", False),
}
