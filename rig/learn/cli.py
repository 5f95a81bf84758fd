"""`vlp-rig crops | label | train | train-detector | eval`: datasets from captures, the LED-ID CNN,
the luminaire detector, evaluation."""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

from rig import config as rigconfig
from rig.errors import ConfigError
from rig.progress import Progress, progress

log = logging.getLogger("rig.learn")

TEST_PER_CLASS = 400            # simulated test crops per LED after training
EVALUATE_TEST_PER_CLASS = 50    # ... when only judging a model: its figures in under a minute


def register(sub) -> None:
    _register_crops(sub)
    _register_label(sub)
    _register_train(sub)
    _register_train_detector(sub)
    _register_eval(sub)


def _add_room_camera(p) -> None:
    p.add_argument("--config", help="rig.toml; default: embedded")
    p.add_argument("--room", help="room TOML (default: --config's, else the capture folder's room.toml, else embedded)")
    p.add_argument("--camera", help="camera YAML (default: --config's, else the capture folder's camera.yaml, else embedded)")


def _register_crops(sub) -> None:
    p = sub.add_parser("crops", help="per-class 150x150 LED crops from captures of one known LED",
                       description="Detect the luminaire in every image of each capture folder (taken with "
                                   "one LED on), keep regions with at least 1/3 of the disc visible, letterbox "
                                   "them to 150x150 and write a balanced train/test split grouped by class.")
    p.add_argument("captures", nargs="+", help="capture folders (one LED each) or images")
    p.add_argument("--out", required=True, help="output folder: train/<LED>/, test/<LED>/, crops.json")
    p.add_argument("--led", help="the LED id that was on (default: the folder's room.toml if it has one LED)")
    p.add_argument("--recipe", choices=("letterbox", "disc", "rows"), default="letterbox",
                   help="letterbox: the thesis's (box to 150 px); disc: the whole disc to 150 px; "
                        "rows: a window of a fixed rolling-shutter time (the shipped small model's)")
    p.add_argument("--test-fraction", type=float, default=0.2)
    p.add_argument("--seed", type=int, default=0)
    _add_room_camera(p)
    p.set_defaults(func=run_crops)


def _register_label(sub) -> None:
    p = sub.add_parser("label", help="auto-label captures: YOLO txt, Pascal VOC XML, COCO JSON, data.yaml",
                       description="Box every luminaire with the pipeline's detector, name it with the frequency "
                                   "decoder or an ONNX classifier, add flipped copies, split train/val and write "
                                   "a dataset an Ultralytics trainer reads as is.")
    p.add_argument("captures", nargs="+", help="capture folders or images")
    p.add_argument("--out", required=True, help="dataset folder")
    p.add_argument("--model", help="LED-ID classifier ONNX (default: the frequency decoder names the LEDs)")
    p.add_argument("--no-flips", action="store_true", help="no flip augmentation")
    p.add_argument("--val-fraction", type=float, default=0.25)
    p.add_argument("--seed", type=int, default=0)
    _add_room_camera(p)
    p.set_defaults(func=run_label)


def _register_train(sub) -> None:
    p = sub.add_parser("train", help="train the LED-ID CNN and export it as ONNX (needs the train extra)",
                       description="Train the thesis CNN (Table 4.5) or the small Pi model on crops from "
                                   "`vlp-rig crops` or on simulated crops, export ONNX with its metadata, and "
                                   "report accuracy beside the frequency decoder on the same test LEDs.")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--data", help="crops folder written by `vlp-rig crops`")
    src.add_argument("--simulate", type=int, metavar="N", help="simulate N training crops per LED")
    p.add_argument("--evaluate", metavar="MODEL", help="skip training: evaluate this ONNX model (no torch needed)")
    p.add_argument("--arch", choices=("small", "thesis"), default="small")
    p.add_argument("--epochs", type=int, default=25)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--out", help="ONNX file to write")
    p.add_argument("--test-per-class", type=int,
                   help=f"simulated test crops per LED (default {TEST_PER_CLASS}; with --evaluate "
                        f"{EVALUATE_TEST_PER_CLASS}, under a minute)")
    p.add_argument("--report", help="folder for report.txt, report.json and confusion_matrix.png")
    p.add_argument("--no-decoder", action="store_true", help="do not compare with the frequency decoder")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch threads (keep one core free)")
    _add_room_camera(p)
    p.set_defaults(func=run_train)


