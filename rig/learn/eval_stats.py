"""Position-error statistics of `vlp-rig locate --json` results against simulator truth (thesis §5).

Results and truth are joined by image file name; errors and their summary are rig.evaluation's
(one schema with `vlp-rig bench` and `vlp-rig demo`). Pure: no I/O.

Latency (figures 5.7, 5.8) comes from the per-stage `timings_ms` that `vlp-rig locate --json
--timings` writes: the pose stage is the camera-to-world transformation, detect + decode + centre
(the YOLO path: detect) are detection and identification; reading the file (`load`) is neither.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import PurePath

import numpy as np

from rig.errors import ConfigError
from rig.evaluation import GROSS_M, error_line, pose_errors, wrap_deg
from rig.evaluation import summarise as summarise_errors
from rig.stats import summary_stats

POSE_STAGE_WORDS = ("pose", "pnp", "solve", "world")   # stage names counted as camera-to-world
NOT_STAGES = ("load", "read", "total", "elapsed")       # in the timings, but neither figure's


@dataclass
class Matched:
    image: str
    point: str
    truth_m: np.ndarray
    estimate_m: np.ndarray | None      # None when locate gave no fix
    elapsed_ms: float | None
    stages_ms: dict = field(default_factory=dict)
    estimate_rpy: tuple | None = None
    truth_rpy: tuple | None = None
    reason: str = ""                   # why locate gave no fix
    path: str = ""                     # the frame's file, where known

    @property
    def errors(self) -> dict:
        """rig.evaluation.pose_errors of a fix, plus `yaw_error_deg` (the turn about the vertical,
        the angle the servo sets); empty without a fix."""
        if self.estimate_m is None:
            return {}
        errors = pose_errors(self.estimate_m, self.truth_m, self.estimate_rpy, self.truth_rpy)
        if self.estimate_rpy is not None and self.truth_rpy is not None:
            errors["yaw_error_deg"] = abs(wrap_deg(float(self.estimate_rpy[2]) - float(self.truth_rpy[2])))
        return errors

    @property
    def error_2d(self) -> float:
        return self.errors["error_2d_m"]

    @property
    def error_3d(self) -> float:
        return self.errors["error_3d_m"]


def _key(name: str) -> str:
    return PurePath(str(name)).name


def _stages(result: dict) -> dict:
    for key in ("timings_ms", "stages_ms", "timings", "stage_ms"):
        value = result.get(key)
        if isinstance(value, dict):
            return {k: float(v) for k, v in value.items() if isinstance(v, (int, float))}
    return {}


def match(results: list[dict], truth: list[dict]) -> list[Matched]:
    """One Matched per result whose image is in the truth; a result of an unknown image is an error."""
    by_name = {_key(t["image"]): t for t in truth}
    matched = []
    for res in results:
        name = _key(res.get("image", ""))
        if name not in by_name:
            raise ConfigError(f"result for {name!r} has no truth line; is TRUTH the dataset these images came from?")
        t = by_name[name]
        est = np.asarray(res["position_m"], float) if res.get("ok") and res.get("position_m") else None
        point = str(t.get("point", _point_from_name(name)))
        matched.append(Matched(name, point, np.asarray(t["position_m"], float), est,
                               res.get("elapsed_ms"), _stages(res), res.get("rpy_deg") if est is not None else None,
                               t.get("rpy_deg")))
    return matched


def match_frames(frames) -> list[Matched]:
    """One Matched per rig.learn.eval_inputs.EvalFrame, against its truth (`exact`: against the
    simulator's exact truth instead, for the frames that have it)."""
    return [_matched(f.image, f.result, f.truth) for f in frames]


def match_exact(frames) -> list[Matched]:
    """The frames that carry the simulator's exact truth, matched against it."""
    return [_matched(f.image, f.result, f.exact) for f in frames if f.exact is not None]


def _matched(name: str, res: dict, truth) -> Matched:
    est = np.asarray(res["position_m"], float) if res.get("ok") and res.get("position_m") else None
    return Matched(name, truth.point, np.asarray(truth.position_m, float), est, res.get("elapsed_ms"),
                   _stages(res), res.get("rpy_deg") if est is not None else None, truth.rpy_deg,
                   reason="" if est is not None else str(res.get("reason") or "no fix"),
                   path=str(res.get("path", "")))


IMPLAUSIBLE_DEG = 30.0     # median orientation error beyond this: the truth is not these frames'
IMPLAUSIBLE_M = 1.0        # median 3D error beyond this: likewise


def implausible(matched: list[Matched]) -> str:
    """Why the truth cannot describe these frames ('' when it may): over the fixes, a median
    orientation or position error no working pipeline gives (frames of another session?)."""
    errors = [m.errors for m in matched if m.estimate_m is not None]
    if len(errors) < 3:
        return ""
    angle = [e["rpy_error_deg"] for e in errors if "rpy_error_deg" in e]
    if angle and float(np.median(angle)) > IMPLAUSIBLE_DEG:
        return f"the median orientation error of {len(angle)} fixes is {float(np.median(angle)):.0f}°"
    dist = float(np.median([e["error_3d_m"] for e in errors]))
    if dist > IMPLAUSIBLE_M:
        return f"the median position error of {len(errors)} fixes is {dist:.2f} m"
    return ""


def per_point(matched: list[Matched], gross_m: float = GROSS_M) -> dict[str, dict]:
    """summarise() of each floor point's frames, in the thesis's point order."""
    points = sorted({m.point for m in matched}, key=lambda p: (not p.isdigit(), int(p) if p.isdigit() else 0, p))
    return {p: summarise([m for m in matched if m.point == p], gross_m) for p in points}


def failure_reasons(matched: list[Matched]) -> dict[str, int]:
    """How many frames failed for each reason, most common first."""
    counts: dict[str, int] = {}
    for m in matched:
        if m.estimate_m is None:
            counts[m.reason] = counts.get(m.reason, 0) + 1
    return dict(sorted(counts.items(), key=lambda kv: -kv[1]))


def frame_rows(matched: list[Matched]) -> list[dict]:
    """The per-frame table: image, point, errors (cm, degrees) or why it failed."""
    rows = []
    for m in matched:
        e = m.errors
        rows.append({"image": m.path or m.image, "point": m.point, "ok": m.estimate_m is not None,
                     "error_2d_cm": _round(e.get("error_2d_m"), 100), "error_3d_cm": _round(e.get("error_3d_m"), 100),
                     "rpy_error_deg": _round(e.get("rpy_error_deg")), "yaw_error_deg": _round(e.get("yaw_error_deg")),
                     "reason": m.reason})
    return rows


def _round(value, scale: float = 1.0):
    return None if value is None else round(float(value) * scale, 3)


def point_table(points: dict[str, dict]) -> str:
    """The thesis's per-point table: 2D and 3D mean/p95 error, angle error against the servo."""
    head = (f"{'point':<7}{'frames':>7}{'fixes':>7}{'2D mean':>9}{'2D p95':>8}{'3D mean':>9}{'3D p95':>8}"
            f"{'yaw mean':>10}{'yaw p95':>9}")
    lines = [head + "   (cm, degrees)"]
    for point, s in points.items():
        def cell(key, stat, scale, width):
            value = s.get(key, {}).get(stat)
            return f"{'-':>{width}}" if value is None else f"{scale * value:>{width}.2f}"
        lines.append(f"{point:<7}{s['frames']:>7}{s['fixes']:>7}" + cell("error_2d_m", "mean", 100, 9)
                     + cell("error_2d_m", "p95", 100, 8) + cell("error_3d_m", "mean", 100, 9)
                     + cell("error_3d_m", "p95", 100, 8) + cell("yaw_error_deg", "mean", 1, 10)
                     + cell("yaw_error_deg", "p95", 1, 9))
    return "\n".join(lines)


def _point_from_name(name: str) -> str:
    parts = PurePath(name).stem.split("_")
    return parts[1] if len(parts) >= 3 and parts[0] == "VLP" else "?"


def summarise(matched: list[Matched], gross_m: float = GROSS_M) -> dict:
    """rig.evaluation's summary of the matched results, with their latency."""
    out = summarise_errors(({"ok": m.estimate_m is not None, **m.errors} for m in matched), gross_m)
    yaw = [m.errors["yaw_error_deg"] for m in matched if "yaw_error_deg" in m.errors]
    if yaw:
        out["yaw_error_deg"] = summary_stats(yaw)
    split = [split_latency(m) for m in matched]
    for key, values in (("elapsed_ms", [m.elapsed_ms for m in matched]),
                        ("detection_ms", [d for d, _ in split]), ("pose_ms", [p for _, p in split])):
        values = [v for v in values if v is not None]
        if values:
            out[key] = summary_stats(values)
    return out


def format_summary(summary: dict) -> str:
    lines = [f"frames {summary['frames']}, fixes {summary['fixes']} ({100 * summary['fix_rate']:.1f} %), "
             f"gross errors (> 10 cm) {summary['gross_errors']}"]
    for key, label in (("error_2d_m", "2D error"), ("error_3d_m", "3D error"), ("rpy_error_deg", "orientation error"),
                       ("yaw_error_deg", "angle error about the vertical")):
        line = error_line(summary, key, label)
        if line:
            lines.append(line)
    t = summary.get("elapsed_ms")
    if t:
        lines.append(f"latency: mean {t['mean']:.1f} ms, median {t['median']:.1f} ms, p95 {t['p95']:.1f} ms")
    d, p = summary.get("detection_ms"), summary.get("pose_ms")
    if d and p:
        lines.append(f"  detection + ID: mean {d['mean']:.1f} ms; camera-to-world: mean {p['mean']:.2f} ms")
    return "\n".join(lines)


def split_latency(m: Matched) -> tuple[float | None, float | None]:
    """(detection + identification ms, camera-to-world ms) from a result's per-stage timings."""
    if not m.stages_ms:
        return None, None
    stages = {k.lower(): v for k, v in m.stages_ms.items() if k.lower() not in NOT_STAGES}
    pose = sum(v for k, v in stages.items() if any(w in k for w in POSE_STAGE_WORDS))
    rest = sum(v for k, v in stages.items() if not any(w in k for w in POSE_STAGE_WORDS))
    return rest, pose
