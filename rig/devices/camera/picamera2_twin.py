"""A stand-in for the `picamera2` package that behaves like an IMX219 on a Raspberry Pi.

It follows picamera2's public API as its sources define it (Picamera2, configuration dicts,
sensor_modes, camera_controls, CompletedRequest) and refuses what the real one refuses: unknown
stream keys and controls, configuring while started, starting unconfigured, using a released
request. Beyond that it models what matters for raw capture:

- a frame clock at the mode's frame duration; `capture_request(flush=True)` returns the first
  frame whose exposure began after the call, waiting (really sleeping) for it;
- controls reach the sensor two frames after the frame they were submitted for, like
  libcamera's delayed controls; ExposureTime is quantised to whole lines (at least 4) and
  AnalogueGain to the IMX219's gain codes; with AeEnable/AwbEnable on the algorithms override
  the manual values (with `RIG.mode_controls`, as in libcamera >= 0.5, ExposureTimeMode and
  AnalogueGainMode decide instead and AeEnable does nothing);
- the raw stream as the driver gives it: unpacked `SBGGR10` is 16 bits per pixel in a stride
  padded to 64 bytes (the padding holds junk), packed `SBGGR10_CSI2P` is 5 bytes per 4 pixels;
- the video path: `create_video_configuration` with picamera2's defaults (six buffers, a
  1280x720 main stream, FrameDurationLimits (33333, 33333)); the frame clock runs at the
  configured FrameDurationLimits, clamped to the mode's fastest frame, from start() on, so
  SensorTimestamp (CLOCK_BOOTTIME, `rig.devices.base.sensor_clock_ns`) steps by whole frame
  durations. picamera2.py `process_requests` keeps one completed request and recycles the rest,
  but runs a waiting job before it trims: a consumer slower than the clock gets the kept (newest)
  frame when one is at hand, else the *oldest* of the event loop's next pass; with
  `RIG.loop_batch` > 1 (a loaded CPU, several frames a pass) that is up to loop_batch - 1 frames
  older than the newest. `flush=True` takes time.monotonic_ns(), as picamera2 does;
  the raw stream of the mode libcamera would pick for the size asked (1640x1232 for 2x2 binning);
- pictures rendered with vlp-rig's simulator from `RIG.pose()`, and DNGs that rawpy reads;
- picamera2's job queue (picamera2.py `dispatch_functions`, job.py): a `capture_request` that
  times out leaves its job queued; the next frame completes it for nobody (its buffer is never
  released), and `stop()` while the event loop runs queues behind it, so with no frames coming
  it waits forever. `cancel_all_and_flush()` empties the queue; `close()` stops the event loop
  (stop_preview) before it stops the camera, so it never waits on the queue;
- the platform: `RIG.platform = "vc4"` (Pi 4 and earlier, Unicam) or `"pisp"` (Pi 5): there an
  unpacked raw stream is 16 bits per sample (`SBGGR16`, the sample in the top bits) and a
  packed one is PiSP-compressed (`BGGR_PISP_COMP1`, as picamera2's formats.py names it).

Two deliberate differences: capturing before start() or with every buffer held raises at once
(the real library would wait forever), and an ExposureTime or AnalogueGain outside the limits
in `camera_controls` raises (libcamera would clamp it silently). A stop() stuck behind a job
waits until `RIG.reset()` or `RIG.stuck_limit_s` rather than for ever, so a failing test ends.
It is the picamera2 backend's registered twin (rig.devices.registry); tests steer it through
`RIG` (what the camera looks at, faults to inject) and reset it with
`RIG.reset()`.
"""

from __future__ import annotations

import math
import re
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rig.devices.base import sensor_clock_ns

__version__ = "0.3.99-fake"

LINE_TIME_US = 18.904          # 3448 px line at 182.4 MHz
MIN_LINES = 4
CONTROL_DELAY_FRAMES = 2
BLACK_LEVEL_16 = 64 << 6       # 64 DN at 10 bits, reported on a 16-bit scale like libcamera
STRIDE_ALIGN = 64


class SensorFormat:
    """A Bayer format name such as 'SBGGR10_CSI2P', as picamera2.sensor_format parses it."""

    def __init__(self, fmt_string: str):
        pixels, _, packing = fmt_string.partition("_")
        self.packing = packing or None
        bits = re.search(r"\d+$", pixels)
        self.bit_depth = int(bits.group()) if bits else 16     # <order>_PISP_COMP1: 16-bit samples
        self.bayer_order = re.search(r"[RGB]+", pixels).group()

    @property
    def format(self) -> str:
        return f"{self.unpacked}{f'_{self.packing}' if self.packing else ''}"

    @property
    def unpacked(self) -> str:
        return f"S{self.bayer_order}{self.bit_depth}"

    def __repr__(self) -> str:
        return self.format


