"""The simulated camera: raw frames rendered from the rig's actual state.

The rendered scene follows the rig: each capture asks the servo (or any callable standing in
for it) for its *measured* angle and renders the room from the rig's floor position turned by
that angle (the floor point a session is started at, from the points table, camera `height_m`
above it), so a servo that did not reach its target shows in the image, as it would on the
real rig. Frames come back like the picamera2 backend's: the unpacked Bayer mosaic, its
pattern and levels, picamera2-style metadata, and the frame as DNG.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Callable

from rig.devices.base import Camera, CameraError, RawFrame, Servo
from rig.imaging.raw import dng_bytes
from rig.model.camera import CameraModel
from rig.model.clock import sensor_clock_ns
from rig.model.pose import Pose
from rig.model.room import Room

# The IMX219's full-resolution mode frame time (≈ 21.2 fps); the simulated sensor keeps it.
FRAME_DURATION_US = 47183
BINNED_FPS = 41.85      # its 2x2-binned mode, the one `track` streams (rig/track/sources.py)
BIT_DEPTH = 10
LOOP_FRAMES = 4                # frames a still-standing rig's stream plays in turn

log = logging.getLogger("rig.devices.camera")


class SimCamera(Camera):
    """Renders what the rig's camera would see, at the rig's current servo angle."""

    def __init__(self, room: Room, camera: CameraModel, position_m, servo: Servo | Callable[[], float] | None = None,
                 *, exposure_us: float = 0.0, analogue_gain: float = 1.0, binning: int = 1,
                 seed: int = 0, scene=None, sensor=None, points: dict | None = None, height_m: float = 0.256,
                 board=None):
        from rig.sim.render import SceneOptions, Simulator
        from rig.sim.sensor import SensorModel

        self._sensor_camera = camera           # the full sensor, which a stream's binned modes divide
        if binning > 1:
            camera = camera.scaled_to(round(camera.width / binning), round(camera.height / binning))
        self.min_exposure_us = float(camera.exposure_us or 0.0)
        if exposure_us and exposure_us < self.min_exposure_us:
            raise CameraError(f"exposure {exposure_us} µs is below the simulated sensor's minimum "
                              f"{self.min_exposure_us:.3f} µs")
        self.exposure_us = self._quantise(exposure_us or self.min_exposure_us, camera.row_time_us)
        self.analogue_gain = float(analogue_gain)
        self.camera = camera.with_timing(exposure_us=self.exposure_us)
        self.position_m = [float(v) for v in position_m]
        self.points = points           # floor point name -> (x, y, z) of the floor, room metres
        self.board = board             # a Checkerboard held up to the camera instead of the room
        self.height_m = float(height_m)
        self._angle = _angle_source(servo)
        base = scene or SceneOptions()
        self.scene = _with_gain(base, self.analogue_gain)
        self.sensor = sensor or SensorModel()
        self.simulator = Simulator(room, self.camera, self.sensor, self.scene)
        self.seed = int(seed)
        self._count = 0
        self._lock = threading.Lock()
        self._closed = False

    @staticmethod
    def _quantise(exposure_us: float, row_time_us: float | None) -> float:
        """Exposure is a whole number of rows on a rolling shutter (the driver rounds the same way)."""
        if not row_time_us:
            return float(exposure_us)
        return max(1, round(exposure_us / row_time_us)) * row_time_us

    def info(self) -> dict:
        cam = self.camera
        fmt = f"S{self.sensor.pattern}{BIT_DEPTH}"
        return {
            "backend": "sim",
            "model": "imx219 (simulated)",
            "sensor_modes": [{"format": f"{fmt}_CSI2P", "unpacked": fmt, "bit_depth": BIT_DEPTH,
                              "size": [width, height], "fps": fps,
                              "exposure_limits": [round(self.min_exposure_us, 3), 11_766_829]}
                             for width, height, fps in ((cam.width, cam.height, round(1e6 / FRAME_DURATION_US, 2)),
                                                        (cam.width // 2, cam.height // 2, BINNED_FPS))],
            "controls": {"ExposureTime": [int(self.min_exposure_us), 11_766_829, None],
                         "AnalogueGain": [1.0, 10.666667, None]},
            "raw_format": {"format": fmt, "size": [cam.width, cam.height], "stride": cam.width * 2,
                           "bayer_order": self.sensor.pattern, "bit_depth": BIT_DEPTH},
            "exposure_us": round(self.exposure_us, 3),
            "analogue_gain": self.analogue_gain,
            "row_time_us": cam.row_time_us,
            "position_m": self.position_m,
        }

    def stand_at(self, point: str) -> None:
        """Carry the simulated rig to floor point `point`: its camera `height_m` above it."""
        if self.points is None:
            return
        where = self.points.get(str(point))
        if where is None:
            raise CameraError(f"the simulated rig cannot stand at floor point {point}: it is not in the "
                              f"points table ([sim] points: {', '.join(self.points)})")
        with self._lock:
            self.position_m = [float(where[0]), float(where[1]), float(where[2]) + self.height_m]

    def capture(self) -> RawFrame:
        return self._take(with_dng=True)

    def _take(self, with_dng: bool, simulator=None, pose: tuple | None = None) -> RawFrame:
        """One rendered frame at the rig's current angle (or `pose`, an (angle, position) pair),
        by this camera's simulator or `simulator` (a stream's mode); its DNG only for a still
        capture (a video stream hands over buffers, and encoding a DNG per frame would cost
        every frame)."""
        simulator = simulator or self.simulator
        with self._lock:
            if self._closed:
                raise CameraError("the simulated camera is closed")
            angle, position = pose if pose is not None else (float(self._angle()), self.position_m)
            rig_pose = Pose.upward(list(position), angle)
            seed = self.seed * 1_000_003 + self._count
            self._count += 1
        started_ns = sensor_clock_ns()
        if self.board is not None:
            return self._board_frame(seed, started_ns, with_dng)
        frame = simulator.render(rig_pose, seed=seed)
        sim_meta = frame.metadata
        red_gain, blue_gain = (float(g) for g in sim_meta["ColourGains"])
        colour_gains = (red_gain, blue_gain)
        black = self.sensor.black_level
        metadata = {
            "SensorTimestamp": started_ns + int(self.exposure_us * 1000),
            "ExposureTime": int(self.exposure_us),          # whole µs, truncated like libcamera
            "ExposureTimeExact": self.exposure_us,
            "AnalogueGain": self.analogue_gain,
            "DigitalGain": 1.0,
            "ColourGains": colour_gains,
            "SensorBlackLevels": [black << (16 - BIT_DEPTH)] * 4,
            "FrameDuration": FRAME_DURATION_US,
            "RowTime": simulator.camera.row_time_us,
            "SimServoAngle": angle,
            "SimPose": rig_pose.to_json(),
            "SimLeds": [led.to_json() for led in frame.leds],
        }
        dng = dng_bytes(frame.bayer, self.sensor.pattern, black, self.sensor.white_level, colour_gains) \
            if with_dng else None
        return RawFrame(frame.bayer, self.sensor.pattern, black, self.sensor.white_level, metadata, dng)

    def stream(self, *, binning: int = 1, fps: float = 30.0):
        """Frames on a sensor clock at `fps`, as the picamera2 backend streams: frame n's exposure
        starts at t0 + n / fps whatever the consumer does; each call gets the newest frame whose
        exposure has begun (the ones in between are missed, and SensorTimestamp says so). The
        image is the `binning` x `binning` binned mode (the full sensor's row time, as the
        IMX219's binned modes keep it), or the simulated sensor's size where `[sim] binning` is
        coarser. No DNG per frame.

        Rendering a frame takes far longer than a frame period, so while the rig stands still the
        stream plays a loop of LOOP_FRAMES frames rendered at its pose (each with its own noise
        and blink phases), each stamped with its own sensor time: the stream runs at `fps`. When
        the servo's measured angle or the rig's floor point changes, the loop is rendered anew
        (the frames the sensor took meanwhile are missed, as a slow reader's would be)."""
        if fps <= 0:
            raise CameraError(f"frame rate {fps:g}: give a positive rate")
        simulator = self._stream_simulator(binning)
        period_ns = round(1e9 / fps)
        t0 = sensor_clock_ns()
        last, loop = -1, None
        while not self._closed:
            pose = self._pose_now()
            if loop is None or loop[0] != pose:
                loop = (pose, self._render_loop(simulator, pose))
            n = max(last + 1, (sensor_clock_ns() - t0) // period_ns)
            start_ns = t0 + n * period_ns
            wait_s = (start_ns - sensor_clock_ns()) * 1e-9
            if wait_s > 0:
                time.sleep(wait_s)
            last = n
            frame = loop[1][n % len(loop[1])]
            metadata = {**frame.metadata, "SensorTimestamp": start_ns + int(self.exposure_us * 1000),
                        "FrameDuration": int(round(period_ns / 1000))}
            yield RawFrame(frame.bayer, frame.pattern, frame.black_level, frame.white_level, metadata, None)

    def _stream_simulator(self, binning: int):
        """The simulator of the `binning` mode: the full sensor's size over the binning (or this
        camera's, when that is smaller), its row time the sensor's."""
        from rig.sim.render import Simulator

        if binning < 1:
            raise CameraError(f"binning {binning}: give 1 or more")
        full = self._sensor_camera
        width, height = round(full.width / binning), round(full.height / binning)
        if width >= self.camera.width:
            return self.simulator
        mode = full.scaled_to(width, height).with_timing(row_time_us=full.row_time_us, exposure_us=self.exposure_us)
        return Simulator(self.simulator.room, mode, self.sensor, self.scene)

    def _pose_now(self) -> tuple:
        with self._lock:
            return (round(float(self._angle()), 3), tuple(self.position_m))

    def _render_loop(self, simulator, pose: tuple) -> list[RawFrame]:
        log.info("simulated camera: rendering %d frames of %dx%d to stream while the rig stands still",
                 LOOP_FRAMES, simulator.camera.width, simulator.camera.height)
        return [self._take(with_dng=False, simulator=simulator, pose=pose) for _ in range(LOOP_FRAMES)]

    def _board_frame(self, seed: int, started_ns: int, with_dng: bool = True) -> RawFrame:
        """The checkerboard held somewhere new for each view, as a person calibrating moves it
        (a pose that keeps the whole board in frame, tilted up to 40°)."""
        from rig.sim.checkerboard import random_board_poses, render_board

        rvec, tvec = random_board_poses(self.camera, self.board, 1, seed=seed)[0]
        view = render_board(self.camera, self.board, rvec, tvec, sensor=self.sensor, seed=seed)
        black = self.sensor.black_level
        metadata = {"SensorTimestamp": started_ns + int(self.exposure_us * 1000), "ExposureTime": int(self.exposure_us),
                    "ExposureTimeExact": self.exposure_us, "AnalogueGain": self.analogue_gain, "DigitalGain": 1.0,
                    "ColourGains": (1.0, 1.0), "SensorBlackLevels": [black << (16 - BIT_DEPTH)] * 4,
                    "FrameDuration": FRAME_DURATION_US, "RowTime": self.camera.row_time_us,
                    "SimBoard": {"board": str(self.board), "rvec": view.rvec.tolist(), "tvec": view.tvec.tolist()}}
        dng = dng_bytes(view.bayer, self.sensor.pattern, black, self.sensor.white_level, (1.0, 1.0)) \
            if with_dng else None
        return RawFrame(view.bayer, self.sensor.pattern, black, self.sensor.white_level, metadata, dng)

    def close(self) -> None:
        self._closed = True


def _angle_source(servo) -> Callable[[], float]:
    """The measured servo angle, from a Servo, a callable, or a fixed 0° where there is no servo."""
    if servo is None:
        return lambda: 0.0
    if isinstance(servo, Servo):
        return lambda: servo.status().angle_deg
    if callable(servo):
        return servo
    raise TypeError(f"servo must be a Servo or a callable returning degrees, not {type(servo).__name__}")


def _with_gain(scene, gain: float):
    """Analogue gain multiplies the signal (and so the shot noise's spread in DN)."""
    from dataclasses import replace
    return scene if gain == 1.0 else replace(scene, peak_level=scene.peak_level * gain,
                                             ambient_level=scene.ambient_level * gain)
