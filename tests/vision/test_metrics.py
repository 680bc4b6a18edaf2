"""Tests of vision/metrics.py on hand-made cases, including the paper's own Table 5/8 numbers."""

from __future__ import annotations

import numpy as np
import pytest

from vision.metrics import (
    class_breakdown,
    classify,
    error_stats,
    evaluate,
    evaluate_arrays,
    prediction_error_stats,
)
from vision.tracker import TrackResult

NAN = np.nan


def test_classify_every_case():
    #            CD(in)  CD(out)  MD    FA     WD(both) WD(u only) WD(v only) CD(edge-1e-9)
    declared = [True, False, False, True, True, True, True, True]
    in_fov = [True, False, True, False, True, True, True, True]
    u = [100.0, NAN, NAN, 50.0, 130.0, 125.0, 100.0, 109.999]
    v = [200.0, NAN, NAN, 60.0, 230.0, 201.0, 189.0, 200.0]
    ut = [101.0, NAN, 300.0, NAN, 100.0, 100.0, 100.0, 100.0]
    vt = [199.0, NAN, 300.0, NAN, 200.0, 200.0, 200.0, 200.0]
    c = classify(declared, u, v, in_fov, ut, vt, tau_pix=10.0)
    assert list(c) == ["CD", "CD", "MD", "FA", "WD", "WD", "WD", "CD"]


def test_threshold_is_strict():
    c = classify([True], [110.0], [200.0], [True], [100.0], [200.0], 10.0)
    assert c[0] == "WD"  # "lower than tau_pix" for CD: an error of exactly 10 px is not
    c = classify([True], [105.0], [200.0], [True], [100.0], [200.0], 4.0)
    assert c[0] == "WD"


def test_evaluate_arrays_hand_made():
    # 10 frames: 6 in view (4 CD, 1 MD, 1 WD), 4 out of view (3 correct, 1 FA).
    declared = np.array([1, 1, 1, 1, 0, 1, 0, 0, 0, 1], bool)
    method = np.array(["DET", "TM_IN", "TM_IN", "MF", "NONE", "TM_OUT", "NONE", "NONE", "NONE",
                       "TM_OUT"])
    in_fov = np.array([1, 1, 1, 1, 1, 1, 0, 0, 0, 0], bool)
    ut = np.array([100.0, 101, 102, 103, 104, 105, NAN, NAN, NAN, NAN])
    vt = np.array([200.0, 200, 200, 200, 200, 200, NAN, NAN, NAN, NAN])
    # estimates: errors truth-estimate of +1, -1, +2, 0 on the CD frames, 40 px on the WD one
    u = np.array([99.0, 102, 100, 103, NAN, 145, NAN, NAN, NAN, 400])
    v = np.array([199.0, 201, 199, 200, NAN, 200, NAN, NAN, NAN, 50])
    m = evaluate_arrays(declared, method, u, v, in_fov, ut, vt, n_upd=3)
    assert (m.frames, m.n_in, m.n_out) == (10, 6, 4)
    assert pytest.approx(70.0) == m.CD  # 4 in view + 3 correctly declared out
    assert pytest.approx(10.0) == m.MD and pytest.approx(10.0) == m.FA
    assert pytest.approx(10.0) == m.WD and pytest.approx(20.0) == m.FA_WD
    assert pytest.approx(100.0) == m.CD + m.MD + m.FA + m.WD
    assert m.N_upd == 3 and m.n_err == 4
    du = np.array([1.0, -1.0, 2.0, 0.0])  # truth - estimate, the paper's u_tr - u_pr
    dv = np.array([1.0, -1.0, 1.0, 0.0])
    assert m.err_u_mean_px == pytest.approx(du.mean())
    assert m.err_u_std_px == pytest.approx(du.std(ddof=1))
    assert m.err_v_mean_px == pytest.approx(dv.mean())
    assert m.err_v_std_px == pytest.approx(dv.std(ddof=1))
    # Table 8.
    t8 = m.table8
    assert t8["inside_fov"]["n"] == 6
    assert t8["inside_fov"]["MD"] == pytest.approx(100 / 6)
    assert t8["inside_fov"]["CD_TM_IN"] == pytest.approx(200 / 6)
    assert t8["inside_fov"]["CD_DET"] == pytest.approx(100 / 6)
    assert t8["inside_fov"]["CD_MF"] == pytest.approx(100 / 6)
    assert t8["inside_fov"]["WD_TM_OUT"] == pytest.approx(100 / 6)
    assert t8["outside_fov"]["CD"] == pytest.approx(75.0)
    assert t8["outside_fov"]["FA_TM_OUT"] == pytest.approx(25.0)
    assert {k: t8["all_frames"][k] for k in m.action} == m.action
    assert m.action["TM_IN"] == pytest.approx(100 * 2 / 6)  # 6 declared frames
    assert sum(m.action.values()) == pytest.approx(100.0)
    assert t8["declared_out"]["n"] == 4
    assert t8["declared_out"]["MD"] == pytest.approx(25.0)
    assert t8["declared_out"]["CD"] == pytest.approx(75.0)
    d = m.to_dict()
    assert "classes" not in d and d["CD"] == m.CD
    assert len(m.to_dict(with_classes=True)["classes"]) == 10