def _register_train_detector(sub) -> None:
    p = sub.add_parser("train-detector", help="train the luminaire detector on `vlp-rig label` datasets, "
                                              "export YOLOv8-layout ONNX (needs the train extra)",
                       description="Train a tiny single-stage detector that boxes and names every luminaire "
                                   "(rig.learn.detector) on datasets written by `vlp-rig label`, and export it "
                                   "as ONNX in the YOLOv8 output layout with Ultralytics-style metadata, for "
                                   "`vlp-rig locate --yolo`.")
    p.add_argument("datasets", nargs="+", help="dataset folders written by `vlp-rig label`")
    p.add_argument("--out", required=True, help="ONNX file to write")
    p.add_argument("--imgsz", default="672x896", metavar="HxW",
                   help="network input, height x width, multiples of 16 (default 672x896)")
    p.add_argument("--epochs", type=int, default=45)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--lr", type=float, default=3e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch threads (keep one core free)")
    p.add_argument("--cache", help="an .npz that keeps the letterboxed frames between runs")
    p.set_defaults(func=run_train_detector)


def _register_eval(sub) -> None:
    p = sub.add_parser("eval", help="pose errors of located frames or capture sessions against truth, and figures",
                       description="The thesis's evaluation: per frame and per floor point, mean/median/p95 error "
                                   "in 2D and 3D and the angle error against the servo, and figures 5.3-5.9 as PNG. "
                                   "Inputs are `locate --json` results, or capture session (or simulated dataset) "
                                   "folders, whose frames are located here unless their sidecars hold a pose. "
                                   "Truth: --truth, else each frame's sidecar (floor point from --points, --height, "
                                   "the servo's measured angle), else a truth.jsonl beside the frames.")
    p.add_argument("inputs", nargs="+", metavar="RESULTS|SESSION",
                   help="JSON lines from `vlp-rig locate --json`, or session / dataset folders")
    p.add_argument("--truth", help="truth.jsonl of a simulated dataset (or its folder)")
    p.add_argument("--points", default="thesis", help="floor points: thesis (the grid) or a JSON file {point: [x, y, z]}")
    p.add_argument("--height", type=float, default=0.256, help="camera above the floor point, m (default 0.256)")
    p.add_argument("--relocate", action="store_true", help="locate session frames even where their sidecars hold a pose")
    p.add_argument("--force", action="store_true", help="evaluate even when the truth looks like another session's")
    _add_room_camera(p)
    p.add_argument("--out", default="eval-out", help="folder for the figures, summary.json, frames.csv, points.csv")
    p.add_argument("--no-plots", action="store_true")
    p.set_defaults(func=run_eval)


# --- shared ------------------------------------------------------------------------------------

def _room_camera(args, folder: Path | None):
    cfg = rigconfig.load(args.config)
    return rigconfig.resolve_room_and_camera(cfg, args.room, args.camera, folder)


def _images(source: Path) -> list[Path]:
    """Images of a folder, one per frame (a TIFF/PNG/JPEG preferred to its DNG), in natural order."""
    from rig.vision.frames import list_images

    if not source.exists():
        raise ConfigError(f"{source}: no such file or folder")
    return list_images([source])


def _fresh_folder(out: Path) -> Path:
    """An output folder that holds nothing yet, so no file of an earlier run can mix in."""
    if out.exists() and any(out.iterdir()):
        raise ConfigError(f"{out}: not empty; write a new dataset into a new folder")
    out.mkdir(parents=True, exist_ok=True)
    return out


def _folder_of(source: Path) -> Path:
    return source if source.is_dir() else source.parent


# --- crops -------------------------------------------------------------------------------------

