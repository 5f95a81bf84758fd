"""The thesis's 12 floor reference points (Table 4.4) and the rig's camera height on them."""

from __future__ import annotations

import json
from pathlib import Path

THESIS_POINTS: dict[str, tuple[float, float, float]] = {
    "6": (1.623, 1.010, 0.0), "7": (1.873, 1.010, 0.0), "8": (2.123, 1.010, 0.0), "9": (2.373, 1.009, 0.0),
    "11": (1.623, 1.260, 0.0), "12": (1.873, 1.260, 0.0), "13": (2.123, 1.260, 0.0), "14": (2.373, 1.259, 0.0),
    "16": (1.623, 1.510, 0.0), "17": (1.873, 1.510, 0.0), "18": (2.123, 1.510, 0.0), "19": (2.373, 1.509, 0.0),
}

CAMERA_HEIGHT_M = 0.256   # the thesis's camera above the floor (chapter 4)
SERVO_SPAN_DEG = 320.0    # HerkuleX DRS-0101 travel


def servo_angles(step_deg: float, span_deg: float = SERVO_SPAN_DEG) -> list[float]:
    """The angles of one full turn: N = floor(span / step) + 1 shots from 0 (161 for 2°)."""
    if not (0 < step_deg <= span_deg):
        raise ValueError(f"step {step_deg}° must be in (0, {span_deg}]")
    count = int(span_deg / step_deg + 1e-9) + 1   # not //: 320 // 0.1 is 3199.0
    return [round(i * step_deg, 6) for i in range(count)]


def load_points(spec: str | Path = "thesis") -> dict[str, tuple[float, float, float]]:
    """A floor points table: "thesis" (the grid above), or a JSON file {point: [x, y, z]} (room
    metres, the floor under the camera). ConfigError names the file when it is not one."""
    from rig.errors import ConfigError

    if str(spec) == "thesis":
        return dict(THESIS_POINTS)
    try:
        doc = json.loads(Path(spec).read_text())
        points = {str(k): tuple(float(v) for v in xyz) for k, xyz in doc.items()}
    except (OSError, ValueError, TypeError, AttributeError) as exc:
        raise ConfigError(f"{spec}: expected a JSON object {{point: [x, y, z]}}: {exc}") from exc
    bad = [k for k, xyz in points.items() if len(xyz) != 3]
    if bad or not points:
        raise ConfigError(f"{spec}: expected a JSON object {{point: [x, y, z]}}, with three numbers per point"
                          + (f" (not {bad[0]!r})" if bad else ""))
    return {k: (x, y, z) for k, (x, y, z) in points.items()}
