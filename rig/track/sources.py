"""Where a pose stream's frames come from: a rig camera's stream, or a simulated robot driving a
trajectory (`track --sim`), both as StreamFrames with a sensor timestamp.

The IMX219's 2x2-binned mode (1640x1232, 41.85 fps) reads one binned row in one line time,
and its driver keeps the same line length in every mode: a binned row takes the full mode's
row time (18.904 µs on the thesis camera), not twice it as a resized full frame would
(`CameraModel.scaled_to(1640, 1232)` scales the row time by the row ratio, 2, which is right
for a resized image and wrong here). The Raspberry Pi kernel's imx219 mode table has line
length 3448 in every mode and minimum vertical blanking 32: 182.4 MHz / (3448 x 1264) =
41.85 fps, the rate libcamera lists for the mode. Upstream kernels with analogue binning
report a doubled pixel rate for it instead (half the line time); there the measured value is
given (`vlp-rig calibrate rowtime` on a frame of that mode, `--row-time-us`).
`binned_mode` makes the camera model. A Camera's frames (`camera_frames`) and the simulated
robot (`SimTrajectory.stream`) come through the same stream path.
"""

from __future__ import annotations

import logging
import time
from typing import Callable, Iterator, NamedTuple

import numpy as np

from rig import costs, text
from rig.errors import ConfigError
from rig.model.camera import CameraModel
from rig.model.clock import sensor_clock_ns
from rig.track.stream import StreamFrame, camera_quaternion

log = logging.getLogger("rig.track")


class SensorFrame(NamedTuple):
    """A frame as a camera's stream hands it over: the fields of a Camera's RawFrame that
    camera_frames reads (rig.track takes any Camera without importing rig.devices)."""
    bayer: np.ndarray
    pattern: str
    black_level: int
    metadata: dict


def binned_mode(camera: CameraModel, binning: int, row_time_us: float | None = None) -> CameraModel:
    """The camera model of a `binning` x `binning` binned sensor mode of `camera`'s sensor."""
    if binning < 1:
        raise ValueError(f"binning {binning}: give 1 or more")
    scaled = camera.scaled_to(round(camera.width / binning), round(camera.height / binning))
    return scaled.with_timing(row_time_us=row_time_us or camera.row_time_us)


def camera_frames(camera, stop: Callable[[], bool] = lambda: False, *, binning: int = 1,
                  fps: float = 30.0) -> Iterator[StreamFrame]:
    """Frames of a rig Camera's video stream (`Camera.stream(binning=, fps=)`), stamped with the
    sensor's timestamp where the backend gives one (libcamera's SensorTimestamp,
    CLOCK_BOOTTIME ns, rig.model.clock), else the time it arrived. Frames the camera produced but the stream
    never delivered (a gap of n frame durations between timestamps) are counted in `missed`."""
    index, previous = 0, None
    frames = camera.stream(binning=binning, fps=fps)
    try:
        for raw in frames:
            if stop():
                return
            stamp = raw.metadata.get("SensorTimestamp")
            sensor_ns = int(stamp) if stamp else sensor_clock_ns()
            yield StreamFrame(raw.metadata.get("SimFrame", index), raw.bayer, raw.pattern, raw.black_level,
                              sensor_ns, raw.metadata.get("SimTruth"),
                              missed=missed_frames(previous, stamp, raw.metadata.get("FrameDuration")))
            previous = stamp
            index += 1
    finally:
        frames.close()                 # the backend leaves its video mode


def missed_frames(previous_ns, stamp_ns, frame_duration_us) -> int:
    """Frames between two sensor timestamps that never arrived: gap / frame duration - 1."""
    if not previous_ns or not stamp_ns or not frame_duration_us:
        return 0
    return max(0, round((int(stamp_ns) - int(previous_ns)) / (float(frame_duration_us) * 1e3)) - 1)


PROGRESS_EVERY_S = 5.0


def frame_bytes(camera: CameraModel) -> int:
    """The memory of one rendered frame: a 16-bit mosaic of the camera's size."""
    return camera.width * camera.height * costs.MOSAIC_BYTES_PER_PIXEL


def render_budget_bytes() -> int | None:
    """Half the memory this machine has available now (rig.costs.available_memory): what a
    stream rendered ahead may take; None where the system does not say."""
    available = costs.available_memory()
    return None if available is None else available // 2


