"""Time per image of a capture session, with saving overlapped with the next moves and without.

    python -m rig.capture.timing [--step 20] [--settle 0.2] [--data DIR]

It runs the same turn three times: saving overlapped with one saver, with two, and not
overlapped (each frame saved before the next move).

The servo is the simulated DRS-0101 on a pty (driven through the real herkulex backend, at the
servo's finite speed). The camera replays one full-resolution (3280x2464) frame rendered once,
timed like the IMX219's full-resolution mode: a flushed capture returns after the next frame
has been exposed and read out (≈ 1.5 frames of 47.2 ms on average). Rendering every frame
would measure the simulator (≈ 1 s of CPU per frame), not the rig. Saving is the real thing:
DNG, rawpy demosaic, 16-bit TIFF (≈ 64 MB per image) and the sidecar, each fsync'd.

This package is the measurement; `__main__.py` opens the rig through `rig.wiring` and runs it.
"""

from __future__ import annotations

import statistics
import time

from rig.devices.base import Camera, RawFrame
from rig.model.clock import sensor_clock_ns

FRAME_S = 0.04719          # IMX219 3280x2464 at 21.19 fps


class ReplayCamera(Camera):
    """Returns one prepared frame with the sensor's timing: next frame start, then one frame."""

    def __init__(self, frame: RawFrame, info: dict):
        self.frame, self._info, self._t0 = frame, info, time.monotonic()

    def info(self) -> dict:
        return self._info

    def capture(self) -> RawFrame:
        since = (time.monotonic() - self._t0) % FRAME_S
        time.sleep((FRAME_S - since) + FRAME_S)
        md = dict(self.frame.metadata, SensorTimestamp=sensor_clock_ns())
        return RawFrame(self.frame.bayer, self.frame.pattern, self.frame.black_level,
                        self.frame.white_level, md, self.frame.dng)


def measure(runner, servo, step: float, overlap: bool) -> dict:
    """One turn of `step` on this runner (its servo brought to the turn's start first): the time
    per image and the mean of each phase."""
    from rig.capture.session import SessionState

    servo.move_to(servo.limits_deg[0])          # start where the turn starts
    runner.overlap_writes = overlap
    started = time.perf_counter()
    runner.start("6", step)
    runner.wait()
    elapsed = time.perf_counter() - started
    if runner.state != SessionState.DONE:
        raise SystemExit(f"session ended {runner.state}: {runner.reason}")
    t = runner.timings
    return {"images": len(t), "per_image_s": elapsed / len(t),
            **{k: statistics.fmean(x[k] for x in t) for k in ("move_s", "settle_s", "capture_s", "write_s")}}


def describe(label: str, r: dict) -> str:
    return (f"{label}: {r['per_image_s']:.3f} s per image over "
            f"{r['images']} images (move {r['move_s']:.3f} s, settle {r['settle_s']:.3f} s, "
            f"capture {r['capture_s']:.3f} s, save {r['write_s']:.3f} s)")
