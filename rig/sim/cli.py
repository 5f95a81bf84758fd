"""`vlp-rig simulate`: render a dataset of rig captures with ground truth.

`--scenario NAME` writes a bench scenario's own frames as its camera delivers them. With
`--count N` it renders that scenario's room, camera, appearance and delivery at N random poses
over the room instead (a margin beyond the LEDs' footprint, so luminaires are cut by the border
too): 8-bit PNG as the scenario hands them to the locator, plus truth.jsonl, room.toml and
camera.yaml. This is how the detector's training data is made. `--cut` keeps only poses where some
luminaire is cut by the border, as the bench's border scenario picks them (border-heavy data; the
frames are named VLP_<scenario>-cut_<n>).
"""

from __future__ import annotations

import logging
import sys
import time

from rig import config as rigconfig
from rig.errors import ConfigError
from rig.progress import Progress, progress
from rig.text import count, size
from rig.model.points import SERVO_SPAN_DEG, THESIS_POINTS

log = logging.getLogger("rig.sim")


def register(sub) -> None:
    p = sub.add_parser("simulate", help="render simulated captures with ground truth",
                       description="Render frames as the rig's camera would record them, named "
                                   "VLP_<Point>_<Iteration>.tiff, with room.toml, camera.yaml and truth.jsonl.")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--config", help="rig.toml (room, camera, sensor timing); default: embedded")
    p.add_argument("--room", help="room TOML (overrides the config)")
    p.add_argument("--camera", help="camera YAML (overrides the config)")
    p.add_argument("--points", help="comma-separated floor points of the thesis grid (default: all 12)")
    p.add_argument("--step", type=float, default=80.0, help="servo step between frames, degrees (default 80)")
    p.add_argument("--height", type=float, default=0.256, help="camera height above the floor, m")
    p.add_argument("--tilt", type=float, nargs=2, default=(0.0, 0.0), metavar=("X_DEG", "Y_DEG"),
                   help="tilt of the rig about room X and Y")
    p.add_argument("--poses", help="JSON-lines file of poses instead of the grid")
    p.add_argument("--row-time-us", type=float, help="override the camera's row time")
    p.add_argument("--exposure-us", type=float, help="override the camera's exposure")
    p.add_argument("--level", type=float, default=0.8, help="LED peak level, fraction of full scale")
    p.add_argument("--format", choices=("tiff", "png", "jpg"), default="tiff")
    p.add_argument("--no-dng", action="store_true", help="do not keep the raw DNG")
    p.add_argument("--binning", type=int, default=1, help="render the camera file's size / N (quick runs; default 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--limit", type=int, help="render at most this many frames")
    p.add_argument("--scenario", help="write a bench scenario's frames as its camera delivers them "
                                      "(e.g. thesis-ring, centred-crop, phone-bare-leds, mirrored-survey) "
                                      "instead of the grid; room.toml/camera.yaml are what the locator is given")
    p.add_argument("--quick", action="store_true", help="with --scenario: its few-frame version")
    p.add_argument("--count", type=int, help="with --scenario: N random poses over the room instead of the "
                                             "scenario's own, written 8-bit (PNG) as delivered (training data)")
    p.add_argument("--cut", action="store_true",
                   help="with --count: only poses where some luminaire is cut by the border (34-85 %% of it "
                        "inside the frame, as in the border scenario) and 3 more are at least a third inside")
    p.add_argument("--margin", type=float, default=0.3,
                   help="with --count: poses up to this far beyond the LEDs' footprint, m (default 0.3)")
    p.set_defaults(func=run)


def _points(spec: str | None) -> list[str] | None:
    """--points: floor points of the thesis grid, comma-separated; ConfigError naming a wrong one."""
    if not spec:
        return None
    points = [p.strip() for p in spec.split(",") if p.strip()]
    unknown = [p for p in points if p not in THESIS_POINTS]
    if unknown or not points:
        raise ConfigError(f"--points {spec}: {', '.join(unknown) or 'no point'} not in the thesis grid "
                          f"({', '.join(THESIS_POINTS)}); give other positions with --poses FILE")
    return points


def _state_disk_use(args, camera, frames: int) -> None:
    """Say how much the frames take before rendering them; refuse when the disk cannot hold them."""
    from rig import costs

    pixels = camera.width * camera.height
    per_pixel = {"tiff": costs.TIFF_BYTES_PER_PIXEL, "png": costs.TIFF_BYTES_PER_PIXEL, "jpg": 0.75}[args.format]
    per_pixel += 0 if args.no_dng else costs.DNG_BYTES_PER_PIXEL          # png/jpg: at most
    need = frames * round(pixels * per_pixel)
    free = costs.free_disk(args.out)
    print(f"rendering {count(frames, 'frame')} ({camera.width}x{camera.height}): up to {size(need)} in {args.out} "
          f"({size(free)} free)", file=sys.stderr)
    if need > free:
        raise ConfigError(f"--out {args.out}: {size(need)} needed, {size(free)} free; use --binning, --no-dng, "
                          "--limit or another disk")


