"""`vlp-rig eval`: error statistics against truth and the thesis's figures on disk."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rig.cli import main
from rig.learn.eval_stats import match, summarise


def write_case(tmp_path):
    truth, results = [], []
    offsets = {  # image -> offset of the estimate from the truth, metres (None: no fix)
        "VLP_6_1.tiff": (0.01, 0, 0), "VLP_6_2.tiff": (0, 0.03, 0), "VLP_6_3.tiff": None,
        "VLP_7_1.tiff": (0, 0, 0.02), "VLP_7_2.tiff": (0.03, 0.04, 0), "VLP_7_3.tiff": (0, 0, 0),
    }
    for n, (image, off) in enumerate(offsets.items()):
        point = image.split("_")[1]
        pos = np.array([1.623 if point == "6" else 1.873, 1.010, 0.256])
        truth.append({"image": image, "point": point, "position_m": pos.tolist()})
        if off is None:
            results.append({"image": f"some/dir/{image}", "ok": False, "reason": "fewer than 3 LEDs",
                            "elapsed_ms": 9.0})
        else:
            results.append({"image": f"some/dir/{image}", "ok": True, "position_m": (pos + off).tolist(),
                            "elapsed_ms": 10.0 + n, "timings_ms": {"detect": 4.0 + n, "decode": 1.0, "pose": 2.0}})
    (tmp_path / "truth.jsonl").write_text("".join(json.dumps(t) + "\n" for t in truth))
    (tmp_path / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in results))
    return results, truth


def test_statistics_match_the_known_offsets(tmp_path):
    results, truth = write_case(tmp_path)
    summary = summarise(match(results, truth))
    errors_2d = [0.01, 0.03, 0.0, 0.05, 0.0]
    errors_3d = [0.01, 0.03, 0.02, 0.05, 0.0]
    assert summary["frames"] == 6 and summary["fixes"] == 5
    assert summary["error_2d_m"]["mean"] == pytest.approx(np.mean(errors_2d))
    assert summary["error_3d_m"]["median"] == pytest.approx(0.02)
    assert summary["error_3d_m"]["p95"] == pytest.approx(np.percentile(errors_3d, 95))
    assert summary["gross_errors"] == 0


@pytest.mark.slow
def test_eval_prints_summary_and_draws_every_figure(tmp_path, capsys):
    write_case(tmp_path)
    out = tmp_path / "figs"
    assert main(["eval", str(tmp_path / "results.jsonl"), "--truth", str(tmp_path / "truth.jsonl"),
                 "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "fixes 5 (83.3 %)" in printed
    assert "2D error: mean 1.80 cm, median 1.00 cm" in printed
    for name in ("fig5_3_estimates_2d", "fig5_4_estimates_3d", "fig5_5_error_per_point", "fig5_6_error_cdf",
                 "fig5_7_latency_detection", "fig5_8_latency_pose", "fig5_9_latency_total"):
        data = (out / f"{name}.png").read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000, name
    assert json.loads((out / "summary.json").read_text())["fixes"] == 5


def test_result_for_an_image_outside_the_truth_is_refused(tmp_path, capsys):
    write_case(tmp_path)
    (tmp_path / "other.jsonl").write_text(json.dumps({"image": "VLP_99_1.tiff", "ok": False}) + "\n")
    assert main(["eval", str(tmp_path / "other.jsonl"), "--truth", str(tmp_path / "truth.jsonl"),
                 "--out", str(tmp_path / "x")]) == 2
    assert "VLP_99_1.tiff" in capsys.readouterr().err


# --- the rig's own capture sessions -----------------------------------------------------------

@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    """Simulated capture sessions at floor points 6 and 13 (3 frames each, 1640x1232)."""
    data = tmp_path_factory.mktemp("sessions")
    for point in ("6", "13"):
        assert main(["session", "--sim", "--point", point, "--step", "160", "--binning", "2", "--no-dng",
                     "--settle", "0", "--data", str(data)]) == 0
    return data


@pytest.mark.slow
def test_eval_of_sessions_takes_truth_from_points_height_and_servo_and_agrees_with_the_simulator(sessions, tmp_path, capsys):
    out = tmp_path / "eval"
    folders = sorted(map(str, sessions.glob("point_*")))
    assert main(["eval", *folders, "--out", str(out), "--no-plots"]) == 0
    printed = capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == 6 and summary["fixes"] == 6
    assert list(summary["per_point"]) == ["6", "13"]
    assert summary["error_3d_m"]["mean"] < 0.05 and summary["yaw_error_deg"]["max"] < 2.0
    # The session truth (points table + 0.256 m + measured servo angle) is the simulator's pose.
    assert summary["truth_agreement"]["position_m"] < 1e-6 and summary["truth_agreement"]["yaw_deg"] < 1e-3
    assert summary["exact_truth"]["error_3d_m"]["mean"] == pytest.approx(summary["error_3d_m"]["mean"], abs=1e-6)
    assert "against the simulator's exact pose (6 frames" in printed
    assert "point" in printed and "yaw mean" in printed
    rows = (out / "frames.csv").read_text().splitlines()
    assert rows[0].startswith("image,point,ok,error_2d_cm") and len(rows) == 7
    assert (out / "points.csv").read_text().count("\n") == 3


@pytest.mark.slow
def test_eval_refuses_another_datasets_truth_for_session_frames(sessions, tmp_path, capsys):
    """Session frames (taken from -159.6°) against a simulated dataset's truth (taken from 0°)."""
    sim = tmp_path / "sim-data"
    assert main(["simulate", "--out", str(sim), "--points", "6", "--step", "160", "--no-dng",
                 "--camera", str(_half_camera(tmp_path))]) == 0
    (folder,) = sessions.glob("point_6_*")
    assert main(["eval", str(folder), "--truth", str(sim / "truth.jsonl"), "--out", str(tmp_path / "e")]) == 2
    err = capsys.readouterr().err
    assert "not in" in err and "another session or dataset" in err and "Traceback" not in err
    # locate results that name the frames by file name only: the orientations give it away
    results = tmp_path / "results.jsonl"
    assert main(["locate", "--json", str(folder)]) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    for line in lines:
        line.pop("path")
    results.write_text("".join(json.dumps(line) + "\n" for line in lines))
    assert main(["eval", str(results), "--truth", str(sim / "truth.jsonl"), "--out", str(tmp_path / "e")]) == 2
    assert "the median orientation error" in capsys.readouterr().err


