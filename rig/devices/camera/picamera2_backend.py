"""The IMX219 through picamera2/libcamera: full-resolution unpacked raw at manual, minimum exposure.

Only this module imports picamera2, and only when the backend is opened (picamera2 imports
libcamera and probes devices at import). The camera is configured once:
- the sensor mode with the most pixels (then the most bits), as an *unpacked* raw stream
  (16 bits per pixel), and a small main stream so the ISP does little work;
- auto-exposure and auto white balance off (AeEnable, and where libcamera >= 0.5 advertises
  them ExposureTimeMode/AnalogueGainMode manual), ExposureTime (the mode's minimum unless
  configured) and AnalogueGain set by hand; the values that reach the sensor are read back
  from the frames' metadata, waiting the few frames libcamera takes to apply them;
- the Bayer order read from the configured raw format, never assumed (libcamera lists the
  IMX219's modes in its native RGGB; the module's 180° rotation delivers BGGR);
- on a Pi 4 (Unicam) the unpacked raw is 16-bit words holding 10 bits; on a Pi 5 (PiSP) it is
  `SBGGR16`, the sensor's bits at the top of each sample (black 4096, white 65535); a packed
  (`_CSI2P`) or PiSP-compressed (`_PISP_COMP1`) stream is refused.
Each capture is `capture_request(flush=<now>)` (a frame whose exposure began after the call,
i.e. after the servo stopped; the time is given on SensorTimestamp's own clock, CLOCK_BOOTTIME,
where picamera2's `flush=True` would take CLOCK_MONOTONIC, which lags it after a suspend), its raw array cropped out of the padded stride, its metadata,
its DNG (`save_dng`), then `release()`.

`stream(binning, fps)` (for `vlp-rig track`) switches to a video configuration
(`create_video_configuration`, picamera2.py) whose raw stream is the sensor mode of that
binning (the IMX219's 1640x1232 2x2-binned mode, up to 41.85 fps), with FrameDurationLimits
pinning the frame rate and the same manual exposure and gain; it then calls
`capture_request()` in a loop on the started camera (no flush: picamera2.py `process_requests`
keeps at most one completed request and recycles the others to libcamera, so a slow consumer
misses frames and never queues them; but it runs a waiting capture before it trims, so under
load the frame handed over is the oldest of the event loop's pass, not always the newest), reads
`make_array("raw")`, the metadata (SensorTimestamp, FrameDuration) and releases the request
at once so the buffer goes back to the queue. No DNG per frame. When the stream ends the still
configuration is restored.

A capture that times out leaves its job in picamera2's queue, and `stop()` would wait behind
it for ever (picamera2.py: `dispatch_functions`, `stop`): the queue is flushed at once
(`cancel_all_and_flush`), and closing calls only `close()`, which ends picamera2's event loop
before it stops the camera. At start-up one tiny DNG goes through picamera2's own DNG path, so a
PyPI PiDNG shadowing the apt one is named then, not at the first frame of a session.
"""

from __future__ import annotations

import importlib
import io
import logging
import re

import numpy as np

from rig.devices.base import Camera, CameraError, InstallError, RawFrame, sensor_clock_ns

log = logging.getLogger(__name__)

# picamera2's raw formats (formats.BAYER_FORMATS): S<order><bits>[_CSI2P], and the Pi 5's
# compressed <order>_PISP_COMP1 (no S, no bits: 16-bit samples); picamera2 releases before
# libcamera's rename called it <order>16_PISP_COMP1, which is still read.
_BAYER = re.compile(r"^S?(RGGB|GRBG|GBRG|BGGR)(\d+)?(?:_(\w+))?$")
PISP_COMPRESSED_BITS = 16
MAIN_STREAM_SIZE = (640, 480)     # unused by vlp-rig; kept small to spare the ISP and memory
MANUAL = 1                        # libcamera's ExposureTimeModeManual / AnalogueGainModeManual


def parse_raw_format(fmt: str) -> tuple[str, int, str | None]:
    """'SBGGR10' -> ('BGGR', 10, None); 'SBGGR10_CSI2P' -> ('BGGR', 10, 'CSI2P');
    'BGGR_PISP_COMP1' -> ('BGGR', 16, 'PISP_COMP1')."""
    match = _BAYER.match(str(fmt))
    packing = match.group(3) if match else None
    if not match or (match.group(2) is None and packing != "PISP_COMP1"):
        raise CameraError(f"raw format {fmt!r} is not a Bayer format (S<order><bits>[_packing])")
    bits = int(match.group(2)) if match.group(2) else PISP_COMPRESSED_BITS
    return match.group(1), bits, packing


