"""Shadow matching in the son filter: the simulator's sky view and city model, the epochs the
builder makes of them, and what the filter does with them (docs/son.md, "Shadow matching")."""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest

from coopnav.estimation.son import PrConfig, ShadowConfig, SonConfig, build_pseudoranges, build_shadow, run_son
from coopnav.io import Flight
from coopnav.io.yamlio import write_yaml
from coopnav.sim.gnss.masks import CanyonMask
from filters.models.shadow import cross_track_offset, likelihood

SEED = 8655  # none of the tuning or acceptance seeds
DURATION = 60.0


@pytest.fixture(scope="module")
def canyon(sim_flight):
    return sim_flight("canyon", SEED, duration_s=DURATION)


@pytest.fixture(scope="module")
def fl(canyon):
    return Flight.open(canyon)


def test_sky_view_lists_every_satellite_above_the_cutoff_with_its_tracking(fl):
    sky = fl.table("son", "gnss0/sky")
    raw = fl.table("son", "gnss0/raw")
    tracked = {(int(t), str(s)) for t, s in zip(raw["t_ns"], raw["sv_id"])}
    rows = {(int(t), str(s)): int(k) for t, s, k in zip(sky["t_ns"], sky["sv_id"], sky["tracked"])}
    assert tracked <= set(rows)  # every raw row is a tracked sky row ...
    assert {k for k, v in rows.items() if v == 1} == tracked  # ... and only those
    assert np.all(np.asarray(sky["elevation"]) > math.radians(10.0) - 1e-9)
    # the father, above the walls, tracks everything in its sky
    assert np.all(np.asarray(fl.table("father", "gnss0/sky")["tracked"]) == 1)


def test_city_map_is_the_canyon_within_its_stated_accuracy(fl):
    st = fl.city_map()["streets"][0]
    assert abs(st["width_m"] - 20.0) < 4 * math.sqrt(2) * st["sigma_wall_m"]
    assert abs(st["wall_height_m"] - 53.0) < 4 * st["sigma_height_m"]
    assert abs(st["center_ne"][1]) < 4 * st["sigma_wall_m"] and st["center_ne"][0] == 0.0


