"""What a person asks the rig for, checked: a floor point and a step, from the screen or `ctl`.

The touchscreen, `vlp-rig ctl start`, `vlp-rig session` and the session itself all check the
request here, so a bad entry reads the same wherever it was typed. The step is held to the same
bounds as `[capture] step_deg` in rig.toml (0.1° to 320°), before anything is planned or
allocated: no request can ask for more than MAX_IMAGES images.
"""

from __future__ import annotations

import math

from rig.config import SCHEMA
from rig.model.points import SERVO_SPAN_DEG

MAX_POINT = 99_999
_STEP_KEY = SCHEMA["capture"]["step_deg"]
assert _STEP_KEY.min is not None, "rig.toml bounds [capture] step_deg below"
MIN_STEP_DEG = float(_STEP_KEY.min)                              # the rig.toml bound
MAX_IMAGES = int(SERVO_SPAN_DEG / MIN_STEP_DEG + 1e-9) + 1       # 3201: a full turn at the smallest step
SHOWN = 24                                                       # characters of a bad entry echoed back


def _shown(text: str) -> str:
    return text if len(text) <= SHOWN else text[:SHOWN] + "..."


def validate_request(point_text, step_text) -> tuple[str, float]:
    """A point number and a step in degrees from what a person typed; ValueError says what is wrong."""
    point_str = "" if point_text is None else str(point_text).strip()
    if not point_str:
        raise ValueError("enter the point number")
    try:
        point_num = int(point_str)
    except ValueError:
        raise ValueError(f"the point must be a whole number, not {_shown(point_str)!r}") from None
    if not 0 <= point_num <= MAX_POINT:
        raise ValueError(f"the point must be between 0 and {MAX_POINT}, not {point_num}")
    step_str = "" if step_text is None else str(step_text).strip()
    if not step_str:
        raise ValueError("enter the step in degrees")
    try:
        step = float(step_str)
    except ValueError:
        raise ValueError(f"the step must be a number of degrees, not {_shown(step_str)!r}") from None
    if not math.isfinite(step) or not 0 < step <= SERVO_SPAN_DEG:
        raise ValueError(f"the step must be more than 0° and at most {SERVO_SPAN_DEG:g}°, not {_shown(step_str)}°")
    if step < MIN_STEP_DEG:
        raise ValueError(f"the step must be at least {MIN_STEP_DEG:g}° ([capture] step_deg's bound; "
                         f"at most {MAX_IMAGES} images a turn), not {_shown(step_str)}°")
    return str(point_num), step
