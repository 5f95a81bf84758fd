"""The `vlp-rig` command line: one entry point whose subcommands live beside the code they run.

Each module in COMMANDS has `register(subparsers)`, which adds its subcommand(s) and sets
`func(args) -> int` on them. Logs go to stderr; results to stdout. A command line that names a
subcommand registers only that subcommand's module, so `vlp-rig ctl` (a socket client) does not
import OpenCV and the pipeline; `vlp-rig --help` and a misspelt command register them all.
"""

from __future__ import annotations

import argparse
import difflib
import importlib
import logging
import os
import sys

from rig import __version__
from rig.errors import RigError

COMMANDS = {   # module: the subcommands it registers
    "rig.config_cli": ("config",),
    "rig.sim.cli": ("simulate",),
    "rig.vision.cli": ("locate",),
    "rig.bench.cli": ("bench",),
    "rig.track.cli": ("track",),
    "rig.calib.cli": ("calibrate", "survey"),
    "rig.devices.servo.cli": ("servo",),
    "rig.devices.camera.cli": ("camera",),
    "rig.capture.cli": ("session",),
    "rig.learn.cli": ("crops", "label", "train", "train-detector", "eval"),
    "rig.daemon.run": ("run",),
    "rig.daemon.ctl": ("ctl",),
    "rig.daemon.demo": ("demo",),
    "rig.doctor.cli": ("doctor",),
}

log = logging.getLogger("rig")


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser; with `argv` naming a subcommand, only that subcommand's module is imported."""
    parser = argparse.ArgumentParser(prog="vlp-rig", description="Camera-based visible-light positioning rig.")
    parser.add_argument("--version", action="version", version=f"vlp-rig {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in _modules_for(argv):
        importlib.import_module(name).register(sub)
    return parser


def _modules_for(argv: list[str] | None) -> list[str]:
    words = [a for a in (argv or []) if not a.startswith("-")]
    if words:
        chosen = [module for module, commands in COMMANDS.items() if words[0] in commands]
        if chosen:
            return chosen
    return list(COMMANDS)


def _refuse_unknown(parser: argparse.ArgumentParser, argv: list[str], unknown: list[str]) -> None:
    """Exit 2 with the usage of the (sub)command the flags were given to and the nearest flag it has."""
    command = _innermost_parser(parser, argv)
    known = [o for action in command._actions for o in action.option_strings if o.startswith("--")]
    hints = []
    for word in unknown:
        flag = word.split("=", 1)[0]
        near = difflib.get_close_matches(flag, known, n=1, cutoff=0.6) if flag.startswith("-") else []
        hints.append(f"{word} (did you mean {near[0]}?)" if near else word)
    command.error(f"unrecognized arguments: {' '.join(hints)}")


def _innermost_parser(parser: argparse.ArgumentParser, argv: list[str]) -> argparse.ArgumentParser:
    """The parser of the deepest subcommand `argv` names (`calibrate camera`, `servo move`)."""
    words = iter(argv)
    while True:
        choices = next((a.choices for a in parser._actions if isinstance(a, argparse._SubParsersAction)), None)
        chosen = next((choices[w] for w in words if choices and w in choices), None)
        if chosen is None:
            return parser
        parser = chosen


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    # The pipeline's matrices are tiny: a BLAS thread pool costs more than it saves there, and
    # keeps a second core spinning (a Pi's cores are the stream's). Set before numpy loads;
    # OPENBLAS_NUM_THREADS in the environment wins.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    parser = build_parser(argv)
    args, extra = parser.parse_known_args(argv)
    # -v works after the subcommand too (`vlp-rig locate -v DIR`): count it, refuse anything else.
    verbose = [a for a in extra if a == "--verbose" or (len(a) > 1 and a.strip("v") == "-")]
    unknown = [a for a in extra if a not in verbose]
    if unknown:
        _refuse_unknown(parser, argv, unknown)
    args.verbose += sum(1 if a == "--verbose" else len(a) - 1 for a in verbose)
    logging.basicConfig(level=logging.WARNING - 10 * min(args.verbose, 2), stream=sys.stderr,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except RigError as exc:
        print(f"vlp-rig {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"vlp-rig {args.command}: interrupted", file=sys.stderr)
        return 130
