"""`vlp-rig calibrate camera|rowtime` and `vlp-rig survey check`: calibrating a rig for a room.

calibrate camera   checkerboard photographs (or views taken by the rig's camera) -> camera file
calibrate rowtime  a photograph of one LED of known frequency -> row time (and exposure)
survey check       captures at known floor points -> where each LED really is; a corrected room
survey solve       frames taken anywhere -> every LED's position (rig.calib.solve_cli)
"""

from __future__ import annotations

import json
import logging
import re
import sys
from pathlib import Path

import numpy as np

from rig import config as rigconfig
from rig.errors import ConfigError, ImageError

log = logging.getLogger("rig.calib")

CAPTURE_NAME = re.compile(r"^VLP_(?P<point>.+)_(?P<iteration>\d+)$")


def register(sub) -> None:
    cal = sub.add_parser("calibrate", help="calibrate the camera (intrinsics, row time)",
                         description="Calibrate the camera: intrinsics and distortion from checkerboard "
                                     "photographs, or the sensor's row time from one blinking LED.")
    what = cal.add_subparsers(dest="what", metavar="WHAT", required=True)
    _register_camera(what)
    _register_rowtime(what)
    _register_survey(sub)


def _register_camera(what) -> None:
    cam = what.add_parser("camera", help="intrinsics and distortion from checkerboard photographs",
                          description="Find the checkerboard's inner corners in each image, calibrate, drop "
                                      "views that disagree with the rest, and write the camera file.")
    cam.add_argument("images", nargs="*", metavar="IMAGE", help="checkerboard photographs (DNG, TIFF, PNG, JPEG)")
    cam.add_argument("--board", required=True, help="inner corners COLSxROWS, e.g. 9x6")
    cam.add_argument("--square-mm", type=float, required=True, help="side of one square, mm")
    cam.add_argument("--out", required=True, help="camera file to write (its row time and exposure are kept)")
    cam.add_argument("--from-rig", type=int, metavar="N", help="take N views with the rig's camera instead")
    cam.add_argument("--config", help="rig.toml naming the camera backend (with --from-rig)")
    cam.add_argument("--sim", action="store_true",
                     help="with --from-rig: the simulated camera, shown the simulated board ([sim] board, board_square_mm)")
    cam.add_argument("--save-views", metavar="DIR", help="with --from-rig: where the views go (default: OUT's name + _views)")
    cam.add_argument("--no-prompt", action="store_true", help="with --from-rig: do not wait for Enter between views")
    cam.add_argument("--fix-k3", action="store_true", help="fit k1, k2, p1, p2 only (few or central views)")
    cam.add_argument("--json", action="store_true", help="print the result as one JSON object")
    cam.set_defaults(func=run_camera)


def _register_rowtime(what) -> None:
    row = what.add_parser("rowtime", help="row time (and exposure) from a photograph of one LED",
                          description="Fit the rolling-shutter stripe model to the rows of one LED blinking "
                                      "at a known frequency; the others must be off. A DNG is measured on its "
                                      "raw green samples (best); other formats after demosaicing.")
    row.add_argument("image", metavar="IMAGE")
    row.add_argument("--led-frequency", type=float, required=True, help="the LED's blink frequency, Hz")
    row.add_argument("--duty", type=float, help="the LED's on fraction, if known (default: fitted)")
    row.add_argument("--camera", help="camera file to start from (default: the config's / the embedded one)")
    row.add_argument("--config", help="rig.toml")
    row.add_argument("--out", help="camera file to write with the measured timing")
    row.add_argument("--force", action="store_true",
                     help="write the row time even when it differs from the camera file's by more than 5 %%")
    row.add_argument("--json", action="store_true")
    row.set_defaults(func=run_rowtime)


