"""tools/target_visibility.py: the target's contrast against its window's clutter."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from coopnav.cli import main as coopnav_main
from coopnav.sim.simulate import simulate_flight
from vision.params import TrackerParams

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "vision"))
from vision_synth import background, compose  # noqa: E402


@pytest.fixture(scope="module")
def tool():
    spec = importlib.util.spec_from_file_location("target_visibility",
                                                  ROOT / "tools" / "target_visibility.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _frame(target_contrast: float, clutter_contrast: float):
    rng = np.random.default_rng(4)
    bg = background((200, 300), rng, 170.0, 0.0)
    img = compose(bg, [(150.0, 100.0)], rng, (10.0, 7.0), contrast=target_contrast, noise=2.0)
    if clutter_contrast:
        img = img + compose(np.zeros_like(bg), [(165.0, 112.0)], np.random.default_rng(5),
                            (10.0, 7.0), contrast=clutter_contrast, noise=0.0, kind="ellipse")
    return np.clip(img, 0, 255).astype(np.uint8)


def test_window_visibility_measures_target_and_clutter(tool):
    p = TrackerParams()
    snr, clutter = tool.window_visibility(_frame(-80.0, -20.0), 150.0, 100.0, (10.0, 7.0),
                                          "dark", p)
    assert snr > 3.0 * clutter > 0  # a strong target beside a faint blob
    snr2, clutter2 = tool.window_visibility(_frame(-20.0, -80.0), 150.0, 100.0, (10.0, 7.0),
                                            "dark", p)
    assert clutter2 > snr2 > 0  # the same two with their contrasts swapped
    assert clutter2 == pytest.approx(snr, rel=0.25) and snr2 == pytest.approx(clutter, rel=0.25)
    # a bright target is invisible to the bottom-hat, seen by the top-hat
    bright = _frame(80.0, 0.0)
    assert tool.window_visibility(bright, 150.0, 100.0, (10.0, 7.0), "bright", p)[0] > 10 * max(
        tool.window_visibility(bright, 150.0, 100.0, (10.0, 7.0), "dark", p)[0], 1.0)
    # the window must lie inside the image
    assert tool.window_visibility(bright, 10.0, 100.0, (10.0, 7.0), "dark", p) is None


def test_summary_groups_by_background_and_class(tool):
    rows = [{"background": "terrain", "cls": "MD", "snr": 5.0, "clutter": 9.0},
            {"background": "terrain", "cls": "MD", "snr": 11.0, "clutter": 9.0},
            {"background": "sky", "cls": "CD", "snr": 40.0, "clutter": 5.0},
            {"background": "terrain", "cls": "CD", "snr": 15.0, "clutter": 10.0}]
    out = tool.summarize(rows)
    assert list(out) == ["sky CD", "terrain CD", "terrain MD"]
    assert out["terrain MD"] == {"frames": 2, "snr_median": 8.0, "clutter_median": 9.0,
                                 "strongest_pct": 50.0}


def test_on_a_tracked_flight(tool, tmp_path, capsys):
    fl = tmp_path / "ft1"
    simulate_flight("ft1", fl, seed=9101, duration_s=20.0, progress=False)
    assert coopnav_main(["track", str(fl), "--json", "--quiet"]) == 0
    track = json.loads(capsys.readouterr()[0])
    assert tool.main([str(fl), "--json"]) == 0
    summ = json.loads(capsys.readouterr()[0])
    # every frame with the target present and its window inside the image, by class
    n_cd = sum(r["frames"] for k, r in summ.items() if k.endswith(" CD"))
    present_cd = track["n_in"] - round(track["MD"] * track["frames"] / 100) - round(
        track["WD"] * track["frames"] / 100)
    assert 0 < n_cd <= present_cd
    assert all(r["snr_median"] > r["clutter_median"] for k, r in summ.items() if k.startswith("sky"))
    # a missing results file is named, not a traceback
    assert tool.main([str(fl), "--track-csv", "results/nope.csv"]) == 2
    assert "nope.csv" in capsys.readouterr()[1]
    # a results file of other frames (here: its last row dropped) is named with the target
    lines = (fl / "results" / "track.csv").read_text().splitlines(keepends=True)
    (fl / "results" / "short.csv").write_text("".join(lines[:-1]))
    assert tool.main([str(fl), "--track-csv", "results/short.csv"]) == 2
    err = capsys.readouterr()[1]
    assert "short.csv: the rows of target 'deputy1' do not match the frames" in err