def check_unpacked(delivered: str, asked: str) -> None:
    """Refuse a raw stream vlp-rig cannot read sample by sample, naming what came and what was asked."""
    _, _, packing = parse_raw_format(delivered)
    if packing == "PISP_COMP1":
        raise CameraError(f"the camera delivered PiSP-compressed raw {delivered} (a Pi 5 default); "
                          f"unpacked {asked} was asked for")
    if packing:
        raise CameraError(f"the camera delivered packed raw {delivered}; unpacked {asked} was asked for")


def gain_code(gain: float) -> float:
    """The IMX219's analogue gain register for a gain, unrounded (gain = 256 / (256 - code))."""
    return 256.0 - 256.0 / gain


APT_NUMPY_FIX = ("a pip numpy shadows the apt numpy that python3-simplejpeg and picamera2 are built "
                 "against; remove it from the virtual environment (`pip uninstall numpy` there, then "
                 "systemd/install.sh again, which pins numpy to the system's)")


def _import_picamera2():
    """picamera2, or an InstallError naming the fix: missing (apt), or broken by a numpy that is not
    the one apt's compiled modules were built against (picamera2 issues #1088/#1211: numpy 1.x and
    2.x are binary incompatible, seen as ValueError "numpy.dtype size changed" or an ImportError
    "compiled using NumPy 1.x cannot be run in NumPy 2")."""
    try:
        return importlib.import_module("picamera2")
    except ModuleNotFoundError as exc:
        if exc.name not in ("picamera2", "libcamera"):
            raise InstallError(f"picamera2 cannot be imported: {exc}: install the apt packages "
                               "(sudo apt install python3-picamera2 --no-install-recommends)") from exc
        raise InstallError("the picamera2 backend needs picamera2: on the Pi run `sudo apt install "
                           "python3-picamera2 --no-install-recommends` and make the virtual environment with "
                           f"--system-site-packages ({exc})") from exc
    except (ImportError, ValueError, AttributeError, TypeError) as exc:
        detail = f"{type(exc).__name__}: {exc}"
        if _is_numpy_abi(detail):
            raise InstallError(f"picamera2 cannot be imported with numpy {np.__version__} ({detail}): "
                               f"{APT_NUMPY_FIX}") from exc
        raise InstallError(f"picamera2 cannot be imported ({detail}); `vlp-rig doctor` checks the install") from exc


def _is_numpy_abi(detail: str) -> bool:
    """Whether an import error reads like a numpy binary incompatibility."""
    words = ("dtype size changed", "binary incompatibility", "numpy 1.x", "numpy 2", "_array_api",
             "multiarray failed to import", "numpy.core.multiarray")
    return any(w in detail.lower() for w in words)