def _register_survey(sub) -> None:
    survey = sub.add_parser("survey", help="check the room file's LED positions, or survey them from a walk",
                            description="Check where the LEDs of a room file really are, or find them from "
                                        "frames taken anywhere under the ceiling (survey solve).")
    action = survey.add_subparsers(dest="action", metavar="ACTION", required=True)
    chk = action.add_parser("check", help="estimate each LED's position from captures at known points",
                            description="Bundle-adjust the LED positions to captures at known floor points "
                                        "and report where the room file disagrees. Exit status 1 when some "
                                        "LED disagrees, 0 when none does.")
    chk.add_argument("room", metavar="ROOM", help="room file to check")
    chk.add_argument("captures", nargs="+", metavar="CAPTURE", help="VLP_<Point>_<Iteration> images, or folders")
    source = chk.add_mutually_exclusive_group()
    source.add_argument("--truth", help="truth.jsonl giving each capture's pose (simulated data)")
    source.add_argument("--points", default="thesis",
                        help="floor points: 'thesis' (the thesis grid) or a JSON file {point: [x, y, z]}")
    chk.add_argument("--height", type=float, default=0.256, help="camera above the floor point, m (default 0.256)")
    chk.add_argument("--poses", choices=("free", "fixed"), default="free",
                     help="free: each capture's rotation is fitted (default); fixed: the truth poses are used")
    chk.add_argument("--position-sigma-mm", type=float, default=3.0,
                     help="how well each capture's position is known, mm (0: exactly)")
    chk.add_argument("--centres", choices=("vision", "truth"), default="vision",
                     help="LED centres from the positioning pipeline (default) or the truth file")
    chk.add_argument("--camera", help="camera file (default: the config's / the embedded one)")
    chk.add_argument("--config", help="rig.toml")
    chk.add_argument("--flag-cm", type=float, default=1.0, help="report LEDs further off than this, cm")
    chk.add_argument("--write-room", metavar="OUT", help="write the room file with the flagged LEDs moved")
    chk.add_argument("--replace-all", action="store_true", help="with --write-room: move every LED estimated")
    chk.add_argument("--json", action="store_true")
    chk.set_defaults(func=run_survey)
    from rig.calib import solve_cli
    solve_cli.register(action)
    solve_cli.register_walk(action, _walk_display)


def _walk_display(cfg, backend: str):
    """The touchscreen `survey walk --display` shows its guidance on, started."""
    from rig.wiring import open_display

    display = open_display(cfg.with_overrides({"display": {"backend": backend}}))
    display.start(lambda command: None)          # the survey page has no buttons
    return display


def _camera(args, beside: Path | None = None):
    cfg = rigconfig.load(getattr(args, "config", None))
    return rigconfig.resolve_room_and_camera(cfg, camera_path=getattr(args, "camera", None), beside=beside)[1]


def _captures_folder(images: list[Path]) -> Path | None:
    from rig.calib.walk_frames import captures_folder

    return captures_folder(images)


def _write(path: str | Path, text: str) -> None:
    from rig.storage import atomic_write

    atomic_write(Path(path), text.encode())


# --- calibrate camera ---------------------------------------------------------------------------

def run_camera(args) -> int:
    from rig.model.board import Checkerboard
    from rig.calib.images import load_grey
    from rig.calib.intrinsics import calibrate, carry_timing, find_views
    from rig.model.camera import CameraModel
    from rig.progress import Progress

    board = Checkerboard.parse(args.board, args.square_mm)
    if args.from_rig:
        views = _views_from_rig(args, board)
    else:
        if not args.images:
            raise ConfigError("give checkerboard images, or --from-rig N")
        images = [(Path(p).name, lambda p=p: load_grey(p)) for p in args.images]
        with Progress(len(images), f"calibrate: looking for the {args.board} board", "image") as bar:
            views = find_views(images, board, on_view=lambda view: bar.update())
    result = calibrate(views, board, fix_k3=args.fix_k3)
    out = Path(args.out)
    previous = CameraModel.load(out) if out.exists() else None
    camera = carry_timing(result.camera, previous)
    _write(out, camera.dumps())
    if args.json:
        print(json.dumps(_camera_json(result, camera, str(out))))
    else:
        _print_camera(result, camera, out, previous)
    return 0


