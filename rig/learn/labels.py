"""Annotation formats for a labelled LED dataset: YOLO txt, Pascal VOC XML, COCO JSON, data.yaml.

Boxes are (x0, y0, x1, y1) in pixel-edge coordinates (the image spans 0..W × 0..H). YOLO lines
are `class cx cy w h` normalised to the image; VOC writes 1-based inclusive integer pixels (its
convention); COCO writes [x, y, w, h] floats with 1-based category ids. Pure formatting, no I/O,
and `flip` moves boxes with the pixels using Albumentations.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from xml.etree import ElementTree as ET

import numpy as np

from rig.errors import ConfigError


@dataclass
class LabelledImage:
    name: str                       # file name of the written image, e.g. VLP_6_1_hflip.png
    split: str                      # train or val
    width: int
    height: int
    boxes: list[tuple[float, float, float, float]] = field(default_factory=list)
    classes: list[int] = field(default_factory=list)
    truncated: list[bool] = field(default_factory=list)


def yolo_text(item: LabelledImage) -> str:
    lines = []
    for (x0, y0, x1, y1), cls in zip(item.boxes, item.classes):
        cx, cy = (x0 + x1) / 2 / item.width, (y0 + y1) / 2 / item.height
        w, h = (x1 - x0) / item.width, (y1 - y0) / item.height
        lines.append(f"{cls} {cx:.6f} {cy:.6f} {w:.6f} {h:.6f}")
    return "\n".join(lines) + ("\n" if lines else "")


def parse_yolo_text(text: str, where: str, classes: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The classes (K,) and normalised `cx cy w h` rows (K, 4) of a YOLO label file's text;
    ConfigError naming `where` and the line when a line is not `class cx cy w h` with a known
    class and four finite numbers in [0, 1] (a NaN would train silently into a NaN loss)."""
    rows = [(n, line.split()) for n, line in enumerate(text.splitlines(), 1) if line.strip()]
    for n, row in rows:
        _check_yolo_row(f"{where}:{n}", row, classes)
    cls = np.array([int(r[0]) for _, r in rows], int)
    return cls, np.array([[float(x) for x in r[1:]] for _, r in rows], float).reshape(-1, 4)


def _check_yolo_row(where: str, row: list[str], classes: int | None) -> None:
    if len(row) != 5:
        raise ConfigError(f"{where}: expected 'class cx cy w h', got {len(row)} fields")
    try:
        cls, values = int(row[0]), [float(v) for v in row[1:]]
    except ValueError:
        raise ConfigError(f"{where}: expected an integer class and four numbers, got {' '.join(row)!r}") from None
    if not all(math.isfinite(v) and 0.0 <= v <= 1.0 for v in values):
        raise ConfigError(f"{where}: box {' '.join(row[1:])} is not four finite numbers in [0, 1]")
    if cls < 0 or (classes is not None and cls >= classes):
        raise ConfigError(f"{where}: class {cls} is not in classes.txt (0-{(classes or 1) - 1})")


def voc_xml(item: LabelledImage, names: list[str], folder: str = "images") -> str:
    root = ET.Element("annotation")
    ET.SubElement(root, "folder").text = folder
    ET.SubElement(root, "filename").text = item.name
    ET.SubElement(ET.SubElement(root, "source"), "database").text = "vlp-rig"
    size = ET.SubElement(root, "size")
    for tag, value in (("width", item.width), ("height", item.height), ("depth", 1)):
        ET.SubElement(size, tag).text = str(value)
    ET.SubElement(root, "segmented").text = "0"
    for box, cls, cut in zip(item.boxes, item.classes, item.truncated or [False] * len(item.boxes)):
        obj = ET.SubElement(root, "object")
        ET.SubElement(obj, "name").text = names[cls]
        ET.SubElement(obj, "pose").text = "Unspecified"
        ET.SubElement(obj, "truncated").text = "1" if cut else "0"
        ET.SubElement(obj, "difficult").text = "0"
        bnd = ET.SubElement(obj, "bndbox")
        x0, y0, x1, y1 = box
        for tag, value in (("xmin", int(np.floor(x0)) + 1), ("ymin", int(np.floor(y0)) + 1),
                           ("xmax", int(np.ceil(x1))), ("ymax", int(np.ceil(y1)))):
            ET.SubElement(bnd, tag).text = str(value)
    ET.indent(root)
    return ET.tostring(root, encoding="unicode") + "\n"


def coco_document(items: list[LabelledImage], names: list[str]) -> dict:
    images, annotations = [], []
    for image_id, item in enumerate(items, start=1):
        images.append({"id": image_id, "file_name": f"images/{item.split}/{item.name}",
                       "width": item.width, "height": item.height})
        for (x0, y0, x1, y1), cls in zip(item.boxes, item.classes):
            w, h = x1 - x0, y1 - y0
            annotations.append({"id": len(annotations) + 1, "image_id": image_id, "category_id": cls + 1,
                                "bbox": [round(x0, 3), round(y0, 3), round(w, 3), round(h, 3)],
                                "area": round(w * h, 3), "iscrowd": 0})
    return {"info": {"description": "LED luminaires labelled by vlp-rig"},
            "images": images, "annotations": annotations,
            "categories": [{"id": i + 1, "name": n, "supercategory": "led"} for i, n in enumerate(names)]}


def data_yaml(dataset_dir: str, names: list[str]) -> str:
    """The Ultralytics dataset file (absolute `path`: Ultralytics resolves relative ones elsewhere)."""
    lines = ["# written by vlp-rig label; train with e.g. `yolo detect train data=data.yaml`",
             f"path: {os.path.abspath(dataset_dir)}", "train: images/train", "val: images/val",
             f"nc: {len(names)}", "names:"]
    lines += [f"  {i}: {n!r}".replace("'", '"') for i, n in enumerate(names)]
    return "\n".join(lines) + "\n"


FLIPS = ("hflip", "vflip")


def flip(image: np.ndarray, boxes, classes, truncated, kind: str):
    """(image, boxes, classes, truncated) flipped horizontally or vertically, boxes moved with the pixels."""
    os.environ.setdefault("NO_ALBUMENTATIONS_UPDATE", "1")    # no network check at import
    try:
        import albumentations as A
    except ImportError as exc:
        raise ConfigError("flip augmentation needs Albumentations: pip install 'vlp-rig[label]'") from exc
    transform = {"hflip": A.HorizontalFlip(p=1.0), "vflip": A.VerticalFlip(p=1.0)}[kind]
    pipeline = A.Compose([transform], bbox_params=A.BboxParams(format="pascal_voc", label_fields=["classes", "truncated"]))
    out = pipeline(image=image, bboxes=np.asarray(boxes, np.float32).reshape(-1, 4), classes=list(classes),
                   truncated=list(truncated))
    return (out["image"], [tuple(float(v) for v in b) for b in out["bboxes"]], [int(c) for c in out["classes"]],
            [bool(t) for t in out["truncated"]])


def split_names(stems: list[str], val_fraction: float, seed: int) -> dict[str, str]:
    """Image stem -> train/val, at random but reproducibly, at least one of each when possible."""
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(stems))
    n_val = int(round(len(stems) * val_fraction))
    if len(stems) >= 2:
        n_val = min(max(n_val, 1), len(stems) - 1)
    val = {stems[i] for i in order[:n_val]}
    return {s: ("val" if s in val else "train") for s in stems}
