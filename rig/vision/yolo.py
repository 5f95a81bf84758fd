"""YOLOv5/YOLOv8 detectors exported to ONNX (Ultralytics layouts): letterbox, decode, NMS.

An alternative to ROI + frequency decoder: one network boxes and names every luminaire (the
thesis's YOLOv5s, §4). Output layouts understood:
- v5: (1, N, 5 + C) rows of cx, cy, w, h, objectness, C class probabilities; score = obj × cls;
- v8: (1, 4 + C, N) columns of cx, cy, w, h, C class scores; score = max class score.
Boxes are in the letterboxed input's pixels; they are mapped back to the original image.
NMS is per class, greedy, with the thesis's thresholds (confidence 0.35, IoU 0.45).
Class names come from the model's metadata (`names`, as Ultralytics writes it) or the caller.
"""

from __future__ import annotations

import ast
import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from rig.errors import ConfigError
from rig.vision.onnx import OnnxModel, open_model

CONFIDENCE = 0.35
IOU = 0.45
PAD_VALUE = 114


@dataclass(frozen=True)
class Letterbox:
    """How an image was fitted into the network input: scale, then padding (left, top)."""
    scale: float
    left: int
    top: int

    def to_image(self, boxes: np.ndarray) -> np.ndarray:
        """Boxes (N, 4) x0 y0 x1 y1 in network pixels -> original image pixels."""
        out = np.asarray(boxes, np.float64).copy()
        out[:, [0, 2]] = (out[:, [0, 2]] - self.left) / self.scale
        out[:, [1, 3]] = (out[:, [1, 3]] - self.top) / self.scale
        return out


@dataclass(frozen=True)
class Detection:
    bbox: tuple[float, float, float, float]   # x0, y0, x1, y1, original image pixels
    score: float
    class_index: int
    led_id: str


def _corners(box) -> tuple[float, float, float, float]:
    """A box's x0, y0, x1, y1 as plain floats."""
    x0, y0, x1, y1 = (float(v) for v in box)
    return x0, y0, x1, y1


def letterbox(image: np.ndarray, size: tuple[int, int], convert=None) -> tuple[np.ndarray, Letterbox]:
    """Resize keeping the aspect ratio to fit `size` = (height, width), pad with grey 114, centred.
    `convert` (e.g. to_rgb8) is applied after the resize, before the padding: converting the
    small image instead of the full frame is what keeps a 16-bit 8 MP frame cheap."""
    h, w = image.shape[:2]
    out_h, out_w = size
    scale = min(out_h / h, out_w / w)
    new_w, new_h = int(round(w * scale)), int(round(h * scale))
    dw, dh = (out_w - new_w) / 2, (out_h - new_h) / 2
    left, top = int(round(dw - 0.1)), int(round(dh - 0.1))
    resized = cv2.resize(image, (new_w, new_h), interpolation=cv2.INTER_LINEAR) if (new_w, new_h) != (w, h) else image
    if convert is not None:
        resized = convert(resized)
    canvas = np.full((out_h, out_w) + resized.shape[2:], PAD_VALUE, dtype=resized.dtype)
    canvas[top:top + new_h, left:left + new_w] = resized
    return canvas, Letterbox(scale, left, top)


def to_rgb8(image: np.ndarray) -> np.ndarray:
    """8-bit RGB from grey or RGB, 8/16-bit or float 0..1 (the way `vlp-rig label` writes images)."""
    img = np.asarray(image)
    if img.dtype == np.uint16:
        img = cv2.convertScaleAbs(img, alpha=1 / 257.0)     # rounds and saturates, one pass
    elif img.dtype != np.uint8:
        img = np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    return img


def _xywh_to_xyxy(xywh: np.ndarray) -> np.ndarray:
    cx, cy, w, h = xywh.T
    return np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)


def decode(output: np.ndarray, n_classes: int | None = None, layout: str | None = None,
           confidence: float = CONFIDENCE):
    """(boxes xyxy (M, 4), scores (M,), classes (M,)) above `confidence`, before NMS."""
    out = np.asarray(output, np.float64)
    if out.ndim == 3:
        if out.shape[0] != 1:
            raise ValueError(f"batch of {out.shape[0]} outputs; decode one image at a time")
        out = out[0]
    layout = layout or guess_layout(out.shape, n_classes)
    if layout == "v8":
        rows = out.T
        cls_scores = rows[:, 4:]
    elif layout == "v5":
        rows = out
        cls_scores = rows[:, 5:] * rows[:, 4:5]
    else:
        raise ValueError(f"unknown layout {layout!r}; expected v5 or v8")
    if cls_scores.shape[1] == 0:
        raise ValueError(f"output shape {output.shape} has no class columns for layout {layout}")
    classes = cls_scores.argmax(1)
    scores = cls_scores[np.arange(len(rows)), classes]
    keep = scores > confidence
    return _xywh_to_xyxy(rows[keep, :4]), scores[keep], classes[keep]


