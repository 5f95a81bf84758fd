"""LED-ID classification of crops with an ONNX model (onnxruntime), as the thesis's CNN does (§4.4).

A model file describes itself in its ONNX metadata_props (written by `rig.learn.train.export`):
`names` (JSON list of LED ids, one per output), `frequencies_hz` (JSON list), `imgsz` (crop
side, px), `preprocess` (the crop recipe it was trained with), `version`, `arch`, and for the
fixed-time recipe `crop_span_us` (the time the crop window spans). Loading checks them against the
graph, so a model that does not match its metadata is refused, not guessed at.
Input: (N, 1, S, S) float32 crops made by the recipe named in `preprocess` (rig.vision.crops.RECIPES);
output: (N, C) softmax. The fixed-time recipe needs the row time of the image being cropped: the
camera's (given, else the embedded thesis camera's), scaled to the image's height as binning does.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig.errors import ConfigError
from rig.imaging.grey import to_grey
from rig.vision.crops import DISC_RECIPE, RECIPES, ROWS_RECIPE
from rig.vision.onnx import OnnxModel, open_model

REQUIRED_KEYS = ("names", "imgsz", "preprocess", "version")


@dataclass(frozen=True)
class Classification:
    led_id: str
    score: float           # the model's probability for led_id
    probabilities: np.ndarray


class LedClassifier:
    """An ONNX LED-ID classifier, from a path or an already opened `OnnxModel`; `threads` limits
    onnxruntime's intra-op threads (1 on the Pi). `camera` (a CameraModel; default the embedded
    thesis camera) gives the row time that the fixed-time recipe needs."""

    def __init__(self, model: "str | Path | OnnxModel", threads: int = 1, camera=None):
        self.onnx = model if isinstance(model, OnnxModel) else open_model(model, threads)
        self.path = self.onnx.path
        self.session = self.onnx.session
        meta = self.onnx.metadata
        missing = [k for k in REQUIRED_KEYS if k not in meta]
        if missing:
            raise ConfigError(f"{self.path}: metadata lacks {missing}; export it with `vlp-rig train`")
        self.metadata = dict(meta)
        self.classes: list[str] = json.loads(meta["names"])
        self.frequencies_hz: list[float] = json.loads(meta.get("frequencies_hz", "[]"))
        self.input_size = int(meta["imgsz"])
        self.version = meta["version"]
        if meta["preprocess"] not in RECIPES:
            raise ConfigError(f"{self.path}: unknown preprocess {meta['preprocess']!r}; "
                              f"this version knows {', '.join(RECIPES)}")
        self.recipe = meta["preprocess"]
        self.make_crop = RECIPES[self.recipe]
        self.span_us = None
        if self.recipe == ROWS_RECIPE:
            try:
                self.span_us = float(meta["crop_span_us"])
            except (KeyError, ValueError):
                self.span_us = 0.0
            if not self.span_us > 0:
                raise ConfigError(f"{self.path}: recipe {self.recipe} needs a positive crop_span_us in its metadata")
        if camera is None:
            from rig.model.camera import CameraModel
            camera = CameraModel.load()
        self.camera = camera
        self._check_graph()

    def _check_graph(self) -> None:
        inp, out = self.onnx.input_shape, self.onnx.output_shape
        self.input_name = self.onnx.input_name
        if list(inp[1:]) != [1, self.input_size, self.input_size]:
            raise ConfigError(f"{self.path}: input shape {inp} does not match imgsz {self.input_size}")
        if out[-1] != len(self.classes):
            raise ConfigError(f"{self.path}: {out[-1]} outputs but {len(self.classes)} names")

    def row_time_for(self, image_height: int) -> float:
        """Row time (µs) of an image `image_height` rows tall taken with the camera (binned or not)."""
        if not self.camera.row_time_us:
            raise ConfigError(f"camera file {self.camera.source} has no row_time_us; "
                              f"{self.path.name} (recipe {self.recipe}) needs it")
        return self.camera.row_time_us * self.camera.height / image_height

    def crop(self, gray: np.ndarray, box, row_time_us: float | None = None) -> np.ndarray:
        """The model's input crop of `box` in `gray`; `row_time_us` is the image's row time
        (default: the camera's, scaled to the image's height). Only the fixed-time recipe uses it."""
        if self.recipe != ROWS_RECIPE:
            return self.make_crop(gray, box, self.input_size)
        row_time = row_time_us or self.row_time_for(gray.shape[0])
        return self.make_crop(gray, box, self.input_size, rows=self.span_us / row_time)

    def predict(self, crops: np.ndarray) -> np.ndarray:
        """Class probabilities (N, C) for crops (N, S, S) in 0..1."""
        batch = np.asarray(crops, np.float32).reshape(-1, 1, self.input_size, self.input_size)
        return self.onnx.run(batch)

    def classify_crops(self, crops: np.ndarray) -> list[Classification]:
        probs = self.predict(crops)
        best = probs.argmax(1)
        return [Classification(self.classes[b], float(p[b]), p) for b, p in zip(best, probs)]

    def classify(self, image: np.ndarray, bboxes) -> list[Classification]:
        """Classify each box (x0, y0, x1, y1) of a grey or RGB image."""
        if len(bboxes) == 0:
            return []
        gray = to_grey(image)
        crops = np.stack([self.crop(gray, box) for box in bboxes])
        return self.classify_crops(crops)


def lit_box(crop: np.ndarray, level: float = 0.25) -> tuple[int, int, int, int]:
    """The box (x0, y0, x1, y1) of a crop's pixels brighter than `level` × its near-peak value."""
    peak = float(np.percentile(crop, 99.5))
    lit = crop > level * peak if peak > 0 else np.ones(crop.shape, bool)
    rows, cols = np.flatnonzero(lit.any(axis=1)), np.flatnonzero(lit.any(axis=0))
    if len(rows) < 2 or len(cols) < 2:
        return (0, 0, crop.shape[1], crop.shape[0])
    return (int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1)


