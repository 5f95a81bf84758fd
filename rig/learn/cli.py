"""`vlp-rig crops | label | train | train-detector | eval`: datasets from captures, the LED-ID CNN,
the luminaire detector, evaluation."""

from __future__ import annotations

import json
import logging
import os
import sys
from contextlib import contextmanager
from pathlib import Path

from rig import config as rigconfig
from rig.errors import ConfigError
from rig.learn import crop_dataset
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


# --- crops -------------------------------------------------------------------------------------

def run_crops(args) -> int:
    dataset = crop_dataset.build([Path(c) for c in args.captures], Path(args.out),
                                 lambda folder: _room_camera(args, folder), recipe=args.recipe, led=args.led,
                                 test_fraction=args.test_fraction, seed=args.seed,
                                 progress=lambda images, name: progress(images, f"crops: {name}", "image"))
    if dataset.refused:
        print(f"refused {len(dataset.refused)} luminaire(s) whose stripes are not the named LED's: "
              + crop_dataset.refusal_summary(dataset.refused), file=sys.stderr)
    print(f"{len(dataset.crops)} crops ({dataset.counts()}); "
          f"balanced split: {len(dataset.train)} train, {len(dataset.test)} test -> {args.out}")
    return 0


# --- label -------------------------------------------------------------------------------------

def run_label(args) -> int:
    from rig.learn.dataset import DatasetLabeller

    sources = [(source, crop_dataset.images_of(source)) for source in map(Path, args.captures)]
    _refuse_shared_names(sources)
    model_path = _classifier_model(args.model) if args.model else None
    out = crop_dataset.fresh_folder(Path(args.out))
    with _partial_folder(out) as partial:
        classifier = labeller = None
        for source, images in sources:
            room, camera = _room_camera(args, crop_dataset.folder_of(source))
            if model_path and classifier is None:
                from rig.vision.classifier import LedClassifier
                classifier = LedClassifier(model_path, camera=camera)   # its crops need this camera's row time
            if labeller is None:
                labeller = DatasetLabeller(partial, room, classifier, flips=not args.no_flips, final=out)
            for image in images:
                labeller.add(image, room, camera)
        if labeller is None or not labeller.sources:
            raise ConfigError("no images found")
        summary = labeller.finish(args.val_fraction, args.seed)
    for reason in summary["skipped"]:
        log.warning("skipped %s", reason)
    skipped = f"; {len(summary['skipped'])} unreadable skipped" if summary["skipped"] else ""
    print(f"labelled {summary['images']} images ({summary['sources']} captures"
          f"{' + flips' if not args.no_flips else ''}{skipped}), {summary['boxes']} boxes, "
          f"{summary['train']} train / {summary['val']} val -> {out} (data.yaml, coco.json, labels/, voc/)")
    return 0


@contextmanager
def _partial_folder(out: Path):
    """A temporary folder beside `out` (empty, just made by fresh_folder) that becomes `out`
    when the block ends well and is removed when it does not: no half-written dataset."""
    import shutil

    partial = out.with_name(f".{out.name}.partial-{os.getpid()}")
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir()
    try:
        yield partial
        out.rmdir()
        partial.rename(out)
    finally:
        shutil.rmtree(partial, ignore_errors=True)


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
    from rig.vision.locator_choice import resolve_model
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
    from rig.learn import eval_run
    from rig.learn.eval_inputs import TruthSource
    from rig.model.points import load_points

    if not args.height >= 0:
        raise ConfigError(f"--height {args.height:g}: expected metres above the floor, 0 or more")

    inputs = list(map(Path, args.inputs))
    eval_run.check_inputs(inputs)
    truth = TruthSource(Path(args.truth) if args.truth else None, load_points(args.points), args.height)
    evaluation = eval_run.evaluate(inputs, truth, lambda folder: _eval_locator(args, folder),
                                   relocate=args.relocate, force=args.force,
                                   progress=lambda images, name: progress(images, f"eval: {name}"))
    print(evaluation.text)
    written = eval_run.write_report(Path(args.out), evaluation, plots=not args.no_plots)
    print(f"wrote {', '.join(written)} -> {Path(args.out)}", file=sys.stderr)
    return 0 if evaluation.summary["fixes"] else 1


def _eval_locator(args, folder: Path):
    from rig.vision.locator_choice import locator_for_config

    cfg = rigconfig.load(args.config)
    room, camera = rigconfig.resolve_room_and_camera(cfg, args.room, args.camera, folder)
    return locator_for_config(cfg, room, camera)
