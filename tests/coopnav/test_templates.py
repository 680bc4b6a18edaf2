"""Template database (build/load/select) and the inspect contact sheet, on a rendered flight."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from coopnav.geodesy import Origin
from coopnav.inspect import camera_statistics, make_contact_sheet
from coopnav.io import Flight, FlightMeta, FlightWriter, GeneratorMeta, GpsTime, VehicleMeta
from coopnav.paths import data_path
from coopnav.sim.render import FrameInput, Renderer, SceneConfig, TargetPose
from coopnav.templates import (
    FORMAT_VERSION,
    build_template_database,
    load_template_database,
    template_contrast,
)
from filters.so3 import euler_to_dcm
from vision.camera import PinholeCamera

CAM = PinholeCamera(752, 480, 1000.0, 1000.0, 375.5, 239.5, (-0.12, 0.08, 0.0003, -0.0002))
C_BC = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
RANGES = (52.0, 55.0, 58.0, 63.0, 67.0, 74.0, 86.0, 95.0, 104.0, 118.0, 127.0, 136.0, 144.0,
          152.0, 158.0, 200.0, 80.0)  # the last frame looks away from the target
NS = 1_000_000_000


def write_flight(root: Path, seed: int, scene: SceneConfig) -> Path:
    """A chief looking at a deputy that steps away from 52 m to 200 m, one frame per second."""
    r = Renderer(CAM, scene, 100.0, np.random.default_rng(seed))
    p_cam = np.array([0.0, 0.0, -40.0])
    w = FlightWriter(root, fsync=False)
    meta = FlightMeta(
        scenario=f"tpl-test-{seed}",
        seed=seed,
        duration_s=float(len(RANGES) + 1),
        gps_start=GpsTime(2300, 345600.0),
        origin=Origin(40.85, 14.27, 100.0),
        vehicles=(VehicleMeta("chief", "chief", ("cam0",), ("deputy",)),
                  VehicleMeta("deputy", "deputy", ("imu0",))),
        generator=GeneratorMeta("test_templates", "1.0"),
    )
    w.write_meta(meta)
    w.write_sensor_yaml("chief", "cam0", {
        "T_BS": np.eye(4).tolist(), "rate_hz": 1.0, "resolution": [752, 480],
        "camera_model": "pinhole", "intrinsics": [CAM.fu, CAM.fv, CAM.cu, CAM.cv],
        "distortion_model": "radial-tangential", "distortion_coefficients": list(CAM.dist),
        "time_offset_s": 0.0,
    })
    t_all = []
    rows: dict[str, list] = {k: [] for k in (
        "t_ns", "target", "in_fov", "u", "v", "box_u0", "box_v0", "box_u1", "box_v1", "range",
        "visible_fraction", "background")}
    state = None
    for k, rng_m in enumerate(RANGES):
        t_ns = (k + 1) * NS
        yaw = np.radians(10.0 * k)
        look = yaw + (np.pi if k == len(RANGES) - 1 else 0.0)
        C_nc = euler_to_dcm(0.0, np.radians(2.0), look) @ C_BC
        d = np.array([np.cos(yaw), np.sin(yaw), -np.sin(np.radians(3.0))])
        tp = TargetPose("deputy", p_cam + rng_m * d, euler_to_dcm(0.0, 0.0, 0.4 * k))
        f = FrameInput(t_ns * 1e-9, C_nc, p_cam, targets=(tp,))
        state = state or r.initial_exposure_state(f)
        img, (lab,), state = r.render(f, state)
        w.write_frame("chief", t_ns, img)
        t_all.append(t_ns)
        row = lab.as_row()
        rows["t_ns"].append(t_ns)
        for key, val in row.items():
            rows[key].append(val)
    w.write_table("chief", "cam0", {"t_ns": np.array(t_all, dtype=np.int64)})
    cols = {k: np.asarray(v) for k, v in rows.items()}
    cols["t_ns"] = cols["t_ns"].astype(np.int64)
    w.write_labels("chief", cols)
    return root


SCENE = SceneConfig(cloud_cover=0.0, wisps=False, mountains=False, tree_line=False)


@pytest.fixture(scope="module")
def flights(tmp_path_factory) -> list[Path]:
    base = tmp_path_factory.mktemp("flights")
    return [write_flight(base / "a", 901, SCENE), write_flight(base / "b", 902, SCENE)]


@pytest.fixture(scope="module")
def db(flights, tmp_path_factory):
    return build_template_database(flights, tmp_path_factory.mktemp("db") / "templates",
                                   per_bin=2, max_ring_cv=None)


def test_database_covers_the_range_bins_with_consistent_templates(db, flights):
    assert db.format_version == FORMAT_VERSION
    assert db.range_bins_m[0] == 50.0 and db.range_bins_m[-1] == 160.0
    bins = {t.bin_m for t in db.templates}
    assert len(bins) >= 8  # 50–160 m covered by the two flights' ranges
    flight = {p.name: Flight.open(p) for p in flights}
    for t in db.templates:
        assert t.bin_m[0] <= t.range_m < t.bin_m[1]
        assert t.contrast >= 0.25
        assert len(db.in_bin(0.5 * (t.bin_m[0] + t.bin_m[1]))) <= 2
        # The template is the source frame's crop, and its centre is the labelled centroid.
        src = t.source
        lab = flight[src["folder"]].labels(src["vehicle"])
        i = int(np.flatnonzero(lab["t_ns"] == src["t_ns"])[0])
        u0 = int(round(lab["u"][i] - t.centre_px[0]))
        v0 = int(round(lab["v"][i] - t.centre_px[1]))
        frame = flight[src["folder"]].read_frame(src["vehicle"], src["t_ns"])
        w, h = t.size
        assert np.array_equal(frame[v0 : v0 + h, u0 : u0 + w], t.image)
        bw, bh = t.box_px[2] - t.box_px[0], t.box_px[3] - t.box_px[1]
        assert (w, h) == (bw + 8, bh + 8)  # margin 4 px on each side
        assert src["seed"] in (901, 902)
    # Templates shrink with range.
    near, far = db.select(53.0), db.select(155.0)
    assert near.size[0] > far.size[0] + 4


def test_select_picks_the_nearest_bin_and_the_best_template(db):
    t = db.select(57.0)
    assert t.bin_m == (50.0, 60.0)
    assert t.contrast == max(x.contrast for x in db.in_bin(57.0))
    assert db.select(1000.0).bin_m == (150.0, 160.0)
    assert db.select(10.0).bin_m == (50.0, 60.0)
    with pytest.raises(ValueError, match="range_m"):
        db.select(-3.0)
    with pytest.raises(ValueError, match="range_m"):
        db.select(float("nan"))


def test_build_is_deterministic_and_discards_low_contrast(flights, tmp_path, db):
    a = build_template_database(flights, tmp_path / "a", per_bin=2, max_ring_cv=None)
    b = build_template_database(flights, tmp_path / "b", per_bin=2, max_ring_cv=None)
    files = sorted(p.name for p in (tmp_path / "a").iterdir())
    assert files == sorted(p.name for p in (tmp_path / "b").iterdir())
    for name in files:
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    assert len(a) == len(b) == len(db)
    # A higher contrast threshold keeps a strict subset, all above it.
    cut = float(np.median([t.contrast for t in a.templates]))
    c = build_template_database(flights, tmp_path / "c", per_bin=2, max_ring_cv=None,
                                min_contrast=cut)
    assert 0 < len(c) < len(a) and all(t.contrast >= cut for t in c.templates)
    with pytest.raises(ValueError, match="no template survived"):
        build_template_database(flights, tmp_path / "d", min_contrast=0.999)


def test_template_contrast_of_a_dark_square_on_a_bright_ring():
    crop = np.full((20, 30), 200, np.uint8)
    crop[6:14, 8:22] = 50
    contrast, ring_cv = template_contrast(crop, (7.5, 5.5, 21.5, 13.5))
    assert contrast == pytest.approx(0.75)
    assert ring_cv == pytest.approx(0.0)
    with pytest.raises(ValueError, match="box_px"):
        template_contrast(crop, (-3.5, 0.5, 5.5, 5.5))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"range_bins": [50.0, 40.0]}, "range_bins"),
        ({"range_bins": [60.0]}, "range_bins"),
        ({"min_contrast": 1.5}, "min_contrast"),
        ({"per_bin": 0}, "per_bin"),
        ({"margin_px": 0}, "margin_px"),
        ({"min_visible_fraction": 2.0}, "min_visible_fraction"),
        ({"max_ring_cv": 0.0}, "max_ring_cv"),
        ({"min_separation_s": -1.0}, "min_separation_s"),
        ({"forbid_seeds": [902]}, "forbidden"),
    ],
)
def test_build_rejects_bad_parameters(flights, tmp_path, kwargs, match):
    with pytest.raises(ValueError, match=match):
        build_template_database(flights, tmp_path / "x", **kwargs)


def test_build_rejects_no_flights(tmp_path):
    with pytest.raises(ValueError, match="flight_dirs"):
        build_template_database([], tmp_path / "x")


def _copy_db(db, tmp_path: Path) -> Path:
    dst = tmp_path / "copy"
    shutil.copytree(db.path, dst)
    return dst


def test_load_rejects_broken_databases(db, tmp_path):
    with pytest.raises(ValueError, match="index not found"):
        load_template_database(tmp_path / "nothing")
    d = _copy_db(db, tmp_path)
    index = yaml.safe_load((d / "index.yaml").read_text())
    first = d / index["templates"][0]["file"]

    def write(idx):
        (d / "index.yaml").write_text(yaml.safe_dump(idx, sort_keys=False))

    assert len(load_template_database(d / "index.yaml")) == len(db)
    first.write_bytes(first.read_bytes()[:-3] + b"abc")
    with pytest.raises(ValueError, match="sha256"):
        load_template_database(d)
    first.unlink()
    with pytest.raises(ValueError, match="missing"):
        load_template_database(d)
    write({**index, "format_version": 99})
    with pytest.raises(ValueError, match="format_version"):
        load_template_database(d)
    write({**index, "format": "something-else"})
    with pytest.raises(ValueError, match="format"):
        load_template_database(d)
    bad = dict(index["templates"][1])
    bad["width_px"] = bad["width_px"] + 1
    write({**index, "templates": [bad]})
    with pytest.raises(ValueError, match="says"):
        load_template_database(d)
    bad = dict(index["templates"][1])
    bad["range_m"] = 999.0
    write({**index, "templates": [bad]})
    with pytest.raises(ValueError, match="bin_m"):
        load_template_database(d)
    bad = dict(index["templates"][1])
    del bad["contrast"]
    write({**index, "templates": [bad]})
    with pytest.raises(ValueError, match="contrast"):
        load_template_database(d)
    (d / "index.yaml").write_text("templates: [unclosed")
    with pytest.raises(ValueError, match="YAML"):
        load_template_database(d)


def test_default_database_location():
    """Without a path the shipped database in data/templates is used."""
    default = data_path("templates")
    if (default / "index.yaml").is_file():
        db = load_template_database()
        assert len(db) > 0 and db.path == default
        assert db.select(53.0).bin_m[0] <= 60.0
    else:
        with pytest.raises(ValueError, match="templates"):
            load_template_database()


def test_contact_sheet_and_statistics(flights, tmp_path):
    res = make_contact_sheet(flights[0], tmp_path / "inspect", n_crops=9, columns=3, n_full=2)
    import cv2

    sheet = cv2.imread(str(res["contact_sheet"]))
    assert sheet is not None and sheet.shape[2] == 3
    # 3 x 3 tiles of 64x44 px zoomed 4x with a caption bar each, plus the title bar.
    assert sheet.shape[1] == 3 * (64 * 4 + 4) + 4
    assert sheet.shape[0] == 14 + 3 * (44 * 4 + 14 + 4) + 4
    assert (sheet[..., 2] > 200).sum() > 100  # red truth boxes are drawn
    assert len(res["frames"]) == 2 and all(Path(p).is_file() for p in res["frames"])
    stats = res["statistics"]
    assert stats == camera_statistics(flights[0])
    assert stats["frames"] == len(RANGES) and stats["rows_in_fov"] == len(RANGES) - 1
    w53, h53 = stats["box_px_53m"]
    assert 10.5 <= w53 <= 19.5 and 7 <= h53 <= 13
    assert stats["max_box_width_beyond_140m"] <= 6
    assert (tmp_path / "inspect" / "inspect.json").is_file()
    with pytest.raises(ValueError, match="zoom"):
        make_contact_sheet(flights[0], tmp_path / "x", zoom=0)
    with pytest.raises(ValueError, match="crop_px"):
        make_contact_sheet(flights[0], tmp_path / "x", crop_px=(4, 4))
    with pytest.raises(ValueError, match="cam0"):
        make_contact_sheet(flights[0], tmp_path / "x", vehicle="deputy")
