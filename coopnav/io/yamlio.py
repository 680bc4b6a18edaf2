"""YAML files of the flight dataset: validating reader with line numbers, deterministic writer.

The reader composes the YAML node tree (``yaml.compose``) to keep the line of every key, then
checks the data against a :class:`~coopnav.io.schema.YamlKind`: a missing key is reported at
the line of its parent key, a value of the wrong type or out of range at its own line, as
``chief/cam0/sensor.yaml:7: field 'intrinsics[2]': expected a number, got str ('abc')``.

Converted on read: ``matrix`` keys (EuRoC ``T_BS: {cols: 4, rows: 4, data: [...]}``) become
read-only (4, 4) float arrays, integers given for float keys become floats, absent optional
keys with a default get it. The writer accepts the same form (an ndarray for a matrix), checks
it with the same rules, and dumps keys in schema order (unknown keys sorted after them), lists
of scalars in flow style, floats with Python's shortest round-trip repr: the same data gives
the same bytes.
"""

from __future__ import annotations

import copy
import math
import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from coopnav.io.csvio import atomic_write_bytes
from coopnav.io.schema import YAML_KINDS, DatasetError, Key, YamlKind

__all__ = [
    "load_yaml",
    "read_yaml",
    "check_yaml_file",
    "check_yaml_data",
    "write_yaml",
    "dump_yaml",
    "line_of",
    "dotted",
    "resolve_yaml_kind",
]

_Loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)

Path_ = tuple  # a key path: ("vehicles", 1, "role")


def resolve_yaml_kind(kind: str | YamlKind) -> YamlKind:
    """A :class:`YamlKind` from itself or its name; ValueError listing the names."""
    if isinstance(kind, YamlKind):
        return kind
    try:
        return YAML_KINDS[kind]
    except KeyError:
        raise ValueError(f"yaml kind {kind!r}: expected one of {sorted(YAML_KINDS)}") from None


def dotted(path: Path_) -> str:
    """``("vehicles", 1, "role")`` → ``vehicles[1].role``."""
    out = ""
    for p in path:
        if isinstance(p, int):
            out += f"[{p}]"
        else:
            out += ("." if out else "") + str(p)
    return out


def line_of(lines: Mapping[Path_, int] | None, path: Path_) -> int | None:
    """Line of ``path`` or of its nearest ancestor present in ``lines``; None without lines."""
    if lines is None:
        return None
    p = tuple(path)
    while p:
        if p in lines:
            return lines[p]
        p = p[:-1]
    return lines.get((), 1)


# ------------------------------------------------------------------------------------ loading
def _walk(node, path: Path_, lines: dict, file: str) -> None:
    if isinstance(node, yaml.MappingNode):
        seen = set()
        for k, v in node.value:
            if not isinstance(k, yaml.ScalarNode):
                raise DatasetError(file, k.start_mark.line + 1, dotted(path) or None,
                                   "mapping keys must be plain names")
            key = k.value
            if key in seen:
                raise DatasetError(file, k.start_mark.line + 1, dotted(path + (key,)),
                                   "duplicate key")
            seen.add(key)
            lines[path + (key,)] = k.start_mark.line + 1
            _walk(v, path + (key,), lines, file)
    elif isinstance(node, yaml.SequenceNode):
        for i, v in enumerate(node.value):
            lines[path + (i,)] = v.start_mark.line + 1
            _walk(v, path + (i,), lines, file)


def load_yaml(path: str | os.PathLike, *, name: str | None = None) -> tuple[Any, dict]:
    """Parse a YAML file keeping the line of every key.

    Returns
    -------
    data : Any
        The document (``yaml.safe_load`` semantics).
    lines : dict
        Key path tuple → 1-based line (``()`` → the document's first line).

    Raises
    ------
    DatasetError
        Missing file, syntax error (with its line), duplicate key.
    """
    path = Path(path)
    file = name if name is not None else str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DatasetError(file, None, None, "missing file") from None
    except IsADirectoryError:
        raise DatasetError(file, None, None, "is a folder, expected a file") from None
    except UnicodeDecodeError as exc:
        raise DatasetError(file, None, None, f"not UTF-8 text (byte {exc.start})") from None
    loader = _Loader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            raise DatasetError(file, 1, None, "empty YAML document")
        lines: dict = {(): node.start_mark.line + 1}
        _walk(node, (), lines, file)
        data = loader.construct_document(node)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark is not None else None
        raise DatasetError(file, line, None, f"YAML syntax: {exc.problem or exc}") from None
    except yaml.YAMLError as exc:
        raise DatasetError(file, None, None, f"YAML: {exc}") from None
    finally:
        loader.dispose()
    return data, lines


