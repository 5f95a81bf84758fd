"""`vlp-rig eval`: poses against the truth, from results files and session or dataset folders.

`evaluate` gathers every frame with its pose (a results file's line, a sidecar's pose, or located
here) and its truth (rig.learn.eval_inputs), matches them and summarises (rig.learn.eval_stats):
overall, per floor point, the failures' reasons and, where the simulator's exact pose is known,
against it too. `write_report` writes summary.json, frames.csv, points.csv and the figures.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path, PurePath
from typing import Callable

from rig.errors import ConfigError

log = logging.getLogger("rig.learn")


@dataclass
class Evaluation:
    summary: dict
    matched: list
    text: str           # what `vlp-rig eval` prints: the summary, the per-point table, the rest


def check_inputs(inputs: list[Path]) -> None:
    """Each input exists, and a file is a results file: said before any frame is read."""
    from rig.learn.eval_inputs import read_results

    for given in inputs:
        if not given.exists():
            raise ConfigError(f"{given}: no such results file or session folder")
        if given.is_file():
            read_results(given)         # an image, a TOML, an empty file: said before anything else


def evaluate(inputs: list[Path], truth, make_locator: Callable, *, relocate: bool = False, force: bool = False,
             progress=None) -> Evaluation:
    """Every input's frames against `truth` (an eval_inputs.TruthSource); `make_locator(folder)`
    locates a folder's frames that carry no pose (or all of them, `relocate`); `progress(images,
    name)` wraps a folder's images."""
    from rig.learn import eval_stats as ev

    check_inputs(inputs)
    frames = []
    for given in inputs:
        frames += (_session_frames(given, truth, make_locator, relocate, progress) if given.is_dir()
                   else _result_frames(given, truth))
    matched = ev.match_frames(frames)
    why = ev.implausible(matched)
    if why and not force:
        raise ConfigError(f"the truth does not describe these frames: {why} (frames of another session or "
                          "dataset?); --force evaluates anyway")
    summary = ev.summarise(matched)
    unfinished = _unfinished_sessions(frames)
    if unfinished:
        summary["unfinished_sessions"] = unfinished
    summary["per_point"] = ev.per_point(matched)
    summary["failures"] = ev.failure_reasons(matched)
    exact = ev.match_exact(frames)
    lines = [ev.format_summary(summary), "", ev.point_table(summary["per_point"])]
    if exact:
        summary["exact_truth"] = ev.summarise(exact)
        summary["truth_agreement"] = agree = _truth_agreement(frames)
        lines += ["", f"against the simulator's exact pose ({len(exact)} frames; the session truth differs from it "
                      f"by at most {100 * agree['position_m']:.2f} cm and {agree['yaw_deg']:.3f}°):",
                  ev.format_summary(summary["exact_truth"])]
    if summary["failures"]:
        lines += ["", "frames without a fix: " + "; ".join(f"{n} {reason}" for reason, n in summary["failures"].items())]
    return Evaluation(summary, matched, "\n".join(lines))


def write_report(out: Path, evaluation: Evaluation, plots: bool = True) -> list[str]:
    """summary.json, frames.csv, points.csv and (with `plots`) the figures in `out`; their names."""
    from rig.learn import eval_stats as ev
    from rig.storage import atomic_write

    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out {out}: cannot create the folder: {exc.strerror or exc}") from None
    summary = evaluation.summary
    atomic_write(out / "summary.json", (json.dumps(summary, indent=1) + "\n").encode())
    tables = (("frames.csv", ev.frame_rows(evaluation.matched)), ("points.csv", point_rows(summary["per_point"])))
    for name, rows in tables:
        atomic_write(out / name, csv_bytes(rows))
    written = ["summary.json", "frames.csv", "points.csv"]
    if plots:
        from rig.learn.plots import draw_all
        written += [p.name for p in draw_all(evaluation.matched, out)]
    return written


def csv_bytes(rows: list[dict]) -> bytes:
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=list(rows[0]) if rows else ["image"])
    writer.writeheader()
    writer.writerows(rows)
    return text.getvalue().encode()


def point_rows(points: dict) -> list[dict]:
    """points.csv: per floor point, frames, fixes and the error statistics in cm and degrees."""
    rows = []
    for point, s in points.items():
        row = {"point": point, "frames": s["frames"], "fixes": s["fixes"]}
        for key, scale, unit in (("error_2d_m", 100, "cm"), ("error_3d_m", 100, "cm"), ("yaw_error_deg", 1, "deg"),
                                 ("rpy_error_deg", 1, "deg")):
            stem = key.rsplit("_", 1)[0]
            for stat in ("mean", "median", "p95"):
                value = s.get(key, {}).get(stat)
                row[f"{stem}_{stat}_{unit}"] = None if value is None else round(scale * value, 3)
        rows.append(row)
    return rows


def _result_frames(path: Path, truth) -> list:
    from rig.learn.eval_inputs import EvalFrame, read_results, result_path

    frames = []
    for result in read_results(path):
        name = PurePath(str(result["image"])).name
        found, exact = truth.for_frame(name, result_path(result, path))
        frames.append(EvalFrame(name, result, found, exact))
    return frames


def _session_frames(folder: Path, truth, make_locator: Callable, relocate: bool, progress) -> list:
    """The frames of a session or dataset folder with their truth and pose (the sidecar's, else
    located here with the folder's room and camera)."""
    from rig.learn.eval_inputs import EvalFrame, frames_of_folder

    images = frames_of_folder(folder)
    located = []
    locator = None
    for image in (progress(images, folder.name) if progress else images):
        found, exact = truth.for_frame(image.name, image)
        result = _sidecar_pose(image) if not relocate else None
        if result is None:
            if locator is None:
                locator = make_locator(folder)
            result = locator.locate_file(image).to_json(image.name)
        result["path"] = str(image)
        located.append(EvalFrame(image.name, result, found, exact))
    return located


def _unfinished_sessions(frames) -> list[str]:
    """Each capture session among the frames' folders that did not end `done` (stopped, in
    error, interrupted by a kill or a power cut): said once each, as its frames are a part turn."""
    from rig.learn.eval_inputs import unfinished_session

    folders = {Path(f.result["path"]).parent for f in frames if f.result.get("path")}
    said = [why for why in map(unfinished_session, sorted(folders)) if why]
    for why in said:
        log.warning("%s", why)
    return said


def _sidecar_pose(image: Path) -> dict | None:
    path = image.with_suffix(".json")
    if not path.is_file():
        return None
    try:
        pose = json.loads(path.read_text()).get("pose")
    except (OSError, ValueError, AttributeError):
        return None
    return {"image": image.name, **pose} if isinstance(pose, dict) and "ok" in pose else None


def _truth_agreement(frames) -> dict:
    """How far the session truth (points table, height, servo) is from the simulator's exact pose."""
    from rig.evaluation import wrap_deg

    pairs = [(f.truth, f.exact) for f in frames if f.exact is not None]
    return {"frames": len(pairs),
            "position_m": max(math.dist(t.position_m, e.position_m) for t, e in pairs),
            "yaw_deg": max(abs(wrap_deg(t.rpy_deg[2] - e.rpy_deg[2])) for t, e in pairs if t.rpy_deg and e.rpy_deg)}
