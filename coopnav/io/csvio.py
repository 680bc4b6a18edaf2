"""CSV tables of the flight dataset: deterministic atomic writer, validating fast reader.

A table is a ``dict[str, ndarray]`` keyed by the column keys of its
:class:`~coopnav.io.schema.TableKind` (``t_ns``, ``w_x`` …): int64 arrays for integer columns,
float64 for floats (an empty optional field reads as NaN), str arrays for text.

Reading parses the whole body in one ``numpy.loadtxt`` call (C parser; a 40 000-row IMU file
takes ~30 ms). If that fails, a line-by-line pass finds the first offending line and raises
:class:`~coopnav.io.schema.DatasetError`. The parsed columns then go through vectorised checks
(finite, plausibility ranges that catch wrong units, groups of optional fields, norms,
covariances, ordering and uniqueness of timestamps); the earliest violation is raised. Writing
runs the same checks first, so a writer never produces a file its reader rejects.

Writing is atomic (temporary file in the same folder, fsync, ``os.replace``) and deterministic:
every column has a fixed printf format, so the same values give the same bytes.
"""

from __future__ import annotations

import contextlib
import os
import re
import tempfile
import warnings
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from coopnav.io.schema import KINDS, DatasetError, TableKind

__all__ = [
    "atomic_write_bytes",
    "read_table",
    "write_table",
    "check_table_file",
    "check_columns",
    "format_table",
    "resolve_kind",
]

_STR_WIDTH = 48  # loadtxt str width; a value this long sends the file to the exact slow pass
_INT_RE = re.compile(r"^\s*[+-]?[0-9]+\s*$")
_HEADER_RE = re.compile(r"^(.*?)\s*(?:\[(.*)\])?$")
_INT64_MIN, _INT64_MAX = -(2**63), 2**63 - 1


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# mkstemp creates 0600 files; datasets are shared, so give them the usual umask-based mode.
_FILE_MODE = 0o666 & ~_umask()


