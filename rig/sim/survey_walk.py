"""A commissioning walk: frames wherever the rig happens to stand, for the self-survey.

The rig is set down at random floor positions at random headings (the servo's), its camera at a
known height give or take the floor's unevenness (±2 mm), the mount level give or take a little.
Each frame sees the luminaires above it; `projected_sightings` gives their projected centres with
the centre noise the pipeline measures (for large walks), and a small share of wrong IDs (a
decoder's mistakes) can be swapped in. Rendering the frames is the scenario's job
(rig.sim.scenarios' Simulator): the thesis-room walk goes through rendered frames and the
Locator.

Rooms: the thesis room, and a larger one of 48 luminaires over 10 x 8 m whose ceiling steps up
by 0.25 m over one end (a bulkhead), so that heights must be estimated, not assumed.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from rig.model.camera import CameraModel
from rig.model.pose import Pose
from rig.model.room import Led, Room
from rig.sim.dataset import ShotSpec
from rig.sim.render import Simulator

HEIGHT_SIGMA_M = 0.002      # the camera's height above the floor, as the floor's unevenness moves it
TILT_SIGMA_DEG = 0.3        # a level mount on a real floor
CENTRE_NOISE_PX = 0.15      # per coordinate: the Locator's centres on the thesis camera's renders


def big_room() -> Room:
    """48 luminaires on an 8 x 6 grid over 10 x 8 m, 1.25 m x 1.33 m apart, 1.00-12.75 kHz in
    250 Hz steps shuffled; the last two columns hang 0.25 m higher (a raised ceiling)."""
    order = np.random.default_rng(48).permutation(48)
    leds = []
    for n in range(48):
        col, row = n % 8, n // 8
        z = 2.95 if col >= 6 else 2.70
        leds.append(Led(f"L{n + 1:02d}", 1000.0 + 250.0 * int(order[n]),
                        (0.625 + 1.25 * col, 0.667 + 1.333 * row, z), 0.150))
    return Room(tuple(leds), "<generated: 48 luminaires over 10 x 8 m, raised at one end>")


def walk_shots(rng: np.random.Generator, count: int, x_range, y_range, camera_height_m: float,
               point: str = "W", height_sigma_m: float = HEIGHT_SIGMA_M,
               tilt_sigma_deg: float = TILT_SIGMA_DEG) -> list[ShotSpec]:
    """`count` frames at random headings, one at a random position in each cell of a grid over
    the ranges (a walk up and down the room, as a person covers it)."""
    (x0, x1), (y0, y1) = x_range, y_range
    cols = max(1, round(np.sqrt(count * (x1 - x0) / (y1 - y0))))
    rows = int(np.ceil(count / cols))
    cells = rng.permutation(rows * cols)[:count]
    shots = []
    for i, cell in enumerate(sorted(cells)):
        row, col = divmod(int(cell), cols)
        position = [x0 + (col + rng.random()) * (x1 - x0) / cols, y0 + (row + rng.random()) * (y1 - y0) / rows,
                    camera_height_m + rng.normal(0, height_sigma_m)]
        heading = float(rng.uniform(0, 360))
        tilt = rng.normal(0, tilt_sigma_deg, 2)
        shots.append(ShotSpec(point, i + 1, Pose.upward(position, heading, float(tilt[0]), float(tilt[1])), heading))
    return shots


def footprint(room: Room, margin_m: float = 0.0):
    """(x range, y range) under the room's luminaires, widened by `margin_m`."""
    pos = room.positions
    return ((pos[:, 0].min() - margin_m, pos[:, 0].max() + margin_m),
            (pos[:, 1].min() - margin_m, pos[:, 1].max() + margin_m))


def projected_sightings(room: Room, camera: CameraModel, pose: Pose, rng: np.random.Generator,
                        centre_noise_px: float = CENTRE_NOISE_PX) -> list[tuple[str, tuple[float, float]]]:
    """(ID, image centre) of each luminaire wholly inside the frame, with centre noise."""
    sim = Simulator(room, camera)
    seen = []
    for led in room.leds:
        if pose.to_camera(led.position[None])[0, 2] <= 0:
            continue
        truth = sim._led_truth(led, pose, 0.0)
        if truth is None or truth.visible_fraction < 0.999:
            continue
        px = np.asarray(truth.center_px, float) + rng.normal(0, centre_noise_px, 2)
        seen.append((led.id, (float(px[0]), float(px[1]))))
    return seen


def with_wrong_ids(sightings: list[tuple[str, tuple]], ids: list[str], rng: np.random.Generator,
                   rate: float) -> tuple[list[tuple[str, tuple]], int]:
    """The sightings with a share `rate` of their IDs swapped for another of the room's (a
    decoder's mistakes), and how many were swapped."""
    out, swapped = [], 0
    for led_id, centre in sightings:
        if rng.random() < rate:
            led_id = str(rng.choice([i for i in ids if i != led_id]))
            swapped += 1
        out.append((led_id, centre))
    return out, swapped


def taped_room(room: Room, rng: np.random.Generator, low_m: float = 0.01, high_m: float = 0.03) -> Room:
    """The room as a tape survey leaves it: each luminaire 1-3 cm off in x, y (a random direction)
    and a few mm in height."""
    leds = []
    for led in room.leds:
        angle, size = rng.uniform(0, 2 * np.pi), rng.uniform(low_m, high_m)
        offset = np.array([size * np.cos(angle), size * np.sin(angle), rng.normal(0, 0.003)])
        x, y, z = (float(v) for v in led.position + offset)
        leds.append(replace(led, position_m=(x, y, z)))
    return room.with_leds(leds)


def rough_room(room: Room, rng: np.random.Generator, sigma_m: float = 0.15) -> Room:
    """A sketch of the room: every luminaire tens of centimetres off in x, y, the height guessed
    to 10 cm (what `survey solve --like` starts from)."""
    guess = float(np.round(room.positions[:, 2].mean(), 1))
    leds = [replace(led, position_m=(led.position_m[0] + float(rng.normal(0, sigma_m)),
                                     led.position_m[1] + float(rng.normal(0, sigma_m)), guess))
            for led in room.leds]
    return room.with_leds(leds)