class Picamera2Camera(Camera):
    """A Raspberry Pi camera (IMX219) as vlp-rig needs it: raw, full resolution, manual exposure."""

    def __init__(self, camera_index: int = 0, *, exposure_us: float = 0.0, analogue_gain: float = 1.0,
                 module=None, capture_timeout_s: float = 5.0, apply_frames: int = 12):
        picamera2 = module or _import_picamera2()
        self.capture_timeout_s = capture_timeout_s
        self._cam = None
        try:
            self._cam = picamera2.Picamera2(camera_index)
        except IndexError:
            raise CameraError(f"no camera number {camera_index}: is the ribbon cable in and the camera "
                              "enabled (libcamera-hello --list-cameras)?") from None
        except Exception as exc:
            raise CameraError(f"cannot open camera {camera_index}: {exc} (is another program using it?)") from exc
        try:
            self._configure()
            self._start_manual(float(exposure_us), float(analogue_gain), apply_frames)
        except CameraError:
            self.close()
            raise
        except Exception as exc:
            self.close()
            raise CameraError(f"cannot configure camera {camera_index}: {type(exc).__name__}: {exc}") from exc

    # --- set-up -------------------------------------------------------------------------------

    def _configure(self) -> None:
        cam = self._cam
        modes = [m for m in cam.sensor_modes if "size" in m and "unpacked" in m]
        if not modes:
            raise CameraError("the camera lists no raw sensor modes")
        mode = max(modes, key=lambda m: (m["size"][0] * m["size"][1], m["bit_depth"]))
        config = cam.create_still_configuration(main={"size": MAIN_STREAM_SIZE},
                                                raw={"format": mode["unpacked"], "size": tuple(mode["size"])},
                                                buffer_count=2)
        cam.configure(config)
        raw = cam.camera_configuration()["raw"]
        check_unpacked(raw["format"], mode["unpacked"])
        self.pattern, self.bit_depth, _ = parse_raw_format(raw["format"])
        self.width, self.height = (int(v) for v in raw["size"])
        self.stride = int(raw["stride"])
        if (self.width, self.height) != tuple(mode["size"]):
            raise CameraError(f"raw stream is {self.width}x{self.height}, not the full {mode['size'][0]}x{mode['size'][1]}")
        self.raw_format = dict(raw)
        self.mode = mode

    def _start_manual(self, exposure_us: float, gain: float, apply_frames: int) -> None:
        cam = self._cam
        limits = cam.camera_controls
        exp_min, exp_max, _ = limits["ExposureTime"]
        gain_min, gain_max, _ = limits["AnalogueGain"]
        target = exposure_us or float(exp_min)
        if not exp_min <= target <= exp_max:
            raise CameraError(f"exposure {target:g} µs is outside the camera's {exp_min}..{exp_max} µs")
        if not gain_min <= gain <= gain_max:
            raise CameraError(f"analogue gain {gain:g} is outside the camera's {gain_min:g}..{gain_max:g}")
        manual = {"AeEnable": False, "AwbEnable": False, "ExposureTime": int(round(target)), "AnalogueGain": gain,
                  # libcamera >= 0.5 decides auto/manual per control; AeEnable alone may be ignored there
                  "ExposureTimeMode": MANUAL, "AnalogueGainMode": MANUAL}
        cam.set_controls({k: v for k, v in manual.items() if k in limits})
        cam.start()
        self.requested_exposure_us, self.requested_gain = target, gain
        seen = {}
        for _ in range(apply_frames):
            request = self._request(flush=False)
            try:
                seen = request.get_metadata()
            finally:
                request.release()
            if self._matches(seen):
                self._check_dng_writer(seen)
                self.exposure_us = float(seen["ExposureTime"])
                self.analogue_gain = float(seen["AnalogueGain"])
                log.info("manual exposure applied: %s µs, gain %.3f", self.exposure_us, self.analogue_gain)
                return
        raise CameraError(f"the camera did not apply the manual exposure: asked {target:g} µs at gain {gain:g}, "
                          f"it reports {seen.get('ExposureTime')} µs at gain {seen.get('AnalogueGain')} after "
                          f"{apply_frames} frames (is auto-exposure still on?)")

    def _matches(self, md: dict) -> bool:
        """Exposure within a line or two (it is whole lines), gain within one gain code.

        libcamera's IMX219 helper truncates a gain to the code below (CamHelperImx219::gainCode,
        `(uint32_t)(256 - 256 / gain)`) and reports that code's gain: 9.1 comes back 8.83."""
        exposure, gain = md.get("ExposureTime"), md.get("AnalogueGain")
        if exposure is None or gain is None:
            return False
        tolerance = max(25.0, 0.02 * self.requested_exposure_us)
        return (abs(exposure - self.requested_exposure_us) <= tolerance
                and abs(gain_code(gain) - gain_code(self.requested_gain)) <= 1.0 + 1e-6)

    def _check_dng_writer(self, metadata: dict) -> None:
        """Write one 16x16 DNG through picamera2's own save_dng path (Helpers.save_dng).

        Newer picamera2 calls PiDNG's `Picamera2Camera(config, metadata, model)`; PyPI's pidng
        takes two arguments, so a pip-installed copy shadowing the apt python3-pidng fails every
        save_dng with a TypeError. Found here it is one clear error instead of a failed session."""
        helpers = getattr(self._cam, "helpers", None)
        if helpers is None or not hasattr(helpers, "save_dng"):
            return
        width = 16
        stride = width * (2 if self.bit_depth > 8 else 1)
        config = {"format": self.raw_format["format"], "size": (width, width), "stride": stride,
                  "framesize": stride * width}
        try:
            helpers.save_dng(np.zeros(stride * width, np.uint8), metadata, config, io.BytesIO())
        except TypeError as exc:
            raise CameraError(f"PiDNG {_module_origin('pidng')} cannot write picamera2's DNGs ({exc}): "
                              "it is probably PyPI's pidng shadowing the apt package; remove it "
                              "(pip uninstall pidng) and install python3-pidng with apt") from exc

    def _request(self, flush: bool):
        try:
            return self._cam.capture_request(flush=sensor_clock_ns() if flush else None,
                                             wait=self.capture_timeout_s)
        except TimeoutError as exc:
            # The timed-out job stays queued; left there it would take the next frame for nobody
            # (keeping its buffer) and make stop() wait behind it for ever.
            self._flush_jobs()
            raise CameraError(f"no frame from the camera within {self.capture_timeout_s:g} s "
                              f"(cable, power or driver?): {exc}") from exc
        except RuntimeError as exc:
            raise CameraError(f"the camera refused to capture: {exc}") from exc

    # --- the Camera interface -----------------------------------------------------------------

    def info(self) -> dict:
        if self._cam is None:
            raise CameraError("the camera is closed")
        props = self._cam.camera_properties
        return {
            "backend": "picamera2",
            "model": str(props.get("Model", "unknown")),
            "properties": {k: props[k] for k in ("Model", "Rotation", "PixelArraySize", "UnitCellSize") if k in props},
            "sensor_modes": [_mode_json(m) for m in self._cam.sensor_modes],
            "controls": {k: list(v) for k, v in self._cam.camera_controls.items()},
            "raw_format": {"format": self.raw_format["format"], "size": [self.width, self.height],
                           "stride": self.stride, "bayer_order": self.pattern, "bit_depth": self.bit_depth},
            "exposure_us": self.exposure_us,
            "analogue_gain": self.analogue_gain,
        }

    def capture(self) -> RawFrame:
        if self._cam is None:
            raise CameraError("the camera is closed")
        request = self._request(flush=True)
        try:
            metadata = request.get_metadata()
            buffer = request.make_array("raw")
            dng = io.BytesIO()
            request.save_dng(dng)
        except Exception as exc:
            raise CameraError(f"cannot read the captured frame: {type(exc).__name__}: {exc}") from exc
        finally:
            request.release()
        if not self._matches(metadata):
            raise CameraError(f"the frame's exposure is {metadata.get('ExposureTime')} µs at gain "
                              f"{metadata.get('AnalogueGain')}, not the {self.requested_exposure_us:g} µs "
                              f"at {self.requested_gain:g} set")
        bayer = self._unpack(buffer)
        return RawFrame(bayer, self.pattern, self._black_level(metadata), (1 << self.bit_depth) - 1, metadata,
                        dng.getvalue())

    def _unpack(self, buffer: np.ndarray, size: tuple[int, int] | None = None, stride: int | None = None) -> np.ndarray:
        """(h, stride) bytes of unpacked raw -> (h, w) uint16, the stride's padding dropped."""
        width, height = size or (self.width, self.height)
        stride = stride or self.stride
        if buffer.dtype != np.uint8 or buffer.shape != (height, stride):
            raise CameraError(f"raw buffer is {buffer.dtype} {buffer.shape}, expected uint8 ({height}, {stride})")
        return np.ascontiguousarray(buffer.view("<u2")[:, :width]).astype(np.uint16, copy=False)

    def _black_level(self, metadata: dict) -> int:
        levels = metadata.get("SensorBlackLevels")
        return int(levels[0]) >> (16 - self.bit_depth) if levels else 64 << max(self.bit_depth - 10, 0)

    # --- the video stream ---------------------------------------------------------------------

    def stream(self, *, binning: int = 2, fps: float = 30.0):
        """The sensor's `binning` mode at `fps` as raw frames, the newest each time (see module)."""
        if self._cam is None:
            raise CameraError("the camera is closed")
        mode = self._video_mode(binning, fps)
        raw = self._start_video(mode, fps)
        size, stride = tuple(int(v) for v in raw["size"]), int(raw["stride"])
        try:
            settled = False
            while True:
                request = self._request(flush=False)
                try:
                    metadata = request.get_metadata()
                    buffer = request.make_array("raw")
                finally:
                    request.release()          # the buffer goes back to libcamera's queue now
                if not settled:                # controls reach the sensor a few frames late
                    settled = self._matches(metadata)
                    if not settled:
                        continue
                yield RawFrame(self._unpack(buffer, size, stride), self.pattern, self._black_level(metadata),
                               (1 << self.bit_depth) - 1, metadata)
        finally:
            self._restore_still()

    def _video_mode(self, binning: int, fps: float) -> dict:
        """The raw sensor mode `binning` times smaller than the full one, fast enough for `fps`."""
        if binning < 1 or fps <= 0:
            raise CameraError(f"binning {binning} at {fps:g} fps: give binning >= 1 and a positive rate")
        want = (self.mode["size"][0] // binning, self.mode["size"][1] // binning)
        modes = [m for m in self._cam.sensor_modes if tuple(m.get("size", ())) == want and "unpacked" in m]
        if not modes:
            sizes = sorted({tuple(m["size"]) for m in self._cam.sensor_modes if "size" in m})
            raise CameraError(f"the camera has no {want[0]}x{want[1]} mode for binning {binning} (it has {sizes})")
        mode = max(modes, key=lambda m: m["bit_depth"])
        if fps > float(mode["fps"]) + 1e-6:
            raise CameraError(f"the {want[0]}x{want[1]} mode runs at most {float(mode['fps']):.2f} fps, "
                              f"not {fps:g}")
        return mode

    def _start_video(self, mode: dict, fps: float) -> dict:
        """Stop the still configuration, start the video one; the configured raw stream."""
        cam = self._cam
        self._flush_jobs()                     # nothing queued, so stop() cannot wait behind a job
        cam.stop()
        duration_us = int(round(1e6 / fps))
        limits = cam.camera_controls
        controls = {"FrameDurationLimits": (duration_us, duration_us), "AeEnable": False, "AwbEnable": False,
                    "ExposureTime": int(round(self.requested_exposure_us)), "AnalogueGain": self.requested_gain,
                    "ExposureTimeMode": MANUAL, "AnalogueGainMode": MANUAL}
        config = cam.create_video_configuration(main={"size": MAIN_STREAM_SIZE},
                                                raw={"format": mode["unpacked"], "size": tuple(mode["size"])},
                                                buffer_count=4,
                                                controls={k: v for k, v in controls.items() if k in limits})
        cam.configure(config)
        raw = cam.camera_configuration()["raw"]
        check_unpacked(raw["format"], mode["unpacked"])
        if tuple(raw["size"]) != tuple(mode["size"]):
            raise CameraError(f"video raw stream is {raw['size'][0]}x{raw['size'][1]}, not the "
                              f"{mode['size'][0]}x{mode['size'][1]} mode asked for")
        cam.start()
        log.info("streaming %dx%d %s at %.2f fps", *mode["size"], raw["format"], fps)
        return raw

    def _restore_still(self) -> None:
        """Back to the full-resolution still configuration at the same manual exposure."""
        if self._cam is None:
            return
        self._flush_jobs()
        self._cam.stop()
        self._configure()
        self._start_manual(self.requested_exposure_us, self.requested_gain, 12)

    def _flush_jobs(self) -> None:
        flush = getattr(self._cam, "cancel_all_and_flush", None)
        if flush is not None:
            flush()

    def close(self) -> None:
        """Release the camera. Only picamera2's close(): it stops the event loop, then the camera,
        never queueing behind a job; a separate stop() first could wait for ever."""
        cam, self._cam = self._cam, None
        if cam is not None:
            flush = getattr(cam, "cancel_all_and_flush", None)
            if flush is not None:
                flush()
            cam.close()


def _module_origin(name: str) -> str:
    """'pidng 4.0.9 from /path/site-packages/pidng' as far as it can be told."""
    try:
        from importlib import metadata

        module = importlib.import_module(name)
        version = getattr(module, "__version__", None) or metadata.version(name)
        return f"{version} from {getattr(module, '__path__', ['?'])[0]}"
    except Exception:  # noqa: BLE001 - only words for an error message
        return "(version unknown)"


def _mode_json(mode: dict) -> dict:
    out = {}
    for key, value in mode.items():
        out[key] = str(value) if key == "format" else (list(value) if isinstance(value, tuple) else value)
    return out
