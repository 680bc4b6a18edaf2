"""Measurement dataclasses: every bad field raises ValueError naming it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from filters import so3
from filters.measurements import (
    BaroAltitude,
    GnssPosition,
    GnssVelocity,
    LosMeasurement,
    LosToFather,
    MagHeading,
    Pseudorange,
    tangent_basis,
)

C_BC = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
U = np.array([0.1, -0.05, 1.0]) / np.linalg.norm([0.1, -0.05, 1.0])

GOOD = {
    GnssPosition: dict(t=1.0, p_n=np.ones(3), R=np.eye(3)),
    GnssVelocity: dict(t=1.0, v_n=np.ones(3), R=np.eye(3)),
    MagHeading: dict(t=1.0, yaw=0.3, sigma=0.05),
    LosMeasurement: dict(t=1.0, los_c=U, R_los=1e-6 * np.eye(2), rho_n=[80.0, 5.0, -3.0],
                         R_rho=0.01 * np.eye(3), C_bc=C_BC, source="dep1"),
    LosToFather: dict(t=1.0, los_c=U, R_los=1e-6 * np.eye(2), p_father_n=[50.0, 0.0, -80.0],
                      R_father=np.eye(3), C_bc=C_BC),
    Pseudorange: dict(t=1.0, sv_id="G05", rho_m=2.2e7, sat_p_e=[1.5e7, 1.0e7, 1.8e7],
                      sat_clock_m=10.0, iono_m=3.0, tropo_m=2.5, sigma_m=3.0),
    BaroAltitude: dict(t=1.0, h=120.0, sigma=1.0),
}

NOT_SPD = np.diag([1.0, -1.0, 1.0])
NOT_SYM = np.array([[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])

BAD = [
    (GnssPosition, "t", np.nan),
    (GnssPosition, "t", "soon"),
    (GnssPosition, "p_n", [1.0, 2.0]),
    (GnssPosition, "p_n", [1.0, np.inf, 2.0]),
    (GnssPosition, "R", NOT_SPD),
    (GnssPosition, "R", NOT_SYM),
    (GnssPosition, "R", np.eye(2)),
    (GnssPosition, "lever_arm_b", [0.0, 0.0]),
    (GnssVelocity, "v_n", [np.nan, 0.0, 0.0]),
    (GnssVelocity, "R", np.zeros((3, 3))),
    (MagHeading, "yaw", np.nan),
    (MagHeading, "sigma", 0.0),
    (MagHeading, "sigma", 5.0),  # degrees
    (LosMeasurement, "los_c", [0.0, 0.0, 2.0]),
    (LosMeasurement, "R_los", np.diag([1e-6, -1e-6])),
    (LosMeasurement, "R_los", 1e-6 * np.eye(3)),  # full rank: LOS not in the null space
    (LosMeasurement, "rho_n", [0.1, 0.0, 0.0]),
    (LosMeasurement, "R_rho", NOT_SPD),
    (LosMeasurement, "C_bc", 2.0 * np.eye(3)),
    (LosMeasurement, "C_bc", np.diag([1.0, 1.0, -1.0])),  # reflection
    (LosMeasurement, "source", 3),
    (LosToFather, "p_father_n", [0.0, np.nan, 0.0]),
    (LosToFather, "R_father", NOT_SYM),
    (LosToFather, "C_bc", np.ones((3, 3))),
    (Pseudorange, "sv_id", ""),
    (Pseudorange, "rho_m", np.inf),
    (Pseudorange, "sat_p_e", [1.0e3, 0.0, 0.0]),
    (Pseudorange, "sat_clock_m", np.nan),
    (Pseudorange, "iono_m", -1.0),
    (Pseudorange, "tropo_m", -0.1),
    (Pseudorange, "sigma_m", -3.0),
    (BaroAltitude, "h", np.nan),
    (BaroAltitude, "sigma", 0.0),
    (BaroAltitude, "offset", np.inf),
]


@pytest.mark.parametrize("cls", list(GOOD))
def test_good_measurements_construct(cls):
    m = cls(**GOOD[cls])
    assert m.t == 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.t = 2.0


@pytest.mark.parametrize(("cls", "field", "value"), BAD,
                         ids=[f"{c.__name__}.{f}-{i}" for i, (c, f, _) in enumerate(BAD)])
def test_bad_field_raises_naming_it(cls, field, value):
    kw = dict(GOOD[cls])
    kw[field] = value
    with pytest.raises(ValueError, match=rf"{cls.__name__}\.{field}"):
        cls(**kw)


def test_arrays_are_frozen_copies():
    p = np.array([1.0, 2.0, 3.0])
    m = GnssPosition(0.0, p, np.eye(3))
    p[0] = 99.0
    assert m.p_n[0] == 1.0
    with pytest.raises(ValueError):
        m.p_n[1] = 0.0


def test_rank2_los_covariance_is_projected_to_tangent_basis():
    B = tangent_basis(U)
    R2 = np.array([[2e-6, 3e-7], [3e-7, 1e-6]])
    m = LosMeasurement(**{**GOOD[LosMeasurement], "R_los": B @ R2 @ B.T})
    np.testing.assert_allclose(m.R_los, R2, atol=1e-18)
    assert m.R_los.shape == (2, 2)


@pytest.mark.parametrize("u", [[0, 0, 1], [0, 1, 0], [0, -1, 0], [1, 0, 0], [0.3, 0.92, 0.25]])
def test_tangent_basis_is_orthonormal_and_right_handed(u):
    u = np.asarray(u, float) / np.linalg.norm(u)
    B = tangent_basis(u)
    M = np.column_stack([B, u])
    np.testing.assert_allclose(M.T @ M, np.eye(3), atol=1e-12)
    assert np.linalg.det(M) == pytest.approx(1.0)


def test_tangent_basis_follows_image_axes_at_boresight():
    np.testing.assert_allclose(tangent_basis(np.array([0.0, 0.0, 1.0])), np.eye(3)[:, :2])
    # a unit LOS from so3 round trip still validates as unit
    u = so3.exp(np.array([0.01, 0.02, 0.0])) @ np.array([0.0, 0.0, 1.0])
    LosMeasurement(**{**GOOD[LosMeasurement], "los_c": u})
