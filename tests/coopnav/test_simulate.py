"""Whole simulated flights, read back from their files with ``coopnav.io.Flight``: GNSS fix,
DGPS/CDGPS and canyon visibility figures, camera labels, several deputies, determinism."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from coopnav.geodesy import C_en_at, geodetic_to_ned, ned_to_geodetic
from coopnav.io import Flight, validate_flight
from coopnav.sim.simulate import simulate_flight
from filters import so3

OPEN_SKY = ("ft1_dir", "ft2_dir", "ft3_dir", "ft1_2dep_dir")


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def _truth_at(fl: Flight, vehicle: str, t_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """True body position (N, 3) and C_nb (N, 3, 3) at timestamps on the groundtruth grid."""
    gt = fl.table(vehicle, "groundtruth")
    i = np.searchsorted(gt["t_ns"], t_ns)
    assert np.array_equal(gt["t_ns"][np.minimum(i, gt["t_ns"].size - 1)], t_ns), "epoch not on the truth grid"
    p = np.stack([gt["p_x"], gt["p_y"], gt["p_z"]], -1)[i]
    q = np.stack([gt["q_w"], gt["q_x"], gt["q_y"], gt["q_z"]], -1)[i]
    return p, so3.quat_to_dcm(q)


def _antenna_at(fl: Flight, vehicle: str, t_ns: np.ndarray) -> np.ndarray:
    """True GNSS antenna position in the flight's NED (lever arm from gnss0/sensor.yaml)."""
    r_b = np.asarray(fl.sensor_yaml(vehicle, "gnss0")["antenna_lever_arm_b"], float)
    p, C = _truth_at(fl, vehicle, t_ns)
    return p + C @ r_b


def _fix_error(fl: Flight, vehicle: str) -> np.ndarray:
    fix = fl.table(vehicle, "gnss0/fix")
    p_fix = geodetic_to_ned(fix["lat_deg"], fix["lon_deg"], fix["h"], fl.meta.origin)
    return p_fix - _antenna_at(fl, vehicle, fix["t_ns"])


def _gnss_vehicles(fl: Flight) -> list[str]:
    return [v for v in fl.vehicles if "gnss0" in fl.vehicle(v).sensors]


# ------------------------------------------------------------------------------ basic shape
@pytest.mark.parametrize("name", [*OPEN_SKY, "canyon_dir"])
def test_simulated_flights_are_valid_datasets(name, request, open_flight):
    root = request.getfixturevalue(name)
    assert validate_flight(root) == []
    fl = open_flight(root)
    assert not fl.meta.images and fl.meta.generator.name == "coopnav-simulate"
    for v in fl.vehicles:
        imu = fl.table(v, "imu0")
        rate = fl.sensor_yaml(v, "imu0")["rate_hz"]
        assert imu["t_ns"][0] == 0 and imu["t_ns"].size == int(np.floor(fl.meta.duration_s * rate + 1e-9)) + 1


def test_duration_and_camera_rate_overrides(sim_flight, open_flight):
    fl = open_flight(sim_flight("canyon", 78, duration_s=20.0, camera_rate_hz=5.0))
    assert fl.meta.duration_s == 20.0
    assert fl.table("son", "imu0")["t_ns"].size == 2001
    t = fl.frame_times("son")
    assert t.size == int(np.ceil((20.0 - 0.5) * 5.0))
    assert np.median(np.diff(t)) == pytest.approx(0.2e9, abs=5e6)
    assert fl.sensor_yaml("son", "cam0")["rate_hz"] == 5.0
    assert fl.labels("son")["t_ns"].size == t.size


def test_a_shortened_flight_keeps_the_turns_that_fit(sim_flight, open_flight):
    root = sim_flight("ft1", 31, duration_s=60.0)
    fl = open_flight(root)
    assert fl.meta.duration_s == 60.0
    # ft1: six 5.6 s turns ~70 s apart from t = 25 s; in 60 s (15 s end margin) only the first fits
    assert fl.meta.truth["turns"]["chief"] == 1
    from coopnav.flightstats import flight_statistics

    assert flight_statistics(root)["turns"] == 1