# ----------------------------------------------------------------------------------- checking
def _type_name(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "bool"
    if isinstance(v, dict):
        return "mapping"
    if isinstance(v, list):
        return "list"
    return type(v).__name__


def _show(v: Any) -> str:
    s = repr(v)
    return s if len(s) <= 60 else s[:57] + "..."


class _Checker:
    def __init__(self, file: str, lines: Mapping | None):
        self.file = file
        self.lines = lines
        self.errors: list[DatasetError] = []

    def err(self, path: Path_, msg: str, line_path: Path_ | None = None) -> None:
        line = line_of(self.lines, path if line_path is None else line_path)
        self.errors.append(DatasetError(self.file, line, dotted(path) or None, msg))

    # -- scalars
    def number(self, v, k: Key, path: Path_, integer: bool):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            what = "an integer" if integer else "a number"
            self.err(path, f"expected {what}, got {_type_name(v)} ({_show(v)})")
            return None
        if integer and not isinstance(v, int):
            self.err(path, f"expected an integer, got {_show(v)}")
            return None
        if not integer:
            v = float(v)
            if not math.isfinite(v):
                self.err(path, f"{v} not allowed (finite number needed)")
                return None
        bad = (k.lo is not None and (v <= k.lo if k.lo_open else v < k.lo)) or (
            k.hi is not None and v > k.hi
        )
        if bad:
            lo = "-inf" if k.lo is None else f"{k.lo:.10g}"
            hi = "inf" if k.hi is None else f"{k.hi:.10g}"
            unit = f" {k.unit}" if k.unit else ""
            self.err(path, f"{v!r} outside {'(' if k.lo_open else '['}{lo}, {hi}]{unit}")
            return None
        if k.choices is not None and v not in k.choices:
            self.err(path, f"{v!r} is not one of {list(k.choices)}")
            return None
        return v

    def string(self, v, k: Key, path: Path_):
        if not isinstance(v, str):
            self.err(path, f"expected a string, got {_type_name(v)} ({_show(v)})")
            return None
        if k.choices is not None and v not in k.choices:
            self.err(path, f"{v!r} is not one of {list(k.choices)}")
            return None
        if k.pattern is not None and re.fullmatch(k.pattern, v) is None:
            self.err(path, f"{v!r} does not match {k.pattern!r}")
            return None
        return v

    def scalar(self, v, k: Key, elem: str, path: Path_):
        if elem == "str":
            return self.string(v, k, path)
        if elem == "bool":
            if not isinstance(v, bool):
                self.err(path, f"expected true/false, got {_type_name(v)} ({_show(v)})")
                return None
            return v
        return self.number(v, k, path, integer=(elem == "int"))

    # -- containers
    def value(self, v, k: Key, path: Path_):
        if v is None:
            if k.nullable:
                return None
            self.err(path, f"expected {k.type}, got null")
            return None
        t = k.type
        if t in ("str", "int", "float", "bool"):
            return self.scalar(v, k, t, path)
        if t in ("floats", "ints", "strs"):
            if not isinstance(v, list):
                self.err(path, f"expected a list, got {_type_name(v)} ({_show(v)})")
                return None
            if k.length is not None and len(v) != k.length:
                self.err(path, f"expected {k.length} elements, got {len(v)}")
                return None
            elem = {"floats": "float", "ints": "int", "strs": "str"}[t]
            out = [self.scalar(x, k, elem, path + (i,)) for i, x in enumerate(v)]
            return None if any(x is None for x in out) else out
        if t == "matrix":
            return self.matrix(v, k, path)
        if t == "mapping":
            if not isinstance(v, dict):
                self.err(path, f"expected a mapping, got {_type_name(v)} ({_show(v)})")
                return None
            if not k.keys:
                return copy.deepcopy(v)
            return self.mapping(v, k.keys, k.strict, path)
        if t == "records":
            if not isinstance(v, list):
                self.err(path, f"expected a list of mappings, got {_type_name(v)}")
                return None
            out = []
            for i, rec in enumerate(v):
                if not isinstance(rec, dict):
                    self.err(path + (i,), f"expected a mapping, got {_type_name(rec)}")
                    out.append(None)
                else:
                    out.append(self.mapping(rec, k.keys, k.strict, path + (i,)))
            return out
        return copy.deepcopy(v)  # "any"

    def matrix(self, v, k: Key, path: Path_):
        if isinstance(v, dict):
            errs_before = len(self.errors)
            for key in ("cols", "rows", "data"):
                if key not in v:
                    self.err(path + (key,), "missing key", line_path=path)
            if len(self.errors) > errs_before:
                return None
            for key in ("cols", "rows"):
                if isinstance(v[key], bool) or v[key] != 4:
                    self.err(path + (key,), f"expected 4, got {_show(v[key])}")
            data = v["data"]
            if not isinstance(data, list) or len(data) != 16:
                self.err(path + ("data",), "expected a list of 16 numbers (row-major 4x4)")
                return None
            nums = [self.number(x, Key("data", "float"), path + ("data", i), False)
                    for i, x in enumerate(data)]
            if len(self.errors) > errs_before:
                return None
            T = np.array(nums, dtype=float).reshape(4, 4)
        else:
            self.err(path, f"expected a mapping {{cols: 4, rows: 4, data: [16 numbers]}}, got "
                     f"{_type_name(v)}")
            return None
        R = T[:3, :3]
        if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-12, rtol=0.0):
            self.err(path + ("data",), f"last row must be [0, 0, 0, 1], got {T[3].tolist()}")
            return None
        ortho = float(np.abs(R.T @ R - np.eye(3)).max())
        if ortho > 1e-6 or np.linalg.det(R) <= 0.0:
            self.err(path + ("data",), f"rotation part is not a proper rotation "
                     f"(|R'R - I| = {ortho:.3g}, det = {np.linalg.det(R):.6g})")
            return None
        T.setflags(write=False)
        return T

    def mapping(self, m: dict, keys: tuple[Key, ...], strict: bool, path: Path_) -> dict:
        out: dict = {}
        for k in keys:
            if k.name not in m:
                if k.required:
                    self.err(path + (k.name,), "missing key", line_path=path)
                elif k.default is not None:
                    out[k.name] = copy.deepcopy(k.default)
                continue
            out[k.name] = self.value(m[k.name], k, path + (k.name,))
        known = {k.name for k in keys}
        for name, v in m.items():
            if name in known:
                continue
            if strict:
                self.err(path + (name,), f"unknown key (allowed: {', '.join(sorted(known))})")
            else:
                out[name] = copy.deepcopy(v)
        return out