# The IMX219's modes as libcamera lists them: in the sensor's native order, RGGB. The module's
# Rotation 180 (hflip + vflip) turns what the configured raw stream delivers into BGGR, as
# picamera2's SensorFormat.transform does.
_MODES = [
    ("SRGGB10_CSI2P", (640, 480), 103.33), ("SRGGB10_CSI2P", (1640, 1232), 41.85),
    ("SRGGB10_CSI2P", (1920, 1080), 47.57), ("SRGGB10_CSI2P", (3280, 2464), 21.19),
    ("SRGGB8", (640, 480), 103.33), ("SRGGB8", (1640, 1232), 41.85),
    ("SRGGB8", (1920, 1080), 47.57), ("SRGGB8", (3280, 2464), 21.19),
]
# picamera2's formats.BAYER_FORMATS: S<order><bits>[_CSI2P] and the Pi 5's <order>_PISP_COMP1.
_RAW_FORMAT = re.compile(r"^(S(RGGB|GRBG|GBRG|BGGR)(8|10|12|16)(_CSI2P)?|(RGGB|GRBG|GBRG|BGGR)_PISP_COMP1)$")
_PIXEL_FORMATS = {"BGR888": 3, "RGB888": 3, "XBGR8888": 4, "XRGB8888": 4, "YUV420": 1.5}
_STREAM_KEYS = ("format", "size", "stride", "preserve_ar")
_IGNORED_RAW_KEYS = ("bit_depth", "crop_limits", "exposure_limits", "fps", "unpacked")
_MAX_EXPOSURE_US = 11_766_829
_MAX_GAIN = 10.666666984558105


@dataclass
class FakeRig:
    """What the fake camera sees and how it misbehaves; tests change it, `reset()` restores it."""
    cameras: int = 1
    pose: object = None                 # callable -> rig.model.pose.Pose; None: point 6, 0°
    ae_exposure_us: float = 30_000.0    # what auto-exposure settles on in a lit room
    ae_gain: float = 2.0
    awb_gains: tuple = (1.83, 1.62)
    fail_after_frames: int | None = None   # frames delivered before the cable "falls out"
    ignore_manual_exposure: bool = False   # an IPA that keeps auto-exposure running regardless
    mode_controls: bool = False         # libcamera >= 0.5: ExposureTimeMode/AnalogueGainMode decide, AeEnable is ignored
    rotation: int = 180                 # camera_properties["Rotation"]: 180 flips the native RGGB to BGGR
    platform: str = "vc4"               # "vc4" (Pi 4, Unicam) or "pisp" (Pi 5)
    dng_model_argument: bool = False    # picamera2 >= 0.3.2x calls Picamera2Camera(config, metadata, model)
    loop_batch: int = 1                 # frames picamera2's event loop takes a pass (a busy CPU: > 1)
    opened: list = field(default_factory=list)
    stuck: threading.Event = field(default_factory=threading.Event)   # set by reset(): frees a hung stop()
    stuck_limit_s: float = 60.0         # ... or this long, so a test of a hanging backend ends

    def reset(self) -> None:
        self.stuck.set()
        self.__init__()


RIG = FakeRig()


def _quantise_exposure(us: float) -> int:
    lines = max(MIN_LINES, round(us / LINE_TIME_US))
    return int(lines * LINE_TIME_US)


def _quantise_gain(gain: float) -> float:
    # libcamera's CamHelperImx219::gainCode truncates, (uint32_t)(256 - 256 / gain), and the IPA
    # reports gain(code) = 256 / (256 - code): a gain between two codes comes back lower.
    code = int(256 - 256 / gain)              # the IMX219's analogue gain register
    return 256 / (256 - code)


def _rotated(order: str, rotation: int) -> str:
    """The Bayer order seen through a 180° rotation (hflip + vflip), as SensorFormat.transform."""
    return order[::-1] if rotation == 180 else order