# ------------------------------------------------------------------------------ GNSS fixes
def test_single_point_fix_errors_are_plausible_for_every_flight(request, open_flight):
    """Sanity bounds every seed meets: metre-level, slowly varying, never a perfect or wild fix."""
    for name in (*OPEN_SKY, "canyon_dir"):
        fl = open_flight(request.getfixturevalue(name))
        for v in _gnss_vehicles(fl):
            if v == "son":
                continue  # 0-4 satellites: see the canyon tests
            e = _fix_error(fl, v)
            fix = fl.table(v, "gnss0/fix")
            h, d = _rms(np.hypot(e[:, 0], e[:, 1])), _rms(e[:, 2])
            assert 0.2 < h < 8.0 and 0.2 < d < 15.0, (name, v, h, d)
            # the error is dominated by slowly varying atmosphere/orbit errors: 1 s steps are small
            de = np.diff(e, axis=0)
            assert _rms(np.hypot(de[:, 0], de[:, 1])) < 1.0 and _rms(de[:, 2]) < 2.0, (name, v)
            # the receiver reports its accuracy: metre-level sigmas, vertical worse than horizontal
            assert np.all((fix["sigma_n"] > 0.3) & (fix["sigma_n"] < 10.0))
            assert np.median(fix["sigma_d"]) > np.median(fix["sigma_n"])
            assert np.all(fix["num_sv"] >= 6) and np.all(fix["pdop"] < 6.0)


#: independent GNSS draws for the ensemble figures (the GNSS stream depends on the seed only, and
#: ft1/ft2/ft3 start at the same GPS time: different presets with one seed share their sky errors)
ENSEMBLE_SEEDS = tuple(range(100, 124))


@pytest.fixture(scope="module")
def ensemble_fix_errors(sim_flight):
    """Fix errors (N, 3) of the chief and the deputy of 24 short ft1 flights, one per seed."""
    out = []
    for seed in ENSEMBLE_SEEDS:
        fl = Flight.open(sim_flight("ft1", seed, duration_s=90.0))
        out.append(np.concatenate([_fix_error(fl, v) for v in _gnss_vehicles(fl)]))
    return np.concatenate(out)


@pytest.mark.slow
def test_single_point_fix_horizontal_error_of_a_low_cost_receiver(ensemble_fix_errors):
    """Acceptance: horizontal ~1-3 m RMS, over many flights at the presets' start time (the error
    of one flight is mostly one slowly varying bias: 0.9-5 m from seed to seed)."""
    e = ensemble_fix_errors
    h = _rms(np.hypot(e[:, 0], e[:, 1]))
    assert 1.0 <= h <= 3.0, f"horizontal RMS {h:.2f} m"


@pytest.mark.slow
def test_single_point_fix_vertical_error_of_a_low_cost_receiver(ensemble_fix_errors):
    e = ensemble_fix_errors
    d = _rms(e[:, 2])
    assert 2.0 <= d <= 5.0, f"vertical RMS {d:.2f} m (mean {e[:, 2].mean():+.2f} m)"


# ------------------------------------------------------------------------------ relative
def _relative_errors(fl: Flight, base: str, rover: str, carr_soln: int) -> tuple[np.ndarray, np.ndarray, dict]:
    rel = fl.relative(base, rover)
    m = rel["carr_soln"] == carr_soln
    t_ns = rel["t_ns"][m]
    rho = np.stack([rel["rel_pos_n"], rel["rel_pos_e"], rel["rel_pos_d"]], -1)[m]
    pb, pr = _antenna_at(fl, base, t_ns), _antenna_at(fl, rover, t_ns)
    # relative/*.csv is in the NED frame at the base antenna (docs/dataset.md §6)
    lat, lon, _ = ned_to_geodetic(pb, fl.meta.origin)
    R = np.einsum("nji,jk->nik", C_en_at(np.radians(lat), np.radians(lon)), fl.meta.origin.C_en)
    truth = np.einsum("nij,nj->ni", R, pr - pb)
    # over ~100 m near the origin the two NED frames agree to well below a centimetre
    assert np.abs(truth - (pr - pb)).max() < 5e-3
    acc = np.stack([rel["acc_n"], rel["acc_e"], rel["acc_d"]], -1)[m]
    return rho - truth, acc, {k: np.asarray(v)[m] for k, v in rel.items()}


