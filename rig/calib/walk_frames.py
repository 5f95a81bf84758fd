"""The self-survey's input: each capture's named luminaire centres (and each centre's noise, from
its outline fit), through the Locator.

Any mix of captures works: session folders (`VLP_<Point>_<Iteration>` frames), `camera capture`
frames (DNG, TIFF, PNG, JPEG) and folders of them. The Locator is given the rough room file: its
IDs and frequencies name the luminaires, its positions only shape a pose the self-survey does not
use (each identified luminaire's centre is kept, whether the frame got a pose or not). A frame
named `VLP_<Point>_<Iteration>` is at a known floor point when `points` are given.

A `track --record` MCAP file holds poses only (geometry_msgs), not each luminaire's image
centre, so it cannot be surveyed from; it is reported and skipped.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig.calib.selfsurvey import WalkFrame
from rig.calib.survey import Sighting
from rig.errors import ImageError
from rig.model.camera import CameraModel
from rig.model.room import Room

log = logging.getLogger("rig.calib")

CAPTURE_NAME = re.compile(r"^VLP_(?P<point>.+)_(?P<iteration>\d+)$")
RECORDING_SUFFIXES = (".mcap",)


@dataclass
class Skipped:
    name: str
    reason: str


def capture_files(paths: list[str]) -> tuple[list[Path], list[Skipped]]:
    """The images among `paths` (files, or folders of them; a frame's TIFF rather than its DNG
    twin), and what was skipped (recordings)."""
    from rig.vision.frames import list_images

    images, skipped = [], []
    for p in map(Path, paths):
        if not p.exists():
            raise ImageError(f"{p}: no such capture")
        if p.suffix.lower() in RECORDING_SUFFIXES:
            skipped.append(Skipped(p.name, "a track recording holds poses only, not the luminaires' image centres"))
            continue
        found = list_images([p])
        if not found and p.is_dir():
            raise ImageError(f"{p}: no images in it (DNG, TIFF, PNG, JPEG)")
        images += found
    if not images:
        raise ImageError("no captures to survey from" + (f" ({skipped[0].name}: {skipped[0].reason})" if skipped else ""))
    return images, skipped


def captures_folder(images: list[Path]) -> Path | None:
    """The folder whose camera.yaml describes the captures: theirs if they share one folder, or
    if every folder they are in holds the same camera.yaml (simulated and copied captures)."""
    folders = sorted({p.parent for p in images})
    if len(folders) == 1:
        return folders[0]
    texts = {(f / "camera.yaml").read_text() if (f / "camera.yaml").is_file() else None for f in folders}
    return folders[0] if len(texts) == 1 and None not in texts else None


def walk_frames(images: list[Path], room: Room, camera: CameraModel, points: dict | None = None,
                camera_height_m: float = 0.0, point_sigma_m: float = 0.003, progress=None):
    """(WalkFrame per readable image, Skipped for the rest)."""
    from rig.errors import RigError
    from rig.vision.frames import load_file
    from rig.vision.locator import Locator

    locator = Locator(room, camera)
    frames, skipped = [], []
    for path in images:
        try:
            view = load_file(path)
        except RigError as exc:
            skipped.append(Skipped(path.name, str(exc)))
            continue
        result = locator.locate_view(view)
        if progress is not None:
            progress()
        fixes = usable_fixes(result)
        if not fixes:
            skipped.append(Skipped(path.name, result.reason or "no luminaire identified"))
            continue
        frames.append(WalkFrame(path.stem, [Sighting(f.id, tuple(f.center_px)) for f in fixes], (view.width, view.height),
                                _known_point(path, points, camera_height_m), point_sigma_m,
                                sigmas_px=[f.sigma_px for f in fixes]))
        log.info("%s: %d luminaire(s) identified", path.name, len(fixes))
    return frames, skipped


WHOLE = 0.95     # a disc cut by the border gives a centre biased by its missing part: not used


def usable_fixes(result) -> list:
    """The luminaires of a LocateResult whose centres the survey can use: identified (in the pose
    or left out of it: the rough room's positions do not judge them), wholly in the frame."""
    return [f for f in [*result.leds, *result.dropped] if f.visible_fraction >= WHOLE]


def _known_point(path: Path, points: dict | None, height: float) -> np.ndarray | None:
    if not points:
        return None
    match = CAPTURE_NAME.match(path.stem)
    if not match or match["point"] not in points:
        return None
    x, y, z = points[match["point"]]
    return np.array([x, y, z + height])
