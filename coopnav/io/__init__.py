"""Flight dataset I/O (DESIGN §4): EuRoC/ASL-style folders extended for GNSS, data links and
several vehicles. The format is documented in ``docs/dataset.md``.

- :mod:`coopnav.io.schema` — the declarative tables of every CSV and YAML file kind, and
  :class:`DatasetError` (a ``ValueError`` naming file, line and field).
- :mod:`coopnav.io.csvio` — ``write_table`` / ``read_table`` (atomic, deterministic, validated).
- :mod:`coopnav.io.yamlio` — YAML with line numbers in errors; deterministic atomic writer.
- :mod:`coopnav.io.flight` — ``FlightWriter`` and ``Flight.open`` for a whole flight.
- :mod:`coopnav.io.validate` — ``validate_flight`` / ``summarize_flight`` (``coopnav validate``).

OpenCV is imported only by the functions that touch images.
"""

from coopnav.io.csvio import check_table_file, read_table, write_table
from coopnav.io.flight import (
    Flight,
    FlightMeta,
    FlightWriter,
    GeneratorMeta,
    GpsTime,
    LinkMeta,
    RelativeMeta,
    VehicleMeta,
)
from coopnav.io.schema import KINDS, YAML_KINDS, DatasetError, resolve_stream
from coopnav.io.validate import summarize_flight, validate_flight
from coopnav.io.yamlio import read_yaml, write_yaml

__all__ = [
    "DatasetError",
    "KINDS",
    "YAML_KINDS",
    "resolve_stream",
    "read_table",
    "write_table",
    "check_table_file",
    "read_yaml",
    "write_yaml",
    "Flight",
    "FlightWriter",
    "FlightMeta",
    "GeneratorMeta",
    "GpsTime",
    "VehicleMeta",
    "RelativeMeta",
    "LinkMeta",
    "validate_flight",
    "summarize_flight",
]
