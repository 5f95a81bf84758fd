"""`vlp-rig locate`: images -> poses, the JSON lines of docs/formats.md (`vlp-rig bench` is rig.bench).

locate: each argument is an image or a folder; a folder expands to its images in natural order
(VLP_6_2 before VLP_6_10). Where a folder holds a DNG and a TIFF/PNG/JPEG of the same name, the
TIFF/PNG/JPEG is located (`--raw` prefers the DNG: the fast path). Room and camera come from
--room/--camera, else --config, else a room.toml/camera.yaml beside the images (a simulated or
captured folder carries them), else the embedded thesis room and camera. With --json one object
per image per line goes to stdout; logs and the progress bar go to stderr. A frame without a
trustworthy pose is a line with "ok": false and a reason; the batch still exits 0.
--model adds a learned LED-ID classifier (voting with the frequency decoder, or replacing it with
--id-mode replace); --yolo locates with a YOLO detector's boxes instead (rig.vision.locator_choice). Without
them, --config's [positioning] model / id_mode / yolo apply. A model that cannot be used is an
error (exit 2) before any image is read. --jobs N and --scheduler ADDRESS locate the batch on N
processes or a Dask cluster (rig.vision.batch) and print the same lines in the same order.
"""

from __future__ import annotations

import json
import logging
import os
import sys
from pathlib import Path

from rig import config as rigconfig
from rig.errors import ConfigError
from rig.progress import Progress
from rig.text import number

log = logging.getLogger("rig.vision")


def register(sub) -> None:
    p = sub.add_parser("locate", help="camera pose from images of the luminaires",
                       description="Locate the camera from each image: luminaires, IDs, centres, pose.")
    p.add_argument("images", nargs="+", metavar="IMAGE|DIR", help="DNG, TIFF, PNG or JPEG files, or folders")
    p.add_argument("--room", help="room TOML (default: config, room.toml beside the images, or embedded)")
    p.add_argument("--camera", help="camera YAML (default: config, camera.yaml beside the images, or embedded)")
    p.add_argument("--config", help="rig.toml")
    p.add_argument("--json", action="store_true", help="one JSON object per image per line on stdout")
    p.add_argument("--raw", action="store_true", help="in folders, prefer the DNG over the TIFF of a frame")
    p.add_argument("--kalman", action="store_true", help="smooth the positions of the sequence (a stream)")
    p.add_argument("--timings", action="store_true", help="add per-stage milliseconds (timings_ms) to each JSON line")
    spread = p.add_mutually_exclusive_group()
    spread.add_argument("--jobs", type=int, default=1, metavar="N",
                        help="locate with N processes (same output, same order; default 1)")
    spread.add_argument("--scheduler", metavar="ADDRESS",
                        help="locate on a Dask cluster (tcp://host:8786; the files on a shared filesystem)")
    learned = p.add_mutually_exclusive_group()
    learned.add_argument("--model", metavar="M.onnx",
                         help="LED-ID classifier ONNX, or builtin:led_id_small (the shipped CNN)")
    learned.add_argument("--yolo", metavar="Y.onnx", help="YOLO detector ONNX: its boxes name the LEDs (no ROI + decoder)")
    p.add_argument("--id-mode", choices=("vote", "replace"),
                   help="with --model: vote with the frequency decoder (default) or replace it")
    p.add_argument("--yolo-centres", choices=("outline", "box"),
                   help="with --yolo: each luminaire's image is the outline measured in its box (default: the "
                        "ROI path's centres, checks and covariance) or the box centre (the thesis's way)")
    p.set_defaults(func=run_locate)


# --- locate --------------------------------------------------------------------------------

def _room_and_camera(args, images: list[Path], cfg):
    folders = {p.parent for p in images}
    beside = next(iter(folders)) if len(folders) == 1 else None
    room, camera = rigconfig.resolve_room_and_camera(cfg, args.room, args.camera, beside)
    log.info("room %s, camera %s", room.source, camera.source)
    return room, camera


