"""LED crops (thesis §4.3): the letterbox, the 1/3 rule, the balanced split and `vlp-rig crops`."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from rig.cli import main
from rig.learn.crop_sets import balanced_split
from rig.vision.crops import keeps_region, letterbox_crop
from rig.model.camera import CameraModel
from rig.model.pose import Pose
from rig.model.room import Room
from rig.sim.dataset import DatasetWriter, read_truth
from rig.sim.shots import ShotSpec
from rig.sim.render import Simulator


def test_letterbox_keeps_the_aspect_ratio_and_centres_the_region():
    gray = np.zeros((400, 600), np.float32)
    gray[100:160, 200:320] = 1000.0                 # a bright 120 x 60 region
    crop = letterbox_crop(gray, (200, 100, 320, 160))
    assert crop.shape == (150, 150)
    rows = np.flatnonzero(crop.max(axis=1) > 0.5)
    cols = np.flatnonzero(crop.max(axis=0) > 0.5)
    assert (cols[0], cols[-1] + 1) == (0, 150)       # the long side fills the square
    assert (rows[0], rows[-1] + 1) == (37, 112)      # 75 rows, centred (37 above, 38 below)
    assert crop.max() == pytest.approx(1.0) and crop[:30].max() == 0.0


def test_one_third_rule_on_the_box():
    assert keeps_region(50, 150, 150) and keeps_region(150, 50, 150)
    assert not keeps_region(49, 150, 150) and not keeps_region(150, 49, 150)


def test_balanced_split_cuts_every_class_to_the_smallest():
    labels = [0] * 50 + [1] * 30 + [2] * 41
    train, test = balanced_split(labels, test_fraction=0.2, seed=1)
    assert not set(train) & set(test)
    assert np.bincount(np.asarray(labels)[train]).tolist() == [24, 24, 24]
    assert np.bincount(np.asarray(labels)[test]).tolist() == [6, 6, 6]


def stripe_count(crop: np.ndarray) -> int:
    """Dark-to-bright transitions down the crop's middle column."""
    column = crop[:, 70:80].mean(axis=1) > 0.5
    return int(np.sum(column[1:] & ~column[:-1]))


