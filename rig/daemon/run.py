"""The rig daemon, `vlp-rig run`: config, devices, touchscreen, control socket and sessions wired together.

One loop owns every piece of state. Everything else only hands it events through one queue:
the display's thread (a button released), the control socket's threads (a request), the
session's workers (an image written, an end), the device worker (devices opened or not), and
signal handlers. Blocking work (opening devices, capturing, writing, serial I/O) happens in
those workers, so the loop stays free to answer, to keep the screen current and to ping the
systemd watchdog.

The watchdog is pinged only while every worker makes progress: the loop itself, the device
worker (each open or close within DEADLINES["devices"]), the session's rig thread (each move and
capture) and savers (each frame), and the control socket's accepting thread. A worker past its
deadline puts the daemon in the error state "stuck: the ... has made no progress for N s (what)"
and the pings stop; if the worker comes back before systemd's WatchdogSec runs out the state
clears and the pings resume, otherwise systemd kills the service and (Restart=on-failure)
starts it again. Run by hand, without a watchdog, the state stays until the worker comes back.

Faults put the daemon in a named error state (`DaemonState.ERROR`, held by each `Trouble` with
its reason: stuck, devices, session) on the screen (its fault page, then the status line) and
in `ctl status`, instead of ending it: a device that cannot be opened
is retried every `[daemon] device_retry_s`; a session that fails (servo fault, camera error,
full disk) keeps what it wrote, and the devices are opened afresh for the next one. SIGTERM or
SIGINT finishes the image in progress, records that the session was interrupted, and exits; the
next start resumes it where it stopped (as it does after a power cut or kill -9).
"""

from __future__ import annotations

import json
import logging
import queue
import signal
import threading
import time
from enum import Enum
from pathlib import Path
from typing import TYPE_CHECKING, Callable, NamedTuple

from rig import __version__
from rig.capture.layout import FolderLock
from rig.capture.state import SessionState
from rig.config import Config, load, positioning_summary
from rig.daemon.notify import Notifier
from rig.devices.display import Display, DisplayCommand, ScreenView
from rig.errors import RigError
from rig.health import BusyWorkers
from rig.service.poses import PoseHub
from rig.service.server import CtlServer
from rig.storage import atomic_write
from rig.wiring import RigDevices, open_display, open_rig_devices, session_runner

if TYPE_CHECKING:      # for the annotations; the code imports the session where it uses it, as wiring does
    from rig.capture.session import SessionRunner, SessionUpdate

log = logging.getLogger("rig.daemon")

RESUME_MARKER = ".vlp-rig-resume.json"   # names the session a stop signal interrupted
TICK_S = 0.5
OPENING_ON_SCREEN = "opening devices..."   # the screen's status while the devices open (its fonts are ASCII)
# Seconds a worker may take over one piece of work before the watchdog calls it stuck.
DEADLINES = {"devices": 120.0, "capture": 60.0, "save": 180.0, "control socket": 15.0}


# What the daemon is doing, as the status answer and the screen name it: its session's state, or
# ERROR while a Trouble holds.
DaemonState = SessionState


class Trouble(Enum):
    """What holds the daemon in its error state; the first that holds wins."""
    STUCK = "a worker has made no progress within its deadline (the watchdog is not pinged)"
    DEVICES = "the devices cannot be opened (retried every [daemon] device_retry_s)"
    SESSION = "the last session failed (cleared by the next start or an acknowledgement)"


class Condition(NamedTuple):
    """The daemon's named state and its reason (why, or what it is doing)."""
    state: DaemonState
    reason: str = ""


