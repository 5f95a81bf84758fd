"""Opening serial ports by pyserial URL: a device path, `loop://`, `socket://host:port`, `spy://...`.

A device path is opened `exclusive=True` (pyserial's flock on the port): a second vlp-rig beside
the service cannot split the replies between two readers; the refusal names the holder.
"""

from __future__ import annotations

from rig.errors import DeviceError


def open_port(url: str, baudrate: int, timeout_s: float = 0.01):
    """An open pyserial port for a device path or URL; DeviceError naming the port if it fails."""
    import serial   # pyserial, imported when a port is really opened

    try:
        return serial.serial_for_url(url, baudrate=baudrate, timeout=timeout_s, write_timeout=1.0, exclusive=True)
    except (serial.SerialException, OSError, ValueError) as exc:
        from rig.devices.holders import serial_busy

        busy = serial_busy(url) if "lock" in str(exc).lower() or "busy" in str(exc).lower() else None
        raise DeviceError(busy or f"cannot open serial port {url!r}: {exc}") from exc
