"""One evaluation: the pose errors and summary schema that bench, eval and demo all report."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rig.evaluation import ERROR_KEYS, pose_errors, summarise


def test_errors_of_one_pose():
    e = pose_errors((1.0, 2.0, 0.3), (1.03, 2.04, 0.3), (0.0, 0.0, 179.0), (0.0, 1.0, -179.0))
    assert e["error_2d_m"] == pytest.approx(0.05) and e["error_3d_m"] == pytest.approx(0.05)
    assert e["rpy_error_deg"] == pytest.approx(2.0)      # 179° and -179° are 2° apart
    assert "rpy_error_deg" not in pose_errors((0, 0, 0), (0, 0, 1))


def test_the_summary_rates_fixes_over_every_frame_and_counts_gross_errors():
    frames = [{"ok": True, **pose_errors((0, 0, 0), (0, 0, d))} for d in (0.01, 0.02, 0.30)] + [{"ok": False}]
    s = summarise(frames)
    assert (s["frames"], s["fixes"], s["fix_rate"], s["gross_errors"]) == (4, 3, 0.75, 1)
    assert s["error_3d_m"]["median"] == pytest.approx(0.02)
    assert s["error_3d_m"]["p95"] == pytest.approx(np.percentile([0.01, 0.02, 0.30], 95))
    assert "rpy_error_deg" not in s
    assert np.isnan(summarise([])["fix_rate"])


def test_bench_eval_and_demo_share_the_schema(tmp_path):
    from rig.daemon.demo import summarise as demo_summary
    from rig.learn.eval_stats import match, summarise as eval_summary
    from rig.bench.locate import FrameRecord, scenario_summary as bench_summary

    truth = {"position_m": [1.0, 1.0, 0.25], "rpy_deg": [0.0, 0.0, 90.0]}
    pose = {"ok": True, "position_m": [1.0, 1.02, 0.25], "rpy_deg": [0.0, 0.0, 91.0], "leds": []}
    record = FrameRecord("a.raw", True, "", 4, errors=pose_errors(pose["position_m"], truth["position_m"],
                                                                  pose["rpy_deg"], truth["rpy_deg"]))
    bench = bench_summary("s", [record])
    ev = eval_summary(match([{"image": "a.raw", **pose}], [{"image": "a.raw", **truth}]))
    (tmp_path / "VLP_6_1.json").write_text(json.dumps({"image": "VLP_6_1.tiff", "pose": pose,
                                                       "sim_truth": {"pose": truth}}))
    demo = demo_summary(tmp_path, [])
    for summary in (bench, ev, demo):
        assert (summary["frames"], summary["fixes"], summary["fix_rate"], summary["gross_errors"]) == (1, 1, 1.0, 0)
        for key in ERROR_KEYS:
            assert summary[key]["mean"] == pytest.approx(0.02 if key.endswith("_m") else 1.0)
