"""`vlp-rig demo`: the whole rig, simulated, as a person meets it (what `make demo` runs).

The daemon runs in-process with the simulated servo and camera and the emulated touchscreen.
The demo acts as the person at the screen: types point 6 and a 40° step and presses Start. The
rig captures the full turn (⌊320 / 40⌋ + 1 = 9 images) into the output folder, with
positioning on, so each frame goes through `rig.vision.Locator` as it is saved and its pose goes
into the sidecar and onto the screen. At the end the poses are compared with the simulator's
truth (recorded in each sidecar) and summarised; `summary.json` keeps the numbers.
"""

from __future__ import annotations

import json
import logging
import shutil
import tempfile
import threading
import time
from pathlib import Path

from rig.config import defaults
from rig.daemon.run import Daemon
from rig.errors import ConfigError, RigError
from rig.evaluation import error_line, pose_errors
from rig.evaluation import summarise as summarise_errors
from rig.progress import PLAIN_EVERY_S

log = logging.getLogger("rig.daemon.demo")


def demo_config(out: Path, socket_path: Path, binning: int, write_dng: bool, save_workers: int = 1):
    return defaults().with_overrides({
        "capture": {"data_dir": str(out), "write_dng": write_dng, "save_workers": save_workers},
        "daemon": {"socket": str(socket_path)},
        "display": {"backend": "sim"}, "servo": {"backend": "sim"}, "camera": {"backend": "sim"},
        "positioning": {"enabled": True},
        "sim": {"binning": binning},
    })


def run_demo(out: Path, point: int = 6, step: int = 40, binning: int = 1, write_dng: bool = True,
             timeout_s: float = 600.0, say=print, save_workers: int = 1) -> dict:
    """Run the story; returns the summary (also written to out/summary.json)."""
    _refuse_foreign_folder(out)
    config = demo_config(out, Path("ctl.sock"), binning, write_dng, save_workers)   # the flags checked
    if 0 < step <= 320:                 # any other step: the screen refuses it, and says why
        say(_cost(out, point, step, config))
    out.mkdir(parents=True, exist_ok=True)
    cleared = clear_previous_demo(out)
    if cleared:
        say(f"removed the previous demo's {cleared} session folder(s) from {out}")
    (out / DEMO_MARKER).write_text("vlp-rig demo output: the next demo replaces what is here\n")
    private = Path(tempfile.mkdtemp(prefix="vlp-rig-demo-"))
    daemon = Daemon(demo_config(out, private / "ctl.sock", binning, write_dng, save_workers), holder="vlp-rig demo")
    try:
        daemon.lock_data()              # refused here, naming the holder, if the folder is in use
    except RigError:
        shutil.rmtree(private, ignore_errors=True)
        raise
    thread = threading.Thread(target=daemon.run, kwargs={"install_signals": False}, name="daemon", daemon=True)
    thread.start()
    try:
        if not daemon.started.wait(60):
            raise RigError("the daemon did not start")
        screen = daemon.display
        status = _wait(daemon, lambda s: s["reason"] != "opening the devices", 120)
        _wait_screen(screen, "main.t_status", status["state"])
        say(f"rig ready; the screen shows {screen.shows('main.t_status')!r}")
        screen.enter("n_point", point)
        screen.enter("n_step", step)
        say(f"screen: typed point {point} and step {step} deg, pressed Start")
        screen.press("b_start")
        status, times = _follow(daemon, screen, timeout_s, say)
        if status["state"] != "done":
            raise RigError(f"the session ended in {status['state']}: {status['reason'] or status['message']}")
        timings = list(daemon.runner.timings) if daemon.runner else []
        _wait_screen(screen, "main.t_status", "done")
        say(f"screen: {screen.shows('main.t_status')!r}, image {screen.shows('main.n_image', 'val')} of "
            f"{screen.shows('main.n_total', 'val')}, progress {screen.shows('main.j_progress', 'val')}%, "
            f"pose {screen.shows('main.t_pose')!r}")
    finally:
        daemon.request_stop()
        thread.join(120)
        shutil.rmtree(private, ignore_errors=True)
    summary = summarise(Path(status["folder"]), timings)
    if len(times) > 1:   # the steady state: from the first image written to the last
        summary["seconds_per_image"] = (times[-1] - times[0]) / (len(times) - 1)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    for line in summary_lines(summary):
        say(line)
    say(f"files in {status['folder']}; summary in {out / 'summary.json'}")
    return summary


