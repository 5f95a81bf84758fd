"""Simulated datasets on disk: frames named like the rig's captures, plus their ground truth.

A dataset folder holds VLP_<Point>_<Iteration>.tiff (demosaiced with rawpy from the DNG, as the
rig does), optionally the .dng, and room.toml, camera.yaml and truth.jsonl (one JSON object per
frame, in frame order).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from rig.imaging.raw import demosaic_dng, dng_bytes, tiff_bytes
from rig.sim.render import SimFrame, Simulator
from rig.sim.scenarios import cropped_camera
from rig.sim.shots import ShotSpec
from rig.storage import append_line, atomic_write


class DatasetWriter:
    """Writes rendered frames and their truth into one folder."""

    def __init__(self, out: str | Path, simulator: Simulator, write_dng: bool = True,
                 image_format: str = "tiff", jpeg_quality: int = 90):
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.sim = simulator
        self.write_dng = write_dng
        self.image_format = image_format
        self.jpeg_quality = jpeg_quality
        self.truth_path = self.out / "truth.jsonl"
        self.truth_path.write_text("")
        simulator.room.save(self.out / "room.toml")
        simulator.camera.save(self.out / "camera.yaml")

    def write(self, shot: ShotSpec, frame: SimFrame) -> Path:
        meta = frame.metadata
        colour_gains = tuple(meta.get("ColourGains", (1.0, 1.0)))
        dng = dng_bytes(frame.bayer, frame.sensor.pattern, frame.sensor.black_level,
                        frame.sensor.white_level, colour_gains)
        if self.write_dng:
            atomic_write(self.out / f"{shot.stem}.dng", dng)
        rgb = demosaic_dng(dng)
        if self.image_format == "tiff":
            path = self.out / f"{shot.stem}.tiff"
            atomic_write(path, tiff_bytes(rgb))
        elif self.image_format in ("png", "jpg"):
            path = self.out / f"{shot.stem}.{self.image_format}"
            img = rgb if self.image_format == "png" else (rgb >> 8).astype(np.uint8)
            params = [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality] if self.image_format == "jpg" else []
            ok, buf = cv2.imencode(f".{self.image_format}", img[:, :, ::-1], params)
            atomic_write(path, buf.tobytes())
        else:
            raise ValueError(f"unknown image format {self.image_format!r}")
        truth = frame.truth_json(path.name)
        truth.update(point=shot.point, iteration=shot.iteration, servo_deg=shot.servo_deg)
        append_line(self.truth_path, json.dumps(truth))
        return path


def read_truth(path: str | Path) -> list[dict]:
    """The truth.jsonl of a dataset (a folder or the file itself), one dict per frame."""
    path = Path(path)
    if path.is_dir():
        path = path / "truth.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def write_scenario(scenario, out: str | Path, limit: int | None = None, progress=None) -> int:
    """A bench scenario's frames as files, as its camera delivers them, with the files the locator is
    given (room.toml, camera.yaml: the surveyed room and the calibration, which may differ from the
    truth) and truth.jsonl in the delivered image's pixels. Raw scenarios write DNG + TIFF."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    scenario.locator_room.save(out / "room.toml")
    scenario.locator_camera.save(out / "camera.yaml")
    truth_path = out / "truth.jsonl"
    truth_path.write_text("")
    count = min(len(scenario.shots), limit or len(scenario.shots))
    for index in range(count):
        shot, frame = scenario.shots[index], scenario.render(index)
        if scenario.delivery == "isp":
            name = f"{shot.stem}.{scenario.image_suffix}"
            atomic_write(out / name, scenario.delivered_file(frame))
        else:
            name = f"{shot.stem}.tiff"
            dng = dng_bytes(frame.bayer, frame.sensor.pattern, frame.sensor.black_level,
                            frame.sensor.white_level, tuple(frame.metadata.get("ColourGains", (1.0, 1.0))))
            atomic_write(out / f"{shot.stem}.dng", dng)
            atomic_write(out / name, tiff_bytes(demosaic_dng(dng)))
        _record_truth(truth_path, scenario, shot, frame, name, progress)
    return count


def _record_truth(truth_path: Path, scenario, shot, frame, name: str, progress) -> None:
    """One scenario frame's truth line (its pose in the written image's coordinates, and the shot)."""
    truth = scenario.truth_json(frame, name)
    truth.update(point=shot.point, iteration=shot.iteration, servo_deg=shot.servo_deg)
    append_line(truth_path, json.dumps(truth))
    if progress is not None:
        progress()


def write_delivered(scenario, out: str | Path, image_format: str = "png", progress=None) -> Path:
    """Every frame of `scenario` as it reaches the locator, 8-bit (a raw scenario: its demosaic's
    top byte), with truth.jsonl in the delivered image's coordinates, room.toml and camera.yaml
    (the camera the locator is told; for a centred cut, that camera's window)."""
    if image_format not in ("png", "jpg"):
        raise ValueError(f"image format {image_format!r}: expected png or jpg")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    scenario.locator_room.save(out / "room.toml")
    camera = scenario.locator_camera
    if scenario.delivery == "isp" and scenario.crop:
        camera = cropped_camera(camera, *scenario.crop)
    camera.save(out / "camera.yaml")
    truth_path = out / "truth.jsonl"
    truth_path.write_text("")
    for shot, frame in scenario.frames():
        image = scenario.deliver(frame)
        if image is None:
            image = (frame.demosaic() >> 8).astype(np.uint8)
        name = f"{shot.stem}.{image_format}"
        ok, buf = cv2.imencode(f".{image_format}", image[:, :, ::-1])
        atomic_write(out / name, buf.tobytes())
        _record_truth(truth_path, scenario, shot, frame, name, progress)
    return out
