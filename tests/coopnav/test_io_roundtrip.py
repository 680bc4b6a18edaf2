"""Round trips of the flight dataset format: every kind, deterministic bytes, the Flight API."""

from __future__ import annotations

import json
import os
import pickle
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_io_synth import CAM_YAML, FRAME_T, IMU_YAML, RES, build_flight, make_meta

from coopnav.io import (
    KINDS,
    YAML_KINDS,
    DatasetError,
    Flight,
    csvio,
    read_table,
    read_yaml,
    summarize_flight,
    write_table,
)
from coopnav.io.csvio import format_table
from coopnav.io.schema import resolve_stream

DOCS = Path(__file__).resolve().parents[2] / "docs" / "dataset.md"


def _tol(fmt: str, x: np.ndarray) -> np.ndarray:
    """Largest rounding error of a printf format on values x."""
    m = re.fullmatch(r"%\.(\d+)([fg])", fmt)
    assert m, fmt
    digits = int(m.group(1))
    if m.group(2) == "f":
        return np.full(x.shape, 0.5 * 10.0**-digits * (1 + 1e-9)) + 1e-12 * np.abs(x)
    return 0.5 * 10.0 ** (1 - digits) * np.abs(x) * (1 + 1e-9) + 1e-300


def _assert_same(kind_name: str, written: dict, read: dict) -> None:
    kind = KINDS[kind_name]
    assert list(read) == list(kind.keys)
    for c in kind.columns:
        w = np.asarray(written[c.key])
        r = read[c.key]
        if c.dtype in ("int64", "int"):
            assert r.dtype == np.int64, c.key
            np.testing.assert_array_equal(r, w.astype(np.int64), err_msg=c.key)
        elif c.dtype == "str":
            assert r.dtype.kind == "U", c.key
            assert r.tolist() == [str(v) for v in w.tolist()], c.key
        else:
            w = w.astype(float)
            assert r.dtype == np.float64, c.key
            np.testing.assert_array_equal(np.isnan(r), np.isnan(w), err_msg=c.key)
            ok = ~np.isnan(w)
            err = np.abs(r[ok] - w[ok])
            assert np.all(err <= _tol(c.fmt, w[ok])), (c.key, err.max())


def _kind_of(stream_or_kind: str) -> str:
    return stream_or_kind if stream_or_kind in KINDS else resolve_stream(stream_or_kind)[1].name


def test_every_kind_round_trips(tmp_path):
    s = build_flight(tmp_path / "f")
    covered = set()
    for rel, (stream, cols) in s.tables.items():
        kind = _kind_of(stream)
        covered.add(kind)
        read = read_table(s.root / rel, kind, name=rel)
        _assert_same(kind, cols, read)
    assert covered == set(KINDS), f"kinds not exercised: {set(KINDS) - covered}"


def test_same_inputs_give_identical_bytes(tmp_path):
    a = build_flight(tmp_path / "a")
    b = build_flight(tmp_path / "b", fsync=True)

    def files(root: Path) -> dict[str, bytes]:
        out = {}
        for dirpath, _, names in os.walk(root):
            for n in names:
                p = Path(dirpath) / n
                out[p.relative_to(root).as_posix()] = p.read_bytes()
        return out

    fa, fb = files(a.root), files(b.root)
    assert sorted(fa) == sorted(fb)
    assert not [n for n in fa if n.endswith(".tmp")], "temporary files left behind"
    for name in fa:
        assert fa[name] == fb[name], name
    # 33 files: every kind, yaml and png
    assert sum(n.endswith(".png") for n in fa) == len(FRAME_T)


def test_write_read_write_is_a_fixed_point(tmp_path):
    """Re-writing what was read reproduces the file byte for byte (formats are stable)."""
    s = build_flight(tmp_path / "f")
    for rel, (stream, _) in s.tables.items():
        kind = _kind_of(stream)
        path = s.root / rel
        cols = read_table(path, kind)
        out = tmp_path / "again.csv"
        write_table(out, kind, cols, fsync=False)
        assert out.read_bytes() == path.read_bytes(), rel


def test_header_lines_are_euroc_style():
    assert KINDS["imu"].header_line == (
        "#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
        "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]"
    )
    assert KINDS["cam"].header_line == "#timestamp [ns],filename"
    for kind in KINDS.values():
        assert kind.header_line.startswith("#timestamp [ns],")


