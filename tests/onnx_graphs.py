"""Small ONNX graphs with known outputs, shared by the YOLO and model-wiring tests."""

from __future__ import annotations

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper


def constant_model(path, output: np.ndarray, input_hw=(64, 64), metadata: dict | None = None):
    """An ONNX graph that ignores its image and returns `output` (it still reads the input)."""
    h, w = input_hw
    const = numpy_helper.from_array(output.astype(np.float32), "table")
    nodes = [
        helper.make_node("ReduceSum", ["images"], ["total"], keepdims=0),
        helper.make_node("Mul", ["total", "zero"], ["nothing"]),
        helper.make_node("Add", ["table", "nothing"], ["output0"]),
    ]
    graph = helper.make_graph(
        nodes, "constant_yolo",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, h, w])],
        [helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(output.shape))],
        initializer=[const, numpy_helper.from_array(np.zeros((), np.float32), "zero")])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    for key, value in (metadata or {}).items():
        model.metadata_props.add(key=key, value=value)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def v8_output(rows):
    """rows of (cx, cy, w, h, score per class...) -> (1, 4 + C, N)."""
    return np.asarray(rows, np.float32).T[None]


def truth_box_rows(frame, room, size: int = 640) -> list[list[float]]:
    """YOLOv8 rows (cx, cy, w, h, score per room LED) of the simulator's true boxes of `frame`,
    in a size x size letterboxed input."""
    names = [led.id for led in room.leds]
    h, w = frame.bayer.shape
    scale = size / max(w, h)
    top = int(round((size - round(h * scale)) / 2 - 0.1))
    rows = []
    for led in frame.leds:
        x0, y0, x1, y1 = (v + 0.5 for v in led.bbox)         # pixel edges
        scores = [0.0] * len(names)
        scores[names.index(led.id)] = 0.9
        rows.append([(x0 + x1) / 2 * scale, (y0 + y1) / 2 * scale + top, (x1 - x0) * scale, (y1 - y0) * scale, *scores])
    return rows


def truth_box_detector(path, frame, room, size: int = 640):
    """A YOLOv8-layout ONNX graph whose output is the simulator's true boxes of `frame`."""
    names = [led.id for led in room.leds]
    return constant_model(path, v8_output(truth_box_rows(frame, room, size)), input_hw=(size, size),
                          metadata={"names": str(dict(enumerate(names)))})
