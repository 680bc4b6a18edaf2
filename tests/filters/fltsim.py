"""Analytic trajectories and their ideal IMU, in the fixed NED frame of filters.ins (test helper).

The IMU model is the one documented in :mod:`filters.ins`:
``w_ib_b = w_nb_b + C_bn w_ie_n`` and ``f_b = C_bn (a_n + 2 w_ie_n × v_n − g_n)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from filters import so3
from filters.ins import Environment, NavState

OMEGA_IE = 7.2921151467e-5


def environment(lat_deg: float = 40.85, g: float = 9.8027) -> Environment:
    lat = np.radians(lat_deg)
    return Environment(g_n=np.array([0.0, 0.0, g]),
                       w_ie_n=OMEGA_IE * np.array([np.cos(lat), 0.0, -np.sin(lat)]))


@dataclass(frozen=True)
class Maneuver:
    """Circle of radius ``radius`` at rate ``omega`` (0: straight line at ``speed``), with a
    sinusoidal altitude, and Euler angles ``roll0 + roll_amp sin(roll_freq t)``, ``pitch0``,
    yaw along the track + ``yaw0``. All SI."""

    radius: float = 0.0
    omega: float = 0.0
    speed: float = 0.0
    alt: float = -100.0
    alt_amp: float = 0.0
    alt_freq: float = 0.0
    roll0: float = 0.0
    roll_amp: float = 0.0
    roll_freq: float = 0.0
    pitch0: float = 0.0
    yaw0: float = 0.0

    def kinematics(self, t):
        t = np.asarray(t, dtype=float)
        z = np.zeros_like(t)
        if self.omega != 0.0:
            w, R = self.omega, self.radius
            c, s = np.cos(w * t), np.sin(w * t)
            p = np.stack([R * c, R * s, z], -1)
            v = np.stack([-R * w * s, R * w * c, z], -1)
            a = np.stack([-R * w * w * c, -R * w * w * s, z], -1)
            yaw = w * t + np.sign(w) * np.pi / 2 + self.yaw0
            yaw_dot = w + z
        else:
            p = np.stack([self.speed * t, z, z], -1)
            v = np.stack([self.speed + z, z, z], -1)
            a = np.zeros_like(p)
            yaw = self.yaw0 + z
            yaw_dot = z
        Om, A = self.alt_freq, self.alt_amp
        p[:, 2] = self.alt + A * np.sin(Om * t)
        v[:, 2] = A * Om * np.cos(Om * t)
        a[:, 2] = -A * Om * Om * np.sin(Om * t)
        roll = self.roll0 + self.roll_amp * np.sin(self.roll_freq * t)
        roll_dot = self.roll_amp * self.roll_freq * np.cos(self.roll_freq * t)
        pitch = self.pitch0 + z
        pitch_dot = z
        eul = np.stack([roll, pitch, yaw], -1)
        eul_dot = np.stack([roll_dot, pitch_dot, yaw_dot], -1)
        return p, v, a, eul, eul_dot


def body_rate(eul, eul_dot):
    """w_nb_b from 3-2-1 Euler angles and their rates."""
    r, p = eul[:, 0], eul[:, 1]
    rd, pd, yd = eul_dot[:, 0], eul_dot[:, 1], eul_dot[:, 2]
    return np.stack([rd - yd * np.sin(p),
                     pd * np.cos(r) + yd * np.sin(r) * np.cos(p),
                     -pd * np.sin(r) + yd * np.cos(r) * np.cos(p)], -1)


def ideal_imu(man: Maneuver, t, env: Environment):
    """Truth (p, v, C_nb) and ideal IMU (w_ib_b, f_b) at times t."""
    p, v, a, eul, eul_dot = man.kinematics(t)
    C = so3.euler_to_dcm(eul[:, 0], eul[:, 1], eul[:, 2])
    Ct = np.swapaxes(C, -1, -2)
    w_b = body_rate(eul, eul_dot) + Ct @ env.w_ie_n
    f_n = a + 2.0 * np.cross(env.w_ie_n, v) - env.g_n
    f_b = (Ct @ f_n[:, :, None])[:, :, 0]
    return p, v, C, w_b, f_b


def truth_state(man: Maneuver, t: float, b_g=(0, 0, 0), b_a=(0, 0, 0)) -> NavState:
    p, v, _, eul, _ = man.kinematics(np.array([t]))
    return NavState(p_n=p[0], v_n=v[0], q_nb=so3.euler_to_quat(*eul[0]), b_g=b_g, b_a=b_a)


def noisy_imu(w_b, f_b, t, noise, rng, b_g0, b_a0):
    """Add biases (random walks from b_g0, b_a0) and white noise with the Kalibr densities.

    Returns (w_meas, f_meas, b_g (N,3), b_a (N,3)); discrete σ = density·√rate."""
    dt = float(np.median(np.diff(t)))
    n = t.size
    db_g = rng.normal(0, noise.gyroscope_random_walk * np.sqrt(dt), (n, 3))
    db_a = rng.normal(0, noise.accelerometer_random_walk * np.sqrt(dt), (n, 3))
    db_g[0] = 0.0
    db_a[0] = 0.0
    b_g = np.asarray(b_g0) + np.cumsum(db_g, axis=0)
    b_a = np.asarray(b_a0) + np.cumsum(db_a, axis=0)
    w = w_b + b_g + rng.normal(0, noise.gyroscope_noise_density / np.sqrt(dt), (n, 3))
    f = f_b + b_a + rng.normal(0, noise.accelerometer_noise_density / np.sqrt(dt), (n, 3))
    return w, f, b_g, b_a


def ecef_origin(lat_deg: float = 40.85, lon_deg: float = 14.27, h: float = 50.0):
    """EcefOrigin of a WGS84 geodetic point (C_en: NED→ECEF)."""
    from filters.models.pseudorange import EcefOrigin

    a, f = 6378137.0, 1.0 / 298.257223563
    e2 = f * (2.0 - f)
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    N = a / np.sqrt(1.0 - e2 * sl * sl)
    p_e0 = np.array([(N + h) * cl * co, (N + h) * cl * so, (N * (1.0 - e2) + h) * sl])
    C_en = np.array([[-sl * co, -so, -cl * co], [-sl * so, co, -cl * so], [cl, 0.0, -sl]])
    return EcefOrigin(C_en=C_en, p_e0=p_e0)


def satellites(origin, az_el_deg, radius=2.656e7):
    """ECEF positions of satellites seen from the origin at the given (azimuth, elevation)."""
    out = []
    for az, el in np.radians(np.asarray(az_el_deg, dtype=float)):
        u_n = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)])
        u_e = origin.C_en @ u_n
        # distance along u_e from p_e0 to the sphere of the orbit radius
        b = origin.p_e0 @ u_e
        d = -b + np.sqrt(b * b - origin.p_e0 @ origin.p_e0 + radius**2)
        out.append(origin.p_e0 + d * u_e)
    return np.array(out)


def exact_range(sat_e, p_rx_e):
    """Geometric range with the earth's rotation during the signal's flight (iterated)."""
    c, om = 299792458.0, OMEGA_IE
    tau = np.linalg.norm(sat_e - p_rx_e) / c
    for _ in range(5):
        a = om * tau
        Rz = np.array([[np.cos(a), np.sin(a), 0.0], [-np.sin(a), np.cos(a), 0.0], [0, 0, 1.0]])
        r = np.linalg.norm(Rz @ sat_e - p_rx_e)
        tau = r / c
    return r
