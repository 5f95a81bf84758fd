"""Where the arduino/ toolchain is missing, a firmware test skips, naming the tools it lacks
(`make test-fast` as a normal user); under `make test` (RIG_REQUIRE_FIRMWARE=1) it fails."""

from __future__ import annotations

from pathlib import Path

import pytest

from rig.devices.servo import twins

NEEDS_THE_UNO_BUILD = """
from rig.devices.servo import twins

def test_needs_the_uno_build(tmp_path, monkeypatch):
    monkeypatch.setattr(twins.shutil, "which", lambda name: None if name.startswith("avr-") else "/bin/" + name)
    twins.ensure_built(tmp_path / "absent.elf", "uno")
"""


def test_a_missing_build_without_its_tools_names_them_and_the_fix(tmp_path, monkeypatch):
    monkeypatch.setattr(twins.shutil, "which", lambda name: None if name == "g++" else f"/usr/bin/{name}")
    with pytest.raises(twins.ToolchainMissing, match=r"absent is not built and `make -C arduino host` needs g\+\+: run tools/ensure-apt"):
        twins.ensure_built(tmp_path / "absent", "host")
    built = tmp_path / "built"
    built.write_bytes(b"")
    assert twins.ensure_built(built, "host") == built       # a build already there needs no tools


@pytest.mark.slow      # a pytest of its own, seconds each
@pytest.mark.parametrize("required, outcome", [("", "skipped"), ("1", "failed")])
def test_the_firmware_test_skips_or_under_make_test_fails(pytester, monkeypatch, required, outcome):
    monkeypatch.setenv("RIG_REQUIRE_FIRMWARE", required)
    pytester.makeconftest(Path(__file__).with_name("conftest.py").read_text())    # the hooks under test
    pytester.makepyfile(NEEDS_THE_UNO_BUILD)
    result = pytester.runpytest_subprocess("-rs", "-p", "no:cacheprovider")
    result.assert_outcomes(**{outcome: 1})
    if outcome == "skipped":
        result.stdout.fnmatch_lines(["*firmware toolchain missing: absent.elf is not built and "
                                     "`make -C arduino uno` needs avr-gcc, avr-g++, avr-size*"])