def _views_from_rig(args, board):
    """Views taken with the rig's camera, each saved and reported as it comes: until N show the
    board, 3N tries, or the end of input (Ctrl-D at the prompt). A board never found at the size
    given but found at one less each way (squares counted instead of inner corners) stops it early."""
    from rig.calib.images import grey_from_raw
    from rig.calib.intrinsics import View, detect_corners
    from rig.progress import Progress
    from rig.wiring import open_camera

    cfg = rigconfig.load(args.config)
    if args.sim:
        cfg = cfg.with_overrides({"camera": {"backend": "sim"}, "sim": {"scene": "checkerboard"}})
    save_to = _views_folder(args)
    views, tries, limit = [], 0, 3 * args.from_rig
    # a line per view says how far it has got; a bar only where nobody is prompted to press Enter
    with open_camera(cfg) as camera, Progress(args.from_rig, "calibrate: views", "view", plain=False,
                                              tty=None if args.no_prompt else False) as bar:
        while len(views) < args.from_rig and tries < limit:
            if not args.no_prompt:
                print(f"view {len(views) + 1}/{args.from_rig}: place the board, then press Enter "
                      "(Ctrl-D: calibrate with the views so far)", file=sys.stderr)
                if not sys.stdin.readline():
                    print("end of input: no more views", file=sys.stderr)
                    break
            tries += 1
            grey = grey_from_raw(camera.capture())
            name = f"view_{tries:03d}"
            _save_view(save_to / f"{name}.png", grey)
            corners = detect_corners(grey, board)
            if corners is not None:
                views.append(View(name, corners, (grey.shape[1], grey.shape[0])))
                bar.update()
            size = f"{board.cols}x{board.rows}"
            bar.write(f"{name}: {'board found' if corners is not None else f'no board of {size} inner corners found'} "
                      f"({len(views)} of {args.from_rig} views)", file=sys.stderr)
            if not views and tries == 3:
                _refuse_wrong_board_size(args, board, grey)
    print(f"{tries} view(s) saved in {save_to}", file=sys.stderr)
    if not views:
        raise ImageError(f"the rig's camera saw no checkerboard ({board}) in {tries} view(s); they are in {save_to}")
    return views


def _views_folder(args) -> Path:
    out = Path(args.save_views) if args.save_views else Path(args.out).with_name(Path(args.out).stem + "_views")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"{out}: cannot create the folder for the views: {exc.strerror or exc}") from None
    return out


def _save_view(path: Path, grey) -> None:
    import cv2

    from rig.storage import atomic_write

    scale = 65535.0 / max(float(grey.max()), 1.0)
    ok, data = cv2.imencode(".png", np.clip(grey * scale, 0, 65535).astype(np.uint16))
    if ok:
        atomic_write(path, data.tobytes())


def _refuse_wrong_board_size(args, board, grey) -> None:
    """A slip in --board (squares counted, sides swapped): the board shows at that size."""
    from rig.calib.intrinsics import detect_corners, likely_slips

    slip = next((s for s in likely_slips(board) if detect_corners(grey, s) is not None), None)
    if slip is not None:
        raise ConfigError(f"--board {args.board}: no board of {board.cols}x{board.rows} inner corners in 3 views, "
                          f"but one of {slip.cols}x{slip.rows}: --board counts inner corners (squares less "
                          f"one each way), COLSxROWS; give --board {slip.cols}x{slip.rows}")


def _camera_json(result, camera, out: str) -> dict:
    return {"out": out, "image_size": [camera.width, camera.height], "rms_px": round(result.rms_px, 4),
            "fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy,
            "std_px": {k: round(v, 4) for k, v in result.std.items()},
            "distortion": [float(v) for v in camera.distortion],
            "row_time_us": camera.row_time_us, "exposure_us": camera.exposure_us,
            "views": [{"image": v.name, "used": v.used, "rms_px": None if v.rms_px is None else round(v.rms_px, 4),
                       "reason": v.reason} for v in result.views]}


