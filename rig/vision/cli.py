"""`vlp-rig locate` (images -> poses, the JSON lines of docs/formats.md) and `vlp-rig bench`.

locate: each argument is an image or a folder; a folder expands to its images in natural order
(VLP_6_2 before VLP_6_10). Where a folder holds a DNG and a TIFF/PNG/JPEG of the same name, the
TIFF/PNG/JPEG is located (`--raw` prefers the DNG: the fast path). Room and camera come from
--room/--camera, else --config, else a room.toml/camera.yaml beside the images (a simulated or
captured folder carries them), else the embedded thesis room and camera. With --json one object
per image per line goes to stdout; logs and the progress bar go to stderr. A frame without a
trustworthy pose is a line with "ok": false and a reason; the batch still exits 0.
--model adds a learned LED-ID classifier (voting with the frequency decoder, or replacing it with
--id-mode replace); --yolo locates with a YOLO detector's boxes instead (rig.vision.models). Without
them, --config's [positioning] model / id_mode / yolo apply. A model that cannot be used is an
error (exit 2) before any image is read. --jobs N and --scheduler ADDRESS locate the batch on N
processes or a Dask cluster (rig.vision.batch) and print the same lines in the same order.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import time
from pathlib import Path

from tqdm import tqdm

from rig import config as rigconfig
from rig.errors import ConfigError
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

    b = sub.add_parser("bench", help="accuracy and latency on simulated frames with ground truth",
                       description="Render each scenario (or read --data DIR) and report fix rate, errors, "
                                   "ID accuracy and latency per stage, on one core.")
    b.add_argument("--scenario", action="append",
                   help="scenario name, or track for the live stream (repeatable; default: all)")
    b.add_argument("--quick", action="store_true", help="a few frames of three scenarios (< 1 minute)")
    b.add_argument("--full", action="store_true", help="thesis grid with the thesis's 2° servo step")
    b.add_argument("--points", help="thesis-grid floor points, comma-separated (default: all 12)")
    b.add_argument("--data", help="a simulated folder (room.toml, camera.yaml, truth.jsonl, images)")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--tiff-frames", type=int, default=2, help="frames per scenario timed from a TIFF file")
    b.add_argument("--threads", type=int, default=1, help="OpenCV threads (default 1: one core)")
    b.add_argument("--json", action="store_true", help="print each scenario's summary as a JSON line")
    b.add_argument("--real", nargs="?", const="", metavar="DIR",
                   help="also locate every real frame the project knows, found under DIR "
                        "(default: shared/real beside the source checkout), against what is known about it")
    learned = b.add_mutually_exclusive_group()
    learned.add_argument("--model", metavar="M.onnx", help="LED-ID classifier ONNX or builtin:NAME, as for locate")
    learned.add_argument("--yolo", metavar="Y.onnx", help="YOLO detector ONNX or builtin:NAME: the detector path (its boxes name the LEDs)")
    b.add_argument("--id-mode", choices=("vote", "replace"), default="vote",
                   help="with --model: vote with the frequency decoder (default) or replace it")
    b.add_argument("--yolo-centres", choices=("outline", "box"), default="outline",
                   help="with --yolo: the outlines in the boxes (default) or the box centres (the thesis's way)")
    b.add_argument("--compare", action="store_true",
                   help="one row per path on the same frames: ROI + decoder, + CNN vote, CNN replacing the "
                        "decoder, detector + PnP (box centres) and detector + outlines (--model / --yolo name the "
                        "models; default the builtin ones)")
    b.set_defaults(func=run_bench)


# --- locate --------------------------------------------------------------------------------

def _room_and_camera(args, images: list[Path], cfg):
    folders = {p.parent for p in images}
    beside = next(iter(folders)) if len(folders) == 1 else None
    room, camera = rigconfig.resolve_room_and_camera(cfg, args.room, args.camera, beside)
    log.info("room %s, camera %s", room.source, camera.source)
    return room, camera


def run_locate(args) -> int:
    from rig.vision.frames import list_images
    from rig.vision.models import choice_for_config, make_locator

    for given in map(Path, args.images):
        if not given.exists():
            raise ConfigError(f"{given}: no such image or folder")
        if given.is_dir() and not list_images([given]):
            raise ConfigError(f"{given}: no images in it (DNG, TIFF, PNG, JPEG)")
    images = list_images(args.images, args.raw)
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
    bar = tqdm(zip(images, results), total=len(images), unit="image", file=sys.stderr,
               disable=args.json or len(images) < 2)
    fixes, reasons = 0, set()
    for path, result in bar:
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
                bar.write(_human_line(doc), file=sys.stdout)
        except BrokenPipeError:                # e.g. `vlp-rig locate --json DIR | head`
            sys.stdout = open(os.devnull, "w")
            return 0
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


def _human_line(doc: dict) -> str:
    # the border is said once on stderr already; a row time off the camera file's, per frame
    notes = "".join(f"\n  note: {n}" for n in doc.get("notes", ()) if "border" not in n)
    return _pose_line(doc) + notes


def _pose_line(doc: dict) -> str:
    if doc["ok"]:
        x, y, z = doc["position_m"]
        ids = ",".join(led["id"] for led in doc["leds"])
        roll, pitch, yaw = (number(a) for a in doc["rpy_deg"])
        return (f"{doc['image']}: x {number(x, 3)} y {number(y, 3)} z {number(z, 3)} m  rpy {roll} "
                f"{pitch} {yaw}°  {len(doc['leds'])} LEDs ({ids})  "
                f"rms {doc['reprojection_rms_px']:.2f} px  {doc['elapsed_ms']:.0f} ms")
    return f"{doc['image']}: no fix: {doc['reason']}"


# --- bench ---------------------------------------------------------------------------------

TRACK = "track"     # the live stream's bench (rig.track.stream_bench), after the scenarios
SURVEY_WALK = "survey-walk"   # the self-survey's bench (rig.calib.selfsurvey_bench), only when named


def _track_bench(args) -> dict:
    from rig.track import stream_bench as track_bench

    frames = round((0.5 if args.quick else 2.0) * 30)
    bar = tqdm(total=frames, unit="frame", desc="track (rendering)", file=sys.stderr, disable=not sys.stderr.isatty())
    try:
        return track_bench.run(duration_s=frames / 30, seed=args.seed, progress=lambda: bar.update())
    finally:
        bar.close()


def _run_compare(args) -> int:
    """`bench --compare`: the paths of the thesis comparison on the same rendered frames (the
    detector twice: box centres, the thesis's way, and the outlines measured in its boxes)."""
    from rig.sim import scenarios as sc
    from rig.vision import locator_bench as bench
    from rig.vision.models import load_classifier, load_yolo, make_locator, resolve_model
    from rig.model.room import Room

    if args.data:
        raise ConfigError("--compare renders scenarios; it does not take --data")
    model = resolve_model(args.model or "builtin:led_id_small")
    yolo = resolve_model(args.yolo or "builtin:led_detector")
    load_classifier(model, Room.load())
    load_yolo(yolo, Room.load())
    makers = {"roi+decoder": lambda r, c: make_locator(r, c),
              "roi+decoder+cnn-vote": lambda r, c: make_locator(r, c, model=model, id_mode="vote"),
              "roi+cnn (replaces decoder)": lambda r, c: make_locator(r, c, model=model, id_mode="replace"),
              "detector+pnp": lambda r, c: make_locator(r, c, yolo=yolo, yolo_centres="box"),
              "detector+outlines": lambda r, c: make_locator(r, c, yolo=yolo)}
    names = args.scenario or list(sc.QUICK_NAMES if args.quick else sc.NAMES)
    points = args.points.split(",") if args.points else None
    started = time.perf_counter()
    for name in names:
        scenario = sc.build(name, quick=args.quick, full=args.full, seed=args.seed, points=points)
        results = bench.run_paths(scenario, makers, tiff_frames=args.tiff_frames)
        for path, (records, tiffs) in results.items():
            summary = bench.summarize(f"{name} [{path}]", records, tiffs)
            summary["path"] = path
            print(bench.to_json_line(summary) if args.json else bench.format_summary(summary), flush=True)
    print(f"bench --compare finished in {time.perf_counter() - started:.0f} s", file=sys.stderr)
    return 0


def _bench_locator(args):
    """(room, camera) -> the locator the bench runs: --model/--id-mode/--yolo as `locate` takes
    them; the model file is checked once, before any frame is rendered."""
    from rig.vision.models import load_classifier, load_yolo, make_locator, resolve_model
    from rig.model.room import Room

    model = resolve_model(args.model) if args.model else None
    yolo = resolve_model(args.yolo) if args.yolo else None
    if model is not None:
        load_classifier(model, Room.load(), args.id_mode)      # a wrong file fails before any frame
    if yolo is not None:
        load_yolo(yolo, Room.load())
    centres = {"yolo_centres": args.yolo_centres} if yolo is not None else {}
    return lambda room, camera, **options: make_locator(room, camera, model=model, id_mode=args.id_mode, yolo=yolo,
                                                        **centres, **options)


def run_bench(args) -> int:
    import cv2

    from rig.sim import scenarios as sc
    from rig.vision import locator_bench as bench

    cv2.setNumThreads(max(1, args.threads))
    if args.compare:
        return _run_compare(args)
    make_locator = _bench_locator(args)
    started = time.perf_counter()
    summaries = []
    if args.data:
        records = bench.run_folder(args.data, make_locator=make_locator)
        summaries.append(bench.summarize(Path(args.data).name, records))
    else:
        names = args.scenario or list(sc.QUICK_NAMES if args.quick else sc.NAMES) + [TRACK]
        points = args.points.split(",") if args.points else None
        unknown = [n for n in names if n not in sc.NAMES and n not in (TRACK, SURVEY_WALK)]
        if unknown:
            raise ConfigError(f"--scenario {unknown[0]}: no such scenario; the scenarios are "
                              f"{', '.join(sc.NAMES)}, {TRACK}, {SURVEY_WALK}")
        try:
            built = [sc.build(n, quick=args.quick, full=args.full, seed=args.seed, points=points)
                     for n in names if n not in (TRACK, SURVEY_WALK)]
        except ValueError as exc:
            raise ConfigError(f"--points {args.points}: {exc}") from None
        bar = tqdm(total=sum(len(s.shots) for s in built), unit="frame", file=sys.stderr,
                   disable=not sys.stderr.isatty())
        for scenario in built:
            bar.set_description(scenario.name)
            records, tiffs = bench.run_scenario(scenario, tiff_frames=args.tiff_frames, progress=lambda: bar.update(),
                                                make_locator=make_locator)
            summaries.append(bench.summarize(scenario.name, records, tiffs))
            if not args.json:
                bar.write(bench.format_summary(summaries[-1]), file=sys.stdout)
                sys.stdout.flush()
        bar.close()
        if TRACK in names:
            summaries.append(_track_bench(args))
        if SURVEY_WALK in names:
            from rig.calib import selfsurvey_bench
            summaries.append(selfsurvey_bench.run(args.seed, args.quick))
            if not args.json:
                print(selfsurvey_bench.format_summary(summaries[-1]), flush=True)
    if args.data and not args.json:
        print(bench.format_summary(summaries[-1]))
    if args.json:
        for s in summaries:
            print(bench.to_json_line(s))
    elif summaries and summaries[-1]["scenario"] == TRACK:
        from rig.track import stream_bench as track_bench
        print(track_bench.format_summary(summaries[-1]), flush=True)
    if args.real is not None:
        from rig.vision import real_frames

        results = real_frames.run_real(args.real or real_frames.DEFAULT_FOLDER)
        if args.json:
            for doc in real_frames.to_json(results):
                print(json.dumps(doc))
        else:
            print(real_frames.format_real(results))
    print(f"bench finished in {time.perf_counter() - started:.0f} s "
          f"(cv2 threads {cv2.getNumThreads()}, wall-clock latency; cpu = this thread's CPU time)",
          file=sys.stderr)
    return 0
