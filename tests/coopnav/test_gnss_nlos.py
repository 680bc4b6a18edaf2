"""Non-line-of-sight reception in the canyon (``ReceiverErrorParams.nlos_prob``): satellites the
walls hide, tracked through a reflection off the opposite wall with a longer path."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coopnav.io import Flight
from coopnav.sim.gnss.masks import CanyonMask
from coopnav.sim.gnss.observables import ReceiverErrorParams
from coopnav.sim.simulate import simulate_flight

SEED, DURATION = 8671, 120.0


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("nlos")
    out = {}
    for tag, gnss in (("direct", {}), ("nlos", {"nlos_prob": 0.3})):
        d = tmp / tag
        simulate_flight("canyon", d, seed=SEED, duration_s=DURATION, images=False, progress=False, overwrite=True,
                        overrides={"vehicles": {"son": {"gnss": gnss}}} if gnss else None)
        out[tag] = Flight.open(d)
    return out


def _rows(fl):
    raw = fl.table("son", "gnss0/raw")
    return {(int(t), str(s)): i for i, (t, s) in enumerate(zip(raw["t_ns"], raw["sv_id"]))}, raw


def test_reflected_satellites_are_hidden_ones_with_a_longer_path(pair):
    d_rows, d_raw = _rows(pair["direct"])
    n_rows, n_raw = _rows(pair["nlos"])
    assert set(d_rows) <= set(n_rows)  # every direct row is still there ...
    extra = sorted(set(n_rows) - set(d_rows))
    assert extra  # ... plus the reflected ones
    gt = pair["nlos"].table("son", "groundtruth")
    mask = CanyonMask(20.0, 53.0, 0.0)
    for key in extra[:: max(1, len(extra) // 50)]:
        i = n_rows[key]
        k = int(np.searchsorted(gt["t_ns"], key[0]))
        p = np.array([gt["p_x"][k], gt["p_y"][k], gt["p_z"][k] - 0.1])
        assert not mask.visible(np.array([n_raw["elevation"][i]]), np.array([n_raw["azimuth"][i]]), p)[0]
    # the direct rows' errors are those of the flight without reflections (a child generator)
    common = [(d_rows[k], n_rows[k]) for k in d_rows]
    a, b = np.array(common).T
    np.testing.assert_array_equal(d_raw["pseudorange"][a], n_raw["pseudorange"][b])
    # the sky view says tracked for the reflected ones too
    sky = pair["nlos"].table("son", "gnss0/sky")
    tracked = {(int(t), str(s)) for t, s, f in zip(sky["t_ns"], sky["sv_id"], sky["tracked"]) if f == 1}
    assert tracked == set(n_rows)


def test_share_of_hidden_time_tracked_and_the_excess_path(pair, tmp_path):
    sky_d = pair["direct"].table("son", "gnss0/sky")
    sky_n = pair["nlos"].table("son", "gnss0/sky")
    hidden = np.asarray(sky_d["tracked"]) == 0
    share = float(np.mean(np.asarray(sky_n["tracked"])[hidden] == 1))
    # a two-state chain of 20-s episodes over 120 s: loose bounds around 0.3
    assert 0.15 < share < 0.45
    d_rows, d_raw = _rows(pair["direct"])
    n_rows, n_raw = _rows(pair["nlos"])
    extra = [n_rows[k] for k in set(n_rows) - set(d_rows)]
    cn0 = np.asarray(n_raw["cn0"])[extra]
    assert np.median(cn0) < np.median(np.asarray(d_raw["cn0"])) - 4.0  # reflected: weaker
    # the receiver's own fix stays plausible or is withheld (the solver refuses wild epochs)
    fix = pair["nlos"].table("son", "gnss0/fix")
    assert np.all((np.asarray(fix["h"]) > -1000.0) & (np.asarray(fix["h"]) < 20000.0))
    assert all(np.all(np.abs(np.asarray(fix[k])) < 300.0) for k in ("v_n", "v_e", "v_d"))
    with pytest.raises(ValueError, match="nlos_prob"):
        ReceiverErrorParams(nlos_prob=1.0)
    with pytest.raises(ValueError, match="nlos_episode_s"):
        ReceiverErrorParams(nlos_episode_s=0.0)


def test_the_son_filter_and_shadow_matching_run_on_reflections(pair):
    from coopnav.estimation.son import SonConfig, run_son

    on = run_son(pair["nlos"], SonConfig.from_name("ins+los+pr2", los_source="truth"))
    assert on.summary["shadow_used"] > 0 and math.isfinite(on.summary["pos_rmse_m"])
    assert on.summary["pos_max_m"] < 200.0


def test_map_aided_weighting_runs_and_is_wired(pair):
    from coopnav.estimation.son import SonConfig, run_son, son_inputs
    from filters.models.shadow import MappedPseudorange

    cfg = SonConfig.from_name("ins+los+pr2", los_source="truth", shadow_nlos_sigma_m=15.0)
    d = son_inputs(pair["nlos"], cfg)
    mapped = [m for m in d.meas if isinstance(m, MappedPseudorange)]
    # every pseudorange from the start on is wrapped (the ones before the start cannot be applied)
    assert mapped and len(mapped) == sum(m.t >= d.t0 - 1e-9 for m in d.prb.measurements)
    r = run_son(pair["nlos"], cfg)
    assert r.summary["pr_used"] > 0 and math.isfinite(r.summary["pos_rmse_m"])
    off = son_inputs(pair["nlos"], SonConfig.from_name("ins+los+pr2", los_source="truth"))
    assert not any(isinstance(m, MappedPseudorange) for m in off.meas)
    with pytest.raises(ValueError, match="nlos_sigma_m"):
        SonConfig.from_name("ins+los+pr2", shadow_nlos_sigma_m=-1.0)


def test_cn0_test_finds_the_reflections_and_nothing_else(pair):
    from coopnav.estimation.son import PrConfig, reflected_signals

    d_rows, _ = _rows(pair["direct"])
    n_rows, n_raw = _rows(pair["nlos"])
    sensor = pair["nlos"].sensor_yaml("son", "gnss0")
    flags, status = reflected_signals(n_raw, sensor, PrConfig(), "son/gnss0/sensor.yaml")
    assert status == "on"
    reflected = np.array([k not in d_rows for k in n_rows], dtype=bool)  # rows in raw order
    order = np.argsort([n_rows[k] for k in n_rows])
    reflected = reflected[order]
    assert reflected.sum() > 20
    # the simulator's reflections lose 8 dB on top of the 6 dB of a hidden ray's edge loss; a
    # direct signal loses at most 6 dB (1 dB of fluctuation): 10 dB separates them
    assert np.array_equal(flags, reflected)
    off, status_off = reflected_signals(n_raw, sensor, PrConfig(nlos_cn0_db=0.0), "x")
    assert status_off == "off" and not off.any()
    no_profile = {k: v for k, v in sensor.items() if not k.startswith("cn0_")}
    assert reflected_signals(n_raw, no_profile, PrConfig(), "x")[1] == "no C/N0 profile"
    bad = dict(sensor, cn0_horizon_dbhz=60.0)
    with pytest.raises(ValueError, match=r"son/gnss0/sensor.yaml: field 'cn0_horizon_dbhz'"):
        reflected_signals(n_raw, bad, PrConfig(), "son/gnss0/sensor.yaml")
    with pytest.raises(ValueError, match="nlos_cn0_db"):
        PrConfig(nlos_cn0_db=-1.0)


def test_with_the_cn0_test_the_son_runs_as_without_reflections(pair):
    """The reflected signals excluded (and their satellites counted as hidden by shadow
    matching), what is left of a flight with reflections is the flight without them: the same
    filter output; without the test the reflections cost accuracy and consistency."""
    from coopnav.estimation.son import SonConfig, run_son

    cfg = SonConfig.from_name("ins+los+pr2", los_source="truth", init_mode="father")
    direct = run_son(pair["direct"], cfg).summary
    on = run_son(pair["nlos"], cfg).summary
    assert on["pr_cn0_test"] == "on" and on["pr_nlos_excluded"] > 20
    assert direct["pr_nlos_excluded"] == 0
    assert on["pr_used"] == direct["pr_used"] and on["shadow_used"] == direct["shadow_used"]
    # (the satellite clock rates differ in the last digits: np.gradient sees more epochs)
    assert on["pos_rmse_m"] == pytest.approx(direct["pos_rmse_m"], rel=1e-3)
    off = run_son(pair["nlos"], cfg.replace_flat(pr_nlos_cn0_db=0.0)).summary
    assert off["pr_cn0_test"] == "off" and off["pr_nlos_excluded"] == 0
    assert off["pos_rmse_m"] > 1.3 * on["pos_rmse_m"]


def test_fixes_made_of_reflections_are_not_used(pair):
    """The receiver's own fix is made of the reflected ranges too: a fix of an epoch where the
    C/N0 test takes a signal for a reflection starts nothing and is not a measurement."""
    from coopnav.estimation.son import PrConfig, SonConfig, reflected_signals, son_inputs

    fl = pair["nlos"]
    raw = fl.table("son", "gnss0/raw")
    flags, _ = reflected_signals(raw, fl.sensor_yaml("son", "gnss0"), PrConfig(), "x")
    bad = set(np.asarray(raw["t_ns"], dtype=np.int64)[flags].tolist())
    every = son_inputs(fl, SonConfig.from_name("ins+los+pr2", los_source="truth", use_fix=True, pr_nlos_cn0_db=0.0))
    d = son_inputs(fl, SonConfig.from_name("ins+los+pr2", los_source="truth", use_fix=True))
    assert every.fixes_reflected == 0 and d.fixes_reflected > 0
    assert d.fixes.t_ns.size + d.fixes_reflected == every.fixes.t_ns.size
    assert not bad & set(d.fixes.t_ns.tolist()) and bad & set(every.fixes.t_ns.tolist())
    # the fixes the filter is given (--use-fix) are the clean ones: without the test it gets the
    # reflected ones too (with reflections on 30 % of the hidden satellites that is nearly all)
    from filters.measurements import GnssPosition

    def used(x):
        return {round(m.t * 1e9) for m in x.meas if isinstance(m, GnssPosition)}

    assert used(every) & bad
    assert not used(d) & bad and used(d) <= {round(t * 1e9) for t in d.fixes.t}


def test_fixes_stamped_a_few_ms_off_their_raw_epoch_are_still_matched(pair):
    """A converted log stamps the fix and the raw epoch from different messages: the fix of an
    epoch with a reflection is dropped when it is within half a raw period of it."""
    from dataclasses import replace

    from coopnav.estimation.son import PrConfig, SonConfig, _fixes_without_reflections, son_inputs

    fl = pair["nlos"]
    every = son_inputs(fl, SonConfig.from_name("ins+los+pr2", los_source="truth", pr_nlos_cn0_db=0.0)).fixes
    _, exact = _fixes_without_reflections(fl, "son", every, PrConfig())
    assert exact > 0
    for shift_ns in (-3_000_000, 3_000_000, 400_000_000):
        moved = replace(every, t_ns=every.t_ns + shift_ns)
        kept, dropped = _fixes_without_reflections(fl, "son", moved, PrConfig())
        assert dropped == exact and kept.t_ns.size == every.t_ns.size - exact
    far = replace(every, t_ns=every.t_ns + 10_000_000_000 * 1000)  # nowhere near any raw epoch
    assert _fixes_without_reflections(fl, "son", far, PrConfig())[1] == 0


@pytest.mark.parametrize("given", ["cn0_zenith_dbhz", "cn0_horizon_dbhz"])
def test_half_a_cn0_profile_is_an_error_naming_the_missing_field(pair, given):
    from coopnav.estimation.son import PrConfig, reflected_signals

    raw = pair["nlos"].table("son", "gnss0/raw")
    other = ({"cn0_zenith_dbhz", "cn0_horizon_dbhz"} - {given}).pop()
    with pytest.raises(ValueError, match=f"son/gnss0/sensor.yaml: field '{other}': missing"):
        reflected_signals(raw, {given: 45.0}, PrConfig(), "son/gnss0/sensor.yaml")
