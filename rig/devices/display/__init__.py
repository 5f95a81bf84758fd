"""Touchscreen backends behind one small interface (base.Display); `open_display` picks one
by name (port and baudrate as keywords).

The backends (`sim`, `nextion`, `none`) and their simulated twins are registered in
`rig.devices.registry.DISPLAY`.
"""

from __future__ import annotations

import contextlib
from typing import Iterator

from rig.devices import registry
from rig.devices.display.base import Display, DisplayCommand, NoDisplay, ScreenView, SurveyView

DEFAULT_PORT = registry.DISPLAY["nextion"].default_port


def open_display(backend: str = "none", *, port: str = "", baudrate: int = 9600) -> Display:
    """A display by its [display] backend name; nothing is opened until start()."""
    return registry.backend("display", backend).open(port=port, baudrate=baudrate)


def open_none(*, port: str = "", baudrate: int = 9600) -> Display:
    return NoDisplay()


def open_sim(*, port: str = "", baudrate: int = 9600) -> Display:
    from rig.devices.display.sim import SimDisplay
    return SimDisplay()


def open_nextion(*, port: str = "", baudrate: int = 9600) -> Display:
    from rig.devices.display.nextion import NextionDisplay
    return NextionDisplay(port or DEFAULT_PORT, baudrate)


@contextlib.contextmanager
def none_rig() -> Iterator[tuple]:
    """(display, twin): headless has nothing at the far end; it is its own twin."""
    display = NoDisplay()
    yield display, display
    display.close()


@contextlib.contextmanager
def sim_rig() -> Iterator[tuple]:
    """(display, twin): the driver and the emulated screen it owns."""
    from rig.devices.display.sim import SimDisplay

    display = SimDisplay()
    try:
        yield display, display.emulator
    finally:
        display.close()


@contextlib.contextmanager
def nextion_rig() -> Iterator[tuple]:
    """(display, twin): the real `nextion` backend opened on an emulated screen's pty."""
    from rig.devices.display.nextion import NextionDisplay
    from rig.devices.display.sim import emulated_display
    from rig.protocols.nextion_spec import GUI

    emulator = emulated_display(GUI)
    try:
        display = NextionDisplay(emulator.transport.path, GUI.baudrate)
        try:
            yield display, emulator
        finally:
            display.close()
    finally:
        emulator.close()


__all__ = ["Display", "DisplayCommand", "NoDisplay", "ScreenView", "SurveyView", "open_display"]