def run_crops(args) -> int:
    import cv2
    import numpy as np

    from rig.learn.crops import balanced_split, quantise_crop
    from rig.vision.crops import RECIPES
    from rig.learn.regions import crops_of, find_leds

    from functools import partial

    from rig.vision.crops import DISC_RECIPE, LETTERBOX_RECIPE, ROWS_RECIPE, ROWS_SPAN_US

    from rig.storage import atomic_write
    from rig.vision.decode import FrequencyDecoder
    from rig.vision.frames import load_file

    recipe = {"letterbox": LETTERBOX_RECIPE, "disc": DISC_RECIPE, "rows": ROWS_RECIPE}[args.recipe]
    out = _fresh_folder(Path(args.out))
    crops, labels, sources, classes, freqs, refused = [], [], [], [], {}, []
    for source in map(Path, args.captures):
        room, camera = _room_camera(args, _folder_of(source))
        led_id = args.led or _single_led(room, source)
        if led_id not in classes:
            classes.append(led_id)
        try:
            freqs[led_id] = room.by_id(led_id).frequency_hz
        except KeyError:
            raise ConfigError(f"{source}: LED {led_id!r} is not in the room file {room.source}") from None
        decoder = FrequencyDecoder(room)
        images = _images(source)
        for image in progress(images, f"crops: {source.name}", "image"):
            view = load_file(image)
            found = find_leds(view, room, camera)
            make_crop = RECIPES[recipe]
            if recipe == ROWS_RECIPE:   # the window spans a fixed time: rows = span / this image's row time
                make_crop = partial(make_crop, rows=ROWS_SPAN_US / _row_time_us(camera, view))
            for k, crop in enumerate(crops_of(found, view, make_crop)):
                why = _not_the_led(decoder.decode(found[k].profile), room, led_id)
                if why:
                    refused.append({"image": str(image), "index": k, "class": led_id, "reason": why,
                                    "bbox": [round(v, 2) for v in found[k].bbox]})
                    continue
                crops.append(quantise_crop(crop)); labels.append(classes.index(led_id))
                sources.append({"image": str(image), "index": k, "class": led_id,
                                "bbox": [round(v, 2) for v in found[k].bbox],
                                "visible_fraction": round(found[k].visible_fraction, 4)})
    if refused:
        print(f"refused {len(refused)} luminaire(s) whose stripes are not the named LED's: "
              + _refusal_summary(refused), file=sys.stderr)
    if not crops:
        raise ConfigError("no luminaire of the named LED found in any capture"
                          + (f" ({len(refused)} of other LEDs refused)" if refused else ""))
    train, test = balanced_split(labels, args.test_fraction, args.seed)
    for split, idx in (("train", train), ("test", test)):
        for i in idx:
            name = Path(sources[i]["image"]).stem + f"_{sources[i]['index']}.png"
            path = out / split / sources[i]["class"] / name
            path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write(path, cv2.imencode(".png", crops[i])[1].tobytes())
            sources[i]["file"] = str(path.relative_to(out))
    manifest = {"classes": classes, "frequencies_hz": [freqs[c] for c in classes], "preprocess": recipe,
                **({"crop_span_us": ROWS_SPAN_US} if recipe == ROWS_RECIPE else {}),
                "train": len(train), "test": len(test), "crops": sources, "refused": refused}
    atomic_write(out / "crops.json", json.dumps(manifest, indent=1).encode())
    counts = np.bincount(labels, minlength=len(classes))
    print(f"{len(crops)} crops ({', '.join(f'{c} {n}' for c, n in zip(classes, counts))}); "
          f"balanced split: {len(train)} train, {len(test)} test -> {out}")
    return 0


CONFIRM_REL_SIGMA = 0.05     # a crop's class is confirmed by a frequency measured this well


def _not_the_led(decoded, room, led_id: str) -> str:
    """Why a luminaire is not `led_id` by its stripes ('' when it is): the frequency decoder
    names it another LED of the room file, matches no LED there, or measures too loosely to tell."""
    named = room.leds[decoded.best].id if decoded.best >= 0 else None
    est = decoded.estimate
    measured = f"{est.frequency_hz:.0f} Hz" if est is not None else "no stripes"
    if named == led_id:
        if est.sigma_hz <= CONFIRM_REL_SIGMA * room.by_id(led_id).frequency_hz:
            return ""
        return f"{measured} ± {est.sigma_hz:.0f}: too few stripes to confirm"
    if named is not None:
        return f"{measured}: blinks as {named}"
    return f"{measured}: {decoded.reason or 'matches no LED'}"


def _refusal_summary(refused: list[dict]) -> str:
    """'9 blink as LED8, 3 as LED13, 1 matches no LED' style counts of the refusals' reasons."""
    counts: dict[str, int] = {}
    for r in refused:
        key = r["reason"].split(": ", 1)[-1].split(" (")[0]
        counts[key] = counts.get(key, 0) + 1
    return ", ".join(f"{n} {key}" for key, n in sorted(counts.items(), key=lambda kv: -kv[1]))


