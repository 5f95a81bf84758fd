"""The room file: where each luminaire hangs and at which frequency it blinks.

Format (fixed by the design, TOML):

    [[led]]
    id = "LED13"
    frequency_hz = 1000
    position_m = [0.330, 0.485, 2.710]   # centre of the luminaire, room coordinates
    diameter_m = 0.150

Room coordinates are metres, origin at a floor corner, Z up. Luminaires face straight down.

A ceiling drawn as seen from below (looking up at it) has its x axis the other way round from a
plan seen from above: the same room, mirrored. Such a file says so with one top-level key,

    surveyed_from_below = true    # x as seen looking up at the ceiling (a mirrored plan)

and keeps its coordinates (and the floor points measured the same way) as surveyed: the
positioning solves in the mirrored, right-handed frame (`Room.right_handed`) and reports
positions in the file's own coordinates.

Optional, as `vlp-rig survey solve` writes them: `sigma_m = [sx, sy, sz]` on a luminaire (its
position's 1-sigma uncertainty per axis) and a top-level `[survey]` table saying how the positions
were found (the frame's definition, the scale, the captures); both are kept as read.

Optional, top-level: `camera_height_m = [lo, hi]`, the band of heights above the floor the camera
is mounted within; the pose stage prefers the candidate poses inside it and refuses when none is.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path

import numpy as np
import tomli_w

from rig.errors import ConfigError
from rig.model.text_files import parse_toml, read_text_file

BUILTIN = {"thesis": "thesis_room.toml", "thesis-from-below": "thesis_room_from_below.toml"}
MIRROR_KEY = "surveyed_from_below"
MIRROR_X = np.diag([-1.0, 1.0, 1.0])     # file coordinates <-> the right-handed room they describe
_LED_KEYS: dict[str, type | tuple[type, ...]] = {"id": str, "frequency_hz": (int, float), "position_m": list, "diameter_m": (int, float)}
SIGMA_KEY = "sigma_m"        # optional per luminaire: [sx, sy, sz], 1-sigma of its position
SURVEY_KEY = "survey"        # optional top-level table: how the positions were found
HEIGHT_KEY = "camera_height_m"   # optional top-level [lo, hi]: the camera's mounting heights


@dataclass(frozen=True)
class Led:
    id: str
    frequency_hz: float
    position_m: tuple[float, float, float]
    diameter_m: float
    sigma_m: tuple[float, float, float] | None = None    # 1-sigma of the position, per axis

    @property
    def position(self) -> np.ndarray:
        return np.asarray(self.position_m, dtype=np.float64)


@dataclass(frozen=True)
class Room:
    leds: tuple[Led, ...]
    source: str = "<embedded thesis room>"
    surveyed_from_below: bool = False      # x mirrored: the plan was drawn looking up
    survey: dict | None = field(default=None, compare=False)   # [survey]: how the positions were found
    camera_height_m: tuple[float, float] | None = None   # the band the camera is mounted within

    def right_handed(self) -> "Room":
        """The room in a right-handed frame (x negated when the file was surveyed from below)."""
        return self if not self.surveyed_from_below else self.mirrored()

    def other_handedness(self) -> "Room":
        """The same file read with the other declaration (the mirror-image room)."""
        return Room(self.leds, self.source, not self.surveyed_from_below, camera_height_m=self.camera_height_m)

    def mirrored(self) -> "Room":
        """The mirror image (x -> -x), declared the other way: what the file would be if its
        handedness were the other one."""
        leds = [replace(led, position_m=(-led.position_m[0], *led.position_m[1:])) for led in self.leds]
        return Room(tuple(leds), self.source, not self.surveyed_from_below, camera_height_m=self.camera_height_m)

    def builtin_twin(self) -> str | None:
        """The `builtin:NAME` room that holds these very LEDs declared with the other handedness,
        when one ships (Table 4.4 as printed -> `builtin:thesis-from-below`); else None."""
        for name in BUILTIN:
            other = Room.load(f"builtin:{name}")
            if other.leds == self.leds and other.surveyed_from_below != self.surveyed_from_below:
                return f"builtin:{name}"
        return None

    def by_id(self, led_id: str) -> Led:
        for led in self.leds:
            if led.id == led_id:
                return led
        raise KeyError(led_id)

    @property
    def frequencies(self) -> np.ndarray:
        return np.array([led.frequency_hz for led in self.leds], dtype=np.float64)

    @property
    def positions(self) -> np.ndarray:
        return np.array([led.position_m for led in self.leds], dtype=np.float64)

    def with_leds(self, leds) -> "Room":
        return Room(tuple(leds), self.source, self.surveyed_from_below, self.survey, self.camera_height_m)

    # --- files -------------------------------------------------------------------------------

    @classmethod
    def load(cls, path: str | Path | None = None) -> "Room":
        """Load a room file; None gives the embedded thesis room (Table 4.4), `builtin:NAME` one
        of BUILTIN (`builtin:thesis-from-below`: Table 4.4 as surveyed, which the thesis's
        own frames fit)."""
        if path is None:
            path = "builtin:thesis"
        if str(path).startswith("builtin:"):
            name = str(path).split(":", 1)[1]
            if name not in BUILTIN:
                raise ConfigError(f"{path}: no such built-in room; there are "
                                  + ", ".join(f"builtin:{n}" for n in BUILTIN))
            text = resources.files("rig.data").joinpath(BUILTIN[name]).read_text()
            return cls.parse(text, "<embedded thesis room>" if name == "thesis" else str(path))
        path = Path(path)
        return cls.parse(read_text_file(path, "room file"), str(path))

    @classmethod
    def parse(cls, text: str, source: str = "<room>") -> "Room":
        doc = parse_toml(text, source)
        unknown = set(doc) - {"led", MIRROR_KEY, SURVEY_KEY, HEIGHT_KEY}
        if unknown:
            raise ConfigError(f"{source}: unknown key(s) {sorted(unknown)}; a room file holds [[led]] tables "
                              f"and optionally {MIRROR_KEY} = true, {HEIGHT_KEY} = [lo, hi] and a [{SURVEY_KEY}] table")
        survey = doc.get(SURVEY_KEY)
        if survey is not None and not isinstance(survey, dict):
            raise ConfigError(f"{source}: {SURVEY_KEY}: expected a table, got {survey!r}")
        below = doc.get(MIRROR_KEY, False)
        if not isinstance(below, bool):
            raise ConfigError(f"{source}: {MIRROR_KEY}: expected true or false, got {below!r}")
        entries = doc.get("led")
        if not isinstance(entries, list) or not entries:
            raise ConfigError(f"{source}: no [[led]] entries")
        leds = [_parse_led(entry, f"{source}: led[{i}]") for i, entry in enumerate(entries)]
        _check_unique(leds, source)
        return cls(tuple(leds), source, below, survey, _parse_height_band(doc.get(HEIGHT_KEY), source))

    def dumps(self) -> str:
        head: dict[str, object] = {MIRROR_KEY: True} if self.surveyed_from_below else {}
        if self.camera_height_m is not None:
            head[HEIGHT_KEY] = list(self.camera_height_m)
        if self.survey:
            head[SURVEY_KEY] = self.survey
        return tomli_w.dumps({**head, "led": [_led_doc(led) for led in self.leds]})

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.dumps())


def _led_doc(led: Led) -> dict:
    doc = {"id": led.id, "frequency_hz": led.frequency_hz,
           "position_m": [round(float(v), 6) for v in led.position_m], "diameter_m": led.diameter_m}
    if led.sigma_m is not None:
        doc[SIGMA_KEY] = [round(float(v), 6) for v in led.sigma_m]
    return doc


def _parse_height_band(value, source: str) -> tuple[float, float] | None:
    """The camera's mounting band [lo, hi] in metres above the floor, or None where not stated."""
    if value is None:
        return None
    numbers = isinstance(value, list) and len(value) == 2 and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)
    if not numbers or not 0 <= value[0] <= value[1]:
        raise ConfigError(f"{source}: {HEIGHT_KEY}: expected [lo, hi] in metres with 0 <= lo <= hi, got {value!r}")
    return float(value[0]), float(value[1])


