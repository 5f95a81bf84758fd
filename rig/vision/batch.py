"""Locating a batch of image files across processes (`locate --jobs N`) or a Dask cluster
(`locate --scheduler ADDRESS`), with results in the order of the files, as the serial run gives.

Every worker builds its own locator once from a LocatorSpec (room, camera, model files: an ONNX
session cannot travel between processes) and locates whole files, so only paths go out and
LocateResults come back. The stream filter (--kalman) depends on the order of the fixes, so
workers locate without it and the caller folds the results into one filter in file order
(`Locator.apply_filter`): the same positions as a serial run with the filter.

Dask is an optional extra (`pip install 'vlp-rig[cluster]'`). Its workers must see the files at
the same paths (a shared filesystem) and run the same vlp-rig version.
"""

from __future__ import annotations

import uuid
from collections import deque
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

from rig.errors import ConfigError


@dataclass(frozen=True)
class LocatorSpec:
    """What a worker needs to build the locator: plain, picklable values."""
    room: object
    camera: object
    model: Path | None = None
    id_mode: str = "vote"
    yolo: Path | None = None
    max_tilt_deg: float = 60.0
    max_position_sigma_m: float = 0.0
    survey_sigma_m: float = 0.0
    intrinsics_sigma_px: tuple = (0.0, 0.0, 0.0, 0.0)
    yolo_centres: str = "outline"
    token: str = field(default_factory=lambda: uuid.uuid4().hex)   # one locator per spec per worker

    def build(self):
        from rig.vision.locator_choice import make_locator
        return make_locator(self.room, self.camera, model=self.model, id_mode=self.id_mode, yolo=self.yolo,
                            max_tilt_deg=self.max_tilt_deg, max_position_sigma_m=self.max_position_sigma_m,
                            survey_sigma_m=self.survey_sigma_m,
                            intrinsics_sigma_px=self.intrinsics_sigma_px, yolo_centres=self.yolo_centres)


_WORKER_LOCATORS: dict[str, object] = {}


def _locator_for(spec: LocatorSpec):
    locator = _WORKER_LOCATORS.get(spec.token)
    if locator is None:
        _WORKER_LOCATORS.clear()            # a worker serves one batch at a time
        locator = _WORKER_LOCATORS[spec.token] = spec.build()
    return locator


def locate_chunk(spec: LocatorSpec, paths: list[str]) -> list:
    """Runs on a worker: the LocateResult of each file, in order."""
    locator = _locator_for(spec)
    return [locator.locate_file(p) for p in paths]


def _chunks(paths: list[Path], size: int, absolute: bool = False) -> list[list[str]]:
    """Paths as given (worker processes share the working directory, and reasons then name the
    files as the serial run does), or absolute for workers on other machines."""
    names = [str(p.resolve()) if absolute else str(p) for p in paths]
    return [names[i:i + size] for i in range(0, len(names), size)]


def chunk_size(count: int, workers: int) -> int:
    """Files per task: a few tasks per worker keeps them all busy to the end."""
    return max(1, min(16, count // max(1, 4 * workers)))


def locate_in_processes(spec: LocatorSpec, paths: list[Path], jobs: int) -> Iterator:
    """LocateResults of `paths` in order, located by `jobs` worker processes."""
    if jobs < 1:
        raise ConfigError(f"--jobs {jobs}: give 1 or more processes")
    chunks = _chunks(paths, chunk_size(len(paths), jobs))
    pool = ProcessPoolExecutor(max_workers=jobs)
    try:
        for results in pool.map(locate_chunk, [spec] * len(chunks), chunks):
            yield from results
    finally:                                # a reader that stops early (`| head`) stops the rest
        pool.shutdown(wait=True, cancel_futures=True)


def locate_on_cluster(spec: LocatorSpec, paths: list[Path], scheduler: str, window: int = 64) -> Iterator:
    """LocateResults of `paths` in order, located by the workers of the Dask scheduler at
    `scheduler` (tcp://host:8786). At most `window` tasks are in flight, so a batch of any size
    holds a bounded number of results."""
    client = connect(scheduler)
    try:
        workers = max(1, len(client.scheduler_info().get("workers", {})))
        size = chunk_size(len(paths), workers)
        [remote_spec] = client.scatter([spec], broadcast=True)
        pending: deque = deque()
        for chunk in _chunks(paths, size, absolute=True):
            pending.append(client.submit(locate_chunk, remote_spec, chunk, pure=False))
            if len(pending) >= window:
                yield from pending.popleft().result()
        while pending:
            yield from pending.popleft().result()
    finally:
        client.close()


def connect(scheduler: str, timeout_s: float = 20.0):
    """A Dask client for `scheduler`; ConfigError when Dask is missing or the scheduler is not there."""
    try:
        from distributed import Client
    except ImportError:
        raise ConfigError("--scheduler needs Dask distributed: pip install 'vlp-rig[cluster]'") from None
    try:
        return Client(scheduler, timeout=f"{timeout_s}s")
    except (OSError, TimeoutError) as exc:
        raise ConfigError(f"--scheduler {scheduler}: cannot reach the Dask scheduler ({exc})") from None