def _pairs(request, open_flight):
    for name in OPEN_SKY:
        fl = open_flight(request.getfixturevalue(name))
        for r in fl.meta.relative:
            yield fl, r.base, r.rover


def test_dgps_relative_position_error(request, open_flight):
    errs, accs = [], []
    for fl, base, rover in _pairs(request, open_flight):
        e, acc, rows = _relative_errors(fl, base, rover, 0)
        n_epochs = fl.table(base, "gnss0/fix")["t_ns"].size
        assert e.shape[0] == n_epochs  # a code solution every epoch
        assert 0.15 < _rms(np.linalg.norm(e, axis=1)) < 1.5  # per flight: sane
        np.testing.assert_allclose(
            rows["rel_pos_length"],
            np.linalg.norm(np.stack([rows["rel_pos_n"], rows["rel_pos_e"], rows["rel_pos_d"]], -1), axis=1),
            atol=2e-4,
        )
        errs.append(e)
        accs.append(acc)
    e, acc = np.concatenate(errs), np.concatenate(accs)
    rms3 = _rms(np.linalg.norm(e, axis=1))
    assert 0.3 <= rms3 <= 1.0, f"DGPS 3-D RMS {rms3:.3f} m"
    ratio = np.sqrt(np.mean(e**2, axis=0) / np.mean(acc**2, axis=0))
    assert np.all((ratio > 0.5) & (ratio < 2.0)), ratio  # the reported accuracy is honest


def test_cdgps_relative_position_error(request, open_flight):
    errs, accs = [], []
    for fl, base, rover in _pairs(request, open_flight):
        e, acc, rows = _relative_errors(fl, base, rover, 2)
        n_epochs = fl.table(base, "gnss0/fix")["t_ns"].size
        assert e.shape[0] >= 0.95 * n_epochs  # fixed ambiguities almost all the time in open sky
        assert 0.005 < _rms(np.linalg.norm(e, axis=1)) < 0.05
        errs.append(e)
        accs.append(acc)
    e, acc = np.concatenate(errs), np.concatenate(accs)
    rms3 = _rms(np.linalg.norm(e, axis=1))
    assert 0.01 <= rms3 <= 0.03, f"CDGPS 3-D RMS {rms3 * 100:.2f} cm"
    ratio = np.sqrt(np.mean(e**2, axis=0) / np.mean(acc**2, axis=0))
    assert np.all((ratio > 0.5) & (ratio < 2.0)), ratio


def test_relative_solutions_come_from_differenced_observables(ft1_dir, open_flight):
    """DGPS = difference of the two receivers' errors minus what they share: the DGPS error is
    much smaller than either fix error, and the common part of the fix errors cancels."""
    fl = open_flight(ft1_dir)
    e_b, e_r = _fix_error(fl, "chief"), _fix_error(fl, "deputy1")
    e_d, _, _ = _relative_errors(fl, "chief", "deputy1", 0)
    assert _rms(e_d) < 0.6 * min(_rms(e_b), _rms(e_r))
    # The two single-point errors are strongly correlated (same sky, ~100 m apart): their
    # difference is far below what independent errors would give (hypot of the two RMS).
    assert _rms(e_r - e_b) < 0.6 * np.hypot(_rms(e_b), _rms(e_r))


# ------------------------------------------------------------------------------ canyon
def _sats_per_epoch(fl: Flight, vehicle: str) -> np.ndarray:
    raw = fl.table(vehicle, "gnss0/raw")
    n_epochs = int(np.floor(fl.meta.duration_s)) + 1  # 1 Hz from t = 0
    epochs = np.arange(n_epochs) * 1_000_000_000
    return np.array([np.count_nonzero(raw["t_ns"] == t) for t in epochs])


def test_canyon_father_has_full_coverage(canyon_dir, open_flight):
    fl = open_flight(canyon_dir)
    n_father = _sats_per_epoch(fl, "father")
    assert n_father.min() >= 6
    assert fl.table("father", "gnss0/fix")["t_ns"].size == n_father.size
    # and the son, deep in the canyon, clearly fewer
    assert _sats_per_epoch(fl, "son").mean() < 0.5 * n_father.mean()


def test_canyon_son_sees_at_most_three_satellites_most_of_the_time(canyon_dir, open_flight):
    n_son = _sats_per_epoch(open_flight(canyon_dir), "son")
    assert np.mean(n_son <= 3) >= 0.70, f"son <= 3 satellites in {np.mean(n_son <= 3):.0%} of epochs"
    assert n_son.max() <= 6


