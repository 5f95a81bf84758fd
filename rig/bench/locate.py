"""The locate bench: accuracy, ID accuracy and latency of the Locator on frames with ground truth.

The locator is the ROI + decoder by default, or, as `locate` takes them, with a learned LED-ID
classifier voting or replacing the decoder (--model, --id-mode) or a YOLO detector (--yolo), so
each path gets its row on the same frames. Frames come from the scenarios of `rig.sim.scenarios` (rendered in memory) or from a simulated
folder (`--data DIR`: room.toml, camera.yaml, truth.jsonl and the images). Per scenario it
reports rig.evaluation's summary (fix rate, position error in 2D and 3D and orientation error:
mean, median, p95, max; gross errors > 10 cm), the fix rate also over the frames that show >= 3
luminaires (>= 1/3 in the frame) and over those of them whose luminaires are not all on one line
(a pose is otherwise undetermined), ID accuracy (identified luminaires
whose ID is right), the share of luminaires >= 1/3 shown that a located LED's box covers at
IoU >= 0.5 and the share of those named right (a detector's targets), latency per stage (median, p95, wall clock) and the thread's CPU time, and,
timed side by side in the same run, the cost of only decoding a TIFF of the frame against
locating from that TIFF file.
"""

from __future__ import annotations

import json
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rig.evaluation import error_line, pose_errors, summarise
from rig.imaging.raw import tiff_bytes
from rig.model.pose import Pose
from rig.model.room import MIRROR_X
from rig.vision.locator import LocateResult, Locator
from rig.vision.pnp import collinear
from rig.vision.uncertainty import normalised_errors

@dataclass
class FrameRecord:
    image: str
    ok: bool
    reason: str
    shown: int                      # luminaires with >= 1/3 of their disc in the frame
    solvable: bool = True           # >= 3 shown and not all on one line (a determined pose)
    errors: dict = field(default_factory=dict)   # rig.evaluation.pose_errors of a fix
    ids_total: int = 0
    ids_correct: int = 0
    boxes_shown: int = 0            # luminaires >= 1/3 in the frame (the detector's target set)
    boxed: int = 0                  # of them, covered by a located LED's box with IoU >= 0.5
    boxed_named: int = 0            # of those, with the right ID
    timings: dict = field(default_factory=dict)
    elapsed_ms: float = 0.0
    cpu_ms: float = 0.0
    nees: dict = field(default_factory=dict)    # rig.vision.uncertainty.normalised_errors of a fix


@dataclass
class TiffTiming:
    decode_ms: float
    locate_ms: float


def evaluate(name: str, result: LocateResult, truth: dict, cpu_ms: float = 0.0, room=None,
             told=None) -> FrameRecord:
    """Compare one result with its truth (a truth.jsonl object of the simulator). `told`: the
    room file the locator was given; one surveyed from below gives poses in its own, mirrored
    coordinates, so the truth is mirrored to compare."""
    leds = truth["leds"]
    shown = [led for led in leds if led["visible_fraction"] >= 1 / 3]
    solvable = len(shown) >= 3 and (room is None or not collinear(
        np.array([room.by_id(led["id"]).position_m for led in shown])))
    rec = FrameRecord(name, result.ok, result.reason, len(shown), solvable, timings=dict(result.timings),
                      elapsed_ms=result.elapsed_ms, cpu_ms=cpu_ms)
    if result.ok:
        position, rpy = truth["position_m"], truth.get("rpy_deg")
        if told is not None and told.surveyed_from_below:
            position, rpy = _mirrored_truth(truth)
        rec.errors = pose_errors(result.position_m, position, result.rpy_deg, rpy)
        if result.covariance is not None and "rotation" in truth:
            true_pose = Pose.from_json(truth)
            if told is not None and told.surveyed_from_below:
                true_pose = Pose(MIRROR_X @ true_pose.rotation @ MIRROR_X, MIRROR_X @ true_pose.position)
            rec.nees = normalised_errors(result.covariance, result.pose, true_pose)
    fixes = list(result.leds) + list(result.dropped)
    for fix in fixes:
        rec.ids_total += 1
        nearest = _nearest(fix, leds)
        if nearest is not None and nearest["id"] == fix.id:
            rec.ids_correct += 1
    rec.boxes_shown = len(shown)
    for led in shown:
        ious = [box_iou(fix.bbox, led["bbox"]) for fix in fixes]
        if ious and max(ious) >= 0.5:
            rec.boxed += 1
            rec.boxed_named += fixes[int(np.argmax(ious))].id == led["id"]
    return rec