def _print_camera(result, camera, out: Path, previous) -> None:
    for v in result.views:
        err = "-" if v.rms_px is None else f"{v.rms_px:.3f} px"
        print(f"  {v.name:<32} {err:>10}  {'used' if v.used else 'dropped: ' + v.reason}")
    std = result.std
    print(f"{len(result.used)} of {len(result.views)} views used, reprojection RMS {result.rms_px:.3f} px")
    print(f"fx {camera.fx:.2f} ± {std['fx']:.2f}  fy {camera.fy:.2f} ± {std['fy']:.2f}  "
          f"cx {camera.cx:.2f} ± {std['cx']:.2f}  cy {camera.cy:.2f} ± {std['cy']:.2f}  ({camera.width}x{camera.height})")
    print("distortion " + " ".join(f"{v:.5f}" for v in camera.distortion))
    kept = " (row time and exposure kept from the previous file)" if camera.row_time_us and previous else ""
    print(f"wrote {out}{kept}")


# --- calibrate rowtime --------------------------------------------------------------------------

ROW_TIME_CHANGE_LIMIT = 0.05      # a larger change from the camera file needs --force to be written


def run_rowtime(args) -> int:
    from rig.calib.rowtime import measure_row_time
    from rig.vision.frames import load_file

    path = Path(args.image)
    if args.duty is not None and not 0 < args.duty < 1:
        raise ConfigError(f"--duty {args.duty}: expected a fraction in (0, 1)")
    if not args.led_frequency > 0:
        raise ConfigError(f"--led-frequency {args.led_frequency:g}: expected a frequency in Hz above 0")
    base = _camera(args)
    view = load_file(path)            # a DNG stays a mosaic: measured on its raw green samples
    expected = _expected_row_time(base, view.height)
    try:
        fit = measure_row_time(view, args.led_frequency, args.duty, expected)
    except ImageError as exc:
        raise ImageError(f"{path}: {exc}") from exc
    change = None if expected is None else fit.row_time_us / expected - 1
    refused = args.out and change is not None and abs(change) > ROW_TIME_CHANGE_LIMIT and not args.force
    written = None
    if args.out and not refused:
        camera = _with_measured_timing(base, fit, (view.width, view.height))
        _write(args.out, camera.dumps())
        written = camera
    if args.json:
        doc = {"image": path.name, **fit.to_json(), "camera_file_row_time_us": expected,
               "change_from_camera_file": None if change is None else round(change, 6), "refused": bool(refused)}
        if written is not None:
            doc.update(out=args.out, camera_row_time_us=written.row_time_us, camera_exposure_us=written.exposure_us)
        print(json.dumps(doc))
    else:
        _print_rowtime(path, fit, written, args.out)
        if change is not None and abs(change) > ROW_TIME_CHANGE_LIMIT:
            print(f"this is {100 * change:+.1f} % from the camera file's {expected:.4f} µs: is the LED at "
                  f"{args.led_frequency:g} Hz the only one lit?", file=sys.stderr if args.json else sys.stdout)
    if refused:
        print(f"vlp-rig calibrate rowtime: not written to {args.out}: the row time changes by {100 * change:+.1f} % "
              f"(more than {100 * ROW_TIME_CHANGE_LIMIT:g} %); check the LED and --led-frequency, "
              "or give --force to write it", file=sys.stderr)
        return 1
    return 0


def _expected_row_time(camera, image_height: int) -> float | None:
    """The camera file's row time for a photograph `image_height` rows tall (binning scales it)."""
    if not camera.row_time_us:
        return None
    return camera.row_time_us * camera.height / image_height


def _with_measured_timing(base, fit, image_size: tuple[int, int]):
    """The camera file with the measured timing, the row time for the file's own image size
    (the photograph must be that size or a uniform scale of it, as everywhere else)."""
    base.scaled_to(*image_size)                  # ImageError when the photo is of another shape
    row_time = fit.row_time_us * image_size[1] / base.height
    exposure = fit.exposure_us if fit.exposure_resolved else None
    return base.with_timing(row_time, exposure)


