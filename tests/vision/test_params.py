"""Tests of vision/params.py: the paper's defaults, validation, CLI-style overrides."""

from __future__ import annotations

import dataclasses

import pytest

from vision.params import TrackerParams


def test_defaults_are_the_papers_settings():
    p = TrackerParams()
    # Section 5.4 / Table 5: thresholds 0.86, tau_upd 0.87, stripe 100 px, window 50x50, tau_pix 10.
    assert (p.tau_det, p.tau_tr_in, p.tau_tr_out, p.tau_upd) == (0.86, 0.86, 0.86, 0.87)
    assert (p.W_v_det, p.W_u_tr, p.W_v_tr) == (100, 50, 50)
    assert p.tau_pix == 10.0
    assert 6.0 <= p.n_BH <= 8.0
    assert p.target_span_m == 0.8
    assert p.polarity == "auto" and p.recenter == "anchor"
    assert p.N_d == 3


def test_frozen():
    p = TrackerParams()
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.tau_det = 0.5  # type: ignore[misc]


def test_replace_from_strings_parses_each_type():
    p = TrackerParams().replace_from_strings(
        ["tau_det=0.81", "W_v_det=120", "W_u_tr=60.0", "polarity=both", "scale_adapt=false",
         "tr_relative_motion=YES", " n_BH = 7 "])
    assert p.tau_det == 0.81 and isinstance(p.tau_det, float)
    assert p.W_v_det == 120 and isinstance(p.W_v_det, int)
    assert p.W_u_tr == 60 and isinstance(p.W_u_tr, int)
    assert p.polarity == "both"
    assert p.scale_adapt is False and p.tr_relative_motion is True
    assert p.n_BH == 7.0
    # The original is untouched.
    assert TrackerParams().tau_det == 0.86


def test_replace_from_strings_empty_is_identity():
    assert TrackerParams().replace_from_strings([]) == TrackerParams()


@pytest.mark.parametrize(
    "item, words",
    [
        ("tau_dett=0.8", ["tau_dett", "unknown", "tau_det"]),
        ("tau_det", ["tau_det", "key=value"]),
        ("tau_det=abc", ["tau_det", "abc"]),
        ("tau_det=nan", ["tau_det", "finite"]),
        ("tau_det=1.5", ["tau_det", "[-1, 1]"]),
        ("W_v_det=100.5", ["W_v_det", "integer"]),
        ("W_v_det=0", ["W_v_det", "> 0"]),
        ("N_d=-1", ["N_d"]),
        ("polarity=purple", ["polarity", "purple"]),
        ("subpixel=cubic", ["subpixel", "cubic"]),
        ("scale_adapt=maybe", ["scale_adapt", "maybe"]),
        ("se_scale=0.5", ["se_scale"]),
        ("scale_tol=-0.1", ["scale_tol"]),
        ("reg_patch_w=2", ["reg_patch_w", ">= 3"]),
        ("reg_radius_px=1", ["reg_radius_px", ">= 3/3/2"]),
        ("reg_prior_px=0", ["reg_prior_px", "> 0"]),
        ("reg_min_score=-0.1", ["reg_min_score"]),
        ("mf_near_snr=-1", ["mf_near_snr"]),
        ("mf_near_chain=-1", ["mf_near_chain"]),
        ("tr_register=sometimes", ["tr_register", "sometimes"]),
        ("reg_lock_px=-1", ["reg_lock_px", ">= 0"]),
        ("reg_lock_sigma_px=-0.5", ["reg_lock_sigma_px", ">= 0"]),
        ("reg_lock_n=0", ["reg_lock_n", "> 0"]),
        ("det_full_after=-2", ["det_full_after", ">= 0"]),
        ("tr_rel_align=perhaps", ["tr_rel_align", "perhaps"]),
    ],
)
def test_replace_from_strings_errors_name_the_key(item, words):
    with pytest.raises(ValueError) as exc:
        TrackerParams().replace_from_strings([item])
    msg = str(exc.value)
    for w in words:
        assert w in msg, (w, msg)


def test_constructor_validates():
    with pytest.raises(ValueError, match="N_d"):
        TrackerParams(N_d=0)
    with pytest.raises(ValueError, match="W_v_det"):
        TrackerParams(W_v_det=100.5)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="tau_upd"):
        TrackerParams(tau_upd=float("nan"))
    with pytest.raises(ValueError, match="scale_adapt"):
        TrackerParams(scale_adapt=1)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="unknown"):
        TrackerParams().replace(taudet=0.5)


def test_for_rate_scales_track_deletion():
    p = TrackerParams()
    assert p.for_rate(1.0).N_d == 3
    assert p.for_rate(30.0).N_d == 90
    assert p.for_rate(0.5).N_d == 2
    assert p.for_rate(10.0, coast_s=1.0).N_d == 10
    assert p.for_rate(30.0).tau_det == p.tau_det
    with pytest.raises(ValueError, match="rate_hz"):
        p.for_rate(0.0)
    with pytest.raises(ValueError, match="coast_s"):
        p.for_rate(1.0, coast_s=float("inf"))


def test_round_trip_through_dict_and_strings():
    p = TrackerParams(tau_det=0.8, polarity="bright", N_d=5)
    assert TrackerParams.from_mapping(p.to_dict()) == p
    items = [f"{k}={v}" for k, v in p.to_dict().items()]
    assert TrackerParams().replace_from_strings(items) == p


def test_every_parameter_is_in_the_docs_table():
    """docs/vision.md §3 lists every TrackerParams field (the `--set` reference)."""
    from dataclasses import fields
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[2] / "docs" / "vision.md").read_text(encoding="utf-8")
    table = doc.split("## 3. Parameters")[1].split("\n## 4.")[0]
    missing = [f.name for f in fields(TrackerParams) if f"`{f.name}`" not in table]
    assert not missing, missing
