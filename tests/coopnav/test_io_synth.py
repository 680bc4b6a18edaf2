"""A tiny synthetic flight written through FlightWriter, shared by the io tests.

Two vehicles: ``chief`` (imu0, mag0, baro0, ahrs0, gnss0 with raw, cam0 with three 40x30
frames, ground truth, labels of ``deputy``) and ``deputy`` (imu0, gnss0); one relative file
chief→deputy and one link deputy→chief. 8 s of consistent motion (yaw at 0.3 rad/s with a
roll oscillation), so the cross-file checks have something true to compare.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from coopnav.geodesy import Origin
from coopnav.io import (
    FlightMeta,
    FlightWriter,
    GeneratorMeta,
    GpsTime,
    LinkMeta,
    RelativeMeta,
    VehicleMeta,
    validate_flight,
)
from filters.so3 import euler_to_dcm, euler_to_quat

ORIGIN = Origin(40.85, 14.27, 100.0)
DURATION_S = 8.0
IMU_HZ = 20
FRAME_T = (2_000_000_000, 3_000_000_000, 4_000_000_000)
RES = (40, 30)
NS = 1_000_000_000


@dataclass
class Synth:
    root: Path
    tables: dict = field(default_factory=dict)  # rel path -> (kind, columns)
    yamls: dict = field(default_factory=dict)  # rel path -> data
    frames: dict = field(default_factory=dict)  # t_ns -> image
    meta: FlightMeta | None = None


def _t(rate_hz: float, t0: float = 0.0, t1: float = DURATION_S) -> np.ndarray:
    n = int(round((t1 - t0) * rate_hz))
    return (np.round((t0 + np.arange(n) / rate_hz) * NS)).astype(np.int64)


def attitude(t_ns: np.ndarray, yaw_bias: float = 0.0, roll_amplitude: float = 0.3):
    """Roll oscillation plus constant yaw rate: Euler angles and body rates."""
    t = t_ns * 1e-9
    A, om, r = roll_amplitude, 2.5, 0.3
    roll = A * np.sin(om * t)
    yaw = r * t + yaw_bias
    w_b = np.stack([A * om * np.cos(om * t), r * np.sin(roll), r * np.cos(roll)], axis=-1)
    return roll, yaw, w_b


def make_meta() -> FlightMeta:
    return FlightMeta(
        scenario="unit-test",
        seed=7,
        duration_s=DURATION_S,
        gps_start=GpsTime(2300, 345600.0),
        origin=ORIGIN,
        vehicles=(
            VehicleMeta("chief", "chief", ("imu0", "mag0", "baro0", "ahrs0", "gnss0", "cam0"),
                        ("deputy",)),
            VehicleMeta("deputy", "deputy", ("imu0", "gnss0")),
        ),
        generator=GeneratorMeta("test_io_synth", "1.0"),
        relative=(RelativeMeta("chief", "deputy"),),
        links=(LinkMeta("deputy", "chief"),),
        truth={"wind_n": [1.0, -0.5, 0.0], "note": "synthetic"},
    )


IMU_YAML = {
    "comment": "synthetic MEMS",
    "T_BS": np.eye(4),
    "rate_hz": float(IMU_HZ),
    "gyroscope_noise_density": 1.7e-4,
    "gyroscope_random_walk": 1.9e-5,
    "accelerometer_noise_density": 2.0e-3,
    "accelerometer_random_walk": 3.0e-3,
    "gyroscope_turn_on_bias_sigma": 1e-3,
    "accelerometer_turn_on_bias_sigma": 0.05,
}


def cam_T_BS() -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]  # boresight = body x
    T[:3, 3] = [0.10, 0.0, 0.05]
    return T


CAM_YAML = {
    "comment": "tiny test camera",
    "T_BS": cam_T_BS(),
    "rate_hz": 1.0,
    "resolution": [RES[0], RES[1]],
    "camera_model": "pinhole",
    "intrinsics": [50.0, 50.0, 19.5, 14.5],
    "distortion_model": "radial-tangential",
    "distortion_coefficients": [-0.1, 0.01, 0.001, -0.0005],
    "time_offset_s": 0.003,
}


def imu_columns(rng: np.random.Generator, moving: bool = True, roll_amplitude: float = 0.3):
    t = _t(IMU_HZ)
    if moving:
        roll, yaw, w_b = attitude(t, roll_amplitude=roll_amplitude)
        C_nb = euler_to_dcm(roll, np.zeros_like(roll), yaw)
    else:
        w_b = np.zeros((t.size, 3))
        C_nb = np.broadcast_to(np.eye(3), (t.size, 3, 3))
    f_b = np.einsum("nji,j->ni", C_nb, np.array([0.0, 0.0, -9.81]))  # C_bn @ (-g_n)
    w_b = w_b + rng.normal(0.0, 1e-3, w_b.shape)
    f_b = f_b + rng.normal(0.0, 1e-2, f_b.shape)
    cols = {"t_ns": t}
    for i, a in enumerate("xyz"):
        cols[f"w_{a}"] = w_b[:, i]
    for i, a in enumerate("xyz"):
        cols[f"a_{a}"] = f_b[:, i]
    return cols


def build_flight(root: Path, *, fsync: bool = False, roll_amplitude: float = 0.3) -> Synth:
    """Write the synthetic flight into ``root``; return what was written.

    ``roll_amplitude`` (rad) of the roll oscillation: 0.3 gives roll rates up to 0.75 rad/s
    (43 deg/s), small values keep every rate below 35 deg/s."""
    A = roll_amplitude
    rng = np.random.default_rng(12345)
    s = Synth(Path(root))
    w = FlightWriter(root, fsync=fsync)
    s.meta = make_meta()
    w.write_meta(s.meta)

    def table(vehicle, stream, cols):
        p = w.write_table(vehicle, stream, cols)
        s.tables[p.relative_to(root).as_posix()] = (stream, cols)

    def syaml(vehicle, sensor, data):
        p = w.write_sensor_yaml(vehicle, sensor, data)
        s.yamls[p.relative_to(root).as_posix()] = data

    # ---- chief
    syaml("chief", "imu0", IMU_YAML)
    table("chief", "imu0", imu_columns(rng, roll_amplitude=A))

    t = _t(10)
    roll, yaw, _ = attitude(t, roll_amplitude=A)
    C_nb = euler_to_dcm(roll, np.zeros_like(roll), yaw)
    m_b = np.einsum("nji,j->ni", C_nb, np.array([2.3e-5, 0.2e-5, 3.9e-5]))
    syaml("chief", "mag0", {"rate_hz": 10.0, "noise_std": 2e-7, "bias_sigma": 1e-6})
    table("chief", "mag0", {"t_ns": t, "m_x": m_b[:, 0], "m_y": m_b[:, 1], "m_z": m_b[:, 2]})

    alt = 150.0 + 0.1 * rng.normal(size=t.size)
    syaml("chief", "baro0", {"rate_hz": 10.0, "altitude_noise_std": 0.3})
    table("chief", "baro0", {"t_ns": t, "pressure": 101325.0 - 12.0 * alt, "altitude": alt})

    q = euler_to_quat(roll, np.zeros_like(roll), yaw + 0.05)
    syaml("chief", "ahrs0", {"rate_hz": 10.0, "yaw_noise_std": 0.05})
    table("chief", "ahrs0", {"t_ns": t, "q_w": q[:, 0], "q_x": q[:, 1], "q_y": q[:, 2],
                             "q_z": q[:, 3]})

    tf = _t(5)
    n = tf.size
    clock_bias = 1234.5 + 0.1 * tf * 1e-9
    clock_bias[::4] = np.nan  # not reported on some epochs: empty optional field
    fix = {
        "t_ns": tf,
        "lat_deg": ORIGIN.lat_deg + 1e-5 * np.arange(n),
        "lon_deg": ORIGIN.lon_deg + 2e-5 * np.arange(n),
        "h": np.full(n, 250.0) + rng.normal(0, 0.5, n),
        "v_n": rng.normal(1.0, 0.1, n), "v_e": rng.normal(0.0, 0.1, n),
        "v_d": rng.normal(0.0, 0.1, n),
        "sigma_n": np.full(n, 1.5), "sigma_e": np.full(n, 1.5), "sigma_d": np.full(n, 3.0),
        "sigma_vel": np.full(n, 0.2), "num_sv": np.full(n, 9), "pdop": np.full(n, 1.6),
        "clock_bias": clock_bias, "clock_drift": np.full(n, 0.1),
    }
    syaml("chief", "gnss0", {"rate_hz": 5.0, "raw_rate_hz": 1.0,
                             "antenna_lever_arm_b": [0.0, 0.0, -0.1],
                             "pseudorange_noise_std": 3.0, "elevation_mask": 0.17})
    table("chief", "gnss0/fix", fix)

    te = _t(1)
    svs = np.array(["G05", "G12", "E11", "R03"])
    t_raw = np.repeat(te, svs.size)
    sv = np.tile(svs, te.size)
    m = t_raw.size
    dirs = rng.normal(size=(m, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    perp = np.cross(dirs, [0.0, 0.0, 1.0])
    perp /= np.linalg.norm(perp, axis=1, keepdims=True)
    cp = rng.uniform(-1e8, 1e8, m)
    cp[::5] = np.nan
    raw = {
        "t_ns": t_raw, "sv_id": sv,
        "pseudorange": rng.uniform(2.0e7, 2.6e7, m), "carrier_phase": cp,
        "doppler": rng.uniform(-4000, 4000, m), "cn0": rng.uniform(30, 50, m),
        "sat_x": 2.656e7 * dirs[:, 0], "sat_y": 2.656e7 * dirs[:, 1],
        "sat_z": 2.656e7 * dirs[:, 2],
        "sat_vx": 3.0e3 * perp[:, 0], "sat_vy": 3.0e3 * perp[:, 1], "sat_vz": 3.0e3 * perp[:, 2],
        "sat_clock": rng.uniform(-3e4, 3e4, m), "iono_model": rng.uniform(1, 8, m),
        "tropo_model": rng.uniform(2.3, 10, m), "elevation": rng.uniform(0.2, 1.4, m),
        "azimuth": rng.uniform(0.0, 6.2, m),
    }
    table("chief", "gnss0/raw", raw)
    # the sky view: the tracked four plus one satellite above the cut-off that is not tracked
    t_sky = np.repeat(te, svs.size + 1)
    sky = {"t_ns": t_sky, "sv_id": np.tile(np.r_[svs, ["G30"]], te.size),
           "elevation": np.tile([0.9, 0.5, 0.3, 1.2, 0.7], te.size),
           "azimuth": np.tile([0.1, 1.9, 3.3, 4.0, 5.5], te.size),
           "tracked": np.tile([1, 1, 1, 1, 0], te.size)}
    table("chief", "gnss0/sky", sky)

    syaml("chief", "cam0", CAM_YAML)
    for tt in FRAME_T:
        img = rng.integers(0, 256, size=(RES[1], RES[0]), dtype=np.uint8)
        w.write_frame("chief", tt, img)
        s.frames[tt] = img
    table("chief", "cam0", {"t_ns": np.array(FRAME_T, dtype=np.int64),
                            "filename": [f"{tt}.png" for tt in FRAME_T]})

    tg = _t(IMU_HZ)
    roll, yaw, _ = attitude(tg, roll_amplitude=A)
    q = euler_to_quat(roll, np.zeros_like(roll), yaw)
    ng = tg.size
    gt = {"t_ns": tg, "p_x": tg * 1e-9, "p_y": np.zeros(ng), "p_z": np.full(ng, -150.0),
          "q_w": q[:, 0], "q_x": q[:, 1], "q_y": q[:, 2], "q_z": q[:, 3],
          "v_x": np.ones(ng), "v_y": np.zeros(ng), "v_z": np.zeros(ng),
          "bw_x": np.full(ng, 1e-3), "bw_y": np.full(ng, -2e-3), "bw_z": np.full(ng, 5e-4),
          "ba_x": np.full(ng, 0.02), "ba_y": np.full(ng, -0.01), "ba_z": np.full(ng, 0.03)}
    table("chief", "groundtruth", gt)
    tc = _t(1)
    table("chief", "groundtruth/clock", {"t_ns": tc, "clock_bias": 1234.5 + 0.1 * tc * 1e-9,
                                         "clock_drift": np.full(tc.size, 0.1)})
    ft = np.array(FRAME_T, dtype=np.int64)
    table("chief", "groundtruth/cam0", {"t_ns": ft, "t_true_ns": ft + 3_000_000 + [10, -20, 5]})
    T_true = cam_T_BS()
    T_true[:3, 3] += 0.002
    gcam = {"T_BS_true": T_true, "time_offset_true_s": 0.003, "jitter_std_s": 2e-5}
    p = w.write_groundtruth_camera("chief", gcam)
    s.yamls[p.relative_to(root).as_posix()] = gcam
    city = {"comment": "one street", "streets": [
        {"name": "main", "axis_azimuth_deg": 12.5, "center_ne": [3.0, -4.5], "width_m": 18.0,
         "wall_height_m": 40.0, "ground_d_m": 1.5, "sigma_wall_m": 0.5, "sigma_height_m": 1.0}]}
    p = w.write_city_map(city)
    s.yamls[p.relative_to(root).as_posix()] = city

    labels = {
        "t_ns": np.array(FRAME_T, dtype=np.int64), "target": ["deputy"] * 3,
        "in_fov": np.array([1, 1, 0]), "u": [12.25, 30.5, np.nan], "v": [7.125, 20.0, np.nan],
        "box_u0": [10.5, 28.5, np.nan], "box_v0": [5.5, 18.5, np.nan],
        "box_u1": [14.5, 32.5, np.nan], "box_v1": [9.5, 21.5, np.nan],
        "range": [53.2, 80.75, 120.0], "visible_fraction": [0.8, 0.5, 0.0],
        "background": ["sky", "cloud", "none"],
    }
    p = w.write_labels("chief", labels)
    s.tables[p.relative_to(root).as_posix()] = ("labels", labels)

    # ---- deputy
    syaml("deputy", "imu0", IMU_YAML)
    table("deputy", "imu0", imu_columns(rng, moving=False))
    syaml("deputy", "gnss0", {"rate_hz": 5.0, "antenna_lever_arm_b": [0.0, 0.0, -0.1],
                              "pseudorange_noise_std": 3.0})
    fix_d = {k: np.array(v, copy=True) for k, v in fix.items()}
    fix_d["lat_deg"] = fix_d["lat_deg"] + 5e-4
    table("deputy", "gnss0/fix", fix_d)

    # ---- relative chief -> deputy: 5 Hz, a code solution beside the fixed one every 4th epoch
    tr = _t(5)
    both = np.zeros(tr.size, dtype=bool)
    both[::4] = True
    t_rel = np.concatenate([tr, tr[both]])
    soln = np.concatenate([np.full(tr.size, 2), np.zeros(both.sum(), dtype=int)])
    order = np.lexsort((soln, t_rel))
    t_rel, soln = t_rel[order], soln[order]
    k = t_rel.size
    acc = np.where(soln == 2, 0.02, 0.5)
    heading = rng.uniform(0, 6, k)
    heading[soln == 0] = np.nan
    rel = {
        "t_ns": t_rel, "rel_pos_n": 55.0 + rng.normal(0, 0.01, k),
        "rel_pos_e": -10.0 + rng.normal(0, 0.01, k), "rel_pos_d": 2.0 + rng.normal(0, 0.01, k),
        "rel_pos_length": np.full(k, 55.94), "rel_pos_heading": heading,
        "acc_n": acc, "acc_e": acc, "acc_d": 2 * acc, "acc_length": acc,
        "acc_heading": np.where(np.isnan(heading), np.nan, 0.01),
        "carr_soln": soln, "rel_pos_valid": np.ones(k, dtype=int), "num_sv": np.full(k, 12),
        "cov_nn": acc**2, "cov_ne": 0.1 * acc**2, "cov_nd": np.zeros(k), "cov_ee": acc**2,
        "cov_ed": np.zeros(k), "cov_dd": 4 * acc**2,
    }
    p = w.write_relative("chief", "deputy", rel)
    s.tables[p.relative_to(root).as_posix()] = ("relative", rel)

    ts = _t(5)
    nl = ts.size
    vel = rng.normal(0, 1, (nl, 3))
    vel[1::3] = np.nan
    link = {
        "t_ns": ts + 20_000_000, "send_t_ns": ts, "valid_t_ns": ts - 10_000_000,
        "lat_deg": ORIGIN.lat_deg + 5e-4 + np.zeros(nl), "lon_deg": ORIGIN.lon_deg + np.zeros(nl),
        "h": np.full(nl, 252.0), "cov_nn": np.full(nl, 2.25), "cov_ne": np.full(nl, 0.1),
        "cov_nd": np.zeros(nl), "cov_ee": np.full(nl, 2.25), "cov_ed": np.zeros(nl),
        "cov_dd": np.full(nl, 9.0), "v_n": vel[:, 0], "v_e": vel[:, 1], "v_d": vel[:, 2],
    }
    p = w.write_link("deputy", "chief", link)
    s.tables[p.relative_to(root).as_posix()] = ("link", link)
    return s


def test_synthetic_flight_is_valid(tmp_path):
    """The shared fixture itself passes the full validation (so the fault tests start clean)."""
    s = build_flight(tmp_path / "f")
    errs = validate_flight(s.root)
    assert errs == [], "\n".join(map(str, errs))