def _print_rowtime(path: Path, fit, written, out) -> None:
    rel = 100 * fit.row_time_std_us / fit.row_time_us
    print(f"{path.name}: {fit.periods_seen:.1f} stripe periods of {fit.period_rows:.3f} ± {fit.period_std_rows:.3f} rows "
          f"at {fit.frequency_hz:g} Hz")
    print(f"row time {fit.row_time_us:.4f} ± {fit.row_time_std_us:.4f} µs ({rel:.3f} %) for {fit.image_height}-row images")
    print(f"duty {fit.duty:.3f} ± {fit.duty_std:.3f}, ramp {fit.transition_rows:.2f} ± {fit.transition_std_rows:.2f} rows, "
          f"fit residual {100 * fit.residual_rms:.2f} % of the level")
    if fit.exposure_resolved:
        print(f"exposure {fit.exposure_us:.2f} ± {fit.exposure_std_us:.2f} µs")
    else:
        why = "demosaiced image: use the DNG" if fit.demosaiced else "ramps under a row wide"
        print(f"exposure not measurable from this photograph ({why})")
    if written is not None:
        exp = "" if written.exposure_us is None else f", exposure {written.exposure_us:.3f} µs"
        print(f"wrote {out}: row time {written.row_time_us:.4f} µs for {written.width}x{written.height}{exp}")


# --- survey check -------------------------------------------------------------------------------

def run_survey(args) -> int:
    from rig.calib.survey import MOST_OUTLIERS, check_survey, survey_doubts
    from rig.model.room import Room

    room = Room.load(args.room)
    images = _capture_files(args.captures)
    camera = _camera(args, beside=_captures_folder(images))      # as locate: camera.yaml beside the captures
    if args.poses == "fixed" and not args.truth:
        raise ConfigError("--poses fixed needs --truth (each capture's full pose)")
    if args.centres == "truth" and not args.truth:
        raise ConfigError("--centres truth needs --truth")
    stations = _stations(args, room, camera, images)
    result = check_survey(room, camera, stations, args.poses, args.position_sigma_mm / 1000, args.flag_cm / 100)
    doubts = survey_doubts(result, args.flag_cm / 100)
    # Most sightings off: the estimates mean nothing, so no corrected room is written from them.
    unfit = result.sightings and result.rejected_sightings > MOST_OUTLIERS * result.sightings
    if args.write_room and not unfit:
        _write(args.write_room, result.corrected_room(room, args.replace_all).dumps())
    written = args.write_room if args.write_room and not unfit else None
    if args.json:
        print(json.dumps({"room": str(args.room), "camera": camera.source, "mode": result.mode, "captures": len(images),
                          "stations_used": result.stations_used, "rms_px": round(result.rms_px, 4),
                          "outlier_sightings": result.rejected_sightings, "sightings": result.sightings,
                          "leds": [led.to_json() for led in result.leds], "written": written,
                          "inconclusive": doubts, **({"handedness": result.handedness} if result.handedness else {})}))
    else:
        _print_survey(args, result, len(images), doubts, written)
    if result.handedness and args.json:
        log.warning("%s", result.handedness)
    return 1 if result.flagged or doubts or result.handedness else 0


def _capture_files(paths: list[str]) -> list[Path]:
    """Capture images, one per shot (a TIFF rather than its DNG twin); in folders only VLP_* frames."""
    from rig.vision.frames import list_images

    for p in map(Path, paths):
        if not p.exists():
            raise ImageError(f"{p}: no such capture")
    given = {Path(p) for p in paths}
    files = [f for f in list_images(paths) if f in given or f.stem.startswith("VLP_")]
    if not files:
        raise ImageError("no captures given")
    return files