def test_reproduces_the_papers_ft1_tables():
    """FT 1 of the paper: 398 frames, 376 in view, 17 MD; TM-IN 227, TM-OUT 37, MF 95 CDs."""
    n_in, n_out = 376, 22
    method = ["TM_IN"] * 227 + ["TM_OUT"] * 37 + ["MF"] * 95 + ["NONE"] * 17 + ["NONE"] * n_out
    declared = np.array([m != "NONE" for m in method])
    in_fov = np.array([True] * n_in + [False] * n_out)
    ut = np.where(in_fov, 300.0, NAN)
    vt = np.where(in_fov, 200.0, NAN)
    u = np.where(declared, 300.5, NAN)
    v = np.where(declared, 199.6, NAN)
    m = evaluate_arrays(declared, method, u, v, in_fov, ut, vt, n_upd=4)
    # Table 5, FT 1: MD 4.27, FA 0, CD 95.73, WD 0.
    assert round(m.MD, 2) == 4.27 and round(m.CD, 2) == 95.73 and m.FA == m.WD == 0.0
    # Table 8: in view MD 4.5, CD TM IN 60.4, CD TM OUT 9.8, CD MF 25.3; out of view CD 100;
    # all frames TM IN 63.2, TM OUT 10.3, MF 26.5; declared out MD 43.6, CD 56.4.
    t8 = m.table8
    assert [round(t8["inside_fov"][k], 1) for k in ("MD", "CD_TM_IN", "CD_TM_OUT", "CD_MF")] \
        == [4.5, 60.4, 9.8, 25.3]
    assert t8["outside_fov"]["CD"] == 100.0
    assert [round(m.action[k], 1) for k in ("TM_IN", "TM_OUT", "MF")] == [63.2, 10.3, 26.5]
    assert t8["declared_out"]["n"] == 39
    assert [round(t8["declared_out"][k], 1) for k in ("MD", "CD")] == [43.6, 56.4]


def test_evaluate_from_track_results():
    def res(status, method, u=NAN, v=NAN, upd=False):
        return TrackResult(0.0, "d", status, method, u=u, v=v, template_updated=upd)

    results = [res("detected", "DET", 10.0, 10.0, True), res("tracked", "TM_IN", 11.0, 10.0),
               res("lost", "NONE"), res("not_in_fov", "NONE"), res("tracked", "MF", 50.0, 50.0)]
    in_fov = [True, True, True, False, False]
    ut = [10.0, 10.0, 10.0, NAN, NAN]
    vt = [10.0, 10.0, 10.0, NAN, NAN]
    m = evaluate(results, in_fov, ut, vt)
    assert m.CD == 60.0 and m.MD == 20.0 and m.FA == 20.0 and m.WD == 0.0
    assert m.N_upd == 1
    assert m.table8["outside_fov"]["FA_MF"] == 50.0
    assert m.err_u_mean_px == pytest.approx(-0.5)


def test_wd_when_far_and_fa_when_absent():
    m = evaluate_arrays([True, True], ["TM_OUT", "TM_IN"], [500.0, 100.0], [100.0, 100.0],
                        [True, False], [100.0, NAN], [100.0, NAN])
    assert m.WD == 50.0 and m.FA == 50.0 and m.FA_WD == 100.0 and m.CD == 0.0
    assert np.isnan(m.err_u_mean_px) and m.n_err == 0


def test_metrics_input_errors():
    with pytest.raises(ValueError, match="in_fov"):
        classify([True], [1.0], [1.0], [True, False], [1.0], [1.0])
    with pytest.raises(ValueError, match="u_true"):
        classify([True], [1.0], [1.0], [True], [NAN], [1.0])
    with pytest.raises(ValueError, match="u/v"):
        classify([True], [NAN], [1.0], [True], [1.0], [1.0])
    with pytest.raises(ValueError, match="tau_pix"):
        classify([True], [1.0], [1.0], [True], [1.0], [1.0], tau_pix=0.0)
    with pytest.raises(ValueError, match="declared"):
        classify([[True]], [1.0], [1.0], [True], [1.0], [1.0])
    with pytest.raises(ValueError, match="in_fov"):
        classify([True], [1.0], [1.0], [0.5], [1.0], [1.0])
    with pytest.raises(ValueError, match="method"):
        evaluate_arrays([True], ["KCF"], [1.0], [1.0], [True], [1.0], [1.0])
    with pytest.raises(ValueError, match="n_upd"):
        evaluate_arrays([True], ["DET"], [1.0], [1.0], [True], [1.0], [1.0], n_upd=-1)
    with pytest.raises(ValueError, match="no frames"):
        evaluate([], [], [], [])


