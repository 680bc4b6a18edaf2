"""The ``coopnav`` command line: one JSON object on stdout with ``--json``, messages on stderr,
exit status 0/1, and errors that name the file, line and field (or the parameter) — never a
traceback."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from coopnav.cli import main
from coopnav.flightstats import flight_statistics
from coopnav.io import validate_flight
from coopnav.paths import data_path

STATS_KEYS = [
    "N", "N_IN", "N_OUT", "range_mean_m", "range_std_m", "turns", "du_mean_px", "dv_mean_px",
    "det_pred_u_mean_px", "det_pred_u_std_px", "det_pred_v_mean_px", "det_pred_v_std_px",
    "trk_pred_u_mean_px", "trk_pred_u_std_px", "trk_pred_v_mean_px", "trk_pred_v_std_px",
]


def run(capsys, *argv) -> tuple[int, str, str]:
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert "Traceback" not in err and "Traceback" not in out
    return rc, out, err


def one_json_object(out: str) -> dict:
    lines = [ln for ln in out.splitlines() if ln.strip()]
    assert len(lines) == 1, f"stdout must hold exactly one JSON object, got {len(lines)} lines"
    obj = json.loads(lines[0])
    assert isinstance(obj, dict)
    return obj


# ------------------------------------------------------------------------------ simulate
def test_simulate_json_prints_exactly_one_object(tmp_path, capsys):
    out_dir = tmp_path / "flight"
    args = ("--preset", "canyon", "--out", out_dir, "--seed", 3, "--duration", 20, "--no-images", "--json")
    rc, out, err = run(capsys, "simulate", *args)
    assert rc == 0
    s = one_json_object(out)
    assert (s["scenario"], s["seed"], s["duration_s"]) == ("canyon", 3, 20.0)
    assert s["son_frames"] == 20 and s["father_fix_frac"] == 1.0
    assert validate_flight(out_dir) == []
    assert not out_dir.with_name("flight.partial").exists()


def test_simulate_without_json_writes_only_to_stderr(tmp_path, capsys):
    rc, out, err = run(
        capsys, "simulate", "--preset", "canyon", "--out", tmp_path / "f", "--duration", 10, "--no-images", "--quiet"
    )
    assert rc == 0 and out == "" and "simulated canyon" in err


def test_simulate_force_replaces_an_existing_flight(tmp_path, capsys):
    d = tmp_path / "f"
    args = ("simulate", "--preset", "canyon", "--out", d, "--duration", 10, "--no-images", "--quiet")
    assert run(capsys, *args, "--seed", 1)[0] == 0
    rc, _, err = run(capsys, *args, "--seed", 2)
    assert rc == 1 and "already exists" in err and "--force" in err
    assert "seed: 1\n" in (d / "flight.yaml").read_text()  # untouched
    assert run(capsys, *args, "--seed", 2, "--force")[0] == 0
    assert "seed: 2\n" in (d / "flight.yaml").read_text()


def test_simulate_set_overrides_a_scenario_value_and_the_flight_records_it(tmp_path, capsys):
    import yaml

    d = tmp_path / "f"
    rc, _, _ = run(capsys, "simulate", "--preset", "canyon", "--out", d, "--duration", 10, "--no-images", "--quiet",
                   "--set", "son.gnss.nlos_prob=0.3", "--set", "link.drop_prob=0.2")
    assert rc == 0
    truth = yaml.safe_load((d / "flight.yaml").read_text())["truth"]
    son = next(v for v in truth["scenario_doc"]["vehicles"] if v["name"] == "son")
    assert son["gnss"]["nlos_prob"] == 0.3 and truth["link"]["drop_prob"] == 0.2


@pytest.mark.parametrize(
    "args, names",
    [
        (("--preset", "canyon", "--set", "son.gnss.nlos_prob=2"), ("nlos_prob", "son.gnss.nlos_prob=2")),
        (("--preset", "canyon", "--set", "son.gnss"), ("--set", "son.gnss")),
        (("--preset", "canyon", "--set", "nobody.gnss.nlos_prob=0.1"), ("nobody", "no such vehicle")),
        (("--preset", "no_such_preset"), ("no_such_preset", "preset")),
        (("--preset", "canyon", "--seed", "-1"), ("--seed",)),
        (("--preset", "canyon", "--duration", "-5"), ("--duration",)),
        (("--preset", "canyon", "--duration", "nan"), ("--duration",)),
        (("--preset", "canyon", "--camera-rate", "0"), ("--camera-rate",)),
        (("--preset", "canyon", "--duration", "5"), ("--duration",)),
    ],
    ids=["bad --set value", "bad --set item", "--set unknown vehicle",
         "unknown preset", "negative seed", "negative duration", "nan duration", "zero camera rate", "too short"],
)
def test_simulate_bad_arguments_exit_1_naming_the_parameter(args, names, tmp_path, capsys):
    out_dir = tmp_path / "f"
    rc, out, err = run(capsys, "simulate", *args, "--out", out_dir, "--no-images", "--quiet")
    assert rc == 1 and out == ""
    assert err.startswith("error: ")
    for n in names:
        assert n in err, (n, err)
    assert not out_dir.exists() and not out_dir.with_name("f.partial").exists()


def test_malformed_command_line_is_argparse_exit_2(capsys):
    with pytest.raises(SystemExit) as info:
        main(["simulate", "--preset", "ft1"])  # --out missing
    assert info.value.code == 2
    assert "--out" in capsys.readouterr().err


# ------------------------------------------------------------------------------ scenario files
def _edited_ft1(tmp_path: Path, old: str, new: str) -> tuple[Path, int]:
    text = data_path("scenarios", "ft1.yaml").read_text(encoding="utf-8")
    assert old in text
    text = text.replace(old, new, 1)
    p = tmp_path / "my_ft1.yaml"
    p.write_text(text, encoding="utf-8")
    line = next(i for i, ln in enumerate(text.splitlines(), 1) if new.strip() in ln)
    return p, line


@pytest.mark.parametrize(
    "old, new, key",
    [
        ("      wander_knot_s: 30.0", "      wander_knt_s: 30.0", "vehicles[0].motion.wander_knt_s"),
        ("duration_s: 398.5", "duraton_s: 398.5", "duraton_s"),
        ("      rate_hz: 1.0", "      rate_hz: 0", "vehicles[0].camera.rate_hz"),
        ("      rate_hz: 1.0", "      rate_hz: quick", "vehicles[0].camera.rate_hz"),
        ("drop_prob: 0.0", "drop_prob: -0.2", "link.drop_prob"),
    ],
    ids=["typo in motion", "typo at top level", "camera rate 0", "camera rate not a number", "negative drop_prob"],
)
def test_bad_scenario_file_exits_1_naming_file_line_and_key(old, new, key, tmp_path, capsys):
    scen, line = _edited_ft1(tmp_path, old, new)
    out_dir = tmp_path / "f"
    rc, out, err = run(capsys, "simulate", "--preset", scen, "--out", out_dir, "--no-images", "--quiet")
    assert rc == 1 and out == ""
    assert f"{scen}:{line}: {key}:" in err, err
    assert not out_dir.exists()


def _bad_gnss_scenario(tmp_path: Path) -> tuple[Path, int]:
    text = data_path("scenarios", "canyon.yaml").read_text(encoding="utf-8")
    old = "gnss: {mask: canyon, multipath_scale: 2.0}"
    assert old in text
    text = text.replace(old, "gnss: {mask: canyon, multipath_scal: 2.0}")
    p = tmp_path / "bad_canyon.yaml"
    p.write_text(text, encoding="utf-8")
    return p, next(i for i, ln in enumerate(text.splitlines(), 1) if "multipath_scal:" in ln)


def test_bad_receiver_key_is_named(tmp_path, capsys):
    scen, line = _bad_gnss_scenario(tmp_path)
    rc, out, err = run(capsys, "simulate", "--preset", scen, "--out", tmp_path / "f", "--duration", 10, "--no-images")
    assert rc == 1 and f"{scen}:{line}: vehicles[0].gnss.multipath_scal: unknown key" in err
    assert not (tmp_path / "f").exists()


def test_failed_simulation_leaves_no_partial_folder(tmp_path, capsys):
    scen, _ = _bad_gnss_scenario(tmp_path)
    rc, _, _ = run(capsys, "simulate", "--preset", scen, "--out", tmp_path / "f", "--duration", 10, "--no-images")
    assert rc == 1
    assert not (tmp_path / "f.partial").exists()


# ------------------------------------------------------------------------------ stats
def test_stats_json_prints_the_acceptance_keys(ft1_dir, capsys):
    rc, out, err = run(capsys, "stats", ft1_dir, "--json")
    assert rc == 0
    st = one_json_object(out)
    assert set(STATS_KEYS) <= set(st)
    assert all(isinstance(st[k], (int, float)) and not isinstance(st[k], bool) for k in STATS_KEYS)
    for k in ("N", "N_IN", "N_OUT", "turns"):
        assert isinstance(st[k], int)
    ref = flight_statistics(ft1_dir)
    assert st == pytest.approx({k: ref[k] for k in st})


def test_stats_table_goes_to_stderr(ft1_dir, capsys):
    rc, out, err = run(capsys, "stats", ft1_dir)
    assert rc == 0 and out == "" and "N_IN" in err and "det_pred_u_std_px" in err


def test_stats_other_tracker_target_and_bad_ones(canyon_dir, ft1_dir, capsys):
    rc, out, _ = run(capsys, "stats", canyon_dir, "--json", "--tracker", "son", "--target", "father")
    assert rc == 0 and one_json_object(out)["N"] == 300
    rc, out, err = run(capsys, "stats", ft1_dir, "--json", "--tracker", "deputy1")
    assert rc == 1 and out == "" and "--tracker deputy1" in err
    rc, _, err = run(capsys, "stats", ft1_dir, "--target", "nobody")
    assert rc == 1 and "--target nobody" in err


def test_stats_of_a_folder_that_is_no_flight(tmp_path, capsys):
    rc, out, err = run(capsys, "stats", tmp_path / "nothing", "--json")
    assert rc == 1 and out == "" and "nothing" in err


# ------------------------------------------------------------------------------ validate
def test_validate_a_good_flight(short_dir, capsys):
    rc, out, err = run(capsys, "validate", short_dir)
    assert rc == 0 and out == "" and "valid" in err
    rc, out, _ = run(capsys, "validate", short_dir, "--json")
    s = one_json_object(out)
    assert rc == 0 and s["valid"] is True and set(s["vehicles"]) == {"son", "father"}
    assert s["vehicles"]["son"]["streams"]["imu0"]["rate_hz"] == pytest.approx(100.0)


def _replace_line(path: Path, lineno: int, fn) -> None:
    lines = path.read_text(encoding="utf-8").splitlines(keepends=True)
    lines[lineno - 1] = fn(lines[lineno - 1])
    path.write_text("".join(lines), encoding="utf-8")


def _set_field(path: Path, lineno: int, col: int, value: str) -> None:
    def edit(line: str) -> str:
        f = line.rstrip("\n").split(",")
        f[col] = value
        return ",".join(f) + "\n"

    _replace_line(path, lineno, edit)


def _swap_lines(path: Path, a: int, b: int) -> None:
    lines = path.read_text(encoding="utf-8").splitlines(keepends=True)
    lines[a - 1], lines[b - 1] = lines[b - 1], lines[a - 1]
    path.write_text("".join(lines), encoding="utf-8")


def _drop_last_field(line: str) -> str:
    return line.rstrip("\n").rsplit(",", 1)[0] + "\n"


def _drop_yaml_key(path: Path, key: str) -> None:
    text = path.read_text(encoding="utf-8")
    kept = [ln for ln in text.splitlines(keepends=True) if not ln.startswith(f"{key}:")]
    assert len(kept) < len(text.splitlines())
    path.write_text("".join(kept), encoding="utf-8")


#: (id, breakage applied to a copy of the flight, texts the error must contain)
FAULTS = [
    ("missing file", lambda r: (r / "son/mag0/data.csv").unlink(), ["son/mag0/data.csv", "missing"]),
    ("not a number", lambda r: _set_field(r / "son/imu0/data.csv", 7, 1, "abc"), ["son/imu0/data.csv:7", "w_x"]),
    ("NaN", lambda r: _set_field(r / "father/gnss0/fix.csv", 4, 3, "nan"), ["father/gnss0/fix.csv:4", "'h'"]),
    ("non-monotonic time", lambda r: _swap_lines(r / "son/baro0/data.csv", 10, 11), ["son/baro0/data.csv:11"]),
    ("duplicate time", lambda r: _set_field(r / "son/ahrs0/data.csv", 6, 0, (r / "son/ahrs0/data.csv").read_text()
                                            .splitlines()[4].split(",")[0]), ["son/ahrs0/data.csv:6"]),
    ("missing field", lambda r: _replace_line(r / "labels/son/cam0.csv", 3, lambda s: s.rsplit(",", 2)[0] + "\n"),
     ["labels/son/cam0.csv:3"]),
    ("missing column", lambda r: _replace_line(r / "father/imu0/data.csv", 1, _drop_last_field),
     ["father/imu0/data.csv:1", "a_z"]),
    ("sensor.yaml key missing", lambda r: _drop_yaml_key(r / "son/imu0/sensor.yaml", "gyroscope_noise_density"),
     ["son/imu0/sensor.yaml", "gyroscope_noise_density"]),
    ("flight.yaml key missing", lambda r: _drop_yaml_key(r / "flight.yaml", "seed"), ["flight.yaml", "seed"]),
    ("link received before sent", lambda r: _set_field(r / "links/father__son.csv", 5, 1, "999999999999"),
     ["links/father__son.csv:5", "send_t_ns"]),
]


@pytest.mark.parametrize("fault", FAULTS, ids=[f[0] for f in FAULTS])
def test_validate_a_broken_flight_names_file_and_line(fault, short_dir, tmp_path, capsys):
    _, breakage, texts = fault
    root = tmp_path / "flight"
    shutil.copytree(short_dir, root)
    breakage(root)
    rc, out, err = run(capsys, "validate", root)
    assert rc == 1 and out == ""
    assert "error" in err
    for t in texts:
        assert t in err, (t, err)
    rc, out, _ = run(capsys, "validate", root, "--json")
    s = one_json_object(out)
    assert rc == 1 and s["valid"] is False and any(texts[0] in e for e in s["errors"])


def test_validate_a_missing_folder(tmp_path, capsys):
    rc, out, err = run(capsys, "validate", tmp_path / "nowhere")
    assert rc == 1 and out == "" and "nowhere" in err
