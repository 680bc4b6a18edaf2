"""tools/son_bounds.py: its oracles are what they claim to be."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import yaml

from coopnav.estimation.common import load_truth
from coopnav.estimation.son import read_father_broadcasts
from coopnav.io import Flight

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def tool():
    spec = importlib.util.spec_from_file_location("son_bounds", ROOT / "tools" / "son_bounds.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def canyon(sim_flight):
    return sim_flight("canyon", 8642, duration_s=40.0)  # the flight of test_estimation_son.py


def test_perfect_father_broadcasts_the_true_position(tool, canyon, tmp_path):
    src = Flight.open(canyon)
    out = Flight.open(tool.perfect_father(Path(canyon), tmp_path / "pf"))
    fb0, fb = read_father_broadcasts(src, "father", "son"), read_father_broadcasts(out, "father", "son")
    np.testing.assert_array_equal(fb.t_valid, fb0.t_valid)
    np.testing.assert_array_equal(fb.v_n, fb0.v_n)
    truth = load_truth(out, "father").at(np.round(fb.t_valid * 1e9).astype(np.int64))["p_n"]
    err0 = np.abs(fb0.p_n - truth).max()
    assert np.abs(fb.p_n - truth).max() < 1e-3 < 0.3 < err0  # the original broadcast is a GNSS fix
    assert np.allclose(np.sqrt(fb.cov[:, [0, 1, 2], [0, 1, 2]]).min(), 0.02, atol=0.02)
    assert out.link("father", "son")["t_ns"].tolist() == src.link("father", "son")["t_ns"].tolist()


def test_scenario_variants_change_only_the_sons_sensors(tool, tmp_path):
    base = yaml.safe_load((ROOT / "data" / "scenarios" / "canyon.yaml").read_text())
    good = yaml.safe_load(tool.scenario_variant(tmp_path, "g", good_sensors=True, good_baro=True).read_text())
    son0 = next(v for v in base["vehicles"] if v["role"] == "son")
    son1 = next(v for v in good["vehicles"] if v["role"] == "son")
    assert son1["mag"]["heading_error_deg"] == tool.GOOD_MAG_DEG
    assert son1["baro"]["bias_sigma_m"] == tool.GOOD_BARO_BIAS_M
    assert son1["imu"]["gyroscope_random_walk"] == 1.0e-5 and son1["imu"]["rate_hz"] == son0["imu"]["rate_hz"]
    rest = lambda d: {k: v for k, v in d.items() if k != "vehicles"}  # noqa: E731
    assert rest(good) == rest(base)
    assert [v for v in good["vehicles"] if v["role"] != "son"] == [v for v in base["vehicles"] if v["role"] != "son"]
