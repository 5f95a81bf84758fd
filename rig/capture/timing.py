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
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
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


def measure(step: float, settle_s: float, data_dir: str, overlap: bool, camera: Camera, workers: int) -> dict:
    from rig import wiring
    from rig.capture.session import SessionState
    from rig.config import defaults

    cfg = defaults().with_overrides({"servo": {"backend": "sim", "settle_s": settle_s},
                                     "capture": {"data_dir": data_dir, "min_free_mb": 100.0,
                                                 "save_workers": workers}})
    with wiring.open_servo(cfg) as servo:
        servo.move_to(servo.limits_deg[0])          # start where the turn starts
        runner = wiring.session_runner(cfg, camera, servo)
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


def main(argv=None) -> int:
    from rig.config import defaults
    from rig.wiring import open_camera

    parser = argparse.ArgumentParser(prog="python -m rig.capture.timing", description=__doc__.split("\n\n")[0])
    parser.add_argument("--step", type=float, default=20.0, help="servo step, degrees (default 20: 17 images)")
    parser.add_argument("--settle", type=float, default=0.2, help="settle time after each move, s")
    parser.add_argument("--data", help="folder to write into (default: a temporary folder)")
    args = parser.parse_args(argv)
    sim = open_camera(defaults())
    camera = ReplayCamera(sim.capture(), sim.info())
    for overlap, workers in ((True, 1), (True, 2), (False, 1)):
        with tempfile.TemporaryDirectory(dir=args.data) as tmp:     # ≈ 64 MB per image
            r = measure(args.step, args.settle, tmp, overlap, camera, workers)
            label = f"overlapped, {workers} saver{'s' if workers > 1 else ''}" if overlap else "sequential"
            print(f"{label}: {r['per_image_s']:.3f} s per image over "
                  f"{r['images']} images (move {r['move_s']:.3f} s, settle {r['settle_s']:.3f} s, "
                  f"capture {r['capture_s']:.3f} s, save {r['write_s']:.3f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
