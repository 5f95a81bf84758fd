"""The docs match `--help`: every `vlp-rig COMMAND ... --flag` that README.md and docs/*.md show
is an option of that command (or of one of its subcommands), so a reader who copies a line never
meets "unrecognized arguments"."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from rig.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
COMMAND = re.compile(r"vlp-rig\s+([a-z][a-z-]*)((?:\s+[^\s`|#]+)*)")


def _options(parser: argparse.ArgumentParser) -> set[str]:
    """The parser's option strings and those of every subcommand below it."""
    found = {o for action in parser._actions for o in action.option_strings}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                found |= _options(sub)
    return found


def _shown_flags():
    for page in PAGES:
        for number, line in enumerate(page.read_text().splitlines(), start=1):
            for command, rest in COMMAND.findall(line):
                for word in rest.split():
                    flag = re.match(r"--[a-z][a-z0-9-]*", word)
                    if flag:
                        yield page.name, number, command, flag.group(0)


def test_every_flag_the_docs_show_is_one_the_command_takes():
    parser = build_parser()
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices
    top = {o for action in parser._actions for o in action.option_strings}
    shown = list(_shown_flags())
    assert len(shown) > 100                       # the pattern finds the docs' commands
    wrong = [f"{page}:{number}: vlp-rig {command} {flag}" for page, number, command, flag in shown
             if command in commands and flag not in _options(commands[command]) | top]
    assert wrong == []