def _check_memory(count: int, camera: CameraModel, budget: int | None) -> None:
    needed = count * frame_bytes(camera)
    if budget is not None and needed > budget:
        most = max(0, budget // frame_bytes(camera))
        raise ConfigError(f"--sim: {text.count(count, 'frame')} of {camera.width}x{camera.height} need "
                          f"{text.size(needed)} to render first, more than the {text.size(budget)} this machine "
                          f"can spare now (at most {text.count(most, 'frame')}); give a shorter --duration, a "
                          f"lower --fps or a larger --binning")


class SimTrajectory:
    """A simulated camera on a robot driving `trajectory`, at `fps` for `duration_s`.

    The frames are rendered first (rendering a frame takes far longer than a frame period
    here), then played at the frame rate against the wall clock: frame n leaves at
    start + n / fps whether or not the locator is ready, as a camera's would. Each carries the
    simulator's pose as truth. They are held in memory, so the memory they need is said
    before rendering starts and a stream needing more than `max_bytes` (by default half the
    memory available, render_budget_bytes) is refused; while rendering, progress is logged
    every PROGRESS_EVERY_S seconds (or `progress` is called after each frame), and rendering
    ends early once `stop()` says so.
    """

    def __init__(self, room, camera: CameraModel, trajectory, *, fps: float = 30.0, duration_s: float = 2.0,
                 seed: int = 0, progress: Callable[[], None] | None = None, max_bytes: int | None = None,
                 stop: Callable[[], bool] = lambda: False):
        from rig.sim.render import Simulator

        if fps <= 0 or duration_s <= 0:
            raise ValueError("fps and duration must be positive")
        self.fps = fps
        self.camera = camera
        count = max(1, round(duration_s * fps))
        _check_memory(count, camera, render_budget_bytes() if max_bytes is None else max_bytes)
        if progress is None:
            log.warning("rendering %s of %dx%d first (%s in memory)", text.count(count, "simulated frame"),
                        camera.width, camera.height, text.size(count * frame_bytes(camera)))
        simulator = Simulator(room, camera)
        self.frames_rendered = []
        started = last_said = time.monotonic()
        for n in range(count):
            if stop():                    # ctl stop or SIGTERM while rendering: stream what there is
                break
            t = n / fps
            pose = trajectory.pose_at(t)
            frame = simulator.render(pose, seed=seed + n)
            truth = {"time_s": round(t, 4), "position_m": [round(float(v), 5) for v in pose.position],
                     "rpy_deg": [round(float(v), 4) for v in pose.rpy_deg],
                     "quaternion_xyzw": [round(float(v), 6) for v in camera_quaternion(pose.rotation)]}
            self.frames_rendered.append((frame.bayer, frame.sensor.pattern, frame.sensor.black_level, truth))
            if progress is not None:
                progress()
            elif time.monotonic() - last_said >= PROGRESS_EVERY_S and n + 1 < count:
                last_said = time.monotonic()
                per_frame = (last_said - started) / (n + 1)
                log.warning("rendered %d of %d frames; about %.0f s to go", n + 1, count, per_frame * (count - n - 1))

    def __len__(self) -> int:
        return len(self.frames_rendered)

    def stream(self, *, binning: int = 1, fps: float | None = None) -> Iterator[SensorFrame]:
        """The rendered frames on a sensor clock at the trajectory's rate, as a camera's video
        stream (Camera.stream): frame n's exposure starts at t0 + n / fps whether or not anyone
        is ready; each call gets the newest frame begun (the ones between are missed, and the
        timestamps show it). The stream ends with the trajectory. `binning` and `fps` are the
        trajectory's own (the frames are rendered at the camera model's size)."""
        period_ns = round(1e9 / self.fps)
        start = sensor_clock_ns()
        last = -1
        while last + 1 < len(self.frames_rendered):
            # the trajectory's last frame is the newest there will be, however late the reader
            n = min(max(last + 1, (sensor_clock_ns() - start) // period_ns), len(self.frames_rendered) - 1)
            due = start + n * period_ns
            wait = (due - sensor_clock_ns()) * 1e-9
            if wait > 0:
                time.sleep(wait)
            last = n
            bayer, pattern, black, truth = self.frames_rendered[n]
            yield SensorFrame(bayer, pattern, int(black), {
                "SensorTimestamp": due, "FrameDuration": period_ns / 1000, "SimFrame": n, "SimTruth": truth})

    def frames(self, stop: Callable[[], bool] = lambda: False) -> Iterator[StreamFrame]:
        """The stream as the tracker takes it: through camera_frames, like a rig camera's."""
        return camera_frames(self, stop, fps=self.fps)
