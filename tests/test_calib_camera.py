"""`vlp-rig calibrate camera`: intrinsics and distortion recovered from simulated checkerboard views.

The views are rendered through the thesis lens at 1640x1232 (the camera 2x2 binned), so the
truth is known exactly: focal lengths must come back within 0.3 %, the principal point within
2 px, the distortion within a fraction of a pixel over the image, and a view no pinhole camera
could take (a rolling-shutter skew) must be dropped by name.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from rig.model.board import Checkerboard
from rig.calib.intrinsics import CalibrationError, calibrate, detect_corners, view_from_image
from rig.cli import main
from rig.errors import ConfigError
from rig.model.camera import CameraModel
from rig.sim.checkerboard import BoardScene, random_board_poses, render_board

BOARD = Checkerboard(9, 6, 0.030)
SKEWED = 7          # index of the view taken while the board slid sideways


@pytest.fixture(scope="module")
def truth_camera(half_camera) -> CameraModel:
    return half_camera


@pytest.fixture(scope="module")
def rendered(truth_camera):
    """21 views: 20 good ones and one with a rolling-shutter skew of 0.03 px per row."""
    poses = random_board_poses(truth_camera, BOARD, 21, seed=3)
    views = []
    for k, (rvec, tvec) in enumerate(poses):
        scene = BoardScene(skew_px_per_row=0.03) if k == SKEWED else BoardScene()
        views.append(render_board(truth_camera, BOARD, rvec, tvec, scene=scene, seed=k))
    return views


def _ray_error_px(truth: CameraModel, found: CameraModel, margin: float = 0.05) -> np.ndarray:
    """How far apart (px) the two models put the ray of each pixel of a grid over the image."""
    xs = np.linspace(margin, 1 - margin, 25) * truth.width
    ys = np.linspace(margin, 1 - margin, 19) * truth.height
    pix = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 1, 2)
    rays_truth = cv2.undistortPoints(pix, truth.matrix, truth.distortion).reshape(-1, 2)
    rays_found = cv2.undistortPoints(pix, found.matrix, found.distortion).reshape(-1, 2)
    return np.linalg.norm((rays_truth - rays_found) * [truth.fx, truth.fy], axis=1)


@pytest.mark.slow
def test_corners_are_found_to_a_tenth_of_a_pixel(rendered):
    view = rendered[0]
    corners = detect_corners(view.grey(), BOARD)
    assert corners is not None and corners.shape == (BOARD.corner_count, 2)
    # The detector may number the grid from either end of the board.
    err = min(np.abs(corners - view.corners_px).max(), np.abs(corners[::-1] - view.corners_px).max())
    assert err < 0.15


@pytest.mark.slow
def test_twenty_views_recover_the_lens_and_the_skewed_view_is_dropped(rendered, truth_camera):
    views = [view_from_image(f"view{k:02d}.png", v.grey(), BOARD) for k, v in enumerate(rendered)]
    result = calibrate(views, BOARD)
    cam = result.camera
    assert [v.name for v in result.rejected] == [f"view{SKEWED:02d}.png"]
    assert "reprojection RMS" in result.rejected[0].reason
    assert len(result.used) == 20
    assert abs(cam.fx / truth_camera.fx - 1) < 0.003
    assert abs(cam.fy / truth_camera.fy - 1) < 0.003
    assert abs(cam.cx - truth_camera.cx) < 2.0
    assert abs(cam.cy - truth_camera.cy) < 2.0
    ray_error = _ray_error_px(truth_camera, cam)
    assert np.sqrt(np.mean(ray_error ** 2)) < 0.25 and ray_error.max() < 1.0
    assert result.rms_px < 0.2
    assert (cam.width, cam.height) == (truth_camera.width, truth_camera.height)


@pytest.mark.slow
def test_keeping_the_skewed_view_would_have_cost_accuracy(rendered, truth_camera):
    """The rejection matters: with it disabled the skewed view pulls the fit visibly."""
    views = [view_from_image(f"v{k}", v.grey(), BOARD) for k, v in enumerate(rendered)]
    kept = calibrate(views, BOARD, reject_factor=1e9, reject_margin_px=1e9)
    cleaned = calibrate(views, BOARD)
    assert not kept.rejected
    assert kept.rms_px > 3 * cleaned.rms_px


@pytest.mark.slow
def test_too_few_boards_is_an_error_naming_the_count(rendered, truth_camera):
    blank = np.full((truth_camera.height, truth_camera.width), 90, np.uint8)
    views = [view_from_image("blank.png", blank, BOARD)] + \
            [view_from_image(f"v{k}", rendered[k].grey(), BOARD) for k in range(3)]
    assert views[0].corners is None
    with pytest.raises(CalibrationError, match="found in 3 of 4"):
        calibrate(views, BOARD)


def test_board_spec_parsing():
    board = Checkerboard.parse("9x6", 25)
    assert (board.cols, board.rows, board.square_m) == (9, 6, 0.025)
    assert board.object_points()[10].tolist() == pytest.approx([0.025, 0.025, 0.0])
    for bad in ("9*6", "6x6", "2x5"):
        with pytest.raises(ConfigError):
            Checkerboard.parse(bad, 25)


@pytest.mark.slow
def test_cli_writes_the_camera_file_and_keeps_the_row_time(rendered, truth_camera, tmp_path, capsys):
    paths = []
    for k, view in enumerate(rendered):
        path = tmp_path / f"board_{k:02d}.png"
        cv2.imwrite(str(path), view.grey())
        paths.append(str(path))
    out = tmp_path / "camera.yaml"
    truth_camera.with_timing(37.808, 75.616).save(out)     # an earlier rowtime calibration
    code = main(["calibrate", "camera", *paths, "--board", "9x6", "--square-mm", "30", "--out", str(out), "--json"])
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    assert [v["image"] for v in doc["views"] if not v["used"]] == [f"board_{SKEWED:02d}.png"]
    written = CameraModel.load(out)
    assert abs(written.fx / truth_camera.fx - 1) < 0.003
    assert abs(written.cy - truth_camera.cy) < 2.0
    assert written.row_time_us == pytest.approx(37.808)
    assert written.exposure_us == pytest.approx(75.616)
    assert written.distortion.size == 5


def test_cli_without_images_is_a_usage_error(tmp_path, capsys):
    code = main(["calibrate", "camera", "--board", "9x6", "--square-mm", "30", "--out", str(tmp_path / "c.yaml")])
    assert code == 2
    assert "checkerboard images" in capsys.readouterr().err


# --- views from the rig's camera: the simulated camera shown the simulated board ----------------

def _quick_rig(tmp_path):
    config = tmp_path / "rig.toml"
    config.write_text("[sim]\nbinning = 4\n")          # 820x616 views
    return str(config)


@pytest.mark.slow
def test_from_rig_on_the_sim_camera_says_each_view_saves_them_and_calibrates(tmp_path, capsys):
    out = tmp_path / "camera.yaml"
    assert main(["calibrate", "camera", "--from-rig", "8", "--sim", "--no-prompt", "--config", _quick_rig(tmp_path),
                 "--board", "9x6", "--square-mm", "30", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "view_001: board found (1 of 8 views)" in err and "view_008: board found (8 of 8 views)" in err
    assert len(list((tmp_path / "camera_views").glob("view_*.png"))) == 8
    truth = CameraModel.load().scaled_to(820, 616)
    written = CameraModel.load(out)
    assert written.fx == pytest.approx(truth.fx, rel=0.005) and written.cy == pytest.approx(truth.cy, abs=2.0)


@pytest.mark.slow
def test_from_rig_stops_at_the_end_of_input(tmp_path, capsys, monkeypatch):
    import io

    monkeypatch.setattr("sys.stdin", io.StringIO("\n" * 6))      # six Enters, then Ctrl-D
    code = main(["calibrate", "camera", "--from-rig", "20", "--sim", "--config", _quick_rig(tmp_path),
                 "--board", "9x6", "--square-mm", "30", "--out", str(tmp_path / "camera.yaml")])
    err = capsys.readouterr().err
    assert "end of input: no more views" in err and "6 view(s) saved" in err
    assert code == 0 and "Traceback" not in err


@pytest.mark.slow
def test_from_rig_with_squares_counted_instead_of_inner_corners_stops_early_with_a_hint(tmp_path, capsys):
    code = main(["calibrate", "camera", "--from-rig", "20", "--sim", "--no-prompt", "--config", _quick_rig(tmp_path),
                 "--board", "10x7", "--square-mm", "30", "--out", str(tmp_path / "camera.yaml")])
    err = capsys.readouterr().err
    assert code == 2 and "give --board 9x6" in err and "view_003" in err and "view_004" not in err


# --- a wrong --board: given up after the first views, the size that shows named -----------------

@pytest.fixture(scope="module")
def small_board_photos(tmp_path_factory):
    """Five photographs of the 9x6 board at 820x616, and five of a grey wall."""
    camera = CameraModel.load().scaled_to(820, 616)
    root = tmp_path_factory.mktemp("boards")
    boards, walls = [], []
    for k, (rvec, tvec) in enumerate(random_board_poses(camera, BOARD, 5, seed=5)):
        boards.append(root / f"board_{k}.png")
        cv2.imwrite(str(boards[-1]), render_board(camera, BOARD, rvec, tvec, seed=k).grey())
        walls.append(root / f"wall_{k}.png")
        cv2.imwrite(str(walls[-1]), np.full((616, 820), 90 + k, np.uint8))
    return [str(p) for p in boards], [str(p) for p in walls]


@pytest.mark.parametrize("given, works", [("10x7", "9x6"), ("7x10", "6x9")])
def test_a_slip_in_board_stops_after_three_images_and_names_the_size_that_works(small_board_photos, tmp_path,
                                                                                capsys, given, works):
    """Squares counted (and, for 7x10, the sides swapped too: OpenCV finds a 9x6 board as 6x9 as well)."""
    boards, _ = small_board_photos
    code = main(["calibrate", "camera", *boards, "--board", given, "--square-mm", "30",
                 "--out", str(tmp_path / "c.yaml")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.splitlines()[-1].endswith(f"give --board {works}") and "in the first 3 of 5 images" in err
    assert f"calibrate: looking for the {given} board: 1/5 images" in err      # said after the first
    assert "4/5" not in err and "5/5" not in err
    assert not (tmp_path / "c.yaml").exists()


def test_images_without_any_board_stop_after_three_saying_what_was_tried(small_board_photos, tmp_path, capsys):
    _, walls = small_board_photos
    code = main(["calibrate", "camera", *walls, "--board", "9x6", "--square-mm", "30",
                 "--out", str(tmp_path / "c.yaml")])
    err = capsys.readouterr().err.splitlines()
    assert code == 2
    assert err[-1] == ("vlp-rig calibrate: error: no board of 9x6 inner corners (nor 8x5, 6x9, 5x8) in the first "
                       "3 of 5 images; stopped there: check --board (inner corners, COLSxROWS) and that the images "
                       "show the whole board")