class Daemon:
    def __init__(self, cfg: Config, *, display: Display | None = None, notifier: Notifier | None = None,
                 open_devices: Callable[[Config], tuple] | None = None, deadlines: dict | None = None,
                 holder: str = "vlp-rig run"):
        self.cfg = cfg
        self.data_dir = cfg.path_of("capture", "data_dir") or Path("captures")
        self.socket_path = Path(cfg.daemon.socket)
        self.display = display if display is not None else open_display(cfg)
        self.notifier = notifier if notifier is not None else Notifier.from_env()
        self._open_devices = open_devices or open_rig_devices
        self.deadlines = {**DEADLINES, **(deadlines or {})}
        self.holder = holder                    # named in the data folder's lock
        self._data_lock: FolderLock | None = None
        self.watch = BusyWorkers()                 # the workers' work in progress
        self.events: queue.Queue = queue.Queue()
        self.devices: RigDevices | None = None
        self.runner: SessionRunner | None = None
        self.troubles: dict[Trouble, str] = {}  # what holds the error state, each with its reason
        self.fault: str | None = None           # the fault page's text, until acknowledged
        self.message = ""                       # the answer to the last request, on the screen
        self.update: SessionUpdate | None = None   # the last SessionUpdate
        self.step_deg: float | None = None
        self.waiting_start: tuple[str, str] | None = None   # a Start pressed while the devices open
        self.stopping = False
        self.ctl: CtlServer | None = None
        self.poses = PoseHub()                  # each located image goes to the socket's subscribers
        self._published = ""
        self.started = threading.Event()
        self.finished = threading.Event()
        self._devices_busy = False
        self._retry_at: float | None = None
        self._first_open = True
        self._view: ScreenView | None = None
        self._status_line = ""
        self._next_ping = 0.0

    # ---- what other threads may call ------------------------------------------------------------

    def call(self, request: dict, timeout_s: float = 30.0) -> dict:
        """Hand a control request to the loop and wait for its answer (any thread)."""
        if self.finished.is_set():
            return {"ok": False, "error": "the daemon has stopped"}
        answer: queue.Queue = queue.Queue(maxsize=1)
        self.events.put(("ctl", (request, answer)))
        try:
            return answer.get(timeout=timeout_s)
        except queue.Empty:
            return {"ok": False, "error": "the daemon did not answer in time"}

    def lock_data(self) -> None:
        """One rig per data folder: a second daemon, session or demo there is refused, naming
        this one's PID (FolderInUse). `run()` calls it; call it first to fail in your thread."""
        self._data_lock = FolderLock.take(self.data_dir, self.holder, kind="data folder")

    def request_stop(self) -> None:
        self.events.put(("signal", signal.SIGTERM))

    # ---- the loop -------------------------------------------------------------------------------

    def run(self, install_signals: bool = True) -> int:
        if self._data_lock is None:
            self.lock_data()
        if install_signals:
            for signum in (signal.SIGTERM, signal.SIGINT):
                signal.signal(signum, lambda n, _f: self.events.put(("signal", n)))
        try:
            self.display.start(lambda command: self.events.put(("display", command)))
            self.ctl = CtlServer(self.socket_path, self.call, self.cfg.daemon.socket_group, hub=self.poses)
            self.ctl.start()
            self._open_devices_in_worker()
            self._status_line = self.view().status_line
            self.notifier.ready(self._status_line)
            self._refresh()
            log.info("vlp-rig %s running: data in %s, control socket %s", __version__, self.data_dir, self.socket_path)
            self.started.set()
            while not (self.stopping and self._idle()):
                try:
                    kind, payload = self.events.get(timeout=self._tick_s())
                except queue.Empty:
                    kind, payload = "tick", None
                self._dispatch(kind, payload)
                self._housekeeping()
            return 0
        finally:
            self._shutdown()

    def _dispatch(self, kind: str, payload) -> None:
        try:
            if kind == "display":
                self._on_display(payload)
            elif kind == "ctl":
                request, answer = payload
                answer.put(self._on_request(request))
            elif kind == "session":
                self._on_session(payload)
            elif kind == "devices":
                self._on_devices(*payload)
            elif kind == "signal":
                self._on_signal(payload)
        except Exception as exc:   # a bug in one handler must not take the rig down
            log.exception("handling %s failed", kind)
            self.fault = f"internal error: {type(exc).__name__}: {exc}"
            if kind == "ctl":
                payload[1].put({"ok": False, "error": self.fault})

    def _tick_s(self) -> float:
        interval = self.notifier.watchdog_interval_s
        return min(TICK_S, interval) if interval else TICK_S

    def _housekeeping(self) -> None:
        now = time.monotonic()
        healthy = self._check_progress()
        if healthy and self.notifier.watchdog_interval_s and now >= self._next_ping:
            self.notifier.watchdog()
            self._next_ping = now + self.notifier.watchdog_interval_s
        if self._retry_at is not None and now >= self._retry_at and not self.stopping:
            self._retry_at = None
            self._open_devices_in_worker()
        self._refresh()

    def _check_progress(self) -> bool:
        """True while every worker is within its deadline; else the stuck state, named."""
        late = self.watch.overdue()
        ctl_deadline = self.deadlines["control socket"]
        if self.ctl is not None and not self.ctl.healthy(ctl_deadline):
            late.append(f"the control socket's accepting thread has made no progress for "
                        f"{self.ctl.beat_age_s():.0f} s" if self.ctl.beat_age_s() > ctl_deadline
                        else "the control socket's accepting thread has died")
        if late:
            reason = "stuck: " + "; ".join(late)
            if Trouble.STUCK not in self.troubles:
                log.error("%s; the watchdog is no longer pinged", reason)
            self.troubles[Trouble.STUCK] = reason
            return False
        if Trouble.STUCK in self.troubles:
            log.info("no longer stuck (%s); pinging the watchdog again", self.troubles.pop(Trouble.STUCK))
        return True

    def _idle(self) -> bool:
        running = self.runner is not None and (self.runner.state == SessionState.RUNNING or not self.runner.wait(0))
        return not running and not self._devices_busy

    # ---- events ------------------------------------------------------------------------------

    def _on_display(self, command: DisplayCommand) -> None:
        if command.command == "start":
            ok, self.message = self._start(command.values.get("n_point"), command.values.get("n_step"),
                                           wait_for_devices=True)
        elif command.command == "stop":
            self.message = self._stop()
        elif command.command == "ack":
            self.fault = None
            self.troubles.pop(Trouble.SESSION, None)
            self.message = ""

    def _on_request(self, request: dict) -> dict:
        cmd = request.get("cmd")
        if cmd == "start":
            ok, text = self._start(request.get("point"), request.get("step"))
            self.message = text
            self._refresh()
            return {"ok": ok, **({} if ok else {"error": text}), "status": self.status()}
        if cmd == "stop":
            self.message = self._stop()
            self._refresh()
        return {"ok": True, "status": self.status()}

    def _start(self, point_text, step_text, wait_for_devices: bool = False) -> tuple[bool, str]:
        """Validate like the touchscreen does; on a bad entry nothing changes but the message.
        With `wait_for_devices` (the screen's Start), a Start while the devices open is kept and
        begins as soon as they are open (`_on_devices`), or is answered with why not."""
        from rig.capture.request import validate_request
        from rig.capture.session import SessionError

        try:
            point, step = validate_request(point_text, step_text)
        except ValueError as exc:
            return False, str(exc)
        if self.stopping:
            return False, "the rig is shutting down"
        if self.runner is None and wait_for_devices and Trouble.DEVICES not in self.troubles:
            self.waiting_start = (point, f"{step:g}")
            return True, f"opening devices...: point {point} starts when the rig is ready"
        if self.runner is None:
            return False, f"the rig is not ready: {self.troubles.get(Trouble.DEVICES) or 'opening the devices'}"
        if self.runner.state == SessionState.RUNNING:
            return False, "a session is running; stop it first"
        try:
            pending = self.runner.pending()
            if pending is not None and pending.point == point and abs(pending.step_deg - step) < 1e-9:
                self.runner.resume(pending.folder)
                verb = f"resumed point {point} at image {pending.done + 1} of {pending.total}"
            else:
                self.runner.start(point, step)
                verb = f"started point {point}, step {step:g} deg"
        except (SessionError, RigError, OSError) as exc:
            return False, str(exc)
        self.step_deg = step
        self.update = self.runner.last_update      # the session just started, not the one before
        self.troubles.pop(Trouble.SESSION, None)
        self.fault = None
        _forget_marker(self.data_dir)
        log.info("%s", verb)
        return True, verb

    def _stop(self) -> str:
        if self.runner is not None and self.runner.state == SessionState.RUNNING:
            self.runner.stop()
            return "stopping after this image"
        return "nothing to stop"

    def _on_session(self, update) -> None:
        self.update = update
        shot = f"{update.folder}/{update.last_file}"
        if update.pose and update.last_file and shot != self._published:
            self._published = shot
            self.poses.publish({"source": "session", "point": update.point, "image": update.last_file, **update.pose})
        if update.state == SessionState.RUNNING and update.last_file and update.iteration != getattr(self, "_logged", None):
            self._logged = update.iteration          # one line per image saved: what journald shows
            pose = _pose_text(update.pose)
            log.info("point %s image %d/%d %s%s", update.point, update.done, update.total, update.last_file,
                     f" ({pose})" if pose else "")
        if update.state == SessionState.ERROR and update.reason:
            self.troubles[Trouble.SESSION] = self.fault = update.reason
            self.message = ""
            self._open_devices_in_worker()      # the next session gets freshly opened devices
        elif update.state == SessionState.DONE:
            self.message = f"done: {update.done} images"
            log.info("session point %s done: %d images in %s", update.point, update.done, update.folder)
        elif update.state == SessionState.STANDBY and update.total:
            self.message = f"stopped after image {update.iteration}"

    def _on_signal(self, signum: int) -> None:
        name = signal.Signals(signum).name
        if self.stopping:
            return
        self.stopping = True
        log.info("%s: finishing the image in progress, then stopping", name)
        self.notifier.stopping("stopping")
        if self.runner is not None and self.runner.state == SessionState.RUNNING:
            folder = self.runner.folder
            if folder is not None:
                atomic_write(self.data_dir / RESUME_MARKER, json.dumps({"folder": str(folder)}).encode())
            self.runner.stop()
        self.message = "shutting down"

    # ---- devices ---------------------------------------------------------------------------

    def _open_devices_in_worker(self) -> None:
        if self._devices_busy:
            return
        self._devices_busy = True
        old, self.devices, self.runner = self.devices, None, None

        def work():
            with self.watch.busy("device worker", self.deadlines["devices"], "closing the devices"):
                _close_devices(old)
            try:
                with self.watch.busy("device worker", self.deadlines["devices"], "opening the devices"):
                    opened = self._open_devices(self.cfg)
                self.events.put(("devices", (opened, "")))
            except Exception as exc:   # every failure to open is a state to show, not a crash
                log.debug("opening devices failed", exc_info=True)
                self.events.put(("devices", (None, _device_reason(exc), getattr(exc, "retry", True))))

        threading.Thread(target=work, name="devices", daemon=True).start()

    def _on_devices(self, opened, error: str, retry: bool = True) -> None:
        self._devices_busy = False
        if opened is None:
            if not retry:          # a broken install: retrying repeats the same error for ever
                error = f"install: {error} (not retried: mend it, then restart the service)"
            if error != self.troubles.get(Trouble.DEVICES):
                log.error("%s%s", error, f" (retrying every {self.cfg.daemon.device_retry_s:g} s)" if retry else "")
                self.fault = error
            self.troubles[Trouble.DEVICES] = error
            self._retry_at = time.monotonic() + self.cfg.daemon.device_retry_s if retry else None
            self._start_waiting(error)
            return
        opened = RigDevices(*opened)            # a test's opener may hand a plain tuple
        if self.stopping:
            _close_devices(opened)
            return
        gone = self.troubles.pop(Trouble.DEVICES, None)
        if gone:
            log.info("devices are back")
            if self.fault == gone:
                self.fault = None
        self.devices = opened
        self.runner = session_runner(self.cfg, opened.camera, opened.servo, opened.locator, data_dir=self.data_dir,
                                     on_update=lambda update: self.events.put(("session", update)),
                                     progress=self.watch, capture_deadline_s=self.deadlines["capture"],
                                     save_deadline_s=self.deadlines["save"], holder=self.holder)
        if self._first_open:
            self._first_open = False
            self._resume_interrupted()
        self._start_waiting()

    def _start_waiting(self, error: str = "") -> None:
        """The Start pressed while the devices opened: begun now, or why not said on the screen."""
        if self.waiting_start is None:
            return
        (point, step), self.waiting_start = self.waiting_start, None
        if error:
            self.message = f"point {point} not started: {error}"
        else:
            self.message = self._start(point, step)[1]

    def _resume_interrupted(self) -> None:
        """After a crash, a power cut or a stop signal, carry on with the session it cut short."""
        runner = self.runner
        pending = runner.pending() if runner is not None else None
        if runner is None or pending is None:
            return
        marked = _read_marker(self.data_dir)
        if pending.state != "running" and str(pending.folder) != marked:
            log.info("unfinished session in %s (%s); Start with point %s, step %g resumes it",
                     pending.folder, pending.state, pending.point, pending.step_deg)
            return
        runner.resume(pending.folder)
        self.step_deg = pending.step_deg
        _forget_marker(self.data_dir)
        self.message = f"resumed point {pending.point} at image {pending.done + 1} of {pending.total}"
        log.info("%s", self.message)

    # ---- what is shown ---------------------------------------------------------------------------

    def state(self) -> Condition:
        """The daemon's named state and its reason: the first trouble that holds, else the session's."""
        for trouble in Trouble:
            if trouble in self.troubles:
                return Condition(DaemonState.ERROR, self.troubles[trouble])
        if self.runner is None:
            return Condition(DaemonState.STANDBY, "opening the devices")
        state = DaemonState(str(self.runner.state))
        if state == DaemonState.RUNNING and self.update is not None:
            return Condition(state, f"point {self.update.point}, step {self.step_deg:g} deg")
        if state == DaemonState.ERROR:      # the session failed; its update may not be handled yet
            return Condition(state, self.runner.reason)
        return Condition(state)

    def _shown_fault(self) -> str | None:
        return self.fault or self.troubles.get(Trouble.STUCK) or None

    def status(self) -> dict:
        state, reason = self.state()
        u = self.update
        pending = None
        if self.runner is not None and state != DaemonState.RUNNING:
            p = self.runner.pending()
            if p is not None:
                pending = {"folder": str(p.folder), "point": p.point, "step_deg": p.step_deg,
                           "done": p.done, "total": p.total, "state": p.state}
        return {
            "state": str(state), "reason": reason, "stopping": self.stopping, "message": self.message,
            "point": u.point if u else "", "step_deg": self.step_deg,
            "done": u.done if u else 0, "total": u.total if u else 0,
            "image": u.iteration if u else 0, "last_file": u.last_file if u else "",
            "folder": u.folder if u else "", "pose": _pose_text(u.pose if u else None),
            "pending": pending, "fault": self._shown_fault(), "data_dir": str(self.data_dir),
            "display": self.display.status(), "version": __version__,
            "positioning": self.cfg.positioning.enabled, "positioning_line": positioning_summary(self.cfg),
        }

    def view(self) -> ScreenView:
        state, reason = self.state()
        shown = str(state)
        if state == DaemonState.STANDBY and self.runner is None:
            shown, reason = OPENING_ON_SCREEN, ""       # not "standby": a Start now waits for the devices
        u = self.update
        entries = (u.point, f"{self.step_deg:g}") if u and self.step_deg else None
        return ScreenView(state=shown, detail=reason, done=u.done if u else 0, total=u.total if u else 0,
                          pose=_pose_text(u.pose if u else None), message=self.message,
                          fault=self._shown_fault(), entries=entries)

    def _refresh(self) -> None:
        view = self.view()
        if view != self._view:
            self._view = view
            self.display.show(view)
        if view.status_line != self._status_line:
            self._status_line = view.status_line
            self.notifier.status(view.status_line)

    def _shutdown(self) -> None:
        if self.ctl is not None:
            self.ctl.close()
        if self.runner is not None:
            self.runner.stop()
            self.runner.wait(60)
        _close_devices(self.devices)
        self.devices = None
        self.display.show(ScreenView(state="standby", detail="rig service stopped"))
        time.sleep(0.2)   # let the display's thread write it
        self.display.close()
        self.notifier.close()
        if self._data_lock is not None:
            self._data_lock.release()
        self.finished.set()
        log.info("stopped")


