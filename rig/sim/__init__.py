"""The simulator: renders what a rolling-shutter camera records of a room of blinking luminaires.

`Simulator(room, camera).render(pose, seed)` returns the raw Bayer frame and its ground truth.
Physics lives in sensor.py (row timing, exposure integration, noise, mosaic) and render.py
(projection of each luminaire through the lens onto the sensor).
"""

from rig.sim.render import Distractor, SceneOptions, SimFrame, Simulator
from rig.sim.sensor import SensorModel

__all__ = ["Distractor", "SceneOptions", "SensorModel", "SimFrame", "Simulator"]