class Picamera2:
    def __init__(self, camera_num: int = 0, verbose_console=None, tuning=None, allocator=None):
        if camera_num >= RIG.cameras:
            raise IndexError("list index out of range")
        if camera_num in RIG.opened:
            raise RuntimeError("Camera __init__ sequence did not complete.")
        RIG.opened.append(camera_num)
        self.camera_idx = camera_num
        self.is_open = True
        self.started = False
        self.camera_config = None
        self._mode = self._native_mode()
        self.sensor_resolution = self._mode["size"]
        self.sensor_format = str(self._mode["format"])
        self.camera_properties = {
            "Model": "imx219", "Location": 2, "Rotation": RIG.rotation, "PixelArraySize": (3280, 2464),
            "PixelArrayActiveAreas": [(0, 0, 3280, 2464)], "ColorFilterArrangement": 0,
            "UnitCellSize": (1120, 1120), "ScalerCropMaximum": (0, 0, 0, 0), "SystemDevices": (20749, 20737, 20738, 20739),
        }
        self._lock = threading.Lock()
        self._pending_controls: dict = {}
        self._schedule: list[tuple[int, dict]] = []   # (first frame, controls) in submission order
        self._held = 0
        self._last_frame = -1
        self._frames_delivered = 0
        self.helpers = Helpers(self)
        self._jobs: list[str] = []          # picamera2's _job_list: jobs the event loop has not finished
        self._event_loop_running = False    # the NullPreview thread start() launches

    # --- sensor modes and controls ----------------------------------------------------------

    @property
    def sensor_modes(self) -> list:
        self._require_open()
        modes = []
        for fmt, size, fps in _MODES:
            f = SensorFormat(fmt)
            modes.append({"format": f, "unpacked": f.unpacked, "bit_depth": f.bit_depth, "size": size,
                          "fps": fps, "crop_limits": (0, 0, 3280, 2464) if size[0] >= 1640 else (1000, 752, 1280, 960),
                          "exposure_limits": (_quantise_exposure(0), _MAX_EXPOSURE_US, None)})
        return modes

    def _native_mode(self) -> dict:
        return max(self.sensor_modes_raw(), key=lambda m: (m["size"][0] * m["size"][1], m["format"].bit_depth))

    @staticmethod
    def sensor_modes_raw() -> list:
        return [{"format": SensorFormat(f), "size": s, "fps": fps} for f, s, fps in _MODES]

    @property
    def camera_controls(self) -> dict:
        self._require_open()
        fps = self._mode["fps"]
        return {
            "AeEnable": (False, True, None), "AwbEnable": (False, True, None),
            "ExposureTime": (_quantise_exposure(0), _MAX_EXPOSURE_US, None),
            "AnalogueGain": (1.0, _MAX_GAIN, None),
            "ColourGains": (0.0, 32.0, None),
            "FrameDurationLimits": (int(1e6 / fps), 11_767_556, None),
            "AeMeteringMode": (0, 3, 0), "AeConstraintMode": (0, 3, 0), "AeExposureMode": (0, 3, 0),
            "AwbMode": (0, 7, 0), "ExposureValue": (-8.0, 8.0, 0.0), "Brightness": (-1.0, 1.0, 0.0),
            "Contrast": (0.0, 32.0, 1.0), "Saturation": (0.0, 32.0, 1.0), "Sharpness": (0.0, 16.0, 1.0),
            "NoiseReductionMode": (0, 4, 0), "ScalerCrop": ((0, 0, 64, 64), (0, 0, 3280, 2464), (0, 0, 3280, 2464)),
            "StatsOutputEnable": (False, True, False), "HdrMode": (0, 4, 0),
            **({"ExposureTimeMode": (0, 1, 0), "AnalogueGainMode": (0, 1, 0)} if RIG.mode_controls else {}),
        }

    def set_controls(self, controls: dict) -> None:
        self._require_open()
        limits = self.camera_controls
        for name, value in controls.items():
            if name not in limits:
                raise RuntimeError(f"Control {name} is not advertised by libcamera")
            if name in ("ExposureTime", "AnalogueGain"):
                lo, hi, _ = limits[name]
                if not lo <= value <= hi:
                    raise RuntimeError(f"{name} {value} is outside [{lo}, {hi}]")
        with self._lock:
            if self.started:
                self._schedule.append((self._frame_after(sensor_clock_ns()) + CONTROL_DELAY_FRAMES, dict(controls)))
            else:
                self._pending_controls.update(controls)

    # --- configurations -----------------------------------------------------------------------

    @staticmethod
    def _stream(defaults: dict, updates, ignore=()) -> dict | None:
        if updates is None:
            return None
        stream = dict(defaults)
        for key, value in updates.items():
            if isinstance(value, SensorFormat):
                value = str(value)
            if key in _STREAM_KEYS:
                stream[key] = value
            elif key not in ignore:
                raise ValueError(f"Bad key {key!r}: valid stream configuration keys are {_STREAM_KEYS}")
        return stream

    def _create(self, use_case, main_defaults, main, lores, raw, buffer_count, controls, display, encode,
                queue, sensor, transform, colour_space) -> dict:
        self._require_open()
        main = self._stream(main_defaults, main)
        lores = self._stream({"format": "YUV420", "size": main["size"], "preserve_ar": False}, lores)
        raw = self._stream({"format": self.sensor_format, "size": main["size"]}, raw, _IGNORED_RAW_KEYS)
        config = {"use_case": use_case, "transform": transform or {"hflip": 0, "vflip": 0},
                  "colour_space": colour_space or "Sycc", "buffer_count": buffer_count, "queue": queue,
                  "main": main, "lores": lores, "raw": raw, "controls": dict(controls), "sensor": sensor}
        for name in (display, encode):
            if name is not None and config.get(name) is None:
                raise RuntimeError(f"Display stream {name} was not defined")
        config["display"], config["encode"] = display, encode
        return config

    def create_still_configuration(self, main={}, lores=None, raw={}, transform=None, colour_space=None,
                                   buffer_count=1, controls={}, display=None, encode=None, queue=True,
                                   sensor={}, use_case="still") -> dict:
        return self._create(use_case, {"format": "BGR888", "size": self.sensor_resolution, "preserve_ar": True},
                            main, lores, raw, buffer_count, controls, display, encode, queue, sensor,
                            transform, colour_space)

    def create_preview_configuration(self, main={}, lores=None, raw={}, transform=None, colour_space=None,
                                     buffer_count=4, controls={}, display="main", encode="main", queue=True,
                                     sensor={}, use_case="preview") -> dict:
        return self._create(use_case, {"format": "XBGR8888", "size": (640, 480), "preserve_ar": True},
                            main, lores, raw, buffer_count, controls, display, encode, queue, sensor,
                            transform, colour_space)

    def create_video_configuration(self, main={}, lores=None, raw={}, transform=None, colour_space=None,
                                   buffer_count=6, controls={}, display="main", encode="main", queue=True,
                                   sensor={}, use_case="video") -> dict:
        """picamera2.py: a 1280x720 XBGR8888 main stream, six buffers, and the controls
        NoiseReductionMode Fast and FrameDurationLimits (33333, 33333) (30 fps) unless given."""
        controls = {"NoiseReductionMode": 1, "FrameDurationLimits": (33333, 33333), **controls}
        return self._create(use_case, {"format": "XBGR8888", "size": (1280, 720), "preserve_ar": True},
                            main, lores, raw, buffer_count, controls, display, encode, queue, sensor,
                            transform, colour_space or "Rec709")

    def configure(self, camera_config=None) -> None:
        self._require_open()
        if self.started:
            raise RuntimeError("Camera must be stopped before configuring")
        if camera_config is None or isinstance(camera_config, str):
            camera_config = self.create_preview_configuration()
        config = {k: (dict(v) if isinstance(v, dict) else v) for k, v in camera_config.items()}
        for key in ("colour_space", "transform", "main", "lores", "raw"):
            if key not in config:
                raise RuntimeError(f"{key!r} key expected in camera configuration")
        self._check_stream(config["main"], "main")
        if config["lores"] is not None:
            self._check_stream(config["lores"], "lores")
        want = config["main"]["size"]
        if config["raw"] is not None:
            self._check_stream(config["raw"], "raw")
            want = config["raw"]["size"]
            bit_depth = SensorFormat(config["raw"]["format"]).bit_depth
        else:
            bit_depth = 10
        mode = min(self.sensor_modes_raw(), key=lambda m: _mode_score(m, bit_depth, want))
        self._mode = mode
        if config["raw"] is not None:
            raw = config["raw"]
            raw["format"] = _delivered_raw_format(raw["format"], mode["format"].bayer_order)
            raw["size"] = mode["size"]
            raw["stride"] = _raw_stride(raw["format"], mode["size"][0])
            raw["framesize"] = raw["stride"] * mode["size"][1]
        main = config["main"]
        main["stride"] = int(math.ceil(main["size"][0] * _PIXEL_FORMATS[main["format"]] / STRIDE_ALIGN) * STRIDE_ALIGN) \
            if main["format"] != "YUV420" else main["size"][0]
        main["framesize"] = int(main["stride"] * main["size"][1] * (1.5 if main["format"] == "YUV420" else 1))
        config["sensor"] = {"bit_depth": mode["format"].bit_depth, "output_size": mode["size"]}
        self.camera_config = config
        self._pending_controls = {}
        self.set_controls(config.get("controls") or {})

    @staticmethod
    def _check_stream(stream, name) -> None:
        if type(stream) is not dict:
            raise RuntimeError(name + " stream should be a dictionary")
        for key in ("format", "size"):
            if key not in stream:
                raise RuntimeError(f"{key} not found in {name} stream")
        fmt, size = stream["format"], stream["size"]
        if type(fmt) is not str:
            raise RuntimeError("format in " + name + " stream should be a string")
        if name == "raw" and not _RAW_FORMAT.match(fmt):
            raise RuntimeError("Unrecognised raw format " + fmt)
        if name != "raw" and fmt not in _PIXEL_FORMATS:
            raise RuntimeError("Bad format " + fmt + " in stream " + name)
        if type(size) is not tuple or len(size) != 2:
            raise RuntimeError("size in " + name + " stream should be (width, height)")
        if size[0] % 2 or size[1] % 2:
            raise RuntimeError("width and height should be even")

    def camera_configuration(self) -> dict:
        return self.camera_config

    def stream_configuration(self, name="main") -> dict:
        return self.camera_config[name]

    # --- running -----------------------------------------------------------------------------

    def start(self, config=None, show_preview=False) -> None:
        self._require_open()
        if config is not None:
            self.configure(config)
        if self.camera_config is None:
            raise RuntimeError("Camera has not been configured")
        if self.started:
            return
        # The sensor starts from the algorithms' defaults; controls given before start() reach
        # it with the same delay as any other.
        self._frame_duration_us = self._frame_duration(
            {**(self.camera_config.get("controls") or {}), **self._pending_controls})
        self._t0_ns = sensor_clock_ns()
        self._schedule = [(0, {"AeEnable": True, "AwbEnable": True}),
                          (CONTROL_DELAY_FRAMES, dict(self._pending_controls))]
        self._pending_controls = {}
        self._last_frame = -1
        self.started = True
        # start(show_preview=False) starts a NullPreview: the event loop runs in its own thread.
        self._event_loop_running = True

    def stop(self) -> None:
        """picamera2's stop(): with the event loop in another thread it dispatches stop_ as a job
        (wait=True, no timeout) behind any job still queued, and waits for it."""
        if not self.started:
            return
        if self._event_loop_running:
            self._run_queued_jobs()
            if self._jobs:                  # no frame will ever finish the job ahead: wait for ever
                RIG.stuck.wait(RIG.stuck_limit_s)
                raise RuntimeError("fake picamera2: stop() waited behind a queued job (the real one waits for ever)")
        self._stop_now()

    def _stop_now(self) -> None:
        """stop_(): the camera stops; requests not handed out are recycled."""
        self.started = False

    def cancel_all_and_flush(self) -> None:
        """Cancel every queued job and empty the queue (picamera2.py: for tidying up after a timeout)."""
        with self._lock:
            self._jobs = []

    def close(self) -> None:
        """close(): stop_preview() ends the event loop first, so its stop() calls stop_ directly."""
        if not self.is_open:
            return
        self._event_loop_running = False
        self.stop()
        self.is_open = False
        RIG.opened.remove(self.camera_idx)

    def _frames_flowing(self) -> bool:
        return RIG.fail_after_frames is None or self._frames_delivered < RIG.fail_after_frames

    def _run_queued_jobs(self) -> None:
        """Jobs left by timed-out captures take the next frames; their requests reach no one, so
        each keeps a buffer (the future's result is never read or released)."""
        while self._jobs and self._frames_flowing() and self._held < self.camera_config["buffer_count"]:
            self._jobs.pop(0)
            self._next_frame(None)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    @property
    def _frame_us(self) -> float:
        return self._frame_duration_us

    def _frame_duration(self, controls: dict) -> float:
        """The sensor's frame time: FrameDurationLimits (min, max) clamped to what the mode can
        do (its fastest frame is 1 / fps); without limits the mode runs flat out. Like the IPA,
        the limits are taken at start (a change while running is not modelled)."""
        fastest = 1e6 / self._mode["fps"]
        limits = controls.get("FrameDurationLimits")
        if not limits:
            return fastest
        low, high = (float(v) for v in limits)
        if low > high:
            raise RuntimeError(f"FrameDurationLimits {limits}: minimum above maximum")
        return max(fastest, low) if high >= fastest else fastest

    def _frame_after(self, t_ns: int) -> int:
        """Index of the first frame whose exposure starts at or after t_ns."""
        return max(0, math.ceil((t_ns - self._t0_ns) / (self._frame_us * 1000)))

    def capture_request(self, wait=None, signal_function=None, flush=None):
        self._require_open()
        if not self.started:
            raise RuntimeError("Camera is not started: capture_request would wait forever")
        self._run_queued_jobs()
        if self._held >= self.camera_config["buffer_count"]:
            raise RuntimeError(f"all {self.camera_config['buffer_count']} buffers are held by the "
                               "application: release requests (the real camera would stall)")
        if self._jobs or not self._frames_flowing():
            # dispatch_functions queues the job; job.get_result(timeout) raises and leaves it queued
            self._jobs.append("capture_request")
            if isinstance(wait, (int, float)) and not isinstance(wait, bool):
                time.sleep(min(wait, 0.05))
            raise TimeoutError("Job timed out: no frame from the camera")
        return self._next_frame(flush)

    def _next_frame(self, flush):
        """picamera2.py `process_requests`: the event loop appends the requests completed since
        it last ran, runs the waiting job (which pops the *oldest*), then trims the list to the
        newest one. So a request kept from an earlier pass comes at once; otherwise the job gets
        the oldest qualifying frame of the next pass, which under load (`RIG.loop_batch` frames
        a pass) is older than the newest by up to loop_batch - 1 frames."""
        now = sensor_clock_ns()
        flush_ns = time.monotonic_ns() if flush is True else (flush or 0)   # picamera2 takes monotonic
        batch = max(1, int(RIG.loop_batch))
        processed = batch * math.floor((now - self._t0_ns) / (self._frame_us * 1000) / batch)
        kept = processed - 1                           # the one completed request the loop keeps
        first = max(self._frame_after(flush_ns), self._last_frame + 1)
        frame = kept if first <= kept else max(first, processed)
        ready_ns = self._t0_ns + int(math.ceil((frame + 1) / batch) * batch * self._frame_us * 1000)
        if ready_ns > now:
            time.sleep((ready_ns - now) / 1e9)
        self._last_frame = frame
        self._held += 1
        self._frames_delivered += 1
        return CompletedRequest(self, frame, self._frame_state(frame))

    def _frame_state(self, frame: int) -> dict:
        controls: dict = {}
        for first, values in self._schedule:
            if first <= frame:
                controls.update(values)
        if RIG.mode_controls:            # each of exposure and gain has its own auto/manual mode
            manual_exposure = controls.get("ExposureTimeMode", 0) == 1
            manual_gain = controls.get("AnalogueGainMode", 0) == 1
        else:
            manual_exposure = manual_gain = not controls.get("AeEnable", True)
        if RIG.ignore_manual_exposure:
            manual_exposure = manual_gain = False
        exposure = controls.get("ExposureTime", RIG.ae_exposure_us) if manual_exposure else RIG.ae_exposure_us
        gain = controls.get("AnalogueGain", RIG.ae_gain) if manual_gain else RIG.ae_gain
        gains = RIG.awb_gains if controls.get("AwbEnable", True) else controls.get("ColourGains", RIG.awb_gains)
        start_ns = self._t0_ns + int(frame * self._frame_us * 1000)
        exposure = _quantise_exposure(exposure)
        return {
            "SensorTimestamp": start_ns + exposure * 1000, "ExposureTime": exposure,
            "AnalogueGain": _quantise_gain(gain), "DigitalGain": 1.0, "ColourGains": tuple(gains),
            "ColourTemperature": 4500, "Lux": 180.5, "FrameDuration": int(self._frame_us),
            "SensorBlackLevels": (BLACK_LEVEL_16,) * 4, "SensorTemperature": 41.0, "AeLocked": False,
            "ColourCorrectionMatrix": (1.72, -0.55, -0.17, -0.36, 1.63, -0.27, -0.05, -0.62, 1.67),
            "ScalerCrop": (0, 0, 3280, 2464), "FocusFoM": 812,
        }

    def _require_open(self) -> None:
        if not self.is_open:
            raise RuntimeError("Camera is closed")


