"""The capture session: one full servo turn at a floor point, image by image, losing nothing.

States: standby -> running -> done; `stop()` at any time finishes the current frame and returns
to standby; a full disk, a camera error or a servo fault ends in `error` with a reason a person
can read. Everything already written stays, and an unfinished session resumes where it stopped.

The *rig* thread moves the servo, waits for it to settle, checks the free disk and captures;
`save_workers` saver threads (one by default) each demosaic, optionally locate, and write a
frame's DNG, TIFF and sidecar, then append its manifest line, strictly in capture order. The
queue to the savers holds one frame, so saving overlaps the next moves and captures while
memory stays bounded (workers + 1 frames in hand). More savers help only where cores are idle:
rawpy's demosaic may already use several.

Servo mapping: image i (1..N) is taken at `lower_limit + (i - 1) * step`, N = floor(320 / step) + 1
(161 images for 2°), the few degrees past the upper limit clamped to it (see plan_angles).
"""

from __future__ import annotations

import errno
import logging
import math
import queue
import shutil
import threading
import time
from collections.abc import Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from rig import __version__
from rig.capture.files import build_sidecar, encode_frame, json_safe, write_frame
from rig.capture.layout import FolderInUse, FolderLock, SessionFolder, find_unfinished, frame_stem
from rig.capture.request import MAX_IMAGES, MIN_STEP_DEG, validate_request
from rig.capture.state import SessionState
from rig.devices.base import Camera, RawFrame, Servo, ServoFault, ServoTimeout
from rig.errors import DeviceError, RigError
from rig.health import BusyWorkers
from rig.model.points import SERVO_SPAN_DEG

log = logging.getLogger("rig.capture")

MAX_CLAMP_DEG = 2.0      # how far a full turn may overrun the servo's upper limit
CAPTURE_DEADLINE_S = 60.0   # one capture (after the move): past this the rig thread counts as stuck
SAVE_DEADLINE_S = 180.0     # one frame's demosaic, locate and writes: past this a saver is stuck


class SessionError(RigError):
    """A session cannot be started or resumed (one is running, nothing to resume, bad plan)."""


@dataclass(frozen=True)
class SessionUpdate:
    """What a screen or a log shows after each step of a session."""
    state: SessionState
    point: str
    iteration: int            # the last image written (0 before the first)
    done: int                 # images on disk for this session
    total: int
    last_file: str = ""
    reason: str = ""
    pose: dict | None = None  # {"ok", "position_m", "rpy_deg", ...} when positioning is on
    folder: str = ""


@dataclass(frozen=True)
class PendingSession:
    folder: Path
    point: str
    step_deg: float
    done: int
    total: int
    state: str                # as recorded: running (interrupted), stopped or error
    reason: str = ""


def plan_angles(step_deg: float, limits_deg: tuple[float, float]) -> "TurnPlan":
    """The servo angle of each image: from the lower limit, `step_deg` apart, over a 320° turn.

    A DRS-0101's factory limits span 318.8°, so the last angles of a full turn may lie up to
    MAX_CLAMP_DEG beyond the upper limit: they are taken at the limit (the sidecar records both
    the commanded and the measured angle). A servo with less travel than that is refused, and so
    is a plan of more than MAX_IMAGES images, before anything is allocated.
    """
    lower, upper = (float(v) for v in limits_deg)
    if not (math.isfinite(step_deg) and 0 < step_deg <= SERVO_SPAN_DEG):
        raise SessionError(f"a step of {step_deg}° cannot make a {SERVO_SPAN_DEG:g}° turn")
    count = int(SERVO_SPAN_DEG / step_deg + 1e-9) + 1     # not //: 320 // 0.1 is 3199.0
    if count > MAX_IMAGES:
        raise SessionError(f"a step of {step_deg:g}° is {count} images a turn; at most {MAX_IMAGES} "
                           f"(a step of at least {MIN_STEP_DEG:g}°)")
    plan = TurnPlan(lower, upper, float(step_deg), count)
    if lower + (count - 1) * step_deg - upper > MAX_CLAMP_DEG:
        raise SessionError(f"the servo travels {upper - lower:.1f}° ({lower:.1f}° to {upper:.1f}°), "
                           f"too little for a {SERVO_SPAN_DEG:g}° turn")
    return plan


