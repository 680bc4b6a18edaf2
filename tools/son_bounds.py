"""Where the son's ``ins+los+pr2`` error comes from: the same flights with one error source
after another removed, against the ``gnss-ins`` twin of each.

Issue 6 asks for ``ins+los+pr2`` ≤ 1.5 × ``gnss-ins``. This tool measures what the son's
filter reaches when the errors it cannot observe in the canyon are taken away in turn
(cumulatively), each time on a flight simulated from the same seed:

``canyon``
    The preset as it is.
``+father``
    The same flight with the father's broadcast replaced by its true position (2 cm σ in the
    link): what a perfect father would give. The son's filter is told so (no iono coupling
    with the father's fix, the broadcast velocity's actual 3 cm/s).
``+mag+imu``
    The scenario with a 0.5° magnetometer heading error (the preset's disturbed magnetometer
    has 6°) and the chief's datasheet IMU drifts (``docs/scenarios.md`` "IMU grade"), the
    filter's magnetometer disturbance σ set to 0.5°, and the perfect father.
``+baro``
    That, with a barometer whose bias is 5 cm (the preset: 1.5 m, τ 300 s): everything but the
    pseudoranges, the LOS pixel noise and the son's heading is then perfect.

Every row has its own ``gnss-ins`` twin (:func:`coopnav.estimation.son.full_sky_flight`), and
reports the ``ins+los+pr2`` error split into the component along the son→father ray (range:
what the barometer and the pseudoranges must fix; a single LOS cannot), the cross-street
component (the heading ``δψ`` swings the son around the father by ``δψ × ρ``) and the rest, and
the barometer's mean bias on the flight.

Usage::

    python tools/son_bounds.py --seeds 9401 9402 9403 9404 9405 [--work DIR] [--keep]

Prints one table and writes ``DIR/son_bounds.json``; about 30 s per seed.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from coopnav.estimation.common import load_truth  # noqa: E402
from coopnav.estimation.son import SonConfig, full_sky_flight, run_son  # noqa: E402
from coopnav.geodesy import ned_to_geodetic  # noqa: E402
from coopnav.io import Flight, FlightWriter  # noqa: E402
from coopnav.sim.scenario import resolve_scenario  # noqa: E402
from coopnav.sim.simulate import simulate_flight  # noqa: E402

CASES = ("canyon", "+father", "+mag+imu", "+baro")
#: the chief's ADIS16448 datasheet drifts (docs/scenarios.md "IMU grade")
DATASHEET_IMU = {"gyroscope_random_walk": 1.0e-5, "accelerometer_random_walk": 3.5e-4}
GOOD_MAG_DEG = 0.5
GOOD_BARO_BIAS_M = 0.05
#: the link's covariance of a perfect father, m² (2 cm; a zero would be singular)
PERFECT_VAR_M2 = 4.0e-4


def scenario_variant(work: Path, name: str, *, good_sensors: bool, good_baro: bool) -> Path:
    """The canyon scenario with the son's magnetometer, IMU and barometer replaced."""
    doc = yaml.safe_load(resolve_scenario("canyon").read_text())
    son = next(v for v in doc["vehicles"] if v.get("role") == "son")
    if good_sensors:
        son["mag"] = {**son.get("mag", {}), "heading_error_deg": GOOD_MAG_DEG}
        son["imu"] = {**son.get("imu", {}), **DATASHEET_IMU}
    if good_baro:
        son["baro"] = {**son.get("baro", {}), "bias_sigma_m": GOOD_BARO_BIAS_M}
    out = work / f"{name}.yaml"
    out.write_text(yaml.safe_dump(doc, sort_keys=False))
    return out


def perfect_father(src: Path, out: Path) -> Path:
    """A copy of flight ``src`` whose father broadcasts its true position (same times, same
    velocities, 2 cm σ)."""
    if out.exists():
        shutil.rmtree(out)
    shutil.copytree(src, out)
    fl = Flight.open(out)
    father = next(v.name for v in fl.meta.vehicles if v.role == "father")
    son = next(v.name for v in fl.meta.vehicles if v.role == "son")
    ln = fl.link(father, son)
    tr = load_truth(fl, father).at(np.asarray(ln["valid_t_ns"], dtype=np.int64))
    # the son takes the broadcast for the antenna of a level father (read_father_broadcasts)
    r_z = float(np.asarray(fl.sensor_yaml(father, "gnss0")["antenna_lever_arm_b"], float)[2])
    p_ant = tr["p_n"] + np.array([0.0, 0.0, r_z])
    lat, lon, h = ned_to_geodetic(p_ant, fl.meta.origin)
    cols = {k: np.asarray(v) for k, v in ln.items()}
    cols.update(lat_deg=lat, lon_deg=lon, h=h)
    for k in ("cov_nn", "cov_ee", "cov_dd"):
        cols[k] = np.full(lat.size, PERFECT_VAR_M2)
    for k in ("cov_ne", "cov_nd", "cov_ed"):
        cols[k] = np.zeros(lat.size)
    FlightWriter(out, fsync=False).write_link(father, son, cols)
    return out


