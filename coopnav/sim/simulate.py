"""``coopnav simulate``: a whole flight from a scenario, written in the dataset format.

Pipeline (each stage draws from its own child of the flight's ``SeedSequence``, so that adding
or changing one subsystem never changes the random draws of another, and the same seed always
gives the same files, byte for byte):

1. trajectories of all vehicles (:mod:`.motion`);
2. per vehicle: IMU (with truth biases) at its rate, ground truth, magnetometer, barometer,
   autopilot attitude (:mod:`.sensors`);
3. GNSS for all receivers under one sky (:mod:`.gnss`): raw observables, single-point fixes,
   DGPS and CDGPS relative positions for each base/rover pair;
4. data links: every camera target broadcasts its fix to the tracker;
5. cameras: frame times with offset and jitter, true mount misalignment, rendered frames
   (:mod:`.render`) or, with ``images=False``, geometric labels only.

The flight is written into ``<out>.partial/`` and renamed to ``<out>`` when complete, so an
interrupted run never leaves a folder that looks like a finished flight.
"""

from __future__ import annotations

import os
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from filters import so3
from vision.camera import PinholeCamera

from .. import __version__
from ..config import ConfigError
from ..geodesy import (
    C_LIGHT,
    OMEGA_IE,
    C_en_at,
    Origin,
    earth_rate_n,
    ecef_to_geodetic,
    gravity_n,
    ned_to_ecef,
    ned_to_geodetic,
)
from ..io import FlightWriter
from ..io.flight import FlightMeta, GeneratorMeta, GpsTime, LinkMeta, RelativeMeta, VehicleMeta
from . import gnss as G
from .gnss.observables import code_noise_sigma
from .motion import VehicleMotion, build_trajectories
from .scenario import Scenario, VehicleSpec, describe_overrides, load_scenario
from .sensors import (
    camera_times,
    mount_misalignment,
    simulate_ahrs,
    simulate_baro,
    simulate_imu,
    simulate_link,
    simulate_mag,
)
from .trajectory import ideal_imu

__all__ = ["simulate_flight", "check_late_sections", "SimContext"]

#: Stages of the flight's SeedSequence (order is part of the format of a seed: never reorder).
_STREAMS = ("motion", "imu", "mag", "baro", "ahrs", "gnss", "link", "camera", "render", "map")


@dataclass(frozen=True)
class SimContext:
    """What every stage needs: the scenario, its frames and constants, and the trajectories."""

    scenario: Scenario
    seed: int
    origin: Origin
    g_n: np.ndarray
    w_ie_n: np.ndarray
    motions: dict[str, VehicleMotion]


def _to_ns(t_s: np.ndarray) -> np.ndarray:
    """Seconds → integer nanoseconds (rounded, so a 0.01 s grid stays exact)."""
    return np.rint(np.asarray(t_s, float) * 1e9).astype(np.int64)


def _t_grid(rate_hz: float, duration_s: float, start_s: float = 0.0) -> np.ndarray:
    n = int(np.floor((duration_s - start_s) * rate_hz + 1e-9)) + 1
    return start_s + np.arange(n) / rate_hz


def _T_BS(C: np.ndarray, r: np.ndarray | None = None) -> list[list[float]]:
    T = np.eye(4)
    T[:3, :3] = C
    if r is not None:
        T[:3, 3] = r
    return T.tolist()


