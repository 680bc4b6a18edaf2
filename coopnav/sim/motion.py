"""Build the vehicles' trajectories from a scenario's ``motion`` sections.

Two kinds of motion are supported (see ``docs/scenarios.md``):

``free``
    ``center_n + drift_v_n·t + wander(t) + jitter(t)``: a slow random wander (quintic spline
    through Gaussian knots every ``wander_knot_s``) plus a fast, small position jitter that
    stands for gusts and hand-flying (it is what makes roll and pitch move from second to
    second, as in the paper's flights).

``relative``
    Relative to another vehicle ``to``: the relative position is built from range, azimuth
    and elevation processes (or a horizontal range and an absolute height), each a smooth
    random process, plus its own jitter. This is how a scenario controls the range statistics
    of the paper's Table 2 directly.

The yaw of each vehicle is ``track`` (towards another vehicle's true bearing, so its camera
looks at it), ``random`` (a smooth random heading), or ``course`` (along the velocity); a
smooth wander and the commanded 360° turns are added on top.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import Section
from .trajectory import SumSpline, Trajectory, TurnSchedule, constant_spline, smooth_random, turn_profile

__all__ = ["build_trajectories", "VehicleMotion"]

_D2R = np.pi / 180.0


@dataclass(frozen=True)
class VehicleMotion:
    """A vehicle's trajectory and its commanded turns."""

    name: str
    trajectory: Trajectory
    turns: TurnSchedule | None


class _RelativePosition:
    """Position of a vehicle = base position + spherical relative offset (spline-like)."""

    def __init__(self, base, rng_spl, az_spl, el_spl, mode: str, order: int = 0):
        self.base = base
        self.r, self.az, self.el = rng_spl, az_spl, el_spl
        self.mode = mode
        self.order = order

    def _rho(self, t: np.ndarray) -> np.ndarray:
        r, az, el = (np.asarray(f(t), float) for f in (self.r, self.az, self.el))
        if self.mode == "spherical":
            return np.stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), -r * np.sin(el)], -1)
        # "horizontal": r is the horizontal range, el carries the absolute down coordinate.
        return np.stack([r * np.cos(az), r * np.sin(az), np.zeros_like(r)], -1)

    def __call__(self, t):
        t = np.asarray(t, float)
        if self.order == 0:
            p = np.asarray(self.base(t), float) + self._rho(t)
            if self.mode == "horizontal":
                p[..., 2] = np.asarray(self.el(t), float)
            return p
        # Derivatives by a 5-point central difference of the analytic function: the pieces are
        # quintic splines, so h = 5 ms gives errors ~1e-10 of the signal: consistent with the IMU.
        h = 5e-3
        f = _RelativePosition(self.base, self.r, self.az, self.el, self.mode, 0)
        if self.order == 1:
            return (f(t - 2 * h) - 8 * f(t - h) + 8 * f(t + h) - f(t + 2 * h)) / (12 * h)
        if self.order == 2:
            return (-f(t - 2 * h) + 16 * f(t - h) - 30 * f(t) + 16 * f(t + h) - f(t + 2 * h)) / (12 * h * h)
        raise ValueError(f"derivative order {self.order} not supported")

    def derivative(self, k: int = 1):
        if self.order + k > 2:
            raise ValueError("only first and second derivatives are available")
        return _RelativePosition(self.base, self.r, self.az, self.el, self.mode, self.order + k)


class _Offset:
    """A scalar process plus a constant (spline-like)."""

    def __init__(self, f, offset: float):
        self.f, self.offset = f, offset

    def __call__(self, t):
        return np.asarray(self.f(t), float) + self.offset

    def derivative(self, k: int = 1):
        return self.f.derivative(k)


