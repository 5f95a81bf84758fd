"""Shared fixtures: the embedded room and camera, and a small camera for fast renders; and the
firmware tests' skip where the arduino/ toolchain is missing (a failure under `make test`)."""

from __future__ import annotations

import os

import numpy as np
import pytest

from rig.devices.servo.twins import ToolchainMissing
from rig.model.camera import CameraModel
from rig.model.room import Room

pytest_plugins = ["pytester"]      # test_firmware_skip runs these hooks in a pytest of its own

# `make test` (CI) sets it: there the firmware must build, and a missing toolchain fails the tests.
FIRMWARE_REQUIRED = os.environ.get("RIG_REQUIRE_FIRMWARE") == "1"


def _skip_without_toolchain():
    """Run a test phase; a firmware build this machine cannot make skips the test, naming the tools."""
    try:
        return (yield)
    except ToolchainMissing as missing:
        if FIRMWARE_REQUIRED:
            raise
        pytest.skip(f"firmware toolchain missing: {missing}")


@pytest.hookimpl(wrapper=True)
def pytest_runtest_setup(item):     # fixtures build what they serve (the simavr firmware)
    return (yield from _skip_without_toolchain())


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item):      # tests open bridge rigs themselves
    return (yield from _skip_without_toolchain())


@pytest.fixture(scope="session")
def room() -> Room:
    return Room.load()


@pytest.fixture(scope="session")
def camera() -> CameraModel:
    return CameraModel.load()


@pytest.fixture(scope="session")
def half_camera(camera) -> CameraModel:
    """The thesis camera 2x2 binned (1640x1232): same optics, a quarter of the pixels."""
    return camera.scaled_to(camera.width // 2, camera.height // 2)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