def test_error_stats_sign_and_mask():
    s = error_stats([1.0, 2.0, 3.0], [0.0, 0.0, 0.0], [2.0, 4.0, 100.0], [1.0, 1.0, 1.0],
                    mask=[True, True, False])
    assert s["n"] == 2 and s["err_u_mean_px"] == pytest.approx(1.5)
    assert s["err_u_std_px"] == pytest.approx(np.std([1.0, 2.0], ddof=1))
    assert s["err_v_mean_px"] == 1.0 and s["err_v_std_px"] == 0.0


def test_prediction_error_stats():
    u_pr = np.array([100.0, 110.0, 90.0, 500.0, NAN])
    v_pr = np.array([200.0, 260.0, 180.0, 200.0, 200.0])
    ut = np.full(5, 100.0)
    vt = np.full(5, 200.0)
    in_fov = np.array([True, True, True, False, True])
    p = prediction_error_stats(u_pr, v_pr, ut, vt, in_fov, W_v_det=100, W_u_tr=50, W_v_tr=50)
    # Frames 0-2 count (3 out of view, 4 has no prediction). Errors truth - prediction:
    du = np.array([0.0, -10.0, 10.0])
    dv = np.array([0.0, -60.0, 20.0])
    assert p.n == 3
    assert p.err_u_mean_px == pytest.approx(du.mean())
    assert p.err_u_std_px == pytest.approx(du.std(ddof=1))
    assert p.err_v_mean_px == pytest.approx(dv.mean())
    assert p.err_v_std_px == pytest.approx(dv.std(ddof=1))
    assert p.frac_outside_stripe == pytest.approx(100 / 3)  # |dv| = 60 > 50
    assert p.frac_inside_window == pytest.approx(200 / 3)  # |dv| = 60 > 25
    q = prediction_error_stats(u_pr, v_pr, ut, vt, in_fov)
    assert np.isnan(q.frac_outside_stripe) and np.isnan(q.frac_inside_window)
    assert q.to_dict()["n"] == 3


def test_class_breakdown_by_group_hand_made():
    cls = ["CD", "MD", "CD", "WD", "FA", "CD", "MD", "CD"]
    grp = ["terrain", "terrain", "sky", "terrain", "absent", "absent", "terrain", "sky"]
    out = class_breakdown(cls, grp)
    assert list(out) == ["terrain", "sky", "absent"]  # first appearance
    assert out["terrain"] == {"frames": 4, "CD": 25.0, "MD": 50.0, "FA": 0.0, "WD": 25.0}
    assert out["sky"] == {"frames": 2, "CD": 100.0, "MD": 0.0, "FA": 0.0, "WD": 0.0}
    assert out["absent"] == {"frames": 2, "CD": 50.0, "MD": 0.0, "FA": 50.0, "WD": 0.0}
    # the groups' frames add up to the sequence, and their counts to the sequence's classes
    assert sum(r["frames"] for r in out.values()) == len(cls)
    for c in ("CD", "MD", "FA", "WD"):
        assert sum(r[c] * r["frames"] / 100.0 for r in out.values()) == pytest.approx(cls.count(c))
    # a given order first (groups that do not occur are left out), the rest after
    assert list(class_breakdown(cls, grp, ("sky", "cloud", "terrain"))) == ["sky", "terrain",
                                                                            "absent"]


def test_class_breakdown_of_evaluate_classes():
    m = evaluate_arrays([True, False, True], ["TM_IN", "NONE", "MF"], [1.0, NAN, 50.0],
                        [1.0, NAN, 1.0], [True, True, True], [1.0, 2.0, 1.0], [1.0, 2.0, 1.0])
    out = class_breakdown(m.classes, ["sky", "sky", "cloud"])
    assert out["sky"]["CD"] == 50.0 and out["sky"]["MD"] == 50.0 and out["cloud"]["WD"] == 100.0


@pytest.mark.parametrize("cls, grp, msg", [
    (["CD", "XX"], ["a", "b"], "not in"),
    (["CD", "MD"], ["a"], "groups: expected shape"),
    ([["CD"]], [["a"]], "1-D"),
])
def test_class_breakdown_input_errors(cls, grp, msg):
    with pytest.raises(ValueError, match=msg):
        class_breakdown(cls, grp)