@pytest.fixture(scope="module")
def single_led_captures(tmp_path_factory):
    root = tmp_path_factory.mktemp("crops")
    camera = CameraModel.load()
    camera = camera.scaled_to(camera.width // 2, camera.height // 2)
    room = Room.load()
    folders = []
    for led_id in ("LED13", "LED8"):                  # 1 kHz and 4 kHz
        led = room.by_id(led_id)
        sim = Simulator(room.with_leds([led]), camera)
        writer = DatasetWriter(root / led_id, sim, write_dng=False, image_format="png")
        x, y, _ = led.position_m
        # straight below, turned, and moved until the disc is cut by the right border
        for n, (dx, servo) in enumerate([(0.0, 0.0), (0.3, 50.0), (0.5, 120.0), (-1.50, 0.0), (-1.54, 0.0), (-1.58, 0.0)]):
            pose = Pose.upward([x + dx, y, 0.256], servo)
            writer.write(ShotSpec(led_id, n + 1, pose, servo), sim.render(pose, seed=n))
        folders.append(root / led_id)
    return root, folders


@pytest.mark.slow
def test_crops_command_writes_balanced_class_folders(single_led_captures):
    root, folders = single_led_captures
    cut = [led for f in folders for t in read_truth(f) for led in t["leds"] if led["visible_fraction"] < 0.99]
    assert cut, "the capture set must hold LEDs cut by the border"
    out = root / "out"
    assert main(["crops", *map(str, folders), "--out", str(out), "--test-fraction", "0.2"]) == 0
    manifest = json.loads((out / "crops.json").read_text())
    assert manifest["classes"] == ["LED13", "LED8"] and manifest["frequencies_hz"] == [1000.0, 4000.0]
    counts = {cls: {split: len(list((out / split / cls).glob("*.png"))) for split in ("train", "test")}
              for cls in manifest["classes"]}
    assert counts["LED13"] == counts["LED8"] and counts["LED13"]["train"] >= 3 and counts["LED13"]["test"] >= 1
    # every visible-enough LED of the captures became a crop, and only those
    per_class = {f.name: sum(led["visible_fraction"] >= 1 / 3 for t in read_truth(f) for led in t["leds"])
                 for f in folders}
    assert len(manifest["crops"]) == sum(per_class.values())
    stripes = {}
    for cls in manifest["classes"]:
        for path in sorted((out / "train" / cls).glob("*.png")):
            crop = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            assert crop.shape == (150, 150) and crop.dtype == np.uint8
            if path.stem.rsplit("_", 1)[0] in ("VLP_LED13_1", "VLP_LED8_1"):
                stripes[cls] = stripe_count(crop / 255.0)
    # the same disc size: four times the blink frequency shows about four times the stripes
    assert 3.0 <= stripes["LED8"] / stripes["LED13"] <= 5.0


@pytest.mark.slow
def test_crops_needs_to_know_which_led_was_on(tmp_path, single_led_captures, capsys):
    root, folders = single_led_captures
    (tmp_path / "room.toml").write_text(Room.load().dumps())
    for png in folders[0].glob("*.png"):
        (tmp_path / png.name).write_bytes(png.read_bytes())
    assert main(["crops", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "--led" in capsys.readouterr().err


def striped_disc(cx, cy, r, shape=(300, 400), period=12):
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    return (((xx - cx) ** 2 + (yy - cy) ** 2 <= r * r) * ((yy // (period // 2)) % 2 == 0) * 800.0).astype(np.float32)


def test_disc_crop_keeps_the_whole_disc_scale_when_it_is_cut():
    from rig.vision.crops import disc_crop

    whole = striped_disc(200.0, 150.0, 80)
    cut = whole[:, 170:]                             # the image border 30 px left of the centre
    full_crop = disc_crop(whole, (120, 70, 280, 230))
    cut_crop = disc_crop(cut, (0, 70, 110, 230))
    # the visible part sits where it sits in the whole disc, at the same scale; the rest is black
    assert stripe_count(cut_crop) == stripe_count(full_crop)
    cols = np.flatnonzero(cut_crop.max(axis=0) > 0.5)
    assert abs(cols[0] - 75 * (1 - 30 / 80)) <= 2 and cols[-1] >= 147
    visible = cut_crop[:, cols[0] + 3:] > 0.5
    assert np.mean(visible != (full_crop[:, cols[0] + 3:] > 0.5)) < 0.03   # edge pixels may differ
    # the thesis's letterbox instead stretches the cut part to the full width
    assert np.flatnonzero(letterbox_crop(cut, (0, 70, 110, 230)).max(axis=0) > 0.5)[0] < 40


def stripe_period(crop: np.ndarray) -> float:
    """Mean distance (crop px) between dark-to-bright transitions down the crop's middle column."""
    column = crop[:, 70:80].mean(axis=1) > 0.5
    rises = np.flatnonzero(column[1:] & ~column[:-1])
    return float(np.diff(rises).mean())


def test_fixed_time_crop_keeps_the_stripe_period_whatever_the_disc_size_or_cut():
    from rig.vision.crops import rows_crop

    rows = 200.0                                     # the window: 200 image rows -> 150 crop px
    periods = {}
    for name, (r, cut_at) in {"small": (60, 0), "big": (90, 0), "cut": (90, 150)}.items():
        disc = striped_disc(200.0, 150.0, r, period=12)[:, cut_at:]
        x0 = max(200 - r - cut_at, 0)
        periods[name] = stripe_period(rows_crop(disc, (x0, 150 - r, 200 + r - cut_at, 150 + r), rows=rows))
    for name, period in periods.items():             # 12 image rows are 12 * 150 / 200 = 9 crop px
        assert period == pytest.approx(9.0, abs=0.3), name
    # the disc-size recipe, by contrast, scales the period with the disc
    from rig.vision.crops import disc_crop
    small = stripe_period(disc_crop(striped_disc(200.0, 150.0, 60), (140, 90, 260, 210)))
    big = stripe_period(disc_crop(striped_disc(200.0, 150.0, 90), (110, 60, 290, 240)))
    assert big < 0.8 * small


def test_fixed_time_crop_centres_the_box_and_blacks_out_the_rest():
    from rig.vision.crops import rows_crop

    gray = np.full((300, 400), 50.0, np.float32)     # a lit background outside the box
    gray[100:160, 150:250] = 1000.0
    crop = rows_crop(gray, (150, 100, 250, 160), rows=150.0)    # 1 image px -> 1 crop px
    lit_rows = np.flatnonzero(crop.max(axis=1) > 0.5)
    lit_cols = np.flatnonzero(crop.max(axis=0) > 0.5)
    assert (lit_rows[0], lit_rows[-1] + 1) == (45, 105) and (lit_cols[0], lit_cols[-1] + 1) == (25, 125)
    assert crop[:40].max() == 0.0 and crop[:, :20].max() == 0.0
    # a box bigger than the window is cut to the window, not squeezed into it
    big = rows_crop(gray, (150, 100, 250, 160), rows=40.0)
    assert big.min() > 0.5


def test_a_disc_crops_folder_trains_the_small_model_on_its_disc_crops(tmp_path):
    from rig.learn import id_benchmark as benchmark

    for split in ("train", "test"):
        for cls in ("LED13", "LED8"):
            (tmp_path / split / cls).mkdir(parents=True)
            cv2.imwrite(str(tmp_path / split / cls / "a.png"), np.full((150, 150), 128, np.uint8))
    manifest = {"classes": ["LED13", "LED8"], "frequencies_hz": [1000.0, 4000.0], "preprocess": "gray-disc-minmax-v1"}
    (tmp_path / "crops.json").write_text(json.dumps(manifest))
    train, test = benchmark.load_crops_folder(tmp_path)
    assert train.row_crops is None and train.for_recipe("gray-disc-minmax-v1").shape == (2, 150, 150)
    # the small model's own recipe is the fixed-time crop, which such a folder does not hold
    assert benchmark._recipe_for("small", train, "gray-rows-minmax-v1") == "gray-disc-minmax-v1"
    with pytest.raises(ValueError, match="fixed-time"):
        train.for_recipe("gray-rows-minmax-v1")


@pytest.mark.slow
def test_rows_recipe_crops_keep_the_stripe_period_and_train_with_their_span(single_led_captures):
    """`--recipe rows`: windows of a fixed rolling-shutter time, so the stripe count per crop
    depends on the LED's frequency alone, and the manifest states the span a model must use."""
    from rig.learn.id_benchmark import load_crops_folder
    from rig.vision.crops import ROWS_RECIPE, ROWS_SPAN_US

    root, folders = single_led_captures
    out = root / "rows"
    assert main(["crops", *map(str, folders), "--out", str(out), "--recipe", "rows"]) == 0
    manifest = json.loads((out / "crops.json").read_text())
    assert manifest["preprocess"] == ROWS_RECIPE and manifest["crop_span_us"] == ROWS_SPAN_US
    counts = {}
    for cls in ("LED13", "LED8"):
        crop = cv2.imread(str(next((out / "train" / cls).glob("VLP_*_1_0.png"))), cv2.IMREAD_UNCHANGED)
        counts[cls] = stripe_count(crop / 255.0)
    # 3.4 ms of rows: ~3.4 periods of 1 kHz, ~13.6 of 4 kHz (a disc fills ~90 % of the window)
    assert 2 <= counts["LED13"] <= 4 and 10 <= counts["LED8"] <= 14
    train, _ = load_crops_folder(out)
    assert train.row_span_us == ROWS_SPAN_US


@pytest.fixture(scope="module")
def all_leds_captures(tmp_path_factory):
    """Frames of the thesis room with every LED on, in a folder whose room.toml lists all eight."""
    from rig.model.points import THESIS_POINTS

    folder = tmp_path_factory.mktemp("all_on")
    camera = CameraModel.load()
    camera = camera.scaled_to(camera.width // 2, camera.height // 2)
    sim = Simulator(Room.load(), camera)
    writer = DatasetWriter(folder, sim, write_dng=False, image_format="png")
    for n, point in enumerate(("6", "13")):
        x, y, z = THESIS_POINTS[point]
        pose = Pose.upward([x, y, z + 0.256], 0.0)
        writer.write(ShotSpec(point, 1, pose, 0.0), sim.render(pose, seed=n))
    return folder


@pytest.mark.slow
def test_crops_of_one_named_led_refuse_the_luminaires_of_other_frequencies(all_leds_captures, tmp_path, capsys):
    """`crops --led LED7` on frames showing every LED: only LED7's discs become LED7 crops."""
    truth = read_truth(all_leds_captures)
    seen = [led["id"] for t in truth for led in t["leds"] if led["visible_fraction"] >= 0.5]
    assert len(set(seen)) >= 4 and "LED7" in seen
    out = tmp_path / "out"
    assert main(["crops", str(all_leds_captures), "--led", "LED7", "--out", str(out)]) == 0
    manifest = json.loads((out / "crops.json").read_text())
    err = capsys.readouterr().err
    assert manifest["refused"] and f"refused {len(manifest['refused'])} luminaire(s)" in err
    assert "blinks as" in err or "blink as" in err or "as LED" in err
    # every crop kept is a disc of LED7 by the truth
    assert manifest["crops"]
    for crop in manifest["crops"]:
        stem = Path(crop["image"]).name
        doc = next(t for t in truth if t["image"] == stem)
        x0, y0, x1, y1 = crop["bbox"]
        nearest = min(doc["leds"], key=lambda led: np.hypot(led["center_px"][0] - (x0 + x1) / 2,
                                                            led["center_px"][1] - (y0 + y1) / 2))
        assert nearest["id"] == "LED7"
    assert len(manifest["crops"]) == sum(1 for led in seen if led == "LED7")


@pytest.mark.slow
def test_crops_with_the_one_led_room_file_on_frames_of_every_led_keep_that_led_only(all_leds_captures, tmp_path, capsys):
    """The shipped one-LED room file (LED4, 2.5 kHz) given for frames where every LED was on."""
    one_led = Path(__file__).resolve().parents[1] / "examples" / "one_led.toml"
    out = tmp_path / "out"
    assert main(["crops", str(all_leds_captures), "--room", str(one_led), "--out", str(out)]) == 0
    manifest = json.loads((out / "crops.json").read_text())
    truth = {t["image"]: t for t in read_truth(all_leds_captures)}
    assert manifest["classes"] == ["LED4"] and len(manifest["refused"]) >= 6
    kept = []
    for crop in manifest["crops"]:
        x0, y0, x1, y1 = crop["bbox"]
        leds = truth[Path(crop["image"]).name]["leds"]
        kept.append(min(leds, key=lambda led: np.hypot(led["center_px"][0] - (x0 + x1) / 2,
                                                       led["center_px"][1] - (y0 + y1) / 2))["id"])
    assert kept and set(kept) == {"LED4"}
    assert "Traceback" not in capsys.readouterr().err


def test_the_shipped_one_led_room_file_loads():
    from pathlib import Path as _Path

    room = Room.load(_Path(__file__).resolve().parents[1] / "examples" / "one_led.toml")
    assert [(led.id, led.frequency_hz) for led in room.leds] == [("LED4", 2500.0)]
