"""The wheel works outside the checkout: built from a copy of the sources, installed into a fresh
venv, its `builtin:led_detector` and `builtin:led_id_small` (models/ as package data) locate a
simulated frame there, run from a folder that is not the checkout."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SOURCES = ("pyproject.toml", "README.md", "rig", "models")


def _run(argv: list, cwd: Path) -> str:
    result = subprocess.run([str(a) for a in argv], cwd=cwd, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, f"{argv[:3]}...: {result.stderr[-3000:]}"
    return result.stdout


@pytest.fixture(scope="module")
def venv(tmp_path_factory) -> Path:
    """A venv holding only the wheel; the dependencies come from this interpreter's site-packages
    by a .pth line (no download), which runs none of their .pth files: the checkout's editable
    finder among them."""
    root = tmp_path_factory.mktemp("wheel")
    src = root / "src"            # a copy: a stale build/ of the checkout cannot reach the wheel
    src.mkdir()
    for name in SOURCES:
        if (REPO / name).is_dir():    # rig/_models stays the link to models/ it is
            shutil.copytree(REPO / name, src / name, symlinks=True, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy(REPO / name, src / name)
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", root / "dist", src], root)
    wheel, = (root / "dist").glob("vlp_rig-*.whl")
    env = root / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", env], root)
    python = env / "bin" / "python"
    _run([sys.executable, "-m", "pip", "--python", python, "install", "--no-deps", "--no-index", "-q", wheel], root)
    purelib = Path(_run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], root).strip())
    deps = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    (purelib / "checkout_deps.pth").write_text("".join(f"{d}\n" for d in sorted(deps)))
    return env


@pytest.mark.slow      # a wheel built and installed, two locates: tens of seconds
def test_the_installed_wheel_locates_with_its_builtin_models_outside_the_checkout(venv, tmp_path):
    python, cli = venv / "bin" / "python", venv / "bin" / "vlp-rig"
    where = json.loads(_run([python, "-c", "import json, rig; from rig.vision.locator_choice import resolve_model; "
                             "print(json.dumps([rig.__file__, str(resolve_model('builtin:led_detector')), "
                             "str(resolve_model('builtin:led_id_small'))]))"], tmp_path))
    for path in where:            # rig and both models from the wheel, none from the checkout
        assert Path(path).is_relative_to(venv) and Path(path).is_file(), path
    _run([cli, "simulate", "--out", "frames", "--points", "6", "--limit", "1", "--no-dng", "--binning", "2"], tmp_path)
    truth = json.loads((tmp_path / "frames" / "truth.jsonl").read_text())
    seen = {led["id"] for led in truth["leds"] if led["visible_fraction"] >= 0.999}
    assert len(seen) >= 4
    for flags in (["--yolo", "builtin:led_detector"], ["--model", "builtin:led_id_small", "--id-mode", "replace"]):
        doc = json.loads(_run([cli, "locate", "--json", *flags, "frames/VLP_6_1.tiff"], tmp_path))
        assert doc["ok"], (flags, doc.get("reason"))
        assert {led["id"] for led in doc["leds"]} >= seen, flags       # the models' own names
        assert np.linalg.norm(np.subtract(doc["position_m"], truth["position_m"])) < 0.01, flags
