"""Figures for the live stream and the batch under faults (the tests check each case on a small scale).

    PYTHONPATH=. python tests/track_stress.py --kills 20 --workers-killed 3

- kills: `vlp-rig track --sim --record` killed with SIGKILL at that many random points of its
  stream; each time the file is read back with the mcap library's non-seeking reader, and the
  poses printed but missing from it are counted and the stream time they cover measured;
- stall: `track --sim --socket --record` with a stdout nobody reads (a one-page pipe): the poses a subscriber got
  and the record holds against the frames located, the lines stdout lost, the run's length;
  then `ctl stop` on a stalled stream: how long until the process has exited;
- scheduler: `locate --scheduler` at an address where an HTTP server listens, a refused port and
  malformed addresses: seconds to the error, its lines, the exit status;
- workers: `locate --jobs 2` on a folder of simulated frames with that many workers killed
  (SIGKILL) while it runs: the lines printed, the failed ones, the exit status.
"""

from __future__ import annotations

import argparse
import http.server
import json
import os
import random
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FPS = 10
SIM = ["--sim", "--binning", "4", "--fps", str(FPS)]   # 820x616 frames: quick to render, located


def vlp(*args: str, **popen) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "rig", *args], cwd=REPO,
                            env={**os.environ, "PYTHONPATH": str(REPO)}, **popen)


class Lines:
    """A process's stdout lines as they come, each with when it came."""

    def __init__(self, stream):
        self.lines: list[dict] = []
        self.thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self.thread.start()

    def _read(self, stream) -> None:
        for line in stream:
            self.lines.append(json.loads(line))


def stalled_pipe() -> tuple[int, int]:
    """A pipe of one page (4 KB, a few pose lines) whose read end nobody reads: a stalled reader."""
    import fcntl
    read_end, write_end = os.pipe()
    fcntl.fcntl(write_end, getattr(fcntl, "F_SETPIPE_SZ", 1031), 4096)
    return read_end, write_end


def recorded_pose_stamps(path: Path) -> list[int]:
    """The /vlp/pose log times an MCAP file holds, read as mcap's own non-seeking reader reads a
    file without a footer (up to its last whole chunk)."""
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader

    stamps = []
    with path.open("rb") as f:
        try:
            for _, channel, message in NonSeekingReader(f).iter_messages(log_time_order=False):
                if channel.topic == "/vlp/pose":
                    stamps.append(message.log_time)
        except (McapError, struct.error):       # the torn end a kill leaves
            pass
    return stamps


def kill_cycles(root: Path, kills: int, duration_s: float = 4.0) -> dict:
    rng = random.Random(1)
    lost, lost_s, readable, poses_read = [], [], 0, 0
    for n in range(kills):
        out = root / f"kill{n}.mcap"
        proc = vlp("track", *SIM, "--duration", str(duration_s), "--record", str(out),
                   stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        lines = Lines(proc.stdout)
        while not lines.lines and proc.poll() is None:       # the frames are rendered first
            time.sleep(0.02)
        time.sleep(rng.uniform(0.0, duration_s))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        lines.thread.join(5)
        stamps = recorded_pose_stamps(out)
        readable += 1
        poses_read += len(stamps)
        printed = [p["sensor_timestamp_ns"] for p in lines.lines if p["ok"]]
        last = max(stamps, default=0)
        missing = [t for t in printed if t > last]
        lost.append(len(missing))
        # the stream time the lost poses cover: from the first to the last of them, plus a frame
        lost_s.append((max(missing) - min(missing)) * 1e-9 + 1 / FPS if missing else 0.0)
    return {"kills": kills, "files_readable": readable, "poses_read": poses_read,
            "poses_lost_max": max(lost), "poses_lost_total": sum(lost),
            "lost_s_max": round(max(lost_s), 3), "lost_s_mean": round(sum(lost_s) / len(lost_s), 3)}


def stalled_reader(root: Path, duration_s: float = 8.0) -> dict:
    from rig.service.poses import subscribe
    from rig.track.record import read_recording

    sock, out = root / "stall.sock", root / "stall.mcap"
    started = time.monotonic()
    read_end, write_end = stalled_pipe()
    proc = vlp("track", *SIM, "--duration", str(duration_s), "--socket", str(sock), "--record", str(out),
               stdout=write_end, stderr=subprocess.PIPE, text=True)
    os.close(write_end)
    while not sock.exists() and proc.poll() is None:
        time.sleep(0.02)
    got = []
    reader = threading.Thread(target=lambda: got.extend(subscribe(sock, timeout_s=300)), daemon=True)
    reader.start()
    err = proc.stderr.read()
    proc.wait()
    elapsed = time.monotonic() - started
    os.close(read_end)
    reader.join(10)
    summary = json.loads([line for line in err.splitlines() if line.startswith("track: {")][-1][7:])
    record = read_recording(out)
    return {"located": summary["located"], "fixes": summary["fixes"], "subscriber_got": len(got),
            "recorded_poses": record.count("/vlp/pose"), "record_finished": record.finished,
            "stdout_lost": summary["stdout_lost"], "run_s": round(elapsed, 1), "exit": proc.returncode}


def stop_while_stalled(root: Path) -> dict:
    from rig.service.client import request
    from rig.service.poses import subscribe

    sock = root / "stop.sock"
    read_end, write_end = stalled_pipe()
    proc = vlp("track", *SIM, "--duration", "60", "--socket", str(sock), stdout=write_end, stderr=subprocess.DEVNULL)
    os.close(write_end)
    while not sock.exists() and proc.poll() is None:
        time.sleep(0.02)
    poses = subscribe(sock, timeout_s=300)
    for _ in range(20):          # the one-page pipe is full after a few
        next(poses)
    poses.close()
    asked = time.monotonic()
    answer = request(sock, {"cmd": "stop"})
    proc.wait(60)
    os.close(read_end)
    return {"stop_answer": answer["status"]["state"], "exit_s_after_stop": round(time.monotonic() - asked, 2),
            "exit": proc.returncode}


class _Silent(http.server.BaseHTTPRequestHandler):
    def log_message(self, *args):
        pass


def scheduler_faults(folder: Path) -> list[dict]:
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _Silent)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    addresses = [f"tcp://127.0.0.1:{server.server_address[1]}", "tcp://127.0.0.1:9", "garbage://x", "tcp://127.0.0.1"]
    results = []
    for address in addresses:
        started = time.monotonic()
        proc = vlp("locate", "--json", "--scheduler", address, str(folder), stdout=subprocess.PIPE,
                   stderr=subprocess.PIPE, text=True)
        out, err = proc.communicate(timeout=120)
        results.append({"address": address, "seconds": round(time.monotonic() - started, 1), "exit": proc.returncode,
                        "stderr_lines": len(err.strip().splitlines()), "stdout_lines": len(out.splitlines()),
                        "error": err.strip().splitlines()[-1] if err.strip() else ""})
    server.shutdown()
    return results


