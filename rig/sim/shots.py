"""The frames a simulated dataset renders: a floor point, an iteration and the camera's pose each.

`grid_shots` turns the servo at the thesis's floor points; `shots_from_file` reads poses from a
JSON-lines file. The scenarios (`scenarios.py`) and the dataset writer (`dataset.py`) both use them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig.model.points import CAMERA_HEIGHT_M, THESIS_POINTS, servo_angles
from rig.model.pose import Pose


@dataclass(frozen=True)
class ShotSpec:
    """One frame to render: which point it is named after and where the camera is."""
    point: str
    iteration: int
    pose: Pose
    servo_deg: float = 0.0

    @property
    def stem(self) -> str:
        return f"VLP_{self.point}_{self.iteration}"


def grid_shots(step_deg: float, points: list[str] | None = None, height_m: float = CAMERA_HEIGHT_M,
               tilt_x_deg: float = 0.0, tilt_y_deg: float = 0.0) -> list[ShotSpec]:
    """A full servo turn at each thesis floor point, camera `height_m` above the floor."""
    shots = []
    for point in points or list(THESIS_POINTS):
        if point not in THESIS_POINTS:
            raise ValueError(f"unknown floor point {point!r}; the thesis grid has {', '.join(THESIS_POINTS)}")
        x, y, z = THESIS_POINTS[point]
        for i, angle in enumerate(servo_angles(step_deg), start=1):
            pose = Pose.upward([x, y, z + height_m], angle, tilt_x_deg, tilt_y_deg)
            shots.append(ShotSpec(point, i, pose, angle))
    return shots


def shots_from_file(path: str | Path) -> list[ShotSpec]:
    """Poses from a JSON-lines file: {"point", "position_m", "servo_deg", "tilt_x_deg", "tilt_y_deg"}
    or {"point", "position_m", "rotation"} (3x3 room->camera); iterations count per point."""
    shots, counts = [], {}
    for n, line in enumerate(Path(path).read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            doc = json.loads(line)
            point = str(doc.get("point", "0"))
            if "rotation" in doc:
                pose = Pose(np.asarray(doc["rotation"], float), np.asarray(doc["position_m"], float))
            else:
                pose = Pose.upward(doc["position_m"], doc.get("servo_deg", 0.0),
                                   doc.get("tilt_x_deg", 0.0), doc.get("tilt_y_deg", 0.0))
        except (ValueError, KeyError, TypeError) as exc:
            raise ValueError(f"{path}:{n}: bad pose line: {exc}") from exc
        counts[point] = counts.get(point, 0) + 1
        shots.append(ShotSpec(point, counts[point], pose, float(doc.get("servo_deg", 0.0))))
    return shots