def guess_layout(shape, n_classes: int | None) -> str:
    """v5 or v8 from a (rows, cols) output shape and, when known, the number of classes."""
    a, b = shape[-2], shape[-1]
    if n_classes is not None:
        if b == 5 + n_classes and a != 4 + n_classes:
            return "v5"
        if a == 4 + n_classes and b != 5 + n_classes:
            return "v8"
    return "v8" if a < b else "v5"   # anchors outnumber attributes


def iou_one_to_many(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    ix0 = np.maximum(box[0], boxes[:, 0]); iy0 = np.maximum(box[1], boxes[:, 1])
    ix1 = np.minimum(box[2], boxes[:, 2]); iy1 = np.minimum(box[3], boxes[:, 3])
    inter = np.clip(ix1 - ix0, 0, None) * np.clip(iy1 - iy0, 0, None)
    area = (box[2] - box[0]) * (box[3] - box[1])
    areas = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    return inter / np.maximum(area + areas - inter, 1e-12)


def nms(boxes: np.ndarray, scores: np.ndarray, classes: np.ndarray, iou: float = IOU,
        max_det: int = 300) -> np.ndarray:
    """Indices kept by greedy per-class NMS, best score first: a box is dropped when its IoU
    with a kept box of the same class exceeds `iou`."""
    order = np.argsort(-scores, kind="stable")
    kept: list[int] = []
    for i in order:
        same = [k for k in kept if classes[k] == classes[i]]
        if same and iou_one_to_many(boxes[i], boxes[same]).max() > iou:
            continue
        kept.append(int(i))
        if len(kept) >= max_det:
            break
    return np.array(kept, dtype=int)


def parse_names(text: str) -> list[str]:
    """Class names from metadata: a JSON list, or the Python dict literal Ultralytics writes."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        value = ast.literal_eval(text)   # literals only; never eval()
    if isinstance(value, dict):
        return [str(value[k]) for k in sorted(value, key=int)]
    return [str(v) for v in value]


class YoloDetector:
    """A YOLOv5/v8 ONNX detector; `detect(image)` returns Detections in image pixels."""

    def __init__(self, model: "str | Path | OnnxModel", names: list[str] | None = None,
                 confidence: float = CONFIDENCE, iou: float = IOU, layout: str | None = None, threads: int = 1):
        self.onnx = model if isinstance(model, OnnxModel) else open_model(model, threads)
        self.path, self.session = self.onnx.path, self.onnx.session
        meta = self.onnx.metadata
        self.names = names or (parse_names(meta["names"]) if "names" in meta else None)
        self.input_name = self.onnx.input_name
        self.input_size = self._input_size(self.onnx.input_shape, meta)
        self.confidence, self.iou, self.layout = confidence, iou, layout

    def _input_size(self, shape, meta) -> tuple[int, int]:
        h, w = shape[2], shape[3]
        if isinstance(h, int) and isinstance(w, int):
            return h, w
        if "imgsz" in meta:
            size = ast.literal_eval(meta["imgsz"])
            size = [size, size] if isinstance(size, int) else list(size)
            return int(size[0]), int(size[1])
        raise ConfigError(f"{self.path}: dynamic input size and no imgsz in the metadata")

    def preprocess(self, image: np.ndarray) -> tuple[np.ndarray, Letterbox]:
        boxed, box = letterbox(image, self.input_size, convert=to_rgb8)
        tensor = boxed.transpose(2, 0, 1)[None].astype(np.float32) * np.float32(1 / 255.0)
        return np.ascontiguousarray(tensor), box

    def postprocess(self, output: np.ndarray, box: Letterbox, image_shape) -> list[Detection]:
        n_classes = len(self.names) if self.names else None
        boxes, scores, classes = decode(output, n_classes, self.layout, self.confidence)
        keep = nms(boxes, scores, classes, self.iou)
        if len(keep) == 0:
            return []
        h, w = image_shape[:2]
        mapped = box.to_image(boxes[keep])
        mapped[:, [0, 2]] = mapped[:, [0, 2]].clip(0, w)
        mapped[:, [1, 3]] = mapped[:, [1, 3]].clip(0, h)
        return [Detection(_corners(b), float(scores[k]), int(classes[k]), self._name(int(classes[k])))
                for b, k in zip(mapped, keep)]

    def _name(self, index: int) -> str:
        if self.names and index < len(self.names):
            return self.names[index]
        return str(index)

    def detect(self, image: np.ndarray) -> list[Detection]:
        tensor, box = self.preprocess(image)
        output = self.onnx.run(tensor)
        return self.postprocess(output, box, image.shape)
