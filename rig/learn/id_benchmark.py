"""Train, export and judge LED-ID classifiers; the comparison with the frequency decoder.

The simulated test set is rendered LED by LED with dark ceiling around each (see synth.py), so
the same luminaire instance is given to the CNN (as its 150×150 crop) and to the positioning
pipeline's detector + frequency decoder (as the image window): both are scored on identical
LEDs, the ones cut by the image border reported apart. Latency is the median of single-crop
onnxruntime calls on one thread.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import cv2
import numpy as np

from rig.errors import ConfigError
from rig.learn.crop_sets import dequantise_crop
from rig.learn.report import classification_report, confusion_matrix, plot_confusion
from rig.learn.synth import CropSet, simulate_crops
from rig.text import size
from rig.vision.decode import vote

log = logging.getLogger("rig.learn.id_benchmark")
MIXED_EXPOSURES_US = (None, 9.0)   # the camera file's (today's libcamera minimum) and the thesis's 9 µs
MIN_SCORE = 0.6   # FrequencyDecoder's default decision threshold, which the Locator also applies to votes


def decoder_hook(room):
    """A window hook: what the pipeline's detector + frequency decoder make of the LED (a Decoded,
    scores in room order), as the Locator sees it; None where the detector finds no disc. Without
    a disc or with too few rows to measure stripes the decoder abstains, as in the Locator's vote."""
    from rig.learn.regions import find_leds
    from rig.vision.frames import image_to_view

    def decode(rgb, camera):
        found = find_leds(image_to_view(rgb), room, camera)
        if not found:
            return None
        return max(found, key=lambda f: (f.bbox[2] - f.bbox[0]) * (f.bbox[3] - f.bbox[1])).decoded
    return decode


def simulated_sets(room, camera, train_per_class: int, test_per_class: int, seed: int, decoder: bool = True,
                   progress=None):
    """(train, test) CropSets from different seeds; the test set also holds the decoder's answers.
    `progress(n)` is called as crops are made."""
    train = simulate_crops(room, camera, train_per_class, seed=seed * 2 + 1, exposures_us=MIXED_EXPOSURES_US,
                           cut_share=0.4, progress=progress) if train_per_class else None
    test = simulate_crops(room, camera, test_per_class, seed=seed * 2 + 2, exposures_us=MIXED_EXPOSURES_US,
                          cut_share=0.4, window_hook=decoder_hook(room) if decoder else None, progress=progress)
    return train, test


def load_crops_folder(folder: Path) -> tuple[CropSet, CropSet]:
    """The train and test splits written by `vlp-rig crops`."""
    manifest_path = folder / "crops.json"
    if not manifest_path.is_file():
        raise ConfigError(f"{folder}: no crops.json; write the folder with `vlp-rig crops`")
    manifest = json.loads(manifest_path.read_text())
    classes = manifest["classes"]
    recipe = manifest.get("preprocess", "gray-letterbox-minmax-v1")
    span_us = manifest.get("crop_span_us")
    visible = {c["file"]: c.get("visible_fraction", 1.0) for c in manifest.get("crops", []) if "file" in c}
    sets = []
    for split in ("train", "test"):
        crops, labels, fractions = [], [], []
        for cls, name in enumerate(classes):
            for path in sorted((folder / split / name).glob("*.png")):
                crops.append(dequantise_crop(cv2.imread(str(path), cv2.IMREAD_GRAYSCALE))); labels.append(cls)
                fractions.append(visible.get(str(path.relative_to(folder)), 1.0))
        n = len(labels)
        if n == 0:
            raise ConfigError(f"{folder / split}: no crops")
        stack = np.stack(crops)
        disc = stack if recipe == "gray-disc-minmax-v1" else None
        rowed = stack if recipe == "gray-rows-minmax-v1" else None
        fractions = np.array(fractions)
        sets.append(CropSet(stack, np.array(labels), classes, fractions, fractions < 0.999, np.zeros(n),
                            disc_crops=disc, row_crops=rowed, row_span_us=span_us))
    return sets[0], sets[1]


def train_and_export(arch: str, train_set: CropSet, room, path: Path, epochs: int, batch: int, seed: int,
                     threads: int, recipe: str | None = None) -> None:
    """Train `arch` on `train_set`'s crops of `recipe` (default: the arch's) and export it."""
    try:
        from rig.learn import train as trainer
    except ImportError as exc:
        raise ConfigError("training needs torch: pip install 'vlp-rig[train]'") from exc
    started = time.perf_counter()
    recipe = recipe or _recipe_for(arch, train_set, trainer.RECIPE[arch])
    try:
        crops = train_set.for_recipe(recipe)
    except ValueError:
        raise ConfigError(f"--arch {arch} trains on {recipe} crops, which this crop set does not hold "
                          f"(`vlp-rig crops --recipe` writes letterbox or disc crops)") from None
    net = trainer.train(arch, crops, train_set.labels, len(train_set.classes), epochs, batch, seed,
                        threads=threads)
    freqs = [room.by_id(c).frequency_hz if c in {l.id for l in room.leds} else 0.0 for c in train_set.classes]
    path.parent.mkdir(parents=True, exist_ok=True)
    trainer.export(net, path, train_set.classes, freqs, arch,
                   extra={"train_crops": len(train_set.labels), "epochs": epochs, "seed": seed,
                          "train_seconds": round(time.perf_counter() - started)},
                   recipe=recipe, span_us=train_set.row_span_us or trainer.ROWS_SPAN_US)
    print(f"wrote {path} ({size(path.stat().st_size)})")


