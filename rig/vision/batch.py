"""Locating a batch of image files across processes (`locate --jobs N`) or a Dask cluster
(`locate --scheduler ADDRESS`), with results in the order of the files, as the serial run gives.

Every worker builds its own locator once from a LocatorSpec (room, camera, model files: an ONNX
session cannot travel between processes) and locates whole files, so only paths go out and
LocateResults come back. The stream filter (--kalman) depends on the order of the fixes, so
workers locate without it and the caller folds the results into one filter in file order
(`Locator.apply_filter`): the same positions as a serial run with the filter.

`--jobs` workers are rig.vision.workers: one file at a time, a dead worker costs its file an
`ok: false` line, and the workers end with their parent; `--jobs` is capped at the CPUs.

Dask is an optional extra (`pip install 'vlp-rig[cluster]'`). Its workers must see the files at
the same paths (a shared filesystem) and run the same vlp-rig version. The scheduler address is
checked before it is used, and the connection, handshake included, has a time limit.
"""

from __future__ import annotations

import logging
import os
import threading
import uuid
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

from rig.errors import ConfigError

log = logging.getLogger("rig.vision")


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
    """LocateResults of `paths` in order, located by `jobs` worker processes (rig.vision.workers:
    a worker that dies costs its file an `ok: false` result, and the batch goes on)."""
    from rig.vision.workers import locate_files

    if jobs < 1:
        raise ConfigError(f"--jobs {jobs}: give 1 or more processes")
    yield from locate_files(spec, [str(p) for p in paths], worker_count(jobs, len(paths)))


def worker_count(jobs: int, files: int) -> int:
    """`jobs`, but no more than the CPUs this process may run on (more workers only share
    them, each with its own locator's memory; said once), nor than the files."""
    cpus = usable_cpus()
    if jobs > cpus:
        log.warning("--jobs %d: this machine gives this process %d CPU%s; using %d worker processes",
                    jobs, cpus, "" if cpus == 1 else "s", cpus)
    return max(1, min(jobs, cpus, files))


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def locate_on_cluster(spec: LocatorSpec, paths: list[Path], scheduler: str, window: int = 64) -> Iterator:
    """LocateResults of `paths` in order, located by the workers of the Dask scheduler at
    `scheduler` (tcp://host:8786). At most `window` tasks are in flight, so a batch of any size
    holds a bounded number of results. A task whose workers died (Dask retries it on others
    first) or that failed is located again file by file; a file that still fails gets an
    `ok: false` result naming why, and the batch goes on."""
    client, workers = connect(scheduler)
    try:
        size = chunk_size(len(paths), workers)
        [remote_spec] = client.scatter([spec], broadcast=True)
        pending: deque = deque()
        for chunk in _chunks(paths, size, absolute=True):
            pending.append((chunk, client.submit(locate_chunk, remote_spec, chunk, pure=False)))
            if len(pending) >= window:
                yield from _chunk_results(client, remote_spec, *pending.popleft())
        while pending:
            yield from _chunk_results(client, remote_spec, *pending.popleft())
    finally:
        client.close()


def _chunk_results(client, remote_spec, chunk: list[str], future) -> list:
    try:
        return future.result()
    except Exception as exc:               # noqa: BLE001 - workers killed under it, or an error on one
        if len(chunk) == 1:
            return [_cluster_failure(chunk[0], exc)]
    retries = [(path, client.submit(locate_chunk, remote_spec, [path], pure=False)) for path in chunk]
    return [result for path, f in retries for result in _chunk_results(client, remote_spec, [path], f)]


def _cluster_failure(path: str, exc: Exception):
    from rig.vision.results import LocateResult
    return LocateResult(False, f"{Path(path).name}: the cluster could not locate it "
                               f"({type(exc).__name__}: {_one_line(exc)})")


SCHEMES = ("tcp", "tls", "ws", "wss", "ucx")
CONNECT_TIMEOUT_S = 3.0          # Dask's own: how long it retries a refused connection
HANDSHAKE_LIMIT_S = 5.0          # the whole connection, handshake included: a server that accepts
                                 # and says nothing (an HTTP server) holds Dask's handshake forever


def scheduler_address(address: str) -> str:
    """`address` checked as a Dask scheduler address (SCHEME://HOST:PORT, or HOST:PORT for
    tcp); ConfigError naming what is wrong."""
    from distributed.comm import parse_address
    from distributed.comm.addressing import parse_host_port

    form = "give SCHEME://HOST:PORT, e.g. tcp://10.0.0.5:8786"
    scheme, location = parse_address(address)
    if scheme not in SCHEMES:
        raise ConfigError(f"--scheduler {address}: unknown scheme {scheme!r} (one of {', '.join(SCHEMES)}); {form}")
    try:
        host, port = parse_host_port(location)
    except ValueError as exc:
        raise ConfigError(f"--scheduler {address}: not a scheduler address ({exc}); {form}") from None
    if not host:
        raise ConfigError(f"--scheduler {address}: no host; {form}")
    if not 0 < int(port) < 65536:
        raise ConfigError(f"--scheduler {address}: port {port} is outside 1-65535")
    return address


def connect(scheduler: str, timeout_s: float = CONNECT_TIMEOUT_S, limit_s: float = HANDSHAKE_LIMIT_S):
    """A Dask client for `scheduler` and its worker count; ConfigError when Dask is missing,
    the address is malformed, or no scheduler answers it within `limit_s`. The connection is
    made in a thread given up after `limit_s`: what listens there may never answer."""
    try:
        from distributed import Client
    except ImportError:
        raise ConfigError("--scheduler needs Dask distributed: pip install 'vlp-rig[cluster]'") from None
    scheduler_address(scheduler)
    outcome: dict = {}

    def attempt() -> None:
        try:
            client = Client(scheduler, timeout=f"{timeout_s}s")
            outcome["client"] = (client, max(1, len(client.scheduler_info().get("workers", {}))))
        except BaseException as exc:       # noqa: BLE001 - a MemoryError from a stranger's bytes, too
            outcome["error"] = exc

    thread = threading.Thread(target=attempt, name="dask-connect", daemon=True)
    thread.start()
    thread.join(limit_s)
    if "client" in outcome:
        return outcome["client"]
    if thread.is_alive():
        raise ConfigError(f"--scheduler {scheduler}: no Dask scheduler answered within {limit_s:g} s "
                          "(something else listens there, or nothing does)")
    exc = outcome["error"]
    if isinstance(exc, (MemoryError, OverflowError)):
        raise ConfigError(f"--scheduler {scheduler}: what answers there is not a Dask scheduler "
                          f"(its first bytes make no Dask message)")
    raise ConfigError(f"--scheduler {scheduler}: cannot reach the Dask scheduler ({type(exc).__name__}: "
                      f"{_one_line(exc)})")


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text if len(text) <= 200 else text[:197] + "..."
