"""Simulated flights shared by the simulator tests (``images=False``).

Each flight is simulated once per test session. Under pytest-xdist the workers share them: the
first worker that needs a flight simulates it under a file lock in the session's common temporary
folder, the others wait for it and reuse it. ``simulate_flight`` writes into ``<out>.partial`` and
renames it when complete, so a folder that exists is a finished flight.

The seeds are deliberately *not* the presets' own: the acceptance of the simulator is checked on
seeds nobody tuned it on.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from coopnav.io import Flight
from coopnav.sim.simulate import simulate_flight

#: seed of each shared full-length flight (none of them is the preset's own seed)
FLIGHT_SEEDS = {"ft1": 501, "ft2": 502, "ft3": 503, "ft1-2dep": 504, "canyon": 505}


@contextlib.contextmanager
def _locked(lock_path: Path) -> Iterator[None]:
    """An exclusive inter-process lock (POSIX ``flock``)."""
    import fcntl

    with open(lock_path, "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _shared_root(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, bool]:
    """Folder for the shared flights and whether workers can share it (a lock is available)."""
    base = tmp_path_factory.getbasetemp()
    try:
        import fcntl  # noqa: F401

        shared = True
    except ImportError:  # no flock (Windows): every worker simulates its own flights
        shared = False
    if shared and os.environ.get("PYTEST_XDIST_WORKER"):
        base = base.parent  # common to all workers of this run
    root = base / "coopnav_sim_flights"
    root.mkdir(parents=True, exist_ok=True)
    return root, shared


@pytest.fixture(scope="session")
def sim_flight(tmp_path_factory) -> Callable[..., Path]:
    """``sim_flight(preset, seed, duration_s=None, camera_rate_hz=None) -> Path`` of a finished
    flight simulated without images (each distinct call simulated once per session)."""
    root, shared = _shared_root(tmp_path_factory)

    def get(preset: str, seed: int, duration_s: float | None = None, camera_rate_hz: float | None = None) -> Path:
        name = f"{preset}_s{seed}_d{duration_s}_c{camera_rate_hz}"
        out = root / name
        lock = _locked(root / f"{name}.lock") if shared else contextlib.nullcontext()
        with lock:
            if not (out / "flight.yaml").is_file():
                simulate_flight(
                    preset,
                    out,
                    seed=seed,
                    duration_s=duration_s,
                    camera_rate_hz=camera_rate_hz,
                    images=False,
                    progress=False,
                    overwrite=True,
                )
        return out

    return get


def _full(preset: str):
    @pytest.fixture(scope="session")
    def fixture(sim_flight) -> Path:
        return sim_flight(preset, FLIGHT_SEEDS[preset])

    fixture.__doc__ = f"Folder of a full-length {preset} flight (seed {FLIGHT_SEEDS[preset]}, no images)."
    return fixture


ft1_dir = _full("ft1")
ft2_dir = _full("ft2")
ft3_dir = _full("ft3")
ft1_2dep_dir = _full("ft1-2dep")
canyon_dir = _full("canyon")


@pytest.fixture(scope="session")
def short_dir(sim_flight) -> Path:
    """A 30 s canyon flight (two vehicles, every sensor kind but relative): cheap to copy and break."""
    return sim_flight("canyon", 77, duration_s=30.0)


@pytest.fixture(scope="session")
def open_flight() -> Callable[[Path], Flight]:
    """``open_flight(path) -> Flight``, cached per session (tables are read-only and cached)."""
    cache: dict[Path, Flight] = {}

    def get(path: Path) -> Flight:
        if path not in cache:
            cache[path] = Flight.open(path)
        return cache[path]

    return get