def box_iou(a, b) -> float:
    """IoU of two x0 y0 x1 y1 boxes."""
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def _mirrored_truth(truth: dict):
    """The true pose in the coordinates of a room file surveyed from below (x -> -x)."""
    position = MIRROR_X @ np.asarray(truth["position_m"], float)
    if "rotation" not in truth:
        return position, None
    rotation = MIRROR_X @ np.asarray(truth["rotation"], float) @ MIRROR_X
    return position, Pose(rotation, position).rpy_deg


def _nearest(fix, leds):
    best, best_d = None, float("inf")
    for led in leds:
        d = float(np.hypot(fix.center_px[0] - led["center_px"][0], fix.center_px[1] - led["center_px"][1]))
        if d < best_d:
            best, best_d = led, d
    x0, y0, x1, y1 = fix.bbox
    return best if best_d <= max(8.0, 0.5 * max(x1 - x0, y1 - y0)) else None


def run_scenario(scenario, *, tiff_frames: int = 2, progress=None,
                 make_locator=None) -> tuple[list[FrameRecord], list[TiffTiming]]:
    """Render and locate every frame of a scenario; TIFF side-by-side on the first few.
    `make_locator(room, camera, **options)` builds the locator (default: the ROI + decoder
    Locator); the options are the scenario's declared mounting and its files' uncertainty."""
    make = make_locator or Locator
    options = {"max_tilt_deg": scenario.mount_tilt_deg, **scenario.told_uncertainty}
    return run_paths(scenario, {"": lambda room, camera: make(room, camera, **options)},
                     tiff_frames=tiff_frames, progress=progress)[""]


def run_paths(scenario, makers: dict, *, tiff_frames: int = 2, progress=None) -> dict:
    """Every path of `makers` (name -> make_locator(room, camera)) on the same frames, each
    rendered once: name -> (records, TIFF timings)."""
    locators = {k: make(scenario.locator_room, scenario.locator_camera) for k, make in makers.items()}
    out = {k: ([], []) for k in makers}
    with tempfile.TemporaryDirectory(prefix="vlp-bench-") as tmp:
        for index, (shot, frame) in enumerate(scenario.frames()):
            name = f"{shot.stem}.{scenario.image_suffix}"
            truth = scenario.truth_json(frame, name)
            image = scenario.deliver(frame)           # None: the raw mosaic
            for key, locator in locators.items():
                cpu = time.thread_time()
                if image is not None:
                    result = locator.locate_image(image)
                else:
                    result = locator.locate_bayer(frame.bayer, frame.sensor.pattern, frame.sensor.black_level)
                out[key][0].append(evaluate(name, result, truth, (time.thread_time() - cpu) * 1e3,
                                           scenario.room, scenario.locator_room))
                if index < tiff_frames:
                    out[key][1].append(_time_tiff(locator, frame, Path(tmp) / f"{shot.stem}.tiff"))
            if progress is not None:
                progress()
    return out


def _time_tiff(locator: Locator, frame, path: Path) -> TiffTiming:
    import tifffile

    path.write_bytes(tiff_bytes(frame.demosaic()))
    decode, locate = [], []
    for _ in range(3):                       # interleaved, so both see the same machine load
        t = time.perf_counter()
        tifffile.imread(path)                # the whole image decoded into memory
        decode.append((time.perf_counter() - t) * 1e3)
        locate.append(locator.locate_file(path).elapsed_ms)
    return TiffTiming(min(decode), min(locate))


def run_folder(folder: str | Path, progress=None, make_locator=None) -> list[FrameRecord]:
    """Locate every frame of a simulated folder against its truth.jsonl."""
    from rig.model.camera import CameraModel
    from rig.model.room import Room
    from rig.sim.dataset import read_truth

    folder = Path(folder)
    room = Room.load(folder / "room.toml")
    locator = (make_locator or Locator)(room, CameraModel.load(folder / "camera.yaml"))
    records = []
    for truth in read_truth(folder):
        cpu = time.thread_time()
        result = locator.locate_file(folder / truth["image"])
        records.append(evaluate(truth["image"], result, truth, (time.thread_time() - cpu) * 1e3, room, room))
        if progress is not None:
            progress()
    return records