class Helpers:
    """picamera2.request.Helpers: what CompletedRequest's methods do, usable without a request."""

    def __init__(self, picam2: Picamera2):
        self.picam2 = picam2

    def save_dng(self, buffer: np.ndarray, metadata: dict, config: dict, file_output) -> None:
        """The raw buffer as a DNG through the installed PiDNG, its camera model made as
        picamera2 makes it: newer picamera2 passes the sensor model as a third argument, which
        PyPI's pidng 4.0.9 (`Picamera2Camera(fmt, metadata)`) refuses with a TypeError and the
        apt python3-pidng accepts."""
        from pidng.camdefs import Picamera2Camera

        from rig.imaging.raw import dng_bytes

        args = (dict(config), dict(metadata))
        if RIG.dng_model_argument:
            args += (self.picam2.camera_properties["Model"],)
        Picamera2Camera(*args)
        fmt = SensorFormat(config["format"])
        if fmt.packing:
            raise NotImplementedError(f"the fake writes DNGs of unpacked raw only, not {config['format']}")
        w, h = config["size"]
        rows = np.asarray(buffer, dtype=np.uint8).reshape(h, config["stride"])
        mosaic = rows.view("<u2")[:, :w] if fmt.bit_depth > 8 else rows[:, :w]
        black = metadata["SensorBlackLevels"][0] >> (16 - fmt.bit_depth)
        data = dng_bytes(np.ascontiguousarray(mosaic).astype(np.uint16), fmt.bayer_order, black,
                         (1 << fmt.bit_depth) - 1, tuple(metadata["ColourGains"]), model="imx219")
        if isinstance(file_output, (str, Path)):
            Path(file_output).write_bytes(data)
        else:
            file_output.write(data)


