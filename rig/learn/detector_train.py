"""Training the luminaire detector (rig.learn.detector) on datasets written by `vlp-rig label`.

Each labelled frame is letterboxed once, exactly as `locate --yolo` letterboxes it at run time
(rig.vision.yolo.letterbox: linear resize, grey 114 padding), and kept as 8-bit grey with its
boxes in network pixels; `--cache FILE` keeps that array between runs. Augmentation never
rescales: the stripe period in network pixels is what names a luminaire, so only flips (which
keep the period), gain, an offset and noise are used. Training is on whole letterboxed frames,
so cut discs at the image border are seen as the network sees them at run time.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from rig.errors import ConfigError
from rig.learn import detector as det
from rig.learn.labels import parse_yolo_text
from rig.progress import progress
from rig.vision.yolo import letterbox

log = logging.getLogger("rig.learn.detector")


@dataclass
class DetectionSet:
    images: np.ndarray            # (N, H, W) uint8 letterboxed grey
    boxes: list[np.ndarray]       # per image (K, 4) x0 y0 x1 y1, network pixels
    classes: list[np.ndarray]     # per image (K,) class index
    split: list[str]              # train / val (the labeller's split)
    names: list[str]


def read_yolo_labels(path: Path, width: int, height: int, classes: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The boxes (x0 y0 x1 y1 pixels) and classes of a YOLO label file (none where there is no
    file); ConfigError naming the file and line of a line that is not a box (labels.parse_yolo_text)."""
    text = path.read_text() if path.is_file() else ""
    cls, v = parse_yolo_text(text, str(path), classes)
    cx, cy, w, h = v[:, 0] * width, v[:, 1] * height, v[:, 2] * width, v[:, 3] * height
    return np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], 1), cls


def load_datasets(folders: list[Path], imgsz: tuple[int, int]) -> DetectionSet:
    """Every image of the `vlp-rig label` datasets, letterboxed to imgsz (H, W)."""
    images, boxes, classes, split, names = [], [], [], [], None
    for folder in folders:
        classes_txt = folder / "classes.txt"
        if not classes_txt.is_file():
            raise ConfigError(f"{folder}: not a dataset written by vlp-rig label (no classes.txt)")
        these = classes_txt.read_text().split()
        if names is not None and these != names:
            raise ConfigError(f"{folder}: classes {these} differ from {names}")
        names = these
        for part in ("train", "val"):
            for image_path in sorted((folder / "images" / part).glob("*.png")):
                grey = cv2.imread(str(image_path), cv2.IMREAD_GRAYSCALE)
                if grey is None:
                    raise ConfigError(f"{image_path}: cannot read the image")
                h, w = grey.shape
                bxs, cls = read_yolo_labels(folder / "labels" / part / f"{image_path.stem}.txt", w, h, len(names))
                boxed, lb = letterbox(grey, imgsz)
                bxs = bxs * lb.scale + np.array([lb.left, lb.top, lb.left, lb.top])
                images.append(boxed); boxes.append(bxs.astype(np.float32)); classes.append(cls); split.append(part)
    if not images:
        raise ConfigError(f"no labelled images in {', '.join(map(str, folders))}")
    return DetectionSet(np.stack(images), boxes, classes, split, names)


def save_cache(data: DetectionSet, path: Path) -> None:
    counts = np.array([len(b) for b in data.boxes])
    np.savez_compressed(path, images=data.images, counts=counts, split=np.array(data.split), names=np.array(data.names),
                        boxes=np.concatenate(data.boxes) if counts.sum() else np.zeros((0, 4)),
                        classes=np.concatenate(data.classes) if counts.sum() else np.zeros(0, int))


def load_cache(path: Path) -> DetectionSet:
    z = np.load(path)
    ends = np.cumsum(z["counts"])
    starts = ends - z["counts"]
    return DetectionSet(z["images"], [z["boxes"][a:b] for a, b in zip(starts, ends)],
                        [z["classes"][a:b] for a, b in zip(starts, ends)], [str(v) for v in z["split"]],
                        [str(v) for v in z["names"]])