def check_yaml_data(
    data: Any, kind: str | YamlKind, *, file: str, lines: Mapping | None = None
) -> tuple[dict | None, list[DatasetError]]:
    """Check parsed YAML data against a kind.

    Parameters
    ----------
    data : Any
        As parsed (or as about to be written).
    kind : str or YamlKind
    file : str
        File name used in errors.
    lines : mapping, optional
        Key path → line, from :func:`load_yaml` (errors carry no line without it).

    Returns
    -------
    converted : dict or None
        None when ``data`` is not a mapping.
    errors : list of DatasetError
    """
    kind = resolve_yaml_kind(kind)
    chk = _Checker(file, lines)
    if not isinstance(data, dict):
        chk.err((), f"expected a mapping at the top level, got {_type_name(data)}")
        return None, chk.errors
    out = chk.mapping(data, kind.keys, kind.strict, ())
    return out, chk.errors


def check_yaml_file(
    path: str | os.PathLike, kind: str | YamlKind, *, name: str | None = None
) -> tuple[dict | None, list[DatasetError], dict]:
    """Load and check a YAML file; never raises :class:`DatasetError`.

    Returns
    -------
    converted : dict or None
    errors : list of DatasetError
    lines : dict
        Key path → line (empty if the file did not parse).
    """
    file = name if name is not None else str(path)
    try:
        data, lines = load_yaml(path, name=file)
    except DatasetError as e:
        return None, [e], {}
    out, errs = check_yaml_data(data, kind, file=file, lines=lines)
    return out, errs, lines


