"""Real photographs in the bench: every frame the project knows (`rig/data/real_frames.toml`),
located with the room and camera a user would give, against what is known about it.

Real frames are the judge of the pipeline; the simulator is a hypothesis about them. Each entry
names the image (under a folder of real frames), the room and camera files, the position known
for it (x, y, z; or x, y where only the spot on the floor is known; none where nothing is), the
LEDs in view and the tolerance the position must meet. Every frame is also located turned by 90°,
180° and 270° (the decoded image through np.rot90, as a frame stored turned): the same LEDs and a
position within TURNED_AGREE_M of the unturned one are the target. Missing images are reported as
skipped, never as failures of the pipeline.
"""

from __future__ import annotations

import time
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

TURNED_AGREE_M = 0.001        # a turned frame's fix this close to the unturned one is the same pose
# Beside a source checkout: the repository's sibling folder shared/real.
DEFAULT_FOLDER = Path(__file__).resolve().parents[2] / ".." / "shared" / "real"


@dataclass(frozen=True)
class RealFrame:
    image: str
    what: str
    room: str
    camera: str
    position_m: tuple[float, ...] | None      # (x, y, z), (x, y) on the floor, or None: not known
    leds: tuple[str, ...]
    tolerance_m: float

    def error_m(self, position_m) -> float:
        """How far a fix is from the known position (horizontally where only x, y are known)."""
        if self.position_m is None:
            return float("nan")
        known = np.asarray(self.position_m, np.float64)
        return float(np.linalg.norm(np.asarray(position_m, np.float64)[:len(known)] - known))


@dataclass
class TurnedResult:
    """The frame turned `degrees` counter-clockwise, located again."""
    degrees: int
    ok: bool
    reason: str
    ids: tuple[str, ...]
    moved_m: float                      # from the unturned fix (nan without both)
    turned_deg: int                     # the turn the locator found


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
    sigma_m: float = float("nan")       # the fix's position_sigma_m
    turned: tuple[TurnedResult, ...] = ()

    @property
    def passed(self) -> bool:
        return (self.ok and set(self.ids) == set(self.frame.leds)
                and (self.frame.position_m is None or self.error_m <= self.frame.tolerance_m))

    @property
    def turns_agree(self) -> bool:
        """Every turned copy names the same LEDs and gives the same position."""
        return all(t.ok and set(t.ids) == set(self.ids) and t.moved_m <= TURNED_AGREE_M for t in self.turned)


def known_frames() -> list[RealFrame]:
    doc = tomllib.loads(resources.files("rig.data").joinpath("real_frames.toml").read_text())
    return [RealFrame(f["image"], f["what"], f["room"], f["camera"],
                      tuple(f["position_m"]) if "position_m" in f else None,
                      tuple(f["leds"]), float(f.get("tolerance_m", "nan"))) for f in doc["frame"]]


def run_real(folder: str | Path = DEFAULT_FOLDER, turns: bool = True) -> list[RealResult]:
    """Locate every known real frame found under `folder` (and, with `turns`, each turned three
    more ways)."""
    from rig.model.camera import CameraModel
    from rig.model.room import Room
    from rig.vision.frames import load_file
    from rig.vision.locator import Locator
    from rig.vision.uncertainty import position_sigma_m

    folder = Path(folder)
    out = []
    for frame in known_frames():
        path = folder / frame.image
        if not path.is_file():
            out.append(RealResult(frame, False, reason=f"{path}: not found"))
            continue
        room = Room.load(_resolve(frame.room, folder))
        camera = CameraModel.load(_resolve(frame.camera, folder))
        locator = Locator(room, camera)
        started = time.perf_counter()
        res = locator.locate_file(path)
        elapsed = (time.perf_counter() - started) * 1e3
        error = frame.error_m(res.position_m) if res.ok else float("nan")
        pipeline = sum(v for k, v in res.timings.items() if k != "load")
        sigma = position_sigma_m(res.covariance) if res.ok and res.covariance is not None else float("nan")
        turned = _turned(locator, np.asarray(load_file(path).data), res) if turns else ()
        out.append(RealResult(frame, True, res.ok, res.reason, tuple(led.id for led in res.leds),
                              error, elapsed, pipeline, res.row_time_us, sigma, turned))
    return out


def _turned(locator, image: np.ndarray, plain) -> tuple[TurnedResult, ...]:
    """The frame turned 90°, 180° and 270° counter-clockwise, located again."""
    out = []
    for k in (1, 2, 3):
        res = locator.locate_image(np.ascontiguousarray(np.rot90(image, k)))
        moved = (float(np.linalg.norm(np.subtract(res.position_m, plain.position_m)))
                 if res.ok and plain.ok else float("nan"))
        out.append(TurnedResult(90 * k, res.ok, res.reason, tuple(led.id for led in res.leds), moved,
                                res.turned_deg))
    return tuple(out)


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
        if not r.ok:
            where = f"no fix: {r.reason}"
        elif f.position_m is None:
            where = f"a fix (no known position), sigma {100 * r.sigma_m:.1f} cm"
        else:
            what = "spot on the floor" if len(f.position_m) == 2 else "point"
            where = (f"{100 * r.error_m:.1f} cm from the known {what} (target {100 * f.tolerance_m:g} cm), "
                     f"sigma {100 * r.sigma_m:.1f} cm")
        rows = f", rows {r.row_time_us:.2f} µs" if r.row_time_us else ""
        lines.append(f"   {f.image}: {'PASS' if r.passed else 'FAIL'}  {named}, {where}{rows}; "
                     f"{r.pipeline_ms:.0f} ms raw to pose, {r.elapsed_ms:.0f} ms with reading the file")
        for t in r.turned:
            same = "same IDs" if set(t.ids) == set(r.ids) else f"IDs {', '.join(sorted(t.ids)) or 'none'}"
            moved = f"{1000 * t.moved_m:.1f} mm from the unturned fix" if t.ok else f"no fix: {t.reason}"
            lines.append(f"      turned {t.degrees:3d}°: {same}, {moved} (read as turned {t.turned_deg}°)")
        if r.turned:
            lines.append(f"      turned every way: {'PASS' if r.turns_agree else 'FAIL'} (same IDs, within "
                         f"{1000 * TURNED_AGREE_M:g} mm)")
    return "\n".join(lines)


def to_json(results: list[RealResult]) -> list[dict]:
    return [{"scenario": f"real:{r.frame.image}", "found": r.found, "ok": r.ok, "passed": r.passed,
             "reason": r.reason, "ids": list(r.ids), "expected_ids": list(r.frame.leds),
             "error_cm": None if r.error_m != r.error_m else round(100 * r.error_m, 2),
             "tolerance_cm": 100 * r.frame.tolerance_m, "pipeline_ms": round(r.pipeline_ms, 1),
             "elapsed_ms": round(r.elapsed_ms, 1), "row_time_us": r.row_time_us,
             "sigma_cm": None if r.sigma_m != r.sigma_m else round(100 * r.sigma_m, 2),
             "turns_agree": r.turns_agree if r.turned else None,
             "turned": [{"degrees": t.degrees, "ok": t.ok, "ids": list(t.ids), "read_as_deg": t.turned_deg,
                         "moved_mm": None if t.moved_m != t.moved_m else round(1000 * t.moved_m, 2),
                         "reason": t.reason} for t in r.turned]} for r in results]
