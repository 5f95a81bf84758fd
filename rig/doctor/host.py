"""Checks of the computer the rig runs on: OS, architecture and Python; numpy against the apt
modules compiled for it; picamera2's import; the camera overlay; groups; disk; the service.

Each check takes what it reads as arguments (files, versions, states) with the real ones as
defaults, so a test can hand it a Bookworm it is not running on.
"""

from __future__ import annotations

import os
import re
import shutil
import sys
from pathlib import Path

from rig.doctor.report import Check, fail, ok, skip, warn

APT_DIST = Path("/usr/lib/python3/dist-packages")
PI_MODEL = Path("/proc/device-tree/model")
OS_RELEASE = Path("/etc/os-release")
BOOT_CONFIGS = (Path("/boot/firmware/config.txt"), Path("/boot/config.txt"))   # Bookworm on, before
RELEASE_PYTHON = {"bookworm": (3, 11), "trixie": (3, 13)}      # Raspberry Pi OS: its apt python3
APT_COMPILED = ("simplejpeg",)       # apt modules picamera2 imports that are compiled against numpy
HAND_COMMANDS = "`vlp-rig servo`, `camera`, `session`, `track`, `calibrate --from-rig` and `run`"


def os_release(path: Path = OS_RELEASE) -> dict[str, str]:
    fields = {}
    for text_line in _read(path).splitlines():
        key, _, value = text_line.partition("=")
        if value:
            fields[key.strip()] = value.strip().strip('"')
    return fields


def is_raspberry_pi(model_file: Path = PI_MODEL) -> str:
    """The board's model ("Raspberry Pi 5 Model B Rev 1.0"), or "" where this is not a Pi."""
    model = _read(model_file).strip("\x00\n ")
    return model if model.startswith("Raspberry Pi") else ""


def platform_check(*, release: dict[str, str], board: str, machine: str, pointer_bits: int,
                   python: tuple[int, int]) -> Check:
    """OS, architecture and Python: a 32-bit OS and an apt Python other than the release's fail."""
    name = release.get("PRETTY_NAME", "unknown OS")
    py = ".".join(map(str, python))
    if python < (3, 11):
        return fail("os/python", f"Python {py} on {name}", "vlp-rig needs Python 3.11 or later")
    if not board:
        return ok("os/python", f"{name}, {machine}, Python {py}; not a Raspberry Pi: the simulated rig only")
    if pointer_bits == 32 or machine.startswith(("armv6", "armv7")):
        return fail("os/python", f"32-bit {name} ({machine}) on a {board}",
                    "install the 64-bit Raspberry Pi OS (arm64): onnxruntime and OpenCV have no 32-bit ARM wheels")
    codename = release.get("VERSION_CODENAME", "")
    expected = RELEASE_PYTHON.get(codename)
    if expected is None:
        return warn("os/python", f"{name} ({codename or 'no codename'}) on a {board}: an untested release",
                    "vlp-rig is tested against Raspberry Pi OS Bookworm and Trixie")
    if python[:2] != expected:
        want = ".".join(map(str, expected))
        return fail("os/python", f"Python {py} on {name}, whose apt modules (picamera2) are built for {want}",
                    f"make the virtual environment with the system's python{want} (systemd/install.sh does)")
    return ok("os/python", f"{name} ({codename}), {machine}, Python {py} on a {board}")


def apt_numpy_version(dist: Path = APT_DIST) -> str:
    """The version of apt's numpy (python3-numpy), from its metadata folder's name; "" if absent."""
    for pattern in ("numpy-*.dist-info", "numpy-*.egg-info"):
        for meta in sorted(dist.glob(pattern)):
            match = re.match(r"numpy-([\d.]+)", meta.name)
            if match:
                return match.group(1).rstrip(".")
    return ""


def numpy_abi_check(*, dist: Path = APT_DIST, numpy_version: str | None = None, numpy_file: str | None = None,
                    search_path: list[str] | None = None) -> Check:
    """The numpy this Python imports against the one apt's compiled modules were built for: a
    pip numpy of the other major version shadowing apt's breaks `import picamera2`
    (picamera2 issues #1088/#1211: "numpy.dtype size changed")."""
    if numpy_version is None or numpy_file is None:
        import numpy

        numpy_version, numpy_file = numpy.__version__, numpy.__file__
    compiled = [m for m in APT_COMPILED if any(dist.glob(f"{m}*"))]
    visible = str(dist) in (search_path if search_path is not None else sys.path)
    apt_version = apt_numpy_version(dist)
    here = f"numpy {numpy_version} from {Path(numpy_file).parent.parent}"
    if not compiled or not visible or not apt_version:
        return ok("numpy ABI", f"{here}; no apt module compiled against numpy is visible here")
    if not _abi_compatible(built_for=apt_version, running=numpy_version):
        return fail("numpy ABI", f"{here} shadows apt's numpy {apt_version}, which {', '.join(compiled)} "
                                 "(imported by picamera2) is built against",
                    "remove it from the virtual environment (`pip uninstall numpy` there) and rerun "
                    "systemd/install.sh, which pins numpy to the system's")
    return ok("numpy ABI", f"{here}; apt's {', '.join(compiled)} is built against numpy {apt_version}: compatible")


