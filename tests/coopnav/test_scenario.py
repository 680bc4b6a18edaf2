"""Scenario files: every preset parses, and every kind of bad value raises a ValueError that
names the file, the line and the key."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from coopnav.config import ConfigError
from coopnav.geodesy import gravity_n
from coopnav.paths import data_path
from coopnav.sim.motion import build_trajectories
from coopnav.sim.scenario import list_presets, load_scenario, resolve_scenario

PRESETS = ("ft1", "ft2", "ft3", "ft1-2dep", "canyon")
FT1 = data_path("scenarios", "ft1.yaml").read_text(encoding="utf-8")


def _parse(path, **kw):
    """Everything a simulation parses before it draws anything: the scenario and the motions."""
    sc = load_scenario(path, **kw)
    build_trajectories(list(sc.vehicle_sections), sc.duration_s, gravity_n(sc.origin), np.random.default_rng(0))
    return sc


# ------------------------------------------------------------------------------ presets
def test_every_preset_is_listed_and_loads():
    assert set(PRESETS) <= set(list_presets())
    for name in list_presets():
        sc = _parse(name)
        assert sc.name == name and Path(sc.source) == resolve_scenario(name)
        assert 0 < sc.duration_s <= 7200 and sc.seed >= 0
        for v in sc.vehicles:
            assert "imu0" in v.sensors and v.imu.rate_hz >= 100
            assert (v.camera is not None) == ("cam0" in v.sensors)


@pytest.mark.parametrize("name, frames", [("ft1", 398), ("ft2", 361), ("ft3", 381)])
def test_paper_presets_describe_the_paper_flights(name, frames):
    sc = load_scenario(name)
    chief = sc.vehicle("chief")
    assert chief.role == "chief" and chief.targets == ("deputy1",)
    assert chief.camera.timing.rate_hz == 1.0  # the paper's 1 Hz camera
    cam = chief.camera.camera
    assert (cam.width, cam.height) == (752, 480) and cam.fu == pytest.approx(1000.0, rel=0.1)
    assert int(np.ceil((sc.duration_s - chief.camera.timing.start_s) * 1.0)) == frames
    assert sc.relative == (("chief", "deputy1"),)
    assert sc.vehicle("deputy1").role == "deputy" and sc.vehicle("deputy1").camera is None


def test_two_deputy_and_canyon_presets():
    sc = load_scenario("ft1-2dep")
    assert sc.vehicle("chief").targets == ("deputy1", "deputy2")
    assert sc.relative == (("chief", "deputy1"), ("chief", "deputy2"))
    sc = load_scenario("canyon")
    assert {v.role for v in sc.vehicles} == {"son", "father"}
    assert sc.vehicle("son").targets == ("father",) and sc.vehicle("son").gnss.str("mask") == "canyon"
    assert sc.canyon.float("wall_height_m") > 0 and sc.relative == ()


def test_command_line_overrides():
    sc = load_scenario("ft1", duration_s=120.0, camera_rate_hz=10.0)
    assert sc.duration_s == 120.0 and sc.vehicle("chief").camera.timing.rate_hz == 10.0
    assert load_scenario("ft1", overrides={"link": {"drop_prob": 0.3}}).link.drop_prob == 0.3
    with pytest.raises(ValueError, match="--duration"):
        load_scenario("ft1", duration_s=-5.0)
    with pytest.raises(ValueError, match="--camera-rate"):
        load_scenario("ft1", camera_rate_hz=0.0)
    with pytest.raises(ValueError, match=r"no_such_preset.*neither a preset"):
        resolve_scenario("no_such_preset")
    with pytest.raises(ValueError, match="drop_prob"):
        load_scenario("ft1", overrides={"link": {"drop_prob": 2.0}})


def test_vehicle_section_overrides_merge_into_the_file_and_the_recorded_document():
    base = load_scenario("canyon")
    over = {"vehicles": {"son": {"gnss": {"nlos_prob": 0.3}, "baro": {"bias_sigma_m": 0.05}}},
            "link": {"latency_s": 0.3}}
    sc = load_scenario("canyon", overrides=over)
    son, son0 = sc.vehicle("son"), base.vehicle("son")
    assert son.gnss.raw() == {**son0.gnss.raw(), "nlos_prob": 0.3}  # the file's other keys stay
    assert son.baro.bias_sigma_m == 0.05 and son.baro.noise_m == son0.baro.noise_m
    assert sc.link.latency_s == 0.3 and sc.link.drop_prob == base.link.drop_prob
    assert sc.vehicle("father").gnss.raw() == base.vehicle("father").gnss.raw()
    doc = next(v for v in sc.document["vehicles"] if v["name"] == "son")
    assert doc["gnss"]["nlos_prob"] == 0.3 and sc.document["link"]["latency_s"] == 0.3
    assert "nlos_prob" not in next(v for v in base.document["vehicles"] if v["name"] == "son")["gnss"]


@pytest.mark.parametrize(("over", "pattern"), [
    ({"vehicles": {"nobody": {"gnss": {}}}}, r"canyon.yaml: overrides: vehicles.nobody: no such vehicle .*son, father"),
    ({"vehicles": {"son": {"motion": {"speed": 1}}}}, r"overrides: vehicles.son.motion: not a section .*gnss"),
    ({"vehicles": {"son": {"gnss": 0.3}}}, r"overrides: vehicles.son.gnss: expected a mapping"),
    ({"weather": {}}, r"overrides: expected the sections 'link' and/or 'vehicles', got \['weather'\]"),
    ({"vehicles": {"son": {"baro": {"bias": 1.0}}}},
     r"canyon.yaml:\d+: vehicles\[0\].baro.bias: unknown key .*\(with the overrides son.baro.bias=1.0\)"),
    ({"vehicles": {"son": {"imu": {"rate_hz": -1.0}}}}, r"vehicles\[0\].imu.rate_hz: .*with the overrides"),
    ({"vehicles": {"father": {"mag": {"disturbance_sigma_deg": 1.0}}}},
     r"overrides: vehicles.father.mag: the vehicle has no mag0 \(sensors: imu0, gnss0\)"),
], ids=["vehicle", "section", "not a mapping", "top section", "unknown key", "bad value", "sensor not carried"])
def test_bad_overrides_name_what_is_wrong(over, pattern):
    with pytest.raises(ConfigError, match=pattern):
        load_scenario("canyon", overrides=over)


def test_set_options_become_overrides():
    from coopnav.sim.scenario import parse_set_options

    assert parse_set_options(["son.gnss.nlos_prob=0.3", "link.drop_prob=0.3", "son.gnss.mask=canyon",
                              "son.imu.gyro_bias_sigma=[0, 0]"]) == {
        "vehicles": {"son": {"gnss": {"nlos_prob": 0.3, "mask": "canyon"}, "imu": {"gyro_bias_sigma": [0, 0]}}},
        "link": {"drop_prob": 0.3}}
    assert parse_set_options([]) == {}
    # YAML 1.1 would leave 1e-3 a string
    assert parse_set_options(["link.drop_prob=1e-1"]) == {"link": {"drop_prob": 0.1}}
    for bad in ("son.gnss=1", "nlos_prob=0.3", "a.b.c.d=1", "son.gnss.nlos_prob", "son..x=1", "son.gnss.k=[1"):
        with pytest.raises(ConfigError, match="--set"):
            parse_set_options([bad])
    for empty in ("son.gnss.mask=", "son.gnss.mask=null", "son.gnss.mask=~"):
        with pytest.raises(ConfigError, match="no value"):
            parse_set_options([empty])
    with pytest.raises(TypeError, match="list of KEY=VALUE"):
        parse_set_options("son.gnss.nlos_prob=0.3")


def test_a_scenario_file_path_loads(tmp_path):
    p = tmp_path / "mine.yaml"
    p.write_text(FT1.replace("name: ft1", "name: mine"), encoding="utf-8")
    sc = _parse(p)
    assert sc.name == "mine" and sc.source == str(p)


# ------------------------------------------------------------------------------ bad values
def _line_of(text: str, anchor: str) -> int:
    for i, line in enumerate(text.splitlines(), 1):
        if anchor in line:
            return i
    raise AssertionError(f"anchor {anchor!r} not in the scenario")


#: (id, old text, new text, key path named in the error, anchor whose line the error names)
BAD = [
    ("unknown top-level key", "seed: 1001", "seed: 1001\nsede: 3", "sede", "sede: 3"),
    ("unknown vehicle key", "    role: chief", "    role: chief\n    rol: x", "vehicles[0].rol", "rol: x"),
    ("unknown camera key", "      jitter_s: 0.0005", "      jiter_s: 0.0005", "vehicles[0].camera.jiter_s", "jiter_s"),
    ("unknown imu key", "imu: {rate_hz: 100,", "imu: {rate_hz: 100, gyro_noise: 1,", "vehicles[0].imu.gyro_noise",
     "gyro_noise"),
    ("unknown motion key", "      wander_knot_s: 30.0", "      wander_knt_s: 30.0", "vehicles[0].motion.wander_knt_s",
     "wander_knt_s"),
    ("unknown yaw key", "        wander_knot_s: 1.2", "        wander_knot: 1.2", "vehicles[0].motion.yaw.wander_knot",
     "wander_knot: 1.2"),
    ("missing required key", "      intrinsics: [1000.0, 1000.0, 375.5, 239.5]\n", "",
     "vehicles[0].camera.intrinsics", "    camera:"),
    ("missing required section", "    motion:\n      type: free\n", "    motien:\n      type: free\n",
     "vehicles[0].motien", "motien:"),
    ("wrong type (string for number)", "      rate_hz: 1.0", "      rate_hz: fast", "vehicles[0].camera.rate_hz",
     "rate_hz: fast"),
    ("wrong type (float for int)", "seed: 1001", "seed: 1.5", "seed", "seed: 1.5"),
    ("wrong type (string for list)", "      mount_rpy_deg: [0.0, 0.0, 0.0]", "      mount_rpy_deg: level",
     "vehicles[0].camera.mount_rpy_deg", "mount_rpy_deg: level"),
    ("wrong list length", "      mount_rpy_deg: [0.0, 0.0, 0.0]", "      mount_rpy_deg: [0.0, 0.0]",
     "vehicles[0].camera.mount_rpy_deg", "mount_rpy_deg: [0.0, 0.0]"),
    ("out of range camera rate", "      rate_hz: 1.0", "      rate_hz: 0", "vehicles[0].camera.rate_hz", "rate_hz: 0"),
    ("out of range imu rate", "imu: {rate_hz: 100,", "imu: {rate_hz: 5,", "vehicles[0].imu.rate_hz", "rate_hz: 5,"),
    ("out of range drop probability", "drop_prob: 0.0", "drop_prob: 1.5", "link.drop_prob", "drop_prob: 1.5"),
    ("out of range latitude", "lat_deg: 40.8520", "lat_deg: 140.8520", "origin.lat_deg", "lat_deg: 140"),
    ("negative seed", "seed: 1001", "seed: -4", "seed", "seed: -4"),
    ("negative duration", "duration_s: 398.5", "duration_s: -398.5", "duration_s", "duration_s: -398.5"),
    ("target naming no vehicle", "targets: [deputy1]", "targets: [deputy9]", "vehicles[0].targets", "deputy9"),
    ("target naming itself", "targets: [deputy1]", "targets: [chief]", "vehicles[0].targets", "targets: [chief]"),
    ("tracking yaw of no vehicle", "        target: deputy1", "        target: deputy7",
     "vehicles[0].motion.yaw.target", "target: deputy7"),
    ("relative motion to itself", "      to: chief", "      to: deputy1", "vehicles[1].motion.to", "to: deputy1"),
    ("relative motion to no vehicle", "      to: chief", "      to: nobody", "vehicles[1].motion.to", "to: nobody"),
    ("duplicate vehicle names", "  - name: deputy1", "  - name: chief", "vehicles[1].name", "  - name: chief\n"),
    ("unknown sensor", "[imu0, gnss0]", "[imu0, gnss7]", "vehicles[1].sensors", "gnss7"),
    ("unknown role", "role: deputy", "role: wingman", "vehicles[1].role", "wingman"),
    ("unknown choice", "type: relative", "type: orbit", "vehicles[1].motion.type", "type: orbit"),
    ("too many turns", "count: 6,", "count: 70,", "vehicles[0].motion.yaw.turns.count", "count: 70"),
]


@pytest.mark.parametrize("case", BAD, ids=[c[0] for c in BAD])
def test_bad_scenario_names_file_line_and_key(case, tmp_path):
    _, old, new, key, anchor = case
    assert old in FT1
    text = FT1.replace(old, new, 1)
    p = tmp_path / "bad.yaml"
    p.write_text(text, encoding="utf-8")
    # the duplicate-name anchor is the second "- name: chief" line
    line = [i for i, ln in enumerate(text.splitlines(), 1) if ln == anchor.strip("\n")][-1] if anchor.endswith(
        "\n"
    ) else _line_of(text, anchor)
    with pytest.raises(ValueError) as info:
        _parse(p)
    msg = str(info.value)
    assert isinstance(info.value, ConfigError)
    assert msg.startswith(f"{p}:{line}: {key}:"), msg


def test_missing_top_level_key_and_invalid_yaml(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text(FT1.replace("name: ft1\n", ""), encoding="utf-8")
    with pytest.raises(ValueError, match=rf"^{re.escape(str(p))}:1: name: required key is missing"):
        load_scenario(p)
    text = FT1.replace("seed: 1001", "seed: [1001")
    p.write_text(text, encoding="utf-8")
    with pytest.raises(ValueError, match=rf"^{re.escape(str(p))}:\d+: invalid YAML"):
        load_scenario(p)
    p.write_text("- just\n- a list\n", encoding="utf-8")
    with pytest.raises(ValueError, match=re.escape(str(p))):
        load_scenario(p)
    with pytest.raises(ValueError, match="missing.yaml.*neither a preset"):
        load_scenario(tmp_path / "missing.yaml")


def test_missing_origin_key_is_reported_once(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text(FT1.replace("lat_deg: 40.8520, ", ""), encoding="utf-8")
    with pytest.raises(ValueError) as info:
        load_scenario(p)
    assert str(info.value).count(str(p)) == 1, str(info.value)
