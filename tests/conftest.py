"""Shared fixtures: the embedded room and camera, and a small camera for fast renders."""

from __future__ import annotations

import numpy as np
import pytest

from rig.model.camera import CameraModel
from rig.model.room import Room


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
