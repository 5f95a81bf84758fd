"""Touchscreen backends behind one small interface (base.Display); `open_display` picks one."""

from __future__ import annotations

from rig.devices.display.base import Display, DisplayCommand, NoDisplay, ScreenView

DEFAULT_PORT = "/dev/serial0"   # the Pi's GPIO UART, where the thesis rig wires the Nextion


def open_display(backend: str, port: str = "", baudrate: int = 9600) -> Display:
    """A display by its [display] backend name; nothing is opened until start()."""
    if backend == "none":
        return NoDisplay()
    if backend == "sim":
        from rig.devices.display.sim import SimDisplay
        return SimDisplay()
    if backend == "nextion":
        from rig.devices.display.nextion import NextionDisplay
        return NextionDisplay(port or DEFAULT_PORT, baudrate)
    raise ValueError(f"unknown display backend {backend!r}")


__all__ = ["Display", "DisplayCommand", "NoDisplay", "ScreenView", "open_display"]
