"""Real photographs in the bench: every frame the project knows (`rig/data/real_frames.toml`),
located with the room and camera a user would give, against what is known about it.

Real frames are the judge of the pipeline; the simulator is a hypothesis about them. Each entry
names the image (under a folder of real frames), the room and camera files, the floor position
known for it, the LEDs in view and the tolerance the position must meet. Missing images are
reported as skipped, never as failures of the pipeline.
"""

from __future__ import annotations

import time
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

# Beside a source checkout: the repository's sibling folder shared/real.
DEFAULT_FOLDER = Path(__file__).resolve().parents[2] / ".." / "shared" / "real"


@dataclass(frozen=True)
class RealFrame:
    image: str
    what: str
    room: str
    camera: str
    position_m: tuple[float, float, float]
    leds: tuple[str, ...]
    tolerance_m: float


@dataclass
class RealResult:
    frame: RealFrame
    found: bool                         # the image exists under the folder
    ok: bool = False
    reason: str = ""
    ids: tuple[str, ...] = ()
    error_m: float = float("nan")
    elapsed_ms: float = 0.0
    pipeline_ms: float = 0.0            # raw to pose, without reading the file
    row_time_us: float | None = None

    @property
    def passed(self) -> bool:
        return (self.ok and set(self.ids) == set(self.frame.leds)
                and self.error_m <= self.frame.tolerance_m)


def known_frames() -> list[RealFrame]:
    doc = tomllib.loads(resources.files("rig.data").joinpath("real_frames.toml").read_text())
    return [RealFrame(f["image"], f["what"], f["room"], f["camera"], tuple(f["position_m"]),
                      tuple(f["leds"]), float(f["tolerance_m"])) for f in doc["frame"]]


def run_real(folder: str | Path = DEFAULT_FOLDER) -> list[RealResult]:
    """Locate every known real frame found under `folder`."""
    from rig.model.camera import CameraModel
    from rig.model.room import Room
    from rig.vision.locator import Locator

    folder = Path(folder)
    out = []
    for frame in known_frames():
        path = folder / frame.image
        if not path.is_file():
            out.append(RealResult(frame, False, reason=f"{path}: not found"))
            continue
        room = Room.load(_resolve(frame.room, folder))
        camera = CameraModel.load(_resolve(frame.camera, folder))
        started = time.perf_counter()
        res = Locator(room, camera).locate_file(path)
        elapsed = (time.perf_counter() - started) * 1e3
        error = float(np.linalg.norm(np.subtract(res.position_m, frame.position_m))) if res.ok else float("nan")
        pipeline = sum(v for k, v in res.timings.items() if k != "load")
        out.append(RealResult(frame, True, res.ok, res.reason, tuple(led.id for led in res.leds),
                              error, elapsed, pipeline, res.row_time_us))
    return out


def _resolve(name: str, folder: Path):
    if not name:
        return None
    return name if name.startswith("builtin:") else folder / name


def format_real(results: list[RealResult]) -> str:
    lines = [f"== real frames: {sum(r.found for r in results)} of {len(results)} found, "
             f"{sum(r.passed for r in results)} at target"]
    for r in results:
        f = r.frame
        if not r.found:
            lines.append(f"   {f.image}: skipped ({r.reason})")
            continue
        named = f"{len(set(r.ids) & set(f.leds))}/{len(f.leds)} IDs"
        where = (f"{100 * r.error_m:.1f} cm from the known point (target {100 * f.tolerance_m:g} cm)"
                 if r.ok else f"no fix: {r.reason}")
        rows = f", rows {r.row_time_us:.2f} µs" if r.row_time_us else ""
        lines.append(f"   {f.image}: {'PASS' if r.passed else 'FAIL'}  {named}, {where}{rows}; "
                     f"{r.pipeline_ms:.0f} ms raw to pose, {r.elapsed_ms:.0f} ms with reading the file")
    return "\n".join(lines)


def to_json(results: list[RealResult]) -> list[dict]:
    return [{"scenario": f"real:{r.frame.image}", "found": r.found, "ok": r.ok, "passed": r.passed,
             "reason": r.reason, "ids": list(r.ids), "expected_ids": list(r.frame.leds),
             "error_cm": None if r.error_m != r.error_m else round(100 * r.error_m, 2),
             "tolerance_cm": 100 * r.frame.tolerance_m, "pipeline_ms": round(r.pipeline_ms, 1),
             "elapsed_ms": round(r.elapsed_ms, 1), "row_time_us": r.row_time_us} for r in results]
