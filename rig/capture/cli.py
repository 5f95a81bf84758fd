"""`vlp-rig session`: one capture session from the command line, without the daemon or a screen.

Prints each image as it is saved and, at the end, where the time per image went (servo move,
settle, capture, save), which is also how the rig's speed is measured with simulated devices.
"""

from __future__ import annotations

import logging
import signal
import statistics
import sys
import time
from pathlib import Path

from rig import config as rigconfig
from rig.errors import ConfigError

log = logging.getLogger("rig.capture")


def register(sub) -> None:
    p = sub.add_parser("session", help="run one capture session (a full servo turn) headless",
                       description="Turn the servo a full 320° in STEP-degree steps at floor point POINT, "
                                   "capturing VLP_<POINT>_<i>.tiff/.dng/.json into a session folder under "
                                   "[capture] data_dir. Ctrl-C stops after the image in hand; --resume continues "
                                   "the unfinished session.")
    p.add_argument("--point", help="floor point number")
    p.add_argument("--step", help="degrees between images (default [capture] step_deg)")
    p.add_argument("--resume", action="store_true", help="continue the unfinished session instead")
    p.add_argument("--config", help="rig.toml (default: the embedded simulated rig)")
    p.add_argument("--data", help="override [capture] data_dir")
    p.add_argument("--sim", action="store_true", help="simulated servo and camera whatever the config says")
    p.add_argument("--binning", type=int, help="override [sim] binning (smaller simulated frames)")
    p.add_argument("--no-dng", action="store_true", help="keep only the TIFF of each image (override [capture] write_dng)")
    p.add_argument("--settle", type=float, help="override [servo] settle_s, seconds")
    p.add_argument("--save-workers", type=int, help="override [capture] save_workers")
    p.add_argument("--no-overlap", action="store_true",
                   help="save each image before the next move (to measure what overlapping saves)")
    p.set_defaults(func=run)


def _config(args):
    cfg = rigconfig.load(args.config)
    overrides: dict = {}
    if args.sim:
        overrides["servo"] = {"backend": "sim"}
        overrides["camera"] = {"backend": "sim"}
    if args.data:
        overrides.setdefault("capture", {})["data_dir"] = args.data
    if args.binning:
        overrides["sim"] = {"binning": args.binning}
    if args.no_dng:
        overrides.setdefault("capture", {})["write_dng"] = False
    if args.save_workers:
        overrides.setdefault("capture", {})["save_workers"] = args.save_workers
    if args.settle is not None:
        overrides.setdefault("servo", {})["settle_s"] = args.settle
    return cfg.with_overrides(overrides)


def run(args) -> int:
    from rig import wiring
    from rig.capture.layout import FolderLock
    from rig.capture.request import validate_request
    from rig.capture.session import SessionState

    cfg = _config(args)
    if not args.resume:
        try:
            point, step = validate_request(args.point, args.step if args.step is not None else cfg.capture.step_deg)
        except ValueError as exc:
            raise ConfigError(f"--point/--step: {exc}") from None
    data_dir = cfg.path_of("capture", "data_dir") or Path("captures")
    with FolderLock.take(data_dir, "vlp-rig session", kind="data folder"), \
            wiring.open_servo(cfg) as servo, wiring.open_camera(cfg, servo) as camera:
        if not args.resume:
            print(_cost(cfg, camera, point, step, data_dir), file=sys.stderr)
        runner = wiring.session_runner(cfg, camera, servo, wiring.locator_from_config(cfg),
                                       on_update=_print_update, holder="vlp-rig session")
        runner.overlap_writes = not args.no_overlap
        started = time.perf_counter()
        folder = runner.resume() if args.resume else runner.start(point, step)
        print(f"session folder: {folder}", file=sys.stderr)
        interrupted = []

        def on_interrupt(*_):
            interrupted.append(True)
            runner.stop()

        previous = signal.signal(signal.SIGINT, on_interrupt)
        try:
            while not runner.wait(0.2):
                pass
        finally:
            signal.signal(signal.SIGINT, previous)
        elapsed = time.perf_counter() - started
    _print_summary(runner, elapsed)
    if runner.state != SessionState.DONE and (interrupted or runner.state == SessionState.ERROR):
        print(f"resume it with: vlp-rig session --resume {_resume_flags(args)}".rstrip(), file=sys.stderr)
    if interrupted and runner.state != SessionState.DONE:
        return 130                      # stopped by Ctrl-C: not a finished session
    return 1 if runner.state == SessionState.ERROR else 0


def _cost(cfg, camera, point: str, step: float, data_dir: Path) -> str:
    """What the session will write, said before the first move; ConfigError when the disk
    cannot hold it and the [capture] min_free_mb floor."""
    from rig import costs
    from rig.model.points import servo_angles
    from rig.text import count

    width, height = camera.info()["raw_format"]["size"]
    images = len(servo_angles(step))
    need = images * costs.frame_bytes(width, height, cfg.capture.write_dng)
    disk = costs.disk_cost(data_dir, need, f"{count(images, 'image')} of {width}x{height}", "--step",
                           "a larger --step, --no-dng, or --data on another disk",
                           keep_free=int(cfg.capture.min_free_mb * 1e6))
    return f"session: {count(images, 'image')} of {width}x{height} at point {point}, one every {step:g}°: {disk}"


def _resume_flags(args) -> str:
    """The flags that find the same session again (its config, data folder, simulated devices)."""
    flags = [f"--config {args.config}" if args.config else "", f"--data {args.data}" if args.data else "",
             "--sim" if args.sim else "", f"--binning {args.binning}" if args.binning else "",
             "--no-dng" if args.no_dng else ""]
    return " ".join(f for f in flags if f)


def _print_update(update) -> None:
    if update.last_file and update.state == "running":
        pose = ""
        if update.pose and update.pose.get("ok"):
            pose = "  pose " + " ".join(f"{v:.3f}" for v in update.pose["position_m"]) + " m"
        print(f"{update.done}/{update.total} {update.last_file}{pose}", file=sys.stderr)


def _print_summary(runner, elapsed: float) -> None:
    done, total = runner.progress
    taken = len(runner.timings)
    print(f"{runner.state}: {done} of {total} images in {runner.folder}"
          + (f" ({runner.reason})" if runner.reason else ""))
    if taken:
        means = {k: statistics.fmean(t[k] for t in runner.timings) for k in ("move_s", "settle_s", "capture_s", "write_s")}
        print(f"time per image {elapsed / taken:.3f} s over {taken} images "
              f"({'saving overlapped with the next move' if runner.overlap_writes else 'saving not overlapped'}); "
              f"mean move {means['move_s']:.3f} s, settle {means['settle_s']:.3f} s, "
              f"capture {means['capture_s']:.3f} s, save {means['write_s']:.3f} s")
