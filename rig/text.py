"""Numbers as people read them in the command line's output: no "-0.0", sizes in kB or MB as
fits, "1 frame" but "2 frames", "3 min 08 s". No I/O."""

from __future__ import annotations


def number(value: float, digits: int = 1) -> str:
    """`value` with `digits` decimals, never "-0.0" (a tiny negative rounds to plain zero)."""
    rounded = round(float(value), digits)
    return f"{rounded + 0.0 if rounded != 0 else 0.0:.{digits}f}"


def size(n_bytes: int) -> str:
    """A file size: bytes, kB, MB or GB (decimal)."""
    if n_bytes < 1000:
        return f"{n_bytes} B"
    if n_bytes < 1_000_000:
        return f"{n_bytes / 1e3:.1f} kB"
    if n_bytes < 1_000_000_000:
        return f"{n_bytes / 1e6:.1f} MB"
    return f"{n_bytes / 1e9:.1f} GB"


def count(n: int, noun: str, plural: str | None = None) -> str:
    """"1 frame", "3 frames"."""
    return f"{n} {noun if n == 1 else plural or noun + 's'}"


def duration(seconds: float) -> str:
    """A time span as a person reads it: "0.4 s", "12 s", "3 min 08 s", "1 h 02 min"."""
    seconds = max(float(seconds), 0.0)
    if seconds < 10:
        return f"{seconds:.1f} s"
    whole = round(seconds)
    if whole < 60:
        return f"{whole} s"
    if whole < 3600:
        return f"{whole // 60} min {whole % 60:02d} s"
    return f"{whole // 3600} h {whole % 3600 // 60:02d} min"
