"""`vlp-rig label` on simulated captures: YOLO, VOC and COCO labels that match the simulator's truth."""

from __future__ import annotations

import json
from xml.etree import ElementTree as ET

import numpy as np
import pytest
import yaml

from rig.cli import main
from rig.model.camera import CameraModel
from rig.model.pose import Pose
from rig.model.room import Room
from rig.sim.dataset import DatasetWriter, read_truth
from rig.sim.shots import ShotSpec
from rig.sim.render import Simulator

pytestmark = pytest.mark.slow      # one labelled dataset rendered for the module

# half resolution (2x2 binning) keeps the test quick; stripes per luminaire do not change with it
POSES = [("6", 1, [1.623, 1.010, 0.256], 0.0), ("6", 2, [1.623, 1.010, 0.256], 40.0),
         ("13", 1, [2.123, 1.260, 0.256], 80.0), ("9", 1, [2.373, 1.009, 0.256], 300.0)]


def iou(a, b) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


def yolo_boxes(path, w, h):
    rows = [list(map(float, line.split())) for line in path.read_text().splitlines() if line.strip()]
    return [(int(c), ((cx - bw / 2) * w, (cy - bh / 2) * h, (cx + bw / 2) * w, (cy + bh / 2) * h))
            for c, cx, cy, bw, bh in rows]