def run(args) -> int:
    from rig.sim.dataset import DatasetWriter
    from rig.sim.render import SceneOptions, Simulator
    from rig.sim.shots import grid_shots, shots_from_file

    if args.scenario:
        return _run_random_poses(args) if args.count is not None else _run_scenario(args)
    cfg = rigconfig.load(args.config)
    room, camera = rigconfig.resolve_room_and_camera(cfg, args.room, args.camera)
    if not 1 <= args.binning <= 8:
        raise ConfigError(f"--binning {args.binning}: expected 1 to 8")
    if args.binning > 1:
        camera = camera.scaled_to(round(camera.width / args.binning), round(camera.height / args.binning))
    camera = camera.with_timing(args.row_time_us, args.exposure_us)
    if args.poses:
        shots = shots_from_file(args.poses)
    else:
        points = _points(args.points)
        if not 0 < args.step <= SERVO_SPAN_DEG:
            raise ConfigError(f"--step {args.step:g}: expected degrees between a turn's images, more than 0 "
                              f"and at most {SERVO_SPAN_DEG:g}")
        shots = grid_shots(args.step, points, args.height, *args.tilt)
    if args.limit:
        shots = shots[: args.limit]
    _state_disk_use(args, camera, len(shots))
    sim = Simulator(room, camera, scene=SceneOptions(peak_level=args.level))
    writer = DatasetWriter(args.out, sim, write_dng=not args.no_dng, image_format=args.format)
    started = time.perf_counter()
    render_s = 0.0
    for n, shot in enumerate(progress(shots, "simulate")):
        t = time.perf_counter()
        frame = sim.render(shot.pose, seed=args.seed * 1_000_003 + n)
        render_s += time.perf_counter() - t
        path = writer.write(shot, frame)
        log.info("%s: %d LEDs visible", path.name, len(frame.leds))
    total = time.perf_counter() - started
    print(f"wrote {count(len(shots), 'frame')} ({camera.width}x{camera.height}) to {args.out} in {total:.1f} s "
          f"(render {render_s / max(len(shots), 1):.2f} s per frame)")
    return 0


def _run_scenario(args) -> int:
    from rig.sim import scenarios
    from rig.sim.dataset import write_scenario

    try:
        scenario = scenarios.build(args.scenario, quick=args.quick, seed=args.seed)
    except ValueError as exc:
        print(f"vlp-rig simulate: --scenario: {exc}", file=sys.stderr)
        return 2
    started = time.perf_counter()
    frames = min(len(scenario.shots), args.limit or len(scenario.shots))
    with Progress(frames, f"simulate {scenario.name}") as bar:
        count = write_scenario(scenario, args.out, args.limit, progress=bar.update)
    print(f"wrote {count} frames of scenario {scenario.name} ({scenario.description}) to {args.out} "
          f"in {time.perf_counter() - started:.1f} s")
    return 0


def _run_random_poses(args) -> int:
    """A scenario's frames at random poses, written 8-bit as delivered, with their truth."""
    import numpy as np

    from rig.errors import ConfigError
    from rig.sim import scenarios as sc
    from rig.sim.dataset import write_delivered

    if args.scenario not in sc.NAMES:
        raise ConfigError(f"--scenario {args.scenario}: unknown; known: {', '.join(sc.NAMES)}")
    if args.count < 1:
        raise ConfigError("--count must be at least 1")
    scenario = sc.build(args.scenario, seed=args.seed)
    rng = np.random.default_rng(args.seed)
    poses = {"height_range": (args.height - 0.015, args.height + 0.015), "tilt_deg": 2.0}
    if args.cut:
        scenario.shots = sc.cut_shots(scenario.room, scenario.camera, rng, args.count,
                                      *sc.footprint(scenario.room, args.margin), point=f"{args.scenario}-cut",
                                      **poses)
    else:
        scenario.shots = sc.random_shots(rng, args.count, *sc.footprint(scenario.room, args.margin),
                                         point=args.scenario, **poses)
    started = time.perf_counter()
    with Progress(args.count, f"simulate {args.scenario}") as bar:
        out = write_delivered(scenario, args.out, args.format if args.format != "tiff" else "png",
                              progress=bar.update)
    print(f"wrote {args.count} {args.scenario} frames to {out} in {time.perf_counter() - started:.1f} s")
    return 0
