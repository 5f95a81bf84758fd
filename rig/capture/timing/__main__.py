"""`python -m rig.capture.timing`: the simulated servo and a replaying camera, opened through
`rig.wiring`, turned three times (saving overlapped with one saver, with two, and not at all)."""

from __future__ import annotations

import argparse
import tempfile

from rig import wiring
from rig.capture import timing
from rig.config import defaults

RUNS = ((True, 1), (True, 2), (False, 1))       # (overlapped, savers)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m rig.capture.timing",
                                     description=timing.__doc__.split("\n\n")[0])
    parser.add_argument("--step", type=float, default=20.0, help="servo step, degrees (default 20: 17 images)")
    parser.add_argument("--settle", type=float, default=0.2, help="settle time after each move, s")
    parser.add_argument("--data", help="folder to write into (default: a temporary folder)")
    args = parser.parse_args(argv)
    sim = wiring.open_camera(defaults())
    camera = timing.ReplayCamera(sim.capture(), sim.info())
    for overlap, workers in RUNS:
        with tempfile.TemporaryDirectory(dir=args.data) as tmp:     # ≈ 64 MB per image
            cfg = defaults().with_overrides({"servo": {"backend": "sim", "settle_s": args.settle},
                                             "capture": {"data_dir": tmp, "min_free_mb": 100.0,
                                                         "save_workers": workers}})
            with wiring.open_servo(cfg) as servo:
                r = timing.measure(wiring.session_runner(cfg, camera, servo), servo, args.step, overlap)
            label = f"overlapped, {workers} saver{'s' if workers > 1 else ''}" if overlap else "sequential"
            print(timing.describe(label, r))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
