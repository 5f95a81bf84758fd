#!/usr/bin/env python3
"""ruff and mypy held to a baseline that only shrinks: a new finding fails, a fixed one is told.

    tools/lint_baseline.py check     (`make lint`): fail on any finding not in the baseline, list
                                     per file what is left, say when the baseline can shrink
    tools/lint_baseline.py update    (`make lint-baseline`): write today's findings as the
                                     baseline; refused while it would add one, unless --accept-new
                                     (after files moved: the same findings under new paths)

A finding is "TOOL PATH: message" without its line and column, so an edit that only moves code
keeps it matched; the baseline (tools/lint-baseline.txt) holds one line per finding. Both tools
read their settings from pyproject.toml ([tool.ruff], [tool.mypy]). The folders in CLEAN have no
findings and the baseline cannot take any there: add a folder once it is clean.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BASELINE = ROOT / "tools" / "lint-baseline.txt"
HEADER = ("# Findings of ruff and mypy not fixed yet (tools/lint_baseline.py): `make lint` fails on any\n"
          "# other. Fix one, then `make lint-baseline` to shrink this file; never add to it by hand.\n")
CLEAN = ("rig/model/", "rig/capture/")
MYPY_ERROR = re.compile(r"^(?P<path>[^:\s]+):\d+(?::\d+)?: error: (?P<message>.*)$")


class LintFailure(RuntimeError):
    """A linter could not run (not installed, a bad config): not a finding, the check fails."""


def _run(argv: list[str], ok_codes: tuple[int, ...]) -> str:
    result = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True)
    if result.returncode not in ok_codes:
        raise LintFailure(f"{' '.join(argv[2:])} failed (exit {result.returncode}):\n{result.stdout}{result.stderr}")
    return result.stdout


def ruff_findings() -> list[str]:
    """ruff's findings as 'ruff PATH: CODE message' (exit 1 means findings, not failure)."""
    out = _run([sys.executable, "-m", "ruff", "check", "--output-format", "json", "--no-cache", "."], (0, 1))
    return [f"ruff {Path(f['filename']).resolve().relative_to(ROOT).as_posix()}: {f['code']} {f['message']}"
            for f in json.loads(out)]


def mypy_findings() -> list[str]:
    """mypy's errors as 'mypy PATH: message [code]' (its notes left out; 'line N' in a message kept
    apart from line numbers, which change with every edit above)."""
    out = _run([sys.executable, "-m", "mypy", "--no-error-summary", "--no-pretty", "--show-error-codes"], (0, 1))
    found = []
    for line in out.splitlines():
        if match := MYPY_ERROR.match(line):
            message = re.sub(r"\bline \d+", "line N", match["message"])
            found.append(f"mypy {match['path']}: {message}")
    return found


def _in_clean(finding: str) -> bool:
    return finding.split(" ", 1)[1].startswith(CLEAN)


def read_baseline() -> Counter:
    """The baselined findings, less any in a CLEAN folder (there every finding is new)."""
    if not BASELINE.exists():
        return Counter()
    lines = BASELINE.read_text(encoding="utf-8").splitlines()
    return Counter(line for line in lines if line and not line.startswith("#") and not _in_clean(line))


def write_baseline(findings: Counter) -> None:
    BASELINE.write_text(HEADER + "".join(f"{line}\n" for line in sorted(findings.elements())), encoding="utf-8")


def _left_per_file(findings: Counter) -> list[str]:
    """'TOOL PATH  N' for each file with findings, most first."""
    per_file = Counter()
    for line, n in findings.items():
        per_file[line.split(":", 1)[0]] += n
    return [f"  {where}  {n}" for where, n in sorted(per_file.items(), key=lambda item: (-item[1], item[0]))]


def _totals(findings: Counter) -> str:
    tools = Counter()
    for line, n in findings.items():
        tools[line.split(" ", 1)[0]] += n
    return ", ".join(f"{tool} {tools[tool]}" for tool in ("ruff", "mypy"))


def check(current: Counter, baseline: Counter) -> int:
    new, fixed = current - baseline, baseline - current
    if current:
        print(f"lint: left to fix ({_totals(current)}), per file:")
        print("\n".join(_left_per_file(current)))
        print("lint: with line numbers: .venv/bin/ruff check .  and  .venv/bin/mypy")
    if fixed:
        print(f"lint: {sum(fixed.values())} finding(s) of the baseline are fixed: shrink it with `make lint-baseline`")
    if new:
        print(f"lint: {sum(new.values())} new finding(s), not in {BASELINE.relative_to(ROOT)}:", file=sys.stderr)
        print("\n".join(f"  {line}" for line in sorted(new.elements())), file=sys.stderr)
        return 1
    print("lint: clean" if not current else "lint: no new findings")
    return 0


def update(current: Counter, baseline: Counter, accept_new: bool) -> int:
    new = current - baseline
    if clean := sorted(line for line in new.elements() if _in_clean(line)):
        print(f"lint: {', '.join(CLEAN)} must stay clean; fix:", file=sys.stderr)
        print("\n".join(f"  {line}" for line in clean), file=sys.stderr)
        return 1
    if new and not accept_new:
        print(f"lint: the baseline would grow by {sum(new.values())} finding(s); fix them, or after a move "
              "run with --accept-new:", file=sys.stderr)
        print("\n".join(f"  {line}" for line in sorted(new.elements())), file=sys.stderr)
        return 1
    write_baseline(current)
    print(f"lint: baseline written: {_totals(current)} "
          f"({sum((baseline - current).values())} fewer, {sum(new.values())} new)")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("command", choices=("check", "update"))
    parser.add_argument("--accept-new", action="store_true", help="update: let the baseline take new findings")
    args = parser.parse_args(argv)
    try:
        current = Counter(ruff_findings() + mypy_findings())
    except LintFailure as exc:
        print(f"lint: {exc}", file=sys.stderr)
        return 2
    baseline = read_baseline()
    if args.command == "check":
        return check(current, baseline)
    return update(current, baseline, args.accept_new)


if __name__ == "__main__":
    sys.exit(main())
