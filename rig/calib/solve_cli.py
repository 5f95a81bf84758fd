"""`vlp-rig survey solve`: commissioning a room without a tape, from frames taken anywhere under it.

    vlp-rig survey solve CAPTURES... --camera-height 0.256 --ceiling-height 2.71 --like rough.toml \
        --out room.toml [--origin LED13 --x-axis LED7] [--camera camera.yaml] [--map ceiling.png]

Each capture is located with the rough room file (IDs and frequencies; positions only a first
guess); the named centres go to the self-survey (rig.calib.selfsurvey), and the room file it
writes holds each luminaire's position and sigma, the frame's definition and the captures. The
per-frame residuals and the frames dropped (with reasons) are printed; a refusal is one line
(exit 2) and nothing is written.
"""

from __future__ import annotations

import json
from pathlib import Path

from rig import config as rigconfig
from rig.devices.display.base import SurveyView
from rig.errors import ConfigError


def register(action) -> None:
    p = action.add_parser("solve", help="survey the luminaires from frames taken anywhere (no tape)",
                          description="Find every luminaire's position, and every frame's pose, from frames "
                                      "taken wherever the rig stood: a robust bundle adjustment. The camera "
                                      "height fixes the floor; one measured luminaire height fixes the scale.")
    p.add_argument("captures", nargs="+", metavar="CAPTURE",
                   help="frames (DNG, TIFF, PNG, JPEG), session or capture folders")
    p.add_argument("--like", required=True, metavar="ROUGH.toml",
                   help="room file naming the luminaires (IDs, frequencies, diameters); positions a rough guess")
    p.add_argument("--out", required=True, metavar="ROOM.toml", help="room file to write")
    p.add_argument("--camera-height", type=float, required=True, metavar="M",
                   help="the rig's camera (optical centre) above the floor, m")
    p.add_argument("--camera-height-sigma-mm", type=float, default=2.0,
                   help="how well the camera height holds from frame to frame (floor unevenness), mm")
    p.add_argument("--ceiling-height", type=float, metavar="M",
                   help="the luminaires' height above the floor (their mean; one laser-meter reading): the scale")
    p.add_argument("--led-height", action="append", default=[], metavar="ID=M",
                   help="one luminaire's measured height above the floor (repeatable): the scale")
    p.add_argument("--height-sigma-mm", type=float, default=2.0, help="how well those heights were measured, mm")
    p.add_argument("--origin", metavar="ID", help="put this luminaire at x = y = 0 (with --x-axis)")
    p.add_argument("--x-axis", metavar="ID", help="the +x axis points from --origin toward this luminaire")
    p.add_argument("--points", help="frames named VLP_<Point>_<Iteration> are at these known floor points: "
                                    "'thesis' or a JSON file {point: [x, y, z]} (they can fix the scale and frame)")
    p.add_argument("--tilt-sigma-deg", type=float, default=1.0, help="how level the mount stands, degrees")
    p.add_argument("--camera", help="camera file (default: the config's, the camera.yaml beside the captures, or embedded)")
    p.add_argument("--config", help="rig.toml")
    p.add_argument("--map", metavar="PNG", help="draw the ceiling map (needs matplotlib)")
    p.add_argument("--previous", metavar="ROOM.toml", help="with --map: show how far each luminaire moved from this room file")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.set_defaults(func=run_solve)


def run_solve(args) -> int:
    from rig.calib.selfsurvey import solve_self_survey, surveyed_room
    from rig.calib.walk_frames import capture_files, captures_folder, walk_frames
    from rig.model.room import Room
    from rig.progress import Progress
    from rig.storage import atomic_write

    options = _options(args)
    rough = Room.load(args.like)
    previous = Room.load(args.previous) if args.previous else None
    if args.map:
        from rig.calib.survey_map import require_matplotlib
        require_matplotlib()                       # before minutes of locating
    images, skipped = capture_files(args.captures)
    cfg = rigconfig.load(args.config)
    camera = rigconfig.resolve_room_and_camera(cfg, camera_path=args.camera, beside=captures_folder(images))[1]
    points = _points(args.points) if args.points else None
    with Progress(len(images), "survey solve: locating") as bar:
        frames, unread = walk_frames(images, rough, camera, points, args.camera_height, progress=bar.update)
    result = solve_self_survey(rough, camera, frames, options)
    room = surveyed_room(result, rough, [str(p) for p in images], args.camera_height)
    atomic_write(Path(args.out), room.dumps().encode())
    if args.map:
        from rig.calib.survey_map import draw_ceiling_map
        draw_ceiling_map(result, args.map, previous=previous)
    skipped += unread
    if args.json:
        print(json.dumps(_json(result, skipped, args)))
    else:
        _print(result, skipped, args)
    return 0