def _close_devices(devices: RigDevices | None) -> None:
    if not devices:
        return
    for device in (devices.servo, devices.camera):
        try:
            device.close()
        except Exception as exc:
            log.warning("closing %s: %s", type(device).__name__, exc)


def _device_reason(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    return text if isinstance(exc, RigError) else f"{type(exc).__name__}: {text}"


def _pose_text(pose: dict | None) -> str:
    """The last pose as the screen's one line: position in metres and roll/pitch/yaw in degrees."""
    if not pose:
        return ""
    if not pose.get("ok"):
        return f"no pose: {pose.get('reason', 'unknown')}"
    x, y, z = pose["position_m"]
    r, p, w = (round(a) + 0 for a in pose.get("rpy_deg", (0, 0, 0)))   # + 0 turns -0 into 0
    return f"x {x:.2f} y {y:.2f} z {z:.2f} m rpy {r} {p} {w}"


def _read_marker(data_dir: Path) -> str:
    try:
        return json.loads((data_dir / RESUME_MARKER).read_text()).get("folder", "")
    except (OSError, ValueError):
        return ""


def _forget_marker(data_dir: Path) -> None:
    try:
        (data_dir / RESUME_MARKER).unlink()
    except FileNotFoundError:
        pass


# ---- the command ---------------------------------------------------------------------------------

def config_for_run(config: str | None, sim: bool = False, data: str | None = None, socket: str | None = None,
                   binning: int | None = None, no_dng: bool = False) -> Config:
    """The config file with the command line's flags on top."""
    cfg = load(config)
    overrides: dict[str, dict] = {}
    if binning:
        overrides["sim"] = {"binning": binning}
    if no_dng:
        overrides["capture"] = {"write_dng": False}
    if sim:
        overrides.update(servo={"backend": "sim"}, camera={"backend": "sim"}, display={"backend": "sim"})
    if (sim or config is None) and not cfg.given("positioning", "enabled"):
        overrides["positioning"] = {"enabled": True}      # the simulated rig shows what it is for: poses
    if data:
        overrides.setdefault("capture", {})["data_dir"] = str(Path(data).resolve())
    if socket:
        overrides.setdefault("daemon", {})["socket"] = str(Path(socket).resolve())
    return cfg.with_overrides(overrides)


def register(sub) -> None:
    p = sub.add_parser("run", help="run the rig daemon (touchscreen, control socket, capture sessions)")
    p.add_argument("--config", help="rig.toml (default: the embedded simulated rig)")
    p.add_argument("--sim", action="store_true", help="every device on its simulated backend")
    p.add_argument("--data", help="where sessions are written (overrides [capture] data_dir)")
    p.add_argument("--socket", help="control socket path (overrides [daemon] socket)")
    p.add_argument("--binning", type=int, help="override [sim] binning (smaller simulated frames)")
    p.add_argument("--no-dng", action="store_true", help="keep only the TIFF of each image (override [capture] write_dng)")
    p.set_defaults(func=run_daemon)


def run_daemon(args) -> int:
    if not args.verbose:
        logging.getLogger("rig").setLevel(logging.INFO)   # journald keeps what the daemon says
    from rig.config import check_host

    cfg = config_for_run(args.config, args.sim, args.data, args.socket, args.binning, args.no_dng)
    check_host(cfg)
    log.info("%s", positioning_summary(cfg))
    return Daemon(cfg).run()