def read_yaml(path: str | os.PathLike, kind: str | YamlKind, *, name: str | None = None) -> dict:
    """Read and check a YAML file; raises the first :class:`DatasetError` (file, line, key)."""
    out, errs, _ = check_yaml_file(path, kind, name=name)
    if errs:
        raise errs[0]
    return out


# ------------------------------------------------------------------------------------ writing
class _Dumper(yaml.SafeDumper):
    pass


def _repr_list(dumper: yaml.SafeDumper, data: list):
    flow = all(not isinstance(x, (dict, list)) for x in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)


def _repr_dict(dumper: yaml.SafeDumper, data: dict):
    return dumper.represent_mapping("tag:yaml.org,2002:map", data.items(), flow_style=False)


_Dumper.add_representer(list, _repr_list)
_Dumper.add_representer(dict, _repr_dict)


def _plain(v: Any, key: Key | None = None) -> Any:
    """Plain YAML-ready data: numpy → Python, tuples → lists, matrices → EuRoC mappings,
    known keys in schema order (then unknown keys sorted)."""
    if key is not None and key.type == "matrix" and not isinstance(v, Mapping):
        try:
            a = np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            return v  # left for the checker to report
        if a.ndim == 0:
            return v
        if a.shape != (4, 4):
            raise ValueError(f"{key.name}: a 4x4 matrix is needed, got shape {a.shape}")
        return {"cols": 4, "rows": 4, "data": [float(x) for x in a.ravel()]}
    if isinstance(v, Mapping):
        if key is not None and key.type == "matrix":
            sub = {n: None for n in ("cols", "rows", "data")}  # EuRoC order
        else:
            sub = {k.name: k for k in key.keys} if key is not None and key.keys else {}
        names = [n for n in sub if n in v] + sorted((n for n in v if n not in sub), key=str)
        return {str(n): _plain(v[n], sub.get(n)) for n in names}
    if key is not None and key.type == "records" and isinstance(v, (list, tuple)):
        rec_key = Key(key.name, "mapping", keys=key.keys)
        return [_plain(x, rec_key) for x in v]
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return [_plain(x) for x in v.tolist()]
    if isinstance(v, np.generic):
        return v.item()
    return v


def dump_yaml(data: Mapping, kind: str | YamlKind | None = None) -> str:
    """Deterministic YAML text of ``data`` (keys in the kind's order when given)."""
    if kind is not None:
        kind = resolve_yaml_kind(kind)
        top = Key(kind.name, "mapping", keys=kind.keys)
        plain = _plain(data, top)
    else:
        plain = _plain(data)
    return yaml.dump(plain, Dumper=_Dumper, sort_keys=False, allow_unicode=True, width=100,
                     default_flow_style=False)


def write_yaml(
    path: str | os.PathLike,
    kind: str | YamlKind,
    data: Mapping,
    *,
    name: str | None = None,
    fsync: bool = True,
) -> Path:
    """Check ``data`` against ``kind`` and write it atomically and deterministically.

    Raises
    ------
    DatasetError
        The first problem, naming the key (no line: the file does not exist yet).
    """
    kind = resolve_yaml_kind(kind)
    file = name if name is not None else str(path)
    try:
        plain = _plain(data, Key(kind.name, "mapping", keys=kind.keys))
    except ValueError as exc:
        raise DatasetError(file, None, None, str(exc)) from None
    _, errs = check_yaml_data(plain, kind, file=file)
    if errs:
        raise errs[0]
    text = yaml.dump(plain, Dumper=_Dumper, sort_keys=False, allow_unicode=True, width=100,
                     default_flow_style=False)
    return atomic_write_bytes(path, text.encode("utf-8"), fsync=fsync)
