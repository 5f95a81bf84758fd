"""Who holds a device: the processes with it open, whether one is the vlp-rig service, and how
to free it.

A serial port opened by two programs splits the replies between two readers, and opening an
Uno's port resets it (DTR) under the program already using it, so a hand command must know
before it opens anything. Holders are found the way `fuser` finds them: each /proc/PID/fd link
that resolves to the device; and, as pyserial's `exclusive=True` takes an flock, each FLOCK on
the device's inode in /proc/locks. A pseudo-terminal is always held by the program that made it
(a twin, a bridge harness), so there only the flocks count. Another user's /proc/PID/fd is
unreadable without root, so the service is also asked after through systemctl (`is-active`,
`MainPID`); a process whose cgroup names the unit is the service.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

SERVICE = "vlp-rig.service"
STOP_SERVICE = "sudo systemctl stop vlp-rig"
CAMERA_DEVICES = ("/dev/media", "/dev/video")     # what libcamera keeps open while it runs a camera


@dataclass(frozen=True)
class Holder:
    pid: int
    command: str          # the process's name (/proc/PID/comm)
    is_service: bool      # it runs in the vlp-rig service's cgroup

    def describe(self) -> str:
        return f"the vlp-rig service (pid {self.pid})" if self.is_service else f"pid {self.pid} ({self.command})"


def holders_of(paths: tuple[str, ...] | list[str], proc: Path = Path("/proc"), *, prefix: bool = False) -> list[Holder]:
    """The processes (other than this one) with an fd on one of `paths` (or, with prefix, on a
    device whose path starts with one of them), as far as /proc lets this user see."""
    targets = tuple(p if prefix else os.path.realpath(p) for p in paths)
    return [_holder(proc, pid_dir.name) for pid_dir in _pid_dirs(proc) if _holds(pid_dir, targets, prefix)]


def lockers_of(path: str, proc: Path = Path("/proc")) -> list[Holder]:
    """The processes (other than this one) holding an flock on the device `path` (/proc/locks:
    `1: FLOCK ADVISORY WRITE <pid> <major>:<minor>:<inode> 0 EOF`, major and minor in hex)."""
    try:
        st = os.stat(path)
    except OSError:
        return []
    wanted = (os.major(st.st_dev), os.minor(st.st_dev), st.st_ino)
    pids = []
    for entry in _read(proc / "locks").splitlines():
        fields = entry.split()
        if len(fields) >= 6 and fields[1] == "FLOCK" and _lock_key(fields[5]) == wanted and fields[4] != str(os.getpid()):
            pids.append(fields[4])
    return [_holder(proc, pid) for pid in dict.fromkeys(pids)]


def _lock_key(field: str) -> tuple[int, int, int] | None:
    try:
        major, minor, inode = field.split(":")
        return int(major, 16), int(minor, 16), int(inode)
    except ValueError:
        return None


def _holder(proc: Path, pid: str) -> Holder:
    return Holder(int(pid), _read(proc / pid / "comm") or "?", SERVICE in _read(proc / pid / "cgroup"))


def _pid_dirs(proc: Path):
    try:
        entries = list(proc.iterdir())
    except OSError:
        return []
    own = str(os.getpid())
    return [e for e in entries if e.name.isdigit() and e.name != own]


def _holds(pid_dir: Path, targets: tuple[str, ...], prefix: bool) -> bool:
    try:
        links = list((pid_dir / "fd").iterdir())
    except OSError:               # gone, or another user's process
        return False
    for link in links:
        try:
            target = os.readlink(link)
        except OSError:
            continue
        if (target.startswith(targets)) if prefix else (target in targets):
            return True
    return False


def _read(path: Path) -> str:
    try:
        return path.read_text().strip()
    except OSError:
        return ""


@dataclass(frozen=True)
class ServiceState:
    state: str            # systemctl is-active: "active", "inactive", "failed", ... or "unknown"
    main_pid: int = 0

    @property
    def running(self) -> bool:
        return self.state in ("active", "activating", "reloading")


def service_state(systemctl: str | None = None, unit: str = SERVICE) -> ServiceState:
    """The unit's state from systemctl; "unknown" where there is no systemctl (not a Pi install)."""
    tool = systemctl or shutil.which("systemctl")
    if not tool:
        return ServiceState("unknown")
    try:
        active = subprocess.run([tool, "is-active", unit], capture_output=True, text=True, timeout=5)
        shown = subprocess.run([tool, "show", "-p", "MainPID", "--value", unit], capture_output=True,
                               text=True, timeout=5)
    except (OSError, subprocess.TimeoutExpired):
        return ServiceState("unknown")
    pid = shown.stdout.strip()
    return ServiceState(active.stdout.strip() or "unknown", int(pid) if pid.isdigit() else 0)


def busy_reason(what: str, holders: list[Holder], service: ServiceState) -> str | None:
    """Why `what` (e.g. "serial port /dev/ttyACM0") cannot be used now and how to free it; None if free."""
    if any(h.is_service for h in holders) or (not holders and service.running):
        pid = next((h.pid for h in holders if h.is_service), service.main_pid)
        return (f"{what} is in use by the vlp-rig service{f' (pid {pid})' if pid else ''}: stop it first "
                f"with `{STOP_SERVICE}` (or talk to it with `vlp-rig ctl`), and start it again afterwards")
    if holders:
        names = ", ".join(h.describe() for h in holders)
        return f"{what} is in use by {names}: close that program first (`kill {holders[0].pid}` if it is stuck)"
    return None


def serial_busy(port: str, *, proc: Path = Path("/proc"), systemctl: str | None = None) -> str | None:
    """busy_reason for a serial port (a device path; pyserial URLs such as socket:// are never busy)."""
    if "://" in port or not port.startswith("/dev/"):
        return None
    pty = os.path.realpath(port).startswith("/dev/pts/")     # its maker holds it: only locks count
    found = lockers_of(port, proc) + ([] if pty else holders_of([port], proc))
    unique = list({h.pid: h for h in found}.values())
    return busy_reason(f"serial port {port}", unique, service_state(systemctl))


def camera_busy(*, proc: Path = Path("/proc"), systemctl: str | None = None) -> str | None:
    """busy_reason for the Pi's camera (libcamera's /dev/media* and /dev/video* nodes)."""
    return busy_reason("the camera", holders_of(CAMERA_DEVICES, proc, prefix=True), service_state(systemctl))
