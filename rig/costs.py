"""What a command will spend, said before it spends it: the disk its frames take, the memory its
rendered frames hold, against what the machine has free; a refusal when they would not fit.

Sizes are upper bounds of what the rig writes: a 16-bit RGB TIFF is 6 bytes a pixel, an
uncompressed DNG 2 (plus their headers, well under a kilobyte a frame beside them), a sidecar a
few kilobytes; a Bayer mosaic held in memory is 2 bytes a pixel.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from rig.errors import ConfigError
from rig.text import size

TIFF_BYTES_PER_PIXEL = 6        # 16-bit RGB
DNG_BYTES_PER_PIXEL = 2         # 16-bit mosaic, uncompressed
SIDECAR_BYTES = 4_000
MOSAIC_BYTES_PER_PIXEL = 2      # uint16 in memory


def frame_bytes(width: int, height: int, dng: bool = True) -> int:
    """On disk: one captured frame's TIFF, DNG (unless not kept) and sidecar."""
    per_pixel = TIFF_BYTES_PER_PIXEL + (DNG_BYTES_PER_PIXEL if dng else 0)
    return width * height * per_pixel + SIDECAR_BYTES


def free_disk(folder: str | Path) -> int:
    """Free bytes where `folder` is (or would be created: its nearest existing parent)."""
    where = Path(folder).absolute()
    probe = next((p for p in (where, *where.parents) if p.exists()), Path("."))
    return shutil.disk_usage(probe).free


def available_memory() -> int | None:
    """Bytes of memory a new allocation can have without swapping (Linux MemAvailable); None
    where the system does not say."""
    try:
        with open("/proc/meminfo") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def disk_cost(folder: str | Path, need: int, what: str, flag: str, hint: str, keep_free: int = 0) -> str:
    """'up to 10.4 GB in captures (52.1 GB free)'; ConfigError naming `flag` when `need` (plus the
    `keep_free` floor) is more than the disk has."""
    free = free_disk(folder)
    if need + keep_free > free:
        floor = f" and {size(keep_free)} kept free" if keep_free else ""
        raise ConfigError(f"{flag}: {what} need up to {size(need)}{floor}, {size(free)} free in {folder}; {hint}")
    return f"up to {size(need)} in {folder} ({size(free)} free)"


def memory_cost(need: int, what: str, hint: str) -> str:
    """'242.4 MB of memory (12.3 GB available)'; ConfigError when more than is available."""
    available = available_memory()
    if available is None:
        return f"{size(need)} of memory"
    if need > available:
        raise ConfigError(f"{what} need {size(need)} of memory, {size(available)} available; {hint}")
    return f"{size(need)} of memory ({size(available)} available)"