def _options(args):
    from rig.calib.selfsurvey import HeightReference, SolveOptions

    if not 0 < args.camera_height < 10:
        raise ConfigError(f"--camera-height {args.camera_height:g}: expected the camera's height above the floor "
                          "in metres (0-10)")
    sigma = args.height_sigma_mm / 1000
    heights = [HeightReference(args.ceiling_height, None, sigma)] if args.ceiling_height is not None else []
    for spec in args.led_height:
        led_id, sep, value = spec.partition("=")
        try:
            heights.append(HeightReference(float(value), led_id, sigma))
        except ValueError:
            raise ConfigError(f"--led-height {spec}: expected ID=METRES, e.g. LED7=2.71") from None
        if not sep or not led_id:
            raise ConfigError(f"--led-height {spec}: expected ID=METRES, e.g. LED7=2.71")
    for h in heights:
        if not args.camera_height < h.height_m < 100:
            raise ConfigError(f"height {h.height_m:g} m: the luminaires must hang above the camera "
                              f"({args.camera_height:g} m)")
    if args.height_sigma_mm <= 0 or args.camera_height_sigma_mm <= 0 or args.tilt_sigma_deg <= 0:
        raise ConfigError("--height-sigma-mm, --camera-height-sigma-mm and --tilt-sigma-deg must be above 0")
    return SolveOptions(args.camera_height, args.camera_height_sigma_mm / 1000, args.tilt_sigma_deg, tuple(heights),
                        args.origin, args.x_axis)


def _points(spec: str) -> dict:
    from rig.model.points import load_points

    return load_points(spec)


def _json(result, skipped, args) -> dict:
    return {"out": args.out, "frame": result.frame_definition, "scale": result.scale,
            "rms_px": round(result.rms_px, 4),
            "leds": [{"id": led.id, "position_m": [round(float(v), 5) for v in led.position_m],
                      "sigma_m": [round(float(v), 5) for v in led.sigma_m], "frames": led.frames}
                     for led in result.leds],
            "frames": [{"name": f.name, "used": f.used, **({"rms_px": round(f.rms_px, 3),
                        "position_m": [round(float(v), 4) for v in f.position_m], "heading_deg": round(f.heading_deg, 2),
                        "leds": f.leds, "outliers": f.outliers} if f.used else {"reason": f.reason})}
                       for f in result.frames],
            "outliers": [{"frame": o.frame, "led": o.led_id, "error_px": round(o.error_px, 2)} for o in result.outliers],
            "skipped": [{"name": s.name, "reason": s.reason} for s in skipped]}


def _print(result, skipped, args) -> None:
    used = result.used_frames
    print(f"{len(used)} of {len(result.frames) + len(skipped)} frames used, reprojection RMS {result.rms_px:.2f} px, "
          f"{len(result.outliers)} sighting(s) left out")
    print(f"frame: {result.frame_definition}")
    print(f"scale: {result.scale}")
    print(f"  {'LED':<8}{'frames':>7}  {'position (m)':<26}{'± (mm) x y z':<20}")
    for led in result.leds:
        pos = " ".join(f"{v:7.4f}" for v in led.position_m)
        sig = " ".join(f"{1000 * v:5.1f}" for v in led.sigma_m)
        print(f"  {led.id:<8}{led.frames:>7}  {pos:<26}{sig:<20}")
    print("  frame                     rms (px)  position (m)          heading  luminaires")
    for f in used:
        x, y, z = f.position_m
        left = f"  (left out: {', '.join(f.outliers)})" if f.outliers else ""
        print(f"  {f.name:<26}{f.rms_px:8.2f}  {x:6.3f} {y:6.3f} {z:6.3f}  {f.heading_deg:7.1f}°  "
              f"{', '.join(f.leds)}{left}")
    for f in result.dropped_frames:
        print(f"  dropped {f.name}: {f.reason}")
    for s in skipped:
        print(f"  skipped {s.name}: {s.reason}")
    for o in result.outliers:
        print(f"  outlier: {o.frame} {o.led_id} off by {o.error_px:.1f} px (a wrong ID?)")
    print(f"wrote {args.out}" + (f" and {args.map}" if args.map else ""))