def _row_time_us(camera, view) -> float:
    scaled = camera.scaled_to(view.width, view.height)
    if not scaled.row_time_us:
        raise ConfigError(f"camera file {camera.source} has no row_time_us; the rows recipe needs it")
    return scaled.row_time_us


def _single_led(room, source: Path) -> str:
    if len(room.leds) == 1:
        return room.leds[0].id
    raise ConfigError(f"{source}: its room file lists {len(room.leds)} LEDs; say which one was on with --led")


# --- label -------------------------------------------------------------------------------------

def run_label(args) -> int:
    from rig.learn.dataset import DatasetLabeller

    sources = [(source, _images(source)) for source in map(Path, args.captures)]
    _refuse_shared_names(sources)
    model_path = _classifier_model(args.model) if args.model else None
    out = _fresh_folder(Path(args.out))
    classifier = labeller = None
    for source, images in sources:
        room, camera = _room_camera(args, _folder_of(source))
        if model_path and classifier is None:
            from rig.vision.classifier import LedClassifier
            classifier = LedClassifier(model_path, camera=camera)   # its crops need this camera's row time
        if labeller is None:
            labeller = DatasetLabeller(out, room, classifier, flips=not args.no_flips)
        for image in images:
            labeller.add(image, room, camera)
    if labeller is None or not labeller.sources:
        raise ConfigError("no images found")
    summary = labeller.finish(args.val_fraction, args.seed)
    print(f"labelled {summary['images']} images ({summary['sources']} captures"
          f"{' + flips' if not args.no_flips else ''}), {summary['boxes']} boxes, "
          f"{summary['train']} train / {summary['val']} val -> {out} (data.yaml, coco.json, labels/, voc/)")
    return 0


def _refuse_shared_names(sources) -> None:
    """Labels are named after their image: two captures of one name would overwrite each other."""
    first: dict[str, Path] = {}
    for _, images in sources:
        for image in images:
            if image.stem in first:
                raise ConfigError(f"{first[image.stem]} and {image} share the name {image.stem}: label them "
                                  "into separate datasets, or rename one")
            first[image.stem] = image


def _classifier_model(value: str) -> Path:
    """The LED-ID classifier a --model/--evaluate value names (a path or builtin:NAME, as for
    `locate --model`); ConfigError naming it when it is missing or a detector."""
    from rig.vision.models import resolve_model
    from rig.vision.onnx import YOLO, open_model

    path = resolve_model(value)
    if open_model(path).kind == YOLO:
        raise ConfigError(f"{value}: a YOLO detector, not an LED-ID classifier")
    return path