def decompose(run, flight: Flight, t_from: float) -> dict:
    """RMS of the error along the son→father ray, across the street (E) and in total."""
    s = run.series
    m = s["t"] >= t_from
    t_ns = run.t_ns[m]
    father = next(v.name for v in flight.meta.vehicles if v.role == "father")
    son = next(v.name for v in flight.meta.vehicles if v.role == "son")
    d = load_truth(flight, father).at(t_ns)["p_n"] - load_truth(flight, son).at(t_ns)["p_n"]
    u = d / np.linalg.norm(d, axis=1, keepdims=True)
    e = s["e_pos"][m]
    along = np.sum(e * u, axis=1)
    return {"along_ray_rms_m": float(np.sqrt(np.mean(along**2))),
            "along_ray_mean_m": float(np.mean(along)),
            "cross_street_rms_m": float(np.sqrt(np.mean(e[:, 1] ** 2)))}


def baro_bias(flight: Flight, t_from: float) -> float:
    """Mean barometer error (measured − true height above the origin) after ``t_from``, m."""
    son = next(v.name for v in flight.meta.vehicles if v.role == "son")
    b = flight.table(son, "baro0")
    t_ns = np.asarray(b["t_ns"], dtype=np.int64)
    keep = t_ns * 1e-9 >= t_from
    h_true = -load_truth(flight, son).at(t_ns[keep])["p_n"][:, 2]
    return float(np.mean(np.asarray(b["altitude"], float)[keep] - flight.meta.origin.h_m - h_true))


def pr2_config(seed: int, case: str) -> SonConfig:
    cfg = SonConfig.from_name("ins+los+pr2", los_seed=seed)
    if case == "canyon":
        return cfg
    cfg = cfg.replace_flat(los_iono_coupling=False, los_father_vel_sigma=0.03)
    if case in ("+mag+imu", "+baro"):
        cfg = replace(cfg, mag=replace(cfg.mag, disturbance_sigma_deg=GOOD_MAG_DEG))
    return cfg


def measure(seed: int, work: Path) -> dict:
    rows = {}
    scen = {
        "canyon": "canyon",
        "+mag+imu": scenario_variant(work, f"good_{seed}", good_sensors=True, good_baro=False),
        "+baro": scenario_variant(work, f"goodbaro_{seed}", good_sensors=True, good_baro=True),
    }
    flights = {}
    for key, sc in scen.items():
        f = work / f"{key.strip('+').replace('+', '_')}_{seed}"
        simulate_flight(sc, f, seed=seed, images=False, progress=False, overwrite=True)
        flights[key] = f
    for case in CASES:
        base = flights["canyon" if case in ("canyon", "+father") else case]
        fdir = base if case == "canyon" else perfect_father(base, work / f"{base.name}_pf")
        fl = Flight.open(fdir)
        cfg = pr2_config(seed, case)
        run = run_son(fl, cfg)
        twin_dir = work / f"{base.name}_full"
        if not twin_dir.exists():
            full_sky_flight(Flight.open(base), twin_dir)
        ref = run_son(Flight.open(twin_dir), SonConfig.from_name("gnss-ins", los_seed=seed)).summary
        t_from = cfg.converge_s if cfg.converge_s > 0 else 60.0
        s = run.summary
        rows[case] = {
            "pr2_rmse_m": s["pos_rmse_m"], "gnss_ins_rmse_m": ref["pos_rmse_m"],
            "ratio": s["pos_rmse_m"] / ref["pos_rmse_m"], "heading_rmse_deg": s["heading_rmse_deg"],
            "nees_mean": s["nees_mean"], "baro_bias_m": baro_bias(fl, t_from), **decompose(run, fl, t_from),
        }
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", required=True)
    ap.add_argument("--work", type=Path, default=None, help="work folder (default: a temporary one)")
    ap.add_argument("--keep", action="store_true", help="keep the simulated flights")
    args = ap.parse_args(argv)
    work = args.work or Path(tempfile.mkdtemp(prefix="coopnav-son-bounds-"))
    work.mkdir(parents=True, exist_ok=True)
    out = {}
    try:
        for seed in args.seeds:
            out[seed] = measure(seed, work)
    finally:
        if out:
            (work / "son_bounds.json").write_text(json.dumps(out, indent=1))
        if not args.keep:
            for p in work.iterdir():
                if p.is_dir():
                    shutil.rmtree(p, ignore_errors=True)
    print(f"{'seed':>5} {'case':<9} {'pr2 m':>6} {'gnss-ins':>8} {'ratio':>6} {'head °':>6} {'NEES':>5} "
          f"{'ray rms':>7} {'ray mean':>8} {'cross':>6} {'baro bias':>9}")
    for seed, rows in out.items():
        for case, r in rows.items():
            print(f"{seed:>5} {case:<9} {r['pr2_rmse_m']:6.2f} {r['gnss_ins_rmse_m']:8.2f} {r['ratio']:6.2f} "
                  f"{r['heading_rmse_deg']:6.2f} {r['nees_mean']:5.1f} {r['along_ray_rms_m']:7.2f} "
                  f"{r['along_ray_mean_m']:8.2f} {r['cross_street_rms_m']:6.2f} {r['baro_bias_m']:9.2f}")
    print(f"results: {work / 'son_bounds.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
