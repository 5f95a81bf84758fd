"""`vlp-rig camera info` and `vlp-rig camera capture OUT`: the camera, checked by a person at the rig."""

from __future__ import annotations

import json
import time
from pathlib import Path

from rig import __version__
from rig import config as rigconfig, text
from rig.devices.registry import names as backend_names


def register(sub) -> None:
    p = sub.add_parser("camera", help="inspect the camera or capture one frame",
                       description="Camera checks: its sensor modes, limits and configured raw format; one frame to files.")
    csub = p.add_subparsers(dest="camera_command", metavar="ACTION", required=True)
    info = csub.add_parser("info", help="sensor modes, control limits, the configured raw format")
    capture = csub.add_parser("capture", help="capture one frame: OUT.dng, OUT.tiff and OUT.json",
                              description="Capture one frame at the configured exposure and write OUT.dng (raw), "
                                          "OUT.tiff (16-bit, demosaiced from the DNG) and OUT.json (sidecar). "
                                          "OUT may be a folder: the files are then named capture_<UTC time>.")
    capture.add_argument("out", metavar="OUT", help="file stem (or folder) for the frame")
    capture.add_argument("--no-dng", action="store_true", help="do not keep the DNG")
    capture.add_argument("--angle", type=float, help="sim backend: the simulated servo angle, degrees (default [servo] home_deg)")
    for q in (info, capture):
        q.add_argument("--config", help="rig.toml (default: the embedded simulated rig)")
        q.add_argument("--backend", choices=backend_names("camera"), help="override [camera] backend")
        q.add_argument("--binning", type=int, help="override [sim] binning (smaller simulated frames)")
    info.add_argument("--json", action="store_true", help="print one JSON object")
    info.set_defaults(func=run_info)
    capture.set_defaults(func=run_capture)


def _open(args, angle: float | None = None):
    from rig.wiring import open_camera

    cfg = rigconfig.load(args.config)
    if args.binning:
        cfg = cfg.with_overrides({"sim": {"binning": args.binning}})
    if (args.backend or cfg.camera.backend) == "picamera2":
        from rig.devices.holders import camera_busy
        from rig.errors import DeviceError

        busy = camera_busy()       # said before libcamera is asked for the camera
        if busy:
            raise DeviceError(busy)
    servo = None if angle is None else (lambda: angle)
    return open_camera(cfg, servo, backend=args.backend)


def run_info(args) -> int:
    with _open(args) as camera:
        info = camera.info()
    if args.json:
        print(json.dumps(info, default=str))
        return 0
    raw = info["raw_format"]
    print(f"backend: {info['backend']}    model: {info['model']}")
    print(f"configured raw: {raw['format']} {raw['size'][0]}x{raw['size'][1]}, stride {raw['stride']} bytes, "
          f"Bayer order {raw['bayer_order']}, {raw['bit_depth']} bits")
    print(f"exposure applied: {info['exposure_us']} µs at analogue gain {info['analogue_gain']:.3f}")
    print("sensor modes:")
    for mode in info["sensor_modes"]:
        size = mode.get("size", ["?", "?"])
        limits = mode.get("exposure_limits") or []
        used = _used_by(size, raw["size"])
        print(f"  {mode.get('format', '?'):>14} {size[0]}x{size[1]}  {mode.get('fps', '?')} fps  "
              f"exposure from {limits[0] if limits else '?'} µs{f'  <- {used}' if used else ''}")
    print("control limits (min, max, default):")
    for name in ("ExposureTime", "AnalogueGain", "FrameDurationLimits", "ColourGains"):
        if name in info["controls"]:
            print(f"  {name}: {tuple(info['controls'][name])}")
    return 0


def _used_by(size, raw_size) -> str:
    """Which commands stream a mode: the configured raw size is the captures', its 2x2 binning
    the live stream's (`track --binning`, default 2)."""
    size, raw_size = tuple(size), tuple(raw_size)
    if size == raw_size:
        return "capture, session, run (the configured raw size)"
    if size == (raw_size[0] // 2, raw_size[1] // 2):
        return "track (--binning 2, its default)"
    return ""


def run_capture(args) -> int:
    from rig.capture.files import build_sidecar, encode_frame, write_frame
    from rig.errors import RigError

    out = Path(args.out)
    if out.is_dir():
        out = out / time.strftime("capture_%Y%m%d-%H%M%S", time.gmtime())
    elif out.suffix.lower() in (".tiff", ".tif", ".dng", ".json"):
        out = out.with_suffix("")
    if not out.parent.is_dir():
        raise RigError(f"{out.parent}: no such folder")
    with _open(args, args.angle) as camera:
        info = camera.info()
        frame = camera.capture()
    encoded = encode_frame(frame, description=f"vlp-rig {__version__} {out.name}")
    sidecar = build_sidecar(out.name, frame, info.get("model", "unknown"), not args.no_dng,
                            extra={"backend": info.get("backend")})
    sizes = write_frame(out.parent, out.name, encoded, sidecar, write_dng=not args.no_dng)
    for name, size in sizes.items():
        print(f"{out.parent / name}  {text.size(size)}")
    return 0