class CompletedRequest:
    def __init__(self, picam2: Picamera2, frame: int, metadata: dict):
        self.picam2 = picam2
        self.frame = frame
        self.ref_count = 1
        self.config = {k: (dict(v) if isinstance(v, dict) else v) for k, v in picam2.camera_config.items()}
        self._metadata = metadata
        self._bayer = None

    def acquire(self) -> None:
        if self.ref_count == 0:
            raise RuntimeError("CompletedRequest: acquiring lock with ref_count 0")
        self.ref_count += 1

    def release(self) -> None:
        self.ref_count -= 1
        if self.ref_count < 0:
            raise RuntimeError("CompletedRequest: lock now has negative ref_count")
        if self.ref_count == 0:
            self.picam2._held -= 1
            self.config = None

    def _require_live(self) -> None:
        if self.ref_count <= 0 or self.config is None:
            raise RuntimeError("CompletedRequest: this request has been released")

    def get_metadata(self) -> dict:
        self._require_live()
        return dict(self._metadata)

    def make_buffer(self, name: str) -> np.ndarray:
        self._require_live()
        if self.config.get(name) is None:
            raise RuntimeError(f"Stream {name!r} is not defined")
        return self.make_array(name).reshape(-1).copy()

    def make_array(self, name: str) -> np.ndarray:
        self._require_live()
        stream = self.config.get(name)
        if stream is None:
            raise RuntimeError(f"Stream {name!r} is not defined")
        if name == "raw":
            return _raw_buffer(self._render(), stream)
        return _rgb_buffer(self._render(), stream)

    def save_dng(self, file_output, name: str = "raw") -> None:
        """request.py: Helpers.save_dng of this request's buffer, metadata and stream config."""
        self._require_live()
        stream = self.config.get(name)
        if stream is None:
            raise RuntimeError(f"Stream {name!r} is not defined")
        self.picam2.helpers.save_dng(self.make_buffer(name), self.get_metadata(), stream, file_output)

    def _render(self) -> np.ndarray:
        """The 10-bit mosaic of this frame, rendered once."""
        if self._bayer is None:
            from rig.model.camera import CameraModel
            from rig.model.pose import Pose
            from rig.model.room import Room
            from rig.sim.render import SceneOptions, Simulator

            w, h = self.picam2._mode["size"]
            full = CameraModel.load()
            camera = full.scaled_to(w, h).with_timing(LINE_TIME_US, float(self._metadata["ExposureTime"]))
            pose = RIG.pose() if RIG.pose else Pose.upward([1.623, 1.010, 0.256], 0.0)
            gain = self._metadata["AnalogueGain"]
            scene = SceneOptions(peak_level=0.8 * gain, ambient_level=0.003 * gain)
            self._bayer = Simulator(Room.load(), camera, scene=scene).render(pose, seed=self.frame).bayer
        return self._bayer