def augment(image: np.ndarray, boxes: np.ndarray, rng) -> tuple[np.ndarray, np.ndarray]:
    """Flips (boxes move with the pixels), gain 0.6-1.4, offset, noise; never a rescale."""
    h, w = image.shape
    img = image.astype(np.float32)
    b = boxes.copy()
    if rng.random() < 0.5:
        img = img[:, ::-1]
        b[:, [0, 2]] = w - b[:, [2, 0]]
    if rng.random() < 0.5:
        img = img[::-1]
        b[:, [1, 3]] = h - b[:, [3, 1]]
    img = img * rng.uniform(0.6, 1.4) + rng.uniform(-4, 6) + rng.normal(0, rng.uniform(0, 3), img.shape)
    img = np.clip(img, 0, 255)
    return np.ascontiguousarray(img, dtype=np.float32), b


def train(data: DetectionSet, epochs: int, batch: int, seed: int, lr: float = 3e-3, log_every: int = 1):
    """A TinyDetector trained on the train split: AdamW, one-cycle learning rate, one torch thread."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    net = det.TinyDetector(len(data.names))
    train_idx = [i for i, s in enumerate(data.split) if s == "train"] or list(range(len(data.split)))
    steps = epochs * max(1, len(train_idx) // batch)
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=steps, pct_start=0.15)
    h, w = data.images.shape[1:]
    grid = (h // det.STRIDE, w // det.STRIDE)
    started = time.perf_counter()
    for epoch in progress(range(epochs), "train-detector", "epoch"):
        net.train()
        order = rng.permutation(train_idx)
        sums = {"loss": 0.0, "obj": 0.0, "names": 0.0, "l1": 0.0, "iou": 0.0}
        n = 0
        for k in range(0, len(order) - batch + 1, batch):
            pairs = [augment(data.images[i], data.boxes[i], rng) for i in order[k:k + batch]]
            x = torch.from_numpy(np.stack([p[0] for p in pairs]))[:, None] / 255.0
            cls_t, box_t, pos = det.assign_targets([p[1] for p in pairs], [data.classes[i] for i in order[k:k + batch]],
                                                   grid, len(data.names))
            total, parts = det.loss(*net(x.expand(-1, 3, -1, -1)), cls_t, box_t, pos)
            opt.zero_grad()
            total.backward()
            opt.step()
            sched.step()
            sums["loss"] += float(total.detach()); n += 1
            for key, value in parts.items():
                sums[key] += value
        if (epoch + 1) % log_every == 0 or epoch + 1 == epochs:
            log.info("epoch %d/%d  %s  %.0f s", epoch + 1, epochs,
                     "  ".join(f"{k} {v / max(n, 1):.3f}" for k, v in sums.items()), time.perf_counter() - started)
    return net.eval(), time.perf_counter() - started


@dataclass(frozen=True)
class Validation:
    """The exported detector on the validation frames: of the labelled luminaires, how many it
    boxes (IoU at least 0.5 with one of its boxes) and names right, and its boxes around nothing."""
    frames: int
    luminaires: int
    boxed: int
    named: int
    extra: int

    def line(self) -> str:
        if not self.frames:
            return "validation: no val frames in the datasets (`vlp-rig label --val-fraction`), nothing measured"
        share = lambda n: f"{100 * n / max(self.luminaires, 1):.1f} %"      # noqa: E731
        return (f"validation: {self.frames} frames, {self.luminaires} luminaires: {self.boxed} boxed "
                f"({share(self.boxed)}), {self.named} named right ({share(self.named)}), "
                f"{self.extra} boxes around nothing")

    @property
    def finds_nothing(self) -> bool:
        return self.luminaires > 0 and self.boxed == 0


MATCH_IOU = 0.5


def validate(model_path: Path, data: DetectionSet) -> Validation:
    """`model_path` run on the val split as `locate --yolo` runs it (onnxruntime, its NMS)."""
    from rig.vision.yolo import YoloDetector, iou_one_to_many

    detector = YoloDetector(model_path)
    val = [i for i, part in enumerate(data.split) if part == "val"]
    luminaires = boxed = named = extra = 0
    for i in val:
        found = detector.detect(data.images[i])
        boxes = np.array([d.bbox for d in found], float).reshape(-1, 4)
        free = np.ones(len(found), bool)
        for box, cls in zip(data.boxes[i], data.classes[i]):
            luminaires += 1
            overlap = np.where(free, iou_one_to_many(box, boxes), 0.0) if len(found) else np.zeros(0)
            if len(overlap) and overlap.max() >= MATCH_IOU:
                best = int(overlap.argmax())
                free[best] = False
                boxed += 1
                named += found[best].class_index == int(cls)
        extra += int(free.sum())
    return Validation(len(val), luminaires, boxed, named, extra)
