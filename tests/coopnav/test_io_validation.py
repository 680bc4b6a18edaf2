"""One test per dataset fault: the error names the right file, line and field.

Each test breaks one thing in a clean synthetic flight (written through FlightWriter), then
checks both the reader that raises (Flight / read_table / read_yaml) and validate_flight,
which collects every error.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_io_synth import FRAME_T, build_flight

from coopnav.io import DatasetError, Flight, read_table, read_yaml, validate_flight, write_table
from coopnav.io.csvio import format_table

IMU = "chief/imu0/data.csv"


@pytest.fixture
def flight(tmp_path):
    return build_flight(tmp_path / "f")


def set_field(path: Path, line: int, col: int, value: str) -> None:
    """Replace field ``col`` (0-based) of 1-based ``line`` of a CSV file."""
    lines = path.read_text().splitlines()
    fields = lines[line - 1].split(",")
    fields[col] = value
    lines[line - 1] = ",".join(fields)
    path.write_text("\n".join(lines) + "\n")


def only(errs: list[DatasetError], file: str) -> DatasetError:
    mine = [e for e in errs if e.file == file]
    assert len(mine) == 1, f"expected one error for {file}, got {[str(e) for e in errs]}"
    return mine[0]


def raises_at(fn, file, line, field, match=None) -> DatasetError:
    with pytest.raises(DatasetError) as ei:
        fn()
    e = ei.value
    assert (e.file, e.line, e.field) == (file, line, field), str(e)
    if match is not None:
        assert match in e.message, str(e)
    return e


def check_both(flight, reader, file, line, field, match):
    """The raising reader and validate_flight agree on the location (validate_flight may
    report further failed checks of the same file after it)."""
    raises_at(reader, file, line, field, match)
    mine = [e for e in validate_flight(flight.root) if e.file == file]
    assert mine, f"validate_flight found nothing in {file}"
    e = mine[0]
    assert (e.line, e.field) == (line, field), str(e)
    assert match in e.message
    return e


def imu_reader(flight):
    return lambda: Flight.open(flight.root).table("chief", "imu0")


# ----------------------------------------------------------------------- the required faults
def test_missing_file(flight):
    (flight.root / "chief/mag0/data.csv").unlink()
    check_both(flight, lambda: Flight.open(flight.root).table("chief", "mag0"),
               "chief/mag0/data.csv", None, None, "missing file")


def test_missing_column(flight):
    p = flight.root / IMU
    lines = p.read_text().splitlines()
    out = [",".join(f for j, f in enumerate(ln.split(",")) if j != 2) for ln in lines]
    p.write_text("\n".join(out) + "\n")
    e = check_both(flight, imu_reader(flight), IMU, 1, "w_y", "missing column")
    assert "w_RS_S_y [rad s^-1]" in e.message


def test_non_monotonic_timestamp(flight):
    p = flight.root / IMU
    lines = p.read_text().splitlines()
    lines[9], lines[10] = lines[10], lines[9]  # file lines 10 and 11
    p.write_text("\n".join(lines) + "\n")
    check_both(flight, imu_reader(flight), IMU, 11, "t_ns", "before the previous one")


def test_duplicate_timestamp(flight):
    p = flight.root / IMU
    t10 = p.read_text().splitlines()[9].split(",")[0]
    set_field(p, 11, 0, t10)
    e = check_both(flight, imu_reader(flight), IMU, 11, "t_ns", "duplicate timestamp")
    assert "line 10" in e.message


def test_nan(flight):
    set_field(flight.root / IMU, 7, 1, "nan")
    check_both(flight, imu_reader(flight), IMU, 7, "w_x", "NaN")


def test_inf(flight):
    set_field(flight.root / IMU, 9, 6, "-inf")
    check_both(flight, imu_reader(flight), IMU, 9, "a_z", "infinite")


def test_not_a_number(flight):
    set_field(flight.root / IMU, 17, 1, "abc")
    e = raises_at(imu_reader(flight), IMU, 17, "w_x")
    assert str(e) == "chief/imu0/data.csv:17: field 'w_x': not a number ('abc')"
    assert str(only(validate_flight(flight.root), IMU)) == str(e)


def test_gyro_in_degrees(flight):
    """deg/s where rad/s belong: the roll rate (0.75 rad/s = 43 deg/s) trips |w| <= 35."""
    cols = dict(read_table(flight.root / IMU, "imu"))
    for k in ("w_x", "w_y", "w_z"):
        cols[k] = np.degrees(cols[k])
    (flight.root / IMU).write_bytes(format_table("imu", cols))  # bypasses the writer's check
    e = check_both(flight, imu_reader(flight), IMU, 2, "w_x", "deg/s where rad/s belong?")
    assert "[-35, 35] rad s^-1" in e.message


def test_magnetic_field_in_microtesla(flight):
    rel = "chief/mag0/data.csv"
    cols = dict(read_table(flight.root / rel, "mag"))
    for k in ("m_x", "m_y", "m_z"):
        cols[k] = cols[k] * 1e6
    (flight.root / rel).write_bytes(format_table("mag", cols))
    check_both(flight, lambda: Flight.open(flight.root).table("chief", "mag0"), rel, 2, "m_x",
               "uT, nT or G where T belongs?")


def test_image_size_mismatch(flight):
    import cv2

    rel = f"chief/cam0/data/{FRAME_T[1]}.png"
    ok, buf = cv2.imencode(".png", np.zeros((30, 41), np.uint8))
    (flight.root / rel).write_bytes(buf.tobytes())
    raises_at(lambda: Flight.open(flight.root).read_frame("chief", FRAME_T[1]), rel, None, None,
              "41x30")
    e = only(validate_flight(flight.root), rel)
    assert (e.line, e.field) == (None, None)
    assert "41x30" in e.message and "40x30" in e.message
    assert "chief/cam0/data.csv:3" in e.message  # where it is listed


def test_frame_listed_but_missing(flight):
    (flight.root / f"chief/cam0/data/{FRAME_T[2]}.png").unlink()
    e = only(validate_flight(flight.root), "chief/cam0/data.csv")
    assert (e.line, e.field) == (4, "filename")
    assert f"chief/cam0/data/{FRAME_T[2]}.png" in e.message
    raises_at(lambda: Flight.open(flight.root).read_frame("chief", FRAME_T[2]),
              f"chief/cam0/data/{FRAME_T[2]}.png", None, None, "missing image file")


def test_yaml_key_missing(flight):
    rel = "chief/imu0/sensor.yaml"
    p = flight.root / rel
    p.write_text("".join(ln for ln in p.read_text().splitlines(True)
                         if not ln.startswith("rate_hz:")))
    check_both(flight, lambda: read_yaml(p, "imu_sensor", name=rel), rel, 1, "rate_hz",
               "missing key")


def test_yaml_nested_key_missing(flight):
    p = flight.root / "flight.yaml"
    lines = p.read_text().splitlines(True)
    origin_line = next(i for i, ln in enumerate(lines) if ln.startswith("origin:")) + 1
    p.write_text("".join(ln for ln in lines if not ln.startswith("  h_m:")))
    check_both(flight, lambda: Flight.open(flight.root), "flight.yaml", origin_line,
               "origin.h_m", "missing key")


def test_yaml_wrong_type(flight):
    rel = "chief/cam0/sensor.yaml"
    p = flight.root / rel
    lines = p.read_text().splitlines(True)
    i = next(i for i, ln in enumerate(lines) if ln.startswith("rate_hz:"))
    lines[i] = "rate_hz: fast\n"
    p.write_text("".join(lines))
    e = check_both(flight, lambda: Flight.open(flight.root).sensor_yaml("chief", "cam0"), rel,
                   i + 1, "rate_hz", "expected a number")
    assert "'fast'" in e.message


def test_yaml_wrong_type_in_list(flight):
    rel = "chief/cam0/sensor.yaml"
    p = flight.root / rel
    text = p.read_text().replace("intrinsics: [50.0, 50.0,", "intrinsics: [50.0, fifty,")
    p.write_text(text)
    line = text.splitlines().index("intrinsics: [50.0, fifty, 19.5, 14.5]") + 1
    check_both(flight, lambda: read_yaml(p, "camera_sensor", name=rel), rel, line,
               "intrinsics[1]", "expected a number")


# ---------------------------------------------------------------------------- further faults
def test_wrong_unit_in_header(flight):
    p = flight.root / IMU
    p.write_text(p.read_text().replace("w_RS_S_x [rad s^-1]", "w_RS_S_x [deg s^-1]", 1))
    check_both(flight, imu_reader(flight), IMU, 1, "w_x", "unit [deg s^-1]")


def test_gyro_in_degrees_slow_motion_caught_by_attitude(tmp_path):
    """Every rate below 35 deg/s passes the range check; ground truth still exposes deg/s."""
    s = build_flight(tmp_path / "f", roll_amplitude=0.05)
    cols = dict(read_table(s.root / IMU, "imu"))
    assert np.degrees(np.abs([cols["w_x"], cols["w_y"], cols["w_z"]])).max() < 35
    for k in ("w_x", "w_y", "w_z"):
        cols[k] = np.degrees(cols[k])
    (s.root / IMU).write_bytes(format_table("imu", cols))
    e = only(validate_flight(s.root), IMU)
    assert (e.line, e.field) == (None, "w_x")
    assert "57.3 = deg/s" in e.message
    assert validate_flight(build_flight(tmp_path / "ok", roll_amplitude=0.05).root) == []


def test_timestamps_in_microseconds(flight):
    cols = dict(read_table(flight.root / IMU, "imu"))
    cols["t_ns"] = cols["t_ns"] // 1000
    (flight.root / IMU).write_bytes(format_table("imu", cols))
    e = only(validate_flight(flight.root), IMU)
    assert (e.line, e.field) == (None, "t_ns")
    assert "rate_hz 20" in e.message


def test_timestamp_not_an_integer(flight):
    set_field(flight.root / IMU, 5, 0, "2.0e8")
    check_both(flight, imu_reader(flight), IMU, 5, "t_ns", "not an integer ('2.0e8')")


def test_wrong_field_count(flight):
    p = flight.root / IMU
    lines = p.read_text().splitlines()
    lines[5] += ",0.0"
    p.write_text("\n".join(lines) + "\n")
    check_both(flight, imu_reader(flight), IMU, 6, None, "expected 7 comma-separated fields")


def test_fix_latitude_in_radians(flight):
    rel = "chief/gnss0/fix.csv"
    cols = dict(read_table(flight.root / rel, "gnss_fix"))
    cols["lat_deg"] = np.radians(cols["lat_deg"])
    cols["lon_deg"] = np.radians(cols["lon_deg"])
    (flight.root / rel).write_bytes(format_table("gnss_fix", cols))
    e = only(validate_flight(flight.root), rel)
    assert (e.line, e.field) == (2, "lat_deg") and "km from the flight origin" in e.message


def test_relative_duplicate_solution(flight):
    rel = "relative/chief__deputy.csv"
    p = flight.root / rel
    lines = p.read_text().splitlines()
    # lines 2 and 3 are the code and the fixed solution of epoch 0: make both "fixed"
    fields = lines[1].split(",")
    fields[11] = "2"
    lines[1] = ",".join(fields)
    p.write_text("\n".join(lines) + "\n")
    e = check_both(flight, lambda: Flight.open(flight.root).relative("chief", "deputy"), rel, 3,
                   "carr_soln", "duplicate row key")
    assert "line 2" in e.message


def test_relative_covariance_not_psd(flight):
    rel = "relative/chief__deputy.csv"
    set_field(flight.root / rel, 4, 15, "5")  # cov_ne far above sqrt(cov_nn * cov_ee)
    check_both(flight, lambda: Flight.open(flight.root).relative("chief", "deputy"), rel, 4,
               "cov_nn", "not positive semi-definite")


def test_link_received_before_sent(flight):
    rel = "links/deputy__chief.csv"
    set_field(flight.root / rel, 3, 1, "999999999")
    check_both(flight, lambda: Flight.open(flight.root).link("deputy", "chief"), rel, 3,
               "send_t_ns", "received after it is sent")


def test_optional_group_half_empty(flight):
    rel = "labels/chief/cam0.csv"
    set_field(flight.root / rel, 2, 4, "")  # v empty while u is given
    check_both(flight, lambda: Flight.open(flight.root).labels("chief"), rel, 2, "v",
               "empty together")


def test_label_pixel_outside_image(flight):
    rel = "labels/chief/cam0.csv"
    set_field(flight.root / rel, 3, 3, "45.000000")  # image is 40 px wide
    check_both(flight, lambda: Flight.open(flight.root).labels("chief"), rel, 3, "u",
               "outside [-1.5, 40.5] px")


def test_label_unknown_target(flight):
    rel = "labels/chief/cam0.csv"
    set_field(flight.root / rel, 3, 1, "father")
    check_both(flight, lambda: Flight.open(flight.root).labels("chief"), rel, 3, "target",
               "is not a target of chief")


def test_label_not_a_frame(flight):
    rel = "labels/chief/cam0.csv"
    set_field(flight.root / rel, 4, 0, "4500000000")
    check_both(flight, lambda: Flight.open(flight.root).labels("chief"), rel, 4, "t_ns",
               "is not a frame timestamp")


def test_undeclared_data_is_reported(flight):
    (flight.root / "chief/imu1").mkdir()
    (flight.root / "relative/deputy__chief.csv").write_text("#timestamp [ns]\n")
    (flight.root / f"chief/cam0/data/{FRAME_T[0] + 1}.png").write_bytes(b"")
    errs = validate_flight(flight.root)
    assert {e.file for e in errs} == {"chief/imu1", "relative/deputy__chief.csv",
                                      "chief/cam0/data"}
    assert all("not declared" in e.message or "not listed" in e.message for e in errs)


def test_flight_yaml_unknown_vehicle(flight):
    p = flight.root / "flight.yaml"
    text = p.read_text().replace("rover: deputy", "rover: son")
    p.write_text(text)
    line = text.splitlines().index("  rover: son") + 1
    check_both(flight, lambda: Flight.open(flight.root), "flight.yaml", line,
               "relative[0].rover", "'son' is not a vehicle")


def test_flight_yaml_contradicting_unit(flight):
    p = flight.root / "flight.yaml"
    text = p.read_text().replace("angular_rate: rad s^-1", "angular_rate: deg s^-1")
    p.write_text(text)
    line = text.splitlines().index("  angular_rate: deg s^-1") + 1
    check_both(flight, lambda: Flight.open(flight.root), "flight.yaml", line,
               "units.angular_rate", "stores angular_rate in 'rad s^-1'")


def test_yaml_syntax_error(flight):
    rel = "chief/baro0/sensor.yaml"
    p = flight.root / rel
    p.write_text(p.read_text() + "altitude_bias_sigma: [1.0\n")
    with pytest.raises(DatasetError) as ei:
        read_yaml(p, "barometer_sensor", name=rel)
    assert ei.value.file == rel and ei.value.line is not None and "YAML syntax" in str(ei.value)


def test_validate_collects_errors_across_files(flight):
    set_field(flight.root / IMU, 17, 1, "abc")
    set_field(flight.root / "chief/baro0/data.csv", 3, 1, "1013.25")  # hPa
    (flight.root / "deputy/gnss0/sensor.yaml").unlink()
    errs = validate_flight(flight.root)
    assert [(e.file, e.line, e.field) for e in errs] == [
        (IMU, 17, "w_x"),
        ("chief/baro0/data.csv", 3, "pressure"),
        ("deputy/gnss0/sensor.yaml", None, None),
    ]
    assert "hPa where Pa belongs?" in errs[1].message


def test_validate_missing_flight_yaml(tmp_path):
    (tmp_path / "empty").mkdir()
    errs = validate_flight(tmp_path / "empty")
    assert [(e.file, e.line, e.message) for e in errs] == [("flight.yaml", None, "missing file")]
    assert validate_flight(tmp_path / "nowhere")[0].message == "not a folder"


# --------------------------------------------------------------------- the writer refuses too
def test_writer_refuses_invalid_tables(tmp_path, flight):
    cols = dict(flight.tables[IMU][1])
    bad = dict(cols, w_x=np.where(np.arange(160) == 5, np.nan, cols["w_x"]))
    raises_at(lambda: write_table(tmp_path / "x.csv", "imu", bad, name="x.csv"), "x.csv", 7,
              "w_x", "NaN")
    bad = dict(cols, t_ns=cols["t_ns"] * 1e-9)
    raises_at(lambda: write_table(tmp_path / "x.csv", "imu", bad, name="x.csv"), "x.csv", None,
              "t_ns", "needs integers")
    bad = {k: v for k, v in cols.items() if k != "a_y"}
    raises_at(lambda: write_table(tmp_path / "x.csv", "imu", bad, name="x.csv"), "x.csv", None,
              "a_y", "missing column")
    raw = dict(flight.tables["chief/gnss0/raw.csv"][1])
    raw["sv_id"] = np.tile(np.arange(4), 8)  # bare PRNs: the format wants G05, E11 ...
    raises_at(lambda: write_table(tmp_path / "r.csv", "gnss_raw", raw, name="r.csv"), "r.csv", 2,
              "sv_id", "does not match")
    assert not (tmp_path / "x.csv").exists() and not (tmp_path / "r.csv").exists()


def test_writer_refuses_bad_metadata_and_frames(tmp_path):
    from test_io_synth import make_meta

    from coopnav.io import FlightWriter, VehicleMeta

    meta = make_meta()
    with pytest.raises(DatasetError, match="role"):
        type(meta)(**{**meta.__dict__, "vehicles": (VehicleMeta("chief", "pilot", ("imu0",)),),
                      "relative": (), "links": ()})
    w = FlightWriter(tmp_path / "w", fsync=False)
    w.write_sensor_yaml("chief", "cam0", {
        "T_BS": np.eye(4), "rate_hz": 1.0, "resolution": [40, 30], "camera_model": "pinhole",
        "intrinsics": [50.0, 50.0, 19.5, 14.5], "distortion_model": "radial-tangential",
        "distortion_coefficients": [0.0, 0.0, 0.0, 0.0]})
    with pytest.raises(DatasetError, match="40x30"):
        w.write_frame("chief", 0, np.zeros((30, 41), np.uint8))
    with pytest.raises(ValueError, match="2-D uint8"):
        w.write_frame("chief", 0, np.zeros((30, 40), np.float32))
    T = np.eye(4)
    T[0, 0] = 2.0
    with pytest.raises(DatasetError, match="not a proper rotation"):
        w.write_sensor_yaml("chief", "imu0", {"T_BS": T, "rate_hz": 100.0,
                                              "gyroscope_noise_density": 1e-4,
                                              "gyroscope_random_walk": 1e-5,
                                              "accelerometer_noise_density": 1e-3,
                                              "accelerometer_random_walk": 1e-4})


def test_blank_line_inside_table(flight):
    p = flight.root / IMU
    lines = p.read_text().splitlines()
    lines.insert(20, "")  # becomes line 21
    p.write_text("\n".join(lines) + "\n")
    check_both(flight, imu_reader(flight), IMU, 21, None, "found 1 (empty line?)")


def test_literal_nan_in_optional_field(flight):
    rel = "labels/chief/cam0.csv"
    set_field(flight.root / rel, 4, 3, "nan")  # an optional field: empty is allowed, NaN is not
    check_both(flight, lambda: Flight.open(flight.root).labels("chief"), rel, 4, "u",
               "leave an optional field empty")


def test_header_without_hash(flight):
    p = flight.root / IMU
    p.write_text(p.read_text()[1:])
    check_both(flight, imu_reader(flight), IMU, 1, None, "no header line")