def _mode_score(mode, bit_depth, size) -> float:
    """libcamera's choice of sensor mode for a requested output size and depth."""
    def score(desired, actual):
        d = desired - actual
        return -d / 4 if d < 0 else d * 2
    mw, mh = mode["size"]
    s = score(size[0], mw) + score(size[1], mh)
    s += 1500 * score(size[0] / size[1], mw / mh)
    s += 500 * abs(bit_depth - mode["format"].bit_depth)
    return s


def _delivered_raw_format(asked: str, native_order: str) -> str:
    """The raw format the pipeline configures for the one asked: the sensor's order through the
    module's rotation; on a Pi 5 (PiSP) samples unpacked to 16 bits, or compressed if packed."""
    fmt = SensorFormat(asked)
    order = _rotated(native_order, RIG.rotation)
    if RIG.platform == "pisp":
        return f"{order}_PISP_COMP1" if fmt.packing else f"S{order}16"
    fmt.bayer_order = order
    return fmt.format


def _raw_stride(fmt: str, width: int) -> int:
    f = SensorFormat(fmt)
    if f.packing == "PISP_COMP1":
        row = width                            # 8 bits per pixel, compressed
    elif f.packing == "CSI2P":
        row = width * f.bit_depth // 8
    else:
        row = width * (2 if f.bit_depth > 8 else 1)
    return int(math.ceil(row / STRIDE_ALIGN) * STRIDE_ALIGN)