def test_reads_euroc_file_with_crlf_and_spaces(tmp_path):
    """An EuRoC imu0/data.csv as distributed (CRLF, Unix-epoch ns) reads unchanged."""
    p = tmp_path / "data.csv"
    p.write_bytes(
        b"#timestamp [ns], w_RS_S_x [rad s^-1], w_RS_S_y [rad s^-1], w_RS_S_z [rad s^-1], "
        b"a_RS_S_x [m s^-2], a_RS_S_y [m s^-2], a_RS_S_z [m s^-2]\r\n"
        b"1403636579758555392,-0.099134701513277898,0.14730578886832138,0.02722713633111154,"
        b"8.1476917083333333,-0.37592158333333331,-2.4026292499999999\r\n"
        b"1403636579763555584,-0.099134701513277898,0.14032447186034408,0.029321531433504733,"
        b"8.033280791666666,-0.40861041666666665,-2.4026292499999999\r\n"
    )
    cols = read_table(p, "imu")
    # Past 2**53: the timestamps must not go through float64.
    assert cols["t_ns"].tolist() == [1403636579758555392, 1403636579763555584]
    assert cols["w_y"][1] == pytest.approx(0.14032447186034408, rel=1e-15)


def test_slow_path_agrees_with_fast_path(tmp_path, monkeypatch):
    s = build_flight(tmp_path / "f")
    fast = {rel: read_table(s.root / rel, _kind_of(st_)) for rel, (st_, _) in s.tables.items()}
    monkeypatch.setattr(csvio, "_parse_fast", lambda body, kind: None)
    for rel, (st_, _) in s.tables.items():
        slow = read_table(s.root / rel, _kind_of(st_))
        for k in fast[rel]:
            np.testing.assert_array_equal(slow[k], fast[rel][k], err_msg=f"{rel}:{k}")
            assert slow[k].dtype.kind == fast[rel][k].dtype.kind


finite = st.floats(-30.0, 30.0, allow_nan=False, allow_infinity=False, allow_subnormal=False)


@settings(max_examples=30, deadline=None)
@given(
    dt=st.lists(st.integers(1, 10**9), min_size=1, max_size=12),
    vals=st.lists(st.tuples(finite, finite, finite, finite, finite, finite), min_size=12,
                  max_size=12),
    t0=st.integers(-(10**15), 10**18),
)
def test_imu_round_trip_property(tmp_path_factory, dt, vals, t0):
    n = len(dt)
    t = t0 + np.cumsum(np.array(dt, dtype=np.int64))
    v = np.array(vals[:n])
    v[:, 3:] += [0.0, 0.0, -9.81 * 3]  # keep the median |a| of a real IMU
    cols = {"t_ns": t, **{k: v[:, i] for i, k in enumerate(("w_x", "w_y", "w_z",
                                                            "a_x", "a_y", "a_z"))}}
    p = tmp_path_factory.mktemp("h") / "imu.csv"
    write_table(p, "imu", cols, fsync=False)
    _assert_same("imu", cols, read_table(p, "imu"))
    assert format_table("imu", read_table(p, "imu")) == p.read_bytes()


def test_empty_table_round_trips(tmp_path):
    kind = KINDS["labels"]
    cols = {c.key: np.array([], dtype=float if c.dtype == "float" else
                            (np.int64 if c.dtype != "str" else str)) for c in kind.columns}
    p = write_table(tmp_path / "l.csv", "labels", cols, fsync=False)
    assert p.read_text() == kind.header_line + "\n"
    out = read_table(p, "labels")
    assert all(a.size == 0 for a in out.values())
    assert out["t_ns"].dtype == np.int64 and out["u"].dtype == np.float64


