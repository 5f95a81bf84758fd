"""The tracking loop: a one-frame slot between the camera and the locator (newest wins, the
overwritten frames counted), the stream filter, and one pose message per located frame.

    tracker = Tracker(locator, sinks=[print_line])
    stats = tracker.run(source.frames())       # blocks until the source ends or stop()

The source runs in its own thread and puts each frame in the slot as it arrives; the loop (a
thread of its own, so that a stop never waits on a slow frame) takes the newest one, locates it (rig.vision.tracking's StreamLocator: the fast path from the pose the
last fixes predict, the full pipeline where that cannot vouch for the frame), filters it and
hands the message to every sink. Latency is from the frame's sensor timestamp
(CLOCK_BOOTTIME, libcamera's clock for SensorTimestamp: rig.model.clock) to the moment the message is handed
to the sinks.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable

import numpy as np

from rig.model.clock import sensor_clock_ns
from rig.vision.kalman import ConstantVelocityFilter
from rig.vision.locator import apply_filter
from rig.vision.tracking import StreamLocator

Sink = Callable[[dict], None]
FEEDER_JOIN_S = 0.25          # a stop (ctl stop, SIGTERM) returns within a second whatever the camera
STOP_GRACE_S = 0.25           # and whatever the locator does: the frame in hand gets this long


@dataclass
class StreamFrame:
    """One frame of a stream: the raw mosaic and when the sensor took it."""
    index: int
    bayer: np.ndarray
    pattern: str
    black_level: float
    sensor_ns: int                 # CLOCK_BOOTTIME ns (rig.model.clock)
    truth: dict | None = None      # the simulator's pose of the frame, where known
    missed: int = 0                # frames the camera took before this one that never arrived


class LatestFrame:
    """A slot holding only the newest frame: put() replaces an untaken frame (counted in
    `dropped`), take() waits for one. Memory stays one frame however slow the taker is."""

    def __init__(self):
        self._cond = threading.Condition()
        self._frame: StreamFrame | None = None
        self._closed = False
        self.dropped = 0
        self.received = 0

    def put(self, frame: StreamFrame) -> None:
        with self._cond:
            if self._frame is not None:
                self.dropped += 1
            self._frame = frame
            self.received += 1
            self._cond.notify()

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def take(self) -> StreamFrame | None:
        """The newest frame, or None once closed and empty."""
        with self._cond:
            while self._frame is None and not self._closed:
                self._cond.wait()
            frame, self._frame = self._frame, None
            return frame


@dataclass
class TrackStats:
    received: int = 0
    located: int = 0
    fixes: int = 0
    dropped: int = 0               # frames replaced in the slot before the locator took them
    camera_dropped: int = 0        # frames the sensor took that the stream never delivered
    late: int = 0                  # poses out more than one frame period after their frame
    first_ns: int = 0
    last_ns: int = 0
    latencies_ms: list = field(default_factory=list)
    locate_ms: list = field(default_factory=list)
    fast: int = 0                  # frames located by the tracking fast path (rig.vision.tracking)
    full: int = 0                  # frames the full pipeline located

    @property
    def rate_hz(self) -> float | None:
        """Located frames per second between the first and the last; None below two frames."""
        span = (self.last_ns - self.first_ns) * 1e-9
        return (self.located - 1) / span if self.located > 1 and span > 0 else None

    def to_json(self) -> dict:
        """The counts and rates as JSON values: a figure there is nothing to measure by is null,
        never NaN (which is not JSON)."""
        lat = np.asarray(self.latencies_ms, dtype=float)
        return {"received": self.received, "located": self.located, "fixes": self.fixes,
                "dropped": self.dropped, "camera_dropped": self.camera_dropped, "late": self.late,
                "fast_path": self.fast, "full_path": self.full, "rate_hz": _rounded(self.rate_hz),
                "latency_ms_p50": _rounded(np.median(lat) if lat.size else None),
                "latency_ms_p95": _rounded(np.percentile(lat, 95) if lat.size else None)}


def _rounded(value) -> float | None:
    return None if value is None else round(float(value), 2)


class Tracker:
    """Locates a stream of frames with the constant-velocity filter and publishes each pose."""

    def __init__(self, locator, sinks: Iterable[Sink] = (), *, frame_period_s: float = 1 / 30,
                 stream_filter: ConstantVelocityFilter | None = None):
        self.locator = locator                  # a Locator without its own filter
        self.sinks = list(sinks)
        self.frame_period_s = frame_period_s
        self.filter = stream_filter if stream_filter is not None else ConstantVelocityFilter()
        self.slot = LatestFrame()
        self.stats = TrackStats()
        self._stop = threading.Event()
        self._dispatch = threading.Lock()       # held while a message goes to the sinks
        self._sealed = False                    # run() has returned: no sink gets another message
        self._error: BaseException | None = None

    @property
    def locator(self):
        return self.stream.locator

    @locator.setter
    def locator(self, locator) -> None:
        """A new locator (the camera's mode decides it at the first frame) starts a new track."""
        self.stream = StreamLocator(locator)

    def stop(self) -> None:
        self._stop.set()
        self.slot.close()

    def stopped(self) -> bool:
        return self._stop.is_set()

    def run(self, frames: Iterable[StreamFrame]) -> TrackStats:
        """Locate the frames until the source ends or stop(). A stop returns within about
        STOP_GRACE_S + FEEDER_JOIN_S: a frame still being located then is given up (no sink
        gets it), and a camera mid-frame finishes, and closes, on its own."""
        feeder = threading.Thread(target=self._feed, args=(frames,), name="track-frames", daemon=True)
        worker = threading.Thread(target=self._locate_all, name="track-locate", daemon=True)
        feeder.start()
        worker.start()
        while worker.is_alive() and not self._stop.is_set():
            worker.join(0.1)                     # short waits: the main thread takes its signals
        worker.join(STOP_GRACE_S)
        with self._dispatch:
            self._sealed = True
        feeder.join(timeout=FEEDER_JOIN_S)
        self._count_frames()
        if self._error is not None:
            raise self._error
        return self.stats

    def _locate_all(self) -> None:
        try:
            while (frame := self.slot.take()) is not None:
                message = self.locate(frame)
                with self._dispatch:
                    if self._sealed:
                        return
                    for sink in self.sinks:
                        sink(message)
        except BaseException as exc:            # noqa: BLE001 - raised again by run(), in its thread
            self._error = exc

    def _count_frames(self) -> None:
        self.stats.received, self.stats.dropped = self.slot.received, self.slot.dropped

    def _feed(self, frames: Iterable[StreamFrame]) -> None:
        try:
            for frame in frames:
                if self._stop.is_set():
                    break
                self.stats.camera_dropped += frame.missed
                self.slot.put(frame)
        finally:
            self.slot.close()

    def locate(self, frame: StreamFrame) -> dict:
        """One frame -> its pose message (design: sensor timestamp, pose, covariance, latency)."""
        started = time.perf_counter()
        result = self.stream.locate_bayer(frame.bayer, frame.pattern, frame.black_level, frame.sensor_ns * 1e-9)
        fix = result.position_m if result.ok else None
        apply_filter(self.filter, result, frame.sensor_ns * 1e-9)
        self.stats.locate_ms.append((time.perf_counter() - started) * 1e3)
        message = pose_message(frame, result, fix, self.filter)
        now = sensor_clock_ns()
        latency_ms = (now - frame.sensor_ns) * 1e-6
        message["latency_ms"] = round(latency_ms, 2)
        message["dropped"] = self.slot.dropped
        self._count_frames()                    # live, for the control socket's status
        st = self.stats
        st.located += 1
        st.fixes += bool(result.ok)
        st.fast += bool(result.tracked)
        st.full += not result.tracked
        st.late += latency_ms > 1e3 * self.frame_period_s
        st.latencies_ms.append(latency_ms)
        st.first_ns = st.first_ns or now
        st.last_ns = now
        return message


def pose_message(frame: StreamFrame, result, fix_position, stream_filter: ConstantVelocityFilter) -> dict:
    """The JSON line of one frame: the filtered pose, the fix it came from, and what it rests on."""
    doc: dict[str, Any] = {"frame": frame.index, "sensor_timestamp_ns": int(frame.sensor_ns), "ok": bool(result.ok)}
    if result.ok:
        doc["position_m"] = [round(float(v), 4) for v in result.position_m]
        doc["quaternion_xyzw"] = [round(float(v), 6) for v in camera_quaternion(result.rotation)]
        doc["fix_position_m"] = [round(float(v), 4) for v in fix_position]
        cov = filtered_covariance(result, stream_filter)
        if cov is not None:
            doc["covariance"] = [[float(f"{v:.4g}") for v in row] for row in cov]
            doc["position_sigma_m"] = round(float(np.sqrt(np.trace(cov[:3, :3]))), 5)
    else:
        doc["reason"] = result.reason
    doc["leds"] = [led.id for led in result.leds]
    if frame.truth is not None:
        doc["truth"] = frame.truth
    return doc


def camera_quaternion(rotation_room_to_camera: np.ndarray) -> np.ndarray:
    """The camera's orientation in the room as a unit quaternion (x, y, z, w), as ROS and
    Foxglove poses carry it: the rotation taking camera axes to room axes."""
    from scipy.spatial.transform import Rotation
    return Rotation.from_matrix(np.asarray(rotation_room_to_camera).T).as_quat()


def filtered_covariance(result, stream_filter: ConstantVelocityFilter) -> np.ndarray | None:
    """The fix's 6x6 covariance (position, rotation) with the position block the filter's."""
    cov = getattr(result, "covariance", None)
    if cov is None:
        return None
    cov = np.array(cov, dtype=np.float64)
    if stream_filter.cov is not None:
        cov[:3, :3] = stream_filter.cov[:3, :3]
        cov[:3, 3:] = cov[3:, :3] = 0.0
    return cov