def run_locate(args) -> int:
    from rig.bench.real import known_frames
    from rig.vision.frames import IMAGE_SUFFIXES, list_images
    from rig.vision.locator_choice import choice_for_config, make_locator

    for given in map(Path, args.images):
        if not given.exists():
            raise ConfigError(f"{given}: no such image or folder")
        if given.is_file() and given.suffix.lower() not in IMAGE_SUFFIXES:
            # named by hand, so a slip (`locate rig.toml`): refused before any frame is read
            raise ConfigError(f"{given}: not an image (DNG, TIFF, PNG or JPEG); a room or camera file goes "
                              "with --room / --camera")
    images = list_images(args.images, args.raw)
    for given in map(Path, args.images):
        if given.is_dir() and not any(image.parent == given for image in images):
            raise ConfigError(f"{given}: no images in it (DNG, TIFF, PNG, JPEG)")
    cfg = rigconfig.load(args.config)
    room, camera = _room_and_camera(args, images, cfg)
    if not camera.row_time_us and not (args.yolo or cfg.positioning.yolo):
        raise ConfigError(f"{camera.source}: no row_time_us, so no LED can be identified by its blink "
                          "frequency; measure it with `vlp-rig calibrate rowtime` (or give a camera file that has it)")
    if args.id_mode and not (args.model or cfg.positioning.model) or args.id_mode and args.yolo:
        log.warning("--id-mode %s has no effect without an LED-ID classifier (--model)", args.id_mode)
    if args.jobs < 1:
        raise ConfigError(f"--jobs {args.jobs}: give 1 or more processes")
    choice = choice_for_config(cfg, model=args.model, id_mode=args.id_mode, yolo=args.yolo,
                               yolo_centres=args.yolo_centres)
    locator = make_locator(room, camera, **choice, kalman=args.kalman)   # a bad model fails before any image
    results = _located(args, images, locator, room, camera, choice)
    bar = Progress(len(images), "locate", "image", plain=args.json)    # text mode: a line per image anyway
    known = [] if args.json else known_frames()
    fixes, reasons = 0, set()
    for path, result in zip(images, results):
        fixes += result.ok
        reasons.add("" if result.ok else _without_name(result.reason, path))
        doc = result.to_json(path.name)
        doc["path"] = str(path)            # the file as given: eval pairs a frame by where it is
        if args.timings:
            doc["timings_ms"] = {k: round(v, 2) for k, v in result.timings.items()}
        try:
            if args.json:
                print(json.dumps(doc), flush=True)
            else:
                bar.write(_human_line(doc, room, _known_frame(path, known)), file=sys.stdout)
        except BrokenPipeError:                # e.g. `vlp-rig locate --json DIR | head`
            sys.stdout = open(os.devnull, "w")
            return 0
        bar.update()
    bar.close()
    if not args.json:
        print(f"{fixes} of {len(images)} images located", file=sys.stderr)
    (reason,) = reasons if len(reasons) == 1 else ("",)
    if not fixes and "camera file" in reason:
        # One camera-file mismatch failing every frame is a configuration error, not bad frames.
        raise ConfigError(f"no image located, every one for the same reason: {reason}")
    return 0


def _located(args, images, locator, room, camera, choice):
    """The LocateResult of each image in order: here, in --jobs processes or on --scheduler's
    cluster (rig.vision.batch), which locate without the stream filter; it is applied here, in order."""
    if args.jobs == 1 and not args.scheduler:
        return (locator.locate_file(path, timestamp_s=float(n)) for n, path in enumerate(images))
    from rig.vision import batch
    from rig.vision.kalman import ConstantVelocityFilter
    from rig.vision.locator import apply_filter

    spec = batch.LocatorSpec(room, camera, **choice)
    if args.scheduler:
        results = batch.locate_on_cluster(spec, images, args.scheduler)
    else:
        results = batch.locate_in_processes(spec, images, args.jobs)
    stream_filter = ConstantVelocityFilter() if args.kalman else None

    def in_order():
        for n, result in enumerate(results):
            if stream_filter is not None:
                apply_filter(stream_filter, result, float(n))
            yield result
    return in_order()


def _without_name(reason: str, path: Path) -> str:
    return reason.replace(str(path), "").replace(path.name, "")


def _human_line(doc: dict, room, known) -> str:
    """The pose line, then what the frame showed beside it: the row time its stripes give, a
    centred border, the room's handedness where the file declares it, the error against the
    known point of a real frame (`known`: its entry in rig/data/real_frames.toml, or None) and
    any other note."""
    lines = [_pose_line(doc)]
    if doc.get("row_time_us"):
        lines.append(f"  rows {doc['row_time_us']:.2f} µs, as the stripes show them")
    lines += [f"  border: {n}" for n in doc.get("notes", ()) if "border" in n]
    if room.surveyed_from_below:
        lines.append(f"  room {room.source}: surveyed from below (surveyed_from_below = true): x mirrored, "
                     "the pose in the file's own coordinates")
    if known is not None and doc["ok"] and known.position_m is not None:
        error = sum((a - b) ** 2 for a, b in zip(doc["position_m"], known.position_m)) ** 0.5
        where = ", ".join(f"{v:.3f}" for v in known.position_m)
        lines.append(f"  known point ({known.image} in rig/data/real_frames.toml): ({where}) m, "
                     f"{100 * error:.1f} cm from this pose" +
                     (f" (target {100 * known.tolerance_m:g} cm)" if known.tolerance_m else ""))
    lines += [f"  note: {n}" for n in doc.get("notes", ()) if "border" not in n]
    return "\n".join(lines)


def _known_frame(path: Path, frames):
    """The real_frames.toml entry of the photograph at `path` (its path ends in the entry's), or None."""
    where = path.resolve().as_posix()
    return next((f for f in frames if where.endswith("/" + f.image)), None)


def _pose_line(doc: dict) -> str:
    if doc["ok"]:
        x, y, z = doc["position_m"]
        ids = ",".join(led["id"] for led in doc["leds"])
        roll, pitch, yaw = (number(a) for a in doc["rpy_deg"])
        return (f"{doc['image']}: x {number(x, 3)} y {number(y, 3)} z {number(z, 3)} m  rpy {roll} "
                f"{pitch} {yaw}°  {len(doc['leds'])} LEDs ({ids})  "
                f"rms {doc['reprojection_rms_px']:.2f} px  {doc['elapsed_ms']:.0f} ms")
    return f"{doc['image']}: no fix: {doc['reason']}"
