"""What `vlp-rig bench` runs, one function a mode: rendered scenarios, a simulated folder, the
paths compared on the same frames, the live stream's bench and the real photographs.

Each returns (or yields, as it goes) the summaries that `rig.bench.locate`, `rig.bench.track` and
`rig.bench.real` format; the command line only chooses a mode and prints them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Iterator

from rig.bench import locate, real, track
from rig.errors import ConfigError

TRACK = "track"     # the live stream's bench (rig.bench.track), after the scenarios
SURVEY_WALK = "survey-walk"   # the self-survey's bench (rig.bench.survey_walk), only when named
BENCHES = (TRACK, SURVEY_WALK)
COMPARE_MODELS = {"model": "builtin:led_id_small", "yolo": "builtin:led_detector"}


def locator_maker(model: str | None = None, id_mode: str = "vote", yolo: str | None = None,
                  yolo_centres: str = "outline") -> Callable:
    """(room, camera) -> the locator the bench runs, chosen as `locate` chooses it; a model file
    is checked once, before any frame is rendered."""
    from rig.model.room import Room
    from rig.vision.locator_choice import load_classifier, load_yolo, make_locator, resolve_model

    model_path = resolve_model(model) if model else None
    yolo_path = resolve_model(yolo) if yolo else None
    if model_path is not None:
        load_classifier(model_path, Room.load(), id_mode)      # a wrong file fails before any frame
    if yolo_path is not None:
        load_yolo(yolo_path, Room.load())
    centres: dict[str, Any] = {"yolo_centres": yolo_centres} if yolo_path is not None else {}
    return lambda room, camera, **options: make_locator(room, camera, model=model_path, id_mode=id_mode,
                                                        yolo=yolo_path, **centres, **options)


def scenario_names(chosen: list[str] | None, quick: bool) -> list[str]:
    """The scenarios to run (the default set, the track bench last), each checked by name."""
    from rig.sim import scenarios as sc

    names = chosen or list(sc.QUICK_NAMES if quick else sc.NAMES) + [TRACK]
    unknown = [n for n in names if n not in sc.NAMES and n not in BENCHES]
    if unknown:
        raise ConfigError(f"--scenario {unknown[0]}: no such scenario; the scenarios are "
                          f"{', '.join((*sc.NAMES, *BENCHES))}")
    return names


def build_scenarios(names: list[str], *, quick: bool = False, full: bool = False, seed: int = 0,
                    points: list[str] | None = None) -> list:
    """The named scenarios (the track bench left out), ready to render."""
    from rig.sim import scenarios as sc

    try:
        return [sc.build(n, quick=quick, full=full, seed=seed, points=points) for n in names if n not in BENCHES]
    except ValueError as exc:
        raise ConfigError(f"--points {','.join(points or [])}: {exc}") from None


def run_scenarios(built: list, make_locator: Callable, *, tiff_frames: int = 2,
                  progress: Callable[[], None] | None = None,
                  on_scenario: Callable[[str], None] | None = None) -> Iterator[dict]:
    """Each scenario's summary as soon as its frames are located."""
    for scenario in built:
        if on_scenario is not None:
            on_scenario(scenario.name)
        records, tiffs = locate.run_scenario(scenario, tiff_frames=tiff_frames, progress=progress,
                                             make_locator=make_locator)
        yield locate.scenario_summary(scenario.name, records, tiffs)


def run_folder(folder: str | Path, make_locator: Callable) -> dict:
    """The summary of a simulated folder (room.toml, camera.yaml, truth.jsonl, images)."""
    return locate.scenario_summary(Path(folder).name, locate.run_folder(folder, make_locator=make_locator))


def run_track(*, quick: bool = False, seed: int = 0, progress: Callable[[], None] | None = None) -> dict:
    """The live stream's bench: 0.5 s (quick) or 2 s of a simulated robot at 30 fps."""
    return track.run(duration_s=track_frames(quick) / 30, seed=seed, progress=progress)


def track_frames(quick: bool) -> int:
    return round((0.5 if quick else 2.0) * 30)


def run_compare(names: list[str], *, model: str | None = None, yolo: str | None = None, quick: bool = False,
                full: bool = False, seed: int = 0, points: list[str] | None = None,
                tiff_frames: int = 2, progress: Callable[[], None] | None = None,
                on_scenarios: Callable[[list], None] | None = None) -> Iterator[list[dict]]:
    """`bench --compare`: each path of the thesis comparison on the same rendered frames (the
    detector twice: box centres, the thesis's way, and the outlines measured in its boxes): per
    scenario, one summary per path, its "path" named. `on_scenarios` hears of the scenarios
    built (their frames to count), `progress` of each frame done."""
    from rig.model.room import Room
    from rig.sim import scenarios as sc
    from rig.vision.locator_choice import load_classifier, load_yolo, make_locator, resolve_model

    model_path = resolve_model(model or COMPARE_MODELS["model"])
    yolo_path = resolve_model(yolo or COMPARE_MODELS["yolo"])
    load_classifier(model_path, Room.load())
    load_yolo(yolo_path, Room.load())
    makers = {"roi+decoder": lambda r, c: make_locator(r, c),
              "roi+decoder+cnn-vote": lambda r, c: make_locator(r, c, model=model_path, id_mode="vote"),
              "roi+cnn (replaces decoder)": lambda r, c: make_locator(r, c, model=model_path, id_mode="replace"),
              "detector+pnp": lambda r, c: make_locator(r, c, yolo=yolo_path, yolo_centres="box"),
              "detector+outlines": lambda r, c: make_locator(r, c, yolo=yolo_path)}
    built = build_scenarios(names or list(sc.QUICK_NAMES if quick else sc.NAMES), quick=quick, full=full,
                            seed=seed, points=points)
    if on_scenarios is not None:
        on_scenarios(built)
    for scenario in built:
        summaries = []
        paths = locate.run_paths(scenario, makers, tiff_frames=tiff_frames, progress=progress)
        for path, (records, tiffs) in paths.items():
            summary = locate.scenario_summary(f"{scenario.name} [{path}]", records, tiffs)
            summary["path"] = path
            summaries.append(summary)
        yield summaries


def run_real(folder: str | Path | None = None) -> list:
    """Every real photograph the project knows, found under `folder` (default: shared/real)."""
    return real.run_real(folder or real.DEFAULT_FOLDER)