#: a priori seeds of the multi-seed canyon check (the acceptance is "for any seed")
CANYON_SEEDS = tuple(range(300, 312))


@pytest.mark.slow
def test_canyon_son_sees_at_most_three_satellites_for_every_seed(sim_flight):
    frac = {}
    for seed in CANYON_SEEDS:
        fl = Flight.open(sim_flight("canyon", seed))
        frac[seed] = float(np.mean(_sats_per_epoch(fl, "son") <= 3))
        assert _sats_per_epoch(fl, "father").min() >= 6
    assert min(frac.values()) >= 0.70, frac


def test_canyon_son_sees_satellites_only_above_the_walls(canyon_dir, open_flight):
    fl = open_flight(canyon_dir)
    c = fl.meta.truth["canyon"]
    raw = fl.table("son", "gnss0/raw")
    p = _antenna_at(fl, "son", raw["t_ns"])
    off = raw["azimuth"] - np.radians(c["axis_azimuth_deg"])
    axis = np.radians(c["axis_azimuth_deg"])
    s = -p[:, 0] * np.sin(axis) + p[:, 1] * np.cos(axis)  # cross-track offset, + to the right
    d_side = np.where(np.sin(off) > 0, c["width_m"] / 2 - s, c["width_m"] / 2 + s)
    h = -p[:, 2]  # the NED origin is on the canyon floor
    assert np.all(h < c["wall_height_m"]) and np.all(d_side > 0)
    blocked = np.arctan2((c["wall_height_m"] - h) * np.abs(np.sin(off)), d_side)
    assert np.all(raw["elevation"] >= np.maximum(blocked, np.radians(10.0)) - 1e-3)
    # satellites straight across the street are only seen high up
    across = np.abs(np.sin(off)) > 0.9
    assert np.all(raw["elevation"][across] > np.radians(60.0))


def test_canyon_link_carries_the_father_position(canyon_dir, open_flight):
    fl = open_flight(canyon_dir)
    link, fix = fl.link("father", "son"), fl.table("father", "gnss0/fix")
    i = np.searchsorted(fix["t_ns"], link["valid_t_ns"])
    np.testing.assert_array_equal(link["lat_deg"], fix["lat_deg"][i])
    np.testing.assert_array_equal(link["h"], fix["h"][i])
    # father 50-150 m from the son, above the walls
    t = link["valid_t_ns"]
    d = np.linalg.norm(_antenna_at(fl, "father", t) - _antenna_at(fl, "son", t), axis=1)
    assert d.min() > 40.0 and d.max() < 160.0
    assert np.all(-_antenna_at(fl, "father", t)[:, 2] > fl.meta.truth["canyon"]["wall_height_m"])


# ------------------------------------------------------------------------------ camera labels
@pytest.mark.parametrize("name", ["ft1_dir", "ft1_2dep_dir", "canyon_dir"])
def test_labels_are_the_projection_of_the_true_geometry(name, request, open_flight):
    """label (u, v) = camera(C_cb_true C_bn (p_target - p_camera)) at the true exposure time."""
    fl = open_flight(request.getfixturevalue(name))
    tracker = next(v for v in fl.vehicles if fl.vehicle(v).targets)
    cam = fl.camera(tracker)
    C_bc = np.asarray(fl.groundtruth_camera(tracker)["T_BS_true"])[:3, :3]
    gt_cam = fl.table(tracker, "groundtruth/cam0")
    lab = fl.labels(tracker)
    t_true = gt_cam["t_true_ns"][np.searchsorted(gt_cam["t_ns"], lab["t_ns"])]
    p_c, C_nb = _truth_at(fl, tracker, t_true)
    for tgt in fl.vehicle(tracker).targets:
        sel = np.asarray(lab["target"]) == tgt
        p_t, _ = _truth_at(fl, tgt, t_true[sel])
        d_n = p_t - p_c[sel]
        d_c = np.einsum("ji,nkj,nk->ni", C_bc, C_nb[sel], d_n)  # C_cb C_bn d_n
        np.testing.assert_allclose(lab["range"][sel], np.linalg.norm(d_n, axis=1), atol=2e-4)
        front = d_c[:, 2] > 0.1
        uv = np.full((sel.sum(), 2), np.nan)
        uv[front] = cam.project(d_c[front])
        inside = front & np.all(np.isfinite(uv), axis=1)
        inside[inside] = cam.in_image(uv[inside])
        in_fov = lab["in_fov"][sel].astype(bool)
        np.testing.assert_array_equal(in_fov, inside)
        lab_uv = np.stack([lab["u"][sel], lab["v"][sel]], -1)
        np.testing.assert_allclose(lab_uv[in_fov], uv[in_fov], atol=1e-3)
        assert np.all(np.isnan(lab_uv[~in_fov]))
        assert in_fov.mean() > 0.8


