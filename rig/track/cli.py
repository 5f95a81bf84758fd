"""`vlp-rig track`: the live pose stream (rig.track).

    vlp-rig track --sim --socket /tmp/vlp.sock --record run.mcap     # a robot through the thesis room
    vlp-rig track --config rig.toml                                  # the rig's camera, video mode

Each frame's pose is a JSON line on stdout (frame, sensor_timestamp_ns, ok, position_m,
quaternion_xyzw, covariance, position_sigma_m, leds, latency_ms, dropped; with --sim its truth).
The poses also go to every subscriber of the control socket (`vlp-rig ctl subscribe`): the
config's [daemon] socket, or --socket; with --sim only where --socket is given. --record writes
an MCAP file (an optional extra) in chunks flushed every half second, so a killed recording
keeps its poses (`--recover FILE` reads them back). stdout has a bounded queue of its own: a
reader that stalls loses the oldest lines (`stdout_lost`), never the stream. SIGTERM and Ctrl-C
end the stream as `ctl stop` does. A summary goes to stderr at the end. The locator honours the
config's [positioning] (mounting tilt, fix-uncertainty limit, sigma keys, LED-ID classifier)
through rig.wiring.
"""

from __future__ import annotations

import json
import logging
import signal
import sys
import threading
import time
from contextlib import contextmanager

from rig import config as rigconfig
from rig.errors import ConfigError
from rig.progress import Progress
from rig.text import count

log = logging.getLogger("rig.track")


def register(sub) -> None:
    p = sub.add_parser("track", help="a live pose stream (JSON lines, control socket, MCAP)",
                       description="Locate every frame of the camera's stream with the constant-velocity filter.")
    p.add_argument("--config", help="rig.toml")
    p.add_argument("--room", help="room TOML (default: the config's)")
    p.add_argument("--camera", help="camera YAML (default: the config's)")
    p.add_argument("--sim", action="store_true", help="a simulated robot driving through the room, with truth")
    p.add_argument("--speed", type=float, default=0.5, help="--sim: robot speed, m/s (default 0.5)")
    p.add_argument("--duration", type=float,
                   help="seconds of stream (--sim: default 2; the camera: until stopped)")
    p.add_argument("--fps", type=float, default=30.0, help="frame rate of the stream (default 30)")
    p.add_argument("--binning", type=int, default=2, help="sensor mode binning (default 2: 1640x1232 on the IMX219)")
    p.add_argument("--row-time-us", type=float, help="the mode's row time when it differs from the camera file's")
    p.add_argument("--socket", help="serve subscribers on this control socket (default: [daemon] socket; --sim: none)")
    p.add_argument("--record", metavar="OUT.mcap", help="record the poses to an MCAP file")
    p.add_argument("--recover", metavar="FILE.mcap",
                   help="read back what a killed recording holds and write it to a finished MCAP "
                        "(--record OUT, default FILE.recovered.mcap); nothing is tracked")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=run_track)


def run_track(args) -> int:
    from rig.service.poses import PoseHub
    from rig.service.runtime import serving_socket
    from rig.service.server import CtlServer
    from rig.track.outlet import QueuedLines
    from rig.track.sources import binned_mode
    from rig.track.stream import Tracker
    from rig.wiring import stream_locator

    if args.recover:
        return _recover(args.recover, args.record)
    cfg = rigconfig.load(args.config)
    room, camera = rigconfig.resolve_room_and_camera(cfg, args.room, args.camera, None)
    if args.binning < 1:
        raise ConfigError(f"--binning {args.binning}: give 1 or more")
    if args.fps <= 0:
        raise ConfigError(f"--fps {args.fps:g}: give a positive frame rate")
    stream_camera = binned_mode(camera, args.binning, args.row_time_us)
    fps = args.fps
    recorder = _recorder(args.record)
    hub = PoseHub()
    stdout = QueuedLines(sys.stdout)
    sinks: list = [stdout, hub.publish] + ([recorder] if recorder else [])
    tracker = Tracker(stream_locator(cfg, room, stream_camera), sinks, frame_period_s=1 / fps)
    socket_path = args.socket or (None if args.sim else serving_socket(cfg.daemon.socket))
    server = None
    try:
        if socket_path:                      # first, so subscribers can be there for the first pose
            server = CtlServer(socket_path, _handler(tracker, hub, stdout, recorder), cfg.daemon.socket_group,
                               hub=hub)
            server.start()
        with _stopping_on_signals(tracker):
            frames = _sim_frames(args, room, stream_camera, tracker) if args.sim else \
                _camera_frames(cfg, tracker, room, camera, args)
            stats = tracker.run(frames)
    finally:
        if server is not None:
            server.close()
        if recorder is not None:
            recorder.close()
        stdout.close()
    print("track: " + json.dumps({**stats.to_json(), **_outlets(stdout, recorder)}), file=sys.stderr)
    return 0