def _parse_sigma(value, where: str) -> tuple[float, float, float] | None:
    if value is None:
        return None
    if (not isinstance(value, list) or len(value) != 3
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0
                       for v in value)):
        raise ConfigError(f"{where}.{SIGMA_KEY}: expected three numbers >= 0 [sx, sy, sz] in metres, got {value!r}")
    sx, sy, sz = (float(v) for v in value)
    return sx, sy, sz


def _parse_led(entry, where: str) -> Led:
    if not isinstance(entry, dict):
        raise ConfigError(f"{where}: must be a table")
    unknown = set(entry) - set(_LED_KEYS) - {SIGMA_KEY}
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {sorted(unknown)}; expected {sorted(_LED_KEYS)} "
                          f"and optionally {SIGMA_KEY}")
    for key, kind in _LED_KEYS.items():
        if key not in entry:
            raise ConfigError(f"{where}.{key}: missing")
        if not isinstance(entry[key], kind) or isinstance(entry[key], bool):
            raise ConfigError(f"{where}.{key}: expected {_kind_name(kind)}, got {entry[key]!r}")
    pos = entry["position_m"]
    if len(pos) != 3 or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in pos):
        raise ConfigError(f"{where}.position_m: expected three numbers [x, y, z] in metres, got {pos!r}")
    if not all(math.isfinite(v) for v in pos):
        raise ConfigError(f"{where}.position_m: not finite: {pos!r}")
    freq = float(entry["frequency_hz"])
    if not (0 < freq < 1e6):
        raise ConfigError(f"{where}.frequency_hz: {freq} Hz is outside (0, 1 MHz)")
    diameter = float(entry["diameter_m"])
    if not (0 < diameter <= 5):
        raise ConfigError(f"{where}.diameter_m: {diameter} m is outside (0, 5] m")
    if not entry["id"]:
        raise ConfigError(f"{where}.id: empty")
    x, y, z = (float(v) for v in pos)
    return Led(entry["id"], freq, (x, y, z), diameter, _parse_sigma(entry.get(SIGMA_KEY), where))


