"""The track bench (`vlp-rig bench --scenario track`): a simulated robot at 0.5 m/s through the
thesis room, seen in the IMX219's 2x2-binned mode (1640x1232), at 30 fps.

Runs over the same rendered frames:
- back to back, one frame after another on this thread, as `track` locates them (the tracking
  fast path where the last fixes predict the frame, the full pipeline where they do not,
  rig.vision.tracking): the locator's time per frame (wall and this thread's CPU), against the
  8 ms a Pi 4's core has at 30 fps (this machine is faster), and how many frames took which path;
  the full pipeline alone on every frame, for comparison;
- paced at the frame rate through the Tracker (newest frame wins): sustained rate, latency from
  sensor timestamp to pose (p50/p95), dropped and late frames, and the position error against
  the truth with and without the constant-velocity filter; a pose more than rig.evaluation's
  GROSS_M (10 cm) from the truth counts as wrong.
"""

from __future__ import annotations

import time

import numpy as np

from rig.evaluation import GROSS_M
from rig.model.camera import CameraModel
from rig.model.room import Room
from rig.sim.trajectory import thesis_loop
from rig.track.sources import SimTrajectory, binned_mode
from rig.track.stream import Tracker
from rig.vision.locator import Locator
from rig.vision.tracking import StreamLocator

TARGET_MS = 8.0


def run(*, duration_s: float = 2.0, fps: float = 30.0, speed_m_s: float = 0.5, seed: int = 0,
        progress=None) -> dict:
    room, camera = Room.load(), CameraModel.load()
    stream_camera = binned_mode(camera, 2)
    sim = SimTrajectory(room, stream_camera, thesis_loop(speed_m_s), fps=fps, duration_s=duration_s,
                        seed=seed, progress=progress)
    back_to_back = _back_to_back(StreamLocator(Locator(room, stream_camera)), sim, fps)
    full_only = _back_to_back(Locator(room, stream_camera), sim, fps)
    messages = []
    tracker = Tracker(Locator(room, stream_camera), [messages.append], frame_period_s=1 / fps)
    stats = tracker.run(sim.frames())
    return {"scenario": "track", "frames": len(sim), "fps": fps, "speed_m_s": speed_m_s,
            "size": [stream_camera.width, stream_camera.height], "row_time_us": stream_camera.row_time_us,
            **back_to_back, "full_pipeline": {k: full_only[k] for k in ("frame_ms", "frame_cpu_ms", "fix_rate")},
            "stream": stats.to_json(),
            "error_filtered_m": _errors(messages, "position_m"), "error_unfiltered_m": _errors(messages, "fix_position_m"),
            "wrong_filtered": _wrong(messages, "position_m"), "wrong_unfiltered": _wrong(messages, "fix_position_m")}


def _back_to_back(locator, sim: SimTrajectory, fps: float) -> dict:
    """Every frame located on this thread, stamped as the stream would stamp it (a StreamLocator
    takes the fast path where it can, as `track` does)."""
    wall, cpu, fixes, fast_cpu, full_cpu = [], [], 0, [], []
    for n, (bayer, pattern, black, _) in enumerate(sim.frames_rendered):
        t, c = time.perf_counter(), time.thread_time()
        result = locator.locate_bayer(bayer, pattern, black, timestamp_s=n / fps)
        cpu.append((time.thread_time() - c) * 1e3)
        wall.append((time.perf_counter() - t) * 1e3)
        fixes += result.ok
        (fast_cpu if result.tracked else full_cpu).append(cpu[-1])
    out = {"frame_ms": _pcts(wall), "frame_cpu_ms": _pcts(cpu), "fix_rate": fixes / max(1, len(wall)),
           "fast_path": len(fast_cpu), "full_path": len(full_cpu)}
    if fast_cpu:
        out["fast_cpu_ms"] = _pcts(fast_cpu)
    if full_cpu:
        out["full_cpu_ms"] = _pcts(full_cpu)
    if isinstance(locator, StreamLocator):
        out["fallbacks"] = dict(locator.fallbacks.most_common())
    return out


def _wrong(messages: list[dict], key: str) -> int:
    """Poses published farther than GROSS_M from the truth."""
    return sum(1 for m in messages if m["ok"]
               and float(np.linalg.norm(np.subtract(m[key], m["truth"]["position_m"]))) > GROSS_M)


def _errors(messages: list[dict], key: str) -> dict:
    errs = [float(np.linalg.norm(np.subtract(m[key], m["truth"]["position_m"]))) for m in messages if m["ok"]]
    return _pcts(errs) if errs else {"median": float("nan"), "p95": float("nan")}


def _pcts(values) -> dict:
    arr = np.asarray(values, float)
    return {"median": float(np.median(arr)), "p95": float(np.percentile(arr, 95))}


def format_summary(s: dict) -> str:
    st = s["stream"]
    full = s["full_pipeline"]["frame_cpu_ms"]
    paths = f"{s['fast_path']} fast path"
    if "fast_cpu_ms" in s:
        paths += f" ({s['fast_cpu_ms']['median']:.1f}/{s['fast_cpu_ms']['p95']:.1f} ms cpu)"
    paths += f", {s['full_path']} full"
    if "full_cpu_ms" in s:
        paths += f" ({s['full_cpu_ms']['median']:.1f}/{s['full_cpu_ms']['p95']:.1f} ms cpu)"
    lines = [
        f"== track: {s['frames']} frames of a robot at {s['speed_m_s']} m/s, {s['size'][0]}x{s['size'][1]} "
        f"(2x2 binned, row {s['row_time_us']:.3f} us) at {s['fps']:g} fps",
        f"   per frame, back to back as track locates them: {s['frame_ms']['median']:.1f}/{s['frame_ms']['p95']:.1f} "
        f"ms wall, {s['frame_cpu_ms']['median']:.1f}/{s['frame_cpu_ms']['p95']:.1f} ms cpu (median/p95; target <= "
        f"{TARGET_MS:g} ms)   fix rate {100 * s['fix_rate']:.1f} %",
        f"   paths: {paths}; the full pipeline on every frame {full['median']:.1f}/{full['p95']:.1f} ms cpu",
    ]
    if s.get("fallbacks"):
        lines.append("   to the full pipeline: " + "; ".join(f"{n} x {why}" for why, n in s["fallbacks"].items()))
    lines += [
        f"   stream: {st['rate_hz']:.1f} poses/s sustained, latency p50 {st['latency_ms_p50']:.1f} ms "
        f"p95 {st['latency_ms_p95']:.1f} ms, {st['dropped']} dropped and {st['late']} late of {st['received']}, "
        f"{st['camera_dropped']} missed at the camera, {st['fixes']} fixes ({st['fast_path']} fast, "
        f"{st['full_path']} full)",
        f"   error 3D with the filter {1e3 * s['error_filtered_m']['median']:.1f}/"
        f"{1e3 * s['error_filtered_m']['p95']:.1f} mm, without {1e3 * s['error_unfiltered_m']['median']:.1f}/"
        f"{1e3 * s['error_unfiltered_m']['p95']:.1f} mm (median/p95); wrong poses (> {100 * GROSS_M:.0f} cm) "
        f"{s['wrong_filtered']} filtered, {s['wrong_unfiltered']} unfiltered"]
    return "\n".join(lines)