def _recipe_for(arch: str, train_set: CropSet, preferred: str) -> str:
    """The arch's recipe; a small model on a `vlp-rig crops --recipe disc` folder (which holds no
    fixed-time crops) trains on its whole-disc crops instead."""
    if preferred == "gray-rows-minmax-v1" and train_set.row_crops is None and train_set.disc_crops is not None:
        log.warning("the crop set holds whole-disc crops, not fixed-time ones: --arch %s trains on those", arch)
        return "gray-disc-minmax-v1"
    return preferred


def single_crop_latency_ms(classifier, crop: np.ndarray, repeats: int = 200) -> float:
    classifier.predict(crop[None])
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        classifier.predict(crop[None])
        times.append(time.perf_counter() - t)
    return 1000 * float(np.median(times))


def evaluate(model_path: Path, test: CropSet) -> dict:
    from rig.vision.classifier import LedClassifier

    clf = LedClassifier(model_path, threads=1)
    index = [clf.classes.index(c) if c in clf.classes else -1 for c in test.classes]
    try:
        crops = test.for_recipe(clf.recipe, clf.span_us)
    except ValueError as exc:
        raise ConfigError(f"{model_path} needs {clf.recipe} crops: {exc}") from None
    probs = np.concatenate([clf.predict(crops[i:i + 256]) for i in range(0, len(crops), 256)])
    to_test = {m: t for t, m in enumerate(index) if m >= 0}
    pred = np.array([to_test.get(int(k), -1) for k in probs.argmax(1)])
    text, summary = classification_report(test.labels, np.where(pred < 0, 0, pred), test.classes)
    cnn_ok = pred == test.labels
    lines = [f"model {model_path.name}: {clf.metadata.get('arch', '?')}, {model_path.stat().st_size / 1024:.0f} kB, "
             f"version {clf.version}", text, ""]
    result = {"model": model_path.name, "size_bytes": model_path.stat().st_size, "classes": test.classes,
              "cnn": _accuracy(cnn_ok, test.cut), "summary": summary,
              "confusion": confusion_matrix(test.labels, np.where(pred < 0, 0, pred), len(test.classes)).tolist(),
              "latency_ms_per_crop": single_crop_latency_ms(clf, crops[0])}
    lines.append(_line("CNN", result["cnn"]))
    if test.hooked:
        abstained = np.array([h is None or h.abstains for h in test.hooked])
        physics = np.array([np.zeros(len(test.classes)) if a else h.scores
                            for h, a in zip(test.hooked, abstained)])   # (N, LEDs)
        rejected = physics.max(1) < MIN_SCORE                # alone, a decoder without evidence rejects
        dec_ok = (physics.argmax(1) == test.labels) & ~rejected
        result["decoder"] = _accuracy(dec_ok, test.cut)
        result["decoder"]["rejected"] = int(rejected.sum())
        result["decoder"]["abstained"] = int(abstained.sum())
        lines.append(_line("frequency decoder", result["decoder"]) + f" ({result['decoder']['rejected']} rejected, "
                     f"{result['decoder']['abstained']} of them without evidence: no disc or too few rows)")
        learned = np.zeros_like(physics)                    # the CNN's probabilities in room order
        for t, m in enumerate(index):
            if m >= 0:
                learned[:, t] = probs[:, m]
        # As the Locator votes (decode.vote): where the decoder abstains, the CNN decides alone.
        voted = np.array([vote(h, q) for h, q in zip(test.hooked, learned)])
        result["vote"] = _accuracy((voted.argmax(1) == test.labels) & (voted.max(1) >= MIN_SCORE), test.cut)
        lines.append(_line("CNN voting with the decoder", result["vote"]))
    lines.append(f"CNN latency: {result['latency_ms_per_crop']:.2f} ms per crop (onnxruntime, 1 thread, median)")
    result["text"] = "\n".join(lines)
    return result


def _accuracy(ok: np.ndarray, cut: np.ndarray) -> dict:
    return {"accuracy": float(ok.mean()), "errors": int((~ok).sum()), "n": int(len(ok)),
            "cut_accuracy": float(ok[cut].mean()) if cut.any() else None, "cut_n": int(cut.sum()),
            "full_accuracy": float(ok[~cut].mean()) if (~cut).any() else None}


def _line(name: str, acc: dict) -> str:
    cut = f"{100 * acc['cut_accuracy']:.2f} %" if acc["cut_accuracy"] is not None else "-"
    full = f"{100 * acc['full_accuracy']:.2f} %" if acc["full_accuracy"] is not None else "-"
    return (f"{name}: {100 * acc['accuracy']:.2f} % of {acc['n']} ({acc['errors']} wrong); "
            f"fully visible {full}, cut by the border {cut} ({acc['cut_n']})")


def write_report(report: dict, test: CropSet, folder: Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "report.txt").write_text(report["text"] + "\n")
    (folder / "report.json").write_text(json.dumps({k: v for k, v in report.items() if k != "text"}, indent=1))
    plot_confusion(np.array(report["confusion"]), test.classes, folder / "confusion_matrix.png",
                   f"Normalised confusion matrix: {report['model']}")