def _raw_buffer(bayer10: np.ndarray, stream: dict) -> np.ndarray:
    """The raw stream as the driver lays it out: (h, stride) bytes, junk in the padding."""
    fmt = SensorFormat(stream["format"])
    h, w = bayer10.shape
    out = np.full((h, stream["stride"]), 0xA5, dtype=np.uint8)
    values = _at_depth(bayer10, fmt.bit_depth)
    if fmt.packing == "PISP_COMP1":
        raise NotImplementedError("the fake does not encode PiSP compression (vlp-rig asks for unpacked raw)")
    if fmt.packing == "CSI2P" and fmt.bit_depth == 10:
        quads = values.reshape(h, w // 4, 4).astype(np.uint16)
        packed = np.empty((h, w // 4, 5), dtype=np.uint8)
        packed[..., :4] = (quads >> 2).astype(np.uint8)
        packed[..., 4] = ((quads[..., 0] & 3) | (quads[..., 1] & 3) << 2 | (quads[..., 2] & 3) << 4
                          | (quads[..., 3] & 3) << 6).astype(np.uint8)
        out[:, : w * 5 // 4] = packed.reshape(h, -1)
    elif fmt.bit_depth > 8:
        out[:, : w * 2] = values.astype("<u2").view(np.uint8).reshape(h, w * 2)
    else:
        out[:, :w] = values.astype(np.uint8)
    return out


def _at_depth(bayer10: np.ndarray, bit_depth: int) -> np.ndarray:
    """A 10-bit mosaic at another sample width: fewer bits drop the LSBs; a Pi 5's 16-bit
    samples hold the sensor's bits at the top (black 64 at 10 bits is 4096, as SensorBlackLevels)."""
    if bit_depth == 10:
        return bayer10
    if bit_depth > 10:
        return (bayer10.astype(np.uint16) << (bit_depth - 10)).astype(np.uint16)
    return (bayer10 >> (10 - bit_depth)).astype(np.uint16)


def _rgb_buffer(bayer10: np.ndarray, stream: dict) -> np.ndarray:
    import cv2

    w, h = stream["size"]
    rgb = cv2.cvtColor(bayer10, cv2.COLOR_BayerBGGR2RGB)
    rgb = cv2.resize((np.clip(rgb.astype(np.int32) - 64, 0, 959) >> 2).astype(np.uint8), (w, h))
    # picamera2's names are DRM fourcc orders: BGR888 arrays hold R, G, B; RGB888 hold B, G, R.
    alpha = np.full((h, w), 255, np.uint8)
    arrays = {"BGR888": lambda: rgb, "RGB888": lambda: rgb[:, :, ::-1].copy(),
              "XBGR8888": lambda: np.dstack([rgb, alpha]), "XRGB8888": lambda: np.dstack([rgb[:, :, ::-1], alpha]),
              "YUV420": lambda: cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV_I420)}
    return arrays[stream["format"]]()
