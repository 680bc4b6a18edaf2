"""Regenerate ``gps_almanac.yaml`` (run: ``python data/gnss/make_gps_almanac.py``).

The constellation geometry is the GPS SPS Performance Standard's reference slot table (RAAN of
the six planes and argument of latitude of each slot at the defined epoch 0000Z 1 July 1993,
Greenwich hour angle 18h36m14.4s); the per-satellite orbit shape and clock values are drawn,
with a fixed seed, inside the tolerances that standard gives (eccentricity 0-0.02, inclination
55 +- 3 deg, semi-major axis 26 559.7 km) and with the quantisation of the broadcast almanac
(af0: 2^-20 s, af1: 2^-38 s/s). See the header this script writes for details.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parent / "gps_almanac.yaml"
SEED = 19930701

WEEK = 2300  # GPS week starting 2024-02-04 (full week number, not modulo 1024)
TOA_S = 405504.0  # a usual almanac time of applicability (multiple of 2^12 s)

GM = 3.986005e14  # IS-GPS-200, m^3/s^2
OMEGA_E = 7.2921151467e-5  # IS-GPS-200, rad/s
J2 = 1.0826269e-3  # WGS84 (EGM96) second zonal harmonic
R_E = 6378137.0  # WGS84 semi-major axis, m
GHA_1993_DEG = (18.0 + 36.0 / 60.0 + 14.4 / 3600.0) * 15.0  # 18h36m14.4s

# GPS SPS PS (2001 Table 3-1 = 2008 Table 3.2-1): slot -> (RAAN deg, argument of latitude deg)
SLOTS = {
    "A1": (272.847, 268.126), "A2": (272.847, 161.786), "A3": (272.847, 11.676),
    "A4": (272.847, 41.806),
    "B1": (332.847, 80.956), "B2": (332.847, 173.336), "B3": (332.847, 309.976),
    "B4": (332.847, 204.376),
    "C1": (32.847, 111.876), "C2": (32.847, 11.796), "C3": (32.847, 339.666),
    "C4": (32.847, 241.556),
    "D1": (92.847, 135.226), "D2": (92.847, 265.446), "D3": (92.847, 35.156),
    "D4": (92.847, 167.356),
    "E1": (152.847, 197.046), "E2": (152.847, 302.596), "E3": (152.847, 66.066),
    "E4": (152.847, 333.686),
    "F1": (212.847, 238.886), "F2": (212.847, 345.226), "F3": (212.847, 105.206),
    "F4": (212.847, 135.346),
}
EXPANDABLE = ("B1", "D2", "F2")  # SPS PS 2008 section 3.2: expandable slots, split fore/aft
EXPAND_HALF_SPLIT_DEG = 14.5  # approximate half separation of a fore/aft pair (see header)
SPARE_PLANES = ("A", "C", "E", "F")  # one more satellite in the widest in-plane gap


def _slots() -> list[tuple[str, float, float]]:
    out = []
    for name, (raan, u) in SLOTS.items():
        if name in EXPANDABLE:
            out.append((name + "F", raan, (u + EXPAND_HALF_SPLIT_DEG) % 360.0))
            out.append((name + "A", raan, (u - EXPAND_HALF_SPLIT_DEG) % 360.0))
        else:
            out.append((name, raan, u))
    for plane in SPARE_PLANES:
        us = np.sort([u for n, _, u in out if n[0] == plane])
        gaps = np.diff(np.r_[us, us[0] + 360.0])
        j = int(np.argmax(gaps))
        raan = SLOTS[plane + "1"][0]
        out.append((plane + "5", raan, float((us[j] + gaps[j] / 2.0) % 360.0)))
    return sorted(out)


def _wrap(x: float) -> float:
    return float((x + np.pi) % (2.0 * np.pi) - np.pi)


def main() -> None:
    rng = np.random.default_rng(SEED)
    slots = _slots()
    prns = [p for p in range(1, 33) if p != 4]
    prns = list(rng.permutation(prns))
    rows = []
    for (slot, raan_deg, u_deg), prn in zip(slots, prns):
        e = float(10.0 ** rng.uniform(np.log10(0.001), np.log10(0.02)))
        inc = np.radians(55.0 + float(np.clip(rng.normal(0.0, 1.0), -3.0, 3.0)))
        sqrt_a = float(np.sqrt(26559.7e3) + rng.normal(0.0, 0.05))
        a = sqrt_a**2
        n = np.sqrt(GM / a**3)
        raan_rate = -1.5 * n * J2 * (R_E / a) ** 2 * np.cos(inc) / (1.0 - e * e) ** 2
        omega = float(rng.uniform(-np.pi, np.pi))
        # Earth-fixed node longitude and argument of latitude of the 1993 reference epoch, put at
        # the toa, with the standard's +-2 deg slot tolerance as dispersion.
        lon_node = np.radians(raan_deg - GHA_1993_DEG + rng.uniform(-1.0, 1.0))
        u = np.radians(u_deg + rng.uniform(-1.0, 1.0))
        nu = u - omega
        big_e = 2.0 * np.arctan(np.sqrt((1.0 - e) / (1.0 + e)) * np.tan(nu / 2.0))
        m0 = big_e - e * np.sin(big_e)
        omega0 = lon_node + OMEGA_E * TOA_S  # ICD: Omega_k(toa) = Omega_0 - omega_e * toa
        af0 = float(np.round(np.clip(rng.normal(0.0, 2.5e-4), -9e-4, 9e-4) * 2**20) / 2**20)
        af1 = float(rng.integers(-3, 4) * 2.0**-38)
        rows.append(
            dict(prn=int(prn), slot=slot, health=0, eccentricity=e, toa_s=TOA_S,
                 inclination_rad=float(inc), raan_rate_rad_s=float(raan_rate),
                 sqrt_a_m05=sqrt_a, raan_at_week_rad=_wrap(omega0),
                 arg_perigee_rad=_wrap(omega), mean_anomaly_rad=_wrap(m0),
                 af0_s=af0, af1_s_s=af1, week=WEEK)
        )
    rows.sort(key=lambda r: r["prn"])
    OUT.write_text(HEADER + _body(rows), encoding="utf-8")


def _body(rows: list[dict]) -> str:
    lines = [
        "format: yuma-yaml-1",
        "system: GPS",
        f"week: {WEEK}",
        f"toa_s: {TOA_S:.1f}",
        "ionosphere:  # Klobuchar broadcast coefficients (IS-GPS-200 20.3.3.5.1.7)",
        "  alpha: [7.4506e-09, 1.4901e-08, -5.9605e-08, -1.1921e-07]  # s, s/sc, s/sc^2, s/sc^3",
        "  beta: [8.8064e+04, 3.2768e+04, -1.9661e+05, -6.5536e+04]  # s, s/sc, s/sc^2, s/sc^3",
        "satellites:",
    ]
    for r in rows:
        lines += [
            f"  - prn: {r['prn']}",
            f"    slot: {r['slot']}",
            f"    health: {r['health']}",
            f"    eccentricity: {r['eccentricity']:.10e}",
            f"    toa_s: {r['toa_s']:.4f}",
            f"    inclination_rad: {r['inclination_rad']:.10f}",
            f"    raan_rate_rad_s: {r['raan_rate_rad_s']:.10e}",
            f"    sqrt_a_m05: {r['sqrt_a_m05']:.6f}",
            f"    raan_at_week_rad: {r['raan_at_week_rad']:.10e}",
            f"    arg_perigee_rad: {r['arg_perigee_rad']:.9f}",
            f"    mean_anomaly_rad: {r['mean_anomaly_rad']:.10e}",
            f"    af0_s: {r['af0_s']:.10e}",
            f"    af1_s_s: {r['af1_s_s']:.10e}",
            f"    week: {r['week']}",
        ]
    return "\n".join(lines) + "\n"


HEADER = """\
# GPS almanac, YUMA fields as YAML (31 healthy satellites), for the coopnav flight simulator.
#
# Generated by data/gnss/make_gps_almanac.py (seed 19930701); do not edit by hand.
# This is a *representative* constellation, not the almanac of a real day:
#  - Plane RAANs (60 deg apart) and the argument of latitude of every slot are the reference
#    slot assignments of the GPS SPS Performance Standard (Oct 2001 Table 3-1, identical in the
#    2008 edition Table 3.2-1; epoch 0000Z 1 July 1993, Greenwich hour angle 18h36m14.4s). The
#    earth-fixed geometry of that epoch (node longitude = RAAN - GHA) is placed at this file's
#    toa, with a uniform +-1 deg dispersion (the standard's slot tolerance is +-2 deg).
#  - 24 baseline slots; the three expandable slots B1, D2, F2 (SPS PS 2008 sec. 3.2) are
#    occupied by fore/aft pairs placed +-14.5 deg around the nominal slot (an approximation of
#    the standard's expanded-slot values), and four more satellites (A5, C5, E5, F5) sit in the
#    widest in-plane gap, as the operational constellation's 5th/6th satellites per plane do.
#  - Per satellite: eccentricity log-uniform in [0.001, 0.02]; inclination 55 deg + N(0, 1 deg)
#    clipped to +-3 deg; sqrt(A) = sqrt(26 559.7 km) + N(0, 0.05) m^0.5 (all within the
#    standard's tolerances); argument of perigee uniform; mean anomaly from the slot's
#    argument of latitude; RAAN rate from the J2 nodal regression (-7.8e-9 rad/s, as in real
#    almanacs); af0 ~ N(0, 0.25 ms) quantised to 2^-20 s, af1 a multiple of 2^-38 s/s (the
#    almanac's scale factors, IS-GPS-200 Table 20-VI).
#  - Klobuchar coefficients: representative values for moderate solar activity, of the size
#    found in RINEX navigation headers (not from a specific day): ~1.5 m vertical delay at
#    night, ~3.3 m at 14 h local time at mid-latitudes.
#  - PRN numbers assigned to slots by the seeded shuffle; PRN 4 unused.
# Units: rad, rad/s, s, m^0.5; week is the full GPS week number (week 2300 = 2024-02-04).
"""


if __name__ == "__main__":
    main()