def test_yaml_round_trip(tmp_path):
    s = build_flight(tmp_path / "f")
    kinds = {"imu0": "imu_sensor", "cam0": "camera_sensor", "mag0": "magnetometer_sensor",
             "baro0": "barometer_sensor", "ahrs0": "ahrs_sensor", "gnss0": "gnss_sensor",
             "groundtruth": "groundtruth_camera"}
    seen = set()
    for rel, data in s.yamls.items():
        kind = "city_map" if rel == "map.yaml" else kinds[rel.split("/")[1]]
        seen.add(kind)
        back = read_yaml(s.root / rel, kind)
        for k, v in data.items():
            if isinstance(v, np.ndarray):
                assert isinstance(back[k], np.ndarray) and back[k].shape == (4, 4)
                np.testing.assert_array_equal(back[k], v)
                assert not back[k].flags.writeable
            else:
                assert back[k] == v, (rel, k)
    assert seen == set(YAML_KINDS) - {"flight"}
    # defaults are filled in: time_offset_s of a camera yaml without it
    data = {k: v for k, v in CAM_YAML.items() if k != "time_offset_s"}
    from coopnav.io.yamlio import write_yaml

    p = write_yaml(tmp_path / "cam.yaml", "camera_sensor", {"sensor_type": "camera", **data},
                   fsync=False)
    assert read_yaml(p, "camera_sensor")["time_offset_s"] == 0.0


def test_flight_meta_round_trip(tmp_path):
    s = build_flight(tmp_path / "f")
    fl = Flight.open(s.root)
    assert fl.meta == make_meta()
    assert fl.vehicles == ("chief", "deputy")
    assert fl.meta.origin.lat_deg == 40.85
    assert fl.meta.truth["wind_n"] == (1.0, -0.5, 0.0)
    with pytest.raises(TypeError):
        fl.meta.truth["note"] = "changed"  # read-only mapping
    assert fl.meta.relative[0].file == "relative/chief__deputy.csv"
    assert fl.meta.links[0].src == "deputy" and fl.meta.links[0].dst == "chief"


def test_flight_api(tmp_path):
    s = build_flight(tmp_path / "f")
    fl = Flight.open(s.root)
    imu = fl.table("chief", "imu0")
    assert imu is not fl.table("chief", "imu0")  # a new dict ...
    assert imu["w_x"] is fl.table("chief", "imu0")["w_x"]  # ... of cached arrays
    with pytest.raises(ValueError):
        imu["w_x"][0] = 1.0  # read-only: callers cannot corrupt the cache
    _assert_same("imu", s.tables["chief/imu0/data.csv"][1], imu)
    _assert_same("gnss_raw", s.tables["chief/gnss0/raw.csv"][1], fl.table("chief", "gnss0/raw"))
    _assert_same("relative", s.tables["relative/chief__deputy.csv"][1],
                 fl.relative("chief", "deputy"))
    _assert_same("link", s.tables["links/deputy__chief.csv"][1], fl.link("deputy", "chief"))
    _assert_same("labels", s.tables["labels/chief/cam0.csv"][1], fl.labels("chief"))
    _assert_same("groundtruth_cam", s.tables["chief/groundtruth/cam0.csv"][1],
                 fl.table("chief", "groundtruth/cam0"))

    np.testing.assert_array_equal(fl.frame_times("chief"), FRAME_T)
    for t in FRAME_T:
        assert fl.frame_path("chief", t) == s.root / "chief/cam0/data" / f"{t}.png"
        img = fl.read_frame("chief", np.int64(t))
        assert img.dtype == np.uint8 and img.shape == (RES[1], RES[0])
        np.testing.assert_array_equal(img, s.frames[t])

    y = fl.sensor_yaml("chief", "cam0")
    assert y["resolution"] == [40, 30] and y["intrinsics"] == CAM_YAML["intrinsics"]
    np.testing.assert_array_equal(y["T_BS"], CAM_YAML["T_BS"])
    assert fl.sensor_yaml("chief", "imu0")["gyroscope_noise_density"] == \
        IMU_YAML["gyroscope_noise_density"]
    cam = fl.camera("chief")
    assert (cam.width, cam.height, cam.fu, cam.cu) == (40, 30, 50.0, 19.5)
    assert cam.dist == tuple(CAM_YAML["distortion_coefficients"])
    assert fl.groundtruth_camera("chief")["jitter_std_s"] == 2e-5

    with pytest.raises(ValueError, match="vehicle 'nobody'"):
        fl.table("nobody", "imu0")
    with pytest.raises(ValueError, match="no sensor 'cam0'"):
        fl.table("deputy", "cam0")
    with pytest.raises(ValueError, match="stream 'gnss0'"):
        fl.table("chief", "gnss0")
    with pytest.raises(ValueError, match="integer ns"):
        fl.frame_path("chief", 2.0e9)  # no float look-ups
    with pytest.raises(ValueError, match="no frame at 2000000001"):
        fl.frame_path("chief", 2_000_000_001)
    with pytest.raises(ValueError, match="relative deputy->chief"):
        fl.relative("deputy", "chief")
    with pytest.raises(ValueError, match="link chief->deputy"):
        fl.link("chief", "deputy")


