"""LED-ID classification of crops with an ONNX model (onnxruntime), as the thesis's CNN does (§4.4).

A model file describes itself in its ONNX metadata_props (written by `rig.learn.train.export`):
`names` (JSON list of LED ids, one per output), `frequencies_hz` (JSON list), `imgsz` (crop
side, px), `preprocess` (the crop recipe it was trained with), `version`, `arch`. Loading checks
them against the graph, so a model that does not match its metadata is refused, not guessed at.
Input: (N, 1, S, S) float32 crops from `rig.learn.crops.letterbox_crop`; output: (N, C) softmax.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig.errors import ConfigError
from rig.learn.crops import letterbox_crop, to_gray

PREPROCESS = "gray-letterbox-minmax-v1"   # crops.letterbox_crop: grey, 2/99.5 % percentile stretch, black pad
REQUIRED_KEYS = ("names", "imgsz", "preprocess", "version")


@dataclass(frozen=True)
class Classification:
    led_id: str
    score: float           # the model's probability for led_id
    probabilities: np.ndarray


class LedClassifier:
    """An ONNX LED-ID classifier; `threads` limits onnxruntime's intra-op threads (1 on the Pi)."""

    def __init__(self, path: str | Path, threads: int = 1):
        import onnxruntime as ort

        self.path = Path(path)
        if not self.path.is_file():
            raise ConfigError(f"{self.path}: no such model file")
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(str(self.path), options, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own unrelated exception types
            raise ConfigError(f"{self.path}: not a loadable ONNX model: {exc}") from exc
        meta = self.session.get_modelmeta().custom_metadata_map
        missing = [k for k in REQUIRED_KEYS if k not in meta]
        if missing:
            raise ConfigError(f"{self.path}: metadata lacks {missing}; export it with `vlp-rig train`")
        self.metadata = dict(meta)
        self.classes: list[str] = json.loads(meta["names"])
        self.frequencies_hz: list[float] = json.loads(meta.get("frequencies_hz", "[]"))
        self.input_size = int(meta["imgsz"])
        self.version = meta["version"]
        if meta["preprocess"] != PREPROCESS:
            raise ConfigError(f"{self.path}: preprocess {meta['preprocess']!r} is not {PREPROCESS!r}")
        self._check_graph()

    def _check_graph(self) -> None:
        inp = self.session.get_inputs()[0]
        out = self.session.get_outputs()[0]
        self.input_name = inp.name
        if list(inp.shape[1:]) != [1, self.input_size, self.input_size]:
            raise ConfigError(f"{self.path}: input shape {inp.shape} does not match imgsz {self.input_size}")
        if out.shape[-1] != len(self.classes):
            raise ConfigError(f"{self.path}: {out.shape[-1]} outputs but {len(self.classes)} names")

    def predict(self, crops: np.ndarray) -> np.ndarray:
        """Class probabilities (N, C) for crops (N, S, S) in 0..1."""
        batch = np.asarray(crops, np.float32).reshape(-1, 1, self.input_size, self.input_size)
        return self.session.run(None, {self.input_name: batch})[0]

    def classify_crops(self, crops: np.ndarray) -> list[Classification]:
        probs = self.predict(crops)
        best = probs.argmax(1)
        return [Classification(self.classes[b], float(p[b]), p) for b, p in zip(best, probs)]

    def classify(self, image: np.ndarray, bboxes) -> list[Classification]:
        """Classify each box (x0, y0, x1, y1) of a grey or RGB image."""
        if len(bboxes) == 0:
            return []
        gray = to_gray(image)
        crops = np.stack([letterbox_crop(gray, box, self.input_size) for box in bboxes])
        return self.classify_crops(crops)


def load_default() -> LedClassifier:
    """The small CNN shipped in the repository's models/ folder (for a source checkout)."""
    path = Path(__file__).resolve().parents[2] / "models" / "led_id_small.onnx"
    return LedClassifier(path)