class OnnxIdClassifier:
    """The positioning pipeline's `IdClassifier` (rig.vision.decode) backed by an ONNX model.

    `scores(crop, profile)` crops the region's grey crop with the model's recipe (the letterbox of
    its lit part, the whole-disc crop, or the fixed-time crop at the profile's row time) and
    returns the model's
    probabilities in room order: LEDs of the room the model does not know score 0, and classes of
    the model that are not in the room count as "none of these". With `replaces_physics` the
    Locator uses it alone; otherwise it votes with the frequency decoder.
    """

    def __init__(self, model: "LedClassifier | OnnxModel | str | Path", room, replaces_physics: bool = False):
        self.model = model if isinstance(model, LedClassifier) else LedClassifier(model)
        self.order = [self.model.classes.index(led.id) if led.id in self.model.classes else -1 for led in room.leds]
        if all(i < 0 for i in self.order):
            raise ConfigError(f"{self.model.path}: knows none of the room's LEDs "
                              f"(model: {', '.join(self.model.classes)})")
        self.replaces_physics = replaces_physics

    def scores(self, crop: np.ndarray, profile=None, crop_row_time_s: float | None = None) -> np.ndarray:
        crop = np.asarray(crop, np.float32)
        if self.model.recipe in (DISC_RECIPE, ROWS_RECIPE):   # the region's margins leave the rim clear
            box = (0, 0, crop.shape[1], crop.shape[0])
        else:
            box = lit_box(crop)
        row_time_s = crop_row_time_s or getattr(profile, "row_time_s", None)
        row_time_us = row_time_s * 1e6 if row_time_s else None
        if row_time_us is None and self.model.recipe == ROWS_RECIPE:
            raise ConfigError(f"{self.model.path.name}: the fixed-time recipe needs the region's row time (its profile)")
        probs = self.model.predict(self.model.crop(crop, box, row_time_us)[None])[0]
        return np.array([probs[i] if i >= 0 else 0.0 for i in self.order], np.float64)


def load_default() -> LedClassifier:
    """The small CNN shipped in models/ (`builtin:led_id_small`)."""
    from rig.vision.shipped_models import resolve_model

    return LedClassifier(resolve_model("builtin:led_id_small"))