class _Progress:
    """A tqdm bar on stderr, or nothing."""

    def __init__(self, enabled: bool, total: int, desc: str):
        self.bar = None
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=desc, file=sys.stderr, leave=False, dynamic_ncols=True)

    def update(self, n: int = 1) -> None:
        if self.bar is not None:
            self.bar.update(n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


# ---------------------------------------------------------------------------------- stages
def _write_imu_and_truth(w: FlightWriter, ctx: SimContext, v: VehicleSpec, rng: np.random.Generator) -> dict:
    traj = ctx.motions[v.name].trajectory
    t = _t_grid(v.imu.rate_hz, ctx.scenario.duration_s)
    truth = traj.sample(t)
    w_ib, f_b = ideal_imu(truth, ctx.g_n, ctx.w_ie_n)
    imu = simulate_imu(v.imu, t, w_ib, f_b, rng)
    t_ns = _to_ns(t)
    w.write_table(
        v.name,
        "imu0",
        {
            "t_ns": t_ns,
            "w_x": imu.w_b[:, 0],
            "w_y": imu.w_b[:, 1],
            "w_z": imu.w_b[:, 2],
            "a_x": imu.f_b[:, 0],
            "a_y": imu.f_b[:, 1],
            "a_z": imu.f_b[:, 2],
        },
    )
    p = v.imu
    w.write_sensor_yaml(
        v.name,
        "imu0",
        {
            "comment": "simulated low-cost MEMS IMU (coopnav); T_BS = I: the IMU frame is the body frame",
            "T_BS": _T_BS(np.eye(3)),
            "rate_hz": p.rate_hz,
            "gyroscope_noise_density": p.gyroscope_noise_density,
            "gyroscope_random_walk": p.gyroscope_random_walk,
            "accelerometer_noise_density": p.accelerometer_noise_density,
            "accelerometer_random_walk": p.accelerometer_random_walk,
            "gyroscope_turn_on_bias_sigma": p.gyroscope_turn_on_bias_sigma,
            "accelerometer_turn_on_bias_sigma": p.accelerometer_turn_on_bias_sigma,
        },
    )
    q = truth.q_nb
    w.write_table(
        v.name,
        "groundtruth",
        {
            "t_ns": t_ns,
            "p_x": truth.p_n[:, 0],
            "p_y": truth.p_n[:, 1],
            "p_z": truth.p_n[:, 2],
            "q_w": q[:, 0],
            "q_x": q[:, 1],
            "q_y": q[:, 2],
            "q_z": q[:, 3],
            "v_x": truth.v_n[:, 0],
            "v_y": truth.v_n[:, 1],
            "v_z": truth.v_n[:, 2],
            "bw_x": imu.b_g[:, 0],
            "bw_y": imu.b_g[:, 1],
            "bw_z": imu.b_g[:, 2],
            "ba_x": imu.b_a[:, 0],
            "ba_y": imu.b_a[:, 1],
            "ba_z": imu.b_a[:, 2],
        },
    )
    return {"imu_rows": int(t.size)}


def _write_aux(w: FlightWriter, ctx: SimContext, v: VehicleSpec, rngs: dict[str, np.random.Generator]) -> None:
    traj = ctx.motions[v.name].trajectory
    dur = ctx.scenario.duration_s
    if v.mag is not None:
        t = _t_grid(v.mag.rate_hz, dur)
        m_b, _ = simulate_mag(v.mag, traj.sample(t), rngs["mag"])
        w.write_table(v.name, "mag0", {"t_ns": _to_ns(t), "m_x": m_b[:, 0], "m_y": m_b[:, 1], "m_z": m_b[:, 2]})
        w.write_sensor_yaml(
            v.name,
            "mag0",
            {
                "comment": (
                    f"simulated magnetometer; disturbance-driven heading error {v.mag.heading_error_deg} deg (1 sigma)"
                ),
                "rate_hz": v.mag.rate_hz,
                "noise_std": v.mag.noise_T,
                "earth_field_n": [float(x) for x in v.mag.m_n],
            },
        )
    if v.baro is not None:
        t = _t_grid(v.baro.rate_hz, dur)
        _, _, h = ned_to_geodetic(traj.position(t), ctx.origin)
        alt, pressure = simulate_baro(v.baro, h, rngs["baro"])
        w.write_table(v.name, "baro0", {"t_ns": _to_ns(t), "pressure": pressure, "altitude": alt})
        w.write_sensor_yaml(
            v.name,
            "baro0",
            {
                "comment": "simulated barometric altimeter (ISA); the bias drifts (Gauss-Markov)",
                "rate_hz": v.baro.rate_hz,
                "altitude_noise_std": v.baro.noise_m,
                "altitude_bias_sigma": v.baro.bias_sigma_m,
                "altitude_bias_tau_s": v.baro.bias_tau_s,
            },
        )
    if v.ahrs is not None:
        t = _t_grid(v.ahrs.rate_hz, dur)
        C = simulate_ahrs(v.ahrs, traj.sample(t), rngs["ahrs"])
        q = so3.dcm_to_quat(C)
        w.write_table(
            v.name, "ahrs0", {"t_ns": _to_ns(t), "q_w": q[:, 0], "q_x": q[:, 1], "q_y": q[:, 2], "q_z": q[:, 3]}
        )
        a = v.ahrs
        w.write_sensor_yaml(
            v.name,
            "ahrs0",
            {
                "comment": "coarse autopilot attitude (navigation hint); heading from a disturbed magnetometer",
                "rate_hz": a.rate_hz,
                "roll_pitch_noise_std": float(np.radians(np.hypot(a.tilt_sigma_deg, a.noise_deg))),
                "yaw_noise_std": float(
                    np.radians(np.hypot(np.hypot(a.heading_bias_deg, a.heading_bias_sigma_deg), a.heading_sigma_deg))
                ),
            },
        )


_RECEIVER_KEYS = {f for f in G.ReceiverErrorParams.__dataclass_fields__}


def receiver_config(sc: Scenario, v: VehicleSpec) -> tuple[G.ElevationMask | G.CanyonMask, G.ReceiverErrorParams]:
    """A vehicle's GNSS visibility mask and error model from its ``gnss:`` section.

    Called for every vehicle before anything is written, so a bad value stops the run early.
    """
    sec = v.gnss
    sec.check_keys(_RECEIVER_KEYS | {"mask", "elevation_mask_deg"})
    el_mask = sec.float("elevation_mask_deg", 10.0, min=0.0, max=89.0)
    kind = sec.str("mask", "elevation", choices=("elevation", "canyon"))
    if kind == "canyon":
        c = sc.canyon
        if not c.raw():
            raise sec.error("mask", "mask: canyon needs a top-level 'canyon' section in the scenario")
        c.check_keys(_CANYON_KEYS)
        width, height, axis = c.float("width_m"), c.float("wall_height_m"), c.float("axis_azimuth_deg", 0.0)
        try:
            mask = G.CanyonMask(width, height, axis, el_mask)
        except ValueError as exc:
            raise c.error(str(exc).split(":")[0] if str(exc).split(":")[0] in c else "width_m", str(exc)) from None
    else:
        mask = G.ElevationMask(el_mask)
    kwargs = {}
    for k in sec:
        if k in _RECEIVER_KEYS:
            kwargs[k] = sec.int(k) if k == "ambiguity_max_cycles" else sec.float(k)
    try:
        params = G.ReceiverErrorParams(**kwargs)
    except ValueError as exc:
        key = str(exc).split(":")[0]
        raise sec.error(key if key in sec else "mask", str(exc)) from None
    return mask, params


def _receiver(ctx: SimContext, v: VehicleSpec, t: np.ndarray) -> tuple[G.ReceiverInput, np.ndarray]:
    """Antenna trajectory in ECEF and the receiver's mask/error model."""
    mask, params = receiver_config(ctx.scenario, v)
    s = ctx.motions[v.name].trajectory.sample(t)
    r = v.r_ba_b
    p_ant_n = s.p_n + s.C_nb @ r
    v_ant_n = s.v_n + np.einsum("nij,nj->ni", s.C_nb, np.cross(s.w_nb_b, r))
    p_e = ned_to_ecef(p_ant_n, ctx.origin)
    v_e = v_ant_n @ ctx.origin.C_en.T
    return G.ReceiverInput(v.name, t, p_e, v_e, mask, params), p_ant_n


_CANYON_KEYS = {"width_m", "wall_height_m", "axis_azimuth_deg", "map_sigma_wall_m", "map_sigma_height_m"}


def _city_map_params(sc: Scenario) -> tuple[float, float, float, float, float] | None:
    """The canyon section's street and map accuracy (checked), None without a canyon."""
    c = sc.canyon
    if not c.raw():
        return None
    c.check_keys(_CANYON_KEYS)
    return (c.float("width_m"), c.float("wall_height_m"), c.float("axis_azimuth_deg", 0.0),
            c.float("map_sigma_wall_m", 0.5, min=1e-3, max=100.0),
            c.float("map_sigma_height_m", 1.0, min=1e-3, max=100.0))


def _city_map(w: FlightWriter, sc: Scenario, rng: np.random.Generator) -> None:
    """``map.yaml``: the canyon as a city model would give it, i.e. with the model's errors.

    Each wall is displaced by ``N(0, map_sigma_wall_m²)`` and the height by ``N(0,
    map_sigma_height_m²)`` (defaults 0.5 m and 1.0 m, a 2.5-D city model's accuracy); the
    file states those σ. A scenario without a canyon writes no map.
    """
    params = _city_map_params(sc)
    if params is None:
        return
    width, height, axis, s_wall, s_height = params
    d_left, d_right = s_wall * rng.standard_normal(2)  # outward displacement of each wall
    dh = s_height * rng.standard_normal()
    a = np.radians(axis)
    shift = 0.5 * (d_right - d_left)  # the centreline moves towards the right by this
    w.write_city_map({
        "comment": "simulated city model: the scenario's canyon with the model's errors drawn",
        "streets": [{
            "name": "canyon", "axis_azimuth_deg": axis,
            "center_ne": [float(-np.sin(a) * shift), float(np.cos(a) * shift)],
            "width_m": float(max(width + d_left + d_right, 0.1)), "wall_height_m": float(max(height + dh, 0.1)),
            "ground_d_m": 0.0, "sigma_wall_m": s_wall, "sigma_height_m": s_height}],
    })


def _raw_columns(raw: G.RawObservations, p_rx_e: np.ndarray, t_epochs: np.ndarray) -> dict:
    """raw.csv columns; satellite positions go to the transmit-time ECEF frame (see docs)."""
    k = np.searchsorted(t_epochs, raw.t_s)
    p_rx = p_rx_e[k]
    tau = np.linalg.norm(raw.sv_p_e - p_rx, axis=1) / C_LIGHT
    # The simulator keeps sv_p_e in the reception-time frame; the file holds the broadcast
    # position in the frame of its own (transmit) time, like RTKLIB's satpos(): undo R3(w tau).
    p_tx = G.rotate_earth(raw.sv_p_e, -OMEGA_IE * tau)
    v_tx = G.rotate_earth(raw.sv_v_e, -OMEGA_IE * tau)
    return {
        "t_ns": _to_ns(raw.t_s),
        "sv_id": [f"G{int(s):02d}" for s in raw.sv_id],
        "pseudorange": raw.pseudorange_m,
        "carrier_phase": raw.carrier_phase_cycles,
        "doppler": raw.doppler_hz,
        "cn0": raw.cn0_dbhz,
        "sat_x": p_tx[:, 0],
        "sat_y": p_tx[:, 1],
        "sat_z": p_tx[:, 2],
        "sat_vx": v_tx[:, 0],
        "sat_vy": v_tx[:, 1],
        "sat_vz": v_tx[:, 2],
        "sat_clock": raw.sv_clock_m,
        "iono_model": raw.iono_model_m,
        "tropo_model": raw.tropo_model_m,
        "elevation": raw.elevation,
        "azimuth": np.mod(raw.azimuth, 2 * np.pi),
    }


def _fix_cov_n(fix: G.FixSolution) -> np.ndarray:
    """(K, 3, 3) NED covariance of the fixes from their reported sigmas."""
    cov = np.zeros((fix.t_s.size, 3, 3))
    cov[:, 0, 0], cov[:, 1, 1], cov[:, 2, 2] = fix.sigma_n**2, fix.sigma_e**2, fix.sigma_d**2
    return cov


def _rel_columns(
    sol: G.RelativeSolution, base_lat_lon: tuple[np.ndarray, np.ndarray], origin: Origin, keep: np.ndarray
) -> dict:
    """relative/*.csv rows: the solution rotated from the origin's NED into the base antenna's NED."""
    lat, lon = base_lat_lon
    C_en_base = C_en_at(np.radians(lat), np.radians(lon))
    R = np.einsum("nji,jk->nik", C_en_base, origin.C_en)  # C_{nbase, n}
    rho = np.stack([sol.rel_pos_n, sol.rel_pos_e, sol.rel_pos_d], -1)
    cov = np.stack(
        [
            np.stack([sol.cov_nn, sol.cov_ne, sol.cov_nd], -1),
            np.stack([sol.cov_ne, sol.cov_ee, sol.cov_ed], -1),
            np.stack([sol.cov_nd, sol.cov_ed, sol.cov_dd], -1),
        ],
        -2,
    )
    rho_b = np.einsum("nij,nj->ni", R, rho)[keep]
    cov_b = (R @ cov @ np.swapaxes(R, -1, -2))[keep]
    horiz = np.hypot(rho_b[:, 0], rho_b[:, 1])
    heading = np.mod(np.arctan2(rho_b[:, 1], rho_b[:, 0]), 2 * np.pi)
    # 1-sigma of the length and heading by first-order propagation of the covariance.
    L = np.linalg.norm(rho_b, axis=1)
    u = rho_b / L[:, None]
    acc_len = np.sqrt(np.einsum("ni,nij,nj->n", u, cov_b, u))
    g = np.stack([-rho_b[:, 1], rho_b[:, 0], np.zeros_like(horiz)], -1) / np.maximum(horiz, 1e-9)[:, None] ** 2
    acc_head = np.sqrt(np.einsum("ni,nij,nj->n", g, cov_b, g))
    return {
        "t_ns": _to_ns(sol.t_s[keep]),
        "rel_pos_n": rho_b[:, 0],
        "rel_pos_e": rho_b[:, 1],
        "rel_pos_d": rho_b[:, 2],
        "rel_pos_length": L,
        "rel_pos_heading": heading,
        "acc_n": np.sqrt(cov_b[:, 0, 0]),
        "acc_e": np.sqrt(cov_b[:, 1, 1]),
        "acc_d": np.sqrt(cov_b[:, 2, 2]),
        "acc_length": acc_len,
        "acc_heading": np.minimum(acc_head, np.pi),
        "carr_soln": np.asarray(sol.carr_soln)[keep].astype(int),
        "rel_pos_valid": np.ones(int(keep.sum()), int),
        "num_sv": np.asarray(sol.num_sv)[keep].astype(int),
        "cov_nn": cov_b[:, 0, 0],
        "cov_ne": cov_b[:, 0, 1],
        "cov_nd": cov_b[:, 0, 2],
        "cov_ee": cov_b[:, 1, 1],
        "cov_ed": cov_b[:, 1, 2],
        "cov_dd": cov_b[:, 2, 2],
    }


def _merge_rows(a: dict, b: dict) -> dict:
    """Rows of two relative tables, sorted by (t_ns, carr_soln)."""
    out = {k: np.concatenate([np.asarray(a[k]), np.asarray(b[k])]) for k in a}
    order = np.lexsort((out["carr_soln"], out["t_ns"]))
    return {k: v[order] for k, v in out.items()}


def _gnss(w: FlightWriter, ctx: SimContext, rng: np.random.Generator, rng_link: np.random.Generator) -> dict:
    sc = ctx.scenario
    g = sc.gnss
    g.check_keys({"rate_hz", "almanac"})
    rate = g.float("rate_hz", 1.0, min=0.1, max=20.0)
    t = _t_grid(rate, sc.duration_s)
    almanac = G.load_almanac(g.get("almanac", None))
    inputs, p_ant = [], {}
    vehicles = [v for v in sc.vehicles if "gnss0" in v.sensors]
    for v in vehicles:
        rec, p_ant[v.name] = _receiver(ctx, v, t)
        inputs.append(rec)
    t0 = G.gps_seconds(sc.gps_week, sc.gps_tow_s)
    sims = {s.name: s for s in G.simulate_gnss(almanac, inputs, t0, sc.origin, rng)}
    fixes: dict[str, G.FixSolution] = {}
    info: dict = {"gnss_rate_hz": rate}
    for v, rec in zip(vehicles, inputs):
        s = sims[v.name]
        w.write_table(v.name, "gnss0/raw", _raw_columns(s.raw, rec.p_e, t))
        w.write_table(v.name, "gnss0/sky", {
            "t_ns": _to_ns(s.truth.sky_t_s), "sv_id": [f"G{int(x):02d}" for x in s.truth.sky_sv_id],
            "elevation": s.truth.sky_elevation, "azimuth": s.truth.sky_azimuth,
            "tracked": np.asarray(s.truth.sky_tracked, dtype=int)})
        fix = G.solve_single_point(s.raw, t_s=t)
        fixes[v.name] = fix
        ok = np.asarray(fix.valid, bool)
        w.write_table(
            v.name,
            "gnss0/fix",
            {
                "t_ns": _to_ns(fix.t_s[ok]),
                "lat_deg": fix.lat_deg[ok],
                "lon_deg": fix.lon_deg[ok],
                "h": fix.h_m[ok],
                "v_n": fix.v_n[ok, 0],
                "v_e": fix.v_n[ok, 1],
                "v_d": fix.v_n[ok, 2],
                "sigma_n": fix.sigma_n[ok],
                "sigma_e": fix.sigma_e[ok],
                "sigma_d": fix.sigma_d[ok],
                "sigma_vel": fix.sigma_vel[ok],
                "num_sv": np.asarray(fix.num_sv)[ok].astype(int),
                "pdop": fix.pdop[ok],
                "clock_bias": fix.clock_bias_m[ok],
                "clock_drift": fix.clock_drift_m_s[ok],
            },
        )
        w.write_table(
            v.name,
            "groundtruth/clock",
            {"t_ns": _to_ns(s.truth.t_s), "clock_bias": s.truth.clock_bias_m, "clock_drift": s.truth.clock_drift_m_s},
        )
        w.write_sensor_yaml(
            v.name,
            "gnss0",
            {
                "comment": f"simulated single-frequency GPS L1 receiver (u-blox LEA-6T class), mask {rec.mask}",
                "rate_hz": rate,
                "antenna_lever_arm_b": [float(x) for x in v.r_ba_b],
                "pseudorange_noise_std": float(code_noise_sigma(np.array([rec.params.cn0_zenith_dbhz]), rec.params)[0]),
                "elevation_mask": float(np.radians(rec.mask.elevation_mask_deg)),
                # the antenna's open-sky C/N0 profile: what a direct signal should reach
                "cn0_zenith_dbhz": float(rec.params.cn0_zenith_dbhz),
                "cn0_horizon_dbhz": float(rec.params.cn0_horizon_dbhz),
            },
        )
        nvis = np.asarray(s.truth.num_visible)
        info[f"{v.name}_sats_mean"] = float(nvis.mean())
        info[f"{v.name}_sats_le3_frac"] = float(np.mean(nvis <= 3))
        info[f"{v.name}_fix_frac"] = float(ok.mean())
    # Relative positioning (DGPS and CDGPS rows in one file).
    for base, rover in sc.relative:
        if base not in sims or rover not in sims:
            continue
        b, r = sims[base], sims[rover]
        dg = G.dgps_baseline(b.raw, r.raw, sc.origin, t_s=t)
        cd = G.cdgps_baseline(
            b.raw, r.raw, sc.origin, b.truth, r.truth, t_s=t, params=G.RelativeParams(fallback_to_dgps=False)
        )
        lat, lon, _ = ecef_to_geodetic(ned_to_ecef(p_ant[base], sc.origin))
        rows_d = _rel_columns(dg, (lat, lon), sc.origin, np.asarray(dg.rel_pos_valid, bool))
        rows_c = _rel_columns(
            cd, (lat, lon), sc.origin, np.asarray(cd.rel_pos_valid, bool) & (np.asarray(cd.carr_soln) == 2)
        )
        w.write_relative(base, rover, _merge_rows(rows_d, rows_c))
    # Data links: each camera target broadcasts its GNSS fix to the tracker.
    links = []
    for v in sc.vehicles:
        for tgt in v.targets:
            if tgt not in fixes:
                continue
            fix = fixes[tgt]
            ok = np.flatnonzero(np.asarray(fix.valid, bool))
            msgs = simulate_link(sc.link, fix.t_s[ok], rng_link)
            k = ok[msgs.index]
            cov = _fix_cov_n(fix)[k]
            w.write_link(
                tgt,
                v.name,
                {
                    "t_ns": _to_ns(msgs.recv_t),
                    "send_t_ns": _to_ns(msgs.send_t),
                    "valid_t_ns": _to_ns(msgs.valid_t),
                    "lat_deg": fix.lat_deg[k],
                    "lon_deg": fix.lon_deg[k],
                    "h": fix.h_m[k],
                    "cov_nn": cov[:, 0, 0],
                    "cov_ne": cov[:, 0, 1],
                    "cov_nd": cov[:, 0, 2],
                    "cov_ee": cov[:, 1, 1],
                    "cov_ed": cov[:, 1, 2],
                    "cov_dd": cov[:, 2, 2],
                    "v_n": fix.v_n[k, 0],
                    "v_e": fix.v_n[k, 1],
                    "v_d": fix.v_n[k, 2],
                },
            )
            links.append((tgt, v.name))
            info[f"link_{tgt}__{v.name}_messages"] = int(msgs.recv_t.size)
    info["_links"] = links
    return info


def _geometric_label(
    camera: PinholeCamera, C_cn: np.ndarray, p_cam: np.ndarray, p_tgt: np.ndarray, span_m: float
) -> dict:
    """Label of a target from geometry only (no rendering): projected centre and size."""
    d_n = p_tgt - p_cam
    rng_m = float(np.linalg.norm(d_n))
    d_c = C_cn @ d_n
    nan = float("nan")
    row = {
        "in_fov": 0,
        "u": nan,
        "v": nan,
        "box_u0": nan,
        "box_v0": nan,
        "box_u1": nan,
        "box_v1": nan,
        "range": rng_m,
        "visible_fraction": 0.0,
        "background": "none",
    }
    if d_c[2] <= 0.1:
        return row
    uv = camera.project(d_c)
    if not camera.in_image(uv):
        return row
    half_u = 0.5 * span_m * camera.fu / d_c[2]
    half_v = 0.5 * 0.66 * span_m * camera.fv / d_c[2]  # an X8 is about 2/3 as tall as wide
    W, H = camera.width, camera.height
    u0, u1 = max(uv[0] - half_u, -0.5), min(uv[0] + half_u, W - 0.5)
    v0, v1 = max(uv[1] - half_v, -0.5), min(uv[1] + half_v, H - 0.5)
    full = (2 * half_u) * (2 * half_v)
    vis = max(0.0, (u1 - u0) * (v1 - v0)) / full if full > 0 else 0.0
    up = -d_n[2] / rng_m  # sine of the elevation of the LOS: above the horizon → sky
    row.update(
        {
            "in_fov": 1,
            "u": float(uv[0]),
            "v": float(uv[1]),
            "box_u0": u0,
            "box_v0": v0,
            "box_u1": u1,
            "box_v1": v1,
            "visible_fraction": float(min(vis, 1.0)),
            "background": "sky" if up > -0.02 else "terrain",
        }
    )
    return row


def _cameras(w: FlightWriter, ctx: SimContext, rngs: dict, images: bool, progress: bool) -> dict:
    sc = ctx.scenario
    info: dict = {}
    for v in sc.vehicles:
        if v.camera is None:
            continue
        cam, timing = v.camera.camera, v.camera.timing
        rng_cam = rngs["camera"]
        C_bc_true = mount_misalignment(timing, rng_cam)
        t_true, t_stamp = camera_times(timing, sc.duration_s, rng_cam)
        t_ns = _to_ns(t_stamp)
        traj = ctx.motions[v.name].trajectory
        s = traj.sample(t_true)
        tgt_samples = {tgt: ctx.motions[tgt].trajectory.sample(t_true) for tgt in v.targets}
        w.write_sensor_yaml(
            v.name,
            "cam0",
            {
                "comment": "simulated 752x480 CMOS camera (paper: BlueFox MLC200wC); T_BS is the calibrated mount",
                "T_BS": _T_BS(timing.C_bc),
                "rate_hz": timing.rate_hz,
                "resolution": [cam.width, cam.height],
                "camera_model": "pinhole",
                "intrinsics": [cam.fu, cam.fv, cam.cu, cam.cv],
                "distortion_model": "radial-tangential",
                "distortion_coefficients": list(cam.dist),
                "time_offset_s": 0.0,
            },
        )
        w.write_groundtruth_camera(
            v.name,
            {
                "comment": "true mount and timing of the camera (simulation truth)",
                "T_BS_true": _T_BS(C_bc_true),
                "time_offset_true_s": -timing.time_offset_s,
                "jitter_std_s": timing.jitter_s,
            },
        )
        w.write_table(v.name, "groundtruth/cam0", {"t_ns": t_ns, "t_true_ns": _to_ns(t_true)})
        rows: dict[str, list] = {
            k: []
            for k in (
                "t_ns",
                "target",
                "in_fov",
                "u",
                "v",
                "box_u0",
                "box_v0",
                "box_u1",
                "box_v1",
                "range",
                "visible_fraction",
                "background",
            )
        }
        renderer = state = None
        if images:
            from .render import FrameInput, Renderer, SceneConfig, TargetPose

            scene = SceneConfig.from_mapping(sc.camera_scene.raw() or None, source=f"{sc.source}: camera_scene")
            renderer = Renderer(cam, scene, sc.origin.h_m, rngs["render"])
        bar = _Progress(progress, t_true.size, f"{v.name} cam0")
        filenames = []
        for k in range(t_true.size):
            C_nc = s.C_nb[k] @ C_bc_true
            C_cn = C_nc.T
            p_cam = s.p_n[k]
            if renderer is not None:
                w_c = C_bc_true.T @ s.w_nb_b[k]
                frame = FrameInput(
                    t_s=float(t_true[k]),
                    C_nc=C_nc,
                    p_n_cam=p_cam,
                    w_c=w_c,
                    targets=tuple(
                        TargetPose(tgt, tgt_samples[tgt].p_n[k], tgt_samples[tgt].C_nb[k]) for tgt in v.targets
                    ),
                )
                if state is None:
                    state = renderer.initial_exposure_state(frame)
                img, labels, state = renderer.render(frame, state)
                if img.ndim == 3:
                    import cv2

                    img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
                filenames.append(w.write_frame(v.name, int(t_ns[k]), img))
                label_rows = [lab.as_row() for lab in labels]
            else:
                label_rows = []
                for tgt in v.targets:
                    row = _geometric_label(cam, C_cn, p_cam, tgt_samples[tgt].p_n[k], 0.8)
                    row["target"] = tgt
                    label_rows.append(row)
            for row in label_rows:
                rows["t_ns"].append(int(t_ns[k]))
                for key in rows:
                    if key != "t_ns":
                        val = row[key]
                        rows[key].append(int(val) if key == "in_fov" else val)
            bar.update()
        bar.close()
        w.write_table(v.name, "cam0", {"t_ns": t_ns, "filename": [f"{int(x)}.png" for x in t_ns]})
        w.write_labels(
            v.name, {k: np.asarray(val) if k not in ("target", "background") else val for k, val in rows.items()}
        )
        in_fov = np.asarray(rows["in_fov"], bool)
        info[f"{v.name}_frames"] = int(t_true.size)
        info[f"{v.name}_in_fov_frac"] = float(in_fov.mean()) if in_fov.size else 0.0
    return info


# ------------------------------------------------------------------------------------ main
def check_late_sections(sc: Scenario, *, images: bool, overrides: dict | None = None) -> None:
    """Check every section of ``sc`` that the simulation reads only late (the receivers, the
    sky, the city map, the renderer's scene), so that a bad value stops a run before anything
    is written — or a campaign before its workers start.

    Raises
    ------
    ConfigError
        Naming the file and key; with ``overrides``, listing them too (a bad value may be one).
    """
    for v in sc.vehicles:
        if "gnss0" in v.sensors:
            try:
                receiver_config(sc, v)
            except ValueError as exc:  # ConfigError, or a receiver model's own check
                if not overrides:
                    raise
                raise ConfigError(f"{exc} (with the overrides {describe_overrides(overrides)})") from None
    sc.gnss.check_keys({"rate_hz", "almanac"})
    _city_map_params(sc)
    if images:
        from .render import SceneConfig

        SceneConfig.from_mapping(sc.camera_scene.raw() or None, source=f"{sc.source}: camera_scene")


def simulate_flight(
    preset: str | Path,
    out: str | Path,
    *,
    seed: int | None = None,
    duration_s: float | None = None,
    camera_rate_hz: float | None = None,
    images: bool = True,
    progress: bool = True,
    overwrite: bool = False,
    overrides: dict | None = None,
) -> dict:
    """Simulate one flight and write it to ``out``.

    Parameters
    ----------
    preset : str or Path
        Preset name or scenario file.
    out : str or Path
        Flight folder to create.
    seed : int, optional
        Random seed (default: the scenario's).
    duration_s, camera_rate_hz : float, optional
        Overrides.
    images : bool
        Render the camera frames (else only cam0/data.csv and geometric labels).
    progress : bool
        Progress bars on stderr.
    overwrite : bool
        Replace an existing ``out``.
    overrides : dict, optional
        Scenario overrides (e.g. ``{"link": {"drop_prob": 0.3}}``,
        ``{"vehicles": {"son": {"gnss": {"nlos_prob": 0.3}}}}``;
        :func:`coopnav.sim.scenario.load_scenario`).

    Returns
    -------
    dict
        A summary (scenario, seed, duration, per-vehicle figures), JSON-serialisable.
    """
    sc = load_scenario(preset, duration_s=duration_s, camera_rate_hz=camera_rate_hz, overrides=overrides)
    if seed is not None and (isinstance(seed, bool) or not 0 <= int(seed) < 2**63):
        raise ValueError(f"--seed: {seed} must be a non-negative integer")
    seed = sc.seed if seed is None else int(seed)
    out = Path(out)
    if out.exists() and not overwrite:
        raise ValueError(f"{out}: already exists (use --force to overwrite)")
    partial = out.with_name(out.name + ".partial")
    if partial.exists():
        shutil.rmtree(partial)
    streams = dict(zip(_STREAMS, np.random.SeedSequence(seed).spawn(len(_STREAMS))))

    # One child per vehicle (by index in the scenario) inside each stage, spawned once.
    children = {k: ss.spawn(max(len(sc.vehicles), 1)) for k, ss in streams.items()}

    def gen(stage: str, i: int = 0) -> np.random.Generator:
        return np.random.default_rng(children[stage][i])

    check_late_sections(sc, images=images, overrides=overrides)
    origin = sc.origin
    g_n, w_ie_n = gravity_n(origin), earth_rate_n(origin)
    motions = build_trajectories(
        list(sc.vehicle_sections), sc.duration_s, g_n, gen("motion"), nominal_duration=sc.nominal_duration_s
    )
    ctx = SimContext(sc, seed, origin, g_n, w_ie_n, motions)
    try:
        w = FlightWriter(partial)
        summary: dict = {"scenario": sc.name, "seed": seed, "duration_s": sc.duration_s, "out": str(out)}
        for i, v in enumerate(sc.vehicles):
            summary.update({f"{v.name}_{k}": val for k, val in _write_imu_and_truth(w, ctx, v, gen("imu", i)).items()})
            _write_aux(w, ctx, v, {"mag": gen("mag", i), "baro": gen("baro", i), "ahrs": gen("ahrs", i)})
            if ctx.motions[v.name].turns is not None:
                summary[f"{v.name}_turns"] = ctx.motions[v.name].turns.count
        ginfo = _gnss(w, ctx, gen("gnss"), gen("link"))
        links = ginfo.pop("_links")
        summary.update(ginfo)
        summary.update(_cameras(w, ctx, {"camera": gen("camera"), "render": gen("render")}, images, progress))
        _city_map(w, sc, gen("map"))
        meta = FlightMeta(
            scenario=sc.name,
            seed=seed,
            duration_s=sc.duration_s,
            gps_start=GpsTime(sc.gps_week, sc.gps_tow_s),
            origin=origin,
            vehicles=tuple(VehicleMeta(v.name, v.role, v.sensors, v.targets) for v in sc.vehicles),
            generator=GeneratorMeta("coopnav-simulate", __version__),
            relative=tuple(RelativeMeta(b, r) for b, r in sc.relative),
            links=tuple(LinkMeta(a, b) for a, b in links),
            images=bool(images),
            truth={
                "scenario_file": Path(sc.source).name,
                # the scenario as simulated (with its overrides), so that a flight from a
                # scenario file outside the presets can be re-simulated (the gnss-ins twin)
                # wherever the flight is moved
                "scenario_doc": sc.document,
                "turns": {
                    v.name: (ctx.motions[v.name].turns.count if ctx.motions[v.name].turns else 0) for v in sc.vehicles
                },
                "canyon": sc.canyon.raw() or None,
                "link": {"drop_prob": sc.link.drop_prob, "latency_s": sc.link.latency_s},
            },
        )
        w.write_meta(meta)
    except BaseException:
        # Nothing half-written survives a failure (the next run starts clean anyway).
        shutil.rmtree(partial, ignore_errors=True)
        raise
    if out.exists():
        shutil.rmtree(out)
    os.replace(partial, out)
    return summary
