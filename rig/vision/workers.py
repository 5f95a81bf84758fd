"""Worker processes for `locate --jobs N` that no fault of one worker can take down the batch.

Each worker builds its locator once and is handed one file at a time, so the parent always
knows which file a worker holds: a worker that dies (killed, out of memory, a crash in native
code) costs that file an `ok: false` result naming how it died, a new worker takes its place,
and the batch goes on. At most `window` files are located ahead of the next one due, so the
results held back to keep the file order stay bounded.

A worker ends with its parent: it holds the read end of a pipe whose only writer is the
parent, and a thread waiting on it exits the worker when the pipe closes, which the kernel
does the moment the parent dies, however it dies. Workers ignore Ctrl-C (the terminal sends it
to the whole group); the parent stops them. They start from a fork server (a clean,
single-threaded process with the pipeline already imported), or are spawned where there is none.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
from collections import deque
from multiprocessing.connection import wait
from pathlib import Path
from typing import Iterator

from rig.errors import ConfigError

PRELOAD = ["rig.vision.batch", "rig.vision.locator_choice"]
EXIT_PARENT_GONE = 70
STOP_WAIT_S = 2.0


def worker_context():
    """The fork server where the platform has one (workers fork from a process that has
    imported the pipeline but holds no threads), else spawn."""
    if "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(PRELOAD)
        return ctx
    return multiprocessing.get_context("spawn")


def locate_files(spec, paths: list[str], jobs: int, window: int | None = None) -> Iterator:
    """LocateResults of `paths` in order, located by `jobs` worker processes built from `spec`
    (rig.vision.batch.LocatorSpec)."""
    pool = _Pool(spec, jobs)
    try:
        yield from pool.results(paths, window or 4 * jobs)
    finally:                               # also when the reader stops early (`| head`)
        pool.close()


class _Worker:
    """One worker process, its request pipe, its lifeline and the file it holds."""

    def __init__(self, ctx, spec):
        self.conn, child_conn = ctx.Pipe()
        lifeline_read, self.lifeline = ctx.Pipe(duplex=False)
        self.process = ctx.Process(target=serve, args=(spec, child_conn, lifeline_read), daemon=True,
                                   name="vlp-rig-locate")
        self.process.start()
        child_conn.close()
        lifeline_read.close()
        self.ready = False
        self.task: tuple[int, str] | None = None

    def give(self, task: tuple[int, str]) -> None:
        self.task = task
        self.conn.send(task)

    def how_it_died(self) -> str:
        self.process.join(STOP_WAIT_S)
        code = self.process.exitcode
        if code is not None and code < 0:
            return f"killed by {signal.Signals(-code).name}"
        return f"exit status {code}"

    def stop(self) -> None:
        for end in (self.conn, self.lifeline):      # the closed lifeline ends an idle or a busy worker
            end.close()
        self.process.join(STOP_WAIT_S)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(STOP_WAIT_S)


class _Pool:
    def __init__(self, spec, jobs: int):
        self.spec, self.jobs = spec, jobs
        self.ctx = worker_context()
        self.workers = [_Worker(self.ctx, spec) for _ in range(jobs)]
        self.deaths_at_start = 0

    def results(self, paths: list[str], window: int) -> Iterator:
        todo = deque(enumerate(paths))
        done: dict[int, object] = {}
        next_due = 0
        while next_due < len(paths):
            for worker in self.workers:
                if worker.ready and worker.task is None and todo and todo[0][0] < next_due + window:
                    worker.give(todo.popleft())
            ready = wait([w.conn for w in self.workers] + [w.process.sentinel for w in self.workers])
            for worker in [w for w in self.workers if w.conn in ready or w.process.sentinel in ready]:
                self._hear(worker, done, todo)
            while next_due in done:
                yield done.pop(next_due)
                next_due += 1

    def _hear(self, worker: _Worker, done: dict, todo: deque) -> None:
        """Take what `worker` sent; a worker that has died is replaced, and the file it held
        gets a failed result."""
        try:
            while worker.conn.poll():
                key, value = worker.conn.recv()
                if key == "ready":
                    worker.ready = True
                elif key == "failed":
                    raise ConfigError(f"--jobs: a worker process could not build its locator: {value}")
                else:
                    done[key], worker.task = value, None
            if worker.process.is_alive():
                return
        except (EOFError, OSError):
            pass
        self._replace(worker, done, todo)

    def _replace(self, worker: _Worker, done: dict, todo: deque) -> None:
        from rig.vision.results import LocateResult

        how = worker.how_it_died()
        if worker.task is not None:
            index, path = worker.task
            done[index] = LocateResult(False, f"{Path(path).name}: the worker process locating it died ({how})")
        elif not worker.ready:
            self.deaths_at_start += 1
            if self.deaths_at_start > self.jobs + 2:
                raise ConfigError(f"--jobs: worker processes die as they start ({how})")
        worker.stop()
        self.workers.remove(worker)
        if todo:
            self.workers.append(_Worker(self.ctx, self.spec))

    def close(self) -> None:
        for worker in self.workers:
            worker.stop()


def serve(spec, conn, lifeline) -> None:
    """A worker's life: build the locator, then locate each file sent until told to stop (None)
    or until the parent goes."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_exit_with_parent, args=(lifeline,), daemon=True).start()
    try:
        locator = spec.build()
    except Exception as exc:                      # noqa: BLE001 - the parent says it in one line
        conn.send(("failed", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ready", None))
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return
        if task is None:
            return
        index, path = task
        conn.send((index, _locate(locator, path)))


def _locate(locator, path: str):
    """The file's LocateResult; an error in the pipeline is this file's failure, not the batch's."""
    from rig.vision.results import LocateResult

    try:
        return locator.locate_file(path)
    except Exception as exc:                      # noqa: BLE001
        return LocateResult(False, f"{Path(path).name}: locating it failed in a worker ({type(exc).__name__}: {exc})")


def _exit_with_parent(lifeline) -> None:
    """Block on the lifeline until the parent closes it or dies, then end this process."""
    try:
        lifeline.recv()
    except (EOFError, OSError):
        pass
    os._exit(EXIT_PARENT_GONE)