@contextmanager
def _stopping_on_signals(tracker):
    """SIGTERM (systemctl stop, kill) and SIGINT (Ctrl-C) end the stream as `ctl stop` does: the
    frame in hand is finished, the record closed and the summary printed. Only the main thread
    can take signals; elsewhere (a test running track in a thread) nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.signal(sig, lambda *_: tracker.stop()) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _outlets(stdout, recorder) -> dict:
    """What the summary and `ctl status` say about stdout and the record."""
    doc = {"stdout_lost": stdout.lost}
    if recorder is not None:
        doc["recorded"] = recorder.written
        if recorder.error:
            doc["record_error"] = recorder.error
    return doc


def _recover(path: str, out: str | None) -> int:
    """`track --recover FILE`: every whole message of a recording a killed track left, to a
    finished MCAP (--record OUT, default FILE.recovered.mcap)."""
    from pathlib import Path

    from rig.track.record import POSE_TOPIC, TRUTH_TOPIC, read_recording, recover

    source = Path(path)
    if read_recording(source).finished:
        print(f"{source}: a finished recording; nothing to recover", file=sys.stderr)
        return 0
    target = Path(out) if out else source.with_name(source.stem + ".recovered.mcap")
    recording = recover(source, target)
    print(f"{source}: {recording.count(POSE_TOPIC)} poses and {recording.count(TRUTH_TOPIC)} truths over "
          f"{recording.span_s():.2f} s read ({recording.problem}); written to {target}", file=sys.stderr)
    return 0


def _recorder(path):
    if not path:
        return None
    from rig.track.record import McapRecorder
    return McapRecorder(path)


def _handler(tracker, hub, stdout, recorder):
    """Control requests while tracking: status (the stream's counts), stop; start is a session's."""
    def handle(request: dict) -> dict:
        status = {"state": "tracking", **tracker.stats.to_json(), **_outlets(stdout, recorder),
                  "subscribers": hub.subscribers}
        if request.get("cmd") == "stop":
            tracker.stop()
            return {"ok": True, "status": {**status, "state": "stopping"}}
        if request.get("cmd") == "start":
            return {"ok": False, "error": "vlp-rig track is running; capture sessions need `vlp-rig run`",
                    "status": status}
        return {"ok": True, "status": status}
    return handle


def _sim_frames(args, room, stream_camera, tracker):
    from rig.sim.trajectory import thesis_loop
    from rig.track.sources import SimTrajectory

    args.duration = 2.0 if args.duration is None else args.duration
    if args.speed <= 0 or args.duration <= 0 or args.fps <= 0:
        raise ConfigError("--speed, --duration and --fps must be positive")
    frames = max(1, round(args.duration * args.fps))
    print(f"track: rendering {count(frames, 'simulated frame')} ({stream_camera.width}x{stream_camera.height}) "
          f"first, then streaming them at {args.fps:g} fps: {_sim_memory(frames, stream_camera)}", file=sys.stderr)
    with Progress(frames, "track: rendering") as bar:
        sim = SimTrajectory(room, stream_camera, thesis_loop(args.speed), fps=args.fps, duration_s=args.duration,
                            seed=args.seed, progress=bar.update, stop=tracker.stopped)
    return sim.frames(stop=tracker.stopped)


def _sim_memory(frames: int, camera) -> str:
    """The rendered frames are held in memory until streamed: say how much, refuse beyond what is free."""
    from rig import costs
    from rig.track.sources import frame_bytes

    need = frames * frame_bytes(camera)
    return costs.memory_cost(need, f"--duration and --fps: {count(frames, 'frame')} of "
                                   f"{camera.width}x{camera.height}", "a shorter --duration, a lower --fps or --binning 4")


def _camera_frames(cfg, tracker, room, camera_model, args):
    """The rig camera's video stream in the `--binning` mode at `--fps`; the locator's camera is
    the mode the stream delivers, its row time the camera file's (a binned IMX219 row takes a
    full line time, rig.track.sources) or --row-time-us."""
    from rig.track.sources import binned_mode, camera_frames
    from rig.wiring import open_camera, stream_locator

    if args.duration is not None and args.duration <= 0:
        raise ConfigError(f"--duration {args.duration:g}: give a positive number of seconds")
    camera = open_camera(cfg)
    end = None if args.duration is None else time.monotonic() + args.duration

    def stop() -> bool:
        return tracker.stopped() or (end is not None and time.monotonic() > end)

    def frames():
        try:
            for n, frame in enumerate(camera_frames(camera, stop=stop, binning=args.binning, fps=args.fps)):
                if n == 0:             # the mode delivered decides the locator's camera
                    binning = max(1, round(camera_model.width / frame.bayer.shape[1]))
                    tracker.locator = stream_locator(cfg, room, binned_mode(camera_model, binning, args.row_time_us))
                yield frame
        finally:
            camera.close()
    return frames()
