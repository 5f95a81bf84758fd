"""`vlp-rig bench`: accuracy and latency on simulated frames with ground truth (rig.bench.suite
runs each mode), the live stream's bench and the real photographs; summaries to stdout, the
progress bar and the run's total time to stderr.
"""

from __future__ import annotations

import json
import sys
import time

from rig.errors import ConfigError
from rig.progress import Progress


def register(sub) -> None:
    b = sub.add_parser("bench", help="accuracy and latency on simulated frames with ground truth",
                       description="Render each scenario (or read --data DIR) and report fix rate, errors, "
                                   "ID accuracy and latency per stage, on one core.")
    b.add_argument("--scenario", action="append",
                   help="scenario name, or track for the live stream (repeatable; default: all)")
    b.add_argument("--quick", action="store_true", help="a few frames of three scenarios (< 1 minute)")
    b.add_argument("--full", action="store_true", help="thesis grid with the thesis's 2° servo step")
    b.add_argument("--points", help="thesis-grid floor points, comma-separated (default: all 12)")
    b.add_argument("--data", help="a simulated folder (room.toml, camera.yaml, truth.jsonl, images)")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--tiff-frames", type=int, default=2, help="frames per scenario timed from a TIFF file")
    b.add_argument("--threads", type=int, default=1, help="OpenCV threads (default 1: one core)")
    b.add_argument("--json", action="store_true", help="print each scenario's summary as a JSON line")
    b.add_argument("--real", nargs="?", const="", metavar="DIR",
                   help="locate every real frame the project knows, found under DIR (default: shared/real "
                        "beside the source checkout), against what is known about it; only those, unless "
                        "--scenario, --quick, --full or --points choose simulated ones too")
    learned = b.add_mutually_exclusive_group()
    learned.add_argument("--model", metavar="M.onnx", help="LED-ID classifier ONNX or builtin:NAME, as for locate")
    learned.add_argument("--yolo", metavar="Y.onnx", help="YOLO detector ONNX or builtin:NAME: the detector path (its boxes name the LEDs)")
    b.add_argument("--id-mode", choices=("vote", "replace"), default="vote",
                   help="with --model: vote with the frequency decoder (default) or replace it")
    b.add_argument("--yolo-centres", choices=("outline", "box"), default="outline",
                   help="with --yolo: the outlines in the boxes (default) or the box centres (the thesis's way)")
    b.add_argument("--compare", action="store_true",
                   help="one row per path on the same frames: ROI + decoder, + CNN vote, CNN replacing the "
                        "decoder, detector + PnP (box centres) and detector + outlines (--model / --yolo name the "
                        "models; default the builtin ones)")
    b.set_defaults(func=run_bench)


def run_bench(args) -> int:
    import cv2

    cv2.setNumThreads(max(1, args.threads))
    if args.compare:
        return _print_compare(args)
    started = time.perf_counter()
    if args.data:
        _print_folder(args)
    elif args.real is None or _simulated_chosen(args):
        _print_scenarios(args)
    if args.real is not None:
        _print_real(args)
    print(f"bench finished in {time.perf_counter() - started:.0f} s "
          f"(cv2 threads {cv2.getNumThreads()}, wall-clock latency; cpu = this thread's CPU time)",
          file=sys.stderr)
    return 0


def _simulated_chosen(args) -> bool:
    """With --real, whether simulated scenarios were asked for as well."""
    return bool(args.scenario or args.quick or args.full or args.points)


def _points(args) -> list[str] | None:
    return args.points.split(",") if args.points else None


def _maker(args):
    from rig.bench import suite

    return suite.locator_maker(args.model, args.id_mode, args.yolo, args.yolo_centres)


def _print_folder(args) -> None:
    from rig.bench import locate, suite

    summary = suite.run_folder(args.data, _maker(args))
    print(locate.to_json_line(summary) if args.json else locate.format_summary(summary))


def _print_scenarios(args) -> None:
    from rig.bench import locate, suite, track

    make_locator = _maker(args)
    names = suite.scenario_names(args.scenario, args.quick)
    built = suite.build_scenarios(names, quick=args.quick, full=args.full, seed=args.seed, points=_points(args))
    bar = Progress(sum(len(s.shots) for s in built), "bench")
    summaries = []
    for summary in suite.run_scenarios(built, make_locator, tiff_frames=args.tiff_frames,
                                       progress=bar.update, on_scenario=lambda name: bar.retitle(f"bench: {name}")):
        summaries.append(summary)
        if not args.json:
            bar.write(locate.format_summary(summary), file=sys.stdout)
            sys.stdout.flush()
    bar.close()
    if suite.TRACK in names:
        with Progress(suite.track_frames(args.quick), "bench: track (rendering)") as bar:
            summaries.append(suite.run_track(quick=args.quick, seed=args.seed, progress=bar.update))
    if suite.SURVEY_WALK in names:
        from rig.bench import survey_walk
        summaries.append(survey_walk.run(args.seed, args.quick))
        if not args.json:
            print(survey_walk.format_summary(summaries[-1]), flush=True)
    if args.json:
        for s in summaries:
            print(locate.to_json_line(s))
    elif summaries and summaries[-1]["scenario"] == suite.TRACK:
        print(track.format_summary(summaries[-1]), flush=True)


def _print_compare(args) -> int:
    from rig.bench import locate, suite

    if args.data:
        raise ConfigError("--compare renders scenarios; it does not take --data")
    started = time.perf_counter()
    bars: list[Progress] = []

    def count_frames(built) -> None:
        bars.append(Progress(sum(len(s.shots) for s in built), "bench --compare"))

    for summaries in suite.run_compare(args.scenario, model=args.model, yolo=args.yolo, quick=args.quick,
                                       full=args.full, seed=args.seed, points=_points(args),
                                       tiff_frames=args.tiff_frames, progress=lambda: bars[0].update(),
                                       on_scenarios=count_frames):
        if args.json:
            for summary in summaries:
                print(locate.to_json_line(summary), flush=True)
        else:
            bars[0].write(locate.compare_table(summaries) + "\n", file=sys.stdout)
    for bar in bars:
        bar.close()
    print(f"bench --compare finished in {time.perf_counter() - started:.0f} s", file=sys.stderr)
    return 0


def _print_real(args) -> None:
    from rig.bench import real, suite

    results = suite.run_real(args.real)
    if args.json:
        for doc in real.to_json(results):
            print(json.dumps(doc))
    else:
        print(real.format_real(results))

