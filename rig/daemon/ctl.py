"""`vlp-rig ctl`: the control socket's command line (the client is `rig.service.client`).

    vlp-rig ctl status | start --point P --step S [--wait S] | stop | subscribe [--count N] [--wait SECONDS]

`start` waits (at most `--wait` seconds) while the rig is still opening its devices, then asks
again; `subscribe` to a daemon that does not locate its frames says so at once, and how to turn
positioning on, instead of waiting for poses that will never come.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from rig.errors import ConfigError
from rig.service.client import request
from rig.service.poses import subscribe


START_WAIT_S = 30.0
POLL_S = 0.2             # how often a waiting `start` asks again
OPENING = "opening the devices"     # the daemon's reason while it does


def describe(status: dict) -> str:
    """A person's summary of a status answer."""
    lines = [f"state: {status.get('state')}" + (f" ({status['reason']})" if status.get("reason") else "")]
    if status.get("total"):
        lines.append(f"session: point {status.get('point')}, step {status.get('step_deg')}°, "
                     f"{status.get('done')}/{status.get('total')} images in {status.get('folder')}")
    if status.get("pose"):
        lines.append(f"last pose: {status['pose']}")
    if status.get("pending"):
        p = status["pending"]
        lines.append(f"unfinished: point {p['point']}, step {p['step_deg']}°, {p['done']}/{p['total']} ({p['state']}) in {p['folder']}")
    display = status.get("display") or {}
    if display.get("connected"):
        lines.append(f"display: {display.get('backend')}, connected")
    else:
        why = display.get("last_error")
        lines.append(f"display: {display.get('backend')}, not connected" + (f" ({why})" if why else ""))
    if status.get("message"):
        lines.append(f"message: {status['message']}")
    return "\n".join(lines)


def register(sub) -> None:
    p = sub.add_parser("ctl", help="control a running daemon through its socket")
    p.add_argument("--config", help="rig.toml (for the socket path)")
    p.add_argument("--socket", help="the daemon's socket (default: [daemon] socket)")
    p.add_argument("--json", action="store_true", help="print the daemon's JSON answer")
    actions = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    status = actions.add_parser("status", help="what the rig is doing")
    start = actions.add_parser("start", help="start a session (or resume the unfinished one with the same point and step)")
    start.add_argument("--point", required=True, help="floor point number")
    start.add_argument("--step", required=True, help="degrees between images (0 < step <= 320)")
    start.add_argument("--wait", type=float, default=START_WAIT_S, metavar="S",
                       help=f"while the rig opens its devices, wait up to S seconds for it (default {START_WAIT_S:g})")
    stop = actions.add_parser("stop", help="stop after the image in progress (or stop `vlp-rig track`)")
    for action in (status, start, stop):           # `ctl status --json` as well as `ctl --json status`
        action.add_argument("--json", action="store_true", default=argparse.SUPPRESS,
                            help="print the daemon's JSON answer")
    sub_p = actions.add_parser("subscribe", help="print each pose as a JSON line as it is published")
    sub_p.add_argument("--count", type=int, help="stop after this many poses")
    sub_p.add_argument("--wait", type=float, default=60.0, metavar="SECONDS",
                       help="how long to wait for a pose before giving up (default 60; 0: for ever), "
                            "e.g. beside `track --sim`, which renders its frames first")
    p.set_defaults(func=run_ctl)


def run_ctl(args) -> int:
    from rig.config import load
    from rig.service.runtime import client_socket

    path = args.socket or client_socket(load(args.config).daemon.socket)
    if args.action == "subscribe":
        if args.wait < 0:
            raise ConfigError(f"--wait {args.wait:g}: give seconds, or 0 to wait for ever")
        return _print_poses(path, args.count, args.wait or None)
    message = {"cmd": args.action}
    if args.action == "start":
        message.update(point=args.point, step=args.step)
        answer = _start(path, message, args.wait)
    else:
        answer = request(path, message)
    if args.json:
        print(json.dumps(answer))
    elif "status" in answer:
        print(describe(answer["status"]))
    if not answer.get("ok"):
        print(f"vlp-rig ctl {args.action}: refused: {answer.get('error')}", file=sys.stderr)
        return 1
    return 0


def _start(path, message: dict, wait_s: float) -> dict:
    """Ask to start; while the answer is that the devices are still opening, ask again until
    `wait_s` has passed (said once, so a script's log shows why it waited)."""
    deadline = time.monotonic() + max(0.0, wait_s)
    answer = request(path, message)
    said = False
    while _opening(answer) and time.monotonic() < deadline:
        if not said:
            print(f"vlp-rig ctl start: the rig is opening its devices; waiting up to {wait_s:g} s (--wait)",
                  file=sys.stderr, flush=True)
            said = True
        time.sleep(POLL_S)
        answer = request(path, message)
    return answer


def _opening(answer: dict) -> bool:
    status = answer.get("status") or {}
    return not answer.get("ok") and status.get("state") == "standby" and status.get("reason") == OPENING


def _print_poses(path, count: int | None, wait_s: float | None) -> int:
    status = request(path, {"cmd": "status"}).get("status") or {}
    if status.get("positioning") is False:      # `vlp-rig track` and older daemons do not say: they may
        line = status.get("positioning_line") or "positioning off ([positioning] enabled = false)"
        print(f"vlp-rig ctl subscribe: no pose will come: {line}, and restart the daemon", file=sys.stderr)
        return 1
    for n, pose in enumerate(subscribe(path, timeout_s=wait_s), start=1):
        try:
            print(json.dumps(pose), flush=True)
        except BrokenPipeError:
            return 0
        if count is not None and n >= count:
            break
    return 0
