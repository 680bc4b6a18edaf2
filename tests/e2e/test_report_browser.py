"""The report renders in a real browser with every figure (headless Chromium).

Skipped when ``/usr/bin/chromium`` is absent (Debian: ``apt-get install -y chromium``). The page's
inline script records how many figures the browser decoded (``data-figures-loaded``) next to how
many there are (``data-figures``); ``--dump-dom`` returns the DOM after it ran. A screenshot then
checks that the page is drawn (not blank) at a desktop width.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = Path("/usr/bin/chromium")
pytestmark = pytest.mark.skipif(not CHROMIUM.exists(),
                                reason="/usr/bin/chromium is absent (Debian: apt-get install -y chromium)")


def _chromium(tmp_path: Path, name: str, *args: str) -> subprocess.CompletedProcess:
    profile = tmp_path / f"profile-{name}"  # a fresh profile per start
    cmd = [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
           "--disable-component-update", "--disable-sync", "--no-first-run", f"--user-data-dir={profile}",
           "--virtual-time-budget=10000", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=180, stdin=subprocess.DEVNULL)


@pytest.fixture(scope="module")
def report(tmp_path_factory) -> tuple[Path, dict]:
    from coopnav.pipeline.run import run_pipeline
    from coopnav.report import build_report
    from coopnav.sim.simulate import simulate_flight

    base = tmp_path_factory.mktemp("browser")
    simulate_flight("ft1", base / "ft1", seed=841, duration_s=90.0, images=False, progress=False)
    simulate_flight("canyon", base / "canyon", seed=842, duration_s=90.0, images=False, progress=False)
    run_pipeline(base / "ft1", "chief", ["ekf"], ["gnss-ins-mag", "los-cdgps"], progress=False)
    run_pipeline(base / "canyon", "son", ["ekf"], ["ins+pr2", "ins+los+pr2"], progress=False)
    summ = build_report([base / "ft1", base / "canyon"], base / "report")
    return base / "report" / "report.html", summ


def test_every_figure_is_decoded_by_the_browser(report, tmp_path):
    page, summ = report
    r = _chromium(tmp_path, "dom", "--dump-dom", page.as_uri())
    assert r.returncode == 0, r.stderr[-2000:]
    body = re.search(r"<body[^>]*>", r.stdout)
    assert body, r.stdout[:500]
    n = int(re.search(r'data-figures="(\d+)"', body.group(0)).group(1))
    loaded = int(re.search(r'data-figures-loaded="(\d+)"', body.group(0)).group(1))
    assert n == len(summ["figures"]) >= 7
    assert loaded == n


def test_screenshot_shows_the_page(report, tmp_path):
    import cv2

    page, _ = report
    shot = tmp_path / "shot.png"
    r = _chromium(tmp_path, "shot", "--hide-scrollbars", "--window-size=1200,3000", f"--screenshot={shot}",
                  page.as_uri())
    assert r.returncode == 0 and shot.is_file(), r.stderr[-2000:]
    img = cv2.imread(str(shot), cv2.IMREAD_GRAYSCALE)
    assert img is not None and img.shape == (3000, 1200)
    ink = img < 200
    assert 0.02 < float(ink.mean()) < 0.6  # text, tables and plots drawn on a white page
    # the plots' coloured lines are there (not only text): count saturated pixels
    col = cv2.imread(str(shot), cv2.IMREAD_COLOR).astype(int)
    sat = (col.max(axis=2) - col.min(axis=2)) > 60
    assert int(sat.sum()) > 2000
    assert float(np.std(img)) > 10.0