def simulated_folder(root: Path, frames: int) -> Path:
    from rig.model.camera import CameraModel
    from rig.model.pose import Pose
    from rig.model.room import Room
    from rig.sim import Simulator
    from rig.sim.dataset import DatasetWriter, ShotSpec

    folder = root / "frames"
    camera = CameraModel.load()
    sim = Simulator(Room.load(), camera.scaled_to(camera.width // 2, camera.height // 2))
    writer = DatasetWriter(folder, sim, write_dng=False)
    for n in range(1, frames + 1):
        shot = ShotSpec("7", n, Pose.upward([1.5 + 0.02 * n, 1.0, 0.25], 20.0 * n), 20.0 * n)
        writer.write(shot, sim.render(shot.pose, seed=n))
    return folder


def killed_workers(folder: Path, kills: int) -> dict:
    import psutil

    proc = vlp("locate", "--json", "--jobs", "2", str(folder), stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
               text=True)
    lines = Lines(proc.stdout)
    parent, killed = psutil.Process(proc.pid), 0
    rng = random.Random(2)
    while killed < kills and proc.poll() is None:
        workers = [c for c in parent.children(recursive=True) if c.ppid() != proc.pid]   # the fork server's
        if len(workers) >= 2 and lines.lines:
            time.sleep(rng.uniform(0.1, 0.6))
            try:
                rng.choice(workers).send_signal(signal.SIGKILL)
                killed += 1
            except psutil.NoSuchProcess:
                pass
        time.sleep(0.05)
    proc.wait(600)
    lines.thread.join(10)
    died = [d for d in lines.lines if not d["ok"] and "worker process locating it died" in d["reason"]]
    return {"files": len(list(folder.glob("*.tiff"))), "lines": len(lines.lines), "workers_killed": killed,
            "lines_worker_died": len(died), "ok": sum(d["ok"] for d in lines.lines), "exit": proc.returncode}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", choices=("kills", "stall", "scheduler", "workers"), help="one part only")
    parser.add_argument("--kills", type=int, default=20)
    parser.add_argument("--workers-killed", type=int, default=3)
    parser.add_argument("--frames", type=int, default=24, help="frames in the batch the workers locate")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        figures = {}
        if args.only in (None, "kills"):
            figures["killed_recordings"] = kill_cycles(root, args.kills)
        if args.only in (None, "stall"):
            figures["stalled_stdout"] = stalled_reader(root)
            figures["stop_while_stalled"] = stop_while_stalled(root)
        if args.only in (None, "scheduler", "workers"):
            folder = simulated_folder(root, args.frames)
            if args.only != "workers":
                figures["scheduler"] = scheduler_faults(folder)
            if args.only != "scheduler":
                figures["killed_workers"] = killed_workers(folder, args.workers_killed)
    print(json.dumps(figures, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
