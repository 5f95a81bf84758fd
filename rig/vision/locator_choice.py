"""Choosing the locator: the ROI + frequency decoder, with a learned LED-ID classifier voting or
replacing the decoder, or the thesis's YOLO detector path (`locate --model/--yolo`, rig.toml
`[positioning] model / id_mode / yolo`).

Model values: a path to an ONNX file, or `builtin:NAME` for a model shipped in models/
(`builtin:led_id_small`), package data installed with vlp-rig. Each file is checked for being the right kind
of model before use, so a YOLO detector given as the classifier (or the reverse) is refused by
name instead of failing on the first frame. onnxruntime is imported only when a model is asked for.
"""

from __future__ import annotations

from pathlib import Path

from rig.errors import ConfigError
from rig.vision.shipped_models import BUILTIN_PREFIX, MODELS_DIR, resolve_model  # noqa: F401 (re-exported)

ID_MODES = ("vote", "replace")


def load_classifier(path: Path, room, id_mode: str = "vote"):
    """The OnnxIdClassifier of `path` for `room`; ConfigError naming the file when it is not one."""
    from rig.vision.classifier import OnnxIdClassifier
    from rig.vision.onnx import YOLO, open_model

    if id_mode not in ID_MODES:
        raise ConfigError(f"id mode {id_mode!r} is not one of {', '.join(ID_MODES)}")
    model = open_model(path)
    if model.kind == YOLO:
        raise ConfigError(f"{path}: a YOLO detector (3-channel image in, boxes out), not an LED-ID "
                          f"classifier; give it as --yolo (rig.toml [positioning] yolo)")
    return OnnxIdClassifier(model, room, replaces_physics=id_mode == "replace")


def load_yolo(path: Path, room):
    """The YoloDetector of `path`; ConfigError naming the file when it is not a detector of `room`'s LEDs."""
    from rig.vision.onnx import CLASSIFIER, open_model
    from rig.vision.yolo import YoloDetector

    model = open_model(path)
    if model.kind == CLASSIFIER:
        raise ConfigError(f"{path}: an LED-ID classifier (grey crop in, class scores out), not a YOLO "
                          f"detector; give it as --model (rig.toml [positioning] model)")
    detector = YoloDetector(model)
    ids = {led.id for led in room.leds}
    if detector.names is None:
        raise ConfigError(f"{path}: no class names in the metadata; cannot tell which box is which LED")
    if not ids & set(detector.names):
        raise ConfigError(f"{path}: detects none of the room's LEDs (model: {', '.join(detector.names)})")
    return detector


def make_locator(room, camera, *, model: Path | None = None, id_mode: str = "vote",
                 yolo: Path | None = None, kalman: bool = False, max_tilt_deg: float = 60.0,
                 max_position_sigma_m: float = 0.0, survey_sigma_m: float = 0.0,
                 intrinsics_sigma_px=(0.0, 0.0, 0.0, 0.0), yolo_centres: str = "outline"):
    """A Locator (optionally with a learned classifier) or, with `yolo`, a YoloLocator whose
    luminaire images are the outlines in its boxes (`yolo_centres` "outline") or the box centres
    ("box", the thesis's way). max_position_sigma_m > 0 refuses fixes less certain than that
    (the covariance of the ROI pipeline's centre and pose stages, which the outline way shares)."""
    if model is not None and yolo is not None:
        raise ConfigError(f"both an LED-ID classifier ({model}) and a YOLO detector ({yolo}) given; "
                          f"the YOLO path names the LEDs itself: choose one")
    if yolo is not None:
        if kalman:
            raise ConfigError("the stream filter (--kalman) works with the ROI pipeline, not with --yolo")
        from rig.vision.yolo_locate import CENTRES, YoloLocator
        if yolo_centres not in CENTRES:
            raise ConfigError(f"yolo_centres {yolo_centres!r}: one of {', '.join(CENTRES)}")
        return YoloLocator(load_yolo(yolo, room), room, camera, max_tilt_deg, centres=yolo_centres,
                           max_position_sigma_m=max_position_sigma_m or None, survey_sigma_m=survey_sigma_m,
                           intrinsics_sigma_px=tuple(intrinsics_sigma_px))
    from rig.vision.locator import Locator
    classifier = load_classifier(model, room, id_mode) if model is not None else None
    return Locator(room, camera, classifier=classifier, kalman=kalman, max_tilt_deg=max_tilt_deg,
                   max_position_sigma_m=max_position_sigma_m or None, survey_sigma_m=survey_sigma_m,
                   intrinsics_sigma_px=tuple(intrinsics_sigma_px))


def choice_for_config(cfg, *, model: str | None = None, id_mode: str | None = None,
                      yolo: str | None = None, yolo_centres: str | None = None) -> dict:
    """make_locator's options from rig.toml's [positioning]: the models (paths relative to the
    config's folder; the keyword values, when given - command-line flags, relative to the working
    directory - win), the mounting tilt and the uncertainty keys."""
    pos = cfg.positioning
    model_path = resolve_model(model) if model else (resolve_model(pos.model, cfg.base_dir) if pos.model else None)
    yolo_path = resolve_model(yolo) if yolo else (resolve_model(pos.yolo, cfg.base_dir) if pos.yolo else None)
    if model and not yolo:
        yolo_path = None                    # a classifier on the command line replaces the config's detector
    if yolo and not model:
        model_path = None
    return {"model": model_path, "id_mode": id_mode or pos.id_mode, "yolo": yolo_path,
            "yolo_centres": yolo_centres or pos.yolo_centres, "max_tilt_deg": float(pos.max_tilt_deg),
            "max_position_sigma_m": float(pos.max_position_sigma_m), "survey_sigma_m": float(pos.survey_sigma_m),
            "intrinsics_sigma_px": (float(pos.focal_sigma_px),) * 2 + (float(pos.principal_point_sigma_px),) * 2}


def locator_for_config(cfg, room, camera, *, model: str | None = None, id_mode: str | None = None,
                       yolo: str | None = None, kalman: bool = False):
    """make_locator with choice_for_config's models."""
    return make_locator(room, camera, **choice_for_config(cfg, model=model, id_mode=id_mode, yolo=yolo),
                        kalman=kalman)
