"""The learning path: crop datasets, auto-labelling, the LED-ID CNN, YOLO ONNX detection, evaluation.

Only `train.py` needs torch (the `train` extra); everything else runs with numpy, OpenCV and
onnxruntime, so a rig can use the shipped models without the training stack.
"""
