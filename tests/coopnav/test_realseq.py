"""``coopnav track-sequence``: real footage with ground-truth boxes and simulated hints.

A tiny synthetic recording (a bright blob drifting over a dark, noisy sky, burned-in text in
the top rows) is written as an image folder and as a video; the real Anti-UAV sequences are
used only by an optional test that skips when ``../shared/data/antiuav-ir`` is absent.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from coopnav.cli import main
from coopnav.pipeline.realseq import (
    C_BC_FORWARD,
    HINT_PROFILES,
    gm_time_constant,
    open_frames,
    overlay_mask,
    read_ground_truth,
    replay_params,
    replay_window_px,
    run_sequence,
    sequence_camera,
    simulate_hints,
    truth_centres,
)
from vision.hints import predict_detection
from vision.params import TrackerParams

REAL = Path(__file__).resolve().parents[3] / "shared" / "data" / "antiuav-ir"
W, H, N = 320, 256, 40


def _make_sequence(root: Path, bright: bool = True, seed: int = 0):
    """Frames with a 12x8 px blob moving right and down; returns (folder, gt xywh)."""
    rng = np.random.default_rng(seed)
    frames, boxes = [], []
    yy, xx = np.mgrid[0:H, 0:W]
    for k in range(N):
        cx, cy = 100.0 + 2.3 * k, 150.0 + 0.7 * k
        img = 90.0 + 20.0 * (yy / H) + rng.normal(0.0, 2.0, (H, W))
        blob = np.exp(-(((xx - cx) / 4.0) ** 2 + ((yy - cy) / 2.6) ** 2))
        img += (110.0 if bright else -70.0) * blob
        img = np.clip(img, 0, 255).astype(np.uint8)
        cv2.putText(img, f"T {k:03d} AZ 271.0", (5, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.7, 255, 2)
        frames.append(img)
        boxes.append((cx - 6.0 + 0.5, cy - 4.0 + 0.5, 12.0, 8.0))
    d = root / ("bright" if bright else "dark")
    d.mkdir()
    for k, img in enumerate(frames):
        cv2.imwrite(str(d / f"{k:05d}.png"), img)
    gt = root / f"gt_{d.name}.txt"
    gt.write_text("\n".join(" ".join(f"{v:.2f}" for v in b) for b in boxes) + "\n")
    return d, gt, np.array(boxes), frames


@pytest.fixture()
def seq(tmp_path):
    return _make_sequence(tmp_path)


# ------------------------------------------------------------------ ground truth and frames
def test_read_ground_truth_formats_and_errors(tmp_path):
    p = tmp_path / "gt.txt"
    p.write_text("10 20 12 8\n\n5,6,0,3  # empty box\n")
    b = read_ground_truth(p)
    np.testing.assert_allclose(b[0], (10, 20, 12, 8))
    assert np.all(np.isnan(b[1])) and np.all(np.isnan(b[2]))
    y = tmp_path / "y.txt"
    y.write_text("0 0.5 0.25 0.1 0.2\n")
    np.testing.assert_allclose(read_ground_truth(y, "yolo", (200, 100))[0], (90, 15, 20, 20))
    p.write_text("1 2 3\n")
    with pytest.raises(ValueError, match=r"gt.txt:1: expected 4"):
        read_ground_truth(p)
    p.write_text("1 2 x 4\n")
    with pytest.raises(ValueError, match=r"gt.txt:1: not numbers"):
        read_ground_truth(p)
    with pytest.raises(ValueError, match="image size"):
        read_ground_truth(y, "yolo")
    with pytest.raises(ValueError, match="cannot read"):
        read_ground_truth(tmp_path / "missing.txt")
    with pytest.raises(ValueError, match="gt-format"):
        read_ground_truth(p, "coco")


def test_open_frames_folder_video_and_errors(seq, tmp_path):
    d, _, _, frames = seq
    src = open_frames(d)
    assert (src.count, src.size, src.fps) == (N, (W, H), 25.0)
    got = list(src)
    np.testing.assert_array_equal(got[3], frames[3])
    vid = tmp_path / "v.avi"
    wr = cv2.VideoWriter(str(vid), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (W, H))
    if not wr.isOpened():
        pytest.skip("this OpenCV build cannot write MJPG")
    for f in frames:
        wr.write(cv2.cvtColor(f, cv2.COLOR_GRAY2BGR))
    wr.release()
    v = open_frames(vid)
    assert v.count == N and v.size == (W, H) and v.fps == pytest.approx(10.0)
    first = next(iter(v))
    assert first.shape == (H, W) and abs(float(first.mean()) - float(frames[0].mean())) < 3
    with pytest.raises(ValueError, match="no such"):
        open_frames(tmp_path / "nope.avi")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no image"):
        open_frames(tmp_path / "empty")


def test_overlay_mask_finds_the_static_text_not_the_target(seq):
    d, _, boxes, _ = seq
    m = overlay_mask(open_frames(d), 20)
    assert m[5:35, 5:200].any() and not m[60:, :].any()


# ------------------------------------------------------------------ simulated hints
def test_gm_time_constant_of_the_paper_tables():
    (_, sd_u, _, sd_v), (s4_u, s4_v) = HINT_PROFILES["ft1"]
    assert gm_time_constant(sd_u, s4_u) == pytest.approx(137.6, rel=0.01)
    assert gm_time_constant(sd_v, s4_v) == pytest.approx(11.96, rel=0.01)
    assert math.isinf(gm_time_constant(10.0, 0.0))
    with pytest.raises(ValueError):
        gm_time_constant(0.0, 1.0)


def test_simulated_hints_follow_tables_3_and_4():
    cam = sequence_camera(640, 512)
    n, fps = 20000, 1.0
    boxes = np.tile([300.0, 250.0, 15.0, 10.0], (n, 1))
    h = simulate_hints(boxes, cam, fps, np.random.default_rng(3), "ft1")
    (mu_u, sd_u, mu_v, sd_v), (s4_u, s4_v) = HINT_PROFILES["ft1"]
    e = h.err_uv
    # Long-run statistics of the Gauss-Markov errors (the u process has a 138 s memory, so
    # 20000 s hold ~70 independent samples of it).
    assert abs(e[:, 0].mean() - mu_u) < 0.3 * sd_u and abs(e[:, 1].mean() - mu_v) < 3.0
    assert e[:, 0].std() == pytest.approx(sd_u, rel=0.3)
    assert e[:, 1].std() == pytest.approx(sd_v, rel=0.1)
    d = np.diff(e, axis=0)  # 1-s changes: Table 4
    assert d[:, 0].std() == pytest.approx(s4_u, rel=0.05)
    assert d[:, 1].std() == pytest.approx(s4_v, rel=0.05)
    # The hinted attitude really puts the prediction at truth − error (eqs. 1-2).
    tc = truth_centres(boxes[:5])
    for i in range(5):
        p = predict_detection(h.rho_n[i], h.C_nb[i], C_BC_FORWARD, cam)
        np.testing.assert_allclose(tc[i] - (p.u_pr, p.v_pr), e[i], atol=0.03 * abs(e[i]).max()
                                   + 0.5)
    # Range from the box width: f * 0.8 m / 15 px = 53.3 m (3 % noise).
    assert np.median(h.range_m) == pytest.approx(1000.0 * 0.8 / 15.0, rel=0.01)
    with pytest.raises(ValueError, match="hint-profile"):
        simulate_hints(boxes[:3], cam, fps, np.random.default_rng(0), "ft9")


# ------------------------------------------------------------------ the runner
@pytest.mark.parametrize("bright", [True, False])
def test_run_sequence_tracks_a_bright_or_dark_target(tmp_path, bright):
    d, gt, boxes, _ = _make_sequence(tmp_path, bright=bright, seed=1)
    out = tmp_path / "res.csv"
    results, m = run_sequence(d, gt, seed=2, mask_top=40, out=out)
    assert len(results) == N and m["frames"] == N - 1
    assert results[0].detail.endswith(":start")
    assert m["CD"] == 100.0 and m["FA_WD"] == 0.0, [r.detail for r in results]
    assert abs(m["err_u_mean_px"]) < 1.0 and abs(m["err_v_mean_px"]) < 1.0
    assert m["fps"] > 0 and out.exists()
    pol = "bright" if bright else "dark"
    assert any(f"({pol}" in r.detail or r.method == "TM_IN" for r in results[1:])
    # Same seed, same result.
    _, m2 = run_sequence(d, gt, seed=2, mask_top=40)
    assert m2["CD"] == m["CD"] and m2["err_u_std_px"] == m["err_u_std_px"]


def test_run_sequence_failure_paths(tmp_path, seq):
    d, gt, _, _ = seq
    # Unreadable frames mid-sequence: a row with the reason, no exception.
    (d / "00010.png").write_bytes(b"garbage")
    results, m = run_sequence(d, gt, mask_top=40)
    assert results[10].reason == "unreadable_frame" and m["frames"] == N - 1
    # Ground truth longer than the sequence, a missing first box.
    long = tmp_path / "long.txt"
    long.write_text(gt.read_text() * 2)
    with pytest.raises(ValueError, match="ground-truth lines"):
        run_sequence(d, long)
    nofirst = tmp_path / "nofirst.txt"
    nofirst.write_text("0 0 0 0\n" + "\n".join(gt.read_text().splitlines()[1:]) + "\n")
    with pytest.raises(ValueError, match="first frame needs a box"):
        run_sequence(d, nofirst)
    with pytest.raises(ValueError, match="max_frames"):
        run_sequence(d, gt, max_frames=1)
    # Target absent in the truth for a while: the frames count as absent, not as errors.
    gap = tmp_path / "gap.txt"
    lines = gt.read_text().splitlines()
    gap.write_text("\n".join(lines[:20] + ["0 0 0 0"] * 5 + lines[25:]) + "\n")
    _, mg = run_sequence(d, gap, mask_top=40)
    assert mg["n_out"] == 5


# ------------------------------------------------------------------ replay parameters
def test_replay_window_covers_the_one_frame_hint_error():
    # ft1: Table 4's 28.3 x 11.7 px per second, a random walk: 5.66 x 2.34 px per frame at
    # 25 fps; +-4 sigma -> 22.6 and 9.4 px half-widths.
    assert replay_window_px("ft1", 25.0) == (46, 20)
    assert replay_window_px("ft3", 25.0) == (22, 18)
    # Never narrower than the target's box, never wider than the paper's 50 px.
    assert replay_window_px("ft1", 25.0, (15.0, 30.0)) == (46, 30)
    assert replay_window_px("ft1", 1.0) == (50, 50)
    with pytest.raises(ValueError, match="hint-profile"):
        replay_window_px("ft9", 25.0)
    with pytest.raises(ValueError, match="fps"):
        replay_window_px("ft1", 0.0)


def test_replay_params_fill_only_what_the_caller_left_at_default():
    from vision.params import TrackerParams

    dark = np.full((16, 20), 120.0, np.float32)
    dark[5:11, 6:14] = 60.0
    p = replay_params(TrackerParams(), 25.0, "ft1", dark, (0, 0, 12, 8))
    assert (p.hat_shape, p.tr_anchor, p.polarity, p.W_u_tr, p.W_v_tr, p.tr_register) == (
        "lines", True, "dark", 46, 20, False)
    mine = TrackerParams(polarity="both", W_u_tr=60, tau_det=0.8)
    q = replay_params(mine, 25.0, "ft1", dark, (0, 0, 12, 8))
    assert (q.polarity, q.W_u_tr, q.W_v_tr, q.tau_det) == ("both", 60, 50, 0.8)
    # An unclear first template leaves the automatic polarity.
    flat = np.random.default_rng(0).normal(100.0, 1.0, (16, 20)).astype(np.float32)
    assert replay_params(TrackerParams(), 25.0, "ft1", flat).polarity == "auto"
    # A value the caller set explicitly is kept even where it equals the default (--set hat_shape=rect).
    d = TrackerParams()
    k = replay_params(d, 25.0, "ft1", dark, (0, 0, 12, 8), keep={"hat_shape", "W_v_tr", "tr_register"})
    assert (k.hat_shape, k.tr_anchor, k.W_u_tr, k.W_v_tr) == (d.hat_shape, True, d.W_u_tr, d.W_v_tr)
    assert k.tr_register is True  # --set tr_register=true on a replay is kept


def test_track_sequence_cli_keeps_an_explicit_default(tmp_path, monkeypatch):
    import coopnav.pipeline.realseq as rs
    from coopnav.cli import main

    seen = {}

    def fake_run_sequence(*a, **kw):
        seen.update(kw)
        return [], {}

    monkeypatch.setattr(rs, "run_sequence", fake_run_sequence)
    main(["track-sequence", str(tmp_path), "--gt", str(tmp_path / "gt.txt"), "--set", "hat_shape=rect",
          "--set", "N_d=4", "--json"])
    assert seen["explicit"] == {"hat_shape", "N_d"} and seen["set_rate"] is True


def test_frame_counts_follow_the_rate_unless_set():
    from coopnav.pipeline.realseq import rate_params
    from vision.params import TrackerParams

    p = TrackerParams()
    assert (p.N_d, p.mf_chain_n) == (3, 1)  # the paper's 1 Hz
    q = rate_params(p, 30.0)
    assert (q.N_d, q.mf_chain_n) == (90, 30)  # 3 s of coasting, 1 s of MF fixes alone
    r = rate_params(p.replace(N_d=4, mf_chain_n=2), 30.0, keep={"N_d", "mf_chain_n"})
    assert (r.N_d, r.mf_chain_n) == (4, 2)
    assert rate_params(p.replace(N_d=4), 30.0, keep={"N_d"}).mf_chain_n == 30
    assert p.for_rate(0.5).mf_chain_n == 1 and p.for_rate(10.0, mf_chain_s=0.5).mf_chain_n == 5
    with pytest.raises(ValueError, match="mf_chain_s"):
        p.for_rate(1.0, mf_chain_s=0.0)


def _make_pole_sequence(root: Path, bright: bool, n: int = 60):
    """A 12x8 px target crossing a 6-px pole of the same polarity (a mast in the sky)."""
    rng = np.random.default_rng(5)
    yy, xx = np.mgrid[0:H, 0:W]
    d = root / f"pole_{bright}"
    d.mkdir()
    boxes = []
    sign = 1.0 if bright else -1.0
    for k in range(n):
        cx, cy = 110.0 + 2.0 * k, 150.0 + 0.3 * k
        img = 90.0 + 20.0 * (yy / H) + rng.normal(0.0, 2.0, (H, W))
        img[:, 176:182] += 60.0 if bright else -50.0
        img += 45.0 * sign * np.exp(-(((xx - cx) / 4.0) ** 2 + ((yy - cy) / 2.6) ** 2))
        img = np.clip(img, 0, 255).astype(np.uint8)
        cv2.putText(img, f"T {k:03d}", (5, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.7, 255, 2)
        cv2.imwrite(str(d / f"{k:05d}.png"), img)
        boxes.append((cx - 6.0 + 0.5, cy - 4.0 + 0.5, 12.0, 8.0))
    gt = root / f"gt_pole_{bright}.txt"
    gt.write_text("\n".join(" ".join(f"{v:.2f}" for v in b) for b in boxes) + "\n")
    return d, gt


@pytest.mark.parametrize("bright", [True, False])
def test_replay_tracks_a_target_across_a_pole(tmp_path, bright):
    d, gt = _make_pole_sequence(tmp_path, bright)
    _, m = run_sequence(d, gt, seed=1, mask_top=40)
    assert m["params"]["hat_shape"] == "lines" and m["params"]["tr_anchor"] is True
    assert m["params"]["polarity"] == ("bright" if bright else "dark")
    assert m["CD"] == 100.0 and m["FA_WD"] == 0.0
    # The paper's settings (rectangle everywhere, no anchor, 50 px window) lose it on the
    # pole ...
    _, m0 = run_sequence(d, gt, seed=1, mask_top=40, replay_defaults=False,
                         params=TrackerParams(tr_hat_shape="rect"))
    assert m0["params"]["hat_shape"] == "rect" and m0["params"]["W_v_tr"] == 50
    assert m0["CD"] < 97.0
    # ... the tracker's defaults, whose TM-inside uses line elements (tr_hat_shape), do not
    _, m1 = run_sequence(d, gt, seed=1, mask_top=40, replay_defaults=False)
    assert m1["params"]["hat_shape"] == "rect" and TrackerParams().tr_hat_shape == "lines"
    assert m1["CD"] == 100.0 and m1["FA_WD"] == 0.0


def test_cli_track_sequence(seq, capsys):
    d, gt, _, _ = seq
    rc = main(["track-sequence", str(d), "--gt", str(gt), "--json", "--mask-top", "40",
               "--set", "tau_tr_in=0.8", "--max-frames", "20"])
    m = json.loads(capsys.readouterr().out)
    assert rc == 0 and m["frames"] == 19 and m["CD"] == 100.0
    rc = main(["track-sequence", str(d), "--gt", str(d / "nope.txt")])
    assert rc == 1 and "ground truth" in capsys.readouterr().err


@pytest.mark.skipif(not REAL.is_dir(), reason=f"real sequences absent ({REAL})")
def test_real_sequence_start():
    video, gt = REAL / "seq05.avi", REAL / "seq05_gt.txt"
    _, m = run_sequence(video, gt, max_frames=150)
    assert m["frames"] == 149 and m["CD"] >= 95.0 and m["FA_WD"] <= 1.0


@pytest.mark.skipif(not REAL.is_dir(), reason=f"real sequences absent ({REAL})")
def test_real_sequence_pole_crossing():
    # seq40: the target crosses a bright pole (frames ~540-590); the paper's settings lose
    # it there for ~2 s (91 % CD over the first 600 frames), the replay's keep it (99 %).
    video, gt = REAL / "seq40.avi", REAL / "seq40_gt.txt"
    _, m = run_sequence(video, gt, max_frames=600)
    assert m["CD"] >= 97.0 and m["FA_WD"] <= 1.0
