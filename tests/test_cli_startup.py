"""Commands that only talk to a socket, a servo or a file start without OpenCV, numpy or the
pipeline (seconds on a Pi); `vlp-rig --help` still lists every command."""

from __future__ import annotations

import subprocess
import sys

import pytest

from rig.cli import COMMANDS, build_parser



@pytest.mark.parametrize("argv", [["ctl", "--help"], ["servo", "--help"], ["config", "--help"],
                                  ["servo", "status", "--help"], ["-v", "ctl", "status", "--help"]])
def test_light_commands_do_not_import_the_pipeline(argv):
    code = ("import sys, rig.cli\n"
            "try:\n    rig.cli.main(sys.argv[1:])\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in {'cv2', 'numpy', 'onnxruntime', 'tqdm'} "
            "or m.startswith(('rig.vision', 'rig.sim'))))")
    out = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]", f"{argv} imported {out.stdout.splitlines()[-1]}"


def test_the_full_help_lists_every_command():
    parser = build_parser()
    listed = set(parser._subparsers._group_actions[0].choices)
    assert listed == {c for commands in COMMANDS.values() for c in commands}
