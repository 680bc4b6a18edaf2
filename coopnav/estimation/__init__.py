"""Estimation cases behind ``coopnav estimate`` and ``coopnav compare``.

A *case* is one navigation problem with its own filters: ``chief`` (architecture 1, the
chief/deputy EKF, :mod:`coopnav.estimation.chief`) and ``son`` (architecture 2, the
father/son filter, :mod:`coopnav.estimation.son`). :data:`CASES` maps each name to its
module; :func:`load_case` imports it on demand, so the CLI starts without scipy/filterpy.

A case module provides

- ``METHODS`` — tuple of method names (``"ekf"``, later ``"graph"`` …);
- ``CONFIGS`` — mapping of configuration names compared by ``coopnav compare``;
- ``add_arguments(estimate_parser, compare_parser)`` — its own flags (never the common ones
  of :mod:`coopnav.commands.estimate`: ``flight, --case, --method, --los, --seed,
  --converge-s, --engine, --output-rate, --out, --json`` and ``--methods`` for compare);
- ``estimate_from_args(args) -> dict`` — one run, the summary of
  :func:`coopnav.estimation.common.summary_keys` (and more);
- ``compare_from_args(args) -> list[dict]`` — one row per (method, config), each with the
  summary keys plus ``method`` and ``config``.

Shared machinery (flight → measurements, initialisation, results CSV, metrics) is in
:mod:`coopnav.estimation.common`.
"""

from __future__ import annotations

import importlib
from types import ModuleType

__all__ = ["CASES", "load_case", "available_cases"]

#: case name → module implementing it
CASES: dict[str, str] = {
    "chief": "coopnav.estimation.chief",
    "son": "coopnav.estimation.son",
}


def load_case(name: str) -> ModuleType:
    """Import the module of a case.

    Parameters
    ----------
    name : str
        A key of :data:`CASES`.

    Returns
    -------
    module

    Raises
    ------
    ValueError
        Unknown case, or a case whose module does not exist yet ("not implemented yet").
    """
    if name not in CASES:
        raise ValueError(f"--case: expected one of {list(CASES)}, got {name!r}")
    modname = CASES[name]
    try:
        return importlib.import_module(modname)
    except ModuleNotFoundError as exc:
        if exc.name != modname:  # a genuine missing dependency inside the module: do not hide it
            raise
        raise ValueError(f"--case {name}: not implemented yet ({modname} does not exist)") from None


def available_cases() -> dict[str, ModuleType]:
    """The cases whose module can be imported, in :data:`CASES` order."""
    out = {}
    for name in CASES:
        try:
            out[name] = load_case(name)
        except ValueError:
            continue
    return out