@dataclass(frozen=True)
class TurnPlan(Sequence):
    """The angles of a turn, computed when asked for (image i at lower + i·step, clamped)."""
    lower_deg: float
    upper_deg: float
    step_deg: float
    images: int         # not `count`: that is Sequence's count(value)

    def __len__(self) -> int:
        return self.images

    def __getitem__(self, index):
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(self.images))]
        if index < 0:
            index += self.images
        if not 0 <= index < self.images:
            raise IndexError(index)
        angle = self.lower_deg + round(index * self.step_deg, 6)
        return round(min(angle, self.upper_deg), 4)


@dataclass
class _Shot:
    iteration: int
    commanded_deg: float
    measured_deg: float
    frame: RawFrame
    timings: dict = field(default_factory=dict)
    seq: int = 0                 # capture order within this run


class _InOrder:
    """Lets parallel savers record their frames in capture order, and collects their errors."""

    def __init__(self):
        self.errors: list[str] = []
        self._next = 0
        self._cond = threading.Condition()

    @contextmanager
    def turn(self, seq: int):
        with self._cond:
            self._cond.wait_for(lambda: self._next == seq)
            try:
                yield
            finally:
                self._next += 1
                self._cond.notify_all()


_END = object()


class SessionRunner:
    """Runs capture sessions under `data_dir`, one at a time; see the module docstring."""

    def __init__(self, data_dir: str | Path, camera: Camera, servo: Servo, *, settle_s: float = 0.2,
                 min_free_mb: float = 200.0, write_dng: bool = True, locator=None,
                 on_update: Callable[[SessionUpdate], None] | None = None,
                 move_timeout_s: float | None = None, save_workers: int = 1,
                 progress: BusyWorkers | None = None, capture_deadline_s: float = CAPTURE_DEADLINE_S,
                 save_deadline_s: float = SAVE_DEADLINE_S, holder: str = "vlp-rig",
                 place_rig: Callable[[str], None] | None = None):
        self.data_dir = Path(data_dir)
        self.place_rig = place_rig      # told each session's floor point (the simulated rig goes there)
        self.camera = camera
        self.servo = servo
        self.settle_s = float(settle_s)
        self.min_free_mb = float(min_free_mb)
        self.write_dng = bool(write_dng)
        self.locator = locator
        self.on_update = on_update
        self.move_timeout_s = move_timeout_s
        self.overlap_writes = True             # False: save each frame before moving on (to compare)
        self.save_workers = max(1, int(save_workers))
        self.timings: list[dict] = []          # per image: move, settle, capture, write seconds
        self.watch = progress if progress is not None else BusyWorkers()   # what the watchdog sees
        self.capture_deadline_s = float(capture_deadline_s)
        self.holder = holder                   # named in the session's lock file
        self._session_lock: FolderLock | None = None
        self.save_deadline_s = float(save_deadline_s)
        self._lock = threading.RLock()
        self._state = SessionState.STANDBY
        self._reason = ""
        self._folder: SessionFolder | None = None
        self._done: set[int] = set()
        self._last = SessionUpdate(SessionState.STANDBY, "", 0, 0, 0)
        self._stop = threading.Event()
        self._idle = threading.Event()
        self._idle.set()
        self._thread: threading.Thread | None = None

    # --- the API the daemon and the CLI use -----------------------------------------------------

    @property
    def state(self) -> SessionState:
        return self._state

    @property
    def reason(self) -> str:
        return self._reason

    @property
    def progress(self) -> tuple[int, int]:
        folder = self._folder
        return (len(self._done), folder.total if folder else 0)

    @property
    def folder(self) -> Path | None:
        return self._folder.path if self._folder else None

    @property
    def last_update(self) -> SessionUpdate:
        return self._last

    def start(self, point: str, step_deg: float) -> Path:
        """Begin a new session (in a worker thread) and return its folder.

        An unfinished session left on disk is marked abandoned: it stays, but is no longer
        offered by `pending()`.
        """
        point, step_deg = validate_request(point, step_deg)
        with self._lock:
            self._require_idle()
            self._stand_at(point)
            low, high = self.servo.limits_deg       # a backend may give a list
            angles = plan_angles(step_deg, (low, high))
            try:
                old = find_unfinished(self.data_dir)
                if old is not None:
                    with self._lock_session(old.path):      # never abandon one being written
                        log.warning("abandoning the unfinished session in %s", old.path)
                        old.set_state("abandoned", "a new session was started")
                folder = SessionFolder.create(self.data_dir, point, step_deg, list(angles),
                                              {"camera": self._camera_model(), "software": f"vlp-rig {__version__}"})
            except OSError as exc:
                raise SessionError(f"cannot create a session folder in {self.data_dir}: {exc.strerror or exc}") from exc
            self._launch(folder, set(), self._lock_session(folder.path))
        return folder.path

    def pending(self) -> PendingSession | None:
        """The unfinished session on disk (interrupted, stopped or failed), or None."""
        running = self._folder.path if self._folder and self._state == SessionState.RUNNING else None
        folder = find_unfinished(self.data_dir, exclude=running)
        if folder is None:
            return None
        return PendingSession(folder.path, folder.point, folder.step_deg, len(folder.finished_frames()),
                              folder.total, folder.state, str(folder.info.get("reason", "")))

    def resume(self, folder: str | Path | None = None) -> Path:
        """Continue the unfinished session (or the one in `folder`) where it stopped."""
        with self._lock:
            self._require_idle()
            try:
                found = find_unfinished(self.data_dir) if folder is None else SessionFolder.open(Path(folder))
                if found is None:
                    raise SessionError(f"no unfinished session in {self.data_dir}")
                self._stand_at(found.point)
                lock = self._lock_session(found.path)
            except (OSError, ValueError) as exc:
                where = folder or self.data_dir
                raise SessionError(f"cannot resume the session in {where}: {getattr(exc, 'strerror', None) or exc}") from exc
            try:
                found.repair()
                done = set(found.finished_frames())
                found.set_state("running")
            except (OSError, ValueError) as exc:
                lock.release()
                raise SessionError(f"cannot resume the session in {found.path}: {getattr(exc, 'strerror', None) or exc}") from exc
            self._launch(found, done, lock)
        return found.path

    def stop(self) -> None:
        """Finish the frame in hand, then go to standby. Returns at once; `wait()` to block."""
        self._stop.set()

    def wait(self, timeout: float | None = None) -> bool:
        """Block until no session runs (its last update delivered); True if none does."""
        return self._idle.wait(timeout)

    # --- the rig thread and the savers -------------------------------------------------------

    def _lock_session(self, path: Path) -> FolderLock:
        try:
            return FolderLock.take(path, self.holder, kind="session")
        except FolderInUse as exc:
            raise SessionError(str(exc)) from None

    def _require_idle(self) -> None:
        if self._state == SessionState.RUNNING:
            raise SessionError("a session is already running; stop it first")

    def _stand_at(self, point: str) -> None:
        """Tell `place_rig` where the rig stands (a simulated rig renders from there); a real rig
        is carried there and has nothing to be told."""
        try:
            if self.place_rig is not None:
                self.place_rig(point)
        except DeviceError as exc:
            raise SessionError(str(exc)) from exc

    def _camera_model(self) -> str:
        try:
            return str(self.camera.info().get("model", "unknown"))
        except Exception as exc:  # the model is a label; a camera that cannot say is still usable
            log.warning("camera info failed: %s", exc)
            return "unknown"

    def _launch(self, folder: SessionFolder, done: set[int], lock: FolderLock) -> None:
        self._session_lock = lock
        self._folder = folder
        self._done = done
        self._reason = ""
        self._stop.clear()
        self._idle = idle = threading.Event()     # one per session: a late finish cannot free the next
        self._state = SessionState.RUNNING
        self.timings = []
        self._last = SessionUpdate(SessionState.RUNNING, folder.point, 0, len(done), folder.total)
        self._notify(iteration=max(done, default=0))
        self._thread = threading.Thread(target=self._run, args=(folder, idle), name=f"session-{folder.point}", daemon=True)
        self._thread.start()

    def _run(self, folder: SessionFolder, idle: threading.Event) -> None:
        jobs: queue.Queue = queue.Queue(maxsize=1)
        order = _InOrder()
        writers = [threading.Thread(target=self._write_loop, args=(folder, jobs, order),
                                    name=f"session-writer-{n}", daemon=True) for n in range(self.save_workers)]
        for writer in writers:
            writer.start()
        failure = ""
        seq = 0
        try:
            for iteration, angle in enumerate(folder.angles_deg, start=1):
                if iteration in self._done:
                    continue
                if self._stop.is_set() or order.errors:
                    break
                with self.watch.busy("session's rig thread", self._take_deadline_s(),
                                     f"image {iteration} at {angle:g} deg"):
                    failure = self._check_disk(folder, iteration)
                    shot, failure = (None, failure) if failure else self._take(folder, iteration, angle)
                if shot is None:     # failure says why
                    break
                shot.seq, seq = seq, seq + 1
                jobs.put(shot)
                if not self.overlap_writes:
                    jobs.join()                  # measurement mode: save before the next move
        except Exception as exc:                 # never leave the session "running" with no worker
            log.exception("the session's rig thread failed")
            failure = f"unexpected error: {type(exc).__name__}: {exc}"
        finally:
            for _ in writers:
                jobs.put(_END)
            for writer in writers:
                writer.join()
        failure = order.errors[0] if order.errors else failure
        self._finish(folder, failure, idle)

    def _take_deadline_s(self) -> float:
        move_s = self.move_timeout_s if self.move_timeout_s is not None else 5.0
        return move_s + self.settle_s + self.capture_deadline_s

    def _take(self, folder: SessionFolder, iteration: int, angle: float) -> tuple[_Shot | None, str]:
        where = f"image {iteration} of {folder.total}"
        t0 = time.perf_counter()
        try:
            measured = float(self.servo.move_to(angle, self.move_timeout_s))
        except ServoFault as exc:
            faults = ", ".join(exc.faults) if exc.faults else str(exc)
            return None, f"servo fault ({faults}) moving to {angle:g}° for {where}: {exc}"
        except ServoTimeout as exc:
            return None, f"the servo did not reach {angle:g}° in time for {where}: {exc}"
        except RigError as exc:               # DeviceError, ProtocolError, an angle out of range
            return None, f"servo error moving to {angle:g}° for {where}: {exc}"
        except Exception as exc:  # a backend bug must still end the session with a reason
            log.exception("servo failed")
            return None, f"servo error moving to {angle:g}° for {where}: {type(exc).__name__}: {exc}"
        t1 = time.perf_counter()
        if self.settle_s > 0:
            time.sleep(self.settle_s)
        t2 = time.perf_counter()
        try:
            frame = self.camera.capture()
        except RigError as exc:
            return None, f"camera error at {where}: {exc}"
        except Exception as exc:  # a backend bug must still end the session with a reason
            log.exception("camera failed")
            return None, f"camera error at {where}: {type(exc).__name__}: {exc}"
        t3 = time.perf_counter()
        timings = {"move_s": t1 - t0, "settle_s": t2 - t1, "capture_s": t3 - t2}
        return _Shot(iteration, angle, measured, frame, timings), ""

    def _check_disk(self, folder: SessionFolder, iteration: int) -> str:
        try:
            free_mb = shutil.disk_usage(folder.path).free / 1e6
        except OSError as exc:
            return f"cannot check the free space in {folder.path}: {exc.strerror or exc}"
        if free_mb < self.min_free_mb:
            return (f"disk full: {free_mb:.0f} MB free in {folder.path.parent}, at least "
                    f"{self.min_free_mb:.0f} MB needed for image {iteration} of {folder.total}")
        return ""

    def _write_loop(self, folder: SessionFolder, jobs: queue.Queue, order: "_InOrder") -> None:
        while True:
            shot = jobs.get()
            try:
                if shot is _END:
                    return
                self._save(folder, shot, order)
            finally:
                jobs.task_done()

    def _save(self, folder: SessionFolder, shot: _Shot, order: "_InOrder") -> None:
        """Write one frame's files, then (in capture order) its manifest line."""
        stem = frame_stem(folder.point, shot.iteration)
        error, written = "", None
        if not order.errors:                  # after a failed save, drop what follows
            try:
                with self.watch.busy("session's saver", self.save_deadline_s, f"saving {stem}"):
                    written = self._write_files(folder, shot, stem)
            except OSError as exc:
                if exc.errno == errno.ENOSPC:
                    error = f"disk full while writing {stem}: {exc.strerror}"
                else:
                    error = f"cannot write {stem} in {folder.path}: {exc.strerror or exc}"
            except Exception as exc:
                log.exception("saving a frame failed")
                error = f"cannot save image {shot.iteration}: {type(exc).__name__}: {exc}"
        with order.turn(shot.seq):
            if error:
                order.errors.append(error)
            elif written is not None and not order.errors:
                try:
                    with self.watch.busy("session's saver", self.save_deadline_s, f"recording {stem}"):
                        self._record(folder, shot, stem, *written)
                except OSError as exc:
                    order.errors.append(f"cannot record {stem} in the manifest: {exc.strerror or exc}")

    def _write_files(self, folder: SessionFolder, shot: _Shot, stem: str):
        t0 = time.perf_counter()
        encoded = encode_frame(shot.frame, description=f"vlp-rig {__version__} {stem}")
        pose = self._locate(shot.frame, f"{stem}.tiff")
        sidecar = self._sidecar(folder, shot, stem, pose)
        sizes = write_frame(folder.path, stem, encoded, sidecar, self.write_dng)
        shot.timings["write_s"] = time.perf_counter() - t0
        return sizes, sidecar, pose

    def _record(self, folder: SessionFolder, shot: _Shot, stem: str, sizes: dict, sidecar: dict, pose) -> None:
        folder.append({"iteration": shot.iteration, "image": f"{stem}.tiff", "files": sizes,
                       "servo_commanded_deg": shot.commanded_deg, "servo_measured_deg": shot.measured_deg,
                       "sensor_timestamp_ns": shot.frame.metadata.get("SensorTimestamp"),
                       "written_at": sidecar["captured_at"]})
        self.timings.append(shot.timings)
        self._done.add(shot.iteration)
        self._notify(iteration=shot.iteration, last_file=f"{stem}.tiff", pose=pose)

    def _locate(self, frame: RawFrame, name: str) -> dict | None:
        if self.locator is None:
            return None
        try:
            result = self.locator.locate_bayer(frame.bayer, frame.pattern, frame.black_level)
            return json_safe(result.to_json(name))
        except Exception as exc:  # a failed locate is recorded; the capture itself is still good
            log.warning("locating %s failed: %s", name, exc)
            return {"image": name, "ok": False, "reason": f"{type(exc).__name__}: {exc}"}

    def _sidecar(self, folder: SessionFolder, shot: _Shot, stem: str, pose: dict | None) -> dict:
        about = {"point": folder.point, "iteration": shot.iteration, "total": folder.total,
                 "step_deg": folder.step_deg, "servo_commanded_deg": shot.commanded_deg,
                 "servo_measured_deg": round(shot.measured_deg, 4)}
        return build_sidecar(stem, shot.frame, folder.info.get("camera", "unknown"), self.write_dng,
                             about=about, extra=None if pose is None else {"pose": pose})

    def _finish(self, folder: SessionFolder, failure: str, idle: threading.Event) -> None:
        complete = len(self._done) == folder.total
        if failure:
            state, disk_state = SessionState.ERROR, "error"
            log.error("session %s stopped: %s", folder.path.name, failure)
        elif complete:
            state, disk_state = SessionState.DONE, "done"
        else:
            state, disk_state = SessionState.STANDBY, "stopped"
        try:
            folder.set_state(disk_state, failure)
        except OSError as exc:
            log.error("cannot record the session state in %s: %s", folder.path, exc)
        self._reason = failure
        self._state = state
        if self._session_lock is not None:
            self._session_lock.release()
            self._session_lock = None
        self._notify(iteration=max(self._done, default=0))
        idle.set()

    def _notify(self, iteration: int, last_file: str = "", pose: dict | None = None) -> None:
        folder = self._folder
        update = SessionUpdate(self._state, folder.point if folder else "", iteration, len(self._done),
                               folder.total if folder else 0, last_file or self._last.last_file,
                               self._reason, pose if pose is not None else self._last.pose,
                               str(folder.path) if folder else "")
        self._last = update
        if self.on_update is not None:
            try:
                self.on_update(update)
            except Exception:
                log.exception("the session's on_update callback failed")

