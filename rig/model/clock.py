"""The clock of camera frames: libcamera's SensorTimestamp runs on CLOCK_BOOTTIME.

libcamera's control documentation defines SensorTimestamp as nanoseconds on the Linux
CLOCK_BOOTTIME clock, which keeps counting through a suspend while CLOCK_MONOTONIC stops. Every
frame age, stream latency and capture flush in vlp-rig is measured on this one clock, so the
simulated sources stamp their frames with it too. On a Pi that never suspended the two agree.
"""

from __future__ import annotations

import time


def sensor_clock_ns() -> int:
    """Now, in ns, on the clock of SensorTimestamp (CLOCK_BOOTTIME)."""
    return time.clock_gettime_ns(time.CLOCK_BOOTTIME)