def register_walk(action, open_display) -> None:
    """`open_display(cfg, backend)`: the touchscreen for --display, started (the commands' layer opens devices)."""
    p = action.add_parser("walk", help="while walking: which luminaires are pinned yet, where to go next",
                          description="Survey the frames so far after each new one (in the order given; with "
                                      "--watch, also each new frame that appears in the folders) and say which "
                                      "luminaires are pinned to ±1 cm, which to take frames of next, and where "
                                      "to stand for it (floor position and heading, room frame).")
    p.add_argument("captures", nargs="+", metavar="CAPTURE", help="frames or folders, in the order taken")
    p.add_argument("--like", required=True, metavar="ROUGH.toml", help="room file naming the luminaires")
    p.add_argument("--camera-height", type=float, required=True, metavar="M")
    p.add_argument("--camera-height-sigma-mm", type=float, default=2.0)
    p.add_argument("--ceiling-height", type=float, metavar="M")
    p.add_argument("--led-height", action="append", default=[], metavar="ID=M")
    p.add_argument("--height-sigma-mm", type=float, default=2.0)
    p.add_argument("--tilt-sigma-deg", type=float, default=1.0)
    p.add_argument("--pinned-mm", type=float, default=10.0, help="a luminaire known to this (1 σ) is pinned, mm")
    p.add_argument("--watch", action="store_true", help="keep going: survey each new frame as it appears (Ctrl-C ends)")
    p.add_argument("--display", choices=("sim", "nextion"),
                   help="also show the guidance on the touchscreen's survey page ([display] port of the config)")
    p.add_argument("--camera", help="camera file")
    p.add_argument("--config", help="rig.toml")
    p.set_defaults(func=run_walk, origin=None, x_axis=None, open_display=open_display)


WATCH_POLL_S = 1.0     # how often --watch looks for new frames


def run_walk(args) -> int:
    import sys
    import time

    from rig.devices.display.base import ScreenView

    from rig.calib.selfsurvey import walk_progress
    from rig.calib.walk_frames import capture_files, captures_folder, walk_frames
    from rig.model.room import Room

    options = _options(args)
    rough = Room.load(args.like)
    images, _ = capture_files(args.captures)
    cfg = rigconfig.load(args.config)
    camera = rigconfig.resolve_room_and_camera(cfg, camera_path=args.camera, beside=captures_folder(images))[1]
    display = args.open_display(cfg, args.display) if args.display else None
    frames, done = [], set()
    try:
        while True:
            for path in (p for p in images if p not in done):
                done.add(path)
                new, skipped = walk_frames([path], rough, camera, None, args.camera_height)
                frames += new
                progress = walk_progress(rough, camera, frames, options, args.pinned_mm / 1000)
                print(_walk_line(path.name, progress, skipped), flush=True)
                if display is not None:
                    display.show(ScreenView(survey=survey_view(path.name, progress, skipped, len(rough.leds),
                                                               args.pinned_mm)))
            if not args.watch:
                if display is not None and not display.flush():
                    print("survey walk: the touchscreen did not take the survey page", file=sys.stderr)
                return 0
            time.sleep(WATCH_POLL_S)             # a person walks: a second between looks is plenty
            images = capture_files(args.captures)[0]
    finally:
        if display is not None:
            display.close()


def survey_view(name: str, progress, skipped, total: int, pinned_mm: float = 10.0) -> SurveyView:
    """The touchscreen's survey page for the walk so far (`total` luminaires in the room)."""
    pinned = f"{len(progress.pinned)}/{total} pinned ±{pinned_mm / 10:g} cm"
    go = progress.spot.describe() if progress.spot else "all pinned: run survey solve"
    if progress.why:
        loose = f"not solved yet: {progress.why}"
    else:
        loose = "loose: " + ", ".join(f"{i} ±{100 * s:.1f} cm" for i, s in progress.loose) if progress.loose else ""
    frame = f"{name}: skipped ({skipped[0].reason})" if skipped else f"{name}: {progress.frames} frame(s)"
    return SurveyView(pinned, go, loose, frame)


def _walk_line(name: str, progress, skipped) -> str:
    if skipped:
        return f"{name}: skipped ({skipped[0].reason})"
    head = f"{name}: {progress.frames} frame(s)"
    go = f"; {progress.spot.describe()}" if progress.spot else ""
    if progress.why:
        return f"{head}: not solved yet: {progress.why}; next: frames that see {progress.next_led}{go}"
    loose = ", ".join(f"{i} ±{100 * s:.1f} cm" for i, s in progress.loose)
    pinned = f"{len(progress.pinned)} of {len(progress.pinned) + len(progress.loose)} pinned"
    if not progress.loose:
        return f"{head}: all {len(progress.pinned)} luminaires pinned; run `survey solve` on these frames"
    return f"{head}: {pinned}; loose: {loose}; next: frames of {progress.next_led}{go}"