def _check_can_train(out: str | None) -> Path:
    """Before any crop is simulated: torch is there and --out can be written."""
    import importlib.util

    import os

    if not out:
        raise ConfigError("--out MODEL.onnx is needed to train (or --evaluate MODEL to only evaluate)")
    path = Path(out)
    folder = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise ConfigError(f"--out {out}: a folder; give the model file to write, e.g. {path / 'led_id.onnx'}")
    if not folder.is_dir():
        raise ConfigError(f"--out {out}: the folder {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise ConfigError(f"--out {out}: cannot write in {folder}")
    if importlib.util.find_spec("torch") is None:
        raise ConfigError("training needs torch: pip install 'vlp-rig[train]' (or --evaluate MODEL to only evaluate)")
    return path


# --- train -------------------------------------------------------------------------------------

def run_train(args) -> int:
    from rig.learn import id_benchmark as benchmark

    room, camera = _room_camera(args, None)
    model_path = _classifier_model(args.evaluate) if args.evaluate else _check_can_train(args.out)
    if args.data:
        train_set, test_set = benchmark.load_crops_folder(Path(args.data))
    else:
        test_per_class = args.test_per_class or (EVALUATE_TEST_PER_CLASS if args.evaluate else TEST_PER_CLASS)
        total = (args.simulate + test_per_class) * len(room.leds)
        with Progress(total, "train: simulating crops", "crop") as bar:
            train_set, test_set = benchmark.simulated_sets(room, camera, args.simulate, test_per_class,
                                                           args.seed, decoder=not args.no_decoder, progress=bar.update)
    if not args.evaluate and not args.verbose:
        logging.getLogger("rig.learn").setLevel(logging.INFO)     # one line per epoch
    if not args.evaluate:
        benchmark.train_and_export(args.arch, train_set, room, model_path, args.epochs, args.batch,
                                   args.seed, args.threads)
    report = benchmark.evaluate(model_path, test_set)
    print(report["text"])
    if args.report:
        benchmark.write_report(report, test_set, Path(args.report))
        print(f"report -> {args.report}")
    return 0


# --- train-detector ----------------------------------------------------------------------------

def _imgsz(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--imgsz {text}: expected HxW, e.g. 672x896") from None
    if h <= 0 or w <= 0 or h % 16 or w % 16:
        raise ConfigError(f"--imgsz {text}: height and width must be positive multiples of 16")
    return h, w


def run_train_detector(args) -> int:
    imgsz = _imgsz(args.imgsz)
    try:
        import torch
    except ImportError:
        raise ConfigError("train-detector needs torch: pip install 'vlp-rig[train]'") from None
    from rig.learn import detector, detector_train

    torch.set_num_threads(max(1, args.threads))
    cache = Path(args.cache) if args.cache else None
    if cache is not None and cache.is_file():
        data = detector_train.load_cache(cache)
        if data.images.shape[1:] != imgsz:
            raise ConfigError(f"--cache {cache}: frames are {data.images.shape[1:]}, not {imgsz}; use a new cache")
    else:
        data = detector_train.load_datasets([Path(d) for d in args.datasets], imgsz)
        if cache is not None:
            detector_train.save_cache(data, cache)
    n_train = sum(s == "train" for s in data.split)
    log.info("%d frames (%d train), %d boxes, classes %s", len(data.split), n_train,
             sum(len(b) for b in data.boxes), ", ".join(data.names))
    net, seconds = detector_train.train(data, args.epochs, args.batch, args.seed, args.lr)
    extra = {"train_frames": str(n_train), "epochs": str(args.epochs), "train_batch": str(args.batch),
             "seed": str(args.seed), "train_seconds": f"{seconds:.0f}",
             "datasets": json.dumps([Path(d).name for d in args.datasets])}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    detector.export(net, args.out, data.names, imgsz, extra)
    print(f"trained on {n_train} frames in {seconds:.0f} s -> {args.out} ({Path(args.out).stat().st_size} bytes)")
    checked = detector_train.validate(Path(args.out), data)
    print(checked.line())
    if checked.finds_nothing:
        print(f"vlp-rig train-detector: warning: the model boxes no luminaire in the {checked.frames} validation "
              f"frames, so `locate --yolo` would find none with it; train longer (--epochs, default 45) or on "
              "more frames", file=sys.stderr)
    return 0


# --- eval --------------------------------------------------------------------------------------

def run_eval(args) -> int:
    from rig.learn import evaluate as ev
    from rig.learn.eval_inputs import TruthSource
    from rig.model.points import load_points

    if not args.height >= 0:
        raise ConfigError(f"--height {args.height:g}: expected metres above the floor, 0 or more")
    from rig.learn.eval_inputs import read_results

    inputs = list(map(Path, args.inputs))
    for given in inputs:
        if not given.exists():
            raise ConfigError(f"{given}: no such results file or session folder")
        if given.is_file():
            read_results(given)         # an image, a TOML, an empty file: said before anything else
    truth = TruthSource(Path(args.truth) if args.truth else None, load_points(args.points), args.height)
    frames = []
    for given in inputs:
        frames += _session_frames(given, truth, args) if given.is_dir() else _result_frames(given, truth)
    matched = ev.match_frames(frames)
    why = ev.implausible(matched)
    if why and not args.force:
        raise ConfigError(f"the truth does not describe these frames: {why} (frames of another session or "
                          "dataset?); --force evaluates anyway")
    summary = ev.summarise(matched)
    summary["per_point"] = ev.per_point(matched)
    summary["failures"] = ev.failure_reasons(matched)
    exact = ev.match_exact(frames)
    lines = [ev.format_summary(summary), "", ev.point_table(summary["per_point"])]
    if exact:
        summary["exact_truth"] = ev.summarise(exact)
        summary["truth_agreement"] = _truth_agreement(frames)
        agree = summary["truth_agreement"]
        lines += ["", f"against the simulator's exact pose ({len(exact)} frames; the session truth differs from it "
                      f"by at most {100 * agree['position_m']:.2f} cm and {agree['yaw_deg']:.3f}°):",
                  ev.format_summary(summary["exact_truth"])]
    if summary["failures"]:
        lines += ["", "frames without a fix: " + "; ".join(f"{n} {reason}" for reason, n in summary["failures"].items())]
    print("\n".join(lines))
    _write_eval(Path(args.out), summary, matched, args.no_plots)
    return 0 if summary["fixes"] else 1


def _result_frames(path: Path, truth) -> list:
    from pathlib import PurePath

    from rig.learn.eval_inputs import EvalFrame, read_results, result_path

    frames = []
    for result in read_results(path):
        name = PurePath(str(result["image"])).name
        found, exact = truth.for_frame(name, result_path(result, path))
        frames.append(EvalFrame(name, result, found, exact))
    return frames


def _session_frames(folder: Path, truth, args) -> list:
    """The frames of a session or dataset folder with their truth and pose (the sidecar's, else
    located here with the folder's room and camera)."""

    from rig.learn.eval_inputs import EvalFrame, frames_of_folder

    images = frames_of_folder(folder)
    located = []
    locator = None
    for image in progress(images, f"eval: {folder.name}"):
        found, exact = truth.for_frame(image.name, image)
        result = _sidecar_pose(image) if not args.relocate else None
        if result is None:
            if locator is None:
                locator = _eval_locator(args, folder)
            result = locator.locate_file(image).to_json(image.name)
        result["path"] = str(image)
        located.append(EvalFrame(image.name, result, found, exact))
    return located


def _sidecar_pose(image: Path) -> dict | None:
    path = image.with_suffix(".json")
    if not path.is_file():
        return None
    try:
        pose = json.loads(path.read_text()).get("pose")
    except (OSError, ValueError, AttributeError):
        return None
    return {"image": image.name, **pose} if isinstance(pose, dict) and "ok" in pose else None


def _eval_locator(args, folder: Path):
    from rig.vision.models import locator_for_config

    cfg = rigconfig.load(args.config)
    room, camera = rigconfig.resolve_room_and_camera(cfg, args.room, args.camera, folder)
    return locator_for_config(cfg, room, camera)


def _truth_agreement(frames) -> dict:
    """How far the session truth (points table, height, servo) is from the simulator's exact pose."""
    import math

    from rig.evaluation import wrap_deg

    pairs = [(f.truth, f.exact) for f in frames if f.exact is not None]
    return {"frames": len(pairs),
            "position_m": max(math.dist(t.position_m, e.position_m) for t, e in pairs),
            "yaw_deg": max(abs(wrap_deg(t.rpy_deg[2] - e.rpy_deg[2])) for t, e in pairs if t.rpy_deg and e.rpy_deg)}


def _write_eval(out: Path, summary: dict, matched, no_plots: bool) -> None:
    import csv
    import io

    from rig.learn import evaluate as ev
    from rig.storage import atomic_write

    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out {out}: cannot create the folder: {exc.strerror or exc}") from None
    atomic_write(out / "summary.json", (json.dumps(summary, indent=1) + "\n").encode())
    for name, rows in (("frames.csv", ev.frame_rows(matched)), ("points.csv", _point_rows(summary["per_point"]))):
        text = io.StringIO()
        writer = csv.DictWriter(text, fieldnames=list(rows[0]) if rows else ["image"])
        writer.writeheader()
        writer.writerows(rows)
        atomic_write(out / name, text.getvalue().encode())
    written = ["summary.json", "frames.csv", "points.csv"]
    if not no_plots:
        from rig.learn.plots import draw_all
        written += [p.name for p in draw_all(matched, out)]
    print(f"wrote {', '.join(written)} -> {out}", file=sys.stderr)


def _point_rows(points: dict) -> list[dict]:
    rows = []
    for point, s in points.items():
        row = {"point": point, "frames": s["frames"], "fixes": s["fixes"]}
        for key, scale, unit in (("error_2d_m", 100, "cm"), ("error_3d_m", 100, "cm"), ("yaw_error_deg", 1, "deg"),
                                 ("rpy_error_deg", 1, "deg")):
            stem = key.rsplit("_", 1)[0]
            for stat in ("mean", "median", "p95"):
                value = s.get(key, {}).get(stat)
                row[f"{stem}_{stat}_{unit}"] = None if value is None else round(scale * value, 3)
        rows.append(row)
    return rows