def _check_unique(leds: list[Led], source: str) -> None:
    """IDs and frequencies used once each; counted, so a room of any size is checked at once."""
    ids = Counter(led.id for led in leds)
    dup = sorted(i for i, n in ids.items() if n > 1)
    if dup:
        raise ConfigError(f"{source}: led id(s) {_few(dup)} appear more than once")
    freqs = Counter(led.frequency_hz for led in leds)
    dupf = sorted(f for f, n in freqs.items() if n > 1)
    if dupf:
        raise ConfigError(f"{source}: frequency(ies) {_few(dupf)} Hz used by more than one led; IDs must differ")


def frequency_resolution_hz(row_time_us: float, rows: int) -> float:
    """The closest two blink frequencies can be and still be told apart in one frame of a
    rolling-shutter camera reading `rows` rows `row_time_us` apart: one cycle of difference
    over the whole frame's readout (the Fourier resolution of the longest stripe pattern a
    frame can hold; a luminaire covers fewer rows, so real frames need more)."""
    return 1.0 / (rows * row_time_us * 1e-6)


def check_separable(room: Room, row_time_us: float | None, rows: int, camera_source: str = "the camera") -> None:
    """ConfigError naming the closest pair of the room's frequencies when it is closer than a
    frame of the camera can tell apart (frequency_resolution_hz); nothing to check without a
    row time (the frequencies are then not read at all)."""
    if not row_time_us or len(room.leds) < 2:
        return
    resolution = frequency_resolution_hz(row_time_us, rows)
    ordered = sorted(room.leds, key=lambda led: led.frequency_hz)
    gaps = np.diff([led.frequency_hz for led in ordered])
    k = int(np.argmin(gaps))
    if gaps[k] < resolution:
        a, b = ordered[k], ordered[k + 1]
        raise ConfigError(f"{room.source}: {a.id} ({a.frequency_hz:.10g} Hz) and {b.id} ({b.frequency_hz:.10g} Hz) are "
                          f"{gaps[k]:.4g} Hz apart; no frame of {camera_source} ({rows} rows of {row_time_us:g} µs, "
                          f"{rows * row_time_us * 1e-3:.3g} ms) tells frequencies closer than {resolution:.3g} Hz apart")


def _few(values: list, shown: int = 10) -> str:
    """The first `shown` of a sorted list, and how many more."""
    more = f" and {len(values) - shown} more" if len(values) > shown else ""
    return f"{values[:shown]}{more}"


def _kind_name(kind) -> str:
    if kind is str:
        return "a string"
    if kind is list:
        return "a list"
    return "a number"