DEMO_MARKER = ".vlp-rig-demo"


def _refuse_foreign_folder(out: Path) -> None:
    """The demo replaces its own earlier output; a folder holding anything else (a `simulate`
    dataset, captures) is refused rather than mixed with a session."""
    if not out.is_dir() or (out / DEMO_MARKER).exists():
        return
    others = sorted(p.name for p in out.iterdir())
    if others:
        shown = ", ".join(others[:3]) + (f" and {len(others) - 3} more" if len(others) > 3 else "")
        raise ConfigError(f"--out {out}: holds files the demo did not write ({shown}); give a new or empty folder")


def _cost(out: Path, point: int, step: int, config) -> str:
    """'demo: 9 images of 3280x2464 at point 6: up to 581.7 MB in demo-out (…free)', said before
    anything runs; ConfigError when the disk cannot hold them."""
    from rig import costs
    from rig.config import load_room_and_camera
    from rig.model.points import servo_angles
    from rig.text import count

    camera = load_room_and_camera(config)[1]           # the sim camera renders its size / binning
    width, height = round(camera.width / config.sim.binning), round(camera.height / config.sim.binning)
    images = len(servo_angles(step))
    need = images * costs.frame_bytes(width, height, config.capture.write_dng)
    disk = costs.disk_cost(out, need, f"{count(images, 'image')} of {width}x{height}", "--out",
                           "--binning 2 or 4, --no-dng, or a folder on another disk")
    return f"demo: {count(images, 'image')} of {width}x{height} at point {point}: {disk}"


def clear_previous_demo(out: Path) -> int:
    """Remove the session folders and summary a previous demo left in `out` (a folder the demo
    marked as its own; anything else there, and any unmarked folder, is left alone)."""
    if not (out / DEMO_MARKER).exists():
        return 0
    folders = [p for p in out.glob("point_*") if p.is_dir() and (p / "session.json").exists()]
    for folder in folders:
        shutil.rmtree(folder)
    (out / "summary.json").unlink(missing_ok=True)
    return len(folders)


def _wait(daemon: Daemon, predicate, timeout_s: float) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        status = daemon.call({"cmd": "status"})["status"]
        if predicate(status):
            return status
        time.sleep(0.1)
    raise RigError(f"the rig did not get there in {timeout_s:g} s: {daemon.call({'cmd': 'status'})['status']}")


def _wait_screen(screen, name: str, text: str, timeout_s: float = 10.0) -> None:
    """The display's own thread writes the screen; give it the moment it needs."""
    deadline = time.monotonic() + timeout_s
    while screen.shows(name) != text and time.monotonic() < deadline:
        time.sleep(0.05)


def _follow(daemon: Daemon, screen, timeout_s: float, say) -> tuple[dict, list[float]]:
    """Print each image as it is counted, until the session ends; the final status and the times."""
    seen = 0
    started = time.monotonic()
    times: list[float] = []                 # when each image was counted
    status = _wait(daemon, lambda s: s["state"] != "standby" or s["message"] != "", 30)
    if status["state"] != "running":
        return status, times                # refused: the message says why
    said = started
    while True:
        status = daemon.call({"cmd": "status"})["status"]
        now = time.monotonic()
        if status["done"] > seen:
            seen, said = status["done"], now
            times.append(now)
            say(f"  {now - started:6.1f} s  image {seen}/{status['total']}  {status['last_file']}  "
                f"{status['pose'] or '(locating)'}")
        elif now - said >= PLAIN_EVERY_S and status["state"] == "running":
            said = now                      # a full-size frame takes seconds: never a silent wait
            say(f"  {now - started:6.1f} s  image {seen + 1}/{status['total'] or '?'} under way "
                "(turn, capture, save, locate)")
        if status["state"] != "running":
            return status, times
        if time.monotonic() - started > timeout_s:
            raise RigError(f"the session did not finish in {timeout_s:g} s")
        time.sleep(0.1)