def picamera2_check(import_picamera2) -> Check:
    """picamera2 imports (through the backend's own import, which names the fix when it fails)."""
    from rig.errors import DeviceError

    try:
        module = import_picamera2()
    except DeviceError as exc:
        return fail("picamera2", str(exc))
    where = Path(getattr(module, "__file__", "") or "?").parent
    return ok("picamera2", f"imports ({getattr(module, '__version__', 'version unknown')} from {where})")


def camera_overlay_check(configs: tuple[Path, ...] = BOOT_CONFIGS) -> Check:
    """The boot config loads the camera: camera_auto_detect=1, or dtoverlay=imx219."""
    for config in configs:
        text = _read(config)
        if not text:
            continue
        active = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.strip().startswith("#")]
        if "camera_auto_detect=1" in active or any(ln.startswith("dtoverlay=imx219") for ln in active):
            return ok("camera overlay", f"{config} loads the camera")
        return fail("camera overlay", f"{config} neither auto-detects the camera nor loads dtoverlay=imx219",
                    f"add camera_auto_detect=1 (or dtoverlay=imx219) to {config} and reboot")
    return fail("camera overlay", f"no boot config found ({', '.join(map(str, configs))})",
                "is this Raspberry Pi OS? the camera needs camera_auto_detect=1 in its config.txt")


def groups_check(needed: dict[str, str], member_of: set[str], user: str) -> Check:
    """The user is in each group a configured device needs (group -> what it opens)."""
    if not needed:
        return ok("groups", "this config opens no device that needs a group")
    if user == "root":
        return ok("groups", "running as root")
    missing = [g for g in needed if g not in member_of]
    if not missing:
        return ok("groups", f"{user} is in {', '.join(needed)}")
    what = "; ".join(f"{g} for {needed[g]}" for g in missing)
    return fail("groups", f"{user} is not in {', '.join(missing)} ({what})",
                f"sudo usermod -a -G {','.join(missing)} {user}, then log in again")


def current_groups() -> tuple[str, set[str]]:
    import grp
    import pwd

    user = pwd.getpwuid(os.getuid()).pw_name
    names = set()
    for gid in os.getgroups():
        try:
            names.add(grp.getgrgid(gid).gr_name)
        except KeyError:
            continue
    return user, names


def disk_check(data_dir: Path, min_free_mb: float, usage=shutil.disk_usage) -> Check:
    """Free space where sessions are written, against [capture] min_free_mb (warn under 5 times it)."""
    where = data_dir
    while not where.exists() and where != where.parent:
        where = where.parent
    free_mb = usage(where).free / 1e6
    detail = f"{free_mb:,.0f} MB free in {data_dir}"
    if free_mb < min_free_mb:
        return fail("disk", f"{detail}, under [capture] min_free_mb = {min_free_mb:g}",
                    "free space there or point [capture] data_dir at a larger disk")
    if free_mb < 5 * min_free_mb:
        return warn("disk", f"{detail}: a few sessions at most", "free space or use a larger disk")
    return ok("disk", detail)


def service_check(state) -> Check:
    """The vlp-rig service's state, and which hand commands would collide with it."""
    from rig.devices.holders import STOP_SERVICE

    if state.state == "unknown":
        return skip("service", "no systemd here: no service to collide with")
    if state.running:
        return warn("service", f"vlp-rig.service is {state.state} (pid {state.main_pid}) and holds the devices: "
                               f"{HAND_COMMANDS} would collide with it",
                    f"`{STOP_SERVICE}` while working by hand, or talk to it with `vlp-rig ctl`")
    if state.state == "failed":
        return fail("service", "vlp-rig.service failed", "see `journalctl -u vlp-rig -e`, then "
                                                         "`sudo systemctl restart vlp-rig`")
    return ok("service", f"vlp-rig.service is {state.state}: hand commands have the devices to themselves")


def _abi_compatible(built_for: str, running: str) -> bool:
    """Whether modules compiled against numpy `built_for` import under numpy `running`: numpy 1.x
    builds do not run on numpy 2; numpy 2 builds run on 1.25 and later (NumPy's own statement,
    repeated by Debian's numpy 2 transition)."""
    built, run = _version(built_for), _version(running)
    if built[0] < 2:
        return run[0] < 2
    return run >= (1, 25)


def _version(text: str) -> tuple[int, int]:
    parts = (re.findall(r"\d+", text) + ["0", "0"])[:2]
    return int(parts[0]), int(parts[1])


def _read(path: Path) -> str:
    try:
        return path.read_text(errors="replace")
    except OSError:
        return ""