def _half_camera(tmp_path):
    from rig.model.camera import CameraModel

    camera = CameraModel.load()
    path = tmp_path / "half.yaml"
    camera.scaled_to(camera.width // 2, camera.height // 2).save(path)
    return path


def test_eval_with_no_fixes_exits_non_zero(tmp_path, capsys):
    write_case(tmp_path)
    (tmp_path / "none.jsonl").write_text(json.dumps({"image": "VLP_6_1.tiff", "ok": False, "reason": "black"}) + "\n")
    assert main(["eval", str(tmp_path / "none.jsonl"), "--truth", str(tmp_path / "truth.jsonl"),
                 "--out", str(tmp_path / "x"), "--no-plots"]) == 1
    assert "frames without a fix: 1 black" in capsys.readouterr().out


@pytest.mark.slow
def test_eval_names_a_session_left_unfinished(sessions, tmp_path, capsys, caplog):
    import shutil

    (finished,) = sessions.glob("point_6_*")
    cut = tmp_path / finished.name
    shutil.copytree(finished, cut)
    info = json.loads((cut / "session.json").read_text())
    (cut / "session.json").write_text(json.dumps({**info, "state": "stopped", "reason": "interrupted (SIGTERM)"}))
    with caplog.at_level("WARNING", logger="rig.learn"):
        assert main(["eval", str(cut), str(finished), "--out", str(tmp_path / "e"), "--no-plots"]) == 0
    said = [m for m in caplog.messages if "unfinished session" in m]
    assert said == [f"{cut}: an unfinished session (state stopped: interrupted (SIGTERM)); its 3 images of "
                    f"{len(info['angles_deg'])} planned are a part turn"]
    assert json.loads((tmp_path / "e" / "summary.json").read_text())["unfinished_sessions"] == said