def _turns(sec: Section, duration: float, rng: np.random.Generator, shortened: bool = False) -> TurnSchedule | None:
    if not sec.raw():
        return None
    sec.check_keys(
        {"count", "duration_s", "first_s", "end_margin_s", "jitter_s", "direction"}
        | ({"nominal_duration_s"} if shortened else set())
    )
    k = sec.int("count", min=0, max=100)
    if k == 0:
        return None
    T = sec.float("duration_s", positive=True)
    first = sec.float("first_s", 30.0, min=0.0)
    margin = sec.float("end_margin_s", 20.0, min=0.0)
    jitter = sec.float("jitter_s", 5.0, min=0.0)
    direction = sec.str("direction", "alternate", choices=("alternate", "cw", "ccw", "random"))
    span = duration - first - margin - T
    if span <= 0 or k * T > span + T:
        if not shortened:
            raise sec.error("count", f"{k} turns of {T} s do not fit in the flight ({duration} s)")
        # A flight shortened on the command line keeps the turns that fit, at the same spacing.
        gap_nominal = (sec.float("nominal_duration_s", duration) - first - margin - T) / max(k - 1, 1)
        k = 0 if span <= 0 else min(k, int(span // max(gap_nominal, T)) + 1)
        if k == 0:
            return None
    gap = span / max(k - 1, 1) if k > 1 else 0.0
    starts = first + gap * np.arange(k) + rng.uniform(-1, 1, k) * min(jitter, max(0.0, (gap - T) / 2))
    if direction == "alternate":
        dirs = np.where(np.arange(k) % 2 == 0, 1.0, -1.0)
    elif direction == "cw":
        dirs = np.ones(k)
    elif direction == "ccw":
        dirs = -np.ones(k)
    else:
        dirs = rng.choice([-1.0, 1.0], k)
    return TurnSchedule(starts, np.full(k, T), dirs)


def _jitter(sec: Section, duration: float, rng: np.random.Generator):
    sig = sec.floats("jitter_sigma_m", 3, [0.05, 0.05, 0.03])
    knot = sec.float("jitter_knot_s", 0.8, positive=True)
    if max(sig) == 0:
        return constant_spline(0.0, duration, [0.0, 0.0, 0.0])
    return smooth_random(rng, 0.0, duration, knot, sig, 0.0, dim=3)


_FREE_KEYS = {
    "type",
    "center_n",
    "drift_v_n",
    "wander_sigma_m",
    "wander_knot_s",
    "jitter_sigma_m",
    "jitter_knot_s",
    "yaw",
}
_REL_KEYS = {
    "type",
    "to",
    "range",
    "horizontal_range",
    "azimuth",
    "elevation",
    "down",
    "jitter_sigma_m",
    "jitter_knot_s",
    "yaw",
}


def _process(
    sec: Section, key: str, duration: float, rng: np.random.Generator, unit: float = 1.0, default: dict | None = None
):
    """A smooth random scalar process from ``{mean, sigma, knot_s[, min, max]}`` (unit-scaled)."""
    s = sec.section(key) if default is None else sec.section(key, default)
    suffix = "_deg" if unit == _D2R else "_m"
    s.check_keys({f"mean{suffix}", f"sigma{suffix}", "knot_s", f"min{suffix}", f"max{suffix}", "exact"})
    mean = s.float(f"mean{suffix}")
    sigma = s.float(f"sigma{suffix}", 0.0, min=0.0)
    knot = s.float("knot_s", 30.0, positive=True)
    lo = s.float(f"min{suffix}", None) if f"min{suffix}" in s else None
    hi = s.float(f"max{suffix}", None) if f"max{suffix}" in s else None
    if sigma == 0.0:
        return constant_spline(0.0, duration, mean * unit)
    return smooth_random(
        rng,
        0.0,
        duration,
        knot,
        sigma * unit,
        mean * unit,
        lower=None if lo is None else lo * unit,
        upper=None if hi is None else hi * unit,
        exact=s.bool("exact", False),
    )


def build_trajectories(
    vehicles: list[Section],
    duration: float,
    g_n: np.ndarray,
    rng: np.random.Generator,
    nominal_duration: float | None = None,
) -> dict[str, VehicleMotion]:
    """Trajectories of all vehicles of a scenario.

    Parameters
    ----------
    vehicles : list of Section
        The scenario's ``vehicles`` entries (each with ``name`` and ``motion``).
    duration : float
        Flight duration, s.
    g_n : array (3,)
        Gravity in NED, m/s².
    rng : numpy.random.Generator
        Drawn in vehicle order, so a given seed always gives the same flight.
    nominal_duration : float, optional
        The scenario file's own duration when ``duration`` was shortened on the command line:
        commanded turns that no longer fit are dropped (keeping their spacing) instead of
        being an error.

    Returns
    -------
    dict name → VehicleMotion
    """
    names = [v.str("name") for v in vehicles]
    by_name = dict(zip(names, vehicles))
    positions: dict[str, object] = {}
    azimuths: dict[str, tuple[str, object]] = {}
    pending = list(names)
    # Resolve "relative" vehicles after their base (a chain of any depth, no cycles).
    for _ in range(len(names) + 1):
        progressed = False
        for name in list(pending):
            m = by_name[name].section("motion")
            kind = m.str("type", choices=("free", "relative"))
            if kind == "free":
                m.check_keys(_FREE_KEYS)
                center = m.floats("center_n", 3, [0.0, 0.0, -30.0])
                drift = np.array(m.floats("drift_v_n", 3, [0.0, 0.0, 0.0]))
                wsig = m.floats("wander_sigma_m", 3, [30.0, 30.0, 3.0])
                wknot = m.float("wander_knot_s", 25.0, positive=True)
                wander = smooth_random(rng, 0.0, duration, wknot, wsig, center, dim=3)
                tk = np.linspace(-10.0, duration + 10.0, 8)
                lin = constant_spline(0.0, duration, [0.0, 0.0, 0.0])
                if np.any(drift):
                    from scipy.interpolate import make_interp_spline

                    lin = make_interp_spline(tk, tk[:, None] * drift[None, :], k=5)
                positions[name] = SumSpline(wander, lin, _jitter(m, duration, rng))
            else:
                m.check_keys(_REL_KEYS)
                base = m.str("to")
                if base not in by_name:
                    raise m.error("to", f"no vehicle named {base!r}")
                if base == name:
                    raise m.error("to", "a vehicle cannot be relative to itself")
                if base not in positions:
                    continue
                az_sec = m.section("azimuth")
                if "follow" in az_sec:
                    az_sec.check_keys({"follow", "offset_deg"})
                    other = az_sec.str("follow")
                    if other not in azimuths or azimuths[other][0] != base:
                        raise az_sec.error("follow", f"{other!r} is not a vehicle defined earlier relative to {base!r}")
                    az = _Offset(azimuths[other][1], az_sec.float("offset_deg", 0.0) * _D2R)
                else:
                    az = _process(m, "azimuth", duration, rng, _D2R)
                azimuths[name] = (base, az)
                if "horizontal_range" in m:
                    rr = _process(m, "horizontal_range", duration, rng)
                    down = _process(m, "down", duration, rng)
                    rel = _RelativePosition(positions[base], rr, az, down, "horizontal")
                else:
                    rr = _process(m, "range", duration, rng)
                    el = _process(m, "elevation", duration, rng, _D2R, default={"mean_deg": 0.0})
                    rel = _RelativePosition(positions[base], rr, az, el, "spherical")
                positions[name] = SumSpline(rel, _jitter(m, duration, rng))
            pending.remove(name)
            progressed = True
        if not pending:
            break
        if not progressed:
            raise by_name[pending[0]].section("motion").error("to", "circular 'relative' motion definitions")

    out: dict[str, VehicleMotion] = {}
    for name in names:
        m = by_name[name].section("motion")
        y = m.section("yaw", {})
        y.check_keys(
            {
                "mode",
                "target",
                "offset_deg",
                "wander_sigma_deg",
                "wander_knot_s",
                "turns",
                "mean_deg",
                "sigma_deg",
                "knot_s",
            }
        )
        mode = y.str("mode", "random", choices=("track", "random", "course"))
        wander_sig = y.float("wander_sigma_deg", 2.0, min=0.0) * _D2R
        wander_knot = y.float("wander_knot_s", 1.5, positive=True)
        wander = (
            smooth_random(rng, 0.0, duration, wander_knot, wander_sig)
            if wander_sig > 0
            else constant_spline(0.0, duration, 0.0)
        )
        shortened = nominal_duration is not None and duration < nominal_duration
        tsec = y.section("turns", {})
        if shortened and tsec.raw():
            tsec = Section(
                {**tsec.raw(), "nominal_duration_s": nominal_duration}, tsec.path, tsec.source, tsec.line, tsec._marks
            )
        turns = _turns(tsec, duration, rng, shortened)
        offset = y.float("offset_deg", 0.0) * _D2R
        pos = positions[name]
        if mode == "track":
            tgts = y.get("target")
            tgts = [tgts] if isinstance(tgts, str) else list(tgts)
            for tgt in tgts:
                if tgt not in positions or tgt == name:
                    raise y.error("target", f"no other vehicle named {tgt!r}")
            tposs = [positions[tgt] for tgt in tgts]

            def base_yaw(t, pos=pos, tposs=tposs):
                # Several targets: look at the circular mean of their bearings.
                p = np.asarray(pos(t), float)
                c = s = 0.0
                for tp in tposs:
                    d = np.asarray(tp(t), float) - p
                    b = np.arctan2(d[..., 1], d[..., 0])
                    c, s = c + np.cos(b), s + np.sin(b)
                return np.arctan2(s, c)
        elif mode == "course":
            vel = pos.derivative(1)

            def base_yaw(t, vel=vel):
                v = np.asarray(vel(t), float)
                return np.arctan2(v[..., 1], v[..., 0])
        else:
            ry = smooth_random(
                rng,
                0.0,
                duration,
                y.float("knot_s", 60.0, positive=True),
                y.float("sigma_deg", 30.0, min=0.0) * _D2R,
                y.float("mean_deg", 0.0) * _D2R,
            )

            def base_yaw(t, ry=ry):
                return np.asarray(ry(t), float)

        def yaw(t, base_yaw=base_yaw, wander=wander, turns=turns, offset=offset):
            t = np.asarray(t, float)
            return base_yaw(t) + offset + np.asarray(wander(t), float) + turn_profile(turns, t)[0]

        out[name] = VehicleMotion(name, Trajectory(pos, yaw, g_n, duration), turns)
    return out