def scenario_summary(name: str, records: list[FrameRecord], tiffs: list[TiffTiming] = ()) -> dict:
    """The numbers the bench prints for one scenario: rig.evaluation's summary of every frame,
    its fix rate also over the frames that show >= 3 luminaires and over those not all on one line."""
    eligible = [r for r in records if r.shown >= 3]
    solvable = [r for r in eligible if r.solvable]
    two = [r for r in records if r.shown >= 2]       # two luminaires or a line: the outlines may fix it
    ids_total = sum(r.ids_total for r in records)
    ids_correct = sum(r.ids_correct for r in records)
    stages = sorted({k for r in records for k in r.timings}, key=_stage_order)
    out = {
        "scenario": name, **summarise(_rows(records)),
        "frames_3plus": len(eligible), "fix_rate_3plus": summarise(_rows(eligible))["fix_rate"],
        "frames_solvable": len(solvable), "fix_rate_solvable": summarise(_rows(solvable))["fix_rate"],
        "frames_2plus": len(two), "fix_rate_2plus": summarise(_rows(two))["fix_rate"],
        "outline_fixes": sum(r.ok and not r.solvable for r in records),
        "id_accuracy": ids_correct / ids_total if ids_total else float("nan"),
        "ids": ids_total,
        "boxes_shown": sum(r.boxes_shown for r in records),
        "boxed_rate": _ratio(sum(r.boxed for r in records), sum(r.boxes_shown for r in records)),
        "boxed_named_rate": _ratio(sum(r.boxed_named for r in records), sum(r.boxed for r in records)),
        "latency_ms": {s: _percentiles([r.timings.get(s, 0.0) for r in records]) for s in stages},
        "total_ms": _percentiles([r.elapsed_ms for r in records]),
        "cpu_ms": _percentiles([r.cpu_ms for r in records]),
        "failures": _failure_reasons(eligible),
        **_nees_summary(records),
    }
    if tiffs:
        decode = float(np.median([t.decode_ms for t in tiffs]))
        locate = float(np.median([t.locate_ms for t in tiffs]))
        out["tiff"] = {"decode_ms": decode, "locate_ms": locate, "ratio": locate / decode}
    return out


def _nees_summary(records: list[FrameRecord]) -> dict:
    """The mean normalised error per degree of freedom over the fixes (1 when the covariances
    are honest), of the whole pose and of the position, and the median position sigma."""
    rated = [r.nees for r in records if r.nees]
    if not rated:
        return {"nees": float("nan"), "nees_position": float("nan"), "nees_fixes": 0}
    return {"nees": float(np.mean([n["nees"] for n in rated])),
            "nees_position": float(np.mean([n["nees_position"] for n in rated])), "nees_fixes": len(rated)}


def _ratio(a: int, b: int) -> float:
    return a / b if b else float("nan")


def _rows(records: list[FrameRecord]) -> list[dict]:
    return [{"ok": r.ok, **r.errors} for r in records]


def _stage_order(stage: str) -> int:
    order = ["load", "detect", "measure", "decode", "centre", "pose"]
    return order.index(stage) if stage in order else len(order)


def _percentiles(values) -> dict:
    arr = np.asarray(values, dtype=float)
    if arr.size == 0:
        return {"median": float("nan"), "p95": float("nan")}
    return {"median": float(np.median(arr)), "p95": float(np.percentile(arr, 95))}


def _failure_reasons(records) -> dict:
    reasons: dict[str, int] = {}
    for r in records:
        if not r.ok:
            key = _shortened(r.reason.split(":")[0])
            reasons[key] = reasons.get(key, 0) + 1
    return reasons


def _shortened(reason: str, limit: int = 60) -> str:
    """A reason cut to about `limit` characters at a word, the cut marked (never "cannot check consi")."""
    if len(reason) <= limit:
        return reason
    return reason[:limit].rsplit(" ", 1)[0] + " …"


