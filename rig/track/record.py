"""Recording a pose stream to MCAP with ROS 2's standard pose messages, which Foxglove and the
ROS 2 tools (rosbag2's mcap storage) open without vlp-rig:

    /vlp/pose    geometry_msgs/msg/PoseWithCovarianceStamped (CDR), frame_id "room": every fix,
                 its 6x6 covariance in ROS order (x, y, z, rotation about X, Y, Z), row-major
    /vlp/truth   geometry_msgs/msg/PoseStamped, the simulator's pose of the frame (--sim only)

Message times are the frames' sensor timestamps. An optional extra: pip install 'vlp-rig[record]'.

A recording survives the process that writes it. The poses go out in small chunks: the chunk in
progress is finished and handed to the kernel every FLUSH_EVERY_S seconds (a timer thread, so
also when poses come seldom) or every FLUSH_EVERY messages, so a `kill -9` (or a crash) loses
at most the last half second. Such a file has no
summary or footer, which seeking readers (Foxglove, `make_reader`) want; `read_recording` reads
it with the mcap library's non-seeking reader up to its last whole chunk, and `recover` writes
what it holds to a finished file (`vlp-rig track --recover FILE`). A write that fails (a full
disk, a file system gone read-only) stops the recording with one line: the stream goes on, and
the file keeps what was written before.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

from rig.errors import ConfigError

log = logging.getLogger("rig.track")

FRAME_ID = "room"
POSE_TOPIC, TRUTH_TOPIC = "/vlp/pose", "/vlp/truth"
FLUSH_EVERY_S = 0.5            # a kill loses at most this much of the stream (and the chunk's messages)
FLUSH_EVERY = 64               # messages; at high rates the chunks stay small
_SEP = "=" * 80 + "\n"
_DEPENDENCIES = {
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec\n",
    "geometry_msgs/PoseWithCovariance": "Pose pose\nfloat64[36] covariance\n",
    "geometry_msgs/Pose": "Point position\nQuaternion orientation\n",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
}


def _msgdef(top: str, deps: list[str]) -> str:
    """A message definition as rosbag2 stores it: the message, then each dependency after a rule."""
    return top + "".join(f"{_SEP}MSG: {name}\n{_DEPENDENCIES[name]}" for name in deps)


POSE_WITH_COVARIANCE_STAMPED = _msgdef(
    "std_msgs/Header header\ngeometry_msgs/PoseWithCovariance pose\n",
    ["std_msgs/Header", "builtin_interfaces/Time", "geometry_msgs/PoseWithCovariance",
     "geometry_msgs/Pose", "geometry_msgs/Point", "geometry_msgs/Quaternion"])
POSE_MSG, TRUTH_MSG = "geometry_msgs/msg/PoseWithCovarianceStamped", "geometry_msgs/msg/PoseStamped"
POSE_STAMPED = _msgdef(
    "std_msgs/Header header\ngeometry_msgs/Pose pose\n",
    ["std_msgs/Header", "builtin_interfaces/Time", "geometry_msgs/Pose", "geometry_msgs/Point",
     "geometry_msgs/Quaternion"])


class McapRecorder:
    """A sink of pose messages (rig.track.stream.pose_message) that writes them to `path`."""

    def __init__(self, path: str | Path, *, flush_every_s: float = FLUSH_EVERY_S, flush_every: int = FLUSH_EVERY):
        writer_class, compression, self._encoders = _mcap_writer()
        self.path = Path(path)
        try:
            self._file = open(self.path, "wb")
        except OSError as exc:
            raise ConfigError(f"--record {path}: {exc.strerror or exc}") from None
        self.flush_every_s, self.flush_every = flush_every_s, flush_every
        self.written = 0                   # poses handed to the writer
        self.error: str | None = None      # why the recording stopped early
        self._pending, self._flushed_at = 0, time.monotonic()
        self._writer = writer_class(self._file, compression=compression)
        self._channels = {}
        try:
            self._writer.start(profile="ros2", library="vlp-rig")
            for topic, name, text in ((POSE_TOPIC, POSE_MSG, POSE_WITH_COVARIANCE_STAMPED),
                                      (TRUTH_TOPIC, TRUTH_MSG, POSE_STAMPED)):
                schema = self._writer.register_schema(name, "ros2msg", text.encode())
                self._channels[topic] = self._writer.register_channel(topic, "cdr", schema)
            self._flush()                  # the header is on disk before the first pose
        except OSError as exc:                # a full disk before the first pose: nothing lost yet
            _close_quietly(self._file)
            raise ConfigError(f"--record {path}: {exc.strerror or exc}") from None
        self._lock = threading.Lock()       # the stream's thread writes, a timer flushes
        self._closing = threading.Event()
        threading.Thread(target=self._flush_on_time, name="record-flush", daemon=True).start()

    def __call__(self, message: dict) -> None:
        with self._lock:
            if self.error is not None or self._file.closed:
                return
            try:
                self._write(message)
                if self._pending >= self.flush_every:
                    self._flush()
            except OSError as exc:
                self._stop(exc)

    def _flush_on_time(self) -> None:
        """Every flush_every_s, the chunk in progress goes out, however seldom poses come (a
        locator that stalls must not hold the last ones back)."""
        while not self._closing.wait(self.flush_every_s):
            with self._lock:
                if self.error is not None or self._file.closed:
                    return
                if self._pending:
                    try:
                        self._flush()
                    except OSError as exc:
                        self._stop(exc)

    def _write(self, message: dict) -> None:
        stamp = int(message["sensor_timestamp_ns"])
        header = {"stamp": {"sec": stamp // 1_000_000_000, "nanosec": stamp % 1_000_000_000}, "frame_id": FRAME_ID}
        if message.get("ok"):
            cov = np.asarray(message.get("covariance", np.zeros((6, 6))), np.float64).reshape(36)
            self._add(POSE_TOPIC, POSE_MSG, stamp, int(message["frame"]),
                      {"header": header, "pose": {"pose": _pose(message["position_m"], message["quaternion_xyzw"]),
                                                  "covariance": [float(v) for v in cov]}})
            self.written += 1
        truth = message.get("truth")
        if truth is not None:
            self._add(TRUTH_TOPIC, TRUTH_MSG, stamp, int(message["frame"]),
                      {"header": header, "pose": _pose(truth["position_m"], truth["quaternion_xyzw"])})

    def _add(self, topic: str, msg_name: str, stamp: int, sequence: int, body: dict) -> None:
        self._writer.add_message(self._channels[topic], log_time=stamp, publish_time=stamp, sequence=sequence,
                                 data=self._encoders[msg_name](body))
        self._pending += 1

    def _flush(self) -> None:
        """The chunk in progress finished and written through to the kernel (not fsynced: a
        killed process loses nothing the kernel has; a power cut is another matter)."""
        self._writer.flush()
        self._pending, self._flushed_at = 0, time.monotonic()

    def _stop(self, exc: OSError) -> None:
        self.error = f"{exc.strerror or exc}"
        log.error("--record %s: %s; recording stopped after %d poses (the file keeps what was written "
                  "before; `vlp-rig track --recover %s` reads it); the stream goes on",
                  self.path, self.error, self.written, self.path)

    def close(self) -> None:
        self._closing.set()
        with self._lock:
            if self._file.closed:
                return
            try:
                if self.error is None:
                    self._writer.finish()
                self._file.close()
            except OSError as exc:
                if self.error is None:
                    self._stop(exc)
                _close_quietly(self._file)


def _mcap_writer():
    """mcap's Writer (whose flush() finishes a chunk), its compression, and mcap_ros2's CDR
    encoders of the two messages."""
    try:
        from mcap.writer import CompressionType, Writer
        from mcap_ros2._dynamic import serialize_dynamic     # what mcap_ros2's own Writer encodes with
    except ImportError:
        raise ConfigError("--record needs the MCAP writer: pip install 'vlp-rig[record]'") from None
    try:
        import zstandard  # noqa: F401
        compression = CompressionType.ZSTD
    except ImportError:
        compression = CompressionType.NONE
    encoders = {POSE_MSG: serialize_dynamic(POSE_MSG, POSE_WITH_COVARIANCE_STAMPED)[POSE_MSG],
                TRUTH_MSG: serialize_dynamic(TRUTH_MSG, POSE_STAMPED)[TRUTH_MSG]}
    return Writer, compression, encoders


def _close_quietly(file) -> None:
    """Close a file whose buffer cannot be written: what is on disk stays as it is."""
    try:
        file.close()
    except OSError:
        pass


def _pose(position, quaternion_xyzw) -> dict:
    x, y, z = (float(v) for v in position)
    qx, qy, qz, qw = (float(v) for v in quaternion_xyzw)
    return {"position": {"x": x, "y": y, "z": z}, "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}}


# --- reading back ----------------------------------------------------------------------------

class Recording(NamedTuple):
    """What an MCAP file holds, read front to back: every whole message, in file order."""
    messages: list            # (schema, channel, message) of mcap.records
    finished: bool            # it ends with its summary and footer (the writer closed it)
    problem: str = ""         # where an unfinished file stops, in words

    def count(self, topic: str) -> int:
        return sum(channel.topic == topic for _, channel, _ in self.messages)

    def span_s(self) -> float:
        times = [m.log_time for _, _, m in self.messages]
        return (max(times) - min(times)) * 1e-9 if times else 0.0


def read_recording(path: str | Path) -> Recording:
    """Every whole message of an MCAP file, finished or not: mcap's non-seeking reader goes
    chunk by chunk from the start and needs no footer; where a killed writer's file stops
    (a torn chunk, or the chunk it never wrote), the messages before it are kept."""
    import struct

    from mcap.exceptions import EndOfFile, InvalidMagic, McapError
    from mcap.reader import NonSeekingReader

    messages = []
    try:
        stream = open(path, "rb")
    except OSError as exc:
        raise ConfigError(f"{path}: {exc.strerror or exc}") from None
    with stream:
        reader = NonSeekingReader(stream, validate_crcs=True, record_size_limit=1 << 28)
        try:
            for item in reader.iter_messages(log_time_order=False):
                messages.append(item)
        except InvalidMagic:
            raise ConfigError(f"{path}: not an MCAP file") from None
        except (EndOfFile, struct.error):
            if not messages and stream.tell() <= 8:
                raise ConfigError(f"{path}: empty; nothing was recorded") from None
            return Recording(messages, False, f"it ends inside a record at byte {stream.tell()}, unfinished")
        except (McapError, ValueError) as exc:     # a damaged chunk: a CRC, a record longer than the file
            return Recording(messages, False, f"damaged at byte {stream.tell()}: {exc}")
    return Recording(messages, True)


def recover(path: str | Path, out: str | Path) -> Recording:
    """Write every whole message of the recording at `path` (read_recording) to a finished MCAP
    file at `out`, which seeking readers open; the schemas and channels are the recording's."""
    from mcap.writer import Writer

    recording = read_recording(path)
    if Path(out).resolve() == Path(path).resolve():
        raise ConfigError(f"{out}: the recovered file must not replace the recording it is read from")
    writer_class, compression, _ = _mcap_writer()
    try:
        with open(out, "wb") as stream:
            writer: Writer = writer_class(stream, compression=compression)
            writer.start(profile="ros2", library="vlp-rig")
            schemas, channels = {}, {}
            for schema, channel, message in recording.messages:
                if channel.id not in channels:
                    if schema.id not in schemas:
                        schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
                    channels[channel.id] = writer.register_channel(channel.topic, channel.message_encoding,
                                                                   schemas[schema.id], channel.metadata)
                writer.add_message(channels[channel.id], log_time=message.log_time,
                                   publish_time=message.publish_time, sequence=message.sequence, data=message.data)
            writer.finish()
    except OSError as exc:
        raise ConfigError(f"{out}: {exc.strerror or exc}") from None
    return recording
