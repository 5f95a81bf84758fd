"""Where `vlp-rig eval` gets each frame's pose and truth: locate results, truth files, capture sessions.

A frame's truth comes, in this order, from
- `--truth TRUTH` (a simulated dataset's truth.jsonl): the line of the frame's file name, and the
  frame must lie in the truth file's folder where its path is known (the same name in another
  folder is another frame);
- the frame's capture sidecar (`VLP_<Point>_<Iteration>.json`): the floor point's position from
  the points table, the camera height above it, and the servo's measured angle as the turn about
  the vertical, as the thesis evaluated its sessions; a simulated session's sidecar also carries
  the simulator's exact pose (`sim_truth`), kept beside it so the two evaluations can be compared;
- a truth.jsonl beside the frame (a simulated dataset).
A frame's pose comes from a `locate --json` line, from its sidecar (`[positioning] enabled` at
capture), or from locating it here. Errors name the file; no traceback reaches the user.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path, PurePath

from rig.errors import ConfigError

IMAGE_SUFFIXES = (".tiff", ".tif", ".dng", ".png", ".jpg", ".jpeg")


@dataclass
class FrameTruth:
    point: str
    position_m: list[float]
    rpy_deg: list[float] | None
    source: str                        # "truth file", "session" or "simulator"


@dataclass
class EvalFrame:
    """One frame to evaluate: its locate result and its truth (and the simulator's, if known)."""
    image: str                         # file name
    result: dict                       # a `locate --json` line
    truth: FrameTruth
    exact: FrameTruth | None = None    # the simulator's pose, for a simulated session


# --- reading the inputs -------------------------------------------------------------------------

def read_results(path: Path) -> list[dict]:
    """The lines of a `locate --json` results file; ConfigError for anything else."""
    if path.suffix.lower() in IMAGE_SUFFIXES:
        raise ConfigError(f"{path}: an image, not locate results; give `vlp-rig locate --json` output "
                          "(results.jsonl) or a capture session folder")
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file of locate results (JSON lines)") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    results = []
    for n, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            doc = json.loads(line)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{path}:{n}: not a JSON line of locate results ({exc.msg})") from None
        if not isinstance(doc, dict) or "image" not in doc or "ok" not in doc:
            raise ConfigError(f"{path}:{n}: not a locate result (no \"image\" and \"ok\")")
        results.append(doc)
    if not results:
        raise ConfigError(f"{path}: no locate results in it")
    return results


def read_truth_file(path: Path) -> dict[str, dict]:
    """A truth.jsonl (or the folder holding one) by file name."""
    path = path / "truth.jsonl" if path.is_dir() else path
    if not path.is_file():
        raise ConfigError(f"{path}: no such truth file")
    lines = []
    for n, line in enumerate(path.read_text(errors="replace").splitlines(), start=1):
        if line.strip():
            try:
                doc = json.loads(line)
                doc["position_m"]
                lines.append((PurePath(doc["image"]).name, doc))
            except (json.JSONDecodeError, KeyError, TypeError):
                raise ConfigError(f"{path}:{n}: not a truth line (image, position_m)") from None
    return dict(lines)


def frames_of_folder(folder: Path) -> list[Path]:
    """The frames of a session or dataset folder, one file per frame (a TIFF before its DNG)."""
    from rig.vision.frames import list_images

    frames = list_images([folder])
    if not frames:
        raise ConfigError(f"{folder}: no images in it")
    return frames


def unfinished_session(folder: Path) -> str | None:
    """What to say of a capture session folder whose session.json (docs/formats.md) is not in
    state `done`; None for a finished session or a folder that is not one."""
    try:
        info = json.loads((folder / "session.json").read_text())
    except (OSError, ValueError):
        return None
    state = info.get("state", "running") if isinstance(info, dict) else "done"
    if state == "done":
        return None
    planned = len(info.get("angles_deg", []) or [])
    reason = f": {info['reason']}" if info.get("reason") else ""
    of = f" of {planned} planned" if planned else ""
    return (f"{folder}: an unfinished session (state {state}{reason}); its {len(frames_in(folder))} images{of} "
            "are a part turn")


def frames_in(folder: Path) -> list[Path]:
    from rig.vision.frames import list_images
    return list_images([folder])


# --- truth --------------------------------------------------------------------------------------

def session_truth(sidecar: dict, points: dict, height_m: float, where: str) -> FrameTruth:
    """The truth of a captured frame, as the thesis took it: the floor point's position, the
    camera height, and the servo's measured angle (the rig's camera level, looking up)."""
    from rig.model.pose import Pose

    point = str(sidecar.get("point", ""))
    if point not in points:
        raise ConfigError(f"{where}: floor point {point!r} is not in the points table "
                          f"({', '.join(points)}); give --points FILE")
    angle = sidecar.get("servo_measured_deg", sidecar.get("servo_commanded_deg"))
    if angle is None:
        raise ConfigError(f"{where}: no servo angle in the sidecar")
    x, y, z = points[point]
    pose = Pose.upward([x, y, z + height_m], float(angle))
    return FrameTruth(point, [float(v) for v in pose.position], list(pose.rpy_deg), "session")


def simulator_truth(sidecar: dict) -> FrameTruth | None:
    pose = (sidecar.get("sim_truth") or {}).get("pose")
    if not pose:
        return None
    return FrameTruth(str(sidecar.get("point", "")), [float(v) for v in pose["position_m"]],
                      [float(v) for v in pose["rpy_deg"]] if pose.get("rpy_deg") else None, "simulator")


def _from_truth_line(doc: dict, name: str) -> FrameTruth:
    point = str(doc.get("point", _point_from_name(name)))
    return FrameTruth(point, [float(v) for v in doc["position_m"]], doc.get("rpy_deg"), "truth file")


def _point_from_name(name: str) -> str:
    parts = PurePath(name).stem.split("_")
    return parts[1] if len(parts) >= 3 and parts[0] == "VLP" else "?"


def _sidecar(image: Path) -> dict | None:
    path = image.with_suffix(".json")
    if not path.is_file():
        return None
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        raise ConfigError(f"{path}: not a readable capture sidecar") from None
    return doc if isinstance(doc, dict) and "point" in doc else None


class TruthSource:
    """Finds the truth of each frame (see the module docstring)."""

    def __init__(self, truth_path: Path | None, points: dict, height_m: float):
        self.truth_path = truth_path
        self.truth = read_truth_file(truth_path) if truth_path else None
        self.truth_folder = (truth_path if truth_path.is_dir() else truth_path.parent).resolve() if truth_path else None
        self.points = points
        self.height_m = height_m
        self._beside: dict[Path, dict | None] = {}

    def for_frame(self, name: str, path: Path | None) -> tuple[FrameTruth, FrameTruth | None]:
        """(truth, the simulator's exact truth or None) of the frame `name` at `path` (if known)."""
        if self.truth is not None:
            return self._from_truth_file(name, path), None
        if path is not None:
            sidecar = _sidecar(path)
            if sidecar is not None:
                return session_truth(sidecar, self.points, self.height_m, str(path.with_suffix(".json"))), \
                    simulator_truth(sidecar)
            beside = self._truth_beside(path.parent)
            if beside is not None and name in beside:
                return _from_truth_line(beside[name], name), None
        raise ConfigError(f"{path or name}: no truth for this frame: no capture sidecar or truth.jsonl beside it; "
                          "give --truth TRUTH")

    def _from_truth_file(self, name: str, path: Path | None) -> FrameTruth:
        doc = self.truth.get(name)
        if doc is None:
            raise ConfigError(f"{name}: not in {self.truth_path}; is it the truth of the dataset these frames "
                              "came from?")
        if path is not None and path.exists() and path.resolve().parent != self.truth_folder:
            raise ConfigError(f"{path}: not in {self.truth_folder}, the folder {self.truth_path} describes: "
                              "a frame of the same name from another session or dataset")
        return _from_truth_line(doc, name)

    def _truth_beside(self, folder: Path) -> dict | None:
        if folder not in self._beside:
            path = folder / "truth.jsonl"
            self._beside[folder] = read_truth_file(path) if path.is_file() else None
        return self._beside[folder]


def result_path(result: dict, results_file: Path) -> Path | None:
    """Where a result's frame is on disk, if it can be found: its `path` (or `image`) as given,
    relative to the working folder or to the results file's folder."""
    given = result.get("path") or result.get("image")
    if not given:
        return None
    for candidate in (Path(given), results_file.parent / given):
        if candidate.exists():
            return candidate
    return None
