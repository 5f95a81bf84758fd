"""The Raspberry Pi install: install.sh refuses what cannot work with one line each, and the
venv it builds resolves, for aarch64, to wheels around each release's apt numpy.

The resolution asks PyPI (pip's own resolver, `--dry-run --report`, for a foreign platform) what
`pip install --constraint numpy==<apt's>` would install on Bookworm (Python 3.11, numpy 1.24.2)
and Trixie (Python 3.13, numpy 2.2.4): it fails if numpy would be replaced or a dependency has
no aarch64 wheel. Without the registry it is skipped, except in CI, where it must run.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
INSTALL = ROOT / "systemd" / "install.sh"

# Each release: its apt Python, apt numpy and glibc (the newest manylinux tag its wheels may carry).
RELEASES = {
    "bookworm": ("3.11", "1.24.2", 36),
    "trixie": ("3.13", "2.2.4", 41),
}


def fake_system(tmp_path: Path, codename: str = "bookworm", python: str = "3.11",
                boot_config: str | None = "camera_auto_detect=1\n") -> dict:
    root = tmp_path / "root"
    (root / "etc").mkdir(parents=True)
    (root / "etc" / "os-release").write_text(f'PRETTY_NAME="Debian"\nVERSION_CODENAME={codename}\n')
    if boot_config is not None:
        (root / "boot" / "firmware").mkdir(parents=True)
        (root / "boot" / "firmware" / "config.txt").write_text(boot_config)
    fake_python = tmp_path / "python3"
    fake_python.write_text(f"#!/bin/sh\necho {python}\n")
    fake_python.chmod(0o755)
    return {**os.environ, "VLP_RIG_ROOT": str(root), "VLP_RIG_PYTHON": str(fake_python), "VLP_RIG_ARCH": "arm64"}


def check(env: dict) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", str(INSTALL), "--check"], env=env, capture_output=True, text=True)


def test_a_64_bit_bookworm_with_the_camera_overlay_passes(tmp_path):
    result = check(fake_system(tmp_path))
    assert result.returncode == 0, result.stderr
    assert "system: bookworm, arm64, Python 3.11, camera overlay in" in result.stdout


@pytest.mark.parametrize("setup, words", [
    ({"arch": "armhf"}, "32-bit Raspberry Pi OS (armhf): install the 64-bit image (arm64)"),
    ({"boot_config": "dtparam=audio=on\n#camera_auto_detect=1\n"}, "no camera overlay in "),
    ({"boot_config": None}, "no /boot/firmware/config.txt"),
    ({"codename": "trixie"}, "trixie ships Python 3.13, but"),
    ({"codename": "bullseye"}, "release 'bullseye' is neither Bookworm nor Trixie"),
])
def test_what_cannot_work_is_refused_with_one_line(tmp_path, setup, words):
    arch = setup.pop("arch", "arm64")
    env = {**fake_system(tmp_path, **setup), "VLP_RIG_ARCH": arch}
    result = check(env)
    assert result.returncode == 1 and result.stdout == ""
    assert len(result.stderr.splitlines()) == 1 and words in result.stderr, result.stderr


def test_the_install_pins_apt_numpy_and_never_builds_the_compiled_wheels():
    script = INSTALL.read_text()
    assert 'echo "numpy==$NUMPY" > "$PREFIX/constraints.txt"' in script
    assert '--constraint "$PREFIX/constraints.txt" --only-binary "$COMPILED"' in script
    assert "python3-numpy python3-simplejpeg" in script


def pi_requirements() -> list[str]:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]


def resolve(release: str, tmp_path: Path) -> dict:
    """pip's report of what the venv would install on that release's aarch64, numpy pinned."""
    python, numpy, glibc = RELEASES[release]
    constraints = tmp_path / "constraints.txt"
    constraints.write_text(f"numpy=={numpy}\n")
    report = tmp_path / f"{release}.json"
    platforms = [f"--platform=manylinux_2_{g}_aarch64" for g in range(17, glibc + 1)] + ["--platform=manylinux2014_aarch64"]
    tag = python.replace(".", "")
    command = [sys.executable, "-m", "pip", "install", "--dry-run", "--ignore-installed", "--quiet",
               "--report", str(report), "--only-binary=:all:", *platforms, f"--python-version={python}",
               "--implementation=cp", f"--abi=cp{tag}", "--constraint", str(constraints), *pi_requirements()]
    # this machine's pip configuration (its indexes, its constraints) is not the Pi's
    env = {**os.environ, "PIP_CONFIG_FILE": os.devnull}
    result = subprocess.run(command, env=env, capture_output=True, text=True, timeout=240)
    if result.returncode and _unreachable(result.stderr) and not os.environ.get("CI"):
        pytest.skip(f"PyPI is unreachable from here: {result.stderr.strip().splitlines()[-1]}")
    assert result.returncode == 0, f"no aarch64 install for {release} around numpy {numpy}:\n{result.stderr[-3000:]}"
    return json.loads(report.read_text())


def _unreachable(stderr: str) -> bool:
    words = ("Network is unreachable", "Temporary failure in name resolution", "Max retries exceeded",
             "ConnectionError", "Could not fetch URL", "NewConnectionError")
    return any(w in stderr for w in words)


@pytest.mark.slow
@pytest.mark.parametrize("release", sorted(RELEASES))
def test_the_pi_venv_resolves_to_aarch64_wheels_around_apt_numpy(release, tmp_path):
    report = resolve(release, tmp_path)
    installs = {item["metadata"]["name"].lower().replace("_", "-"): item for item in report["install"]}
    numpy = RELEASES[release][1]
    assert installs["numpy"]["metadata"]["version"] == numpy, "pip would replace apt's numpy"
    for requirement in pi_requirements():
        name = requirement.split(">")[0].split("=")[0].split("<")[0].strip().lower()
        assert name in installs, f"{name} is not in the resolved install"
    wheels = {name: item["download_info"]["url"].rsplit("/", 1)[-1] for name, item in installs.items()}
    assert all(w.endswith(".whl") for w in wheels.values()), wheels
    assert any("aarch64" in wheels[name] for name in ("opencv-python-headless", "scipy", "onnxruntime"))
