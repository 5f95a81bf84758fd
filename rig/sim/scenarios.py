"""Named benchmark scenarios: a room, a camera, scene options and a list of poses each.

Only the room file, the camera file and the scene change between scenarios, never the code that
locates: that is how the bench shows nothing is tuned to the thesis's 150 mm discs or the IMX219.

    thesis-grid     the 12 thesis floor points, a full servo turn each (coarse step; --full: 2°)
    tilted          rig tilted up to ±10° about X and Y, camera 0.2-1.2 m above the floor
    distractors     unmodulated ceiling lamps and glare blobs in the frame
    border          poses where some luminaire is cut by the image border
    ids32           a generated room of 32 LEDs 250 Hz apart (1.00-8.75 kHz)
    thesis-timing   the thesis's camera stack: 18 µs rows, 9 µs exposure (sharp stripes)
    phone40mp       a 40 MP phone-like camera (7296x5472, its own optics and row time)
    small-leds      40 mm point-like LEDs blooming into saturated soft blobs, 3.0-6.5 kHz
    jpeg            frames handed over as 8-bit JPEG (quality 85): block artefacts
    long-exposure   exposure 8 rows (151 µs): soft, low-contrast stripes
    two-leds        the thesis grid under a ceiling of two luminaires (LED7, LED8), located with
                    a level mount declared (the camera looks up within 10°): poses from outlines
    survey-error    frames of the true room, located with the room and camera files a real rig
                    has: LED positions off by a few mm (a tape survey), intrinsics off by a good
                    calibration's error (fx, fy 0.2 %, principal point 1.5 px)

Realistic scenarios (appearance and keying measured on the real thesis frame, see appearance.py):
    thesis-ring     the thesis room with ring/hotspot downlights (RingLuminaire) keyed with 30 µs
                    edges, duty 30-70 % and +-0.3 % clock error, today's camera stack (18.9 µs
                    rows, 75.6 µs exposure), raw frames
    centred-crop    the same luminaires as the thesis stored its frames: its 9 µs exposure, the
                    Pi ISP's tone curve and sharpening, 8-bit RGB cut to 3264x2464 from the
                    3280x2464 sensor (a centred 8 px border); the locator gets the 3280 camera
    phone-bare-leds a Nokia Lumia 1020 JPEG (7712x4352, 21.0 µs rows, 60 µs exposure, phone ISP,
                    4:2:0 chroma) of five bare 5 cm LEDs 2.46 m up, 2.0-4.0 kHz, blooming
    mirrored-survey the thesis room as it really is, located with its survey seen from below
                    (the room file's x is the mirror, x -> -x, of the real one)
    phone-portrait  phone-bare-leds stored portrait (4352x7712), turned 270° and 90° in turn
    phone-distractors phone-bare-leds with a lit window, a bare fitting, a lamp and two glints,
                    all unmodulated
    three-leds      the thesis grid with three luminaires lit (P3P's candidates, a level mount)

`build(name, quick=..., full=...)` returns a Scenario; `frames()` renders its frames lazily.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from rig.imaging.raw import tiff_bytes
from rig.model.camera import CameraModel
from rig.model.points import CAMERA_HEIGHT_M, THESIS_POINTS
from rig.model.pose import Pose
from rig.model.room import Led, Room
from rig.sim.appearance import BareLed, RingLuminaire
from rig.sim.isp import IspModel, centred_crop, develop, encode_jpeg
from rig.sim.ook import OokModel
from rig.sim.render import Distractor, SceneOptions, SimFrame, Simulator, camera_window
from rig.sim.sensor import SensorModel
from rig.sim.shots import ShotSpec, grid_shots

NAMES = ("thesis-grid", "tilted", "distractors", "border", "ids32", "thesis-timing",
         "phone40mp", "small-leds", "jpeg", "long-exposure", "survey-error",
         "thesis-ring", "centred-crop", "phone-bare-leds", "mirrored-survey", "two-leds",
         "phone-portrait", "phone-distractors", "three-leds")
QUICK_NAMES = ("thesis-grid", "ids32", "jpeg")


@dataclass
class Scenario:
    name: str
    description: str
    room: Room
    camera: CameraModel
    shots: list[ShotSpec]
    scene: SceneOptions = field(default_factory=SceneOptions)
    glare_per_frame: int = 0          # glare blobs placed at random in each frame
    delivery: str = "raw"             # how frames reach the locator: "raw" mosaic, "jpeg", "isp"
    jpeg_quality: int = 85
    isp: IspModel | None = None       # delivery "isp": the camera's image pipeline
    crop: tuple[int, int] | None = None   # delivery "isp": a centred cut to (width, height)
    sensor: SensorModel | None = None
    seed: int = 0
    told_room: Room | None = None       # what the locator is given, where it differs from the truth
    told_camera: CameraModel | None = None
    mount_tilt_deg: float = 60.0        # the mounting declared to the locator (its max_tilt_deg)
    told_uncertainty: dict = field(default_factory=dict)   # how well the told files are known (Locator keys)
    stored_turns: tuple[int, ...] = ()  # delivered frames stored turned (np.rot90 k), one per shot in turn

    @property
    def locator_room(self) -> Room:
        return self.told_room or self.room

    @property
    def locator_camera(self) -> CameraModel:
        return self.told_camera or self.camera

    def simulator(self, index: int = 0) -> Simulator:
        scene = self.scene
        if self.glare_per_frame:
            rng = np.random.default_rng(self.seed * 7919 + index)
            glare = tuple(Distractor("glare", float(rng.uniform(0.3, 0.6)),
                                     center_px=(float(rng.uniform(0, self.camera.width)),
                                                float(rng.uniform(0, self.camera.height))),
                                     sigma_px=float(rng.uniform(0.02, 0.05) * self.camera.width))
                          for _ in range(self.glare_per_frame))
            scene = replace(scene, distractors=scene.distractors + glare)
        return Simulator(self.room, self.camera, self.sensor, scene=scene)

    def render(self, index: int) -> SimFrame:
        return self.simulator(index).render(self.shots[index].pose, seed=self.seed * 1_000_003 + index)

    def frames(self):
        for i in range(len(self.shots)):
            yield self.shots[i], self.render(i)

    @property
    def image_suffix(self) -> str:
        if self.delivery == "raw":
            return "raw"
        return "jpg" if self.delivery == "jpeg" or (self.isp and self.isp.jpeg_quality) else "tiff"

    def deliver(self, frame: SimFrame) -> np.ndarray | None:
        """The image the locator reads: None for the raw mosaic (frame.bayer), else 8-bit RGB
        (BGR for the plain "jpeg" delivery, as the bench has always handed it over)."""
        if self.delivery == "raw":
            return None
        image = self._delivered(frame)
        k = self.stored_turn(frame)
        return image if image is None or k == 0 else np.ascontiguousarray(np.rot90(image, k))

    def stored_turn(self, frame: SimFrame) -> int:
        """How the delivered image of `frame` is stored turned (np.rot90's k; 0: as rendered)."""
        if not self.stored_turns:
            return 0
        index = next((i for i, shot in enumerate(self.shots) if shot.pose is frame.pose), 0)
        return self.stored_turns[index % len(self.stored_turns)]

    def _delivered(self, frame: SimFrame) -> np.ndarray | None:
        if self.delivery == "jpeg":
            ok, buf = cv2.imencode(".jpg", (frame.demosaic() >> 8).astype(np.uint8)[:, :, ::-1],
                                   [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
            return cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
        image, encoded = self._developed(frame)
        if encoded is None:
            return image
        return cv2.imdecode(np.frombuffer(encoded, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1].copy()

    def delivered_file(self, frame: SimFrame) -> bytes:
        """The file a camera of this scenario writes (delivery "isp"): its JPEG, else an 8-bit TIFF."""
        image, encoded = self._developed(frame)
        return encoded if encoded is not None else tiff_bytes(image)

    def _developed(self, frame: SimFrame) -> tuple[np.ndarray, bytes | None]:
        if self.delivery != "isp":
            raise ValueError(f"delivery {self.delivery!r} has no image pipeline; expected isp")
        isp = self.isp or IspModel()
        image = develop(frame.demosaic(), replace(isp, jpeg_quality=None))
        if self.crop:
            image = centred_crop(image, *self.crop)       # a converter cuts, then encodes
        return image, (encode_jpeg(image, isp) if isp.jpeg_quality else None)

    def truth_json(self, frame: SimFrame, image: str) -> dict:
        """The frame's truth in the coordinates of the delivered image (a crop shifts them, a
        turn turns them)."""
        truth = self._truth_json(frame, image)
        k = self.stored_turn(frame)
        if k:
            from rig.model.turns import sensor_to_stored, stored_box
            size = (self.camera.width, self.camera.height)
            for led in truth["leds"]:
                led["center_px"] = [float(v) for v in sensor_to_stored(np.array([led["center_px"]]), k, size)[0]]
                led["bbox"] = list(stored_box(led["bbox"], k, size))
        return truth

    def _truth_json(self, frame: SimFrame, image: str) -> dict:
        truth = frame.truth_json(image)
        if self.delivery == "isp" and self.crop:
            cut = cropped_camera(self.camera, *self.crop)
            sim = Simulator(self.room, cut)
            leds = []
            for led in frame.leds:
                seen = sim._led_truth(self.room.by_id(led.id), frame.pose, led.phase)
                if seen is not None:
                    seen.duty, seen.true_frequency_hz = led.duty, led.true_frequency_hz
                    leds.append(seen.to_json())
            truth["leds"] = leds
        return truth


def build(name: str, *, quick: bool = False, full: bool = False, seed: int = 0,
          points: list[str] | None = None) -> Scenario:
    """The scenario called `name`; quick: a handful of frames, full: the thesis's 2° step;
    points: the thesis-grid floor points to use (default all 12)."""
    makers = {"thesis-grid": _thesis_grid, "tilted": _tilted, "distractors": _distractors,
              "border": _border, "ids32": _ids32, "thesis-timing": _thesis_timing,
              "phone40mp": _phone, "small-leds": _small_leds, "jpeg": _jpeg,
              "long-exposure": _long_exposure, "survey-error": _survey_error,
              "thesis-ring": _thesis_ring, "centred-crop": _centred_crop,
              "phone-bare-leds": _phone_bare_leds, "mirrored-survey": _mirrored_survey,
              "two-leds": _two_leds, "phone-portrait": _phone_portrait,
              "phone-distractors": _phone_distractors, "three-leds": _three_leds}
    if name not in makers:
        raise ValueError(f"unknown scenario {name!r}; known: {', '.join(NAMES)}")
    scenario = makers[name](quick, full, np.random.default_rng(seed + NAMES.index(name)))
    if points and name == "thesis-grid":
        scenario.shots = grid_shots(2.0 if full else 80.0, points)
        if quick:
            scenario.shots = scenario.shots[:3]
    scenario.seed = seed
    return scenario


# --- rooms and cameras ----------------------------------------------------------------------

def thesis_room() -> Room:
    return Room.load()


def thesis_camera() -> CameraModel:
    return CameraModel.load()


def ids32_room(spacing_m: float = 0.6) -> Room:
    """32 LEDs on an 8 x 4 grid, 1000 + 250 k Hz, neighbours in space far apart in frequency."""
    order = np.random.default_rng(32).permutation(32)
    leds = []
    for n in range(32):
        col, row = n % 8, n // 8
        freq = 1000.0 + 250.0 * int(order[n])
        leds.append(Led(f"L{n + 1:02d}", freq, (0.4 + col * spacing_m, 0.4 + row * spacing_m, 2.71), 0.150))
    return Room(tuple(leds), "<generated: 32 IDs 250 Hz apart>")


def small_led_room() -> Room:
    """The thesis layout with 40 mm point-like LEDs at 3.0-6.5 kHz (a small spot needs short stripes)."""
    base = thesis_room()
    freqs = [3000.0 + 500.0 * i for i in range(len(base.leds))]
    return Room(tuple(Led(led.id, f, led.position_m, 0.040) for led, f in zip(base.leds, freqs)),
                "<generated: small LEDs>")


def phone_camera() -> CameraModel:
    """A 40 MP phone main camera: 7296x5472, ~69° horizontal field, 22 ms readout, 1/16000 s."""
    w, h = 7296, 5472
    matrix = np.array([[5300.0, 0, (w - 1) / 2 + 3.0], [0, 5300.0, (h - 1) / 2 - 2.0], [0, 0, 1]])
    return CameraModel(matrix, np.array([0.03, -0.05, 0.0, 0.0, 0.0]), w, h, row_time_us=22000 / h,
                       exposure_us=62.5, source="<generated: 40 MP phone camera>")


# --- poses ----------------------------------------------------------------------------------

def _grid_span():
    pts = np.array(list(THESIS_POINTS.values()))
    return pts[:, 0].min(), pts[:, 0].max(), pts[:, 1].min(), pts[:, 1].max()


def footprint(room: Room, margin_m: float = 0.0):
    """(x range, y range) under the room's LEDs, widened by `margin_m`."""
    pos = np.array([led.position_m for led in room.leds])
    x0, x1, y0, y1 = pos[:, 0].min(), pos[:, 0].max(), pos[:, 1].min(), pos[:, 1].max()
    return (x0 - margin_m, x1 + margin_m), (y0 - margin_m, y1 + margin_m)


def random_shots(rng, count: int, x_range, y_range, height_range=(CAMERA_HEIGHT_M, CAMERA_HEIGHT_M),
                 tilt_deg: float = 0.0, point: str = "R") -> list[ShotSpec]:
    shots = []
    for i in range(count):
        pos = [rng.uniform(*x_range), rng.uniform(*y_range), rng.uniform(*height_range)]
        roll = float(rng.uniform(0, 320))
        tilt = rng.uniform(-tilt_deg, tilt_deg, 2) if tilt_deg else (0.0, 0.0)
        shots.append(ShotSpec(point, i + 1, Pose.upward(pos, roll, float(tilt[0]), float(tilt[1])), roll))
    return shots


def _count(quick: bool, normal: int) -> int:
    return 3 if quick else normal


def _thesis_grid(quick, full, rng) -> Scenario:
    step = 2.0 if full else 80.0
    shots = grid_shots(step)
    if quick:
        shots = [shots[i] for i in rng.choice(len(shots), 3, replace=False)]
    return Scenario("thesis-grid", f"12 thesis points, servo step {step:g}°", thesis_room(), thesis_camera(), shots)


def _two_leds(quick, full, rng) -> Scenario:
    scenario = _thesis_grid(quick, full, rng)
    room = thesis_room()
    two = room.with_leds([room.by_id("LED7"), room.by_id("LED8")])
    return replace(scenario, name="two-leds", description=f"{scenario.description}, 2 luminaires, level mount",
                   room=two, mount_tilt_deg=10.0)


def _tilted(quick, full, rng) -> Scenario:
    x0, x1, y0, y1 = _grid_span()
    shots = random_shots(rng, _count(quick, 20), (x0, x1), (y0, y1), (0.2, 1.2), tilt_deg=10.0)
    return Scenario("tilted", "tilt ±10°, height 0.2-1.2 m", thesis_room(), thesis_camera(), shots)


def _distractors(quick, full, rng) -> Scenario:
    x0, x1, y0, y1 = _grid_span()
    lamps = (Distractor("lamp", 0.6, position_m=(0.93, 0.49, 2.71), diameter_m=0.2),
             Distractor("lamp", 0.5, position_m=(2.1, 1.3, 2.71), diameter_m=0.25),
             Distractor("lamp", 0.7, position_m=(2.1, 2.08, 2.71), diameter_m=0.15))
    shots = random_shots(rng, _count(quick, 16), (x0, x1), (y0, y1))
    return Scenario("distractors", "3 unmodulated lamps + 2 glare blobs per frame", thesis_room(),
                    thesis_camera(), shots, SceneOptions(distractors=lamps), glare_per_frame=2)


CUT_FRACTIONS = (0.34, 0.85)     # "cut by the border": this share of a luminaire inside the frame


def cut_shots(room: Room, camera: CameraModel, rng, count: int, x_range, y_range, point: str = "B",
              min_shown: int = 4, **pose_options) -> list[ShotSpec]:
    """`count` random poses (random_shots' options) where some luminaire is cut by the border
    (CUT_FRACTIONS of it inside the frame) and at least `min_shown` are a third or more inside."""
    sim = Simulator(room, camera)
    lo, hi = CUT_FRACTIONS
    shots = []
    while len(shots) < count:
        shot = random_shots(rng, 1, x_range, y_range, **pose_options)[0]
        fractions = [t.visible_fraction for t in
                     (sim._led_truth(led, shot.pose, 0.0) for led in room.leds) if t is not None]
        if any(lo <= f <= hi for f in fractions) and sum(f >= 1 / 3 for f in fractions) >= min_shown:
            shots.append(ShotSpec(point, len(shots) + 1, shot.pose, shot.servo_deg))
    return shots


def _border(quick, full, rng) -> Scenario:
    room, camera = thesis_room(), thesis_camera()
    x0, x1, y0, y1 = _grid_span()
    shots = cut_shots(room, camera, rng, _count(quick, 16), (x0 - 0.3, x1 + 0.3), (y0 - 0.3, y1 + 0.3))
    return Scenario("border", "some luminaire 34-85 % inside the frame", room, camera, shots)


def _ids32(quick, full, rng) -> Scenario:
    shots = random_shots(rng, _count(quick, 16), (1.2, 3.6), (0.9, 1.4))
    return Scenario("ids32", "32 IDs 250 Hz apart (generated room)", ids32_room(), thesis_camera(), shots)


def _thesis_timing(quick, full, rng) -> Scenario:
    x0, x1, y0, y1 = _grid_span()
    shots = random_shots(rng, _count(quick, 16), (x0, x1), (y0, y1))
    return Scenario("thesis-timing", "18 µs rows, 9 µs exposure", thesis_room(),
                    thesis_camera().with_timing(18.0, 9.0), shots)


def _phone(quick, full, rng) -> Scenario:
    x0, x1, y0, y1 = _grid_span()
    shots = random_shots(rng, 2 if quick else 4, (x0, x1), (y0, y1))
    return Scenario("phone40mp", "40 MP phone camera, 4.0 µs rows, 62.5 µs exposure", thesis_room(),
                    phone_camera(), shots)


def _small_leds(quick, full, rng) -> Scenario:
    x0, x1, y0, y1 = _grid_span()
    shots = random_shots(rng, _count(quick, 16), (x0, x1), (y0, y1))
    return Scenario("small-leds", "40 mm LEDs, bloom (PSF 2.5 px), saturated cores", small_led_room(),
                    thesis_camera(), shots, SceneOptions(peak_level=1.6, blur_sigma_px=2.5))


def _jpeg(quick, full, rng) -> Scenario:
    x0, x1, y0, y1 = _grid_span()
    shots = random_shots(rng, _count(quick, 16), (x0, x1), (y0, y1))
    return Scenario("jpeg", "8-bit JPEG, quality 85", thesis_room(), thesis_camera(), shots, delivery="jpeg")


def _long_exposure(quick, full, rng) -> Scenario:
    x0, x1, y0, y1 = _grid_span()
    camera = thesis_camera()
    shots = random_shots(rng, _count(quick, 16), (x0, x1), (y0, y1))
    return Scenario("long-exposure", "exposure 8 rows (151 µs)", thesis_room(),
                    camera.with_timing(exposure_us=8 * camera.row_time_us), shots)


def _survey_error(quick, full, rng) -> Scenario:
    x0, x1, y0, y1 = _grid_span()
    room, camera = thesis_room(), thesis_camera()
    shots = random_shots(rng, _count(quick, 16), (x0, x1), (y0, y1))
    taped = room.with_leds(replace(led, position_m=tuple(float(v) for v in led.position + rng.normal(0, [0.003, 0.003, 0.002])))
                           for led in room.leds)
    k = camera.matrix.copy()
    k[0, 0] *= 1 + rng.normal(0, 0.002)
    k[1, 1] *= 1 + rng.normal(0, 0.002)
    k[:2, 2] += rng.normal(0, 1.5, 2)
    focal_sigma = 0.002 * float(camera.matrix[0, 0])
    return Scenario("survey-error", "LEDs surveyed to ~3 mm, intrinsics calibrated to ~0.2 %", room, camera, shots,
                    told_room=taped, told_camera=replace(camera, matrix=k),
                    told_uncertainty={"survey_sigma_m": 0.003,
                                      "intrinsics_sigma_px": (focal_sigma, focal_sigma, 1.5, 1.5)})


# --- realistic scenarios --------------------------------------------------------------------

# The keying seen in VLP_11_8.tiff (18.9 µs rows, 9 µs exposure; outer face of LED8 and LED14):
# stripe edges 2.3-3.0 rows from 10 % to 90 %, of which the optics' blur alone makes ~2 and the
# 9 µs window ~0.4, leaving ~30 µs ramps (this model renders 1.9-3.5 rows there); duty at half
# level 0.37-0.50. Drivers elsewhere, as the issue measured them: duty 30-70 %, clocks +-0.3 %.
REAL_OOK = OokModel(rise_us=30.0, fall_us=30.0, duty_range=(0.30, 0.70), frequency_error=0.003)

# The Pi ISP behind the thesis's stored 8-bit frames, measured on VLP_11_8.tiff: clipped highlights
# land at 183-200 (white_out 0.72), the background is crushed to 0-1 (black_crush), edges show
# sharpening halos (amount 0.5); face noise ~4 DN (robust, 8-bit) at the 9 µs exposure's high
# analogue gain (conversion gain 2 DN/e- here reproduces it).
THESIS_ISP = IspModel(gamma=2.2, white_out=0.72, black_crush=0.004, sharpen_amount=0.5)
THESIS_HIGH_GAIN = SensorModel(conversion_gain_dn_per_e=2.0)

# A phone's pipeline: denoise, gamma, strong sharpening, JPEG with 4:2:0 chroma.
PHONE_BARE_LED = BareLed(core_gain=18.0, core_scale_m=0.0025, tail_gain=0.26, tail_scale_m=0.008,
                         bloom_fraction=0.0)
PHONE_ISP = IspModel(gamma=2.2, white_out=1.0, black_crush=0.002, denoise_sigma_px=0.8,
                     sharpen_amount=0.8, sharpen_sigma_px=1.5, jpeg_quality=90, chroma_420=True)


def mirrored_room(room: Room) -> Room:
    """The room with x -> -x: what a survey seen from below makes of the real ceiling."""
    return room.with_leds(replace(led, position_m=(-led.position_m[0], led.position_m[1], led.position_m[2]))
                          for led in room.leds)


def cropped_camera(camera: CameraModel, width: int, height: int) -> CameraModel:
    """The camera of a centred width x height cut: the principal point moves by the border."""
    return camera_window(camera, (camera.width - width) // 2, (camera.height - height) // 2, width, height)


def lumia_room() -> Room:
    """Five bare 5 cm LEDs 2.46 m above the phone: the corners of a 0.71 x 0.74 m rectangle and its
    centre, 2.0-4.0 kHz in 500 Hz steps (centre 3.0 kHz; diagonal neighbours far apart)."""
    cx, cy, z = 1.0, 1.0, 2.46
    corners = [(-1, -1, 2000.0), (1, -1, 3500.0), (1, 1, 2500.0), (-1, 1, 4000.0)]
    leds = [Led(f"P{i + 1}", f, (cx + sx * 0.355, cy + sy * 0.370, z), 0.050) for i, (sx, sy, f) in enumerate(corners)]
    leds.append(Led("P5", 3000.0, (cx, cy, z), 0.050))
    return Room(tuple(leds), "<generated: five bare LEDs, phone rig>")


def lumia_camera() -> CameraModel:
    """A Nokia Lumia 1020 in its 16:9 mode: 7712x4352, 21.0 µs rows, 60 µs exposure.

    Focal length 5400 px (~71° across, its 26 mm-equivalent lens in 16:9): a 5 cm LED 2.46 m up is
    110 px across, ~115 px with its bloom, as the issue measured on the real phone frames.
    """
    w, h = 7712, 4352
    matrix = np.array([[5400.0, 0, (w - 1) / 2 - 4.0], [0, 5400.0, (h - 1) / 2 + 3.0], [0, 0, 1]])
    return CameraModel(matrix, np.array([0.05, -0.12, 0.0, 0.0, 0.04]), w, h, row_time_us=21.0,
                       exposure_us=60.0, source="<generated: Nokia Lumia 1020>")


def _thesis_ring(quick, full, rng) -> Scenario:
    x0, x1, y0, y1 = _grid_span()
    shots = random_shots(rng, _count(quick, 16), (x0, x1), (y0, y1))
    # At 75.6 µs (8x the thesis's 9 µs) the face sits at ~0.3 of full scale; the hotspot clips.
    scene = SceneOptions(peak_level=0.35, appearance=RingLuminaire(), ook=replace(REAL_OOK, seed=1))
    return Scenario("thesis-ring", "ring/hotspot downlights, 30 µs edges, duty 30-70 %, clocks +-0.3 %",
                    thesis_room(), thesis_camera(), shots, scene)


def _centred_crop(quick, full, rng) -> Scenario:
    x0, x1, y0, y1 = _grid_span()
    shots = random_shots(rng, _count(quick, 16), (x0, x1), (y0, y1))
    camera = thesis_camera().with_timing(18.904, 9.0)
    # face at ~0.4 of the clipped hotspot in 8-bit, as on VLP_11_8.tiff (see appearance.py)
    scene = SceneOptions(peak_level=0.2, ambient_level=0.0005, appearance=RingLuminaire(),
                         ook=replace(REAL_OOK, seed=2))
    return Scenario("centred-crop", "thesis-stored frames: 9 µs, Pi ISP, 8-bit, 3264 cut from 3280",
                    thesis_room(), camera, shots, scene, delivery="isp", isp=THESIS_ISP,
                    crop=(3264, 2464), sensor=THESIS_HIGH_GAIN)


def _phone_bare_leds(quick, full, rng) -> Scenario:
    shots = []
    for i in range(2 if quick else 6):                  # hand-held below the rectangle, +-4° tilt
        pos = [1.0 + rng.uniform(-0.25, 0.25), 1.0 + rng.uniform(-0.25, 0.25), rng.uniform(-0.03, 0.03)]
        tilt = rng.uniform(-4, 4, 2)
        shots.append(ShotSpec("L", i + 1, Pose.upward(pos, float(rng.uniform(0, 360)), *map(float, tilt))))
    # peaked as the real Lumia frames show them (see BareLed): a clipped core ~25 px across in
    # light that falls off over the whole 5 cm
    scene = SceneOptions(peak_level=0.5, ambient_level=0.002, blur_sigma_px=1.2, appearance=PHONE_BARE_LED,
                         ook=OokModel(rise_us=10.0, fall_us=10.0, duty_range=(0.30, 0.70),
                                      frequency_error=0.003, seed=3))
    return Scenario("phone-bare-leds", "Lumia 1020 JPEG, five bare 5 cm LEDs blooming, 2.0-4.0 kHz",
                    lumia_room(), lumia_camera(), shots, scene, delivery="isp", isp=PHONE_ISP)


def _phone_portrait(quick, full, rng) -> Scenario:
    """phone-bare-leds stored portrait: turned a quarter clockwise and counter-clockwise in turn
    (a tool that turns a phone's frames upright, or a camera mounted sideways)."""
    scenario = _phone_bare_leds(quick, full, rng)
    return replace(scenario, name="phone-portrait", stored_turns=(3, 1),
                   description=f"{scenario.description}, stored portrait (4352x7712), turned 270° and 90° in turn")


def _phone_distractors(quick, full, rng) -> Scenario:
    """phone-bare-leds with unmodulated lights around the rig: a lit window far off, fittings,
    a lamp, and glints (glare) in the frame."""
    scenario = _phone_bare_leds(quick, full, rng)
    extras = (Distractor("lamp", 0.35, position_m=(1.0 + 0.9, 1.0 + 0.2, 2.46), diameter_m=0.30),  # a window's pane
              Distractor("lamp", 2.0, position_m=(1.0 - 0.75, 1.0 - 0.1, 2.46), diameter_m=0.04),  # a bare fitting
              Distractor("lamp", 0.8, position_m=(1.0 + 0.1, 1.0 - 0.8, 2.46), diameter_m=0.12))   # a lamp
    scene = replace(scenario.scene, distractors=extras)
    return replace(scenario, name="phone-distractors", scene=scene, glare_per_frame=2,
                   description=f"{scenario.description}, a window, a fitting, a lamp and 2 glints unmodulated")


def _three_leds(quick, full, rng) -> Scenario:
    """Three luminaires lit (LED7, LED8, LED14), the camera level (within 2°) where all three are
    in view: P3P's solutions, told apart by the outlines and the level mount. The locator is
    given the whole room."""
    room = thesis_room()
    three = room.with_leds([room.by_id("LED7"), room.by_id("LED8"), room.by_id("LED14")])
    camera = thesis_camera()
    sim = Simulator(three, camera)
    shots = []
    while len(shots) < _count(quick, 16):
        (shot,) = random_shots(rng, 1, (0.8, 1.3), (1.1, 1.6), tilt_deg=2.0)
        truths = [sim._led_truth(led, shot.pose, 0.0) for led in three.leds]
        if all(t is not None and t.visible_fraction == 1.0 for t in truths):
            shots.append(replace(shot, iteration=len(shots) + 1))
    return Scenario("three-leds", "3 luminaires lit, all in view, level within 2°", three, camera, shots,
                    told_room=room, mount_tilt_deg=10.0)


def _mirrored_survey(quick, full, rng) -> Scenario:
    x0, x1, y0, y1 = _grid_span()
    surveyed = thesis_room()
    real = mirrored_room(surveyed)
    shots = random_shots(rng, _count(quick, 16), (-x1, -x0), (y0, y1))
    # The locator is told the survey as a user would write it: Table 4.4 declared as seen from
    # below. Undeclared, every frame is refused as fitting only the mirror image (a vision test).
    declared = Room(surveyed.leds, surveyed.source, surveyed_from_below=True)
    return Scenario("mirrored-survey", "room file surveyed from below (x -> -x of the real room), declared so",
                    real, thesis_camera(), shots, told_room=declared)