# ------------------------------------------------------------------------------- atomic write
def atomic_write_bytes(path: str | os.PathLike, data: bytes, *, fsync: bool = True) -> Path:
    """Write ``data`` to ``path`` atomically: readers see the old file or the new one, never half.

    Parameters
    ----------
    path : path-like
        Destination; its folder is created if needed.
    data : bytes
    fsync : bool
        Flush the temporary file to disk before the rename (durability across a crash).

    Returns
    -------
    Path
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # The temporary file lives in the destination folder so that os.replace is a same-
    # filesystem rename (atomic on POSIX and Windows).
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            if hasattr(os, "fchmod"):
                os.fchmod(f.fileno(), _FILE_MODE)
            f.write(data)
            f.flush()
            if fsync:
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return path


def resolve_kind(kind: str | TableKind) -> TableKind:
    """A :class:`TableKind` from itself or its name; ValueError listing the names."""
    if isinstance(kind, TableKind):
        return kind
    try:
        return KINDS[kind]
    except KeyError:
        raise ValueError(f"kind {kind!r}: expected one of {sorted(KINDS)}") from None


# ------------------------------------------------------------------------------------ checks
def _fmt_value(x) -> str:
    if isinstance(x, (float, np.floating)):
        return f"{float(x):.10g}"
    return repr(x.item() if isinstance(x, np.generic) else x)


def _bound_text(lo, hi, unit) -> str:
    u = f" {unit}" if unit else ""
    return f"[{_fmt_value(lo) if lo is not None else '-inf'}, " \
           f"{_fmt_value(hi) if hi is not None else 'inf'}]{u}"


def _hint(h: str) -> str:
    return f" ({h})" if h else ""


def check_columns(
    kind: str | TableKind,
    cols: Mapping[str, np.ndarray],
    empty: Mapping[str, np.ndarray],
    file: str,
    *,
    limits: Mapping[str, tuple[float, float]] | None = None,
) -> list[DatasetError]:
    """All content checks of a parsed table; at most one error (the first line) per check.

    Parameters
    ----------
    kind : str or TableKind
    cols : mapping key -> ndarray, shape (N,)
        Parsed columns (int64 / float64 / str).
    empty : mapping key -> bool ndarray, shape (N,)
        Which fields of the optional columns were empty.
    file : str
        File name used in the errors.
    limits : mapping key -> (lo, hi), optional
        Ranges that replace the schema's (pixel columns bounded by the image size).

    Returns
    -------
    list of DatasetError
        Sorted by line (file-level errors last); empty when the table is valid.
    """
    kind = resolve_kind(kind)
    limits = dict(limits or {})
    errs: list[DatasetError] = []

    def first(mask: np.ndarray) -> int | None:
        idx = np.flatnonzero(mask)
        return int(idx[0]) if idx.size else None

    n = len(cols["t_ns"])
    for c in kind.columns:
        x = cols[c.key]
        e = empty.get(c.key)
        if c.dtype == "str":
            if not c.optional:
                i = first(x == "")
                if i is not None:
                    errs.append(DatasetError(file, i + 2, c.key, "empty field (required)"))
                    continue
            filled = x != ""
            if c.choices is not None:
                i = first(filled & ~np.isin(x, np.array(c.choices)))
                if i is not None:
                    errs.append(DatasetError(
                        file, i + 2, c.key, f"{str(x[i])!r} is not one of {list(c.choices)}"))
            if c.pattern is not None and n:
                rx = re.compile(c.pattern)
                # Few distinct values per column: the Python loop runs on unique values only.
                uniq, inv = np.unique(x, return_inverse=True)
                bad_u = np.array([bool(s) and rx.fullmatch(str(s)) is None for s in uniq])
                i = first(bad_u[inv.ravel()])
                if i is not None:
                    errs.append(DatasetError(
                        file, i + 2, c.key, f"{str(x[i])!r} does not match {c.pattern!r}"))
            continue
        if c.dtype == "float":
            nonfinite = ~np.isfinite(x)
            if e is not None:
                nonfinite &= ~e
            i = first(nonfinite)
            if i is not None:
                what = "NaN" if np.isnan(x[i]) else f"infinite ({x[i]})"
                extra = " (leave an optional field empty instead)" if c.optional else ""
                errs.append(DatasetError(file, i + 2, c.key, f"{what} not allowed{extra}"))
                continue
        lo, hi = limits.get(c.key, (c.lo, c.hi))
        with np.errstate(invalid="ignore"):
            bad = np.zeros(n, dtype=bool)
            if lo is not None:
                bad |= (x <= lo) if c.lo_open else (x < lo)
            if hi is not None:
                bad |= x > hi
        if e is not None:
            bad &= ~e
        i = first(bad)
        if i is not None:
            rng = _bound_text(lo, hi, c.unit)
            if c.lo_open:
                rng = "(" + rng[1:]
            errs.append(DatasetError(
                file, i + 2, c.key, f"{_fmt_value(x[i])} outside {rng}{_hint(c.hint)}"))
            continue
        if c.choices is not None:
            i = first(~np.isin(x, np.array(c.choices)))
            if i is not None:
                errs.append(DatasetError(
                    file, i + 2, c.key, f"{_fmt_value(x[i])} is not one of {list(c.choices)}"))

    for g in kind.groups:
        m = np.stack([empty[k] for k in g])
        i = first(m.any(axis=0) & ~m.all(axis=0))
        if i is not None:
            miss = [k for k in g if empty[k][i]]
            errs.append(DatasetError(
                file, i + 2, miss[0], f"empty while {', '.join(k for k in g if k not in miss)} "
                f"is given: fields {', '.join(g)} are empty together or given together"))

    for nc in kind.norms:
        v = np.stack([cols[k] for k in nc.keys], axis=-1)
        with np.errstate(invalid="ignore"):
            nrm = np.sqrt(np.einsum("ij,ij->i", v, v))
            i = first((nrm < nc.lo) | (nrm > nc.hi))
        if i is not None:
            errs.append(DatasetError(
                file, i + 2, nc.label,
                f"norm {_fmt_value(nrm[i])} outside [{nc.lo:.10g}, {nc.hi:.10g}]{_hint(nc.hint)}"))

    for r in kind.relations:
        a, b = cols[r.a], cols[r.b]
        if a.dtype.kind == "i" and b.dtype.kind == "i":
            d = a - b  # exact in int64 for timestamps
        else:
            d = a.astype(float) - b.astype(float)
        with np.errstate(invalid="ignore"):
            bad = (d < r.lo) | (d > r.hi)
        i = first(bad)
        if i is not None:
            errs.append(DatasetError(
                file, i + 2, r.a, f"{r.a} - {r.b} = {_fmt_value(d[i])} outside "
                f"[{r.lo:.10g}, {r.hi:.10g}]{_hint(r.hint)}"))

    for keys in kind.covariances:
        if n == 0:
            continue
        nn, ne, nd, ee, ed, dd = (cols[k] for k in keys)
        P = np.stack([np.stack([nn, ne, nd], -1), np.stack([ne, ee, ed], -1),
                      np.stack([nd, ed, dd], -1)], -2)
        # Non-finite entries are reported above; zero them so that eigvalsh can run.
        P = np.where(np.isfinite(P).all(axis=(-2, -1))[:, None, None], P, 0.0)
        lam = np.linalg.eigvalsh(P)
        # The written format rounds each element to ~1e-9 relative: tolerate that much.
        tol = 1e-8 * np.maximum(np.abs(lam).max(axis=-1), 1e-300)
        i = first(lam[:, 0] < -tol)
        if i is not None:
            errs.append(DatasetError(
                file, i + 2, keys[0], f"covariance {', '.join(keys)} is not positive "
                f"semi-definite (eigenvalue {lam[i, 0]:.6g} m^2)"))

    t = cols["t_ns"]
    if n > 1:
        d = np.diff(t)
        if kind.order == "strict":
            i = first(d <= 0)
            if i is not None:
                j = i + 1
                msg = (f"duplicate timestamp {t[j]} (also on line {i + 2})" if d[i] == 0 else
                       f"timestamp {t[j]} is before the previous one ({t[i]}, line {i + 2}): "
                       "timestamps must increase")
                errs.append(DatasetError(file, j + 2, "t_ns", msg))
        else:
            i = first(d < 0)
            if i is not None:
                j = i + 1
                errs.append(DatasetError(
                    file, j + 2, "t_ns", f"timestamp {t[j]} is before the previous one "
                    f"({t[i]}, line {i + 2}): timestamps must not decrease"))
            else:
                others = [k for k in kind.unique if k != "t_ns"]
                codes = [np.unique(cols[k], return_inverse=True)[1].ravel() for k in others]
                order = np.lexsort((*codes[::-1], t))
                same = t[order][1:] == t[order][:-1]
                for cd in codes:
                    same &= cd[order][1:] == cd[order][:-1]
                if same.any():
                    later = order[1:][same]
                    k = int(np.argmin(later))
                    j, i0 = int(later[k]), int(order[:-1][same][k])
                    vals = ", ".join(f"{kk}={_fmt_value(cols[kk][j])}" for kk in kind.unique)
                    errs.append(DatasetError(
                        file, j + 2, others[0] if others else "t_ns",
                        f"duplicate row key ({vals}) (also on line {i0 + 2}): "
                        f"({', '.join(kind.unique)}) must be unique"))

    for s in kind.stats:
        if n < s.min_rows:
            continue
        v = np.stack([cols[k] for k in s.keys], axis=-1)
        v = v[np.isfinite(v).all(axis=-1)]  # non-finite rows are reported above
        if v.shape[0] < s.min_rows:
            continue
        med = float(np.median(np.sqrt(np.einsum("ij,ij->i", v, v))))
        if not s.lo <= med <= s.hi:
            errs.append(DatasetError(
                file, None, s.keys[0],
                f"{s.label} = {med:.6g} outside [{s.lo:g}, {s.hi:g}]{_hint(s.hint)}"))

    errs.sort(key=lambda e: (e.line is None, e.line or 0))
    return errs


# ------------------------------------------------------------------------------------ writing
def _as_columns(kind: TableKind, columns: Mapping, file: str):
    missing = [k for k in kind.keys if k not in columns]
    if missing:
        raise DatasetError(file, None, missing[0], f"missing column(s) {missing} "
                           f"(kind {kind.name} needs {list(kind.keys)})")
    extra = [k for k in columns if k not in kind.keys]
    if extra:
        raise DatasetError(file, None, str(extra[0]), f"unknown column(s) {extra} for kind "
                           f"{kind.name} (columns: {list(kind.keys)})")
    cols: dict[str, np.ndarray] = {}
    empty: dict[str, np.ndarray] = {}
    n = None
    for c in kind.columns:
        raw = columns[c.key]
        if c.dtype in ("int64", "int"):
            x = np.asarray(raw)
            integral_floats = (
                c.dtype == "int" and x.dtype.kind == "f" and bool(np.all(np.isfinite(x)))
                and bool(np.all(x == np.round(x)))
            )
            if x.dtype.kind in "biu" or integral_floats or x.size == 0:
                x = x.astype(np.int64)
            else:
                # Timestamps must be made integers by the caller: a silent float->int cast
                # would hide rounding (t_s * 1e9 is rarely a whole number).
                raise DatasetError(file, None, c.key, f"needs integers, got dtype {x.dtype}")
        elif c.dtype == "float":
            try:
                x = np.asarray(raw, dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise DatasetError(file, None, c.key, f"not numbers: {exc}") from None
            if c.optional:
                empty[c.key] = np.isnan(x)
        else:
            if isinstance(raw, np.ndarray) and raw.dtype.kind == "U":
                x = raw
            elif np.ndim(raw) == 1:
                x = np.array(["" if v is None else str(v) for v in raw], dtype=str)
            else:
                x = np.asarray(raw, dtype=str)
            if c.optional:
                empty[c.key] = x == ""
            if x.size and ((np.char.find(x, ",") >= 0) | (np.char.find(x, "\n") >= 0)).any():
                raise DatasetError(file, None, c.key, "text fields must not contain ',' or newlines")
        if x.ndim != 1:
            raise DatasetError(file, None, c.key, f"needs a 1-D array, got shape {x.shape}")
        if n is None:
            n = x.shape[0]
        elif x.shape[0] != n:
            raise DatasetError(file, None, c.key, f"has {x.shape[0]} rows, t_ns has {n}")
        cols[c.key] = x
    return cols, empty


def format_table(kind: str | TableKind, cols: Mapping[str, np.ndarray]) -> bytes:
    """Bytes of a table file (header and rows); the same values give the same bytes.

    ``cols`` must already hold the schema's dtypes (see :func:`write_table`, which checks).
    """
    kind = resolve_kind(kind)
    seqs = []
    fmts = []
    for c in kind.columns:
        x = cols[c.key]
        if c.dtype == "str":
            seqs.append(x.tolist())
            fmts.append("%s")
        elif c.dtype == "float" and c.optional:
            f = c.fmt
            seqs.append([f % v if v == v else "" for v in x.tolist()])
            fmts.append("%s")
        else:
            seqs.append(x.tolist())
            fmts.append(c.fmt)
    row = ",".join(fmts)
    lines = [kind.header_line]
    if seqs and len(seqs[0]):
        lines.append("\n".join(map(row.__mod__, zip(*seqs))))
    return ("\n".join(lines) + "\n").encode("utf-8")


def write_table(
    path: str | os.PathLike,
    kind: str | TableKind,
    columns: Mapping[str, np.ndarray],
    *,
    name: str | None = None,
    limits: Mapping[str, tuple[float, float]] | None = None,
    fsync: bool = True,
) -> Path:
    """Check a table and write it atomically with deterministic formatting.

    Parameters
    ----------
    path : path-like
        Destination file.
    kind : str or TableKind
        Table kind (a key of :data:`coopnav.io.schema.KINDS`).
    columns : mapping key -> array_like, shape (N,)
        Exactly the kind's column keys. Integer columns need integer (or bool) arrays;
        optional float columns take NaN for an empty field, optional str columns ``""``.
    name : str, optional
        File name used in errors (default: ``path``).
    limits : mapping, optional
        Range overrides, as in :func:`read_table`.
    fsync : bool
        See :func:`atomic_write_bytes`.

    Returns
    -------
    Path

    Raises
    ------
    DatasetError
        Naming the column (and the line the row would have) of the first problem: the writer
        refuses what the reader would reject.
    """
    kind = resolve_kind(kind)
    file = name if name is not None else str(path)
    cols, empty = _as_columns(kind, columns, file)
    errs = check_columns(kind, cols, empty, file, limits=limits)
    if errs:
        raise errs[0]
    return atomic_write_bytes(path, format_table(kind, cols), fsync=fsync)


# ------------------------------------------------------------------------------------ reading
def _split_unit(h: str) -> tuple[str, str | None]:
    m = _HEADER_RE.match(h.strip())
    name, unit = m.group(1), m.group(2)
    return name, (unit.strip() if unit is not None else None)


def _check_header(line: str, kind: TableKind, file: str) -> None:
    expected = kind.header_line
    if not line.startswith("#"):
        raise DatasetError(file, 1, None, f"no header line: expected {expected!r} (EuRoC style, "
                           "starting with '#')")
    parts = [_split_unit(h) for h in line[1:].split(",")]
    names = [p[0] for p in parts]
    found = {}
    for i, (nm, unit) in enumerate(parts):
        if nm in found:
            raise DatasetError(file, 1, None, f"column {nm!r} appears twice in the header")
        found[nm] = (i, unit)
    for c in kind.columns:
        if c.name not in found:
            raise DatasetError(file, 1, c.key, f"missing column {c.header!r} in the header "
                               f"(expected {expected!r})")
    for c in kind.columns:
        unit = found[c.name][1]
        if (unit or None) != (c.unit or None):
            raise DatasetError(file, 1, c.key, f"column {c.name!r} has unit "
                               f"[{unit if unit is not None else ''}], the format needs "
                               f"[{c.unit or ''}]")
    known = {c.name for c in kind.columns}
    for nm in names:
        if nm not in known:
            raise DatasetError(file, 1, None, f"unexpected column {nm!r} in the header "
                               f"(expected {expected!r})")
    for i, c in enumerate(kind.columns):
        if names[i] != c.name:
            raise DatasetError(file, 1, c.key, f"column {i + 1} is {names[i]!r}, expected "
                               f"{c.name!r}: columns must be in the order {expected!r}")


def _loadtxt_dtype(kind: TableKind) -> np.dtype:
    dt = []
    for c in kind.columns:
        if c.dtype in ("int64", "int"):
            dt.append((c.key, "i8"))
        elif c.dtype == "float":
            dt.append((c.key, "f8"))
        else:
            dt.append((c.key, f"U{_STR_WIDTH}"))
    return np.dtype(dt)


def _fill_empty_with_nan(body: list[str]) -> list[str] | None:
    """Write ``nan`` into empty fields so that one float parse reads them as NaN; None if the
    text already holds a literal NaN (it would pass for an empty field: the slow pass rules)."""
    text = "\n".join(body)
    if "nan" in text.lower():
        return None
    # Twice, because ",,," overlaps; then empty last fields.
    text = text.replace(",,", ",nan,").replace(",,", ",nan,")
    text = text.replace(",\n", ",nan\n")
    if text.endswith(","):
        text += "nan"
    return text.split("\n")


def _parse_fast(body: list[str], kind: TableKind):
    """One C-level parse of all rows; None if anything looks off (the slow pass decides)."""
    optional_floats = [c.key for c in kind.columns if c.optional and c.dtype == "float"]
    if optional_floats:
        body = _fill_empty_with_nan(body)
        if body is None:
            return None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            rec = np.loadtxt(body, delimiter=",", dtype=_loadtxt_dtype(kind), comments=None,
                             quotechar=None, ndmin=1)
    except (ValueError, TypeError, UserWarning):
        return None
    if rec.shape[0] != len(body):
        return None  # loadtxt skips blank lines: the slow pass reports them with their line
    cols, empty = {}, {}
    for c in kind.columns:
        x = np.ascontiguousarray(rec[c.key])
        if x.dtype.kind == "U":
            if x.size and int(np.char.str_len(x).max()) >= _STR_WIDTH:
                return None  # possibly truncated by loadtxt
            if optional_floats and (x == "nan").any():
                return None  # an empty text field that the NaN filling touched
            if c.optional:
                empty[c.key] = x == ""
        elif c.key in optional_floats:
            empty[c.key] = np.isnan(x)  # literal NaNs were excluded above
        cols[c.key] = x
    return cols, empty


def _parse_slow(body: list[str], kind: TableKind, file: str):
    """Exact line-by-line parse; raises at the first field that does not parse."""
    ncol = len(kind.columns)
    vals: list[list] = [[] for _ in range(ncol)]
    for i, line in enumerate(body):
        lineno = i + 2
        fields = line.split(",")
        if len(fields) != ncol:
            more = " (empty line?)" if not line.strip() else ""
            raise DatasetError(file, lineno, None, f"expected {ncol} comma-separated fields, "
                               f"found {len(fields)}{more}")
        for j, (c, s) in enumerate(zip(kind.columns, fields)):
            if c.dtype == "str":
                vals[j].append(s)
                continue
            if s.strip() == "":
                if c.optional:
                    vals[j].append(np.nan)
                    continue
                raise DatasetError(file, lineno, c.key, "empty field (required)")
            if c.dtype in ("int64", "int"):
                if _INT_RE.match(s) is None:
                    raise DatasetError(file, lineno, c.key, f"not an integer ({s!r})")
                v = int(s)
                if not _INT64_MIN <= v <= _INT64_MAX:
                    raise DatasetError(file, lineno, c.key, f"integer out of int64 range ({s!r})")
                vals[j].append(v)
            else:
                try:
                    if "_" in s:  # Python's float() takes '1_000'; a CSV reader must not
                        raise ValueError(s)
                    v = float(s)
                except ValueError:
                    raise DatasetError(file, lineno, c.key, f"not a number ({s!r})") from None
                if not np.isfinite(v):
                    what = "NaN" if v != v else f"infinite ({s.strip()})"
                    extra = " (leave an optional field empty instead)" if c.optional else ""
                    raise DatasetError(file, lineno, c.key, f"{what} not allowed{extra}")
                vals[j].append(v)
    cols, empty = {}, {}
    for c, v in zip(kind.columns, vals):
        if c.dtype in ("int64", "int"):
            cols[c.key] = np.array(v, dtype=np.int64)
        elif c.dtype == "float":
            x = np.array(v, dtype=np.float64)
            cols[c.key] = x
            if c.optional:
                # Non-finite values were rejected above, so NaN here means "empty field".
                empty[c.key] = np.isnan(x)
        else:
            x = np.array(v, dtype=str)
            cols[c.key] = x
            if c.optional:
                empty[c.key] = x == ""
    return cols, empty


def _read_lines(path: Path, file: str) -> list[str]:
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise DatasetError(file, None, None, "missing file") from None
    except IsADirectoryError:
        raise DatasetError(file, None, None, "is a folder, expected a file") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        raise DatasetError(file, line, None, f"not UTF-8 text (byte {exc.start})") from None
    if text.startswith("\ufeff"):
        text = text[1:]
    # Split on LF only (CRLF tolerated): str.splitlines would also split on form feeds and
    # other separators and shift the line numbers of the errors.
    lines = text.split("\n")
    if any(ln.endswith("\r") for ln in lines):
        lines = [ln[:-1] if ln.endswith("\r") else ln for ln in lines]
    while lines and not lines[-1].strip():
        lines.pop()  # trailing blank lines carry no data
    if not lines:
        raise DatasetError(file, 1, None, "empty file (no header line)")
    return lines


def _load(path, kind, name, limits):
    kind = resolve_kind(kind)
    path = Path(path)
    file = name if name is not None else str(path)
    lines = _read_lines(path, file)
    _check_header(lines[0], kind, file)
    body = lines[1:]
    if body:
        parsed = _parse_fast(body, kind)
        if parsed is None:
            parsed = _parse_slow(body, kind, file)
    else:
        parsed = _parse_slow(body, kind, file)
    cols, empty = parsed
    return cols, check_columns(kind, cols, empty, file, limits=limits)


def read_table(
    path: str | os.PathLike,
    kind: str | TableKind,
    *,
    name: str | None = None,
    limits: Mapping[str, tuple[float, float]] | None = None,
) -> dict[str, np.ndarray]:
    """Read and validate a table file.

    Parameters
    ----------
    path : path-like
    kind : str or TableKind
    name : str, optional
        File name used in errors (the flight readers pass the path relative to the flight).
    limits : mapping key -> (lo, hi), optional
        Ranges that replace the schema's, e.g. label pixels bounded by the image size.

    Returns
    -------
    dict key -> ndarray, shape (N,)
        int64 for integer columns, float64 for float columns (NaN where an optional field is
        empty), str for text columns.

    Raises
    ------
    DatasetError
        For the first problem: missing file, header (missing/unexpected/misplaced column, wrong
        unit; line 1), a field that does not parse, NaN/inf, a value outside its plausibility
        range, timestamps not increasing, duplicate keys.
    """
    cols, errs = _load(path, kind, name, limits)
    if errs:
        raise errs[0]
    return cols


def check_table_file(
    path: str | os.PathLike,
    kind: str | TableKind,
    *,
    name: str | None = None,
    limits: Mapping[str, tuple[float, float]] | None = None,
) -> tuple[dict[str, np.ndarray] | None, list[DatasetError]]:
    """Like :func:`read_table` but returns ``(columns or None, all errors)`` and never raises
    :class:`DatasetError` (one error per failed check, so a report shows them all)."""
    try:
        return _load(path, kind, name, limits)
    except DatasetError as e:
        return None, [e]
