"""`vlp-rig crops`: a crop dataset from captures of one known LED each, on disk.

Each capture (an image or a folder) shows one LED of its room file; every luminaire the Locator's
stages find there becomes a crop of the chosen recipe, unless its stripes say it is another LED
(or too few to tell): those are refused and listed. The crops are stored 8-bit as PNGs in a
balanced train/test split, with `crops.json` (classes, frequencies, recipe, every crop's source
and every refusal).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Callable

from rig.errors import ConfigError

CONFIRM_REL_SIGMA = 0.05     # a crop's class is confirmed by a frequency measured this well
RECIPE_NAMES = ("letterbox", "disc", "rows")


@dataclass
class CropDataset:
    """What a run collected: the 8-bit crops, their class indices and sources, and the refusals."""
    classes: list[str] = field(default_factory=list)
    frequencies_hz: dict[str, float] = field(default_factory=dict)
    crops: list = field(default_factory=list)
    labels: list[int] = field(default_factory=list)
    sources: list[dict] = field(default_factory=list)
    refused: list[dict] = field(default_factory=list)
    train: list[int] = field(default_factory=list)
    test: list[int] = field(default_factory=list)

    def counts(self) -> str:
        """'LED8 40, LED13 38': crops per class."""
        return ", ".join(f"{c} {self.labels.count(i)}" for i, c in enumerate(self.classes))


def images_of(source: Path) -> list[Path]:
    """Images of a folder, one per frame (a TIFF/PNG/JPEG preferred to its DNG), in natural order."""
    from rig.vision.frames import list_images

    if not source.exists():
        raise ConfigError(f"{source}: no such file or folder")
    return list_images([source])


def fresh_folder(out: Path) -> Path:
    """An output folder that holds nothing yet, so no file of an earlier run can mix in."""
    if out.exists() and any(out.iterdir()):
        raise ConfigError(f"{out}: not empty; write a new dataset into a new folder")
    out.mkdir(parents=True, exist_ok=True)
    return out


def folder_of(source: Path) -> Path:
    return source if source.is_dir() else source.parent


def build(captures: list[Path], out: Path, room_camera: Callable, *, recipe: str = "letterbox",
          led: str | None = None, test_fraction: float = 0.2, seed: int = 0, progress=None) -> CropDataset:
    """Collect the crops of every capture and write the dataset into `out` (which must be empty).
    `room_camera(folder)` gives the room and camera of a capture's folder; `progress(images,
    name)` wraps each capture's images (a progress bar)."""
    out = fresh_folder(out)
    dataset = CropDataset()
    for source in captures:
        _collect(dataset, source, room_camera(folder_of(source)), recipe, led, progress)
    if not dataset.crops:
        refused = dataset.refused
        raise ConfigError("no luminaire of the named LED found in any capture"
                          + (f" ({len(refused)} of other LEDs refused: {refusal_summary(refused)})" if refused else ""))
    _write(dataset, out, recipe, test_fraction, seed)
    return dataset


def _collect(dataset: CropDataset, source: Path, room_and_camera, recipe: str, led: str | None, progress) -> None:
    from rig.learn.crop_sets import quantise_crop
    from rig.learn.regions import crops_of, find_leds
    from rig.vision.crops import RECIPES, ROWS_RECIPE, ROWS_SPAN_US
    from rig.vision.decode import FrequencyDecoder
    from rig.vision.frames import load_file

    room, camera = room_and_camera
    led_id = led or _single_led(room, source)
    if led_id not in dataset.classes:
        dataset.classes.append(led_id)
    try:
        dataset.frequencies_hz[led_id] = room.by_id(led_id).frequency_hz
    except KeyError:
        raise ConfigError(f"{source}: LED {led_id!r} is not in the room file {room.source}") from None
    decoder = FrequencyDecoder(room)
    images = images_of(source)
    for image in (progress(images, source.name) if progress else images):
        view = load_file(image)
        found = find_leds(view, room, camera)
        make_crop = RECIPES[_recipe(recipe)]
        if _recipe(recipe) == ROWS_RECIPE:   # the window spans a fixed time: rows = span / this image's row time
            make_crop = partial(make_crop, rows=ROWS_SPAN_US / _row_time_us(camera, view))
        for k, crop in enumerate(crops_of(found, view, make_crop)):
            where = {"image": str(image), "index": k, "class": led_id}
            bbox = [round(v, 2) for v in found[k].bbox]
            why = not_the_led(decoder.decode(found[k].profile), room, led_id)
            if why:
                dataset.refused.append({**where, "reason": why, "bbox": bbox})
                continue
            dataset.crops.append(quantise_crop(crop))
            dataset.labels.append(dataset.classes.index(led_id))
            dataset.sources.append({**where, "bbox": bbox, "visible_fraction": round(found[k].visible_fraction, 4)})


def _write(dataset: CropDataset, out: Path, recipe: str, test_fraction: float, seed: int) -> None:
    import cv2

    from rig.learn.crop_sets import balanced_split
    from rig.storage import atomic_write
    from rig.vision.crops import ROWS_RECIPE, ROWS_SPAN_US

    dataset.train, dataset.test = balanced_split(dataset.labels, test_fraction, seed)
    for split, idx in (("train", dataset.train), ("test", dataset.test)):
        for i in idx:
            source = dataset.sources[i]
            path = out / split / source["class"] / (Path(source["image"]).stem + f"_{source['index']}.png")
            path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write(path, cv2.imencode(".png", dataset.crops[i])[1].tobytes())
            source["file"] = str(path.relative_to(out))
    name = _recipe(recipe)
    manifest = {"classes": dataset.classes, "frequencies_hz": [dataset.frequencies_hz[c] for c in dataset.classes],
                "preprocess": name, **({"crop_span_us": ROWS_SPAN_US} if name == ROWS_RECIPE else {}),
                "train": len(dataset.train), "test": len(dataset.test), "crops": dataset.sources,
                "refused": dataset.refused}
    atomic_write(out / "crops.json", json.dumps(manifest, indent=1).encode())


def _recipe(name: str) -> str:
    from rig.vision.crops import DISC_RECIPE, LETTERBOX_RECIPE, ROWS_RECIPE

    return {"letterbox": LETTERBOX_RECIPE, "disc": DISC_RECIPE, "rows": ROWS_RECIPE}[name]


def not_the_led(decoded, room, led_id: str) -> str:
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


def refusal_summary(refused: list[dict]) -> str:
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