def _stations(args, room, camera, images: list[Path]):
    from rig.calib.survey import Sighting, Station

    truth = _truth_by_image(args.truth) if args.truth else None
    points = None if truth else _floor_points(args.points)
    locator = None
    stations = []
    for path in images:
        if truth is not None:
            doc = truth.get(path.stem)
            if doc is None:
                raise ConfigError(f"{path.name}: not in {args.truth}")
            position = np.asarray(doc["position_m"], float)
            rotation = np.asarray(doc["rotation"], float)
        else:
            position, rotation = _position_from_name(path, points, args.height), None
        if args.centres == "truth":
            sightings = [Sighting(led["id"], tuple(led["center_px"])) for led in truth[path.stem]["leds"]]
            size = None
        else:
            if locator is None:
                from rig.vision.locator import Locator
                locator = Locator(room, camera)
            found, size = _locate(locator, path)
            sightings = [Sighting(led.id, tuple(led.center_px)) for led in [*found.leds, *found.dropped]]
            log.info("%s: %d LED(s) identified%s", path.name, len(sightings), "" if found.ok else f" ({found.reason})")
        stations.append(Station(path.stem, position, rotation, sightings, size))
    return stations


def _locate(locator, path: Path):
    """The pipeline's result for one capture and the capture's (width, height)."""
    from rig.vision.frames import load_file

    view = load_file(path)
    if view.is_mosaic:
        found = locator.locate_bayer(view.data, view.pattern, view.black_level)
    else:
        found = locator.locate_image(view.data)
    return found, (view.width, view.height)


def _truth_by_image(path: str) -> dict:
    from rig.sim.dataset import read_truth

    try:
        docs = read_truth(path)
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{path}: cannot read truth file: {exc}") from exc
    return {Path(doc["image"]).stem: doc for doc in docs}


def _floor_points(spec: str) -> dict:
    from rig.model.points import load_points

    return load_points(spec)


def _position_from_name(path: Path, points: dict, height: float):
    match = CAPTURE_NAME.match(path.stem)
    if not match:
        raise ConfigError(f"{path.name}: not named VLP_<Point>_<Iteration>; give --truth for other names")
    point = match["point"]
    if point not in points:
        raise ConfigError(f"{path.name}: floor point {point!r} is not among {', '.join(points)}")
    x, y, z = points[point]
    return np.array([x, y, z + height])


def _print_survey(args, result, n_images: int, doubts: list[str], written) -> None:
    print(f"{result.stations_used} of {n_images} captures used ({result.mode} poses), "
          f"reprojection RMS {result.rms_px:.2f} px, {result.rejected_sightings} of {result.sightings} "
          "sighting(s) outlying")
    print(f"  {'LED':<8}{'seen':>5}  {'room file (m)':<24}{'estimate (m)':<24}{'off (cm)':>9}{'± (cm)':>8}")
    for led in result.leds:
        room = " ".join(f"{v:.3f}" for v in led.room_m)
        if led.estimate_m is None:
            print(f"  {led.id:<8}{led.stations:>5}  {room:<24}{'(seen from < 2 captures)':<24}")
            continue
        est = " ".join(f"{v:.3f}" for v in led.estimate_m)
        mark = "  <-- disagrees" if led.flagged else ""
        print(f"  {led.id:<8}{led.stations:>5}  {room:<24}{est:<24}{100 * led.distance_m:>9.2f}"
              f"{100 * float(np.linalg.norm(led.std_m)):>8.2f}{mark}")
    flagged = result.flagged
    if flagged:
        print(f"{len(flagged)} LED(s) more than {args.flag_cm:g} cm off: " + ", ".join(
            f"{led.id} by {100 * led.distance_m:.1f} cm" for led in flagged))
    for doubt in doubts:
        print(f"not checked: {doubt}")
    if result.handedness:
        print(result.handedness)
    if not flagged and not doubts and not result.handedness:
        print(f"every LED is within {args.flag_cm:g} cm of the room file (or within its uncertainty)")
    if written:
        print(f"wrote {written}")
    elif args.write_room:
        print(f"{args.write_room} not written: the captures do not fit the room file")