@pytest.fixture(scope="module")
def labelled(tmp_path_factory):
    root = tmp_path_factory.mktemp("label")
    camera = CameraModel.load()
    camera = camera.scaled_to(camera.width // 2, camera.height // 2)
    sim = Simulator(Room.load(), camera)
    writer = DatasetWriter(root / "captures", sim, write_dng=False, image_format="png")
    for n, (point, it, pos, servo) in enumerate(POSES):
        writer.write(ShotSpec(point, it, Pose.upward(pos, servo), servo), sim.render(Pose.upward(pos, servo), seed=n))
    out = root / "dataset"
    assert main(["label", str(root / "captures"), "--out", str(out), "--val-fraction", "0.25"]) == 0
    return root / "captures", out, camera


def test_every_visible_led_is_boxed_with_its_class(labelled):
    captures, out, camera = labelled
    names = (out / "classes.txt").read_text().split()
    checked = cut = 0
    for truth in read_truth(captures):
        stem = truth["image"].rsplit(".", 1)[0]
        label = next(out.glob(f"labels/*/{stem}.txt"))
        boxes = yolo_boxes(label, camera.width, camera.height)
        for led in truth["leds"]:
            if led["visible_fraction"] < 0.4:      # the 1/3 rule, with a margin for the estimate
                continue
            ref = [v + 0.5 for v in led["bbox"]]   # truth is in pixel-centre coordinates
            best = max(boxes, key=lambda b: iou(b[1], ref))
            assert iou(best[1], ref) >= 0.7, (stem, led["id"])
            assert names[best[0]] == led["id"], (stem, led["id"])
            checked += 1
            cut += led["visible_fraction"] < 0.99
        for cls, box in boxes:                     # and nothing that is not a luminaire
            assert max(iou(box, [v + 0.5 for v in led["bbox"]]) for led in truth["leds"]) >= 0.5
    assert checked >= 15 and cut >= 1


def test_flips_move_the_boxes_with_the_pixels(labelled):
    captures, out, camera = labelled
    w, h = camera.width, camera.height
    labels = sorted(out.glob("labels/*/VLP_*_[0-9].txt"))
    assert len(labels) == len(POSES)                # each capture's own label; its flips beside it
    for label in labels:
        base = sorted(yolo_boxes(label, w, h))
        hflip = sorted((c, (w - b[2], b[1], w - b[0], b[3])) for c, b in base)
        vflip = sorted((c, (b[0], h - b[3], b[2], h - b[1])) for c, b in base)
        for kind, expected in (("hflip", hflip), ("vflip", vflip)):
            got = sorted(yolo_boxes(label.with_name(f"{label.stem}_{kind}.txt"), w, h))
            assert [c for c, _ in got] == [c for c, _ in expected]
            np.testing.assert_allclose([b for _, b in got], [b for _, b in expected], atol=0.02)
    import cv2
    img = cv2.imread(str(next(out.glob("images/*/VLP_6_1.png"))), cv2.IMREAD_GRAYSCALE)
    flipped = cv2.imread(str(next(out.glob("images/*/VLP_6_1_hflip.png"))), cv2.IMREAD_GRAYSCALE)
    assert np.array_equal(flipped, img[:, ::-1])


def test_voc_and_coco_agree_with_yolo(labelled):
    captures, out, camera = labelled
    names = (out / "classes.txt").read_text().split()
    coco = json.loads((out / "coco.json").read_text())
    assert [c["name"] for c in coco["categories"]] == names
    assert len(coco["images"]) == 3 * len(POSES)
    by_image = {img["id"]: img for img in coco["images"]}
    labels = sorted(out.glob("labels/*/*.txt"))
    assert len(labels) == len(coco["images"])
    for label in labels:
        yolo = sorted(yolo_boxes(label, camera.width, camera.height))
        root = ET.parse(out / "voc" / f"{label.stem}.xml").getroot()
        assert root.findtext("filename") == f"{label.stem}.png"
        voc = sorted((names.index(o.findtext("name")),
                      tuple(float(o.find("bndbox").findtext(k)) for k in ("xmin", "ymin", "xmax", "ymax")))
                     for o in root.iter("object"))
        assert [c for c, _ in voc] == [c for c, _ in yolo]
        for (_, v), (_, y) in zip(voc, yolo):   # VOC: 1-based inclusive integer pixels
            assert abs(v[0] - 1 - y[0]) <= 1 and abs(v[2] - y[2]) <= 1
        image = next(i for i in by_image.values() if i["file_name"].endswith(f"/{label.stem}.png"))
        anns = [a for a in coco["annotations"] if a["image_id"] == image["id"]]
        assert sorted(a["category_id"] - 1 for a in anns) == [c for c, _ in yolo]


def test_data_yaml_is_what_ultralytics_reads(labelled):
    _, out, _ = labelled
    data = yaml.safe_load((out / "data.yaml").read_text())
    assert data["nc"] == len(data["names"]) == 8
    assert data["names"][0] == "LED13"
    for split in ("train", "val"):
        images = sorted((out / data["path"] / data[split]).glob("*.png"))
        assert images, split
        for image in images:   # Ultralytics finds labels by swapping /images/ for /labels/
            assert (out / "labels" / split / f"{image.stem}.txt").is_file()
    # a capture and its flips share a split
    flipped = sorted((out / "images" / "val").glob("*_hflip.png"))
    assert flipped
    for image in flipped:
        assert (out / "images" / "val" / image.name.replace("_hflip", "")).is_file()


def test_label_refuses_to_mix_into_an_earlier_dataset(labelled, capsys):
    captures, out, _ = labelled
    before = sorted(p.name for p in out.rglob("*"))
    assert main(["label", str(captures), "--out", str(out)]) == 2
    assert "not empty" in capsys.readouterr().err
    assert sorted(p.name for p in out.rglob("*")) == before


def test_ring_luminaires_are_boxed_whole(tmp_path):
    """On the realistic ring/hotspot luminaires the box is the whole disc, not its bright hotspot."""
    captures, out = tmp_path / "ring", tmp_path / "ring-dataset"
    assert main(["simulate", "--scenario", "thesis-ring", "--count", "3", "--seed", "5", "--out", str(captures)]) == 0
    assert main(["label", str(captures), "--out", str(out), "--no-flips"]) == 0
    names = (out / "classes.txt").read_text().split()
    checked = 0
    for truth in read_truth(captures):
        stem = truth["image"].rsplit(".", 1)[0]
        camera = CameraModel.load(captures / "camera.yaml")
        boxes = yolo_boxes(next(out.glob(f"labels/*/{stem}.txt")), camera.width, camera.height)
        for led in truth["leds"]:
            if led["visible_fraction"] < 0.4:
                continue
            ref = [v + 0.5 for v in led["bbox"]]
            best = max(boxes, key=lambda b: iou(b[1], ref))
            assert iou(best[1], ref) >= 0.5, (stem, led["id"], best[1], ref)
            assert names[best[0]] == led["id"], (stem, led["id"])
            checked += 1
    assert checked >= 3


def test_the_pose_renames_a_wrong_disc_and_boxes_a_missed_one():
    """A disc decoded as its neighbour is named after the LED the frame's pose projects into it,
    and a luminaire no region found is boxed where the pose puts it."""
    from rig.learn.regions import find_leds, identify, name_by_pose
    from rig.vision.frames import FrameView

    camera = CameraModel.load()
    camera = camera.scaled_to(camera.width // 2, camera.height // 2)
    room = Room.load()
    frame = Simulator(room, camera).render(Pose.upward([1.623, 1.010, 0.256], 40.0), seed=3)
    view = FrameView(frame.bayer, pattern=frame.sensor.pattern, black_level=frame.sensor.black_level)
    found = identify(find_leds(view, room, camera), view, room)
    assert len(found) >= 5
    truth = {led.id: [v + 0.5 for v in led.bbox] for led in frame.leds}
    left_out, wrong = found[0], found[1]
    right_name, wrong.led_id = wrong.led_id, left_out.led_id
    named, missed = name_by_pose(found[1:], view, room, camera)
    assert wrong.led_id == right_name
    assert [m.led_id for m in missed] == [left_out.led_id]
    assert iou(missed[0].bbox, truth[left_out.led_id]) >= 0.7


def _training_frame(name: str, count: int, seed: int, index: int):
    """Frame `index` of `vlp-rig simulate --scenario NAME --count COUNT --seed SEED`, rendered
    alone, as it is written (8-bit), with its truth."""
    from rig.model.points import CAMERA_HEIGHT_M
    from rig.sim import scenarios as sc
    from rig.vision.frames import FrameView

    scenario = sc.build(name, seed=seed)
    rng = np.random.default_rng(seed)
    scenario.shots = sc.random_shots(rng, count, *sc.footprint(scenario.room, 0.3),
                                     height_range=(CAMERA_HEIGHT_M - 0.015, CAMERA_HEIGHT_M + 0.015),
                                     tilt_deg=2.0, point=name)
    frame = scenario.render(index)
    image = scenario.deliver(frame)
    if image is None:
        image = (frame.demosaic() >> 8).astype(np.uint8)
    return scenario, FrameView(image), scenario.truth_json(frame, "frame")


def test_a_cut_disc_decoded_as_its_neighbour_is_named_and_boxed_by_the_whole_discs_pose():
    """thesis-ring training frame 38: LED13, cut by the top border, decodes as LED7, and LED7, cut
    by the right border, shows no stripes; so the Locator finds no pose. The two whole discs give
    one from their outlines, under which LED13 is renamed and LED7 boxed; every cut disc's box is
    its projected outline's visible part, as the bench's truth box."""
    from rig.learn.regions import find_leds, identify, name_by_pose
    from rig.vision.locator import Locator

    scenario, view, truth = _training_frame("thesis-ring", 80, 12, 37)
    room, camera = scenario.locator_room, scenario.locator_camera
    assert not Locator(room, camera).locate_view(view).ok      # else this frame no longer tests the fallback
    found, missed = name_by_pose(identify(find_leds(view, room, camera), view, room), view, room, camera)
    labels = found + missed
    boxed = [led for led in truth["leds"] if led["visible_fraction"] >= 1 / 3]
    assert len(boxed) >= 3
    for led in boxed:
        ref = [v + 0.5 for v in led["bbox"]]
        best = max(labels, key=lambda f: iou(f.bbox, ref))
        assert best.led_id == led["id"] and iou(best.bbox, ref) >= 0.7, (led["id"], best.led_id, best.bbox, ref)


def test_a_disc_cut_by_the_border_is_boxed_as_its_visible_outline():
    """On the ideal diffusers the lit disc is the room's: a cut disc's label box is the truth box."""
    from rig.learn.regions import find_leds, identify, name_by_pose
    from rig.vision.frames import FrameView

    from rig.sim import scenarios as sc

    camera = CameraModel.load()
    camera = camera.scaled_to(camera.width // 2, camera.height // 2)
    room = Room.load()
    shots = sc.build("border").shots                  # each: some luminaire 34-85 % in the frame
    frame = Simulator(room, camera).render(shots[0].pose, seed=3)
    view = FrameView(frame.bayer, pattern=frame.sensor.pattern, black_level=frame.sensor.black_level)
    found, missed = name_by_pose(identify(find_leds(view, room, camera), view, room), view, room, camera)
    cut = [led for led in frame.leds if 1 / 3 <= led.visible_fraction < 0.95]
    assert cut
    for led in cut:
        ref = [v + 0.5 for v in led.bbox]
        best = max(found + missed, key=lambda f: iou(f.bbox, ref))
        assert best.led_id == led.id and iou(best.bbox, ref) >= 0.95, (led.id, best.bbox, ref)


def test_the_labeller_names_luminaires_at_the_frames_own_row_time():
    """A sensor whose rows run 5 % slower than the camera file says: the labeller reads the IDs as
    the Locator does, with the frame's one row time fitted over all its luminaires, so every
    luminaire in view is named right (at the file's row time two of the five were not named)."""
    from rig.learn.regions import find_leds, identify
    from rig.vision.frames import FrameView

    camera = CameraModel.load()
    camera = camera.scaled_to(camera.width // 2, camera.height // 2)
    room = Room.load()
    slower = camera.with_timing(camera.row_time_us * 1.05, camera.exposure_us)
    frame = Simulator(room, slower).render(Pose.upward([1.623, 1.010, 0.256], 40.0), seed=3)
    view = FrameView(frame.bayer, pattern=frame.sensor.pattern, black_level=frame.sensor.black_level)
    named = identify(find_leds(view, room, camera), view, room)
    shown = {led.id: [v + 0.5 for v in led.bbox] for led in frame.leds if led.visible_fraction >= 1 / 3}
    assert len(shown) >= 4
    assert sorted(f.led_id for f in named) == sorted(shown)
    for found in named:
        assert iou(found.bbox, shown[found.led_id]) >= 0.9, (found.led_id, found.bbox, shown[found.led_id])


def test_a_detector_that_finds_nothing_is_said_to_and_validation_figures_are_printed(labelled, tmp_path, capsys):
    pytest.importorskip("torch")
    _, dataset, _ = labelled
    out = tmp_path / "d.onnx"
    # two epochs at a learning rate of nothing: a network that boxes nothing, as a too-short run does
    assert main(["train-detector", str(dataset), "--out", str(out), "--imgsz", "224x288", "--epochs", "2",
                 "--lr", "1e-9"]) == 0
    captured = capsys.readouterr()
    line = next(l for l in captured.out.splitlines() if l.startswith("validation:"))
    assert line.endswith(": 0 boxed (0.0 %), 0 named right (0.0 %), 0 boxes around nothing")
    assert "train-detector: 1/2 epochs" in captured.err and "train-detector: 2/2 epochs" in captured.err
    assert ("warning: the model boxes no luminaire in the 3 validation frames, so `locate --yolo` would find "
            "none with it") in captured.err


def test_the_shipped_detector_boxes_and_names_the_labelled_luminaires(labelled):
    pytest.importorskip("torch")
    from rig.learn import detector_train
    from rig.vision.locator_choice import MODELS_DIR

    _, dataset, _ = labelled
    data = detector_train.load_datasets([dataset], (672, 896))       # the shipped model's input
    checked = detector_train.validate(MODELS_DIR / "led_detector.onnx", data)
    assert checked.frames == 3 and checked.luminaires > 10
    assert checked.boxed >= 0.9 * checked.luminaires and checked.named >= 0.9 * checked.luminaires
    assert checked.line().startswith(f"validation: 3 frames, {checked.luminaires} luminaires: {checked.boxed} boxed")


def test_a_corrupt_image_is_skipped_and_listed_and_a_failed_run_leaves_no_dataset(labelled, tmp_path, capsys, caplog):
    import shutil

    captures, _, _ = labelled
    mixed = tmp_path / "mixed"
    shutil.copytree(captures, mixed)
    (mixed / "VLP_6_99.png").write_bytes(b"\x89PNG\r\n\x1a\n not really a png")
    out = tmp_path / "dataset"
    with caplog.at_level("WARNING"):
        assert main(["label", str(mixed), "--out", str(out), "--no-flips"]) == 0
    said = capsys.readouterr().out
    assert "1 unreadable skipped" in said
    assert [m for m in caplog.messages if m.startswith("skipped ") and "VLP_6_99.png" in m]
    assert (out / "data.yaml").is_file() and not list(out.glob("labels/*/VLP_6_99.txt"))
    assert str(out) in (out / "data.yaml").read_text() and ".partial" not in (out / "data.yaml").read_text()
    assert not list(tmp_path.glob(".dataset.partial-*"))
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "VLP_6_1.png").write_bytes(b"\x89PNG\r\n\x1a\n not really a png")
    assert main(["label", str(broken), "--out", str(tmp_path / "none")]) == 2
    assert "no image could be read" in capsys.readouterr().err
    assert not any((tmp_path / "none").rglob("*")) and not list(tmp_path.glob(".none.partial-*"))
