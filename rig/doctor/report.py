"""Check records: one line each (ok, warn or fail, with the fix), JSON, and the exit code."""

from __future__ import annotations

from dataclasses import asdict, dataclass

LEVELS = ("skip", "ok", "warn", "fail")         # in rising order of worry
EXIT_CODES = {"ok": 0, "skip": 0, "warn": 1, "fail": 2}


@dataclass(frozen=True)
class Check:
    name: str               # what was checked, e.g. "servo contact"
    level: str              # one of LEVELS
    detail: str             # what was found
    fix: str = ""           # what to do about it (empty when nothing is to be done)

    def __post_init__(self):
        if self.level not in LEVELS:
            raise ValueError(f"check level {self.level!r} is not one of {LEVELS}")


def ok(name: str, detail: str) -> Check:
    return Check(name, "ok", detail)


def warn(name: str, detail: str, fix: str = "") -> Check:
    return Check(name, "warn", detail, fix)


def fail(name: str, detail: str, fix: str = "") -> Check:
    return Check(name, "fail", detail, fix)


def skip(name: str, detail: str) -> Check:
    return Check(name, "skip", detail)


def worst(checks: list[Check]) -> str:
    return max((c.level for c in checks), key=LEVELS.index, default="ok")


def exit_code(checks: list[Check]) -> int:
    """0 when every check passed (or did not apply), 1 when the worst is a warning, 2 a failure."""
    return EXIT_CODES[worst(checks)]


def line(check: Check, width: int = 18) -> str:
    """`ok    camera            imx219, ...` / `FAIL  servo contact     ...: fix: ...`"""
    tag = check.level.upper() if check.level == "fail" else check.level
    fix = f" -> {check.fix}" if check.fix else ""
    return f"{tag:<5} {check.name:<{width}} {check.detail}{fix}"


def as_json(checks: list[Check]) -> dict:
    return {"worst": worst(checks), "exit_code": exit_code(checks), "checks": [asdict(c) for c in checks]}
