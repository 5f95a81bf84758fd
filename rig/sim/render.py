"""Projection of luminaires through a distorted pinhole lens onto a rolling-shutter sensor.

Each luminaire is a horizontal disc facing down. For every pixel near its image the simulator
traces the pixel's ray back through the lens (inverse distortion), intersects it with the
luminaire's plane and reads the diffuser's radiance there; pixels on the rim get their covered
fraction from the local ray footprint, so edges are anti-aliased. Natural vignetting (cos^4),
optics blur (Gaussian PSF, plus a bloom halo for bright emitters) and the rolling-shutter
modulation of each row follow, then the sensor's noise and mosaic (sensor.py). What a luminaire
looks like is its appearance model (appearance.py; default: the ideal diffuser); how it blinks,
its OOK model (ook.py; default: an ideal square wave at 50 %). Work is confined to each light's
window, so a full 3280x2464 frame costs little more than its noise.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from rig.model.camera import CameraModel, visible_part, undistort_points
from rig.model.pose import Pose
from rig.model.room import Led, Room
from rig.sim.appearance import DiscView, IdealDiffuser
from rig.sim.ook import OokModel
from rig.sim.sensor import SensorModel, on_fraction

WHITE_LED_RGB = (0.62, 1.0, 0.78)     # relative R, G, B response of the sensor to a white LED
_UNDISTORT = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)


def camera_window(camera: CameraModel, x0: int, y0: int, width: int, height: int) -> CameraModel:
    """The camera of a width x height cut whose corner is pixel (x0, y0): the same lens, the
    principal point moved by the offset. Rows keep their time (a cut does not re-time them)."""
    if x0 < 0 or y0 < 0 or x0 + width > camera.width or y0 + height > camera.height:
        raise ValueError(f"a {width}x{height} cut at ({x0}, {y0}) leaves the {camera.width}x{camera.height} frame")
    k = camera.matrix.copy()
    k[0, 2] -= x0
    k[1, 2] -= y0
    return replace(camera, matrix=k, width=width, height=height,
                   source=f"{camera.source} cut to {width}x{height} at ({x0}, {y0})")


@dataclass(frozen=True)
class Distractor:
    """A light that is not a positioning beacon.

    kind "lamp": an unmodulated disc at `position_m` (room), `diameter_m` across.
    kind "glare": a soft unmodulated blob centred at `center_px` (image), `sigma_px` wide,
    like a reflection of daylight on a glossy ceiling.
    """
    kind: str
    level: float
    position_m: tuple[float, float, float] | None = None
    diameter_m: float = 0.2
    center_px: tuple[float, float] | None = None
    sigma_px: float = 60.0
    rgb: tuple[float, float, float] = (0.9, 1.0, 0.55)


@dataclass(frozen=True)
class SceneOptions:
    """Everything about the scene and optics that is not the room or the camera file."""
    peak_level: float = 0.8          # an LED on for the whole exposure, disc centre, green, / full scale
    ambient_level: float = 0.003     # uniform background, / full scale
    duty: float = 0.5
    blur_sigma_px: float = 0.8       # optics PSF (at the camera file's resolution)
    diffuser_falloff: float = 0.25   # radiance at the rim is 1 - falloff of the centre's
    led_rgb: tuple[float, float, float] = WHITE_LED_RGB
    modulated: bool = True           # False: every LED steadily on (for geometry checks)
    distractors: tuple[Distractor, ...] = ()
    frequency_error: float = 0.0     # relative drift of every LED's real frequency from the room file
    appearance: object | None = None  # an appearance.py model; None: the ideal diffuser above
    ook: OokModel | None = None       # non-ideal keying (edges, per-LED duty and clock); None: ideal


@dataclass
class LedTruth:
    id: str
    frequency_hz: float
    center_px: tuple[float, float]           # cv2.projectPoints of the luminaire centre
    bbox: tuple[float, float, float, float]  # x0, y0, x1, y1 of the visible part, pixels
    visible_fraction: float
    phase: float
    duty: float | None = None                # set where the OOK is not ideal
    true_frequency_hz: float | None = None   # the frequency it really blinks at, where not nominal

    def to_json(self) -> dict:
        doc = {"id": self.id, "frequency_hz": self.frequency_hz,
               "center_px": [round(self.center_px[0], 4), round(self.center_px[1], 4)],
               "bbox": [round(v, 2) for v in self.bbox],
               "visible_fraction": round(self.visible_fraction, 5), "phase": round(self.phase, 6)}
        if self.duty is not None:
            doc["duty"] = round(self.duty, 5)
        if self.true_frequency_hz is not None:
            doc["true_frequency_hz"] = round(self.true_frequency_hz, 4)
        return doc


@dataclass
class SimFrame:
    bayer: np.ndarray               # (H, W) uint16 raw mosaic
    pose: Pose
    leds: list[LedTruth]
    camera: CameraModel
    sensor: SensorModel
    metadata: dict = field(default_factory=dict)

    def truth_json(self, image: str) -> dict:
        return {"image": image, **self.pose.to_json(),
                "leds": [led.to_json() for led in self.leds],
                "row_time_us": self.camera.row_time_us, "exposure_us": self.camera.exposure_us}

    def demosaic(self) -> np.ndarray:
        """Fast bilinear demosaic (OpenCV) to 16-bit RGB, white balanced for white LEDs."""
        code = {"BGGR": cv2.COLOR_BayerBGGR2RGB, "RGGB": cv2.COLOR_BayerRGGB2RGB,
                "GRBG": cv2.COLOR_BayerGRBG2RGB, "GBRG": cv2.COLOR_BayerGBRG2RGB}[self.sensor.pattern]
        rgb = cv2.cvtColor(self.bayer, code).astype(np.float32) - self.sensor.black_level
        rgb *= np.float32(1.0 / self.sensor.full_scale_dn * 65535.0)
        rgb /= np.maximum(np.asarray(self.metadata.get("rgb_response", WHITE_LED_RGB), dtype=np.float32), 1e-3)
        return np.clip(rgb, 0, 65535).astype(np.uint16)


class Simulator:
    """Renders raw frames of `room` seen by `camera` from any pose."""

    def __init__(self, room: Room, camera: CameraModel, sensor: SensorModel | None = None,
                 scene: SceneOptions | None = None):
        if camera.row_time_us is None or camera.exposure_us is None:
            raise ValueError(f"camera {camera.source} has no row_time_us/exposure_us; the simulator needs both")
        self.room = room
        self.camera = camera
        self.sensor = sensor or SensorModel()
        self.scene = scene or SceneOptions()

    def render(self, pose: Pose, seed: int = 0) -> SimFrame:
        rng = np.random.default_rng(seed)
        cam, scene = self.camera, self.scene
        h, w = cam.height, cam.width
        signal = self.sensor.response_mosaic(scene.led_rgb, 0, 0, h, w)
        signal *= np.float32(scene.ambient_level)
        truths = []
        for led in self.room.leds:
            phase = float(rng.random())
            truth = self._led_truth(led, pose, phase)
            if truth is None:
                continue
            freq = led.frequency_hz * (1 + scene.frequency_error)
            duty = scene.duty
            if scene.ook is not None:
                duty, error = scene.ook.for_led(led.id)
                freq *= 1 + error
                truth.duty, truth.true_frequency_hz = duty, freq
            if scene.appearance is None and scene.ook is None:     # the ideal path, as it always was
                drawn = self._draw_disc(signal, pose, led.position, led.diameter_m, scene.peak_level,
                                        scene.led_rgb, freq if scene.modulated else None, phase)
            else:
                appearance = scene.appearance or IdealDiffuser(scene.diffuser_falloff)
                drawn = self._draw_luminaire(signal, pose, led, appearance,
                                             freq if scene.modulated else None, duty, phase)
            if drawn:
                truths.append(truth)
        for extra in scene.distractors:
            self._draw_distractor(signal, pose, extra)
        bayer = self.sensor.expose(signal, rng)
        meta = {"ExposureTime": cam.exposure_us, "RowTime": cam.row_time_us, "AnalogueGain": 1.0,
                "SensorBlackLevels": [self.sensor.black_level * 64] * 4, "seed": seed,
                "rgb_response": list(scene.led_rgb),
                "ColourGains": [1 / max(scene.led_rgb[0], 1e-3), 1 / max(scene.led_rgb[2], 1e-3)]}
        return SimFrame(bayer, pose, truths, cam, self.sensor, meta)

    # --- geometry ----------------------------------------------------------------------------

    def outline_px(self, pose: Pose, centre: np.ndarray, diameter_m: float, n: int = 180):
        """Image points (n, 2) of a horizontal disc's rim, or None if any lies behind the camera."""
        ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
        rim = centre + 0.5 * diameter_m * np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], 1)
        if np.any(pose.to_camera(rim)[:, 2] <= 1e-6):
            return None
        return self.project(pose, rim)

    def project(self, pose: Pose, points: np.ndarray) -> np.ndarray:
        pts, _ = cv2.projectPoints(np.asarray(points, dtype=np.float64).reshape(-1, 1, 3), pose.rvec,
                                   pose.tvec, self.camera.matrix, self.camera.distortion)
        return pts.reshape(-1, 2)

    def _led_truth(self, led: Led, pose: Pose, phase: float) -> LedTruth | None:
        rim = self.outline_px(pose, led.position, led.diameter_m)
        if rim is None:
            return None
        inside, share = visible_part(rim, self.camera.width, self.camera.height)
        if inside is None:
            return None
        centre = self.project(pose, led.position[None])[0]
        bbox = (float(inside[:, 0].min()), float(inside[:, 1].min()),
                float(inside[:, 0].max()), float(inside[:, 1].max()))
        fraction = 1.0 if share >= 1 - 1e-6 else share          # float32 polygon clipping
        return LedTruth(led.id, led.frequency_hz, (float(centre[0]), float(centre[1])), bbox, fraction, phase)

    def _window(self, rim: np.ndarray, margin: float):
        """Integer pixel window (y0, y1, x0, x1) around a rim, clipped to the frame; None if off-frame."""
        x0 = int(np.floor(rim[:, 0].min() - margin)); x1 = int(np.ceil(rim[:, 0].max() + margin)) + 1
        y0 = int(np.floor(rim[:, 1].min() - margin)); y1 = int(np.ceil(rim[:, 1].max() + margin)) + 1
        x0, y0 = max(x0, 0), max(y0, 0)
        x1, y1 = min(x1, self.camera.width), min(y1, self.camera.height)
        if x1 <= x0 or y1 <= y0:
            return None
        return y0, y1, x0, x1

    def _rays(self, pose: Pose, y0: int, y1: int, x0: int, x1: int):
        """Room-frame ray directions (h, w, 3) of each pixel centre and cos of its field angle."""
        xs, ys = np.meshgrid(np.arange(x0, x1, dtype=np.float64), np.arange(y0, y1, dtype=np.float64))
        pix = np.stack([xs.ravel(), ys.ravel()], 1).reshape(-1, 1, 2)
        norm = undistort_points(pix, self.camera.matrix, self.camera.distortion, np.eye(3), np.eye(3),
                                _UNDISTORT)
        norm = norm.reshape(y1 - y0, x1 - x0, 2)
        ray_cam = np.concatenate([norm, np.ones(norm.shape[:2] + (1,))], axis=2)
        cos_field = 1.0 / np.linalg.norm(ray_cam, axis=2)
        return ray_cam @ pose.rotation, cos_field       # rotation.T applied to each row vector

    def _draw_disc(self, signal, pose, centre, diameter_m, level, rgb, freq_hz, phase) -> bool:
        rim = self.outline_px(pose, centre, diameter_m)
        if rim is None:
            return False
        sigma = self.scene.blur_sigma_px
        win = self._window(rim, 3 + 4 * sigma)
        if win is None:
            return False
        y0, y1, x0, x1 = win
        rays, cos_field = self._rays(pose, *win)
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = (centre[2] - pose.position[2]) / rays[..., 2]
            hit = pose.position[:2] + lam[..., None] * rays[..., :2]
            rho = np.linalg.norm(hit - centre[:2], axis=2)
        rho[~(lam > 0)] = np.inf
        radius = 0.5 * diameter_m
        gy, gx = np.gradient(np.where(np.isfinite(rho), rho, 0.0))
        footprint = np.maximum(np.hypot(gx, gy), 1e-12)
        coverage = np.clip((radius - rho) / footprint + 0.5, 0.0, 1.0)
        profile = 1.0 - self.scene.diffuser_falloff * np.minimum(rho / radius, 1.0) ** 2
        irradiance = (coverage * profile * cos_field ** 4).astype(np.float32) * np.float32(level)
        if sigma > 0:
            irradiance = cv2.GaussianBlur(irradiance, (0, 0), sigma, borderType=cv2.BORDER_CONSTANT)
        if freq_hz is not None:
            rows = np.arange(y0, y1, dtype=np.float64)
            mod = on_fraction(rows, self.camera.row_time_us * 1e-6, self.camera.exposure_us * 1e-6,
                              freq_hz, self.scene.duty, phase)
            irradiance *= mod.astype(np.float32)[:, None]
        irradiance *= self.sensor.response_mosaic(rgb, y0, x0, y1 - y0, x1 - x0)
        signal[y0:y1, x0:x1] += irradiance
        return True

    def _draw_luminaire(self, signal, pose, led: Led, appearance, freq_hz, duty, phase) -> bool:
        """A luminaire drawn by its appearance model, keyed by the scene's OOK model."""
        scene = self.scene
        radius = 0.5 * led.diameter_m * float(np.sqrt(appearance.lit_area_fraction))
        rim = self.outline_px(pose, led.position, 2 * radius)
        if rim is None:
            return False
        sigma, bloom = scene.blur_sigma_px, appearance.bloom_fraction
        win = self._window(rim, 3 + 4 * max(sigma, appearance.bloom_sigma_px if bloom else 0.0))
        if win is None:
            return False
        y0, y1, x0, x1 = win
        rays, cos_field = self._rays(pose, *win)
        view = DiscView(pose.position, rays, led.position)
        rho = view.rho(0.0)
        gy, gx = np.gradient(np.where(np.isfinite(rho), rho, 0.0))
        ramp = np.maximum(np.hypot(gx, gy), appearance.rim_softness * radius)   # a soft rim: metres
        coverage = np.clip((radius - rho) / np.maximum(ramp, 1e-12) + 0.5, 0.0, 1.0)
        radiance = appearance.radiance(view, radius, led.id)
        irradiance = (coverage * radiance * cos_field ** 4).astype(np.float32) * np.float32(scene.peak_level)
        blurred = cv2.GaussianBlur(irradiance, (0, 0), sigma, borderType=cv2.BORDER_CONSTANT) if sigma > 0 else irradiance
        if bloom > 0:
            halo = cv2.GaussianBlur(irradiance, (0, 0), appearance.bloom_sigma_px, borderType=cv2.BORDER_CONSTANT)
            blurred = (1 - bloom) * blurred + bloom * halo
        if freq_hz is not None:
            rows = np.arange(y0, y1, dtype=np.float64)
            ook = scene.ook or OokModel()
            mod = ook.on_fraction(rows, self.camera.row_time_us * 1e-6, self.camera.exposure_us * 1e-6,
                                  freq_hz, duty, phase)
            blurred = blurred * mod.astype(np.float32)[:, None]
        signal[y0:y1, x0:x1] += blurred * self.sensor.response_mosaic(scene.led_rgb, y0, x0, y1 - y0, x1 - x0)
        return True

    def _draw_distractor(self, signal, pose, extra: Distractor) -> None:
        if extra.kind == "lamp":
            self._draw_disc(signal, pose, np.asarray(extra.position_m, float), extra.diameter_m,
                            extra.level, extra.rgb, None, 0.0)
        elif extra.kind == "glare":
            cx, cy = extra.center_px
            r = 3 * extra.sigma_px
            win = self._window(np.array([[cx - r, cy - r], [cx + r, cy + r]]), 0)
            if win is None:
                return
            y0, y1, x0, x1 = win
            ys, xs = np.mgrid[y0:y1, x0:x1].astype(np.float32)
            blob = np.exp(-((xs - cx) ** 2 + (ys - cy) ** 2) / (2 * extra.sigma_px ** 2)) * np.float32(extra.level)
            signal[y0:y1, x0:x1] += blob * self.sensor.response_mosaic(extra.rgb, y0, x0, y1 - y0, x1 - x0)
        else:
            raise ValueError(f"unknown distractor kind {extra.kind!r}; expected lamp or glare")
