"""`vlp-rig label`: a detection dataset from captures, laid out as Ultralytics expects.

    DATASET/images/{train,val}/<stem>.png   grey 8-bit frames (and <stem>_hflip, <stem>_vflip)
    DATASET/labels/{train,val}/<stem>.txt   YOLO labels beside them
    DATASET/voc/<stem>.xml                  Pascal VOC, one per image
    DATASET/coco.json                       COCO, the whole set
    DATASET/data.yaml, classes.txt          class names = LED ids in room order

A capture and its flipped copies always land in the same split, so validation never sees a
mirror image of a training frame. An image that cannot be read is skipped and listed in the
summary (`skipped`); `vlp-rig label` builds the dataset in a temporary folder beside the one
asked for and renames it when done, so a run that fails leaves no half-written dataset.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from rig.errors import ConfigError, ImageError
from rig.learn.labels import FLIPS, LabelledImage, coco_document, data_yaml, flip, split_names, voc_xml, yolo_text
from rig.learn.regions import find_leds, grey_image, identify, name_by_pose
from rig.model.room import Room
from rig.progress import progress
from rig.storage import atomic_write
from rig.vision.frames import FrameView, load_file


def _put(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, data)


def grey8(view: FrameView) -> np.ndarray:
    grey = grey_image(view) * np.float32(255.0 / view.full_scale)
    return np.clip(np.rint(grey), 0, 255).astype(np.uint8)


class DatasetLabeller:
    """Labels queued captures into `out`; `final` is where the dataset will live once renamed
    (data.yaml names it), `out` by default."""

    def __init__(self, out: str | Path, room: Room, classifier=None, flips: bool = True,
                 final: str | Path | None = None):
        self.out = Path(out)
        self.final = Path(final) if final is not None else self.out
        self.skipped: list[str] = []            # "image: why", the images that could not be read
        self.names = [led.id for led in room.leds]
        self.classifier = classifier
        self.flips = FLIPS if flips else ()
        self.sources: list[tuple[Path, Room, object]] = []
        self.items: list[LabelledImage] = []

    def add(self, image: Path, room: Room, camera) -> None:
        """Queue one capture; the work happens in `finish`, once the split is known."""
        self.sources.append((Path(image), room, camera))

    def finish(self, val_fraction: float = 0.25, seed: int = 0) -> dict:
        stems = [p.stem for p, _, _ in self.sources]
        if len(set(stems)) != len(stems):
            first: dict[str, Path] = {}
            for p, _, _ in self.sources:
                if p.stem in first:
                    raise ConfigError(f"{first[p.stem]} and {p} share the name {p.stem}: label them into "
                                      "separate datasets, or rename one")
                first[p.stem] = p
        splits = split_names(stems, val_fraction, seed)
        for path, room, camera in progress(self.sources, "label", "image"):
            try:
                self._label_one(path, room, camera, splits[path.stem])
            except ImageError as exc:            # a corrupt frame: the others are still a dataset
                self.skipped.append(str(exc) if str(path.name) in str(exc) else f"{path}: {exc}")
        if not self.items:
            raise ConfigError("no image could be read: " + "; ".join(self.skipped))
        _put(self.out / "coco.json", json.dumps(coco_document(self.items, self.names), indent=1).encode())
        _put(self.out / "data.yaml", data_yaml(str(self.final), self.names).encode())
        _put(self.out / "classes.txt", ("\n".join(self.names) + "\n").encode())
        return {"sources": len(self.sources) - len(self.skipped), "skipped": self.skipped, "images": len(self.items),
                "boxes": sum(len(i.boxes) for i in self.items),
                "train": sum(i.split == "train" for i in self.items),
                "val": sum(i.split == "val" for i in self.items)}

    def _label_one(self, path: Path, room: Room, camera, split: str) -> None:
        view = load_file(path)
        named, missed = name_by_pose(identify(find_leds(view, room, camera), view, room, self.classifier),
                                     view, room, camera)
        boxes, classes, cut = [], [], []
        for led in named + missed:
            if led.led_id in self.names:
                boxes.append(led.bbox); classes.append(self.names.index(led.led_id))
                cut.append(led.visible_fraction < 0.999)
        image = grey8(view)
        self._write(path.stem, image, boxes, classes, cut, split)
        for kind in self.flips:
            flipped, f_boxes, f_classes, f_cut = flip(image, boxes, classes, cut, kind)
            self._write(f"{path.stem}_{kind}", flipped, f_boxes, f_classes, f_cut, split)

    def _write(self, stem: str, image: np.ndarray, boxes, classes, cut, split: str) -> None:
        h, w = image.shape[:2]
        item = LabelledImage(f"{stem}.png", split, w, h, list(boxes), list(classes), list(cut))
        _put(self.out / "images" / split / item.name, cv2.imencode(".png", image)[1].tobytes())
        _put(self.out / "labels" / split / f"{stem}.txt", yolo_text(item).encode())
        _put(self.out / "voc" / f"{stem}.xml", voc_xml(item, self.names, f"images/{split}").encode())
        self.items.append(item)