def test_two_deputies_are_both_in_the_camera_fov_most_of_the_time(ft1_2dep_dir, open_flight):
    fl = open_flight(ft1_2dep_dir)
    assert fl.vehicle("chief").targets == ("deputy1", "deputy2")
    lab = fl.labels("chief")
    tgt = np.asarray(lab["target"])
    t1, t2 = lab["t_ns"][tgt == "deputy1"], lab["t_ns"][tgt == "deputy2"]
    assert np.array_equal(t1, t2) and np.array_equal(t1, fl.frame_times("chief"))
    f1, f2 = lab["in_fov"][tgt == "deputy1"].astype(bool), lab["in_fov"][tgt == "deputy2"].astype(bool)
    assert np.mean(f1 & f2) >= 0.8, f"both deputies in view in {np.mean(f1 & f2):.0%} of frames"
    # at clearly different azimuths (~24 deg apart): the pair constrains all three attitude axes
    gt_cam = fl.table("chief", "groundtruth/cam0")
    t_true = gt_cam["t_true_ns"][np.searchsorted(gt_cam["t_ns"], t1)]
    p_c, _ = _truth_at(fl, "chief", t_true)
    rho = [_truth_at(fl, d, t_true)[0] - p_c for d in ("deputy1", "deputy2")]
    b = [np.arctan2(r[:, 1], r[:, 0]) for r in rho]
    sep = np.degrees(np.abs(np.angle(np.exp(1j * (b[1] - b[0])))))
    assert np.median(sep) == pytest.approx(24.0, abs=5.0)
    du = np.abs(lab["u"][tgt == "deputy2"] - lab["u"][tgt == "deputy1"])[f1 & f2]
    assert np.median(du) > 200.0  # px: two well separated targets in the image
    assert {(r.base, r.rover) for r in fl.meta.relative} == {("chief", "deputy1"), ("chief", "deputy2")}
    assert {(k.src, k.dst) for k in fl.meta.links} == {("deputy1", "chief"), ("deputy2", "chief")}


# ------------------------------------------------------------------------------ determinism
def _hashes(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def determinism_runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("determinism")
    kw = dict(duration_s=80.0, images=False, progress=False)
    a = simulate_flight("ft1-2dep", base / "a", seed=9, **kw)
    b = simulate_flight("ft1-2dep", base / "sub" / "b", seed=9, **kw)
    c = simulate_flight("ft1-2dep", base / "c", seed=10, **kw)
    return base, (a, b, c)


def test_same_seed_gives_identical_files(determinism_runs):
    base, (a, b, _) = determinism_runs
    ha, hb = _hashes(base / "a"), _hashes(base / "sub" / "b")
    assert len(ha) > 20 and ha == hb
    assert {k: v for k, v in a.items() if k != "out"} == {k: v for k, v in b.items() if k != "out"}


def test_another_seed_gives_another_flight(determinism_runs):
    base, (a, _, c) = determinism_runs
    ha, hc = _hashes(base / "a"), _hashes(base / "c")
    assert ha.keys() == hc.keys()
    for f in ("chief/imu0/data.csv", "deputy2/gnss0/raw.csv", "labels/chief/cam0.csv", "chief/ahrs0/data.csv"):
        assert ha[f] != hc[f], f
    fa, fc = Flight.open(base / "a"), Flight.open(base / "c")
    assert fa.meta.seed == 9 and fc.meta.seed == 10
    assert not np.allclose(fa.table("chief", "groundtruth")["p_x"], fc.table("chief", "groundtruth")["p_x"])
