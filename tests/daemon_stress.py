"""Figures for the daemon under load and interruption (the tests check each case on a small scale).

    PYTHONPATH=. python tests/daemon_stress.py --clients 50 --idle 1100 --nofile 1024 --kills 6

- clients: that many `vlp-rig ctl status` processes started at once; how many got an answer;
- idle: that many connections opened and left silent while the daemon runs under an open-file
  limit of --nofile (systemd's default is 1024); then how many of 5 `ctl status` are served;
- requests: request lines of growing size; the largest that got a clean `ok: false` answer;
- kills: a simulated session interrupted by kill -9 and SIGTERM in turn, resumed after each;
  then every frame is checked: each iteration once in the manifest, its files whole on disk,
  its TIFF decodable and its sidecar JSON.
"""

from __future__ import annotations

import argparse
import json
import resource
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from test_daemon_process import CONFIG   # the daemon process tests' small simulated rig (this folder is on the path)


class Daemon:
    def __init__(self, root: Path, nofile: int | None = None):
        self.root, self.nofile = root, nofile
        root.mkdir(parents=True, exist_ok=True)
        (root / "rig.toml").write_text(CONFIG)
        self.socket = root / "run" / "ctl.sock"
        self.proc: subprocess.Popen | None = None

    def start(self) -> None:
        def limit():
            if self.nofile:
                resource.setrlimit(resource.RLIMIT_NOFILE, (self.nofile, self.nofile))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "rig", "run", "--config", str(self.root / "rig.toml"),
             "--data", str(self.root / "data"), "--socket", str(self.socket)],
            stdout=subprocess.DEVNULL, stderr=open(self.root / "daemon.log", "ab"), preexec_fn=limit)
        self.wait_for(lambda s: s["reason"] != "opening the devices")

    def status(self) -> dict | None:
        from rig.service import client as ctl_client
        try:
            return ctl_client.request(self.socket, {"cmd": "status"}, timeout_s=10)["status"]
        except Exception:
            return None

    def wait_for(self, predicate, timeout: float = 120.0) -> dict:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"daemon exited with {self.proc.returncode}")
            status = self.status()
            if status is not None and predicate(status):
                return status
            time.sleep(0.05)
        raise RuntimeError(f"not reached; last status {self.status()}")

    def stop(self, signum=signal.SIGTERM) -> None:
        if self.proc and self.proc.poll() is None:
            self.proc.send_signal(signum)
            self.proc.wait(120)


def concurrent_clients(daemon: Daemon, n: int) -> int:
    procs = [subprocess.Popen([sys.executable, "-m", "rig", "ctl", "--socket", str(daemon.socket), "--json", "status"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(n)]
    served = 0
    for p in procs:
        out, _ = p.communicate(timeout=300)
        served += p.returncode == 0 and json.loads(out or "{}").get("ok") is True
    return served


def idle_connections(daemon: Daemon, n: int) -> tuple[int, int, bool]:
    from rig.service import client as ctl_client
    hogs, connected = [], 0
    for _ in range(n):
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.setblocking(False)
        for _ in range(200):               # a full backlog: wait a moment for the daemon to accept
            try:
                s.connect(str(daemon.socket))
                connected += 1
                break
            except BlockingIOError:
                time.sleep(0.002)
            except OSError:
                break
        hogs.append(s)
    served = 0
    for _ in range(5):
        try:
            served += ctl_client.request(daemon.socket, {"cmd": "status"}, timeout_s=30)["ok"] is True
        except Exception:
            pass
    for s in hogs:
        s.close()
    alive = daemon.proc.poll() is None and daemon.status() is not None
    return connected, served, alive


def largest_refused(daemon: Daemon, sizes_mb=(0.004, 0.064, 1, 16, 64)) -> float:
    largest = 0.0
    for mb in sizes_mb:
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        sock.settimeout(60)
        sock.connect(str(daemon.socket))
        payload = b'{"cmd": "status", "pad": "' + b"x" * int(mb * 2**20) + b'"}\n'
        threading.Thread(target=lambda: _send_quietly(sock, payload), daemon=True).start()
        data = b""
        while b"\n" not in data:
            chunk = sock.recv(4096)
            if not chunk:
                break
            data += chunk
        sock.close()
        try:
            answer = json.loads(data)
        except ValueError:
            break
        if answer.get("ok") is False and "longer than" in answer.get("error", ""):
            largest = mb
    return largest


def _send_quietly(sock, payload):
    try:
        sock.sendall(payload)
    except OSError:
        pass


def kill_cycles(root: Path, kills: int) -> dict:
    from rig.service import client as ctl_client
    daemon = Daemon(root)
    daemon.start()
    assert ctl_client.request(daemon.socket, {"cmd": "start", "point": "6", "step": "4"})["ok"]
    interruptions = 0
    for n in range(kills):
        done = daemon.wait_for(lambda s: s["state"] in ("running", "done"))["done"]
        daemon.wait_for(lambda s: s["done"] >= done + 3 or s["state"] == "done")
        daemon.stop(signal.SIGKILL if n % 2 == 0 else signal.SIGTERM)
        interruptions += 1
        daemon.start()             # resumes: after kill -9 on its own, after SIGTERM from its marker
    daemon.wait_for(lambda s: s["state"] in ("done", "error"), timeout=600)
    daemon.stop()
    return {"interruptions": interruptions, **check_folders(root / "data")}


def check_folders(data: Path) -> dict:
    import tifffile
    frames = lost = duplicated = corrupt = 0
    for folder in data.glob("point_*"):
        info = json.loads((folder / "session.json").read_text())
        entries = [json.loads(line) for line in (folder / "manifest.jsonl").read_text().splitlines()]
        iterations = [e["iteration"] for e in entries]
        duplicated += len(iterations) - len(set(iterations))
        lost += len(set(range(1, len(info["angles_deg"]) + 1)) - set(iterations))
        for entry in entries:
            frames += 1
            try:
                for name, size in entry["files"].items():
                    assert (folder / name).stat().st_size == size
                tifffile.imread(folder / entry["image"])
                json.loads((folder / entry["image"].replace(".tiff", ".json")).read_text())
            except Exception:
                corrupt += 1
    return {"frames_checked": frames, "lost": lost, "duplicated": duplicated, "corrupt": corrupt}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clients", type=int, default=50)
    parser.add_argument("--idle", type=int, default=1100)
    parser.add_argument("--nofile", type=int, default=1024)
    parser.add_argument("--kills", type=int, default=6)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        daemon = Daemon(Path(tmp) / "load", nofile=args.nofile)
        daemon.start()
        try:
            print(json.dumps({"concurrent_ctl_clients": args.clients,
                              "served": concurrent_clients(daemon, args.clients)}), flush=True)
            opened, served, alive = idle_connections(daemon, args.idle)
            print(json.dumps({"idle_connections": opened, "nofile_limit": args.nofile,
                              "ctl_served_meanwhile": f"{served}/5", "daemon_alive_after": alive}), flush=True)
            print(json.dumps({"largest_request_refused_cleanly_mb": largest_refused(daemon)}), flush=True)
        finally:
            daemon.stop()
        if args.kills:
            print(json.dumps(kill_cycles(Path(tmp) / "kills", args.kills)), flush=True)


if __name__ == "__main__":
    main()