def test_the_pattern_agrees_with_the_true_position(fl):
    cfg = PrConfig(max_pr=2)
    prb = build_pseudoranges(fl, "son", cfg, bias_states=True)
    sb = build_shadow(fl, "son", ShadowConfig(), prb)
    assert sb.status == "used" and len(sb.measurements) >= DURATION - 1
    gt = fl.table("son", "groundtruth")
    t = np.asarray(gt["t_ns"]) * 1e-9
    p = np.column_stack([gt["p_x"], gt["p_y"], gt["p_z"]])
    ratio = []
    for m in sb.measurements:
        # tracked = used by the filter, at most K of them
        assert m.visible.sum() <= 2
        pn = p[min(np.searchsorted(t, m.t), t.size - 1)]
        s = np.linspace(-14.0, 14.0, 561)
        A = -m.wall_top_d_m + pn[2]
        L = likelihood(m, s, A, 0.0)
        ratio.append(float(np.interp(cross_track_offset(pn, m), s, L)) / L.max())
    ratio = np.array(ratio)
    # the truth is where the pattern says it is (up to the map's and the edge's blur)
    assert np.mean(ratio > 0.1) >= 0.95 and np.median(ratio) > 0.5
    # and the patterns are those of the simulator's mask at the truth
    mask = CanyonMask(20.0, 53.0, 0.0)
    m = sb.measurements[len(sb.measurements) // 2]
    pn = p[np.searchsorted(t, m.t)]
    np.testing.assert_array_equal(mask.visible(m.elevation, m.azimuth, pn + [0, 0, -0.1]), m.visible)


def test_son_filter_uses_it_and_runs_without_it(canyon, tmp_path):
    on = run_son(canyon, SonConfig.from_name("ins+los+pr2", los_source="truth"))
    assert on.summary["shadow"] == "used" and on.summary["shadow_epochs"] >= DURATION - 1
    assert 0 < on.summary["shadow_used"] <= on.summary["shadow_epochs"]
    off = run_son(canyon, SonConfig.from_name("ins+los+pr2", los_source="truth", shadow_enabled=False))
    assert off.summary["shadow"] == "off" and off.summary["shadow_used"] == 0
    assert on.summary["pos_max_m"] < 60.0
    # a flight without the city model runs without shadow matching, and says so
    bare = tmp_path / "bare"
    shutil.copytree(canyon, bare)
    (bare / "map.yaml").unlink()
    r = run_son(bare, SonConfig.from_name("ins+los+pr2", los_source="truth"))
    assert r.summary["shadow"] == "no map" and r.summary["shadow_used"] == 0
    # nor without the sky view
    nosky = tmp_path / "nosky"
    shutil.copytree(canyon, nosky)
    (nosky / "son" / "gnss0" / "sky.csv").unlink()
    r = run_son(nosky, SonConfig.from_name("ins+los+pr2", los_source="truth"))
    assert r.summary["shadow"] == "no sky" and r.summary["shadow_used"] == 0
    # the same flight, the same numbers: without the files it is the filter without shadow matching
    assert r.summary["pos_rmse_m"] == pytest.approx(off.summary["pos_rmse_m"], rel=1e-12)


def test_bad_city_map_names_the_file_and_field(canyon, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(canyon, bad)
    doc = Flight.open(canyon).city_map()
    street = dict(doc["streets"][0])
    write_yaml(bad / "map.yaml", "city_map", {"streets": [street, {**street, "name": "second"}]}, name="map.yaml")
    fl2 = Flight.open(bad)
    prb = build_pseudoranges(fl2, "son", PrConfig(max_pr=2), bias_states=True)
    with pytest.raises(ValueError, match=r"map\.yaml: field 'streets'"):
        build_shadow(fl2, "son", ShadowConfig(), prb)
    (bad / "map.yaml").write_text("streets:\n- name: x\n  axis_azimuth_deg: 0.0\n  center_ne: [0.0, 0.0]\n"
                                  "  width_m: -3.0\n  wall_height_m: 50.0\n  ground_d_m: 0.0\n"
                                  "  sigma_wall_m: 0.5\n  sigma_height_m: 1.0\n")
    with pytest.raises(Exception, match=r"map\.yaml.*width_m"):
        Flight.open(bad).city_map()


def test_bad_sky_row_names_file_line_and_field(canyon, tmp_path):
    bad = tmp_path / "badsky"
    shutil.copytree(canyon, bad)
    p = bad / "son" / "gnss0" / "sky.csv"
    lines = p.read_text().splitlines()
    f = lines[3].split(",")
    f[4] = "2"  # tracked must be 0 or 1
    lines[3] = ",".join(f)
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"son/gnss0/sky\.csv:4: field 'tracked'"):
        Flight.open(bad).table("son", "gnss0/sky")


def test_validate_checks_the_city_model(canyon, tmp_path):
    from coopnav.io.validate import validate_flight

    assert validate_flight(canyon) == []
    bad = tmp_path / "badmap"
    shutil.copytree(canyon, bad)
    text = (bad / "map.yaml").read_text()
    (bad / "map.yaml").write_text(text.replace("sigma_wall_m: 0.5", "sigma_wall_m: -0.5"))
    errs = validate_flight(bad)
    assert len(errs) == 1 and errs[0].file == "map.yaml" and errs[0].field.endswith("sigma_wall_m")


def test_a_son_without_any_fix_takes_its_hints_from_its_own_filter(fl):
    # the son in the canyon never has a fix (≤ 3 satellites): the vision front-end's relative
    # position comes from the son's own filter without the camera (ins+prall), as in flight
    from coopnav.pipeline.track import broadcast_relative_position, own_navigation

    assert fl.table("son", "gnss0/fix")["t_ns"].size == 0
    own = own_navigation(fl, "son")
    assert own[3] == "son_filter" and own[0].size > 100
    t_ns = np.asarray(fl.table("son", "cam0")["t_ns"])
    rho, _ = broadcast_relative_position(fl, "son", "father", t_ns, own=own)
    ok = np.all(np.isfinite(rho), axis=1)
    assert ok.mean() > 0.9
    # against the true relative position at the frames (antennas ~ body origins here)
    gs, gf = fl.table("son", "groundtruth"), fl.table("father", "groundtruth")
    p = {v: np.column_stack([np.interp(t_ns, g["t_ns"], g[k]) for k in ("p_x", "p_y", "p_z")])
         for v, g in (("son", gs), ("father", gf))}
    err = np.linalg.norm(rho[ok] - (p["father"] - p["son"])[ok], axis=1)
    assert np.median(err) < 8.0  # a few metres at 80-130 m: well inside the detection stripe


def test_the_filter_attitude_and_the_hints_of_a_son_come_from_one_filter_run(fl, monkeypatch):
    # --attitude filter on a son without fixes: the attitude hint and the own position for the
    # relative-position hint are read from the same 50-Hz ins+prall run, not from two runs
    import coopnav.estimation.son as son_mod
    from coopnav.pipeline.track import broadcast_relative_position, load_inputs, own_navigation

    calls = []
    real = son_mod.run_son

    def counting(flight, config, *a, **k):
        calls.append(config.output_rate_hz)
        return real(flight, config, *a, **k)

    monkeypatch.setattr(son_mod, "run_son", counting)
    inputs = load_inputs(fl.root, tracker="son", attitude="filter")
    assert inputs.attitude == "son_filter" and calls == [50.0]
    # the 50-Hz own position gives the hints of the 10-Hz one to within centimetres
    rho_10, _ = broadcast_relative_position(fl, "son", "father", inputs.t_ns,
                                            own=own_navigation(fl, "son"))
    assert calls == [50.0, 10.0]
    ok = np.all(np.isfinite(rho_10), axis=1)
    assert ok.mean() > 0.9
    np.testing.assert_array_equal(ok, np.all(np.isfinite(inputs.rho_n["father"]), axis=1))
    d = np.linalg.norm(inputs.rho_n["father"][ok] - rho_10[ok], axis=1)
    assert d.max() < 0.1  # 3.5 cm at most on this flight
