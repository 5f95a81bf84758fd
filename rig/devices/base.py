"""The interfaces every camera and servo backend implements, and the frame a camera returns."""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Iterator

from rig.errors import DeviceError, RigError
from rig.model.clock import sensor_clock_ns  # noqa: F401 - the camera backends' clock

if TYPE_CHECKING:          # numpy only for the annotation: `vlp-rig servo` starts without it
    import numpy as np


class ServoFault(DeviceError):
    """The servo reported a fault (overload, overheating, voltage, pot limit, ...)."""

    def __init__(self, message: str, faults: tuple[str, ...] = ()):
        super().__init__(message)
        self.faults = faults


class AngleOutOfRange(RigError, ValueError):
    """A commanded angle lies outside the servo's position limits."""


class ServoTimeout(DeviceError, TimeoutError):
    """The servo did not reach its target, or did not answer, in time."""


class CameraError(DeviceError):
    """The camera failed to configure or capture."""


class InstallError(DeviceError):
    """The software a device needs is missing or broken (an import fails): retrying cannot mend
    it, only the installation can, so the daemon shows it once and stops retrying."""
    retry = False


@dataclass(frozen=True)
class ServoStatus:
    angle_deg: float
    moving: bool
    in_position: bool
    torque_on: bool
    faults: tuple[str, ...] = ()   # plain-word names, e.g. ("overload",)


@dataclass
class RawFrame:
    """One raw capture: the Bayer mosaic as the sensor gave it, and what is known about it."""
    bayer: np.ndarray              # (H, W) uint16, unpacked, black level not subtracted
    pattern: str                   # e.g. "BGGR", read from the configured format
    black_level: int
    white_level: int
    metadata: dict = field(default_factory=dict)   # picamera2-style keys (ExposureTime, ...)
    dng: bytes | None = None       # the frame as DNG, where the backend makes one


class Servo(ABC):
    """A positional servo that turns the camera about its optical axis."""

    @abstractmethod
    def status(self) -> ServoStatus: ...

    @abstractmethod
    def move_to(self, angle_deg: float, timeout_s: float | None = None) -> float:
        """Command an angle, wait until in position (or raise), return the measured angle."""

    @abstractmethod
    def set_torque(self, on: bool) -> None: ...

    @abstractmethod
    def clear_faults(self) -> None: ...

    @property
    @abstractmethod
    def limits_deg(self) -> tuple[float, float]: ...

    def close(self) -> None:
        """Release the port; safe to call twice."""

    def _check_in_limits(self, angle_deg: float) -> None:
        low, high = self.limits_deg
        if not low <= angle_deg <= high:
            raise AngleOutOfRange(f"{angle_deg:.2f}° is outside the servo's limits {low:.2f}°..{high:.2f}°")

    def _settled_angle(self, measured_deg: float, settle_s: float) -> float:
        """The angle once arrived: after `settle_s`, read again (the horn may still creep)."""
        if not settle_s:
            return measured_deg
        time.sleep(settle_s)
        return self.status().angle_deg

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class Camera(ABC):
    """A raw-capable camera at fixed, manual exposure."""

    @abstractmethod
    def info(self) -> dict:
        """Sensor modes, control limits and the configured raw format."""

    @abstractmethod
    def capture(self) -> RawFrame:
        """One frame whose exposure began after this call (flush), as raw Bayer."""

    def stream(self, *, binning: int = 1, fps: float = 30.0) -> Iterator[RawFrame]:
        """Frames of a live stream (`vlp-rig track`) until the generator is closed: the sensor
        in its `binning` x `binning` mode at `fps`, each frame the newest the camera has (a
        consumer slower than the frame rate misses frames; SensorTimestamp tells how many).
        This default captures still after still; the picamera2 and simulated backends run a
        real video mode."""
        while True:
            yield self.capture()

    def close(self) -> None:
        """Release the camera; safe to call twice."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