def summarise(folder: Path, timings: list[dict]) -> dict:
    """rig.evaluation's summary of the poses against the simulator's truth, per frame and in all,
    and the time per image."""
    frames = []
    for sidecar in sorted(folder.glob("VLP_*.json"), key=lambda p: int(p.stem.rsplit("_", 1)[1])):
        doc = json.loads(sidecar.read_text())
        truth = doc.get("sim_truth", {}).get("pose")
        pose = doc.get("pose") or {}
        row = {"image": doc["image"], "servo_deg": doc.get("servo_measured_deg"), "ok": bool(pose.get("ok")),
               "leds": len(pose.get("leds", []))}
        if pose.get("ok") and truth:
            row.update(pose_errors(pose["position_m"], truth["position_m"], pose.get("rpy_deg"), truth.get("rpy_deg")))
        elif not pose.get("ok"):
            row["reason"] = pose.get("reason", "not located")
        frames.append(row)
    summary = {"folder": str(folder), **summarise_errors(frames), "frame_errors": frames}
    if timings:
        per = {k: sum(t.get(k, 0.0) for t in timings) / len(timings) for k in ("move_s", "settle_s", "capture_s", "write_s")}
        summary["mean_stage_s"] = per
    return summary


def summary_lines(summary: dict) -> list[str]:
    lines = ["", f"{'image':<16}{'servo deg':>10}{'LEDs':>6}{'3D err cm':>11}{'2D err cm':>11}{'rpy err deg':>13}"]
    for f in summary["frame_errors"]:
        if "error_3d_m" in f:
            lines.append(f"{f['image']:<16}{f['servo_deg']:>10.1f}{f['leds']:>6}{100 * f['error_3d_m']:>11.2f}"
                         f"{100 * f['error_2d_m']:>11.2f}{f.get('rpy_error_deg', float('nan')):>13.2f}")
        else:
            lines.append(f"{f['image']:<16}{f['servo_deg']:>10.1f}{f['leds']:>6}   no pose: {f.get('reason', '')}")
    lines.append(f"located {summary['fixes']} of {summary['frames']} images")
    for key, label in (("error_3d_m", "3D position error"), ("error_2d_m", "2D position error"),
                       ("rpy_error_deg", "orientation error")):
        line = error_line(summary, key, label)
        if line:
            lines.append(line)
    if "seconds_per_image" in summary:
        lines.append(f"time per image: {summary['seconds_per_image']:.2f} s (first to last image written)")
    if "mean_stage_s" in summary:
        st = summary["mean_stage_s"]
        lines.append(f"per image (mean): move {st['move_s']:.2f} s, settle {st['settle_s']:.2f} s, capture "
                     f"{st['capture_s']:.2f} s; saving {st['write_s']:.2f} s overlaps the next move and capture")
    return lines


def register(sub) -> None:
    p = sub.add_parser("demo", help="the whole simulated rig: touchscreen, session, positioning, pose errors")
    p.add_argument("--out", required=True, help="folder for the captured session and summary.json")
    p.add_argument("--point", type=int, default=6, help="floor point typed on the screen (default 6)")
    p.add_argument("--step", type=int, default=40, help="step typed on the screen, degrees (default 40: 9 images)")
    p.add_argument("--binning", type=int, default=1, help="render the camera at 1/N resolution (default 1: full 3280x2464)")
    p.add_argument("--no-dng", action="store_true", help="skip the raw DNG files")
    p.add_argument("--save-workers", type=int, default=1, help="frames saved in parallel ([capture] save_workers, default 1)")
    p.set_defaults(func=_demo_command)


def _demo_command(args) -> int:
    if not args.verbose:
        logging.getLogger("rig").setLevel(logging.WARNING)
    summary = run_demo(Path(args.out), args.point, args.step, args.binning, not args.no_dng,
                       say=lambda line: print(line, flush=True), save_workers=args.save_workers)
    return 0 if summary["frames"] and summary["fixes"] else 1

