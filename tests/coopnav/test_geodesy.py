"""Tests of coopnav/geodesy.py against an independent implementation written here."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coopnav import geodesy as gd

FAST = settings(max_examples=60, deadline=None)

# WGS84 defining constants, typed in from the standard (not imported from the module).
A = 6378137.0
F = 1.0 / 298.257223563
E2 = F * (2.0 - F)
B = A * (1.0 - F)


# ------------------------------------------------------------------ independent implementation
def ref_geodetic_to_ecef(lat_deg, lon_deg, h):
    """Closed form: prime-vertical radius N, then (N + h) cos φ cos λ, …"""
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    N = A / np.sqrt(1.0 - E2 * np.sin(lat) ** 2)
    return np.array([
        (N + h) * np.cos(lat) * np.cos(lon),
        (N + h) * np.cos(lat) * np.sin(lon),
        (N * (1.0 - E2) + h) * np.sin(lat),
    ])


def ref_R_ne(lat_deg, lon_deg):
    """ECEF → NED rotation, rows are the north, east and down unit vectors."""
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    return np.array([
        [-sl * co, -sl * so, cl],
        [-so, co, 0.0],
        [-cl * co, -cl * so, -sl],
    ])


def ref_ecef_to_ned(p_e, origin_lla):
    return ref_R_ne(*origin_lla[:2]) @ (p_e - ref_geodetic_to_ecef(*origin_lla))


lats = st.floats(-89.99, 89.99)
lons = st.floats(-180.0, 180.0)
heights = st.floats(-500.0, 15000.0)
ned_offsets = st.tuples(st.floats(-20e3, 20e3), st.floats(-20e3, 20e3), st.floats(-5e3, 1e3))


def _lon_diff(a, b):
    return (np.asarray(a) - np.asarray(b) + 180.0) % 360.0 - 180.0


# ------------------------------------------------------------------ geodetic ↔ ECEF
@FAST
@given(lat=lats, lon=lons, h=heights)
def test_geodetic_to_ecef_matches_the_closed_form(lat, lon, h):
    np.testing.assert_allclose(gd.geodetic_to_ecef(lat, lon, h),
                               ref_geodetic_to_ecef(lat, lon, h), atol=1e-6)


@FAST
@given(lat=lats, lon=lons, h=heights)
def test_ecef_to_geodetic_inverts_the_closed_form(lat, lon, h):
    lat2, lon2, h2 = gd.ecef_to_geodetic(ref_geodetic_to_ecef(lat, lon, h))
    assert lat2 == pytest.approx(lat, abs=1e-9)  # ~0.1 mm
    assert abs(_lon_diff(lon2, lon)) < 1e-9
    assert h2 == pytest.approx(h, abs=1e-5)


def test_poles_equator_and_shapes():
    np.testing.assert_allclose(gd.geodetic_to_ecef(0.0, 0.0, 0.0), [A, 0, 0], atol=1e-9)
    np.testing.assert_allclose(gd.geodetic_to_ecef(0.0, 90.0, 10.0), [0, A + 10, 0], atol=1e-8)
    np.testing.assert_allclose(gd.geodetic_to_ecef(90.0, 0.0, 0.0), [0, 0, B], atol=1e-8)
    np.testing.assert_allclose(gd.geodetic_to_ecef(-90.0, 33.0, 5.0), [0, 0, -B - 5], atol=1e-8)
    lat, _, h = gd.ecef_to_geodetic([0.0, 0.0, B + 100.0])
    assert lat == pytest.approx(90.0, abs=1e-9) and h == pytest.approx(100.0, abs=1e-6)
    # Vectorised: arrays of (N,) in, (N, 3) out; (N, 3) in, (N,) × 3 out.
    lat = np.array([10.0, 45.0, -60.0])
    lon = np.array([-170.0, 14.2, 100.0])
    h = np.array([0.0, 120.0, 3000.0])
    p_e = gd.geodetic_to_ecef(lat, lon, h)
    assert p_e.shape == (3, 3)
    np.testing.assert_allclose(p_e[1], ref_geodetic_to_ecef(45.0, 14.2, 120.0), atol=1e-6)
    back = gd.ecef_to_geodetic(p_e)
    assert all(b.shape == (3,) for b in back)
    np.testing.assert_allclose(back[0], lat, atol=1e-9)
    assert gd.geodetic_to_ecef(1.0, 2.0, 3.0).shape == (3,)


# ------------------------------------------------------------------ NED
@FAST
@given(lat=lats, lon=lons, h=st.floats(-400.0, 5000.0), d=ned_offsets)
def test_ned_round_trips_and_the_explicit_rotation(lat, lon, h, d):
    origin = gd.Origin(lat, lon, h)
    p_n = np.array(d)
    p_e = gd.ned_to_ecef(p_n, origin)
    # Independent: p_e = p_e0 + R_neᵀ p_n.
    np.testing.assert_allclose(p_e, ref_geodetic_to_ecef(lat, lon, h) + ref_R_ne(lat, lon).T @ p_n,
                               atol=1e-6)
    np.testing.assert_allclose(gd.ecef_to_ned(p_e, origin), p_n, atol=1e-6)
    np.testing.assert_allclose(ref_ecef_to_ned(p_e, (lat, lon, h)), p_n, atol=1e-6)
    # Through geodetic coordinates and back.
    lat2, lon2, h2 = gd.ned_to_geodetic(p_n, origin)
    np.testing.assert_allclose(gd.geodetic_to_ned(lat2, lon2, h2, origin), p_n, atol=1e-5)
    np.testing.assert_allclose(ref_ecef_to_ned(ref_geodetic_to_ecef(lat2, lon2, h2),
                                               (lat, lon, h)), p_n, atol=1e-5)


def test_ned_axes_point_north_east_down():
    origin = gd.Origin(40.85, 14.27, 50.0)  # Naples
    lat, lon, h = gd.ned_to_geodetic([100.0, 0.0, 0.0], origin)
    assert lat > origin.lat_deg and abs(lon - origin.lon_deg) < 1e-9
    lat, lon, h = gd.ned_to_geodetic([0.0, 100.0, 0.0], origin)
    assert lon > origin.lon_deg and abs(lat - origin.lat_deg) < 1e-5
    _, _, h = gd.ned_to_geodetic([0.0, 0.0, -30.0], origin)
    assert h == pytest.approx(80.0, abs=1e-6)
    np.testing.assert_allclose(gd.ned_to_ecef([0.0, 0.0, 0.0], origin), origin.p_e, atol=1e-9)


def test_ned_functions_are_vectorised():
    origin = gd.Origin(-33.9, 151.2, 20.0)
    rng = np.random.default_rng(0)
    p_n = rng.uniform(-2000, 2000, size=(4, 5, 3))
    p_e = gd.ned_to_ecef(p_n, origin)
    assert p_e.shape == (4, 5, 3)
    np.testing.assert_allclose(gd.ecef_to_ned(p_e, origin), p_n, atol=1e-6)
    lat, lon, h = gd.ned_to_geodetic(p_n, origin)
    assert lat.shape == (4, 5)
    np.testing.assert_allclose(gd.geodetic_to_ned(lat, lon, h, origin), p_n, atol=1e-5)


# ------------------------------------------------------------------ C_en
@FAST
@given(lat=st.floats(-90.0, 90.0), lon=lons)
def test_C_en_is_a_rotation_whose_columns_are_north_east_down(lat, lon):
    C = gd.C_en_at(np.radians(lat), np.radians(lon))
    np.testing.assert_allclose(C.T @ C, np.eye(3), atol=1e-15)
    assert np.linalg.det(C) == pytest.approx(1.0, abs=1e-15)
    np.testing.assert_allclose(C, ref_R_ne(lat, lon).T, atol=1e-15)
    # Down is minus the ellipsoid normal (geodetic latitude).
    la, lo = np.radians(lat), np.radians(lon)
    normal = np.array([np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)])
    np.testing.assert_allclose(C[:, 2], -normal, atol=1e-15)


@pytest.mark.parametrize("lat, lon", [(0.0, 0.0), (40.85, 14.27), (-70.0, -120.0), (89.0, 45.0)])
def test_C_en_columns_follow_the_surface(lat, lon):
    # North and east are the directions in which the ECEF position moves when latitude and
    # longitude increase (finite differences of the closed form).
    C = gd.C_en_at(np.radians(lat), np.radians(lon))
    h = 1e-6
    north = ref_geodetic_to_ecef(lat + h, lon, 0) - ref_geodetic_to_ecef(lat - h, lon, 0)
    east = ref_geodetic_to_ecef(lat, lon + h, 0) - ref_geodetic_to_ecef(lat, lon - h, 0)
    np.testing.assert_allclose(C[:, 0], north / np.linalg.norm(north), atol=1e-8)
    np.testing.assert_allclose(C[:, 1], east / np.linalg.norm(east), atol=1e-8)
    down = ref_geodetic_to_ecef(lat, lon, -1.0) - ref_geodetic_to_ecef(lat, lon, 1.0)
    np.testing.assert_allclose(C[:, 2], down / 2.0, atol=1e-8)


def test_C_en_is_vectorised_and_matches_the_origin():
    lat = np.radians([0.0, 30.0, -45.0])
    lon = np.radians([10.0, -20.0, 170.0])
    C = gd.C_en_at(lat, lon)
    assert C.shape == (3, 3, 3)
    np.testing.assert_allclose(C[1], gd.C_en_at(lat[1], lon[1]))
    origin = gd.Origin(30.0, -20.0, 100.0)
    np.testing.assert_allclose(origin.C_en, C[1])
    assert origin.lat == pytest.approx(np.radians(30.0))
    assert origin.lon == pytest.approx(np.radians(-20.0))
    np.testing.assert_allclose(origin.p_e, ref_geodetic_to_ecef(30.0, -20.0, 100.0), atol=1e-6)


# ------------------------------------------------------------------ gravity and earth rate
def test_normal_gravity_at_the_equator_and_the_poles():
    # WGS84 normal gravity on the ellipsoid: 9.7803253359 (equator), 9.8321849378 (poles).
    assert gd.normal_gravity(0.0, 0.0) == pytest.approx(9.780, abs=1e-3)
    assert gd.normal_gravity(0.0, 0.0) == pytest.approx(9.7803253359, abs=1e-9)
    assert gd.normal_gravity(np.pi / 2, 0.0) == pytest.approx(9.832, abs=1e-3)
    assert gd.normal_gravity(-np.pi / 2, 0.0) == pytest.approx(9.8321849378, abs=1e-8)
    lat = np.radians(np.linspace(-90, 90, 19))
    g = gd.normal_gravity(lat, 0.0)
    assert g.shape == (19,)
    assert np.all(np.diff(g[9:]) > 0)  # grows towards the pole


def test_normal_gravity_free_air_gradient():
    # About −3.09e-6 m/s² per metre of height (≈ 0.3086 mGal/m).
    for lat in (0.0, np.radians(45.0), np.radians(80.0)):
        grad = (gd.normal_gravity(lat, 1000.0) - gd.normal_gravity(lat, 0.0)) / 1000.0
        assert grad == pytest.approx(-3.086e-6, rel=0.02)


def test_gravity_and_earth_rate_in_ned():
    origin = gd.Origin(40.85, 14.27, 50.0)
    g_n = gd.gravity_n(origin)
    np.testing.assert_allclose(g_n[:2], 0.0)
    assert g_n[2] == pytest.approx(gd.normal_gravity(origin.lat, 50.0))
    assert 9.79 < g_n[2] < 9.81
    # Earth rate: (0, 0, Ω) in ECEF, rotated into NED with the independent rotation.
    w_n = gd.earth_rate_n(origin)
    np.testing.assert_allclose(w_n, ref_R_ne(40.85, 14.27) @ [0.0, 0.0, 7.2921151467e-5],
                               atol=1e-18)
    np.testing.assert_allclose(gd.earth_rate_n(gd.Origin(0.0, 0.0, 0.0)),
                               [7.2921151467e-5, 0, 0], atol=1e-18)


def test_constants():
    assert gd.WGS84_A == A and gd.WGS84_F == F
    assert np.isclose(gd.WGS84_E2, 6.69437999014e-3, rtol=1e-11, atol=0.0)
    assert gd.C_LIGHT == 299792458.0


# ------------------------------------------------------------------ Origin validation
@pytest.mark.parametrize(
    "kw, name",
    [
        (dict(lat_deg=90.1), "lat_deg"),
        (dict(lat_deg=-91.0), "lat_deg"),
        (dict(lat_deg=np.nan), "lat_deg"),
        (dict(lon_deg=360.5), "lon_deg"),
        (dict(lon_deg=-180.5), "lon_deg"),
        (dict(lon_deg=np.inf), "lon_deg"),
        (dict(h_m=20001.0), "h_m"),
        (dict(h_m=-1001.0), "h_m"),
        (dict(h_m=np.nan), "h_m"),
    ],
)
def test_origin_rejects_bad_values(kw, name):
    args = dict(lat_deg=40.0, lon_deg=14.0, h_m=10.0)
    args.update(kw)
    with pytest.raises(ValueError, match=name):
        gd.Origin(**args)


def test_origin_accepts_the_edges_and_is_frozen():
    for lat, lon in ((90.0, -180.0), (-90.0, 360.0)):
        gd.Origin(lat, lon, 0.0)
    o = gd.Origin(40.0, 14.0, 10.0)
    with pytest.raises(AttributeError):
        o.lat_deg = 41.0  # type: ignore[misc]