# The compared paths as the README's table names them (rig.bench.suite.run_compare's keys).
PATH_LABELS = {"roi+decoder": "ROI + frequency decoder (default)",
               "roi+decoder+cnn-vote": "ROI + decoder + CNN vote",
               "roi+cnn (replaces decoder)": "ROI + CNN replacing the decoder",
               "detector+pnp": "detector + box centres to PnP: the thesis's way",
               "detector+outlines": "detector + the outlines inside its boxes"}


def compare_table(summaries: list[dict]) -> str:
    """One scenario's paths head to head, the README's table: IDs right, fix rate, 2D error
    mean / median / p95, gross errors, CPU ms per frame (median)."""
    first = summaries[0]
    lines = [f"{first['scenario'].split(' [')[0]}: {first['frames']} frames, the same for every path", "",
             "| path | IDs right | fixes | 2D error mean / median / p95 | gross | CPU ms |",
             "|---|---|---|---|---|---|"]
    for s in summaries:
        e = s.get("error_2d_m")
        errors = f"{100 * e['mean']:.2f} / {100 * e['median']:.2f} / {100 * e['p95']:.2f} cm" if e else "–"
        lines.append(f"| {PATH_LABELS.get(s.get('path'), s.get('path', s['scenario']))} | {_pct(s['id_accuracy'])} "
                     f"| {_pct(s['fix_rate'])} | {errors} | {s['gross_errors']} | {s['cpu_ms']['median']:.0f} |")
    return "\n".join(lines)


def format_summary(s: dict) -> str:
    """A short human-readable block for one scenario."""
    lines = [f"== {s['scenario']}: {s['frames']} frames, {s['frames_3plus']} with >= 3 LEDs shown, "
             f"{s['frames_solvable']} of them not all on one line",
             f"   fix rate {_pct(s['fix_rate_3plus'])} of >= 3 shown, {_pct(s['fix_rate_solvable'])} of not-collinear, "
             f"{_pct(s['fix_rate'])} of all ({s['fixes']} fixes)   gross (> 10 cm) {s['gross_errors']}   "
             f"ID accuracy {_pct(s['id_accuracy'], 2)} of {s['ids']}",
             f"   boxed (IoU >= 0.5) {_pct(s['boxed_rate'], 2)} of {s['boxes_shown']} luminaires >= 1/3 shown, "
             f"named right {_pct(s['boxed_named_rate'], 2)} of those boxed",
             f"   fix rate {_pct(s['fix_rate_2plus'])} of the {s['frames_2plus']} frames with >= 2 shown "
             f"(determinable from outlines); {s['outline_fixes']} fixes from 2 or collinear luminaires"]
    for key, label in (("error_2d_m", "error 2D"), ("error_3d_m", "error 3D"), ("rpy_error_deg", "orientation error")):
        line = error_line(s, key, label)
        if line:
            lines.append(f"   {line}")
    lines.append("   latency ms (median/p95): " + "  ".join(
                 f"{k} {v['median']:.1f}/{v['p95']:.1f}" for k, v in s["latency_ms"].items())
                 + f"  | total {s['total_ms']['median']:.1f}/{s['total_ms']['p95']:.1f}"
                 + f"  | cpu {s['cpu_ms']['median']:.1f}/{s['cpu_ms']['p95']:.1f}")
    if "tiff" in s:
        t = s["tiff"]
        lines.append(f"   TIFF: decode only {t['decode_ms']:.1f} ms, locate from TIFF {t['locate_ms']:.1f} ms "
                     f"-> ratio {t['ratio']:.2f}")
    if s.get("nees_fixes"):
        lines.append(f"   normalised error (error^2 / variance, per degree of freedom; 1 = honest covariance): "
                     f"pose {s['nees']:.2f}, position {s['nees_position']:.2f} over {s['nees_fixes']} fixes")
    if s["failures"]:
        lines.append("   no fix: " + "; ".join(f"{k} x{v}" for k, v in s["failures"].items()))
    return "\n".join(lines)


def _pct(value: float, digits: int = 1) -> str:
    return "n/a" if value != value else f"{100 * value:.{digits}f} %"


def to_json_line(summary: dict) -> str:
    return json.dumps(summary, allow_nan=True)
