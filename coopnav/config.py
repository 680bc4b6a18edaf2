"""Typed, line-aware access to YAML configuration (scenario files).

A :class:`Section` wraps one mapping of a YAML document and remembers where every key came
from, so that a bad or missing value raises ``ValueError`` naming the file, the line and the
key path, e.g. ``data/scenarios/ft1.yaml:14: vehicles[0].camera.rate_hz: must be > 0 (got -1)``.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import yaml

__all__ = ["ConfigError", "Section", "load_yaml_section"]

_MISSING = object()


class ConfigError(ValueError):
    """A configuration value is missing or invalid; the message names file, line and key."""


def _marks(node: yaml.Node) -> Any:
    """Mirror a composed YAML node tree as (value-with-marks) so lines can be looked up."""
    if isinstance(node, yaml.MappingNode):
        return {k.value: (k.start_mark.line + 1, _marks(v)) for k, v in node.value if isinstance(k, yaml.ScalarNode)}
    if isinstance(node, yaml.SequenceNode):
        return [(item.start_mark.line + 1, _marks(item)) for item in node.value]
    return None


class Section:
    """A mapping from a YAML file with its key path and line numbers.

    Parameters
    ----------
    data : dict
        The parsed mapping.
    path : str
        Key path of this section (``""`` at the root).
    source : str
        File name for messages.
    line : int
        Line of the section itself.
    marks : dict or None
        Line numbers of the keys (from :func:`load_yaml_section`).
    """

    def __init__(self, data: Any, path: str = "", source: str = "<config>", line: int = 0, marks=None):
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise ConfigError(f"{source}:{line}: {path or '<root>'}: expected a mapping, got {type(data).__name__}")
        self._data = data
        self.path = path
        self.source = source
        self.line = line
        self._marks = marks if isinstance(marks, dict) else {}

    # ----------------------------------------------------------------- helpers
    def _key_path(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def line_of(self, key: str) -> int:
        """Line of ``key`` (or of this section if unknown)."""
        m = self._marks.get(key)
        return m[0] if m else self.line

    def error(self, key: str, message: str) -> ConfigError:
        """A :class:`ConfigError` located at ``key``."""
        return ConfigError(f"{self.source}:{self.line_of(key)}: {self._key_path(key)}: {message}")

    def __contains__(self, key: str) -> bool:
        return key in self._data

    def keys(self) -> Iterator[str]:
        return iter(self._data.keys())

    def __iter__(self) -> Iterator[str]:
        return iter(self._data)

    def raw(self) -> dict:
        """The underlying mapping (a shallow copy)."""
        return dict(self._data)

    def check_keys(self, allowed: set[str] | frozenset[str]) -> None:
        """Raise on a key that is not in ``allowed`` (catches typos in scenario files)."""
        for k in self._data:
            if k not in allowed:
                raise self.error(k, f"unknown key (allowed: {', '.join(sorted(allowed))})")

    # ----------------------------------------------------------------- typed getters
    def get(self, key: str, default: Any = _MISSING) -> Any:
        """Raw value, or ``default``; missing without default → error."""
        if key in self._data and self._data[key] is not None:
            return self._data[key]
        if default is _MISSING:
            raise self.error(key, "required key is missing")
        return default

    def float(
        self,
        key: str,
        default: Any = _MISSING,
        *,
        min: float | None = None,
        max: float | None = None,
        positive: bool = False,
    ) -> float:
        """A finite float with optional bounds."""
        v = self.get(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.error(key, f"expected a number, got {v!r}")
        v = float(v)
        if v != v or v in (float("inf"), float("-inf")):
            raise self.error(key, f"must be finite (got {v})")
        if positive and not v > 0:
            raise self.error(key, f"must be > 0 (got {v})")
        if min is not None and v < min:
            raise self.error(key, f"must be >= {min} (got {v})")
        if max is not None and v > max:
            raise self.error(key, f"must be <= {max} (got {v})")
        return v

    def int(self, key: str, default: Any = _MISSING, *, min: int | None = None, max: int | None = None) -> int:
        """An integer with optional bounds."""
        v = self.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(key, f"expected an integer, got {v!r}")
        if min is not None and v < min:
            raise self.error(key, f"must be >= {min} (got {v})")
        if max is not None and v > max:
            raise self.error(key, f"must be <= {max} (got {v})")
        return int(v)

    def str(self, key: str, default: Any = _MISSING, *, choices: tuple[str, ...] | None = None) -> str:
        """A string, optionally one of ``choices``."""
        v = self.get(key, default)
        if not isinstance(v, str):
            raise self.error(key, f"expected a string, got {v!r}")
        if choices is not None and v not in choices:
            raise self.error(key, f"must be one of {', '.join(choices)} (got {v!r})")
        return v

    def bool(self, key: str, default: Any = _MISSING) -> bool:
        """A boolean."""
        v = self.get(key, default)
        if not isinstance(v, bool):
            raise self.error(key, f"expected true/false, got {v!r}")
        return v

    def floats(self, key: str, n: int | None = None, default: Any = _MISSING, *, broadcast: bool = True) -> list[float]:
        """A list of finite floats (of length ``n`` if given); a scalar is broadcast to ``n``
        unless ``broadcast`` is false (for values such as intrinsics, where it is a mistake)."""
        v = self.get(key, default)
        if broadcast and isinstance(v, (int, float)) and not isinstance(v, bool) and n is not None:
            v = [v] * n
        if not isinstance(v, (list, tuple)) or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in v
        ):
            raise self.error(key, f"expected a list of numbers, got {v!r}")
        if n is not None and len(v) != n:
            raise self.error(key, f"expected {n} numbers, got {len(v)}")
        out = [float(x) for x in v]
        if any(x != x or abs(x) == float("inf") for x in out):
            raise self.error(key, "values must be finite")
        return out

    def section(self, key: str, default: Any = _MISSING) -> Section:
        """A nested mapping as a :class:`Section` (an absent optional one is empty)."""
        v = self.get(key, {} if default is _MISSING else default) if key not in self._data else self._data[key]
        if key not in self._data and default is _MISSING:
            raise self.error(key, "required section is missing")
        m = self._marks.get(key)
        return Section(v, self._key_path(key), self.source, m[0] if m else self.line, m[1] if m else None)

    def sections(self, key: str) -> list[Section]:
        """A list of mappings as sections."""
        v = self.get(key)
        if not isinstance(v, list):
            raise self.error(key, f"expected a list, got {type(v).__name__}")
        m = self._marks.get(key)
        item_marks = m[1] if m and isinstance(m[1], list) else []
        out = []
        for i, item in enumerate(v):
            im = item_marks[i] if i < len(item_marks) else (self.line_of(key), None)
            out.append(Section(item, f"{self._key_path(key)}[{i}]", self.source, im[0], im[1]))
        return out


def load_yaml_section(path: str | Path) -> Section:
    """Parse a YAML file into a root :class:`Section` with line numbers.

    Raises
    ------
    ConfigError
        If the file is missing, unreadable or not valid YAML (the message names the line).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{path}:{mark.line + 1}" if mark else str(path)
        raise ConfigError(f"{where}: invalid YAML: {getattr(exc, 'problem', exc)}") from None
    return Section(data, "", str(path), 1, _marks(node) if node is not None else None)
