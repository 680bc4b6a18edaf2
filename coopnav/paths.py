"""Where the shipped data lives, from a checkout and from an installed wheel."""

from __future__ import annotations

import importlib.resources
from pathlib import Path

__all__ = ["data_path"]


def data_path(*parts: str) -> Path:
    """Path of a file or folder under the project's ``data/`` directory.

    In a checkout ``data/`` sits next to the ``coopnav`` package; an installed wheel ships the
    same tree as the package resource ``coopnav/_data`` (see ``pyproject.toml``).

    Parameters
    ----------
    *parts : str
        Path components below ``data/``, e.g. ``data_path("gnss", "gps_almanac.yaml")``.

    Returns
    -------
    Path
    """
    root = Path(__file__).resolve().parent.parent / "data"
    if not root.is_dir():
        root = Path(str(importlib.resources.files("coopnav") / "_data"))
    return root.joinpath(*parts)
