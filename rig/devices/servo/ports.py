"""Opening serial ports by pyserial URL: a device path, `loop://`, `socket://host:port`, `spy://...`."""

from __future__ import annotations

from rig.errors import DeviceError


def open_port(url: str, baudrate: int, timeout_s: float = 0.01):
    """An open pyserial port for a device path or URL; DeviceError naming the port if it fails."""
    import serial   # pyserial, imported when a port is really opened

    try:
        return serial.serial_for_url(url, baudrate=baudrate, timeout=timeout_s, write_timeout=1.0)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise DeviceError(f"cannot open serial port {url!r}: {exc}") from exc
