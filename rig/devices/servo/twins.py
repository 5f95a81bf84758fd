"""Each servo backend wired to its simulated twin: the rigs the shared behaviour tests run on.

`open_twin_rig(backend)` starts the twin at the far end of a pty and opens the real backend on it:
- `sim`, `herkulex`: the simulated DRS-0101 (sim_drs0101) on a pty;
- `herkulex-bridge`: the bridge firmware's protocol core built for Linux (arduino/host), between
  the backend's pty and the simulated DRS-0101's;
- `herkulex-bridge@simavr`: the real Uno firmware (the build you flash, SoftwareSerial and all)
  in simavr, its USB serial on the backend's pty and its servo pins bit-banged by the harness to
  the simulated DRS-0101's pty;
- `dynamixel`: a simulated Protocol 2.0 XL430 (sim_dynamixel) on a pty.
`open_firmware_rig()` runs the simulated-servo firmware build in simavr on its own. The bridge
rigs need the arduino/ builds, made here with `make -C arduino` when missing. Usable by hand too.
"""

from __future__ import annotations

import contextlib
import shutil
import subprocess
from pathlib import Path
from typing import Iterator

from rig.devices.servo import open_servo
from rig.errors import DeviceError
from rig.protocols.bridge_spec import SERVO_BAUD

ARDUINO_DIR = Path(__file__).resolve().parents[3] / "arduino"
BRIDGE_HOST = ARDUINO_DIR / "build" / "bridge_host"
BRIDGE_SIM = ARDUINO_DIR / "build" / "bridge_sim"
SIM_FIRMWARE = ARDUINO_DIR / "herkulex_bridge" / "build-sim" / "herkulex_bridge.elf"
UNO_FIRMWARE = ARDUINO_DIR / "herkulex_bridge" / "build-uno" / "herkulex_bridge.elf"


def twin_backends() -> list[str]:
    """Every registered servo backend, plus the bridge with the real Uno firmware under simavr."""
    from rig.devices.registry import names

    return [*names("servo"), "herkulex-bridge@simavr"]


class ToolchainMissing(DeviceError):
    """An arduino/ artifact is not built and this machine lacks the tools to build it."""


# What each `make -C arduino TARGET` needs: commands on PATH, or files the Debian packages install.
_GXX = ("make", "g++")
_UNO = ("make", "avr-gcc", "avr-g++", "avr-size", "/usr/share/arduino/Arduino.mk",
        "/usr/share/arduino/hardware/arduino/avr/cores/arduino/Arduino.h")
BUILD_TOOLS = {
    "check": _GXX,
    "host": _GXX,
    "uno": _UNO,
    "simavr": (*_UNO, "gcc", "/usr/include/simavr/sim_avr.h"),
}


def missing_tools(target: str) -> list[str]:
    """The tools `make -C arduino target` needs that this machine lacks."""
    return [tool for tool in BUILD_TOOLS[target]
            if not (Path(tool).exists() if tool.startswith("/") else shutil.which(tool))]


def ensure_built(artifact: Path, target: str) -> Path:
    """Build an arduino/ artifact with make when it is missing (a source checkout is needed);
    ToolchainMissing, naming what to install, when the tools to build it are not here."""
    if not artifact.exists():
        if not (ARDUINO_DIR / "Makefile").exists():
            raise DeviceError(f"{artifact} is missing and there is no arduino/ source tree to build it")
        if missing := missing_tools(target):
            raise ToolchainMissing(f"{artifact.name} is not built and `make -C arduino {target}` needs "
                                   f"{', '.join(missing)}: run tools/ensure-apt.sh (as root, it installs them)")
        result = subprocess.run(["make", "-s", "-C", str(ARDUINO_DIR), target], capture_output=True, text=True)
        if result.returncode or not artifact.exists():
            raise DeviceError(f"make -C arduino {target} failed:\n{result.stdout[-2000:]}{result.stderr[-2000:]}")
    return artifact


@contextlib.contextmanager
def pty_process(argv: list[str], marker: str = "") -> Iterator[str]:
    """Run a program that prints the pty it serves (after `marker`); stop it afterwards."""
    process = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                               stderr=subprocess.DEVNULL, text=True)
    try:
        for line in process.stdout:
            if line.startswith(marker) and "/dev/" in line:
                yield line[len(marker):].strip()
                return
        raise DeviceError(f"{argv[0]} exited before naming its pty")
    finally:
        process.stdin.close()      # the programs exit when their stdin closes
        try:
            process.wait(timeout=3)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
        process.stdout.close()


@contextlib.contextmanager
def sim_rig(**settings) -> Iterator[tuple]:
    """The `sim` backend owns its twin (`SimServo.twin`)."""
    with open_servo(backend="sim", **settings) as servo:
        yield servo, servo.twin


@contextlib.contextmanager
def herkulex_rig(**settings) -> Iterator[tuple]:
    from rig.devices.servo.sim_drs0101 import SimulatedDRS0101

    with SimulatedDRS0101() as twin, open_servo(backend="herkulex", port=twin.port, **settings) as servo:
        yield servo, twin


@contextlib.contextmanager
def bridge_rig(*, firmware: str = "host", **settings) -> Iterator[tuple]:
    """The bridge's protocol core built for Linux (`host`) or the Uno firmware in simavr (`simavr`)."""
    from rig.devices.servo.sim_drs0101 import SimulatedDRS0101

    with contextlib.ExitStack() as stack:
        # behind the bridge the servo was set to the firmware's servo rate (`vlp-rig servo baud`)
        twin = stack.enter_context(SimulatedDRS0101(baud=SERVO_BAUD))
        if firmware == "simavr":
            elf = ensure_built(UNO_FIRMWARE, "uno")
            harness = ensure_built(BRIDGE_SIM, "simavr")
            port = stack.enter_context(pty_process([str(harness), str(elf), twin.port, str(SERVO_BAUD)],
                                                   marker="PTY "))
        else:
            bridge = ensure_built(BRIDGE_HOST, "host")
            port = stack.enter_context(pty_process([str(bridge), twin.port]))
        servo = stack.enter_context(open_servo(backend="herkulex-bridge", port=port, **settings))
        yield servo, twin


@contextlib.contextmanager
def dynamixel_rig(**settings) -> Iterator[tuple]:
    from rig.devices.servo.sim_dynamixel import SimulatedXL430

    with SimulatedXL430() as twin, \
            open_servo(backend="dynamixel", port=twin.port, baudrate=57600, id=1, **settings) as servo:
        yield servo, twin


def open_twin_rig(backend: str, **settings):
    """(servo, twin) for a registered backend (its registered twin), or `herkulex-bridge@simavr`;
    everything is closed and stopped afterwards."""
    from rig.devices.registry import backend as registered

    if backend == "herkulex-bridge@simavr":
        return bridge_rig(firmware="simavr", **settings)
    return registered("servo", backend).open_twin(**settings)


@contextlib.contextmanager
def open_firmware_rig(**settings):
    """The real Uno firmware (simulated-servo build) under simavr, driven by herkulex-bridge."""
    ensure_built(SIM_FIRMWARE, "simavr")
    harness = ensure_built(BRIDGE_SIM, "simavr")
    with pty_process([str(harness), str(SIM_FIRMWARE)], marker="PTY ") as port:
        with open_servo(backend="herkulex-bridge", port=port, **settings) as servo:
            yield servo, port