def test_summarize_flight(tmp_path):
    s = build_flight(tmp_path / "f")
    summ = summarize_flight(s.root)
    json.dumps(summ)  # plain data for `coopnav validate --json`
    chief = summ["vehicles"]["chief"]
    imu = chief["streams"]["imu0"]
    assert imu["file"] == "chief/imu0/data.csv"
    assert imu["rows"] == 160
    assert imu["duration_s"] == pytest.approx(7.95)
    assert imu["rate_hz"] == pytest.approx(20.0)
    raw = chief["streams"]["gnss0/raw"]
    assert raw["rows"] == 32 and raw["epochs"] == 8 and raw["rate_hz"] == pytest.approx(1.0)
    assert set(chief["streams"]) == {"imu0", "mag0", "baro0", "ahrs0", "gnss0/fix", "gnss0/raw",
                                     "gnss0/sky", "cam0", "groundtruth", "groundtruth/clock",
                                     "groundtruth/cam0"}
    sky = chief["streams"]["gnss0/sky"]
    assert sky["rows"] == 40 and sky["epochs"] == 8
    assert chief["images"]["cam0"] == {"count": 3, "width": 40, "height": 30}
    assert chief["labels"]["cam0"]["rows"] == 3
    assert set(summ["vehicles"]["deputy"]["streams"]) == {"imu0", "gnss0/fix"}
    rel = summ["relative"][0]
    assert (rel["base"], rel["rover"], rel["rows"], rel["epochs"]) == ("chief", "deputy", 50, 40)
    assert summ["links"][0]["from"] == "deputy" and summ["links"][0]["rows"] == 40
    assert summ["seed"] == 7 and summ["origin"]["lat_deg"] == 40.85


def test_dataset_error_text_and_pickle():
    e = DatasetError("chief/imu0/data.csv", 17, "w_x", "not a number ('abc')")
    assert str(e) == "chief/imu0/data.csv:17: field 'w_x': not a number ('abc')"
    assert isinstance(e, ValueError)
    e2 = pickle.loads(pickle.dumps(e))
    assert (e2.file, e2.line, e2.field, e2.message) == (e.file, e.line, e.field, e.message)
    assert str(e2) == str(e)
    assert str(DatasetError("f.yaml", None, None, "missing file")) == "f.yaml: missing file"


def test_failed_write_keeps_old_file(tmp_path):
    s = build_flight(tmp_path / "f")
    path = s.root / "chief/mag0/data.csv"
    before = path.read_bytes()
    cols = dict(s.tables["chief/mag0/data.csv"][1])
    cols["m_x"] = np.array(cols["m_x"]) * 1e6  # µT: refused by the writer
    with pytest.raises(DatasetError) as ei:
        write_table(path, "mag", cols, name="chief/mag0/data.csv")
    assert ei.value.field == "m_x" and ei.value.line == 2
    assert path.read_bytes() == before
    assert not list(path.parent.glob("*.tmp"))


def test_docs_describe_every_column_and_key():
    text = DOCS.read_text(encoding="utf-8")
    for kind in KINDS.values():
        for c in kind.columns:
            # the first column is spelled with the header's leading '#'
            assert f"{c.header}`" in text, f"docs/dataset.md lacks column {c.header!r}"

    def keys(ks, prefix=""):
        for k in ks:
            yield prefix + k.name
            yield from keys(k.keys, prefix + k.name + ("[]." if k.type == "records" else "."))

    for ykind in YAML_KINDS.values():
        for name in keys(ykind.keys):
            assert f"`{name}`" in text, f"docs/dataset.md lacks YAML key {name!r}"


def test_docs_flight_yaml_example_is_valid(tmp_path):
    from coopnav.io.flight import check_flight_meta

    text = DOCS.read_text(encoding="utf-8")
    block = re.search(r"Example:\n\n```yaml\n(.*?)```", text, re.S).group(1)
    (tmp_path / "flight.yaml").write_text(block)
    meta, errs = check_flight_meta(tmp_path)
    assert errs == [] and meta.vehicle("chief").targets == ("deputy",)
